//! Serial driver for YEI 3-Space **2.x** sensors: wired USB sensors (one per port) and
//! wireless sensors behind a dongle (several per port, addressed by logical id).
//!
//! # Use
//!
//! ```no_run
//! use imupose_threespace::driver::*;
//!
//! #[derive(Clone)]
//! struct Print;
//! impl SampleSink for Print {
//!     fn sample(&mut self, s: DriverSample) {
//!         println!("{} {:.6} s gyro {:?} rad/s", s.sample.sensor, s.sample.time_s, s.sample.gyro);
//!     }
//!     fn event(&mut self, e: DriverEvent) {
//!         eprintln!("{e:?}");
//!     }
//! }
//!
//! let config = DriverConfig {
//!     dongles: vec![DongleConfig {
//!         port: "/dev/ttyACM0".into(),
//!         sensors: vec![
//!             DongleSensor { role: SensorId::Tibia, matcher: SensorMatch::LogicalId(0) },
//!             DongleSensor { role: SensorId::Thigh, matcher: SensorMatch::Serial(0x1000_0A02) },
//!         ],
//!     }],
//!     ..Default::default()
//! };
//! // Or `let (sink, rx) = channel(4096);` to receive the samples on another thread.
//! let handle = Driver::start(config, Print).expect("valid configuration");
//! std::thread::sleep(std::time::Duration::from_secs(5));
//! println!("{:?}", handle.counters(SensorId::Tibia));
//! handle.stop(); // stops streaming, joins the reader threads
//! ```
//!
//! # Threads, not tokio-serial
//!
//! Every port gets **one blocking reader thread** using `serialport` with a short read
//! timeout ([`DriverConfig::read_timeout`], default 10 ms). The thread owns the port, the
//! codec's decoder, and the per-sensor clock estimators; samples go straight from it to the
//! caller's [`SampleSink`]. Reasons: tokio-serial's open bug #56 is that it never notices an
//! unplugged adapter (an unplugged CDC-ACM device often produces no error at all, only
//! silence or `Ok(0)`), whereas a blocking read with a timeout gives the thread a tick at
//! least every 10 ms to check silence, stop requests and re-arming; there is no executor
//! between the byte and the sample (lower, steadier latency); and the thread's work is
//! allocation-free in steady state.
//!
//! # Connect sequence (protocol doc §9, §10)
//!
//! Wired: `F7 56` stop a stale stream, settle 50 ms while draining, flush; `F7 DF` firmware
//! version (12 B), `F7 E6` hardware version (32 B, device type = `s[4..len-8].trim()`,
//! must not be `DNG`), `F7 ED` serial number (checked against the config when it names
//! one), `F7 DD 4F` wired header = status, timestamp, echo, checksum, length and `F7 DE`
//! read back; then with header replies: `F9 74 01` axis directions (read back with `F9 8F`),
//! `F9 50` slots = all corrected 0x25 + corrected gyro 0x26 + corrected accelerometer 0x27
//! (read back with `F9 51`; a sensor that refuses them or reads back other slots gets
//! 0x26 + 0x27 and the neighbour test instead: [`Guard`]), `F9 52` timing (interval,
//! forever, no delay), `F9 55` start.
//!
//! Dongle: `F7 56` to the dongle, the pairing table `F7 D0 lid` for lids 0..14, `F8 lid 56`
//! to every paired lid, settle and flush; `F7 DF`, `F7 E6` (must be `DNG`), `F7 ED`;
//! `F7 DD 5F` and `F7 DB 5F` (wired and wireless headers = 0x4F plus logical id) read back
//! with `F7 DE`/`F7 DC`; `F9 B0 01` auto-flush; then per configured sensor (found by logical
//! id or by serial number in the pairing table) `FA lid ED` serial, `FA lid 74 01`,
//! `FA lid 50`, `FA lid 51`, `FA lid 52`, `FA lid 55`.
//!
//! # Units and axes
//!
//! `DriverSample::sample.gyro` is the corrected gyro in rad/s; `DriverSample::sample.accel`
//! is the corrected accelerometer converted from g to m/s² specific force (× 9.80665: a
//! sensor at rest reads +9.81 m/s² along the axis pointing up). Both are in the **driver's
//! sensor frame**, which is right-handed: at connect the driver sets the axis directions
//! with `0x74` to [`DriverConfig::axis_directions`] (default `0x01`, order XZY, no negation)
//! and verifies it with `0x8F`, so the sensor itself outputs
//!
//! | driver axis | sensor's natural axis (case marking) |
//! |---|---|
//! | x | +X |
//! | y | +Z |
//! | z | +Y (normal of the label face) |
//!
//! The factory (natural) X, Y, Z triad of 2.x sensors is left-handed; exchanging two of its
//! axes makes it right-handed. No remapping is done in the driver: the data arrive already
//! in this frame (see `docs/sensor-axes.md`).
//!
//! # Time
//!
//! Sensor timestamps (u32 µs, header field) are unwrapped to u64 µs
//! ([`DriverSample::sensor_time_us`]) and mapped onto the host's monotonic clock as seconds
//! since the driver-wide epoch ([`DriverHandle::epoch`]) by a per-sensor lower-envelope
//! offset/drift estimate ([`crate::clock`]).
//!
//! # Faults
//!
//! A read returning `Ok(0)`, an I/O error other than a timeout (EIO, ENXIO, hang-up), or
//! no valid frame for [`DriverConfig::silence_timeout`] (200 ms) while streaming is a
//! disconnect: it is reported as [`DriverEvent::Disconnected`], the port is closed and
//! reopened by its path at once. While the path does not exist (the device is unplugged),
//! the thread waits for its node to reappear (inotify on its directory, checked at least
//! every 50 ms: [`wait_for_node`]) and reopens it at once, within milliseconds of the
//! replug; while the path is there but opening or configuring fails, it retries with
//! exponential backoff (100 ms doubling to 2 s; each failure is a
//! [`DriverEvent::ConnectFailed`]; a session that configured but never delivered a frame
//! counts as a failure too), and is then reconfigured and streaming again. Stale data never leak across sessions: each session
//! starts a fresh decoder, timestamp gate (anchor, unwrapping, clock estimate). On a dongle, one silent sensor (the others still streaming) is reported
//! as [`DriverEvent::SensorSilent`] and re-armed (slots, timing, start) with backoff.
//! Corrupt bytes, short reads and lost frames are counted ([`CounterSnapshot`]) and never
//! decoded into samples: the codec's decoder resynchronises byte-wise and checks the payload
//! checksum, and the driver also checks status, logical id, payload length, value range and
//! that the header timestamp moves forward and agrees with the frame's arrival under the
//! sensor's clock estimate ([`TimestampGate`]; no streaming grid is assumed), since the 2.x
//! checksum does not cover the header. Since the 8-bit checksum lets a pair of flipped bits
//! through (one 0→1 and one 1→0 at the same bit position of two bytes), gyro and
//! accelerometer are streamed twice (0x25 and 0x26/0x27) and a frame is taken only when
//! both copies are bit-identical ([`Guard::Copies`]; else `copies_rejects`); each frame is
//! also held until the next one and refused when a value jumps from its neighbours the way
//! a flipped bit makes it jump ([`JumpCheck`], module `values`; one frame of latency): under
//! copies only the sign and exponent flips that pass both copies are looked for, under
//! [`Guard::Neighbours`] (a sensor without usable copies) every cancelling pair. Every
//! frame a sensor receives is either accepted or counted under one reason: `received =
//! frames + bad_frames + value_rejects + copies_rejects + timestamp_rejects + jump_rejects +
//! held` (held: at most a few frames waiting in the gate, and one in the neighbour test).

