//! What the estimator and the daemon hand to the network servers, and what both servers
//! (TCP stream, HTTP's SSE and WebSocket) publish from it: frames ([`FramePublisher`], a
//! wait-free SPSC ring to the network thread), warnings ([`Warner`]) and what `hello`
//! says ([`HelloInfo`]). A leaf: the servers (`net`), the patient sessions (`sessions`)
//! and the estimator loop depend on it, it depends on none of them.

use std::sync::Arc;
use std::sync::atomic::Ordering::Relaxed;

use imupose_pipeline::types::JointFrame;
use tokio::sync::mpsc;

use crate::stats::Stats;

/// Capacity of the estimator → network ring, frames (1.28 s at 200 Hz).
pub const RING_FRAMES: usize = 256;

/// One frame on its way from the estimator to the network thread.
#[derive(Clone, Copy, Debug)]
pub struct FrameMsg {
    /// The estimator's output.
    pub frame: JointFrame,
    /// [`Stats::now_ns`] when the newest input sample entered the estimator, 0 = unknown.
    pub input_ns: u64,
    /// Patient session generation ([`FramePublisher::new_session`]); the hub sends a new
    /// `hello` when it changes.
    pub generation: u32,
}

/// The estimator's end of the stream: owns the producer side of a wait-free SPSC ring.
pub struct FramePublisher {
    pub(crate) tx: rtrb::Producer<FrameMsg>,
    pub(crate) stats: Arc<Stats>,
    pub(crate) wake: std::os::unix::net::UnixDatagram,
    pub(crate) generation: u32,
}

impl FramePublisher {
    /// Marks the frames published from now on as a new patient session: clients get a
    /// new `hello` before the first of them (called by the estimator thread when it
    /// switches estimators, see `daemon::sessions`).
    pub fn new_session(&mut self) {
        self.generation = self.generation.wrapping_add(1);
    }

    /// Hands one frame to the network thread. Wait-free and allocation-free; returns
    /// false (and counts the drop) when the ring is full.
    pub fn publish(&mut self, frame: &JointFrame, input_ns: u64) -> bool {
        let now = self.stats.now_ns();
        self.stats.frames_produced.fetch_add(1, Relaxed);
        self.stats.last_frame_ns.store(now, Relaxed);
        for (j, r) in frame.null_reason.iter().enumerate() {
            if *r == imupose_pipeline::types::NullReason::Inconsistent {
                self.stats.inconsistent_frames[j].fetch_add(1, Relaxed);
            }
        }
        if frame.in_model {
            self.stats.in_model.store(true, Relaxed);
        } else {
            self.stats.frames_out_of_model.fetch_add(1, Relaxed);
            if self.stats.in_model.swap(false, Relaxed) {
                self.stats.model_episodes.fetch_add(1, Relaxed);
            }
        }
        match self.tx.push(FrameMsg {
            frame: *frame,
            input_ns,
            generation: self.generation,
        }) {
            Ok(()) => {
                // Wake the network thread now; a full socket queue means it is awake already.
                let _ = self.wake.send(&[1]);
                true
            }
            Err(_) => {
                self.stats.frames_dropped.fetch_add(1, Relaxed);
                false
            }
        }
    }

    /// Free slots in the ring, frames (for producers that want to pace themselves).
    pub fn free_slots(&self) -> usize {
        self.tx.slots()
    }
}

/// A cheap handle for sending `warning` messages to every client from any thread.
#[derive(Clone)]
pub struct Warner {
    pub(crate) tx: mpsc::UnboundedSender<String>,
}

impl Warner {
    /// Queues a `{"type":"warning","message":...}` for all clients. Never blocks.
    pub fn warn(&self, message: &str) {
        let _ = self.tx.send(message.to_string());
    }

    /// True while the stream's hub task runs (it owns the receiving end): the daemon's
    /// watchdog uses it to tell a live network thread from a dead one.
    pub fn is_connected(&self) -> bool {
        !self.tx.is_closed()
    }
}

/// What the `hello` of the current patient session says.
#[derive(Clone, Debug, Default)]
pub struct HelloInfo {
    /// `right` or `left`.
    pub leg: String,
    /// Session id, once a session was started.
    pub session: Option<String>,
}
