//! The estimator thread's side of a patient session: what the HTTP side asks of it
//! ([`Control`]) travels over a wait-free SPSC ring (rtrb, one slot), as every other
//! hand-off of the daemon does; the estimator thread applies it between two batches.

use std::time::Duration;

use crate::Estimator;
use crate::publish::FramePublisher;
use crate::recorder::SampleTx;

use super::Sessions;

/// The estimator thread's end of the control ring.
pub type ControlRx = rtrb::Consumer<Control>;

/// A message to the estimator thread, applied between two batches.
pub enum Control {
    /// Run a new session: this estimator from now on, this recording queue (the old one is
    /// sent back through `done` once no sample goes to it any more).
    Restart {
        /// The new session's estimator.
        estimator: Box<dyn Estimator + Send>,
        /// The new recording queue, `None` when not recording.
        recorder: Option<SampleTx>,
        /// Answered once swapped.
        done: tokio::sync::oneshot::Sender<()>,
    },
    /// Also copy every sample into this queue (the calibration recording), or stop.
    Tap(Option<SampleTx>),
}

/// Applies what the control ring holds (the estimator thread calls this once per batch;
/// `pop` neither blocks nor allocates, empty or not).
pub fn apply_controls(
    rx: &mut ControlRx,
    est: &mut Box<dyn Estimator + Send>,
    rec: &mut Option<SampleTx>,
    tap: &mut Option<SampleTx>,
    publ: &mut FramePublisher,
) {
    while let Ok(c) = rx.pop() {
        match c {
            Control::Restart {
                estimator,
                recorder,
                done,
            } => {
                *est = estimator;
                *rec = recorder;
                publ.new_session();
                let _ = done.send(());
            }
            Control::Tap(t) => *tap = t,
        }
    }
}

impl Sessions {
    /// Hands `c` to the estimator thread: retried every 5 ms while the ring's one slot is
    /// taken, for at most 2 s (503 then); 503 at once when the estimator thread is gone.
    pub(super) async fn send_control(&self, c: Control) -> Result<(), (u16, String)> {
        let mut c = c;
        let deadline = tokio::time::Instant::now() + Duration::from_secs(2);
        loop {
            let r = {
                let mut tx = self
                    .control
                    .lock()
                    .map_err(|_| (500, "control channel poisoned".to_string()))?;
                if tx.is_abandoned() {
                    return Err((503, "the estimator thread has stopped".into()));
                }
                tx.push(c)
            };
            match r {
                Ok(()) => return Ok(()),
                Err(rtrb::PushError::Full(back)) => {
                    if tokio::time::Instant::now() > deadline {
                        return Err((503, "the estimator thread is busy".into()));
                    }
                    c = back;
                    tokio::time::sleep(Duration::from_millis(5)).await;
                }
            }
        }
    }
}