mod channel;
mod gate;
mod node;
mod port;
mod session;
mod stream;
#[cfg(test)]
mod test_rng;
mod values;

#[cfg(test)]
mod fake_tests;

pub use channel::{ChannelSink, DriverReceiver, channel};
pub use gate::{Accepted, GateConfig, GateCounts, GateOutcome, TimestampGate, TsReject};
pub use node::{NODE_POLL, node_absent, wait_for_node};
pub use port::{BAUD, Port, ReadOutcome};
pub use stream::{
    APART_BITS, APART_MAX, APART_WINDOW, COPIES_PAYLOAD_LEN, Guard, MAX_ACCEL_G, MAX_GYRO_RAD_S,
    MAX_MAG_GAUSS, MICROTESLA_PER_GAUSS, STANDARD_GRAVITY, STREAM_PAYLOAD_LEN, StreamProcessor,
    StreamSensor,
};
pub use values::{
    Explain, FLOOR_G, FLOOR_RAD_S, FRESH_US, HOLD_MAX_US, JumpCheck, JumpCounts, JumpVerdict,
    VALUES, bit7_explains, flip_explains,
};

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

pub use imupose_types::ImuSample;

use crate::clock::ClockConfig;
use crate::codec::MAX_LOGICAL_IDS;

/// The body segment a sensor sits on (the contract's sensor names, shared with the rest
/// of imupose: `imupose_types::SensorId`).
pub use imupose_types::SensorId;

