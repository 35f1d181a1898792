//! The streaming stage of the driver, without I/O: bytes read from a port (and the instant
//! the read returned) go in, validated, unit-converted, timestamp-mapped samples come out
//! through a [`SampleSink`]. The reader thread owns one [`StreamProcessor`] per port; the
//! benchmark and the unit tests drive it directly.
//!
//! Per streamed frame (codec [`Decoder`] item with echo 0xFF):
//! 1. status must be 0, the logical id (dongle) must belong to a configured sensor, the
//!    payload must hold the two slots (24 bytes), every value must be finite and within
//!    the sensors' physical range (|gyro| ≤ [`MAX_GYRO_RAD_S`], |accel| ≤ [`MAX_ACCEL_G`]);
//! 2. the header timestamp must lie on the stream's grid ([`TimestampGate`]): the 2.x
//!    checksum covers only the payload, so a corrupted timestamp byte would otherwise be
//!    taken as a real time;
//! 3. the timestamp is unwrapped ([`Unwrapper`]), gaps (> 1.5 steps) counted, and the
//!    sample mapped onto host time by the sensor's [`ClockEstimator`].
//!
//! No allocation per frame.

use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use super::{
    DriverEvent, DriverSample, ImuSample, PortCounters, SampleSink, SensorCounters, SensorRole,
};
use crate::clock::{ClockConfig, ClockEstimator, Unwrapper};
use crate::codec::{
    Decoder, DecoderConfig, DecoderStats, HeaderFields, Item, MAX_LOGICAL_IDS, StreamFrame,
};

/// Standard gravity, m/s² per g (the accelerometer reports g).
pub const STANDARD_GRAVITY: f64 = 9.806_65;
/// Largest plausible angular rate, rad/s (2000 °/s ≈ 34.9 rad/s is the widest 2.x range).
pub const MAX_GYRO_RAD_S: f32 = 70.0;
/// Largest plausible accelerometer reading, g (the widest 2.x range is ±8 g; margin ×4).
pub const MAX_ACCEL_G: f32 = 32.0;
/// Payload bytes of the driver's streamed frame: corrected gyro (3×f32) + corrected
/// accelerometer (3×f32).
pub const STREAM_PAYLOAD_LEN: u8 = 24;
/// Consecutive off-grid frames after which the grid is re-learned (the sensor's clock
/// was set or reset, or the stream restarted).
const RELOCK_AFTER: u32 = 8;
/// Failed lock attempts after which the lock tolerance doubles (a jittery clock).
const LOCK_WIDEN_AFTER: u32 = 25;

/// Validates frame timestamps against the stream's grid: consecutive timestamps of a 2.x
/// stream advance by whole streaming steps (`n × step`, n ≥ 1 when frames were lost).
///
/// Locking: three frames whose two steps (each 1–4 nominal intervals, within 2 % of the
/// nominal interval per step) agree within the lock tolerance (initially the configured
/// floor; doubled after every 25 failed attempts, for sensors whose timestamps jitter). A
/// single corrupted timestamp among the three makes the steps disagree, so it cannot lock
/// the grid. Tracking: the step is learned over the whole span since the lock; a frame is
/// accepted when its step from the last accepted frame is within the tolerance of a whole
/// number of steps (tolerance = 5 × the median recent residual, at least the floor and at
/// most a quarter step), is not behind, and is not further ahead than the elapsed host time
/// allows. After 8 rejections in a row the grid is re-learned.
#[derive(Debug, Clone)]
pub struct TimestampGate {
    nominal_us: f64,
    floor_us: f64,
    step_us: f64,
    /// Last accepted raw timestamp (µs) and its arrival.
    last: Option<(u32, Instant)>,
    /// Unlocked: the last two frames, oldest first, waiting for a third.
    cands: [Option<(u32, Instant)>; 2],
    lock_tol_us: f64,
    lock_fails: u32,
    anchor_raw: u32,
    anchor_steps: u64,
    rejects_in_row: u32,
    resid: [f64; 32],
    resid_len: usize,
    resid_next: usize,
    tol_us: f64,
}

