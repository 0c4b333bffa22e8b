//! The peer of a branch: where its detached predictions go and the other branch's come from.
//!
//! The same training step runs in tests (with [`InProcessPeer`]) and in workers (with the gRPC peer of the
//! worker crate). Predictions are always in the canonical orientation (flipped samples flipped back). The
//! checks of an exchange (`check`) are shared with the wire's predictions of the API crate.

mod check;
mod signal;

pub use check::{check_maps, Header, LayoutError, MapValues, PairMismatch};
pub use signal::{check_signal, pack_signal, signal_bytes, unpack_signal};
use std::sync::mpsc;
use std::time::Duration;

/// A branch's detached full-resolution predictions for one batch.
#[derive(Clone, Debug, PartialEq)]
pub struct Prediction {
    pub step: u64,
    /// One id per sample, in batch order (the split line of the sample).
    pub sample_ids: Vec<String>,
    pub batch: usize,
    pub height: usize,
    pub width: usize,
    /// Depth in metres, `batch × height × width`, row-major.
    pub depth: Vec<f32>,
    /// log σ, same layout.
    pub log_sigma: Vec<f32>,
    /// Where the branch had a depth signal of its own, one bit per pixel of the same layout, packed
    /// ([`pack_signal`]); empty when the branch sends none.
    pub signal: Vec<u8>,
}

#[derive(Debug, thiserror::Error)]
pub enum PeerError {
    #[error("the peer did not answer within {0:?}")]
    Timeout(Duration),
    #[error("the peer is gone: {0}")]
    Disconnected(String),
    #[error("the peer's predictions do not match ours: {0}")]
    Mismatch(String),
    #[error("exchange refused: {0}")]
    Refused(String),
}

impl Prediction {
    /// What the prediction says about itself (step, samples, size).
    pub fn header(&self) -> Header<'_> {
        Header {
            step: self.step,
            sample_ids: &self.sample_ids,
            batch: self.batch as u64,
            height: self.height as u64,
            width: self.width as u64,
        }
    }

    /// Check the layout and the values ([`check_maps`], the check the wire's predictions pass too).
    pub fn validate(&self) -> Result<(), PeerError> {
        check_maps(
            &self.header(),
            self.depth.as_slice(),
            self.log_sigma.as_slice(),
        )?;
        Ok(check_signal(self.signal.len(), self.depth.len())?)
    }

    /// The signal mask unpacked, one flag per pixel; `None` when none was sent.
    pub fn signal_flags(&self) -> Option<Vec<bool>> {
        (!self.signal.is_empty()).then(|| unpack_signal(&self.signal, self.depth.len()))
    }

    /// The peer's predictions must describe the same samples at the same step and size as ours, and be
    /// well formed.
    pub fn check_matches(&self, ours: &Prediction) -> Result<(), PeerError> {
        self.header().check_pair(&ours.header(), ["peer", "ours"])?;
        self.validate()
    }
}

impl From<LayoutError> for PeerError {
    fn from(e: LayoutError) -> PeerError {
        PeerError::Mismatch(e.to_string())
    }
}

impl From<PairMismatch> for PeerError {
    fn from(e: PairMismatch) -> PeerError {
        PeerError::Mismatch(e.to_string())
    }
}

/// Where a branch swaps its predictions with the other branch's.
pub trait Peer: Send {
    /// Send ours for this step and wait for the other branch's (already checked against ours).
    fn exchange(&mut self, ours: &Prediction) -> Result<Prediction, PeerError>;
}

/// Two branches in one process (tests, the overfit check): each end of a pair of channels.
pub struct InProcessPeer {
    tx: mpsc::Sender<Prediction>,
    rx: mpsc::Receiver<Prediction>,
    timeout: Duration,
}

impl InProcessPeer {
    /// Two connected ends; each branch (in its own thread) gets one.
    pub fn pair(timeout: Duration) -> (InProcessPeer, InProcessPeer) {
        let (tx_a, rx_b) = mpsc::channel();
        let (tx_b, rx_a) = mpsc::channel();
        (
            InProcessPeer {
                tx: tx_a,
                rx: rx_a,
                timeout,
            },
            InProcessPeer {
                tx: tx_b,
                rx: rx_b,
                timeout,
            },
        )
    }
}

impl Peer for InProcessPeer {
    fn exchange(&mut self, ours: &Prediction) -> Result<Prediction, PeerError> {
        self.tx
            .send(ours.clone())
            .map_err(|_| PeerError::Disconnected("the other branch's thread ended".into()))?;
        let theirs = self.rx.recv_timeout(self.timeout).map_err(|e| match e {
            mpsc::RecvTimeoutError::Timeout => PeerError::Timeout(self.timeout),
            mpsc::RecvTimeoutError::Disconnected => {
                PeerError::Disconnected("the other branch's thread ended".into())
            }
        })?;
        theirs.check_matches(ours)?;
        Ok(theirs)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pred(step: u64, ids: &[&str]) -> Prediction {
        let n = ids.len() * 2 * 3;
        Prediction {
            step,
            sample_ids: ids.iter().map(|s| s.to_string()).collect(),
            batch: ids.len(),
            height: 2,
            width: 3,
            depth: vec![5.0; n],
            log_sigma: vec![0.0; n],
            signal: Vec::new(),
        }
    }

    #[test]
    fn pair_swaps_predictions() {
        let (mut a, mut b) = InProcessPeer::pair(Duration::from_secs(5));
        let t = std::thread::spawn(move || {
            let mut p = pred(3, &["x 1 l"]);
            p.depth[0] = 7.0;
            b.exchange(&p).unwrap()
        });
        let got = a.exchange(&pred(3, &["x 1 l"])).unwrap();
        assert_eq!(got.depth[0], 7.0);
        assert_eq!(t.join().unwrap().depth[0], 5.0);
    }

    #[test]
    fn mismatches_are_refused() {
        let ours = pred(3, &["x 1 l"]);
        assert!(pred(4, &["x 1 l"]).check_matches(&ours).is_err());
        assert!(pred(3, &["x 2 l"]).check_matches(&ours).is_err());
        let mut nan = pred(3, &["x 1 l"]);
        nan.log_sigma[2] = f32::NAN;
        assert!(nan.check_matches(&ours).is_err());
        let mut short = pred(3, &["x 1 l"]);
        short.depth.pop();
        let e = short.check_matches(&ours).unwrap_err().to_string();
        assert!(
            e.contains("depth has 20 bytes, expected 1x2x3 f32 = 24"),
            "{e}"
        );
        let e = pred(4, &["x 1 l"])
            .check_matches(&ours)
            .unwrap_err()
            .to_string();
        assert!(e.contains("steps differ: peer 4, ours 3"), "{e}");
        let mut mask = pred(3, &["x 1 l"]);
        mask.signal = vec![0xff];
        assert_eq!(mask.signal_flags(), Some(vec![true; 6]));
        assert!(mask.check_matches(&ours).is_ok());
        mask.signal.push(0);
        let e = mask.check_matches(&ours).unwrap_err().to_string();
        assert!(
            e.contains("signal mask has 2 bytes, expected 0 or 1"),
            "{e}"
        );
    }

    #[test]
    fn timeout_when_peer_silent() {
        let (mut a, _b) = InProcessPeer::pair(Duration::from_millis(20));
        assert!(matches!(
            a.exchange(&pred(0, &["x 1 l"])),
            Err(PeerError::Timeout(_))
        ));
    }
}