/// Former name of [`SensorId`], kept so that code written against it still builds.
pub type SensorRole = SensorId;

/// How a wireless sensor is found behind a dongle.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SensorMatch {
    /// By logical id (0..=14) in the dongle's pairing table.
    LogicalId(u8),
    /// By serial number, looked up in the dongle's pairing table (0xD0).
    Serial(u32),
}

/// A wired sensor: one per port.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct WiredSensor {
    /// Segment.
    pub role: SensorId,
    /// Stable port path, e.g. `/dev/serial/by-id/usb-YEI_...-if00` (reopened by this path).
    pub port: PathBuf,
    /// When set, the sensor on the port must have this serial number (else the connect
    /// fails and is retried).
    pub serial: Option<u32>,
}

/// A wireless sensor behind a dongle.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct DongleSensor {
    /// Segment.
    pub role: SensorId,
    /// Logical id or serial number.
    pub matcher: SensorMatch,
}

/// A dongle and the sensors to stream through it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct DongleConfig {
    /// Stable port path of the dongle.
    pub port: PathBuf,
    /// Sensors paired with it.
    pub sensors: Vec<DongleSensor>,
}

/// Driver configuration. `Default` gives no ports and the documented timings.
#[derive(Clone, Debug)]
pub struct DriverConfig {
    /// Wired sensors.
    pub wired: Vec<WiredSensor>,
    /// Dongles.
    pub dongles: Vec<DongleConfig>,
    /// Streaming interval, µs (default 5000 = 200 Hz; 1000..=1_000_000).
    pub interval_us: u32,
    /// Axis-directions byte sent with 0x74 (default 0x01: right-handed, see module doc).
    pub axis_directions: u8,
    /// Clock estimator tuning.
    pub clock: ClockConfig,
    /// Longest a single read blocks (default 10 ms).
    pub read_timeout: Duration,
    /// No valid frame for this long while streaming is a disconnect (default 200 ms; never
    /// less than 2.5 streaming intervals).
    pub silence_timeout: Duration,
    /// Time to wait for one command reply (default 300 ms).
    pub command_timeout: Duration,
    /// Attempts per command during connect (default 3).
    pub command_attempts: u32,
    /// Settle time after stop streaming, while draining the stale stream (default 50 ms).
    pub settle: Duration,
    /// First reconnect delay (default 100 ms); doubles on each failure.
    pub backoff_initial: Duration,
    /// Largest reconnect delay (default 2 s).
    pub backoff_max: Duration,
    /// Margin of the timestamp gate's arrival agreement, µs (default 1000): how far ahead
    /// of the clock estimate a frame may arrive, and what is added to the learned jitter
    /// bound ([`GateConfig::margin_us`]).
    pub timestamp_tolerance_us: f64,
    /// Epoch of the samples' times ([`DriverSample::sample`]'s `time_s`); `None` = the
    /// instant [`Driver::start`] runs.
    pub epoch: Option<Instant>,
    /// `SCHED_FIFO` priority (1..=99) of the reader threads; 0 (default) = normal
    /// scheduling. Falls back to a negative nice value when not permitted
    /// ([`crate::rt::raise_current_thread`]); the outcome is a [`DriverEvent::Scheduling`].
    pub realtime_priority: u8,
}

impl Default for DriverConfig {
    fn default() -> Self {
        DriverConfig {
            wired: Vec::new(),
            dongles: Vec::new(),
            interval_us: 5000,
            axis_directions: 0x01,
            clock: ClockConfig::default(),
            read_timeout: Duration::from_millis(10),
            silence_timeout: Duration::from_millis(200),
            command_timeout: Duration::from_millis(300),
            command_attempts: 3,
            settle: Duration::from_millis(50),
            backoff_initial: Duration::from_millis(100),
            backoff_max: Duration::from_secs(2),
            timestamp_tolerance_us: 1000.0,
            epoch: None,
            realtime_priority: 0,
        }
    }
}

