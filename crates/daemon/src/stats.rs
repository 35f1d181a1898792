//! Counters shared by the estimator thread, the recorder, the stream and the supervisor.
//! All lock-free atomics: updating them never blocks or allocates.

use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering::Relaxed};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::Instant;

use imupose_pipeline::types::SensorId;
use imupose_threespace::driver::{CounterSnapshot, PortCounters};

/// The driver's live counters of one sensor and of its port (set once by the hardware
/// source; absent for a replay).
#[derive(Debug, Clone)]
pub struct DriverLink {
    /// The sensor's counters (frames received, accepted, refused by reason, gaps, ...).
    pub sensor: Arc<imupose_threespace::driver::SensorCounters>,
    /// Its port's counters (checksum and framing errors, unknown logical ids); shared by
    /// the sensors of one dongle.
    pub port: Arc<PortCounters>,
    /// Number of sensors on that port (1 wired, up to 15 behind a dongle).
    pub sensors_on_port: usize,
}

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
    /// Accepted / arrived frames over the last 5 s, as `f64::to_bits` (NaN = not known:
    /// no driver, or too few frames).
    pub acceptance_5s_bits: AtomicU64,
    /// The driver's counters of this sensor (hardware sources only).
    pub link: OnceLock<DriverLink>,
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
    /// The newest frame was in the model (`JointFrame::in_model`).
    pub in_model: AtomicBool,
    /// Frames out of the model (the subject walking, turning: the foot off the floor).
    pub frames_out_of_model: AtomicU64,
    /// Episodes out of the model (each run of such frames).
    pub model_episodes: AtomicU64,
    /// Per joint (ankle, knee, hip): frames whose joint was not valid because the chain
    /// disagreed with its sensors' own orientations (`NullReason::Inconsistent`).
    pub inconsistent_frames: [AtomicU64; 3],
    /// The filters' accelerometer-bias estimates, m/s² as `f64` bits, sensor-major
    /// (tibia, thigh, back × sensor x, y, z); NaN until the estimator reports them.
    pub accel_bias_bits: [AtomicU64; 9],
    /// The bound those estimates are held within, m/s² as `f64` bits (NaN: none).
    pub accel_bias_bound_bits: AtomicU64,
    /// The largest mean squared innovation seen in the model, `f64` bits (NaN: not yet).
    pub innovation_peak_bits: AtomicU64,
    /// Sensor moves the mount check found this patient session
    /// (`imupose_pipeline::estimator::MountMoves`; each also sent as a `warning`).
    pub mount_moves: AtomicU64,
    /// Of those, the ones refitted (tibia, thigh sensor's mount turned back) and declined
    /// (the knee over the next squats named neither; `PipelineConfig::refit_mounts`).
    pub mount_refits: [AtomicU64; 3],
    /// The estimator's compass readings used and refused per sensor (tibia, thigh, back),
    /// while `compass_on` (`[estimator] compass`).
    pub compass_used: [AtomicU64; 3],
    /// See `compass_used`.
    pub compass_refused: [AtomicU64; 3],
    /// The estimator uses the compass.
    pub compass_on: AtomicBool,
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
            sensors: std::array::from_fn(|_| {
                let c = SensorCounters::default();
                c.acceptance_5s_bits.store(f64::NAN.to_bits(), Relaxed);
                c
            }),
            frames_produced: AtomicU64::new(0),
            frames_dropped: AtomicU64::new(0),
            in_model: AtomicBool::new(true),
            frames_out_of_model: AtomicU64::new(0),
            inconsistent_frames: Default::default(),
            model_episodes: AtomicU64::new(0),
            accel_bias_bits: std::array::from_fn(|_| AtomicU64::new(f64::NAN.to_bits())),
            accel_bias_bound_bits: AtomicU64::new(f64::NAN.to_bits()),
            innovation_peak_bits: AtomicU64::new(f64::NAN.to_bits()),
            mount_moves: AtomicU64::new(0),
            mount_refits: Default::default(),
            compass_used: Default::default(),
            compass_refused: Default::default(),
            compass_on: AtomicBool::new(false),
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

    /// Keeps the estimator's accelerometer-bias estimates (m/s², per sensor) and their
    /// bound (m/s²) for `status`.
    pub fn set_accel_bias(&self, bias: &[[f64; 3]; 3], bound: f64) {
        for (k, b) in bias.iter().enumerate() {
            for (j, v) in b.iter().enumerate() {
                self.accel_bias_bits[3 * k + j].store(v.to_bits(), Relaxed);
            }
        }
        self.accel_bias_bound_bits.store(bound.to_bits(), Relaxed);
    }

    /// Keeps the largest mean squared innovation the estimator saw while the model held
    /// (dimensionless, [`imupose_pipeline::runner::Estimator::innovation_peak`]) for
    /// `status`.
    pub fn set_innovation_peak(&self, peak: f64) {
        self.innovation_peak_bits.store(peak.to_bits(), Relaxed);
    }

    /// `status.estimator`: whether the newest frame was in the model, the episodes out of
    /// it, and the accelerometer-bias estimates (mg, sensor axes, 1 decimal; `null` until
    /// known) with the sensors whose estimate sits at its bound.
    pub fn estimator_json(&self) -> serde_json::Value {
        let bound = f64::from_bits(self.accel_bias_bound_bits.load(Relaxed));
        let mut bias = serde_json::Map::new();
        let mut at_bound = Vec::new();
        for id in SensorId::ALL {
            let k = id.index();
            let v: [f64; 3] = std::array::from_fn(|j| {
                f64::from_bits(self.accel_bias_bits[3 * k + j].load(Relaxed))
            });
            if v.iter().all(|x| x.is_finite()) {
                let mg =
                    v.map(|x| (x / imupose_model::filters::STANDARD_GRAVITY * 1e4).round() / 10.0);
                bias.insert(id.name().into(), serde_json::json!(mg));
                if bound.is_finite() && imupose_model::filters::at_accel_bias_bound(&v, bound) {
                    at_bound.push(id.name());
                }
            }
        }
        serde_json::json!({
            "in_model": self.in_model.load(Relaxed),
            "episodes_out_of_model": self.model_episodes.load(Relaxed),
            "frames_out_of_model": self.frames_out_of_model.load(Relaxed),
            "inconsistent_frames": {
                "ankle": self.inconsistent_frames[0].load(Relaxed),
                "knee": self.inconsistent_frames[1].load(Relaxed),
                "hip": self.inconsistent_frames[2].load(Relaxed),
            },
            "accel_bias_mg": if bias.is_empty() { serde_json::Value::Null } else { bias.into() },
            "accel_bias_at_bound": at_bound,
            "innovation_peak": Some(f64::from_bits(self.innovation_peak_bits.load(Relaxed)))
                .filter(|v| v.is_finite())
                .map(|v| (v * 1e4).round() / 1e4),
            "innovation_limit": imupose_pipeline::estimator::MODEL_NIS_MAX,
            "mount_moves": self.mount_moves.load(Relaxed),
            "mount_refits": {
                "tibia": self.mount_refits[0].load(Relaxed),
                "thigh": self.mount_refits[1].load(Relaxed),
                "declined": self.mount_refits[2].load(Relaxed),
            },
            "compass": if self.compass_on.load(Relaxed) {
                let per = |c: &[AtomicU64; 3]| {
                    let mut m = serde_json::Map::new();
                    for (id, v) in SensorId::ALL.iter().zip(c) {
                        m.insert(id.name().into(), v.load(Relaxed).into());
                    }
                    serde_json::Value::Object(m)
                };
                serde_json::json!({
                    "used": per(&self.compass_used),
                    "refused": per(&self.compass_refused),
                })
            } else {
                serde_json::Value::Null
            },
        })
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

    /// The per-sensor block of the `status` stream message (docs/stream.md): state, sample
    /// counts and rate (`rate_hz`, measured by the caller over its status period), and for
    /// live sensors the driver's accounting of every frame (`link`).
    pub fn sensor_status_json(
        &self,
        id: SensorId,
        now_ns: u64,
        stale_after_s: f64,
        rate_hz: f64,
    ) -> serde_json::Value {
        let c = &self.sensors[id.index()];
        let age = self.sensor_age_s(id, now_ns);
        let state = match age {
            None => "absent",
            Some(a) if a <= stale_after_s => "streaming",
            Some(_) => "stale",
        };
        let mut v = serde_json::json!({
            "state": state,
            "samples_in": c.samples_in.load(Relaxed),
            "rate_hz": (rate_hz * 10.0).round() / 10.0,
            "fresh_frames": c.fresh_frames.load(Relaxed),
            "stale_frames": c.stale_frames.load(Relaxed),
            "dropped": c.dropped.load(Relaxed),
            "refused": c.refused.load(Relaxed),
            "reconnects": c.reconnects.load(Relaxed),
            "age_s": age.map(|a| (a * 1000.0).round() / 1000.0),
        });
        if let Some(l) = c.link.get() {
            let k = CounterSnapshot::read(&l.sensor, &l.port);
            let acc = f64::from_bits(c.acceptance_5s_bits.load(Relaxed));
            let r3 = |x: f64| (x * 1000.0).round() / 1000.0;
            v["link"] = serde_json::json!({
                "received": k.received,
                "accepted": k.frames,
                "guard": k.guard.map(|g| g.as_str()),
                "rejected": {
                    "checksum": k.port_checksum_errors,
                    "copies": k.copies_rejects,
                    "framing": k.port_framing_errors,
                    "jump": k.jump_rejects,
                    "range": k.value_rejects,
                    "status": k.bad_frames,
                    "timestamp": k.timestamp_rejects,
                    "unknown_id": k.port_unknown_frames,
                },
                "timestamp_rejects": {
                    "backward": k.ts_backward,
                    "order": k.ts_order,
                    "ahead": k.ts_ahead,
                    "behind": k.ts_behind,
                    "unconfirmed": k.ts_unconfirmed,
                },
                "compass_refused": k.mag_rejects,
                "late_accepted": k.late_accepted,
                "gaps": k.gaps,
                "lost_frames": k.lost_frames,
                "clock_resets": k.clock_resets,
                "disconnects": k.disconnects,
                "interval_ms": r3(k.interval_us / 1000.0),
                "jitter_bound_ms": r3(k.jitter_bound_us / 1000.0),
                "clock_drift_ppm": (k.clock_drift_ppm * 10.0).round() / 10.0,
                "clock_settled": k.clock_settled,
                "acceptance_5s": acc.is_finite().then(|| (acc * 10_000.0).round() / 10_000.0),
                "driver": {
                    "checksum_errors": k.port_checksum_errors,
                    "resyncs": k.port_framing_errors,
                    "skipped_bytes": k.port_skipped_bytes,
                    "connect_failures": k.port_connect_failures,
                    "sensors_on_port": l.sensors_on_port,
                },
            });
        }
        v
    }
}

