//! The exchange rendezvous: both branches' predictions for (job, run, step) meet here. The first arrival waits
//! (up to the job's timeout) for the second; the pair is checked (same step, sample ids and shape, f16, finite
//! values, positive depth) and each side gets the other's maps, or both get the same error.

use crate::state::histogram::Histogram;
use bytes::Bytes;
use mdd_common::spec::Branch;
use std::collections::HashMap;
use std::sync::Mutex;
use std::time::Duration;
use tokio::sync::oneshot;

/// Element type of the exchanged maps.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MapDType {
    /// IEEE half precision, little-endian.
    F16,
}

impl MapDType {
    pub fn size(self) -> usize {
        match self {
            MapDType::F16 => 2,
        }
    }
}

/// One branch's detached predictions for one batch, as they travel (f16 bytes, not decoded).
#[derive(Clone, Debug, PartialEq)]
pub struct Maps {
    pub step: u64,
    pub sample_ids: Vec<String>,
    pub batch: u32,
    pub height: u32,
    pub width: u32,
    pub dtype: MapDType,
    pub depth: Bytes,
    pub log_sigma: Bytes,
}

impl Maps {
    /// Bytes of both maps.
    pub fn payload_bytes(&self) -> usize {
        self.depth.len() + self.log_sigma.len()
    }

    /// Layout and values of one side on its own.
    pub fn check(&self) -> Result<(), String> {
        if self.sample_ids.len() != self.batch as usize {
            return Err(format!(
                "{} sample ids for a batch of {}",
                self.sample_ids.len(),
                self.batch
            ));
        }
        let want =
            self.batch as usize * self.height as usize * self.width as usize * self.dtype.size();
        for (name, map) in [("depth", &self.depth), ("log σ", &self.log_sigma)] {
            if map.len() != want {
                return Err(format!(
                    "{name} has {} bytes, expected {}x{}x{} f16 = {want}",
                    map.len(),
                    self.batch,
                    self.height,
                    self.width
                ));
            }
        }
        if let Some(i) = first_f16(&self.depth, |h| !f16_is_finite(h) || !f16_is_positive(h)) {
            return Err(format!(
                "depth value {} at index {i} is not a positive finite number",
                f16_at(&self.depth, i)
            ));
        }
        if let Some(i) = first_f16(&self.log_sigma, |h| !f16_is_finite(h)) {
            return Err(format!(
                "log σ value {} at index {i} is not finite",
                f16_at(&self.log_sigma, i)
            ));
        }
        Ok(())
    }
}

fn f16_is_finite(bits: u16) -> bool {
    bits & 0x7c00 != 0x7c00
}

fn f16_is_positive(bits: u16) -> bool {
    bits & 0x8000 == 0 && bits & 0x7fff != 0
}

fn f16_at(bytes: &[u8], i: usize) -> f32 {
    half::f16::from_bits(u16::from_le_bytes([bytes[2 * i], bytes[2 * i + 1]])).to_f32()
}

fn first_f16(bytes: &[u8], bad: impl Fn(u16) -> bool) -> Option<usize> {
    bytes
        .chunks_exact(2)
        .position(|c| bad(u16::from_le_bytes([c[0], c[1]])))
}

/// Two arrivals belong together when they agree on everything but their values.
fn check_pair(a: &Maps, b: &Maps) -> Result<(), String> {
    if a.step != b.step {
        return Err(format!("steps differ: {} and {}", a.step, b.step));
    }
    if a.sample_ids != b.sample_ids {
        return Err(format!(
            "sample ids differ: {:?} and {:?}",
            a.sample_ids, b.sample_ids
        ));
    }
    if (a.batch, a.height, a.width) != (b.batch, b.height, b.width) {
        return Err(format!(
            "shapes differ: {}x{}x{} and {}x{}x{}",
            a.batch, a.height, a.width, b.batch, b.height, b.width
        ));
    }
    if a.dtype != b.dtype {
        return Err(format!("dtypes differ: {:?} and {:?}", a.dtype, b.dtype));
    }
    Ok(())
}

#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ExchangeError {
    #[error("the {peer} branch did not send its predictions for step {step} within {timeout:?}")]
    Timeout {
        peer: Branch,
        step: u64,
        timeout: Duration,
    },
    #[error("the predictions of step {step} do not match: {detail}")]
    Mismatch { step: u64, detail: String },
    #[error("the {branch} branch's predictions for step {step} are invalid: {detail}")]
    Invalid {
        branch: Branch,
        step: u64,
        detail: String,
    },
    #[error("the {branch} branch already sent its predictions for step {step}")]
    Duplicate { branch: Branch, step: u64 },
    #[error("exchange aborted: {0}")]
    Aborted(String),
}