impl DriverConfig {
    /// Checks the configuration: at least one sensor, each role once, logical ids in
    /// range and unique per dongle, timings sane.
    pub fn validate(&self) -> Result<(), DriverError> {
        let mut seen = Vec::new();
        let mut roles = |r: SensorId| {
            if seen.contains(&r) {
                Err(DriverError::Config(format!("sensor {r} configured twice")))
            } else {
                seen.push(r);
                Ok(())
            }
        };
        for w in &self.wired {
            roles(w.role)?;
        }
        for d in &self.dongles {
            if d.sensors.is_empty() {
                return Err(DriverError::Config(format!(
                    "dongle {} has no sensors",
                    d.port.display()
                )));
            }
            let mut lids = Vec::new();
            let mut serials = Vec::new();
            for s in &d.sensors {
                roles(s.role)?;
                if let SensorMatch::LogicalId(l) = s.matcher {
                    if l >= MAX_LOGICAL_IDS {
                        return Err(DriverError::Config(format!(
                            "sensor {}: logical id {l} out of range 0..=14",
                            s.role
                        )));
                    }
                    if lids.contains(&l) {
                        return Err(DriverError::Config(format!(
                            "dongle {}: logical id {l} used twice",
                            d.port.display()
                        )));
                    }
                    lids.push(l);
                }
                if let SensorMatch::Serial(sn) = s.matcher {
                    if serials.contains(&sn) {
                        return Err(DriverError::Config(format!(
                            "dongle {}: serial number {sn:08X} used twice",
                            d.port.display()
                        )));
                    }
                    serials.push(sn);
                }
            }
        }
        let mut ports: Vec<&std::path::Path> = Vec::new();
        for p in self
            .wired
            .iter()
            .map(|w| w.port.as_path())
            .chain(self.dongles.iter().map(|d| d.port.as_path()))
        {
            if ports.contains(&p) {
                return Err(DriverError::Config(format!(
                    "port {} is configured twice (one device per port)",
                    p.display()
                )));
            }
            ports.push(p);
        }
        if self.wired.is_empty() && self.dongles.is_empty() {
            return Err(DriverError::Config("no sensors configured".into()));
        }
        if !(1000..=1_000_000).contains(&self.interval_us) {
            return Err(DriverError::Config(format!(
                "streaming interval {} µs out of range 1000..=1000000",
                self.interval_us
            )));
        }
        if self.read_timeout.is_zero() || self.silence_timeout <= self.read_timeout {
            return Err(DriverError::Config(
                "silence timeout must exceed a nonzero read timeout".into(),
            ));
        }
        Ok(())
    }
}

/// Errors of the driver's API (the reader threads never fail: they report events and
/// retry).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DriverError {
    /// The configuration is invalid.
    #[error("driver configuration: {0}")]
    Config(String),
    /// A reader thread could not be spawned.
    #[error("cannot spawn a reader thread: {0}")]
    Spawn(String),
}

/// One decoded sample: the [`ImuSample`] the estimator takes, plus the driver's own
/// metadata.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DriverSample {
    /// The sample: sensor, host monotonic time in seconds since the driver's epoch (mapped
    /// from the sensor clock; aligned across sensors), corrected angular rate (rad/s) and
    /// corrected specific force (m/s²), both in the driver sensor frame.
    pub sample: ImuSample,
    /// Sensor timestamp, µs, unwrapped (restarts when the sensor's clock is reset).
    pub sensor_time_us: u64,
    /// When the read that completed the frame returned.
    pub arrival: Instant,
}

