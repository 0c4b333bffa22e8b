//! The exchange rendezvous: both branches' predictions for (job, run, step) meet here. The first arrival waits
//! (up to the job's timeout) for the second; each arrival passes the API crate's check of a prediction (f16,
//! layout, finite values, positive depth), the pair passes the pair check (same step, shape and sample ids),
//! and each side gets the other's maps, still encoded, or both get the same error.

use crate::state::histogram::Histogram;
use mdd_api::pb;
use mdd_api::prediction::CheckedPrediction;
use mdd_common::spec::Branch;
use std::collections::HashMap;
use std::sync::Mutex;
use std::time::Duration;
use tokio::sync::oneshot;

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
    pub peer: CheckedPrediction,
    /// This arrival's own maps, checked, for the arrival that completed the pair (exactly one of the two), so
    /// the pair is counted and kept once.
    pub completed: Option<CheckedPrediction>,
}

struct Waiting {
    branch: Branch,
    maps: CheckedPrediction,
    /// Identifies this arrival, so that its cleanup never removes a later one.
    ticket: u64,
    reply: oneshot::Sender<Result<CheckedPrediction, ExchangeError>>,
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

    /// Hand in `maps` of `branch`, as they came from the network, and wait for the other branch's.
    /// Successful waits are observed into [`Rendezvous::latency`].
    pub async fn exchange(
        &self,
        key: SlotKey,
        branch: Branch,
        maps: pb::Prediction,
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
        maps: pb::Prediction,
        timeout: Duration,
    ) -> Result<Exchanged, ExchangeError> {
        let step = key.step;
        let invalid = |detail: String| ExchangeError::Invalid {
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
                    let maps =
                        CheckedPrediction::check(maps).map_err(|e| invalid(e.to_string()))?;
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
                completed: None,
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

    /// The second arrival meets the first: check it and the pair, answer the first, return the answer of the
    /// second.
    fn complete(
        &self,
        first: Waiting,
        branch: Branch,
        maps: pb::Prediction,
    ) -> Result<Exchanged, ExchangeError> {
        let step = maps.step;
        let verdict = CheckedPrediction::check(maps)
            .map_err(|e| ExchangeError::Invalid {
                branch,
                step,
                detail: e.to_string(),
            })
            .and_then(|maps| {
                first
                    .maps
                    .header()
                    .check_pair(&maps.header(), [first.branch.as_str(), branch.as_str()])
                    .map_err(|e| ExchangeError::Mismatch {
                        step,
                        detail: e.to_string(),
                    })?;
                Ok(maps)
            });
        match verdict {
            Ok(maps) => {
                // The first arrival may have gone in the meantime; the second still gets its maps.
                let _ = first.reply.send(Ok(maps.clone()));
                Ok(Exchanged {
                    peer: first.maps,
                    completed: Some(maps),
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
    use mdd_api::codec::{decode_f16, encode_f16};
    use std::sync::Arc;

    fn sized(step: u64, ids: &[&str], depth: f32, height: u32, width: u32) -> pb::Prediction {
        let n = ids.len() * (height * width) as usize;
        pb::Prediction {
            step,
            sample_ids: ids.iter().map(|s| s.to_string()).collect(),
            batch: ids.len() as u32,
            height,
            width,
            dtype: pb::Dtype::F16 as i32,
            depth: encode_f16(&vec![depth; n]),
            log_sigma: encode_f16(&vec![-1.0; n]),
            signal: Default::default(),
        }
    }

    fn maps(step: u64, ids: &[&str], depth: f32) -> pb::Prediction {
        sized(step, ids, depth, 2, 3)
    }

    /// The first depth value of forwarded maps.
    fn depth0(p: &CheckedPrediction) -> f32 {
        decode_f16(p.depth()).unwrap()[0]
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
        assert_eq!(depth0(&first.peer), 7.0);
        assert_eq!(depth0(&second.peer), 2.0);
        // exactly one side counts the exchange, and has its own maps to keep
        assert!(first.completed.is_none());
        assert_eq!(depth0(&second.completed.unwrap()), 7.0);
        // the bytes are forwarded as they came
        assert_eq!(first.peer.depth(), &maps(3, &["a", "b"], 7.0).depth);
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
        assert!(
            err.to_string()
                .contains(r#"sample ids differ at index 1: sup "b", unsup "c""#),
            "{err}"
        );
        assert_eq!(first.await.unwrap().unwrap_err(), err);
    }

    #[tokio::test]
    async fn shape_and_value_errors_name_what_is_wrong() {
        let rv = Arc::new(Rendezvous::new());
        let rv2 = rv.clone();
        let mut nan = maps(2, &["a"], 2.0);
        let mut ls = nan.log_sigma.to_vec();
        ls[4..6].copy_from_slice(&encode_f16(&[f32::NAN]));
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

        // Short maps and non-positive depths are named as such.
        let mut short = maps(5, &["a"], 2.0);
        short.depth = short.depth.slice(2..);
        let err = rv
            .exchange(key(5), Branch::Sup, short, LONG)
            .await
            .unwrap_err();
        assert!(err.to_string().contains("depth has 10 bytes"), "{err}");
        let err = rv
            .exchange(key(5), Branch::Sup, maps(5, &["a"], 0.0), LONG)
            .await
            .unwrap_err();
        assert!(err.to_string().contains("positive"), "{err}");
        let mut odd = maps(5, &["a"], 2.0);
        odd.dtype = 9;
        let err = rv
            .exchange(key(5), Branch::Sup, odd, LONG)
            .await
            .unwrap_err();
        assert!(err.to_string().contains("dtype 9"), "{err}");
        assert_eq!(rv.waiting(), 0);

        // Well-formed maps of another shape than the first arrival's fail the pair.
        let rv2 = rv.clone();
        let first = tokio::spawn(async move {
            rv2.exchange(key(5), Branch::Sup, maps(5, &["a"], 2.0), LONG)
                .await
        });
        while rv.waiting() == 0 {
            tokio::task::yield_now().await;
        }
        let err = rv
            .exchange(key(5), Branch::Unsup, sized(5, &["a"], 2.0, 3, 3), LONG)
            .await
            .unwrap_err();
        assert!(
            err.to_string()
                .contains("shapes differ: sup 1x2x3, unsup 1x3x3"),
            "{err}"
        );
        assert_eq!(first.await.unwrap().unwrap_err(), err);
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
        assert_eq!(depth0(&got.peer), 3.0);
        retry.await.unwrap().unwrap();
    }
}
