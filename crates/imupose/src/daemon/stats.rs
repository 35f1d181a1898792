//! Counters shared by the estimator thread, the recorder, the stream and the supervisor.
//! All lock-free atomics: updating them never blocks or allocates.

use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering::Relaxed};
use std::time::Instant;

use imupose_pipeline::types::SensorId;

/// Per-sensor counters.
#[derive(Debug, Default)]
pub struct SensorCounters {
    /// Raw samples received from the sensor (driver or replay).
    pub samples_in: AtomicU64,
    /// Estimator steps on which this sensor was fresh.
    pub fresh_frames: AtomicU64,
    /// Estimator steps on which this sensor was stale (bridged over a gap).
    pub stale_frames: AtomicU64,
    /// Samples lost between the driver and the estimator (full hand-off ring).
    pub dropped: AtomicU64,
    /// Samples the estimator refused (time going backwards, non-finite values).
    pub refused: AtomicU64,
    /// Reconnections of the sensor's link.
    pub reconnects: AtomicU64,
    /// [`Stats::now_ns`] of the newest sample, 0 = none yet.
    pub last_sample_ns: AtomicU64,
    /// True once the sensor has been configured (it is expected to stream).
    pub expected: AtomicBool,
}

/// Daemon-wide counters. Create one per daemon with [`Stats::new`] and share it in an `Arc`.
#[derive(Debug)]
pub struct Stats {
    epoch: Instant,
    /// Per sensor, index [`SensorId::index`].
    pub sensors: [SensorCounters; 3],
    /// Frames the estimator produced.
    pub frames_produced: AtomicU64,
    /// Frames lost between the estimator and the network thread (full ring).
    pub frames_dropped: AtomicU64,
    /// Frames serialised and fanned out to clients.
    pub frames_sent: AtomicU64,
    /// [`Stats::now_ns`] when the newest frame was produced, 0 = none yet.
    pub last_frame_ns: AtomicU64,
    /// Clients connected now.
    pub clients: AtomicUsize,
    /// Clients accepted since start.
    pub clients_total: AtomicU64,
    /// Messages that lagging clients missed (sum over clients).
    pub client_missed: AtomicU64,
    /// Clients disconnected for not reading.
    pub clients_dropped_slow: AtomicU64,
    /// Processing latency percentiles, microseconds (updated by the network thread).
    pub latency_p50_us: AtomicU64,
    /// 99th percentile, microseconds.
    pub latency_p99_us: AtomicU64,
    /// Samples written to the recording.
    pub record_written: AtomicU64,
    /// Samples lost by the recorder (full queue or write error).
    pub record_dropped: AtomicU64,
    /// Write errors of the recorder.
    pub record_errors: AtomicU64,
    /// The recording file in use, if any.
    pub record_file: Mutex<Option<String>>,
    /// Why recording is failing now (the last fault's message), `None` while it works.
    pub record_error: Mutex<Option<String>>,
}

impl Default for Stats {
    fn default() -> Self {
        Stats::new()
    }
}

impl Stats {
    /// Fresh counters; [`Stats::now_ns`] counts from now.
    pub fn new() -> Stats {
        Stats {
            epoch: Instant::now(),
            sensors: Default::default(),
            frames_produced: AtomicU64::new(0),
            frames_dropped: AtomicU64::new(0),
            frames_sent: AtomicU64::new(0),
            last_frame_ns: AtomicU64::new(0),
            clients: AtomicUsize::new(0),
            clients_total: AtomicU64::new(0),
            client_missed: AtomicU64::new(0),
            clients_dropped_slow: AtomicU64::new(0),
            latency_p50_us: AtomicU64::new(0),
            latency_p99_us: AtomicU64::new(0),
            record_written: AtomicU64::new(0),
            record_dropped: AtomicU64::new(0),
            record_errors: AtomicU64::new(0),
            record_file: Mutex::new(None),
            record_error: Mutex::new(None),
        }
    }

    /// Nanoseconds since this `Stats` was created (monotonic), never 0.
    pub fn now_ns(&self) -> u64 {
        self.epoch.elapsed().as_nanos() as u64 + 1
    }

    /// Seconds since this `Stats` was created (monotonic clock).
    pub fn now_s(&self) -> f64 {
        self.epoch.elapsed().as_secs_f64()
    }

    /// The epoch of [`Stats::now_ns`].
    pub fn epoch(&self) -> Instant {
        self.epoch
    }

    /// Counts one raw sample of `sensor` (call from the thread that receives it).
    pub fn sample_in(&self, sensor: SensorId, now_ns: u64) {
        let c = &self.sensors[sensor.index()];
        c.samples_in.fetch_add(1, Relaxed);
        c.last_sample_ns.store(now_ns, Relaxed);
    }

    /// Age of the newest sample of `sensor`, seconds; `None` when none arrived yet.
    pub fn sensor_age_s(&self, sensor: SensorId, now_ns: u64) -> Option<f64> {
        let t = self.sensors[sensor.index()].last_sample_ns.load(Relaxed);
        (t != 0).then(|| now_ns.saturating_sub(t) as f64 * 1e-9)
    }

    /// Age of the newest frame, seconds; `None` when none was produced yet.
    pub fn frame_age_s(&self, now_ns: u64) -> Option<f64> {
        let t = self.last_frame_ns.load(Relaxed);
        (t != 0).then(|| now_ns.saturating_sub(t) as f64 * 1e-9)
    }

    /// How many sensors delivered a sample within `stale_after_s`, and how many are
    /// expected (configured, or seen at least once).
    pub fn streaming_count(&self, stale_after_s: f64) -> (usize, usize) {
        let now = self.now_ns();
        let mut live = 0;
        let mut expected = 0;
        for id in SensorId::ALL {
            let age = self.sensor_age_s(id, now);
            if self.sensors[id.index()].expected.load(Relaxed) || age.is_some() {
                expected += 1;
            }
            if age.is_some_and(|a| a <= stale_after_s) {
                live += 1;
            }
        }
        (live, expected)
    }
}