/// The gate's verdict on one frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GateVerdict {
    /// On the grid, `steps` (≥ 1) after the previous accepted frame.
    Accept {
        /// Whole steps since the previous accepted frame.
        steps: u64,
    },
    /// The grid locked on the two held frames and this one: emit the held frames (oldest
    /// first), then this one. `steps` are the whole steps between them.
    Lock {
        /// Steps from the first held frame to the second, and from the second to this one.
        steps: [u64; 2],
    },
    /// Not locked yet: this frame is held (the gate keeps the last two).
    Hold,
    /// Off the grid: dropped.
    Reject,
    /// Off the grid too many times in a row: the grid is being re-learned, starting with
    /// this frame (held).
    Relock,
}

impl TimestampGate {
    /// A gate for a stream at `interval_us`, with residual tolerance at least `floor_us`.
    pub fn new(interval_us: u32, floor_us: f64) -> Self {
        let nominal = f64::from(interval_us.max(1));
        let floor = floor_us.max(0.0);
        TimestampGate {
            nominal_us: nominal,
            floor_us: floor,
            step_us: nominal,
            last: None,
            cands: [None, None],
            lock_tol_us: floor.max(0.5),
            lock_fails: 0,
            anchor_raw: 0,
            anchor_steps: 0,
            rejects_in_row: 0,
            resid: [0.0; 32],
            resid_len: 0,
            resid_next: 0,
            tol_us: floor,
        }
    }

    /// Learned step, µs.
    pub fn step_us(&self) -> f64 {
        self.step_us
    }

    /// Current tolerance, µs.
    pub fn tolerance_us(&self) -> f64 {
        self.tol_us
    }

    /// True once the grid is locked.
    pub fn locked(&self) -> bool {
        self.last.is_some()
    }

    /// Forgets the grid (after a reconnect).
    pub fn reset(&mut self) {
        *self = Self::new(self.nominal_us as u32, self.floor_us);
    }

    fn steps_and_residual(from: u32, to: u32, step: f64) -> Option<(u64, f64)> {
        let d = to.wrapping_sub(from);
        if d == 0 || d >= 1 << 31 {
            return None;
        }
        let d = f64::from(d);
        let n = (d / step).round();
        if n < 1.0 {
            return None;
        }
        Some((n as u64, d - n * step))
    }

    /// True when a forward step of `d_us` is possible given the host time that elapsed.
    fn plausible_ahead(d_us: f64, elapsed: Duration) -> bool {
        d_us <= elapsed.as_secs_f64() * 1e6 * 1.01 + 500_000.0
    }

    /// One lock step: whole nominal steps (1..=4) and the per-step length, if plausible.
    fn lock_step(&self, a: (u32, Instant), b: (u32, Instant)) -> Option<(u64, f64)> {
        let (n, _) = Self::steps_and_residual(a.0, b.0, self.nominal_us)?;
        let per = f64::from(b.0.wrapping_sub(a.0)) / n as f64;
        ((1..=4).contains(&n)
            && (per - self.nominal_us).abs() <= self.nominal_us * 0.02
            && Self::plausible_ahead(n as f64 * per, b.1.saturating_duration_since(a.1)))
        .then_some((n, per))
    }