/// Watches each live sensor's acceptance (accepted / arrived frames over a sliding 5 s
/// window, evaluated once per second) and says when it falls under 95 % and when it
/// recovers. Arrived = frames routed to the sensor plus its share of the port's checksum
/// failures (a dongle's failures cannot be attributed to one sensor).
#[derive(Debug)]
pub struct AcceptanceMonitor {
    /// Per sensor: ring of (received, accepted, port checksum errors) once a second.
    history: [[(u64, u64, u64); ACCEPT_WINDOW + 1]; 3],
    filled: usize,
    next: usize,
    low: [bool; 3],
    last_warned_s: [f64; 3],
}

/// Window of the acceptance check, seconds (one snapshot a second).
pub const ACCEPT_WINDOW: usize = 5;
/// Acceptance under which a warning is sent.
pub const ACCEPT_MIN: f64 = 0.95;
/// Fewest arrived frames in the window for a verdict.
const ACCEPT_MIN_FRAMES: u64 = 50;
/// While a sensor stays low, the warning repeats at most this often, seconds.
const ACCEPT_REPEAT_S: f64 = 30.0;

impl Default for AcceptanceMonitor {
    fn default() -> Self {
        AcceptanceMonitor {
            history: [[(0, 0, 0); ACCEPT_WINDOW + 1]; 3],
            filled: 0,
            next: 0,
            low: [false; 3],
            last_warned_s: [f64::NEG_INFINITY; 3],
        }
    }
}

