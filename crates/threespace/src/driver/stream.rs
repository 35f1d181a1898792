//! The streaming stage of the driver, without I/O: bytes read from a port (and the instant
//! the read returned) go in, validated, unit-converted, timestamp-mapped samples come out
//! through a [`SampleSink`]. The reader thread owns one [`StreamProcessor`] per port; the
//! benchmark and the unit tests drive it directly.
//!
//! Per streamed frame (codec [`Decoder`] item with echo 0xFF):
//! 1. the logical id (dongle) must belong to a configured sensor (else the port's
//!    `unknown_frames`); the frame counts as *received* by that sensor;
//! 2. status must be 0 and the payload must hold the sensor's slots (else `bad_frames`):
//!    under [`Guard::Copies`] the three slots 0x25, 0x26, 0x27 (60 bytes), whose two copies
//!    of gyro and accelerometer must be **bit-identical** (else `copies_rejects`); under
//!    [`Guard::Neighbours`] the two slots 0x26, 0x27 (24 bytes; a 60-byte frame still in
//!    flight after a fallback gives its 0x26/0x27 part). Every value must be finite and
//!    within the sensors' physical range (|gyro| ≤ [`MAX_GYRO_RAD_S`], |accel| ≤
//!    [`MAX_ACCEL_G`]) (else `value_rejects`); a compass reading that is not (non-finite or
//!    beyond [`MAX_MAG_GAUSS`]) is left out of the sample and counted (`mag_rejects`), the
//!    gyro and accelerometer are kept;
//! 3. the header timestamp must move forward and agree with the frame's arrival under the
//!    sensor's clock estimate ([`TimestampGate`], module [`gate`](super::gate)): the 2.x
//!    checksum covers only the payload, so a corrupted timestamp would otherwise be taken
//!    as real time. The gate also unwraps the u32 timestamp, counts gaps and clock resets,
//!    and maps the sample onto host time;
//! 4. the values must not jump from the frames before and after the way a flipped bit
//!    makes them jump ([`JumpCheck`](super::values::JumpCheck), module `values`: the 8-bit
//!    checksum lets a cancelling pair of flipped bits through); each frame waits for the
//!    next one of its sensor for this (at most 30 ms), else `jump_rejects`. Under
//!    [`Guard::Copies`] the test looks only for what passes both copies and the checksum
//!    (the same bit 7 of the same byte flipped in both copies: a sign or exponent flip,
//!    [`Explain::CopiedBit7`]).
//!
//! **Fallback.** A sensor whose copies disagree by more than a few flipped bits
//! ([`APART_BITS`]) on more than [`APART_MAX`] of [`APART_WINDOW`] frames (a firmware that
//! fills the slots from different samples; decided as soon as the count is passed) is
//! switched to [`Guard::Neighbours`]: the
//! processor says so once ([`StreamProcessor::take_fallback`]), the reader thread sets the
//! 2-slot set on the sensor.
//!
//! The frames of one read are decoded first, so that each frame's timestamp can be checked
//! against the next frame of the same sensor in the same read (a burst) at no latency
//! cost. Every received frame ends up accepted or counted under exactly one reason.
//!
//! No allocation per frame (the per-read scratch is reserved up front).

use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Instant;

use super::gate::{Accepted, GateConfig, GateCounts, GateOutcome, TimestampGate};
use super::values::{Explain, HOLD_MAX_US, JumpCheck, JumpCounts};
use super::{
    DriverEvent, DriverSample, ImuSample, PortCounters, SampleSink, SensorCounters, SensorRole,
};
use crate::clock::ClockConfig;
use crate::codec::{
    Decoder, DecoderConfig, DecoderStats, HeaderFields, Item, MAX_LOGICAL_IDS, StreamSlots, cmd,
};

/// Standard gravity, m/s² per g (the accelerometer reports g).
pub const STANDARD_GRAVITY: f64 = 9.806_65;
/// Largest plausible angular rate, rad/s: the widest 2.x range, 2000 °/s ≈ 34.9 rad/s,
/// plus 15 % for the calibration's gain on a saturated reading (a corrected value is the
/// raw one times a calibration matrix close to identity).
pub const MAX_GYRO_RAD_S: f32 = 40.0;
/// Largest plausible accelerometer reading, g: the widest 2.x range, ±8 g, plus 12.5 %
/// for the calibration's gain.
pub const MAX_ACCEL_G: f32 = 9.0;
/// Payload bytes of the 2-slot frame ([`Guard::Neighbours`]): corrected gyro (3×f32) +
/// corrected accelerometer (3×f32).
pub const STREAM_PAYLOAD_LEN: u8 = 24;
/// Payload bytes of the 3-slot frame ([`Guard::Copies`]): all corrected (gyro,
/// accelerometer, compass: 9×f32), then corrected gyro and corrected accelerometer again.
pub const COPIES_PAYLOAD_LEN: u8 = 60;
/// Largest plausible compass reading, gauss: the 3-Space 2.x compass's widest range,
/// ±8.1 G, plus 23 % for the calibration's gain (the Earth's field is about 0.5 G).
pub const MAX_MAG_GAUSS: f32 = 10.0;
/// Microtesla per gauss (the sample's compass unit is µT).
pub const MICROTESLA_PER_GAUSS: f64 = 100.0;
/// Copies that differ in more bits than this are not a few flipped bits on the link but
/// two different samples (a firmware that fills the slots apart).
pub const APART_BITS: u32 = 4;
/// Frames (status and length good) per judgement of whether the copies come apart.
pub const APART_WINDOW: u32 = 200;
/// More copies apart than this in one window (5 %) switch the sensor to the neighbour
/// test.
pub const APART_MAX: u32 = 10;

/// How a sensor's frames are guarded against the corruptions the 8-bit checksum lets
/// through (`docs/sensor-timing.md` §6).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Guard {
    /// Slots 0x25, 0x26, 0x27: gyro and accelerometer twice, taken only when both copies
    /// are bit-identical; the compass from 0x25.
    Copies,
    /// Slots 0x26, 0x27 and the neighbour test (a sensor that refused the 3-slot set, or
    /// whose copies come from different samples).
    Neighbours,
}