    /// Judges the frame stamped `raw_us` that arrived at `arrival`.
    pub fn check(&mut self, raw_us: u32, arrival: Instant) -> GateVerdict {
        let cur = (raw_us, arrival);
        let Some((last, last_at)) = self.last else {
            if let [Some(a), Some(b)] = self.cands
                && let (Some((n1, s1)), Some((n2, s2))) =
                    (self.lock_step(a, b), self.lock_step(b, cur))
                && (s1 - s2).abs() <= self.lock_tol_us
            {
                self.step_us = f64::from(raw_us.wrapping_sub(a.0)) / (n1 + n2) as f64;
                self.anchor_raw = a.0;
                self.anchor_steps = n1 + n2;
                self.last = Some(cur);
                self.cands = [None, None];
                self.rejects_in_row = 0;
                self.resid_len = 0;
                self.resid_next = 0;
                self.tol_us = self.lock_tol_us.max(self.floor_us);
                self.lock_fails = 0;
                return GateVerdict::Lock { steps: [n1, n2] };
            }
            if self.cands[1].is_some() {
                self.lock_fails += 1;
                if self.lock_fails >= LOCK_WIDEN_AFTER {
                    self.lock_fails = 0;
                    self.lock_tol_us = (self.lock_tol_us * 2.0).min(self.nominal_us * 0.02);
                }
            }
            self.cands = [self.cands[1], Some(cur)];
            return GateVerdict::Hold;
        };
        let ok = Self::steps_and_residual(last, raw_us, self.step_us).filter(|&(n, r)| {
            r.abs() <= self.tol_us
                && Self::plausible_ahead(
                    n as f64 * self.step_us,
                    arrival.saturating_duration_since(last_at),
                )
        });
        match ok {
            Some((n, r)) => {
                self.rejects_in_row = 0;
                self.last = Some(cur);
                // Learn the step over the span since the anchor.
                self.anchor_steps += n;
                let span = f64::from(raw_us.wrapping_sub(self.anchor_raw));
                self.step_us = span / self.anchor_steps as f64;
                if self.anchor_steps >= 100_000 || span > f64::from(1u32 << 30) {
                    // Re-anchor well before the u32 span could overflow; the learned step
                    // is kept and refined again from here.
                    self.anchor_raw = raw_us;
                    self.anchor_steps = 0;
                }
                self.resid[self.resid_next] = r.abs();
                self.resid_next = (self.resid_next + 1) % self.resid.len();
                self.resid_len = (self.resid_len + 1).min(self.resid.len());
                if self.resid_len >= 4 {
                    let mut tmp = [0.0; 32];
                    tmp[..self.resid_len].copy_from_slice(&self.resid[..self.resid_len]);
                    let s = &mut tmp[..self.resid_len];
                    s.sort_unstable_by(f64::total_cmp);
                    let med = s[s.len() / 2];
                    self.tol_us = (5.0 * med).max(self.floor_us).min(self.step_us * 0.25);
                }
                GateVerdict::Accept { steps: n }
            }
            None => {
                self.rejects_in_row += 1;
                if self.rejects_in_row >= RELOCK_AFTER {
                    self.last = None;
                    self.cands = [None, Some(cur)];
                    self.step_us = self.nominal_us;
                    GateVerdict::Relock
                } else {
                    GateVerdict::Reject
                }
            }
        }
    }
}

/// Per-sensor state of a stream.
pub(crate) struct SensorStream {
    pub(crate) role: SensorRole,
    pub(crate) lid: Option<u8>,
    pub(crate) counters: Arc<SensorCounters>,
    gate: TimestampGate,
    unwrap: Unwrapper,
    clock: ClockEstimator,
    /// Frames held while the grid locks (mirrors the gate's two candidates), oldest first.
    held: [Option<(StreamFrame, Instant)>; 2],
    pub(crate) last_frame_at: Option<Instant>,
    pub(crate) silent: bool,
}

impl SensorStream {
    fn reset_session(&mut self) {
        self.gate.reset();
        self.unwrap.reset();
        self.clock.reset();
        self.held = [None, None];
        self.last_frame_at = None;
        self.silent = false;
    }
}

/// The sensors a stream carries: role, logical id (None for a wired sensor) and counters.
pub struct StreamSensor {
    /// Which body segment.
    pub role: SensorRole,
    /// Logical id on the dongle, None for a wired sensor.
    pub lid: Option<u8>,
    /// Counters to update.
    pub counters: Arc<SensorCounters>,
}

/// The sans-I/O streaming stage of one port (see the module doc).
pub struct StreamProcessor {
    decoder: Decoder,
    epoch: Instant,
    sensors: Vec<SensorStream>,
    by_lid: [u8; MAX_LOGICAL_IDS as usize],
    port: Arc<PortCounters>,
    last_stats: DecoderStats,
    interval_us: u32,
}

const NONE: u8 = u8::MAX;