/// Something that happened to a port or sensor.
#[derive(Clone, Debug, PartialEq)]
pub enum DriverEvent {
    /// A sensor is configured and streaming.
    Connected {
        /// Segment.
        role: SensorId,
        /// Port path.
        port: PathBuf,
        /// Serial number.
        serial: u32,
        /// Logical id on the dongle (None when wired).
        lid: Option<u8>,
        /// Firmware version string of the device on the port.
        firmware: String,
        /// Device type (`USB`, `WL`, ...) of the sensor.
        device_type: String,
        /// How its frames are guarded (the slots it accepted).
        guard: Guard,
    },
    /// A sensor streams without the copies ([`Guard::Neighbours`]): it refused the 3-slot
    /// set, read back other slots, or its copies came from different samples. Said once
    /// per session.
    GuardFallback {
        /// Segment.
        role: SensorId,
        /// Why.
        reason: String,
    },
    /// Opening or configuring the port failed; retried after `retry_in` (zero: the port's
    /// node is absent, retried as soon as it reappears).
    ConnectFailed {
        /// Port path.
        port: PathBuf,
        /// What went wrong.
        error: String,
        /// Delay before the next attempt.
        retry_in: Duration,
    },
    /// A sensor's stream stopped (unplug, I/O error or silence); the port is being reopened.
    Disconnected {
        /// Segment.
        role: SensorId,
        /// Port path.
        port: PathBuf,
        /// Why.
        reason: String,
        /// Time since the last valid frame of the port when the loss was noticed.
        since_last_frame: Duration,
    },
    /// A wireless sensor could not be configured at connect (off, out of range, not
    /// paired) while others on its dongle stream; it is re-armed with backoff like a
    /// silent one (when its logical id is known) and reported as resumed when it streams.
    SensorMissing {
        /// Segment.
        role: SensorId,
        /// Dongle port path.
        port: PathBuf,
        /// Logical id, if known.
        lid: Option<u8>,
        /// What failed.
        error: String,
    },
    /// A wireless sensor fell silent while its dongle is still streaming others.
    SensorSilent {
        /// Segment.
        role: SensorId,
        /// Time since its last frame.
        since_last_frame: Duration,
    },
    /// A silent wireless sensor streams again.
    SensorResumed {
        /// Segment.
        role: SensorId,
    },
    /// A reader thread's scheduling, once at its start when a priority was asked.
    Scheduling {
        /// Port path.
        port: PathBuf,
        /// What the thread got.
        outcome: crate::rt::Scheduling,
    },
    /// The sensor's clock jumped; its clock estimate restarted.
    ClockReset {
        /// Segment.
        role: SensorId,
        /// Why.
        reason: String,
    },
}

/// Receives samples and events on a reader thread. Keep it fast: it runs between reads.
pub trait SampleSink: Send {
    /// A decoded sample.
    fn sample(&mut self, s: DriverSample);
    /// An event (rare; may allocate).
    fn event(&mut self, e: DriverEvent);
}

impl SampleSink for Box<dyn SampleSink> {
    fn sample(&mut self, s: DriverSample) {
        (**self).sample(s)
    }
    fn event(&mut self, e: DriverEvent) {
        (**self).event(e)
    }
}

/// Per-sensor counters (atomics, readable from any thread).
///
/// Accounting: every streamed frame routed to the sensor (by logical id on a dongle) is
/// `received`; it is then either accepted (`frames`) or refused under exactly one of
/// `bad_frames`, `value_rejects`, `copies_rejects`, `timestamp_rejects` (split into the
/// `ts_*` reasons), `jump_rejects`, or still held by the timestamp gate (at most 4 frames) or the neighbour
/// test (at most 1 frame, for at most 30 ms). Frames lost on the link, or whose
/// checksum failed, never reach a sensor: see [`PortCounters`] and `lost_frames`.
#[derive(Debug, Default)]
pub struct SensorCounters {
    /// Streamed frames routed to this sensor (valid checksum and framing).
    pub received: AtomicU64,
    /// Samples delivered (frames accepted).
    pub frames: AtomicU64,
    /// Steps between accepted timestamps longer than 1.5 typical steps.
    pub gaps: AtomicU64,
    /// Frames inferred missing inside those gaps (from the timestamps).
    pub lost_frames: AtomicU64,
    /// Frames refused for their timestamp (sum of the `ts_*` reasons).
    pub timestamp_rejects: AtomicU64,
    /// Timestamp refused: not forward of the last accepted one.
    pub ts_backward: AtomicU64,
    /// Timestamp refused: not below the next frame's in the same read.
    pub ts_order: AtomicU64,
    /// Timestamp refused: ahead of its arrival under the clock estimate.
    pub ts_ahead: AtomicU64,
    /// Timestamp refused: behind its arrival by more than the jitter bound, after a gap.
    pub ts_behind: AtomicU64,
    /// Timestamp refused before anchoring: did not agree with its neighbours.
    pub ts_unconfirmed: AtomicU64,
    /// Frames accepted although later than the jitter bound (no gap before them).
    pub late_accepted: AtomicU64,
    /// Frames dropped for non-finite or out-of-range values.
    pub value_rejects: AtomicU64,
    /// Frames dropped because a value jumped from its neighbours in time the way a
    /// corrupted bit makes it jump (a checksum-cancelling bit pair; `driver::values`).
    pub jump_rejects: AtomicU64,
    /// Frames dropped because the two copies of gyro and accelerometer (slots 0x25 and
    /// 0x26/0x27) were not bit-identical ([`Guard::Copies`]).
    pub copies_rejects: AtomicU64,
    /// Frames whose compass reading was left out (non-finite or beyond [`MAX_MAG_GAUSS`])
    /// while their gyro and accelerometer passed the copies and the range check (and went
    /// on to the timestamp check).
    pub mag_rejects: AtomicU64,
    /// How the sensor's frames are guarded: 0 not configured yet, then
    /// [`Guard::from_code`] (1 copies, 2 neighbours).
    pub guard: AtomicU64,
    /// Frames dropped for a failure status or wrong payload length.
    pub bad_frames: AtomicU64,
    /// Times the gate re-anchored (clock resets plus chains of late frames).
    pub relocks: AtomicU64,
    /// Times the sensor's clock jumped and its estimate restarted.
    pub clock_resets: AtomicU64,
    /// Streaming sessions after the first (reconnects).
    pub reconnects: AtomicU64,
    /// Disconnects noticed (unplug, error, silence).
    pub disconnects: AtomicU64,
    /// 1 while streaming, 0 otherwise.
    pub streaming: AtomicU64,
    /// Current clock estimate: drift of the host clock against the sensor's, ppm, as
    /// `f64::to_bits` (0.0 before the first sample).
    pub clock_drift_ppm_bits: AtomicU64,
    /// 1 once the clock estimate has fitted the drift ([`ClockEstimator::settled`]).
    ///
    /// [`ClockEstimator::settled`]: crate::clock::ClockEstimator::settled
    pub clock_settled: AtomicU64,
    /// Typical step between accepted timestamps (the interval the sensor actually
    /// delivers), µs, as `f64::to_bits`.
    pub interval_us_bits: AtomicU64,
    /// The timestamp gate's current jitter bound, µs, as `f64::to_bits`.
    pub jitter_bound_us_bits: AtomicU64,
}