/// Which exchange an arrival belongs to.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub struct SlotKey {
    pub job_id: String,
    /// The job's run: arrivals from different runs never meet.
    pub generation: u64,
    pub step: u64,
}

/// What an arrival gets back.
#[derive(Clone, Debug)]
pub struct Exchanged {
    /// The other branch's maps.
    pub peer: Maps,
    /// True for the arrival that completed the pair (exactly one of the two), so the pair is counted once.
    pub completed_here: bool,
}

struct Waiting {
    branch: Branch,
    maps: Maps,
    /// Identifies this arrival, so that its cleanup never removes a later one.
    ticket: u64,
    reply: oneshot::Sender<Result<Maps, ExchangeError>>,
}

/// Pending first arrivals by (job, run, step).
pub struct Rendezvous {
    slots: Mutex<HashMap<SlotKey, Waiting>>,
    tickets: std::sync::atomic::AtomicU64,
    /// How long each successful arrival waited for its answer (seconds): the first arrival waits for the
    /// peer, the second is answered at once. Exposed on `/metrics`.
    pub latency: Histogram,
}

impl Default for Rendezvous {
    fn default() -> Rendezvous {
        Rendezvous {
            slots: Mutex::default(),
            tickets: Default::default(),
            latency: Histogram::for_exchange_seconds(),
        }
    }
}

/// Removes a first arrival's slot when its caller stops waiting (timeout, or the client went away).
struct SlotGuard<'a> {
    rv: &'a Rendezvous,
    key: SlotKey,
    ticket: u64,
}

impl Drop for SlotGuard<'_> {
    fn drop(&mut self) {
        let mut slots = self.rv.slots.lock().expect("rendezvous lock");
        if slots
            .get(&self.key)
            .is_some_and(|w| w.ticket == self.ticket)
        {
            slots.remove(&self.key);
        }
    }
}

impl Rendezvous {
    pub fn new() -> Rendezvous {
        Rendezvous::default()
    }

    /// Hand in `maps` of `branch` and wait for the other branch's. Successful waits are observed into
    /// [`Rendezvous::latency`].
    pub async fn exchange(
        &self,
        key: SlotKey,
        branch: Branch,
        maps: Maps,
        timeout: Duration,
    ) -> Result<Exchanged, ExchangeError> {
        let arrived = std::time::Instant::now();
        let result = self.meet(key, branch, maps, timeout).await;
        if result.is_ok() {
            self.latency.observe_duration(arrived.elapsed());
        }
        result
    }

    async fn meet(
        &self,
        key: SlotKey,
        branch: Branch,
        maps: Maps,
        timeout: Duration,
    ) -> Result<Exchanged, ExchangeError> {
        let step = key.step;
        let invalid = |detail| ExchangeError::Invalid {
            branch,
            step,
            detail,
        };
        if maps.step != step {
            return Err(invalid(format!(
                "the maps are tagged step {}, the request step {step}",
                maps.step
            )));
        }
        let (ticket, rx) = {
            let mut slots = self.slots.lock().expect("rendezvous lock");
            // A first arrival whose caller has gone is no arrival at all.
            if slots.get(&key).is_some_and(|w| w.reply.is_closed()) {
                slots.remove(&key);
            }
            match slots.remove(&key) {
                Some(first) if first.branch == branch => {
                    slots.insert(key, first);
                    return Err(ExchangeError::Duplicate { branch, step });
                }
                Some(first) => {
                    drop(slots);
                    return self.complete(first, branch, maps);
                }
                None => {
                    // A first arrival that is malformed on its own is refused now rather than after
                    // its peer's wait; a second arrival is checked in `complete`, which answers both.
                    maps.check().map_err(invalid)?;
                    let ticket = self
                        .tickets
                        .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    let (tx, rx) = oneshot::channel();
                    slots.insert(
                        key.clone(),
                        Waiting {
                            branch,
                            maps,
                            ticket,
                            reply: tx,
                        },
                    );
                    (ticket, rx)
                }
            }
        };
        let _guard = SlotGuard {
            rv: self,
            key,
            ticket,
        };
        match tokio::time::timeout(timeout, rx).await {
            Ok(Ok(answer)) => answer.map(|peer| Exchanged {
                peer,
                completed_here: false,
            }),
            Ok(Err(_)) => Err(ExchangeError::Aborted(
                "the rendezvous was dropped".to_string(),
            )),
            Err(_) => Err(ExchangeError::Timeout {
                peer: branch.other(),
                step,
                timeout,
            }),
        }
    }