impl StreamProcessor {
    /// A processor for frames with response header `header` (0x4F wired, 0x5F dongle),
    /// streaming at `interval_us` µs, host times in seconds since `epoch`, timestamps off
    /// the grid by more than `ts_floor_us` µs (and the learned jitter) rejected.
    pub fn new(
        header: HeaderFields,
        interval_us: u32,
        sensors: Vec<StreamSensor>,
        clock: ClockConfig,
        ts_floor_us: f64,
        epoch: Instant,
        port: Arc<PortCounters>,
    ) -> Self {
        let mut by_lid = [NONE; MAX_LOGICAL_IDS as usize];
        let sensors: Vec<SensorStream> = sensors
            .into_iter()
            .enumerate()
            .map(|(i, s)| {
                if let Some(l) = s.lid
                    && (l as usize) < by_lid.len()
                {
                    by_lid[l as usize] = i as u8;
                }
                SensorStream {
                    role: s.role,
                    lid: s.lid,
                    counters: s.counters,
                    gate: TimestampGate::new(interval_us, ts_floor_us),
                    unwrap: Unwrapper::new(),
                    clock: ClockEstimator::new(clock),
                    held: [None, None],
                    last_frame_at: None,
                    silent: false,
                }
            })
            .collect();
        StreamProcessor {
            decoder: Decoder::new(DecoderConfig {
                header,
                stream_payload_len: Some(STREAM_PAYLOAD_LEN),
                strict_replies: true,
            }),
            epoch,
            sensors,
            by_lid,
            port,
            last_stats: DecoderStats::default(),
            interval_us,
        }
    }

    /// Starts a new session on the same sensors (after a reconnect): decoder, grid,
    /// unwrapping and clock estimate are reset; counters are kept.
    pub fn reset_session(&mut self) {
        self.decoder.reset();
        for s in &mut self.sensors {
            s.reset_session();
        }
    }

    pub(crate) fn sensors(&self) -> &[SensorStream] {
        &self.sensors
    }

    pub(crate) fn sensors_mut(&mut self) -> &mut [SensorStream] {
        &mut self.sensors
    }

    /// Decodes `bytes` read at `arrival`, handing samples and events to `sink`.
    pub fn feed(&mut self, bytes: &[u8], arrival: Instant, sink: &mut dyn SampleSink) {
        let mut rest = bytes;
        loop {
            let n = self.decoder.push(rest);
            rest = &rest[n..];
            while let Some(item) = self.decoder.next_item() {
                if let Item::Frame(f) = item {
                    self.frame(&f, arrival, sink);
                }
                // Replies while streaming (re-arming a silent lid) need no handling.
            }
            if rest.is_empty() || n == 0 {
                break;
            }
        }
        self.sync_decoder_counters();
    }

    fn sync_decoder_counters(&mut self) {
        let s = self.decoder.stats();
        let d = |a: u64, b: u64| a.saturating_sub(b);
        self.port.checksum_errors.fetch_add(
            d(s.checksum_errors, self.last_stats.checksum_errors),
            Ordering::Relaxed,
        );
        self.port.framing_errors.fetch_add(
            d(s.framing_errors, self.last_stats.framing_errors),
            Ordering::Relaxed,
        );
        self.port.skipped_bytes.fetch_add(
            d(s.skipped_bytes, self.last_stats.skipped_bytes),
            Ordering::Relaxed,
        );
        self.last_stats = s;
    }

    fn sensor_index(&self, f: &StreamFrame) -> Option<usize> {
        match f.logical_id() {
            Some(l) => {
                let i = *self.by_lid.get(l as usize)?;
                (i != NONE).then_some(i as usize)
            }
            None => (self.sensors.len() == 1 && self.sensors[0].lid.is_none()).then_some(0),
        }
    }