impl Guard {
    /// `copies` or `neighbours` (the status field `link.guard`).
    pub fn as_str(self) -> &'static str {
        match self {
            Guard::Copies => "copies",
            Guard::Neighbours => "neighbours",
        }
    }

    /// The streaming slots it needs.
    pub fn slots(self) -> StreamSlots {
        let cmds: &[u8] = match self {
            Guard::Copies => &[
                cmd::GET_ALL_CORRECTED,
                cmd::GET_CORRECTED_GYRO,
                cmd::GET_CORRECTED_ACCEL,
            ],
            Guard::Neighbours => &[cmd::GET_CORRECTED_GYRO, cmd::GET_CORRECTED_ACCEL],
        };
        StreamSlots::from_cmds(cmds).expect("at most 8 slots")
    }

    /// Payload bytes of its frames.
    pub fn payload_len(self) -> u8 {
        match self {
            Guard::Copies => COPIES_PAYLOAD_LEN,
            Guard::Neighbours => STREAM_PAYLOAD_LEN,
        }
    }

    fn explain(self) -> Explain {
        match self {
            Guard::Copies => Explain::CopiedBit7,
            Guard::Neighbours => Explain::Pairs,
        }
    }

    /// The value of [`SensorCounters::guard`](super::SensorCounters::guard).
    pub(crate) fn code(self) -> u64 {
        match self {
            Guard::Copies => 1,
            Guard::Neighbours => 2,
        }
    }

    /// From the value of [`SensorCounters::guard`](super::SensorCounters::guard): 1
    /// copies, 2 neighbours; None for 0 (not configured yet).
    pub fn from_code(c: u64) -> Option<Guard> {
        match c {
            1 => Some(Guard::Copies),
            2 => Some(Guard::Neighbours),
            _ => None,
        }
    }
}
/// Frames of one read examined together at most (more are judged without look-ahead).
const READ_FRAMES: usize = 512;

/// Gyro (rad/s), accelerometer (g) and compass (gauss) of one frame, and when its read
/// returned.
#[derive(Clone, Copy, Debug)]
struct Values {
    gyro: [f32; 3],
    accel: [f32; 3],
    mag: Option<[f32; 3]>,
    arrival: Instant,
}

/// Gyro (rad/s), accelerometer (g), compass (gauss) of a frame that passed the value checks.
type Decoded = ([f32; 3], [f32; 3], Option<[f32; 3]>);

/// One frame of a read, pre-validated.
#[derive(Clone, Copy, Debug)]
struct ReadFrame {
    sensor: u8,
    raw_us: u32,
    /// None: refused before the timestamp check (already counted).
    values: Option<Decoded>,
}

/// Whether a sensor's copies come apart, over windows of [`APART_WINDOW`] frames.
#[derive(Clone, Copy, Debug, Default)]
struct ApartWindow {
    frames: u32,
    apart: u32,
}

/// Per-sensor state of a stream.
pub(crate) struct SensorStream {
    pub(crate) role: SensorRole,
    pub(crate) lid: Option<u8>,
    pub(crate) counters: Arc<SensorCounters>,
    gate: TimestampGate<Values>,
    synced: GateCounts,
    jumps: JumpCheck<Accepted<Values>>,
    synced_jumps: JumpCounts,
    pub(crate) last_frame_at: Option<Instant>,
    pub(crate) silent: bool,
    pub(crate) guard: Guard,
    window: ApartWindow,
    /// Set when the copies came apart; taken once by [`StreamProcessor::take_fallback`].
    fallback: Option<String>,
}

impl SensorStream {
    fn reset_session(&mut self, sink: &mut dyn SampleSink) {
        let role = self.role;
        self.jumps.reset(&mut |a| emit(role, a, sink));
        self.gate.reset();
        self.sync_counts();
        self.last_frame_at = None;
        self.silent = false;
    }

    /// Adds what the gate counted since the last sync to the shared counters.
    fn sync_counts(&mut self) {
        let g = self.gate.counts();
        let o = self.synced;
        let c = &self.counters;
        let add = |a: &std::sync::atomic::AtomicU64, new: u64, old: u64| {
            if new != old {
                a.fetch_add(new - old, Ordering::Relaxed);
            }
        };
        c.guard.store(self.guard.code(), Ordering::Relaxed);
        let (j, oj) = (self.jumps.counts(), self.synced_jumps);
        add(&c.frames, j.taken, oj.taken);
        add(&c.jump_rejects, j.refused, oj.refused);
        self.synced_jumps = j;
        add(&c.ts_backward, g.backward, o.backward);
        add(&c.ts_order, g.order, o.order);
        add(&c.ts_ahead, g.ahead, o.ahead);
        add(&c.ts_behind, g.behind, o.behind);
        add(&c.ts_unconfirmed, g.unconfirmed, o.unconfirmed);
        add(&c.timestamp_rejects, g.rejected(), o.rejected());
        add(&c.late_accepted, g.late_accepted, o.late_accepted);
        add(&c.gaps, g.gaps, o.gaps);
        add(&c.lost_frames, g.lost, o.lost);
        add(&c.clock_resets, g.clock_resets, o.clock_resets);
        add(
            &c.relocks,
            g.clock_resets + g.late_chains,
            o.clock_resets + o.late_chains,
        );
        self.synced = g;
        c.interval_us_bits
            .store(self.gate.typical_step_us().to_bits(), Ordering::Relaxed);
        c.jitter_bound_us_bits
            .store(self.gate.bound_us().to_bits(), Ordering::Relaxed);
        if let Some(fit) = self.gate.clock().fit() {
            c.clock_drift_ppm_bits
                .store(fit.drift_ppm.to_bits(), Ordering::Relaxed);
        }
        c.clock_settled
            .store(u64::from(self.gate.clock().settled()), Ordering::Relaxed);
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
    /// How its frames are guarded (the slots it was configured with).
    pub guard: Guard,
}

/// The sans-I/O streaming stage of one port (see the module doc).
pub struct StreamProcessor {
    decoder: Decoder,
    epoch: Instant,
    sensors: Vec<SensorStream>,
    by_lid: [u8; MAX_LOGICAL_IDS as usize],
    port: Arc<PortCounters>,
    last_stats: DecoderStats,
    read: Vec<ReadFrame>,
}

const NONE: u8 = u8::MAX;

impl StreamProcessor {
    /// A processor for frames with response header `header` (0x4F wired, 0x5F dongle),
    /// asked to stream at `interval_us` µs (the first guess of the typical step until it is
    /// measured; no grid is assumed), host
    /// times in seconds since `epoch`. `margin_us` is the timestamp gate's arrival margin
    /// in µs ([`GateConfig::margin_us`]).
    pub fn new(
        header: HeaderFields,
        interval_us: u32,
        sensors: Vec<StreamSensor>,
        clock: ClockConfig,
        margin_us: f64,
        epoch: Instant,
        port: Arc<PortCounters>,
    ) -> Self {
        let mut by_lid = [NONE; MAX_LOGICAL_IDS as usize];
        let gate_cfg = GateConfig {
            margin_us: if margin_us.is_finite() && margin_us > 0.0 {
                margin_us
            } else {
                GateConfig::default().margin_us
            },
            nominal_step_us: f64::from(interval_us),
            clock,
        };
        let sensors: Vec<SensorStream> = sensors
            .into_iter()
            .enumerate()
            .map(|(i, s)| {
                if let Some(l) = s.lid
                    && (l as usize) < by_lid.len()
                {
                    by_lid[l as usize] = i as u8;
                }
                s.counters.guard.store(s.guard.code(), Ordering::Relaxed);
                SensorStream {
                    role: s.role,
                    lid: s.lid,
                    counters: s.counters,
                    gate: TimestampGate::new(gate_cfg),
                    synced: GateCounts::default(),
                    jumps: JumpCheck::looking_for(s.guard.explain()),
                    synced_jumps: JumpCounts::default(),
                    last_frame_at: None,
                    silent: false,
                    guard: s.guard,
                    window: ApartWindow::default(),
                    fallback: None,
                }
            })
            .collect();
        let stream_payload_len = stream_len(sensors.iter().map(|s| s.guard));
        StreamProcessor {
            decoder: Decoder::new(DecoderConfig {
                header,
                stream_payload_len,
                strict_replies: true,
            }),
            epoch,
            sensors,
            by_lid,
            port,
            last_stats: DecoderStats::default(),
            read: Vec::with_capacity(READ_FRAMES),
        }
    }