    /// The second arrival meets the first: check, answer the first, return the answer of the second.
    fn complete(
        &self,
        first: Waiting,
        branch: Branch,
        maps: Maps,
    ) -> Result<Exchanged, ExchangeError> {
        let step = maps.step;
        let verdict = first
            .maps
            .check()
            .map_err(|detail| ExchangeError::Invalid {
                branch: first.branch,
                step,
                detail,
            })
            .and_then(|_| {
                maps.check().map_err(|detail| ExchangeError::Invalid {
                    branch,
                    step,
                    detail,
                })
            })
            .and_then(|_| {
                check_pair(&first.maps, &maps)
                    .map_err(|detail| ExchangeError::Mismatch { step, detail })
            });
        match verdict {
            Ok(()) => {
                // The first arrival may have gone in the meantime; the second still gets its maps.
                let _ = first.reply.send(Ok(maps));
                Ok(Exchanged {
                    peer: first.maps,
                    completed_here: true,
                })
            }
            Err(e) => {
                let _ = first.reply.send(Err(e.clone()));
                Err(e)
            }
        }
    }

    /// Fail every waiting arrival of a job (paused, cancelled or failed).
    pub fn abort_job(&self, job_id: &str, reason: &str) {
        let mut slots = self.slots.lock().expect("rendezvous lock");
        let keys: Vec<SlotKey> = slots
            .keys()
            .filter(|k| k.job_id == job_id)
            .cloned()
            .collect();
        for k in keys {
            if let Some(w) = slots.remove(&k) {
                let _ = w
                    .reply
                    .send(Err(ExchangeError::Aborted(reason.to_string())));
            }
        }
    }