/// Per-port counters (decoder errors cannot be attributed to one sensor on a dongle).
#[derive(Debug, Default)]
pub struct PortCounters {
    /// Frames whose payload checksum failed.
    pub checksum_errors: AtomicU64,
    /// Losses of sync (runs of skipped bytes).
    pub framing_errors: AtomicU64,
    /// Bytes skipped while resynchronising.
    pub skipped_bytes: AtomicU64,
    /// Valid frames for a logical id no configured sensor has.
    pub unknown_frames: AtomicU64,
    /// Failed open/connect attempts.
    pub connect_failures: AtomicU64,
}

/// A copy of one sensor's counters plus its port's.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct CounterSnapshot {
    /// See [`SensorCounters::received`].
    pub received: u64,
    /// See [`SensorCounters::frames`].
    pub frames: u64,
    /// See [`SensorCounters::gaps`].
    pub gaps: u64,
    /// See [`SensorCounters::lost_frames`].
    pub lost_frames: u64,
    /// See [`SensorCounters::timestamp_rejects`].
    pub timestamp_rejects: u64,
    /// See [`SensorCounters::ts_backward`].
    pub ts_backward: u64,
    /// See [`SensorCounters::ts_order`].
    pub ts_order: u64,
    /// See [`SensorCounters::ts_ahead`].
    pub ts_ahead: u64,
    /// See [`SensorCounters::ts_behind`].
    pub ts_behind: u64,
    /// See [`SensorCounters::ts_unconfirmed`].
    pub ts_unconfirmed: u64,
    /// See [`SensorCounters::late_accepted`].
    pub late_accepted: u64,
    /// See [`SensorCounters::value_rejects`].
    pub value_rejects: u64,
    /// See [`SensorCounters::jump_rejects`].
    pub jump_rejects: u64,
    /// See [`SensorCounters::copies_rejects`].
    pub copies_rejects: u64,
    /// See [`SensorCounters::mag_rejects`].
    pub mag_rejects: u64,
    /// See [`SensorCounters::guard`] (None before the first connect).
    pub guard: Option<Guard>,
    /// See [`SensorCounters::bad_frames`].
    pub bad_frames: u64,
    /// See [`SensorCounters::relocks`].
    pub relocks: u64,
    /// See [`SensorCounters::clock_resets`].
    pub clock_resets: u64,
    /// See [`SensorCounters::reconnects`].
    pub reconnects: u64,
    /// See [`SensorCounters::disconnects`].
    pub disconnects: u64,
    /// True while streaming.
    pub streaming: bool,
    /// Clock estimate: host-vs-sensor drift, ppm.
    pub clock_drift_ppm: f64,
    /// True once the clock estimate has fitted the drift.
    pub clock_settled: bool,
    /// Typical step between accepted timestamps, µs (0 before any).
    pub interval_us: f64,
    /// The timestamp gate's jitter bound, µs.
    pub jitter_bound_us: f64,
    /// Port: see [`PortCounters::checksum_errors`].
    pub port_checksum_errors: u64,
    /// Port: see [`PortCounters::framing_errors`].
    pub port_framing_errors: u64,
    /// Port: see [`PortCounters::skipped_bytes`].
    pub port_skipped_bytes: u64,
    /// Port: see [`PortCounters::unknown_frames`].
    pub port_unknown_frames: u64,
    /// Port: see [`PortCounters::connect_failures`].
    pub port_connect_failures: u64,
}