    fn frame(&mut self, f: &StreamFrame, arrival: Instant, sink: &mut dyn SampleSink) {
        let Some(i) = self.sensor_index(f) else {
            self.port.unknown_frames.fetch_add(1, Ordering::Relaxed);
            return;
        };
        let interval_us = self.interval_us;
        let epoch = self.epoch;
        let s = &mut self.sensors[i];
        let c = &s.counters;
        if !f.header.is_success() || f.payload.len() != STREAM_PAYLOAD_LEN as usize {
            c.bad_frames.fetch_add(1, Ordering::Relaxed);
            return;
        }
        let Some(raw) = f.timestamp_us() else {
            c.bad_frames.fetch_add(1, Ordering::Relaxed);
            return;
        };
        if decode_values(&f.payload).is_none() {
            c.value_rejects.fetch_add(1, Ordering::Relaxed);
            return;
        }
        match s.gate.check(raw, arrival) {
            GateVerdict::Hold => {
                s.held = [s.held[1], Some((*f, arrival))];
            }
            GateVerdict::Reject => {
                c.timestamp_rejects.fetch_add(1, Ordering::Relaxed);
            }
            GateVerdict::Relock => {
                c.timestamp_rejects.fetch_add(1, Ordering::Relaxed);
                c.relocks.fetch_add(1, Ordering::Relaxed);
                s.held = [None, Some((*f, arrival))];
            }
            GateVerdict::Lock { steps } => {
                let held = std::mem::take(&mut s.held);
                for (h, n) in held.into_iter().zip([0, steps[0]]) {
                    if let Some((hf, h_at)) = h
                        && let Some(ht) = hf.timestamp_us()
                    {
                        emit(s, &hf, ht, h_at, epoch, interval_us, n.max(1), sink);
                    }
                }
                emit(s, f, raw, arrival, epoch, interval_us, steps[1], sink);
            }
            GateVerdict::Accept { steps } => {
                emit(s, f, raw, arrival, epoch, interval_us, steps, sink);
            }
        }
        s.last_frame_at = Some(arrival);
    }
}

/// Gyro (rad/s) and accelerometer (g) from the 24-byte payload, if finite and in range.
fn decode_values(p: &[u8]) -> Option<([f32; 3], [f32; 3])> {
    let mut v = [0f32; 6];
    for (k, c) in p.chunks_exact(4).take(6).enumerate() {
        v[k] = f32::from_be_bytes([c[0], c[1], c[2], c[3]]);
    }
    let g = [v[0], v[1], v[2]];
    let a = [v[3], v[4], v[5]];
    let ok = g.iter().all(|x| x.is_finite() && x.abs() <= MAX_GYRO_RAD_S)
        && a.iter().all(|x| x.is_finite() && x.abs() <= MAX_ACCEL_G);
    ok.then_some((g, a))
}