    /// Arrivals waiting for their peer.
    pub fn waiting(&self) -> usize {
        self.slots.lock().expect("rendezvous lock").len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    fn f16_bytes(values: &[f32]) -> Bytes {
        values
            .iter()
            .flat_map(|v| half::f16::from_f32(*v).to_le_bytes())
            .collect::<Vec<u8>>()
            .into()
    }

    fn maps(step: u64, ids: &[&str], depth: f32) -> Maps {
        let n = ids.len() * 2 * 3;
        Maps {
            step,
            sample_ids: ids.iter().map(|s| s.to_string()).collect(),
            batch: ids.len() as u32,
            height: 2,
            width: 3,
            dtype: MapDType::F16,
            depth: f16_bytes(&vec![depth; n]),
            log_sigma: f16_bytes(&vec![-1.0; n]),
        }
    }

    fn key(step: u64) -> SlotKey {
        SlotKey {
            job_id: "job-1".into(),
            generation: 1,
            step,
        }
    }

    const LONG: Duration = Duration::from_secs(10);

    #[tokio::test]
    async fn each_side_gets_the_others_maps() {
        let rv = Arc::new(Rendezvous::new());
        let rv2 = rv.clone();
        let first = tokio::spawn(async move {
            rv2.exchange(key(3), Branch::Sup, maps(3, &["a", "b"], 2.0), LONG)
                .await
        });
        while rv.waiting() == 0 {
            tokio::task::yield_now().await;
        }
        let second = rv
            .exchange(key(3), Branch::Unsup, maps(3, &["a", "b"], 7.0), LONG)
            .await
            .unwrap();
        let first = first.await.unwrap().unwrap();
        assert_eq!(f16_at(&first.peer.depth, 0), 7.0);
        assert_eq!(f16_at(&second.peer.depth, 0), 2.0);
        // exactly one side counts the exchange
        assert!(second.completed_here && !first.completed_here);
        assert_eq!(rv.waiting(), 0);
        // both arrivals' waits are in the latency histogram
        assert_eq!(rv.latency.snapshot().count, 2);
    }

    #[tokio::test]
    async fn mismatched_ids_fail_both_sides_with_the_same_error() {
        let rv = Arc::new(Rendezvous::new());
        let rv2 = rv.clone();
        let first = tokio::spawn(async move {
            rv2.exchange(key(1), Branch::Sup, maps(1, &["a", "b"], 2.0), LONG)
                .await
        });
        while rv.waiting() == 0 {
            tokio::task::yield_now().await;
        }
        let err = rv
            .exchange(key(1), Branch::Unsup, maps(1, &["a", "c"], 2.0), LONG)
            .await
            .unwrap_err();
        assert!(
            matches!(err, ExchangeError::Mismatch { step: 1, .. }),
            "{err}"
        );
        assert!(err.to_string().contains("sample ids differ"), "{err}");
        assert_eq!(first.await.unwrap().unwrap_err(), err);
    }

    #[tokio::test]
    async fn shape_and_value_errors_name_what_is_wrong() {
        let rv = Arc::new(Rendezvous::new());
        let rv2 = rv.clone();
        let mut nan = maps(2, &["a"], 2.0);
        let mut ls = nan.log_sigma.to_vec();
        ls[4..6].copy_from_slice(&half::f16::NAN.to_le_bytes());
        nan.log_sigma = ls.into();
        // A malformed first arrival is refused at once and leaves no slot behind.
        let err = rv
            .exchange(key(2), Branch::Sup, nan.clone(), LONG)
            .await
            .unwrap_err();
        assert!(
            matches!(
                err,
                ExchangeError::Invalid {
                    branch: Branch::Sup,
                    ..
                }
            ),
            "{err}"
        );
        assert!(err.to_string().contains("index 2"), "{err}");
        assert_eq!(rv.waiting(), 0);
        // A malformed second arrival fails both sides with the same error.
        let first = tokio::spawn(async move {
            rv2.exchange(key(2), Branch::Unsup, maps(2, &["a"], 2.0), LONG)
                .await
        });
        while rv.waiting() == 0 {
            tokio::task::yield_now().await;
        }
        let err = rv
            .exchange(key(2), Branch::Sup, nan, LONG)
            .await
            .unwrap_err();
        assert!(
            matches!(
                err,
                ExchangeError::Invalid {
                    branch: Branch::Sup,
                    ..
                }
            ),
            "{err}"
        );
        let theirs = first.await.unwrap().unwrap_err();
        assert_eq!(theirs.to_string(), err.to_string());

        let mut short = maps(5, &["a"], 2.0);
        short.depth = short.depth.slice(2..);
        assert!(short.check().unwrap_err().contains("bytes"));
        assert!(maps(5, &["a"], 0.0)
            .check()
            .unwrap_err()
            .contains("positive"));
        let mut tall = maps(5, &["a"], 2.0);
        tall.height = 3;
        assert!(check_pair(&tall, &maps(5, &["a"], 2.0))
            .unwrap_err()
            .contains("shapes differ"));
    }

    #[tokio::test]
    async fn a_lone_arrival_times_out_and_leaves_no_slot() {
        let rv = Rendezvous::new();
        let err = rv
            .exchange(
                key(4),
                Branch::Unsup,
                maps(4, &["a"], 2.0),
                Duration::from_millis(30),
            )
            .await
            .unwrap_err();
        assert!(
            matches!(
                err,
                ExchangeError::Timeout {
                    peer: Branch::Sup,
                    step: 4,
                    ..
                }
            ),
            "{err}"
        );
        assert_eq!(rv.waiting(), 0);
        assert_eq!(rv.latency.snapshot().count, 0, "a timeout is not a latency");
    }

    #[tokio::test]
    async fn the_same_branch_twice_is_a_duplicate_and_runs_never_mix() {
        let rv = Arc::new(Rendezvous::new());
        let rv2 = rv.clone();
        let first = tokio::spawn(async move {
            rv2.exchange(key(6), Branch::Sup, maps(6, &["a"], 2.0), LONG)
                .await
        });
        while rv.waiting() == 0 {
            tokio::task::yield_now().await;
        }
        let dup = rv
            .exchange(key(6), Branch::Sup, maps(6, &["a"], 2.0), LONG)
            .await
            .unwrap_err();
        assert!(matches!(dup, ExchangeError::Duplicate { .. }));
        // an arrival of another run waits on its own slot
        let other_run = SlotKey {
            generation: 2,
            ..key(6)
        };
        let lonely = rv
            .exchange(
                other_run,
                Branch::Unsup,
                maps(6, &["a"], 2.0),
                Duration::from_millis(20),
            )
            .await;
        assert!(matches!(lonely, Err(ExchangeError::Timeout { .. })));
        rv.abort_job("job-1", "job cancelled");
        let err = first.await.unwrap().unwrap_err();
        assert_eq!(err, ExchangeError::Aborted("job cancelled".into()));
        assert_eq!(rv.waiting(), 0);
    }

    #[tokio::test]
    async fn a_first_arrival_that_went_away_is_replaced() {
        let rv = Arc::new(Rendezvous::new());
        let rv2 = rv.clone();
        let gone = tokio::spawn(async move {
            rv2.exchange(key(7), Branch::Sup, maps(7, &["a"], 2.0), LONG)
                .await
        });
        while rv.waiting() == 0 {
            tokio::task::yield_now().await;
        }
        gone.abort();
        let _ = gone.await;
        assert_eq!(rv.waiting(), 0, "the guard removed the abandoned slot");
        let rv3 = rv.clone();
        let retry = tokio::spawn(async move {
            rv3.exchange(key(7), Branch::Sup, maps(7, &["a"], 3.0), LONG)
                .await
        });
        while rv.waiting() == 0 {
            tokio::task::yield_now().await;
        }
        let got = rv
            .exchange(key(7), Branch::Unsup, maps(7, &["a"], 2.0), LONG)
            .await
            .unwrap();
        assert_eq!(f16_at(&got.peer.depth, 0), 3.0);
        retry.await.unwrap().unwrap();
    }
}