impl CounterSnapshot {
    /// Reads `s` and `p` (each value atomically; the set is not one instant).
    pub fn read(s: &SensorCounters, p: &PortCounters) -> Self {
        let l = |a: &AtomicU64| a.load(Ordering::Relaxed);
        CounterSnapshot {
            received: l(&s.received),
            frames: l(&s.frames),
            gaps: l(&s.gaps),
            lost_frames: l(&s.lost_frames),
            timestamp_rejects: l(&s.timestamp_rejects),
            ts_backward: l(&s.ts_backward),
            ts_order: l(&s.ts_order),
            ts_ahead: l(&s.ts_ahead),
            ts_behind: l(&s.ts_behind),
            ts_unconfirmed: l(&s.ts_unconfirmed),
            late_accepted: l(&s.late_accepted),
            value_rejects: l(&s.value_rejects),
            jump_rejects: l(&s.jump_rejects),
            copies_rejects: l(&s.copies_rejects),
            mag_rejects: l(&s.mag_rejects),
            guard: Guard::from_code(l(&s.guard)),
            bad_frames: l(&s.bad_frames),
            relocks: l(&s.relocks),
            clock_resets: l(&s.clock_resets),
            reconnects: l(&s.reconnects),
            disconnects: l(&s.disconnects),
            streaming: l(&s.streaming) != 0,
            clock_drift_ppm: f64::from_bits(l(&s.clock_drift_ppm_bits)),
            clock_settled: l(&s.clock_settled) != 0,
            interval_us: f64::from_bits(l(&s.interval_us_bits)),
            jitter_bound_us: f64::from_bits(l(&s.jitter_bound_us_bits)),
            port_checksum_errors: l(&p.checksum_errors),
            port_framing_errors: l(&p.framing_errors),
            port_skipped_bytes: l(&p.skipped_bytes),
            port_unknown_frames: l(&p.unknown_frames),
            port_connect_failures: l(&p.connect_failures),
        }
    }
}

/// Entry point: [`Driver::start`].
pub struct Driver;

impl Driver {
    /// Validates `config` and starts one reader thread per port; each thread gets a clone
    /// of `sink`.
    pub fn start<S: SampleSink + Clone + 'static>(
        config: DriverConfig,
        sink: S,
    ) -> Result<DriverHandle, DriverError> {
        Self::start_with(config, |_| Box::new(sink.clone()))
    }

    /// Like [`Driver::start`], with one sink per port made by `make_sink` (called with the
    /// port's path).
    pub fn start_with(
        config: DriverConfig,
        mut make_sink: impl FnMut(&std::path::Path) -> Box<dyn SampleSink>,
    ) -> Result<DriverHandle, DriverError> {
        config.validate()?;
        let epoch = config.epoch.unwrap_or_else(Instant::now);
        let stop = Arc::new(AtomicBool::new(false));
        let cfg = Arc::new(config);
        let mut threads = Vec::new();
        let mut counters = Vec::new();
        let mut jobs = Vec::new();
        for w in &cfg.wired {
            jobs.push(session::PortJob::Wired(w.clone()));
        }
        for d in &cfg.dongles {
            jobs.push(session::PortJob::Dongle(d.clone()));
        }
        for job in jobs {
            let port_counters = Arc::new(PortCounters::default());
            let sensors: Vec<(SensorId, Arc<SensorCounters>)> = job
                .roles()
                .into_iter()
                .map(|r| (r, Arc::new(SensorCounters::default())))
                .collect();
            for (r, c) in &sensors {
                counters.push((*r, c.clone(), port_counters.clone()));
            }
            let sink = make_sink(job.path());
            let worker = session::Worker::new(
                cfg.clone(),
                job,
                sink,
                stop.clone(),
                port_counters,
                sensors,
                epoch,
            );
            let name = format!("imu-{}", worker.thread_name());
            let h = std::thread::Builder::new()
                .name(name)
                .spawn(move || worker.run());
            match h {
                Ok(h) => threads.push(h),
                Err(e) => {
                    stop.store(true, Ordering::SeqCst);
                    for t in threads {
                        let _ = t.join();
                    }
                    return Err(DriverError::Spawn(e.to_string()));
                }
            }
        }
        Ok(DriverHandle {
            stop,
            threads,
            counters,
            epoch,
        })
    }
}