#[allow(clippy::too_many_arguments)]
fn emit(
    s: &mut SensorStream,
    f: &StreamFrame,
    raw: u32,
    arrival: Instant,
    epoch: Instant,
    interval_us: u32,
    steps: u64,
    sink: &mut dyn SampleSink,
) {
    let Some((g, a)) = decode_values(&f.payload) else {
        return;
    };
    let sensor_us = match s.unwrap.push(raw) {
        Ok(t) => t,
        Err(_) => {
            // The grid was re-learned behind the old one: the sensor clock was reset.
            s.unwrap.reset();
            s.clock.reset();
            s.counters.clock_resets.fetch_add(1, Ordering::Relaxed);
            sink.event(DriverEvent::ClockReset {
                role: s.role,
                reason: "sensor timestamp went backwards".into(),
            });
            s.unwrap.push(raw).unwrap_or(u64::from(raw))
        }
    };
    let arrival_s = arrival.saturating_duration_since(epoch).as_secs_f64();
    // A clock that was set forward (0x5F) or a stale estimate: restart the estimate when
    // the mapping disagrees with the arrival by more than any transport could.
    if let Some(m) = s.clock.map(sensor_us) {
        let lag = arrival_s - m;
        if !(-0.05..=1.0).contains(&lag) {
            s.clock.reset();
            s.counters.clock_resets.fetch_add(1, Ordering::Relaxed);
            sink.event(DriverEvent::ClockReset {
                role: s.role,
                reason: format!("clock estimate off by {lag:.3} s"),
            });
        }
    }
    let host_time_s = s.clock.observe(sensor_us, arrival_s);
    let c = &s.counters;
    c.frames.fetch_add(1, Ordering::Relaxed);
    if let Some(fit) = s.clock.fit() {
        c.clock_drift_ppm_bits
            .store(fit.drift_ppm.to_bits(), Ordering::Relaxed);
    }
    c.clock_settled
        .store(u64::from(s.clock.settled()), Ordering::Relaxed);
    if steps >= 2 && (steps as f64) * s.gate.step_us() > 1.5 * f64::from(interval_us) {
        c.gaps.fetch_add(1, Ordering::Relaxed);
        c.lost_frames.fetch_add(steps - 1, Ordering::Relaxed);
    }
    let sample = DriverSample {
        sample: ImuSample {
            sensor: s.role,
            time_s: host_time_s,
            gyro: [f64::from(g[0]), f64::from(g[1]), f64::from(g[2])],
            accel: [
                f64::from(a[0]) * STANDARD_GRAVITY,
                f64::from(a[1]) * STANDARD_GRAVITY,
                f64::from(a[2]) * STANDARD_GRAVITY,
            ],
        },
        sensor_time_us: sensor_us,
        arrival,
    };
    sink.sample(sample);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::codec::{ResponseHeader, encode_reply};

    #[derive(Default)]
    struct Collect {
        samples: Vec<DriverSample>,
        events: Vec<DriverEvent>,
    }
    impl SampleSink for Collect {
        fn sample(&mut self, s: DriverSample) {
            self.samples.push(s);
        }
        fn event(&mut self, e: DriverEvent) {
            self.events.push(e);
        }
    }

    fn frame(fields: HeaderFields, ts: u32, lid: u8, g: [f32; 3], a: [f32; 3]) -> Vec<u8> {
        let mut p = Vec::new();
        for v in g.iter().chain(a.iter()) {
            p.extend_from_slice(&v.to_be_bytes());
        }
        let h = ResponseHeader {
            timestamp_us: ts,
            echo: 0xFF,
            logical_id: lid,
            ..Default::default()
        };
        let mut out = Vec::new();
        encode_reply(fields, &h, &p, &mut out).unwrap();
        out
    }

    fn wired(epoch: Instant) -> (StreamProcessor, Arc<SensorCounters>, Arc<PortCounters>) {
        let c = Arc::new(SensorCounters::default());
        let pc = Arc::new(PortCounters::default());
        let p = StreamProcessor::new(
            HeaderFields::ROBUST_WIRED,
            5000,
            vec![StreamSensor {
                role: SensorRole::Tibia,
                lid: None,
                counters: c.clone(),
            }],
            ClockConfig::default(),
            2.0,
            epoch,
            pc.clone(),
        );
        (p, c, pc)
    }

    #[test]
    fn decodes_converts_units_and_counts_gaps() {
        let epoch = Instant::now();
        let (mut p, c, _) = wired(epoch);
        let mut sink = Collect::default();
        let mut t = epoch;
        for k in 0..20u32 {
            if k == 10 || k == 11 {
                continue; // two frames lost
            }
            let bytes = frame(
                HeaderFields::ROBUST_WIRED,
                1_000_000 + k * 5000,
                0,
                [0.5, -0.25, 0.125],
                [0.0, 0.0, 1.0],
            );
            t = epoch + Duration::from_micros(u64::from(k) * 5000 + 700);
            p.feed(&bytes, t, &mut sink);
        }
        assert_eq!(sink.samples.len(), 18);
        let s = sink.samples[0];
        assert_eq!(s.sample.sensor, SensorRole::Tibia);
        assert_eq!(s.sensor_time_us, 1_000_000);
        assert_eq!(s.sample.gyro, [0.5, -0.25, 0.125]);
        assert!((s.sample.accel[2] - 9.80665).abs() < 1e-9);
        assert_eq!(c.frames.load(Ordering::Relaxed), 18);
        assert_eq!(c.gaps.load(Ordering::Relaxed), 1);
        assert_eq!(c.lost_frames.load(Ordering::Relaxed), 2);
        let last = sink.samples.last().unwrap();
        assert_eq!(last.arrival, t);
        assert!((last.sample.time_s - (0.095 + 0.0007)).abs() < 1e-6);
    }

    #[test]
    fn corrupted_timestamps_are_rejected_not_emitted() {
        let epoch = Instant::now();
        let (mut p, c, _) = wired(epoch);
        let mut sink = Collect::default();
        for k in 0..50u32 {
            let mut ts = 2_000_000 + k * 5000;
            if k == 20 {
                ts ^= 0x10; // low byte flipped: 16 µs off the grid
            }
            if k == 30 {
                ts ^= 0x0100_0000; // high byte flipped
            }
            let bytes = frame(HeaderFields::ROBUST_WIRED, ts, 0, [0.0; 3], [0.0, 0.0, 1.0]);
            p.feed(
                &bytes,
                epoch + Duration::from_micros(u64::from(k) * 5000 + 500),
                &mut sink,
            );
        }
        assert_eq!(sink.samples.len(), 48);
        assert_eq!(c.timestamp_rejects.load(Ordering::Relaxed), 2);
        for s in &sink.samples {
            assert_eq!((s.sensor_time_us - 2_000_000) % 5000, 0);
        }
    }

    #[test]
    fn garbage_and_bad_values_never_become_samples() {
        let epoch = Instant::now();
        let (mut p, c, pc) = wired(epoch);
        let mut sink = Collect::default();
        let mut bytes = Vec::new();
        for k in 0..10u32 {
            bytes.extend(frame(
                HeaderFields::ROBUST_WIRED,
                k * 5000,
                0,
                [0.0; 3],
                [0.0, 0.0, 1.0],
            ));
        }
        // A frame with a NaN and one with a wrong checksum byte.
        bytes.extend(frame(
            HeaderFields::ROBUST_WIRED,
            10 * 5000,
            0,
            [f32::NAN, 0.0, 0.0],
            [0.0; 3],
        ));
        let mut bad = frame(HeaderFields::ROBUST_WIRED, 11 * 5000, 0, [1.0; 3], [0.0; 3]);
        bad[6] ^= 0x55; // checksum byte
        bytes.extend(bad);
        bytes.extend([0xFF, 0x00, 0x13, 0x37, 0x42]);
        for k in 12..20u32 {
            bytes.extend(frame(
                HeaderFields::ROBUST_WIRED,
                k * 5000,
                0,
                [0.0; 3],
                [0.0, 0.0, 1.0],
            ));
        }
        // Feed in awkward chunk sizes.
        for (j, chunk) in bytes.chunks(7).enumerate() {
            p.feed(chunk, epoch + Duration::from_millis(j as u64), &mut sink);
        }
        assert_eq!(sink.samples.len(), 18);
        assert_eq!(c.value_rejects.load(Ordering::Relaxed), 1);
        assert!(pc.checksum_errors.load(Ordering::Relaxed) >= 1);
        assert!(pc.framing_errors.load(Ordering::Relaxed) >= 1);
        assert!(sink.samples.iter().all(|s| s.sample.gyro == [0.0; 3]));
    }

    #[test]
    fn dongle_frames_are_routed_by_logical_id() {
        let epoch = Instant::now();
        let pc = Arc::new(PortCounters::default());
        let cs: Vec<Arc<SensorCounters>> = (0..3).map(|_| Arc::default()).collect();
        let mut p = StreamProcessor::new(
            HeaderFields::ROBUST_WIRELESS,
            5000,
            vec![
                StreamSensor {
                    role: SensorRole::Tibia,
                    lid: Some(2),
                    counters: cs[0].clone(),
                },
                StreamSensor {
                    role: SensorRole::Thigh,
                    lid: Some(0),
                    counters: cs[1].clone(),
                },
                StreamSensor {
                    role: SensorRole::Back,
                    lid: Some(5),
                    counters: cs[2].clone(),
                },
            ],
            ClockConfig::default(),
            2.0,
            epoch,
            pc.clone(),
        );
        let mut sink = Collect::default();
        for k in 0..10u32 {
            for (lid, gx) in [(0u8, 1.0f32), (2, 2.0), (5, 3.0), (7, 4.0)] {
                let b = frame(
                    HeaderFields::ROBUST_WIRELESS,
                    k * 5000 + u32::from(lid) * 7,
                    lid,
                    [gx, 0.0, 0.0],
                    [0.0; 3],
                );
                p.feed(
                    &b,
                    epoch + Duration::from_millis(u64::from(k) * 5),
                    &mut sink,
                );
            }
        }
        for (role, gx) in [
            (SensorRole::Thigh, 1.0),
            (SensorRole::Tibia, 2.0),
            (SensorRole::Back, 3.0),
        ] {
            let mine: Vec<_> = sink
                .samples
                .iter()
                .filter(|s| s.sample.sensor == role)
                .collect();
            assert_eq!(mine.len(), 10, "{role:?}");
            assert!(mine.iter().all(|s| s.sample.gyro[0] == gx));
        }
        assert_eq!(pc.unknown_frames.load(Ordering::Relaxed), 10);
    }

    #[test]
    fn gate_relocks_after_a_clock_reset() {
        let epoch = Instant::now();
        let (mut p, c, _) = wired(epoch);
        let mut sink = Collect::default();
        let mut k = 0u64;
        let mut feed = |p: &mut StreamProcessor, ts: u32, sink: &mut Collect| {
            k += 1;
            let b = frame(HeaderFields::ROBUST_WIRED, ts, 0, [0.0; 3], [0.0, 0.0, 1.0]);
            p.feed(&b, epoch + Duration::from_millis(5 * k), sink);
        };
        for j in 0..40u32 {
            feed(&mut p, 50_000_000 + j * 5000, &mut sink);
        }
        // The sensor clock restarts at 1234 µs.
        for j in 0..40u32 {
            feed(&mut p, 1234 + j * 5000, &mut sink);
        }
        assert_eq!(c.relocks.load(Ordering::Relaxed), 1);
        assert!(c.clock_resets.load(Ordering::Relaxed) >= 1);
        assert!(
            sink.events
                .iter()
                .any(|e| matches!(e, DriverEvent::ClockReset { .. }))
        );
        // 40 + (40 - RELOCK_AFTER + 1) samples.
        assert_eq!(sink.samples.len(), 40 + 40 - RELOCK_AFTER as usize + 1);
        assert!(p.sensors()[0].gate.locked());
        let times: Vec<f64> = sink.samples.iter().map(|s| s.sample.time_s).collect();
        assert!(times.windows(2).all(|w| w[1] >= w[0]));
    }

    #[test]
    fn timestamps_unwrap_across_the_u32_wrap() {
        let epoch = Instant::now();
        let (mut p, c, _) = wired(epoch);
        let mut sink = Collect::default();
        let start = u32::MAX - 50 * 5000 + 1234;
        for k in 0..100u32 {
            let ts = start.wrapping_add(k * 5000);
            let b = frame(HeaderFields::ROBUST_WIRED, ts, 0, [0.0; 3], [0.0, 0.0, 1.0]);
            p.feed(
                &b,
                epoch + Duration::from_micros(u64::from(k) * 5000),
                &mut sink,
            );
        }
        assert_eq!(sink.samples.len(), 100);
        assert_eq!(c.timestamp_rejects.load(Ordering::Relaxed), 0);
        let t: Vec<u64> = sink.samples.iter().map(|s| s.sensor_time_us).collect();
        assert_eq!(t[0], u64::from(start));
        assert!(t.windows(2).all(|w| w[1] == w[0] + 5000));
        assert!(*t.last().unwrap() > u64::from(u32::MAX));
        let h: Vec<f64> = sink.samples.iter().map(|s| s.sample.time_s).collect();
        assert!(h.windows(2).all(|w| (w[1] - w[0] - 0.005).abs() < 1e-6));
    }

    #[test]
    fn gate_learns_a_step_that_is_not_the_nominal_one() {
        let t0 = Instant::now();
        let mut g = TimestampGate::new(5000, 2.0);
        // Real step 5040 µs (clock 0.8 % slow), with ±1 µs rounding.
        let mut acc = 0;
        for k in 0..200u32 {
            let ts = 10_000 + k * 5040 + (k % 2);
            match g.check(ts, t0 + Duration::from_micros(u64::from(k) * 5040)) {
                GateVerdict::Accept { .. } => acc += 1,
                GateVerdict::Lock { .. } => acc += 3,
                GateVerdict::Hold => {}
                v => panic!("frame {k}: {v:?}"),
            }
        }
        assert_eq!(acc, 200);
        assert!((g.step_us() - 5040.0).abs() < 0.1);
        assert!(g.tolerance_us() < 8.0, "{}", g.tolerance_us());
    }
}
