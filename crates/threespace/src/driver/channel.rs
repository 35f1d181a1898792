//! A ready-made [`SampleSink`] that hands samples to another thread: a bounded channel
//! (capacity fixed at creation, so sending never allocates) that never blocks the reader
//! thread. When the consumer falls behind by more than the capacity, new samples are
//! dropped and counted ([`DriverReceiver::dropped`]). Events go through a separate,
//! unbounded channel (they are rare).
//!
//! ```no_run
//! use imupose_threespace::driver::{channel, Driver, DriverConfig};
//! # let config = DriverConfig::default();
//! let (sink, rx) = channel(4096); // ~7 s of three sensors at 200 Hz
//! let handle = Driver::start(config, sink).expect("valid configuration");
//! let mut batch = Vec::with_capacity(4096);
//! loop {
//!     batch.clear();
//!     rx.recv_batch(&mut batch, 4096, std::time::Duration::from_millis(20));
//!     while let Some(e) = rx.try_event() {
//!         eprintln!("{e:?}");
//!     }
//!     // ... use `batch` (samples of all sensors, each sensor's in time order)
//! #   break;
//! }
//! handle.stop();
//! ```

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender, SyncSender, TrySendError};
use std::time::Duration;

use super::{DriverEvent, DriverSample, SampleSink};

/// The sending half: give it (it is `Clone`) to [`Driver::start`](super::Driver::start).
#[derive(Clone)]
pub struct ChannelSink {
    samples: SyncSender<DriverSample>,
    events: Sender<DriverEvent>,
    dropped: Arc<AtomicU64>,
}

/// The receiving half.
pub struct DriverReceiver {
    samples: Receiver<DriverSample>,
    events: Receiver<DriverEvent>,
    dropped: Arc<AtomicU64>,
}

/// A sink/receiver pair holding at most `capacity` samples (at least 1) in flight.
pub fn channel(capacity: usize) -> (ChannelSink, DriverReceiver) {
    let (stx, srx) = mpsc::sync_channel(capacity.max(1));
    let (etx, erx) = mpsc::channel();
    let dropped = Arc::new(AtomicU64::new(0));
    (
        ChannelSink {
            samples: stx,
            events: etx,
            dropped: dropped.clone(),
        },
        DriverReceiver {
            samples: srx,
            events: erx,
            dropped,
        },
    )
}

impl SampleSink for ChannelSink {
    fn sample(&mut self, s: DriverSample) {
        match self.samples.try_send(s) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) => {
                self.dropped.fetch_add(1, Ordering::Relaxed);
            }
            // The receiver is gone: nobody wants the samples any more.
            Err(TrySendError::Disconnected(_)) => {}
        }
    }

    fn event(&mut self, e: DriverEvent) {
        let _ = self.events.send(e);
    }
}

impl DriverReceiver {
    /// Waits up to `timeout` for a first sample, then appends it and whatever else is
    /// queued, at most `max` in all. Returns how many were appended (0 on timeout or when
    /// every sink is gone).
    pub fn recv_batch(&self, out: &mut Vec<DriverSample>, max: usize, timeout: Duration) -> usize {
        if max == 0 {
            return 0;
        }
        match self.samples.recv_timeout(timeout) {
            Ok(s) => out.push(s),
            Err(RecvTimeoutError::Timeout | RecvTimeoutError::Disconnected) => return 0,
        }
        let mut n = 1;
        while n < max {
            match self.samples.try_recv() {
                Ok(s) => {
                    out.push(s);
                    n += 1;
                }
                Err(_) => break,
            }
        }
        n
    }

    /// The next event, if one is waiting.
    pub fn try_event(&self) -> Option<DriverEvent> {
        self.events.try_recv().ok()
    }

    /// Samples dropped because the channel was full, since creation.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::driver::{ImuSample, SensorId};
    use std::time::Instant;

    fn sample(t: u64) -> DriverSample {
        DriverSample {
            sample: ImuSample {
                sensor: SensorId::Back,
                time_s: t as f64,
                gyro: [0.0; 3],
                accel: [0.0, 0.0, 9.81],
                mag: None,
            },
            sensor_time_us: t,
            arrival: Instant::now(),
        }
    }

    #[test]
    fn batches_overflow_and_events() {
        let (mut sink, rx) = channel(4);
        let mut other = sink.clone();
        for t in 0..3 {
            sink.sample(sample(t));
        }
        other.sample(sample(3));
        other.sample(sample(4)); // full: dropped
        sink.event(DriverEvent::SensorResumed {
            role: SensorId::Back,
        });
        assert_eq!(rx.dropped(), 1);
        let mut out = Vec::new();
        assert_eq!(rx.recv_batch(&mut out, 3, Duration::from_millis(10)), 3);
        assert_eq!(rx.recv_batch(&mut out, 10, Duration::from_millis(10)), 1);
        let t: Vec<u64> = out.iter().map(|s| s.sensor_time_us).collect();
        assert_eq!(t, [0, 1, 2, 3]);
        assert_eq!(
            rx.try_event(),
            Some(DriverEvent::SensorResumed {
                role: SensorId::Back
            })
        );
        assert_eq!(rx.try_event(), None);
        // Empty: times out with nothing.
        let t0 = Instant::now();
        assert_eq!(rx.recv_batch(&mut out, 10, Duration::from_millis(30)), 0);
        assert!(t0.elapsed() >= Duration::from_millis(25));
        // Every sink gone: returns at once.
        drop(sink);
        drop(other);
        assert_eq!(rx.recv_batch(&mut out, 10, Duration::from_secs(5)), 0);
    }

    #[test]
    fn a_dropped_receiver_does_not_disturb_the_sink() {
        let (mut sink, rx) = channel(2);
        drop(rx);
        sink.sample(sample(1));
        sink.event(DriverEvent::SensorResumed {
            role: SensorId::Tibia,
        });
        // Not counted as dropped-for-overflow, and no panic.
        assert_eq!(sink.dropped.load(Ordering::Relaxed), 0);
    }
}