/// Running driver: counters, epoch, and stop. Dropping it stops and joins the threads.
pub struct DriverHandle {
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
    counters: Vec<(SensorId, Arc<SensorCounters>, Arc<PortCounters>)>,
    epoch: Instant,
}

impl DriverHandle {
    /// The instant `host_time_s = 0` refers to.
    pub fn epoch(&self) -> Instant {
        self.epoch
    }

    /// Counters of one sensor, None when it is not configured.
    pub fn counters(&self, role: SensorId) -> Option<CounterSnapshot> {
        self.counters
            .iter()
            .find(|(r, _, _)| *r == role)
            .map(|(_, s, p)| CounterSnapshot::read(s, p))
    }

    /// The live counters of every configured sensor (shared atomics, for a monitor that
    /// reads them without going through the handle).
    pub fn counter_handles(&self) -> Vec<(SensorRole, Arc<SensorCounters>, Arc<PortCounters>)> {
        self.counters.clone()
    }

    /// Counters of every configured sensor.
    pub fn all_counters(&self) -> Vec<(SensorId, CounterSnapshot)> {
        self.counters
            .iter()
            .map(|(r, s, p)| (*r, CounterSnapshot::read(s, p)))
            .collect()
    }

    /// Asks the threads to stop streaming and exit, and joins them (within about one read
    /// timeout plus one command).
    pub fn stop(mut self) {
        self.stop_and_join();
    }

    fn stop_and_join(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

impl Drop for DriverHandle {
    fn drop(&mut self) {
        self.stop_and_join();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn config_validation_catches_mistakes() {
        let w = |r, p: &str| WiredSensor {
            role: r,
            port: p.into(),
            serial: None,
        };
        let mut c = DriverConfig::default();
        assert!(c.validate().is_err(), "empty");
        c.wired = vec![w(SensorId::Tibia, "/a"), w(SensorId::Tibia, "/b")];
        assert!(c.validate().unwrap_err().to_string().contains("twice"));
        c.wired = vec![w(SensorId::Tibia, "/a")];
        assert!(c.validate().is_ok());
        c.dongles = vec![DongleConfig {
            port: "/d".into(),
            sensors: vec![DongleSensor {
                role: SensorId::Thigh,
                matcher: SensorMatch::LogicalId(15),
            }],
        }];
        assert!(c.validate().unwrap_err().to_string().contains("0..=14"));
        c.dongles[0].sensors[0].matcher = SensorMatch::Serial(7);
        assert!(c.validate().is_ok());
        c.dongles[0].sensors.push(DongleSensor {
            role: SensorId::Back,
            matcher: SensorMatch::Serial(7),
        });
        assert!(c.validate().unwrap_err().to_string().contains("used twice"));
        c.dongles[0].sensors.pop();
        c.dongles[0].port = "/a".into();
        assert!(
            c.validate()
                .unwrap_err()
                .to_string()
                .contains("configured twice")
        );
        c.dongles[0].port = "/d".into();
        c.interval_us = 10;
        assert!(c.validate().is_err());
        assert!(Driver::start_with(DriverConfig::default(), |_| unreachable!()).is_err());
    }

    #[test]
    fn roles_parse_and_print() {
        for r in SensorId::ALL {
            assert_eq!(r.as_str().parse::<SensorId>().unwrap(), r);
        }
        assert!("knee".parse::<SensorId>().is_err());
    }
}