    /// Starts a new session on the same sensors (after a reconnect): decoder, clock
    /// estimates and anchors are reset (frames held by a timestamp gate count as refused,
    /// a frame held by the neighbour test is judged on its past and emitted or refused);
    /// counters are kept.
    pub fn reset_session(&mut self, sink: &mut dyn SampleSink) {
        self.decoder.reset();
        for s in &mut self.sensors {
            s.reset_session(sink);
        }
    }

    /// End of a session: frames still held by the timestamp gates are counted as refused;
    /// a frame held by the neighbour test is judged on its past (emitted or refused).
    pub fn finish_session(&mut self, sink: &mut dyn SampleSink) {
        // The held frames first: resetting a gate allocates (a new clock estimate), and
        // the last samples must not wait for it (`tests/driver_alloc.rs`).
        self.flush_held(sink);
        for s in &mut self.sensors {
            s.gate.reset();
            s.sync_counts();
        }
    }

    /// Judges the frames the neighbour test holds on their past alone and emits those it
    /// takes (the stream ended; the timestamp gates are left as they are).
    pub fn flush_held(&mut self, sink: &mut dyn SampleSink) {
        for s in &mut self.sensors {
            let role = s.role;
            s.jumps.flush(&mut |a| emit(role, a, sink));
            s.sync_counts();
        }
    }

    /// Releases frames the neighbour test has held for more than
    /// [`HOLD_MAX_US`](super::values::HOLD_MAX_US) (30 ms) of host time without a
    /// successor (a sensor that fell silent): they are judged on their past. Called after
    /// every read and every read timeout.
    pub fn release_stale(&mut self, now: Instant, sink: &mut dyn SampleSink) {
        for s in &mut self.sensors {
            let stale = s.jumps.held_item().is_some_and(|a| {
                now.saturating_duration_since(a.item.arrival).as_micros() as u64 > HOLD_MAX_US
            });
            if stale {
                let role = s.role;
                s.jumps.flush(&mut |a| emit(role, a, sink));
                s.sync_counts();
            }
        }
    }

    /// A sensor whose copies came apart (switched to [`Guard::Neighbours`] here): its
    /// index and why, once. The caller sets the 2-slot set on the sensor; until then its
    /// 60-byte frames are taken by their 0x26/0x27 part under the neighbour test.
    pub fn take_fallback(&mut self) -> Option<(usize, String)> {
        self.sensors
            .iter_mut()
            .enumerate()
            .find_map(|(i, s)| s.fallback.take().map(|why| (i, why)))
    }

    /// The guard of each sensor, in the order given to [`StreamProcessor::new`].
    pub fn guards(&self) -> impl Iterator<Item = Guard> + '_ {
        self.sensors.iter().map(|s| s.guard)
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
                    self.collect(&f);
                    if self.read.len() == READ_FRAMES {
                        self.judge_read(arrival, sink);
                    }
                }
                // Replies while streaming (re-arming a silent lid) need no handling.
            }
            if rest.is_empty() || n == 0 {
                break;
            }
        }
        self.judge_read(arrival, sink);
        self.release_stale(arrival, sink);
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

    fn sensor_index(&self, f: &crate::codec::StreamFrame) -> Option<usize> {
        match f.logical_id() {
            Some(l) => {
                let i = *self.by_lid.get(l as usize)?;
                (i != NONE).then_some(i as usize)
            }
            None => (self.sensors.len() == 1 && self.sensors[0].lid.is_none()).then_some(0),
        }
    }

    /// Routes and pre-validates one decoded frame into the read's scratch.
    fn collect(&mut self, f: &crate::codec::StreamFrame) {
        let Some(i) = self.sensor_index(f) else {
            self.port.unknown_frames.fetch_add(1, Ordering::Relaxed);
            return;
        };
        let s = &mut self.sensors[i];
        let c = &s.counters;
        c.received.fetch_add(1, Ordering::Relaxed);
        let raw = f.timestamp_us();
        let p = f.payload.as_slice();
        let (copies, pair) = (COPIES_PAYLOAD_LEN as usize, STREAM_PAYLOAD_LEN as usize);
        // The 0x26/0x27 part of the frame and, under copies, the 0x25 part it must equal.
        let part = match (s.guard, p.len()) {
            _ if !f.header.is_success() || raw.is_none() => None,
            (Guard::Copies, n) if n == copies => Some((&p[copies - pair..], Some(&p[..36]))),
            (Guard::Neighbours, n) if n == copies => Some((&p[copies - pair..], None)),
            (Guard::Neighbours, n) if n == pair => Some((p, None)),
            _ => None,
        };
        let values = match part {
            None => {
                c.bad_frames.fetch_add(1, Ordering::Relaxed);
                None
            }
            Some((pair_part, all)) => {
                let same = all.is_none_or(|all| {
                    let differ: u32 = all[..pair]
                        .iter()
                        .zip(pair_part)
                        .map(|(a, b)| (a ^ b).count_ones())
                        .sum();
                    s.window.frames += 1;
                    if differ > APART_BITS {
                        s.window.apart += 1;
                    }
                    differ == 0
                });
                let v = if !same {
                    c.copies_rejects.fetch_add(1, Ordering::Relaxed);
                    None
                } else {
                    let v = decode_values(pair_part);
                    if v.is_none() {
                        c.value_rejects.fetch_add(1, Ordering::Relaxed);
                    }
                    v.map(|(g, a)| {
                        let m = all.and_then(|all| {
                            let m = crate::codec::be::f32s_at::<3>(all, 24).ok();
                            let ok = m.filter(|m| {
                                m.iter().all(|x| x.is_finite() && x.abs() <= MAX_MAG_GAUSS)
                            });
                            if ok.is_none() {
                                c.mag_rejects.fetch_add(1, Ordering::Relaxed);
                            }
                            ok
                        });
                        (g, a, m)
                    })
                };
                // As soon as more than APART_MAX of the window came apart (not waiting for
                // its end: each of them was a frame lost).
                if s.window.apart > APART_MAX && s.guard == Guard::Copies {
                    s.fallback = Some(format!(
                        "the copies of gyro and accelerometer (slots 0x25 and 0x26/0x27) \
                         came from different samples in {} of {} frames: the firmware \
                         fills the slots apart; back to slots 0x26, 0x27 and the \
                         neighbour test",
                        s.window.apart, s.window.frames
                    ));
                    s.guard = Guard::Neighbours;
                    s.jumps.set_explain(Explain::Pairs);
                    c.guard.store(s.guard.code(), Ordering::Relaxed);
                    // 24- and 60-byte frames on this port from now on.
                    let mut cfg = *self.decoder.config();
                    cfg.stream_payload_len = None;
                    self.decoder.set_config(cfg);
                }
                if s.window.frames >= APART_WINDOW {
                    s.window = ApartWindow::default();
                }
                v
            }
        };
        self.read.push(ReadFrame {
            sensor: i as u8,
            raw_us: raw.unwrap_or(0),
            values,
        });
    }

    /// Runs the timestamp gate over the frames collected from one read.
    fn judge_read(&mut self, arrival: Instant, sink: &mut dyn SampleSink) {
        let arrival_s = arrival.saturating_duration_since(self.epoch).as_secs_f64();
        let n = self.read.len();
        for j in 0..n {
            let fr = self.read[j];
            let Some((gyro, accel, mag)) = fr.values else {
                continue;
            };
            let next = self.read[j + 1..]
                .iter()
                .find(|o| o.sensor == fr.sensor && o.values.is_some())
                .map(|o| o.raw_us);
            let s = &mut self.sensors[fr.sensor as usize];
            let role = s.role;
            let item = Values {
                gyro,
                accel,
                mag,
                arrival,
            };
            let jumps = &mut s.jumps;
            let outcome = s.gate.check(fr.raw_us, arrival_s, next, item, &mut |a| {
                let v = a.item;
                let vals = [
                    v.gyro[0], v.gyro[1], v.gyro[2], v.accel[0], v.accel[1], v.accel[2],
                ];
                jumps.push(vals, a.sensor_us, a, &mut |a| emit(role, a, sink));
            });
            if let GateOutcome::Anchored {
                clock_reset: true, ..
            } = outcome
            {
                sink.event(DriverEvent::ClockReset {
                    role,
                    reason: "sensor timestamps jumped; clock estimate restarted".into(),
                });
            }
            if matches!(
                outcome,
                GateOutcome::Accepted | GateOutcome::Anchored { .. }
            ) {
                s.last_frame_at = Some(arrival);
            }
            s.sync_counts();
        }
        self.read.clear();
    }
}