impl AcceptanceMonitor {
    /// One evaluation (call once a second) at `now_s`: updates each sensor's
    /// `acceptance_5s` and returns the messages to send (warnings and recoveries).
    pub fn tick(&mut self, stats: &Stats, now_s: f64) -> Vec<String> {
        let mut out = Vec::new();
        let slot = self.next;
        for id in SensorId::ALL {
            let Some(l) = stats.sensors[id.index()].link.get() else {
                continue;
            };
            let k = CounterSnapshot::read(&l.sensor, &l.port);
            self.history[id.index()][slot] = (k.received, k.frames, k.port_checksum_errors);
        }
        self.next = (self.next + 1) % (ACCEPT_WINDOW + 1);
        self.filled = (self.filled + 1).min(ACCEPT_WINDOW + 1);
        if self.filled <= ACCEPT_WINDOW {
            return out;
        }
        let oldest = self.next; // the slot about to be overwritten is the oldest
        for id in SensorId::ALL {
            let c = &stats.sensors[id.index()];
            let Some(l) = c.link.get() else {
                continue;
            };
            let (r1, a1, x1) = self.history[id.index()][slot];
            let (r0, a0, x0) = self.history[id.index()][oldest];
            let arrived = (r1 - r0) as f64 + (x1 - x0) as f64 / l.sensors_on_port.max(1) as f64;
            let accepted = (a1 - a0) as f64;
            if arrived < ACCEPT_MIN_FRAMES as f64 {
                c.acceptance_5s_bits.store(f64::NAN.to_bits(), Relaxed);
                continue;
            }
            let ratio = (accepted / arrived).min(1.0);
            c.acceptance_5s_bits.store(ratio.to_bits(), Relaxed);
            let k = id.index();
            if ratio < ACCEPT_MIN {
                if !self.low[k] || now_s - self.last_warned_s[k] >= ACCEPT_REPEAT_S {
                    out.push(format!(
                        "{id}: only {:.1} % of the frames that arrived in the last {ACCEPT_WINDOW} s were accepted ({accepted:.0} of {arrived:.0}); see status sensors.{id}.link",
                        100.0 * ratio
                    ));
                    self.last_warned_s[k] = now_s;
                }
                self.low[k] = true;
            } else if self.low[k] {
                self.low[k] = false;
                out.push(format!(
                    "{id}: acceptance recovered: {:.1} % of the frames of the last {ACCEPT_WINDOW} s accepted",
                    100.0 * ratio
                ));
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn linked(stats: &Stats, id: SensorId) -> DriverLink {
        let l = DriverLink {
            sensor: Arc::default(),
            port: Arc::default(),
            sensors_on_port: 1,
        };
        stats.sensors[id.index()].link.set(l.clone()).unwrap();
        l
    }

    #[test]
    fn status_block_has_the_driver_accounting() {
        let st = Stats::new();
        let v = st.sensor_status_json(SensorId::Tibia, st.now_ns(), 0.25, 88.04);
        assert_eq!(v["state"], "absent");
        assert_eq!(v["rate_hz"], 88.0);
        assert!(v.get("link").is_none(), "no driver: no link block");
        let l = linked(&st, SensorId::Thigh);
        l.sensor.received.store(103, Relaxed);
        l.sensor.frames.store(97, Relaxed);
        l.sensor.timestamp_rejects.store(2, Relaxed);
        l.sensor.ts_ahead.store(2, Relaxed);
        l.sensor.value_rejects.store(1, Relaxed);
        l.sensor.jump_rejects.store(3, Relaxed);
        l.sensor.copies_rejects.store(4, Relaxed);
        l.sensor.mag_rejects.store(6, Relaxed);
        l.port.checksum_errors.store(5, Relaxed);
        let v = st.sensor_status_json(SensorId::Thigh, st.now_ns(), 0.25, 0.0);
        let link = &v["link"];
        assert_eq!(link["received"], 103);
        assert_eq!(link["accepted"], 97);
        assert_eq!(link["rejected"]["timestamp"], 2);
        assert_eq!(link["rejected"]["range"], 1);
        assert_eq!(link["rejected"]["jump"], 3);
        assert_eq!(link["rejected"]["copies"], 4);
        assert_eq!(link["compass_refused"], 6);
        assert!(link["guard"].is_null(), "not configured yet");
        l.sensor.guard.store(2, Relaxed);
        let v = st.sensor_status_json(SensorId::Thigh, st.now_ns(), 0.25, 0.0);
        assert_eq!(v["link"]["guard"], "neighbours");
        l.sensor.guard.store(1, Relaxed);
        let v = st.sensor_status_json(SensorId::Thigh, st.now_ns(), 0.25, 0.0);
        assert_eq!(v["link"]["guard"], "copies");
        assert_eq!(link["rejected"]["checksum"], 5);
        assert_eq!(link["timestamp_rejects"]["ahead"], 2);
        assert_eq!(link["driver"]["checksum_errors"], 5);
        assert!(link["acceptance_5s"].is_null());
    }

    #[test]
    fn acceptance_warning_is_rate_limited_and_recovers() {
        let st = Stats::new();
        let l = linked(&st, SensorId::Back);
        let mut m = AcceptanceMonitor::default();
        let (mut rx, mut acc) = (0u64, 0u64);
        let mut msgs = Vec::new();
        let mut step = |m: &mut AcceptanceMonitor, t: f64, arrive: u64, take: u64| {
            rx += arrive;
            acc += take;
            l.sensor.received.store(rx, Relaxed);
            l.sensor.frames.store(acc, Relaxed);
            m.tick(&st, t)
        };
        for t in 0..10 {
            msgs.extend(step(&mut m, f64::from(t), 100, 100));
        }
        assert!(msgs.is_empty());
        let acc_now = f64::from_bits(st.sensors[2].acceptance_5s_bits.load(Relaxed));
        assert_eq!(acc_now, 1.0);
        // Half the frames refused for 20 s: one warning (then repeated after 30 s only).
        for t in 10..30 {
            msgs.extend(step(&mut m, f64::from(t), 100, 50));
        }
        assert_eq!(msgs.len(), 1, "{msgs:?}");
        assert!(
            msgs[0].contains("back") && msgs[0].contains("%"),
            "{msgs:?}"
        );
        for t in 30..45 {
            msgs.extend(step(&mut m, f64::from(t), 100, 50));
        }
        assert_eq!(msgs.len(), 2, "repeated once after 30 s: {msgs:?}");
        for t in 45..55 {
            msgs.extend(step(&mut m, f64::from(t), 100, 100));
        }
        assert_eq!(msgs.len(), 3, "{msgs:?}");
        assert!(msgs[2].contains("recovered"));
        // A port's checksum failures count as arrived frames.
        for t in 55..65 {
            l.port.checksum_errors.fetch_add(20, Relaxed);
            msgs.extend(step(&mut m, f64::from(t), 100, 100));
        }
        assert_eq!(msgs.len(), 4, "{msgs:?}");
        assert!(msgs[3].contains("only"), "{msgs:?}");
        let a = f64::from_bits(st.sensors[2].acceptance_5s_bits.load(Relaxed));
        assert!((a - 100.0 / 120.0).abs() < 1e-9, "{a}");
    }

    #[test]
    fn estimator_block_reports_biases_in_mg_and_those_at_the_bound() {
        let st = Stats::new();
        let e = st.estimator_json();
        assert!(
            e["accel_bias_mg"].is_null(),
            "unknown before the estimator reports: {e}"
        );
        assert_eq!(e["in_model"], true);
        assert_eq!(e["inconsistent_frames"]["knee"], 0, "{e}");
        let g = imupose_model::filters::STANDARD_GRAVITY;
        let bound = 0.1 * g;
        st.set_accel_bias(
            &[
                [0.0105 * g, -0.002 * g, 0.0],
                [bound, 0.0, 0.0],
                [0.0, 0.0, -0.05 * g],
            ],
            bound,
        );
        let e = st.estimator_json();
        assert_eq!(
            e["accel_bias_mg"]["tibia"],
            serde_json::json!([10.5, -2.0, 0.0]),
            "{e}"
        );
        assert_eq!(e["accel_bias_mg"]["back"][2], -50.0, "{e}");
        assert_eq!(
            e["accel_bias_at_bound"],
            serde_json::json!(["thigh"]),
            "{e}"
        );
        assert!(e["innovation_peak"].is_null(), "{e}");
        st.set_innovation_peak(0.012_34);
        let e = st.estimator_json();
        assert_eq!(e["innovation_peak"], 0.0123, "{e}");
        assert_eq!(
            e["innovation_limit"],
            imupose_pipeline::estimator::MODEL_NIS_MAX,
            "{e}"
        );
    }
}
