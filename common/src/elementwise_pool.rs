//! How many threads candle's element-wise ops use on the CPU.

/// The environment variable candle reads once, when its pool first starts.
pub const CANDLE_NUM_THREADS: &str = "CANDLE_NUM_THREADS";

/// The value to set for `CANDLE_NUM_THREADS` given its current value: `Some("1")` when unset or
/// empty, `None` (keep what the user chose) otherwise.
///
/// candle 0.11 splits element-wise ops on tensors of ≥ 64 Ki elements (the `zeros + add` with which
/// `backward` accumulates every node's gradient, the remaining candle ops of the losses) over its own
/// "barrier pool" of `CANDLE_NUM_THREADS − 1` threads (default `RAYON_NUM_THREADS − 1`) besides the
/// caller. Those threads spin ~25 000 times after every op before they sleep, and the caller spins
/// until they finish, while our convolutions, GEMMs and custom ops run on rayon's pool of
/// `RAYON_NUM_THREADS` threads: on a machine with as many cores as rayon threads the spinning takes
/// cores from rayon and the memory-bound ops gain little from a second thread. With `CANDLE_NUM_THREADS=1` the pool
/// has no thread and the element-wise ops run on the caller.
pub fn candle_threads_default(current: Option<&str>) -> Option<&'static str> {
    match current {
        Some(v) if !v.trim().is_empty() => None,
        _ => Some("1"),
    }
}

/// Run candle's element-wise ops on the calling thread unless `CANDLE_NUM_THREADS` is set.
///
/// Call it first thing in `main`, before any thread starts (it sets an environment variable) and
/// before the first candle op. Returns whether it set the variable.
pub fn keep_candle_elementwise_on_caller() -> bool {
    let current = std::env::var(CANDLE_NUM_THREADS).ok();
    match candle_threads_default(current.as_deref()) {
        Some(v) => {
            std::env::set_var(CANDLE_NUM_THREADS, v);
            true
        }
        None => false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sets_one_thread_only_when_the_user_did_not_choose() {
        assert_eq!(candle_threads_default(None), Some("1"));
        assert_eq!(candle_threads_default(Some("")), Some("1"));
        assert_eq!(candle_threads_default(Some("4")), None);
        assert_eq!(candle_threads_default(Some("1")), None);
    }
}