/// The decoder's streamed length for sensors with these guards: one length when they
/// share it, None (any length: the header's length field delimits) when they do not.
fn stream_len(guards: impl Iterator<Item = Guard>) -> Option<u8> {
    let mut len = None;
    for g in guards {
        match len {
            None => len = Some(g.payload_len()),
            Some(l) if l != g.payload_len() => return None,
            Some(_) => {}
        }
    }
    len.or(Some(STREAM_PAYLOAD_LEN))
}

/// Gyro (rad/s) and accelerometer (g) from a 24-byte 0x26/0x27 payload, if finite and in
/// range.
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

fn emit(role: SensorRole, a: Accepted<Values>, sink: &mut dyn SampleSink) {
    let (g, acc, m) = (a.item.gyro, a.item.accel, a.item.mag);
    sink.sample(DriverSample {
        sample: ImuSample {
            sensor: role,
            time_s: a.host_time_s,
            gyro: [f64::from(g[0]), f64::from(g[1]), f64::from(g[2])],
            accel: [
                f64::from(acc[0]) * STANDARD_GRAVITY,
                f64::from(acc[1]) * STANDARD_GRAVITY,
                f64::from(acc[2]) * STANDARD_GRAVITY,
            ],
            mag: m.map(|m| m.map(|x| f64::from(x) * MICROTESLA_PER_GAUSS)),
        },
        sensor_time_us: a.sensor_us,
        arrival: a.item.arrival,
    });
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::codec::{ResponseHeader, encode_reply};
    use std::time::Duration;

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
        streamed(fields, ts, lid, &[g, a])
    }

    /// A streamed frame whose payload is `vectors` (big-endian f32, in order).
    fn streamed(fields: HeaderFields, ts: u32, lid: u8, vectors: &[[f32; 3]]) -> Vec<u8> {
        let mut p = Vec::new();
        for v in vectors.iter().flatten() {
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

    fn processor(
        fields: HeaderFields,
        lids: &[Option<u8>],
        epoch: Instant,
    ) -> (StreamProcessor, Vec<Arc<SensorCounters>>, Arc<PortCounters>) {
        let pc = Arc::new(PortCounters::default());
        let cs: Vec<Arc<SensorCounters>> = lids.iter().map(|_| Arc::default()).collect();
        let p = StreamProcessor::new(
            fields,
            5000,
            lids.iter()
                .zip(&cs)
                .zip(SensorRole::ALL)
                .map(|((&lid, c), role)| StreamSensor {
                    role,
                    lid,
                    counters: c.clone(),
                    guard: Guard::Neighbours,
                })
                .collect(),
            ClockConfig::default(),
            1000.0,
            epoch,
            pc.clone(),
        );
        (p, cs, pc)
    }

    fn wired(epoch: Instant) -> (StreamProcessor, Arc<SensorCounters>, Arc<PortCounters>) {
        let (p, mut cs, pc) = processor(HeaderFields::ROBUST_WIRED, &[None], epoch);
        (p, cs.remove(0), pc)
    }

    use crate::driver::test_rng::Rng;

    /// One frame of a test stream: sensor index, timestamp on the wire, the true
    /// timestamp, arrival (µs since the epoch), gyro x (a unique tag).
    #[derive(Clone, Copy, Debug)]
    struct F {
        lid: u8,
        ts: u32,
        true_ts: u32,
        at_us: u64,
        tag: f32,
    }

    /// Feeds frames grouped into reads by equal arrival.
    fn feed_all(
        p: &mut StreamProcessor,
        fields: HeaderFields,
        epoch: Instant,
        fs: &[F],
    ) -> Collect {
        let mut sink = Collect::default();
        let mut i = 0;
        while i < fs.len() {
            let mut bytes = Vec::new();
            let at = fs[i].at_us;
            while i < fs.len() && fs[i].at_us == at {
                let f = fs[i];
                bytes.extend(frame(
                    fields,
                    f.ts,
                    f.lid,
                    [f.tag, 0.0, 0.0],
                    [0.0, 0.0, 1.0],
                ));
                i += 1;
            }
            p.feed(&bytes, epoch + Duration::from_micros(at), &mut sink);
        }
        p.flush_held(&mut sink);
        sink
    }

    /// A sensor sampling at irregular intervals in `[lo_ms, hi_ms]` (its filter loop),
    /// clock `offset` µs at host time 0 and `ppm` fast, frames delivered `delay` µs (plus
    /// up to `jitter_us`) after their sample, in bursts of up to `burst` frames (a burst
    /// is released when its last frame is sent), `loss` of frames lost.
    #[allow(clippy::too_many_arguments)]
    fn sensor_stream(
        rng: &mut Rng,
        lid: u8,
        offset: u32,
        ppm: f64,
        n: usize,
        (lo_ms, hi_ms): (f64, f64),
        jitter_us: f64,
        burst: usize,
        loss: f64,
    ) -> Vec<F> {
        let mut out = Vec::new();
        let mut t_us = 20_000.0;
        let mut pending: Vec<F> = Vec::new();
        let mut burst_len = 1 + (rng.f() * burst as f64) as usize;
        for k in 0..n {
            t_us += (lo_ms + (hi_ms - lo_ms) * rng.f()) * 1000.0;
            let ts = offset.wrapping_add((t_us * (1.0 + ppm * 1e-6)) as u64 as u32);
            let at = (t_us + 300.0 + jitter_us * rng.f()) as u64;
            let f = F {
                lid,
                ts,
                true_ts: ts,
                at_us: at,
                tag: (k as f32 + f32::from(lid) * 100_000.0) * 1e-4,
            };
            if rng.f() < loss {
                continue;
            }
            pending.push(f);
            if pending.len() >= burst_len {
                let release = pending.last().unwrap().at_us;
                for mut p in pending.drain(..) {
                    p.at_us = release;
                    out.push(p);
                }
                burst_len = 1 + (rng.f() * burst as f64) as usize;
            }
        }
        if let Some(release) = pending.last().map(|p| p.at_us) {
            for mut p in pending.drain(..) {
                p.at_us = release;
                out.push(p);
            }
        }
        out
    }

    fn merge(mut streams: Vec<Vec<F>>) -> Vec<F> {
        let mut all: Vec<F> = streams.drain(..).flatten().collect();
        all.sort_by_key(|f| f.at_us);
        all
    }

    fn accounted(c: &SensorCounters) -> (u64, u64) {
        let l = |a: &std::sync::atomic::AtomicU64| a.load(Ordering::Relaxed);
        (
            l(&c.received),
            l(&c.frames)
                + l(&c.timestamp_rejects)
                + l(&c.value_rejects)
                + l(&c.bad_frames)
                + l(&c.jump_rejects)
                + l(&c.copies_rejects),
        )
    }

    /// A 3-slot frame: 0x25 = (`g`, `a`, `m`), then 0x26 = `g2`, 0x27 = `a2`.
    #[allow(clippy::too_many_arguments)]
    fn frame3(
        fields: HeaderFields,
        ts: u32,
        lid: u8,
        g: [f32; 3],
        a: [f32; 3],
        m: [f32; 3],
        g2: [f32; 3],
        a2: [f32; 3],
    ) -> Vec<u8> {
        streamed(fields, ts, lid, &[g, a, m, g2, a2])
    }

    fn copies_processor(
        fields: HeaderFields,
        lids: &[Option<u8>],
        epoch: Instant,
    ) -> (StreamProcessor, Vec<Arc<SensorCounters>>) {
        let pc = Arc::new(PortCounters::default());
        let cs: Vec<Arc<SensorCounters>> = lids.iter().map(|_| Arc::default()).collect();
        let p = StreamProcessor::new(
            fields,
            5000,
            lids.iter()
                .zip(&cs)
                .zip(SensorRole::ALL)
                .map(|((&lid, c), role)| StreamSensor {
                    role,
                    lid,
                    counters: c.clone(),
                    guard: Guard::Copies,
                })
                .collect(),
            ClockConfig::default(),
            1000.0,
            epoch,
            pc,
        );
        (p, cs)
    }

    /// Copies mode: a frame is taken only when 0x25's gyro and accelerometer equal
    /// 0x26/0x27's bit for bit; the compass goes into the sample in µT; a 24-byte frame
    /// (not the configured slots) is not taken; a non-finite compass is left out and
    /// counted, its gyro and accelerometer taken.
    #[test]
    fn copies_are_compared_bit_for_bit() {
        let epoch = Instant::now();
        let (mut p, cs) = copies_processor(HeaderFields::ROBUST_WIRED, &[None], epoch);
        let c = &cs[0];
        assert_eq!(c.guard.load(Ordering::Relaxed), Guard::Copies.code());
        let mut sink = Collect::default();
        let m = [0.2f32, -0.05, -0.45];
        for k in 0..100u32 {
            let g = [0.01 * k as f32, 0.5, -0.25];
            let a = [0.0, 0.001 * k as f32, 1.0];
            let b = match k {
                // One bit of 0x26's gyro y (a pair of flips that cancel inside 0x26 would
                // look the same to this test: the copies differ).
                30 => {
                    let mut g2 = g;
                    g2[1] = f32::from_bits(g2[1].to_bits() ^ (1 << 20));
                    frame3(HeaderFields::ROBUST_WIRED, k * 5000, 0, g, a, m, g2, a)
                }
                // Bit 7 of 0x25's accelerometer z, first byte (the sign).
                40 => {
                    let mut a1 = a;
                    a1[2] = -a1[2];
                    frame3(HeaderFields::ROBUST_WIRED, k * 5000, 0, g, a1, m, g, a)
                }
                50 => frame(HeaderFields::ROBUST_WIRED, k * 5000, 0, g, a),
                60 => frame3(
                    HeaderFields::ROBUST_WIRED,
                    k * 5000,
                    0,
                    g,
                    a,
                    [f32::NAN, 0.0, 0.0],
                    g,
                    a,
                ),
                _ => frame3(HeaderFields::ROBUST_WIRED, k * 5000, 0, g, a, m, g, a),
            };
            p.feed(
                &b,
                epoch + Duration::from_micros(u64::from(k) * 5000 + 300),
                &mut sink,
            );
        }
        p.flush_held(&mut sink);
        assert_eq!(sink.samples.len(), 97);
        assert_eq!(c.copies_rejects.load(Ordering::Relaxed), 2);
        // The 24-byte frame does not have the configured length: the decoder skips it as
        // misaligned (a framing error of the port), it never reaches the sensor.
        assert_eq!(c.received.load(Ordering::Relaxed), 99);
        assert_eq!(c.bad_frames.load(Ordering::Relaxed), 0);
        assert_eq!(c.mag_rejects.load(Ordering::Relaxed), 1);
        assert_eq!(c.jump_rejects.load(Ordering::Relaxed), 0);
        for s in &sink.samples {
            let k = s.sensor_time_us / 5000;
            assert!(![30, 40, 50].contains(&k), "{s:?}");
            assert_eq!(s.sample.gyro[0] as f32, 0.01 * k as f32);
            match s.sample.mag {
                None => assert_eq!(k, 60),
                Some(mm) => {
                    for i in 0..3 {
                        assert!((mm[i] - f64::from(m[i]) * 100.0).abs() < 1e-4, "{mm:?}");
                    }
                }
            }
        }
        let (rx, acc) = accounted(c);
        assert_eq!(rx, acc);
        assert!(
            p.take_fallback().is_none(),
            "two bad frames are no firmware fault"
        );
    }

    /// A sensor whose 0x25 comes from another sample than 0x26/0x27 (copies apart in many
    /// bits): after more than 10 such frames it is switched to the neighbour test, once;
    /// from then on its 60-byte frames (in flight) and the 24-byte frames of the 2-slot
    /// set are taken; the others on the port stay in copies mode.
    #[test]
    fn copies_that_come_apart_fall_back_to_the_neighbour_test() {
        let epoch = Instant::now();
        let lids = [Some(0), Some(1)];
        let (mut p, cs) = copies_processor(HeaderFields::ROBUST_WIRELESS, &lids, epoch);
        let mut sink = Collect::default();
        let m = [0.2f32, 0.0, -0.45];
        let mut fallbacks = Vec::new();
        for k in 0..300u32 {
            let t = k as f32 * 0.005;
            let g = [(3.0 * t).sin(), 0.5 + 0.1 * t, -0.25];
            let a = [0.1 * (2.0 * t).cos(), 0.01, 1.0];
            // 2 ms earlier: every value differs.
            let te = t - 0.002;
            let ge = [(3.0 * te).sin(), 0.5 + 0.1 * te, -0.25];
            let ae = [0.1 * (2.0 * te).cos(), 0.01, 1.0];
            let mut bytes = frame3(HeaderFields::ROBUST_WIRELESS, k * 5000, 0, g, a, m, g, a);
            // lid 1: apart, 3 slots until the fallback reached it, then 2.
            bytes.extend(if fallbacks.is_empty() || k % 2 == 0 {
                frame3(
                    HeaderFields::ROBUST_WIRELESS,
                    k * 5000 + 7,
                    1,
                    ge,
                    ae,
                    m,
                    g,
                    a,
                )
            } else {
                frame(HeaderFields::ROBUST_WIRELESS, k * 5000 + 7, 1, g, a)
            });
            p.feed(
                &bytes,
                epoch + Duration::from_micros(u64::from(k) * 5000 + 300),
                &mut sink,
            );
            if let Some(f) = p.take_fallback() {
                fallbacks.push((k, f));
            }
        }
        p.flush_held(&mut sink);
        assert_eq!(fallbacks.len(), 1, "{fallbacks:?}");
        let (at, (i, why)) = &fallbacks[0];
        assert_eq!((*at, *i), (10, 1), "{why}");
        assert!(why.contains("different samples"), "{why}");
        assert_eq!(
            p.guards().collect::<Vec<_>>(),
            [Guard::Copies, Guard::Neighbours]
        );
        assert_eq!(
            cs[1].guard.load(Ordering::Relaxed),
            Guard::Neighbours.code()
        );
        assert_eq!(cs[1].copies_rejects.load(Ordering::Relaxed), 11);
        let of = |role| {
            sink.samples
                .iter()
                .filter(|s| s.sample.sensor == role)
                .count()
        };
        assert_eq!(of(SensorRole::ALL[0]), 300);
        assert_eq!(of(SensorRole::ALL[1]), 289);
        assert!(
            sink.samples
                .iter()
                .filter(|s| s.sample.sensor == SensorRole::ALL[1])
                .all(|s| s.sample.mag.is_none()),
            "no compass without the copies"
        );
        for c in &cs {
            let (rx, acc) = accounted(c);
            assert_eq!(rx, acc);
            assert_eq!(c.jump_rejects.load(Ordering::Relaxed), 0);
        }
    }

    #[test]
    fn decodes_converts_units_and_counts_gaps() {
        let epoch = Instant::now();
        let (mut p, c, _) = wired(epoch);
        let mut sink = Collect::default();
        let mut t = epoch;
        for k in 0..40u32 {
            if k == 20 || k == 21 {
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
        // The neighbour test holds the last frame until the next one or the session's end.
        assert_eq!(sink.samples.len(), 37);
        p.flush_held(&mut sink);
        assert_eq!(sink.samples.len(), 38);
        let s = sink.samples[0];
        assert_eq!(s.sample.sensor, SensorRole::Tibia);
        assert_eq!(s.sensor_time_us, 1_000_000);
        assert_eq!(s.sample.gyro, [0.5, -0.25, 0.125]);
        assert!((s.sample.accel[2] - 9.80665).abs() < 1e-9);
        assert_eq!(c.frames.load(Ordering::Relaxed), 38);
        assert_eq!(c.received.load(Ordering::Relaxed), 38);
        assert_eq!(c.gaps.load(Ordering::Relaxed), 1);
        assert_eq!(c.lost_frames.load(Ordering::Relaxed), 2);
        let last = sink.samples.last().unwrap();
        assert_eq!(last.arrival, t);
        assert!((last.sample.time_s - (0.195 + 0.0007)).abs() < 1e-6);
        assert!((f64::from_bits(c.interval_us_bits.load(Ordering::Relaxed)) - 5000.0).abs() < 1.0);
    }

    /// The first case: ~90 Hz irregular sample stamps (9–13 ms), asked for 200 Hz,
    /// over a dongle in bursts, three sensors: every frame is accepted.
    #[test]
    fn irregular_sample_stamps_in_bursts_are_all_accepted() {
        let epoch = Instant::now();
        let lids = [Some(0), Some(1), Some(2)];
        let (mut p, cs, _) = processor(HeaderFields::ROBUST_WIRELESS, &lids, epoch);
        let mut rng = Rng(0x9E37_79B9_7F4A_7C15);
        let streams = (0..3u8)
            .map(|l| {
                let off = rng.f();
                let ppm = (rng.f() - 0.5) * 200.0;
                sensor_stream(
                    &mut rng,
                    l,
                    (off * 4e9) as u32,
                    ppm,
                    2000,
                    (9.0, 13.0),
                    3000.0,
                    4,
                    0.0,
                )
            })
            .collect();
        let fs = merge(streams);
        let sink = feed_all(&mut p, HeaderFields::ROBUST_WIRELESS, epoch, &fs);
        for (l, c) in cs.iter().enumerate() {
            let (rx, acc) = accounted(c);
            assert_eq!(rx, 2000);
            assert_eq!(acc, 2000, "every frame accounted for");
            assert_eq!(
                c.frames.load(Ordering::Relaxed),
                2000,
                "lid {l}: all accepted"
            );
            assert_eq!(c.clock_resets.load(Ordering::Relaxed), 0);
            let iv = f64::from_bits(c.interval_us_bits.load(Ordering::Relaxed));
            assert!((9000.0..13000.0).contains(&iv), "{iv}");
        }
        for role in SensorRole::ALL {
            let t: Vec<f64> = sink
                .samples
                .iter()
                .filter(|s| s.sample.sensor == role)
                .map(|s| s.sample.time_s)
                .collect();
            assert!(t.windows(2).all(|w| w[1] >= w[0]));
        }
    }

    /// Faster and slower than asked (5 ms asked), changing mid-stream: 10 ms, then 2.5 ms,
    /// then 20 ms, then irregular 9–13 ms. Nothing refused, no clock reset.
    #[test]
    fn any_delivered_interval_and_changes_mid_stream() {
        let epoch = Instant::now();
        let (mut p, c, _) = wired(epoch);
        let mut rng = Rng(77);
        let mut fs = Vec::new();
        let mut t = 10_000.0f64;
        let mut k = 0;
        for (n, lo, hi) in [
            (200, 10.0, 10.0),
            (400, 2.5, 2.5),
            (100, 20.0, 20.0),
            (300, 9.0, 13.0),
        ] {
            for _ in 0..n {
                t += (lo + (hi - lo) * rng.f()) * 1000.0;
                let ts = 123_456u32.wrapping_add(t as u32);
                fs.push(F {
                    lid: 0,
                    ts,
                    true_ts: ts,
                    at_us: (t + 200.0 + 600.0 * rng.f()) as u64,
                    tag: k as f32 * 1e-4,
                });
                k += 1;
            }
        }
        let sink = feed_all(&mut p, HeaderFields::ROBUST_WIRED, epoch, &fs);
        assert_eq!(sink.samples.len(), 1000);
        assert_eq!(c.timestamp_rejects.load(Ordering::Relaxed), 0);
        assert_eq!(c.clock_resets.load(Ordering::Relaxed), 0);
        // False gaps: the first two steps (10 ms) against the asked 5 ms, and up to 9 steps
        // after the change to an 8× slower rate, until the median step follows.
        let gaps = c.gaps.load(Ordering::Relaxed);
        assert!(gaps <= 12, "few false gaps at the rate changes: {gaps}");
    }

    /// Dongle delivery: 2 % loss, 3 ms jitter, bursts of up to 6: every frame that arrives is
    /// accepted, and the losses show up as gaps.
    #[test]
    fn loss_jitter_and_bursts_lose_no_good_frame() {
        let epoch = Instant::now();
        let lids = [Some(0), Some(1), Some(2)];
        let (mut p, cs, _) = processor(HeaderFields::ROBUST_WIRELESS, &lids, epoch);
        let mut rng = Rng(4242);
        let streams: Vec<Vec<F>> = (0..3u8)
            .map(|l| {
                sensor_stream(
                    &mut rng,
                    l,
                    1_000_000 * u32::from(l) + 17,
                    80.0,
                    3000,
                    (10.0, 10.0),
                    3000.0,
                    6,
                    0.02,
                )
            })
            .collect();
        let sent: Vec<usize> = streams.iter().map(Vec::len).collect();
        let fs = merge(streams);
        let _ = feed_all(&mut p, HeaderFields::ROBUST_WIRELESS, epoch, &fs);
        for (l, c) in cs.iter().enumerate() {
            assert_eq!(c.frames.load(Ordering::Relaxed), sent[l] as u64, "lid {l}");
            let lost = c.lost_frames.load(Ordering::Relaxed);
            let truly = 3000 - sent[l] as u64;
            assert!(
                lost.abs_diff(truly) <= truly / 10 + 2,
                "lost {lost} vs {truly}"
            );
        }
    }

    #[test]
    fn clock_reset_back_and_jump_ahead_re_anchor() {
        let epoch = Instant::now();
        let (mut p, c, _) = wired(epoch);
        let mut fs = Vec::new();
        let mut at = 0u64;
        let mut push = |ts: u32, fs: &mut Vec<F>| {
            at += 5000;
            fs.push(F {
                lid: 0,
                ts,
                true_ts: ts,
                at_us: at + 400,
                tag: fs.len() as f32 * 1e-4,
            });
        };
        for j in 0..400u32 {
            push(50_000_000 + j * 5000, &mut fs);
        }
        // Power cycle: the clock restarts at 1234 µs.
        for j in 0..400u32 {
            push(1234 + j * 5000, &mut fs);
        }
        // Set forward by 10 minutes (0x5F).
        for j in 0..400u32 {
            push(600_000_000 + j * 5000, &mut fs);
        }
        let sink = feed_all(&mut p, HeaderFields::ROBUST_WIRED, epoch, &fs);
        assert_eq!(c.clock_resets.load(Ordering::Relaxed), 2);
        assert_eq!(
            sink.events
                .iter()
                .filter(|e| matches!(e, DriverEvent::ClockReset { .. }))
                .count(),
            2
        );
        // The frames that re-anchored are accepted too: nothing lost.
        assert_eq!(sink.samples.len(), 1200);
        let h: Vec<f64> = sink.samples.iter().map(|s| s.sample.time_s).collect();
        assert!(h.windows(2).all(|w| w[1] >= w[0]));
        // Host times stay on the arrival clock across the resets (within a few ms).
        for (s, f) in sink.samples.iter().zip(&fs) {
            assert!(
                (s.sample.time_s - f.at_us as f64 * 1e-6).abs() < 0.03,
                "{s:?}"
            );
        }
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
        p.flush_held(&mut sink);
        assert_eq!(sink.samples.len(), 100);
        assert_eq!(c.timestamp_rejects.load(Ordering::Relaxed), 0);
        let t: Vec<u64> = sink.samples.iter().map(|s| s.sensor_time_us).collect();
        assert_eq!(t[0], u64::from(start));
        assert!(t.windows(2).all(|w| w[1] == w[0] + 5000));
        assert!(*t.last().unwrap() > u64::from(u32::MAX));
        let h: Vec<f64> = sink.samples.iter().map(|s| s.sample.time_s).collect();
        assert!(h.windows(2).all(|w| (w[1] - w[0] - 0.005).abs() < 1e-6));
    }

    /// Corruption proof: every bit of the timestamp flipped in turn in frames of irregular
    /// 9–13 ms streams (wired with 0.5 ms jitter; a dongle with 3 ms jitter and bursts of up
    /// to 4). Flips of bits ≥ 13 (wired) / ≥ 14 (dongle), i.e. errors of 8 / 16 ms and
    /// more, are all refused; smaller ones can hide in the link's own timing noise (they
    /// are then in order and off by less than one sample interval). Accepted sensor times
    /// strictly increase, and at most one good frame is lost per four flips.
    #[test]
    fn flipped_timestamp_bits_are_never_taken_as_real_time() {
        // (header, lids, burst, jitter µs, largest undetectable error µs)
        for (fields, lids, burst, jitter, worst) in [
            (HeaderFields::ROBUST_WIRED, vec![None], 1usize, 500.0, 8192),
            (
                HeaderFields::ROBUST_WIRELESS,
                vec![Some(0), Some(1), Some(2)],
                4,
                3000.0,
                16384,
            ),
        ] {
            let epoch = Instant::now();
            let (mut p, cs, _) = processor(fields, &lids, epoch);
            let mut rng = Rng(0xC0FFEE);
            let mut streams: Vec<Vec<F>> = (0..lids.len() as u8)
                .map(|l| {
                    let off = (rng.f() * 4e9) as u32;
                    sensor_stream(
                        &mut rng,
                        l,
                        off,
                        50.0,
                        4000,
                        (9.0, 13.0),
                        jitter,
                        burst,
                        0.0,
                    )
                })
                .collect();
            let mut flips = [[0u32; 2]; 32]; // per bit: [flipped, accepted]
            for s in &mut streams {
                for (k, f) in s.iter_mut().enumerate() {
                    if k >= 100 && k % 9 == 4 {
                        let bit = (k / 9) % 32;
                        f.ts ^= 1 << bit;
                        flips[bit][0] += 1;
                    }
                }
            }
            let fs = merge(streams);
            let sink = feed_all(&mut p, fields, epoch, &fs);
            let by_tag: std::collections::HashMap<u32, F> =
                fs.iter().map(|f| (f.tag.to_bits(), *f)).collect();
            let mut good_missing = fs.iter().filter(|f| f.ts == f.true_ts).count();
            for s in &sink.samples {
                let f = by_tag[&(s.sample.gyro[0] as f32).to_bits()];
                if f.ts == f.true_ts {
                    good_missing -= 1;
                    continue;
                }
                let bit = (f.ts ^ f.true_ts).trailing_zeros() as usize;
                flips[bit][1] += 1;
                let err = i64::from(f.ts.wrapping_sub(f.true_ts) as i32);
                assert!(
                    err.abs() < worst,
                    "{fields:?}: bit {bit} accepted with an error of {err} µs"
                );
            }
            let bad = flips.iter().map(|b| b[0]).sum::<u32>() as usize;
            eprintln!("{fields:?}: per bit (flipped, accepted): {flips:?}");
            assert!(flips[14..].iter().all(|b| b[1] == 0), "{flips:?}");
            assert!(
                good_missing <= bad / 4,
                "{good_missing} good frames refused for {bad} flips"
            );
            // Order: per sensor, accepted sensor times strictly increase.
            for role in SensorRole::ALL.iter().take(lids.len()) {
                let t: Vec<u64> = sink
                    .samples
                    .iter()
                    .filter(|s| s.sample.sensor == *role)
                    .map(|s| s.sensor_time_us)
                    .collect();
                assert!(t.windows(2).all(|w| w[1] > w[0]), "{role}");
            }
            for c in &cs {
                let (rx, acc) = accounted(c);
                assert!(rx - acc <= 4, "{rx} received, {acc} accounted");
                assert_eq!(c.clock_resets.load(Ordering::Relaxed), 0);
            }
        }
    }

    /// A corrupted logical id sends a frame to another sensor: its timestamp is on the other
    /// sensor's clock, so the gate refuses it.
    #[test]
    fn a_frame_routed_to_the_wrong_sensor_is_refused() {
        let epoch = Instant::now();
        let lids = [Some(0), Some(1)];
        let (mut p, cs, _) = processor(HeaderFields::ROBUST_WIRELESS, &lids, epoch);
        let mut rng = Rng(99);
        let mut streams: Vec<Vec<F>> = [(0u8, 5_000_000u32), (1, 900_000_000)]
            .iter()
            .map(|&(l, off)| {
                sensor_stream(&mut rng, l, off, 0.0, 1000, (9.0, 13.0), 2000.0, 3, 0.0)
            })
            .collect();
        let mut moved = 0;
        for (k, f) in streams[1].iter_mut().enumerate() {
            if k > 50 && k % 20 == 0 {
                f.lid = 0; // bit 0 of lid 1 flipped
                moved += 1;
            }
        }
        let fs = merge(streams);
        let sink = feed_all(&mut p, HeaderFields::ROBUST_WIRELESS, epoch, &fs);
        let tibia_wrong = sink
            .samples
            .iter()
            .filter(|s| s.sample.sensor == SensorRole::Tibia && s.sample.gyro[0] >= 9.0)
            .count();
        assert_eq!(tibia_wrong, 0, "no thigh frame became a tibia sample");
        assert_eq!(cs[0].timestamp_rejects.load(Ordering::Relaxed), moved);
        assert_eq!(cs[0].frames.load(Ordering::Relaxed), 1000);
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
        // Feed in awkward chunk sizes, at the pace of the frames (32 bytes per 5 ms).
        for (j, chunk) in bytes.chunks(7).enumerate() {
            p.feed(
                chunk,
                epoch + Duration::from_micros(j as u64 * 7 * 5000 / 32 + 300),
                &mut sink,
            );
        }
        p.flush_held(&mut sink);
        assert_eq!(sink.samples.len(), 18);
        assert_eq!(c.value_rejects.load(Ordering::Relaxed), 1);
        assert!(pc.checksum_errors.load(Ordering::Relaxed) >= 1);
        assert!(pc.framing_errors.load(Ordering::Relaxed) >= 1);
        assert!(sink.samples.iter().all(|s| s.sample.gyro == [0.0; 3]));
        let (rx, acc) = accounted(&c);
        assert_eq!(rx, acc);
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
                    guard: Guard::Neighbours,
                },
                StreamSensor {
                    role: SensorRole::Thigh,
                    lid: Some(0),
                    counters: cs[1].clone(),
                    guard: Guard::Neighbours,
                },
                StreamSensor {
                    role: SensorRole::Back,
                    lid: Some(5),
                    counters: cs[2].clone(),
                    guard: Guard::Neighbours,
                },
            ],
            ClockConfig::default(),
            1000.0,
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
        p.flush_held(&mut sink);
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
}
