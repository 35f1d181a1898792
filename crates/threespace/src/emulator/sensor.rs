//! One emulated sensor: settings, clock, streaming schedule and the data it reports.

/// Full scale of the emulated accelerometer, g: the 3-Space 2.x's widest range, ±8 g.
pub const FULL_SCALE_G: f64 = 8.0;
/// Full scale of the emulated rate gyro, rad/s: the widest range, ±2000 °/s.
pub const FULL_SCALE_RAD_S: f64 = 2000.0 * std::f64::consts::PI / 180.0;

use super::{FIRMWARE_VERSION, STANDARD_GRAVITY, SensorSpec, TrackSample, hardware_version};
use crate::codec::{DeviceClass, Framing, HeaderFields, StreamSlots, cmd};
use std::collections::HashMap;
use std::sync::Arc;

/// Result of one command.
pub(super) enum Outcome {
    /// Success with the return payload (empty for setters).
    Ok(Vec<u8>),
    /// Failure: status ≠ 0, no payload.
    Fail,
}

/// Streaming interval used when the host asks for 0 ("as fast as the filter runs"), µs.
const FASTEST_INTERVAL_US: u32 = 1000;

/// How streamed frames are stamped and scheduled (see `docs/sensor-timing.md`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum TimestampMode {
    /// Frame k is stamped `start + delay + k × interval` on the sensor's clock and carries
    /// the track interpolated at its due time (an exact streaming grid).
    #[default]
    Grid,
    /// Each frame carries one sample of the track, stamped with the sensor clock at that
    /// sample's own time (irregular, as the track's rows); at every streaming tick the
    /// newest sample not sent yet goes out, so a sensor whose samples come slower than
    /// asked delivers at the sample rate, one asked slower skips samples.
    Sample,
}

#[derive(Clone, Debug)]
struct StreamRun {
    /// Host time streaming was started, s.
    started_s: f64,
    /// The sensor clock when streaming was started, µs (frame k is stamped
    /// `start_us + delay + k × interval`, an exact grid on the sensor's own clock).
    start_us: u32,
    /// Index of the next frame (grid) or of the next streaming tick (sample).
    next_k: u64,
    /// Sample mode: host time of the newest sample sent, s.
    last_sample_s: f64,
}

/// Orientation integrated from the gyro: unit quaternion [x, y, z, w] taking sensor-frame
/// vectors into the world frame.
#[derive(Clone, Debug)]
struct Attitude {
    q: [f64; 4],
    last_s: Option<f64>,
}

#[derive(Clone, Debug)]
pub(super) struct SensorState {
    pub(super) spec: SensorSpec,
    wireless: bool,
    pub(super) wired_header: HeaderFields,
    slots: StreamSlots,
    interval_us: u32,
    duration_us: u32,
    delay_us: u32,
    run: Option<StreamRun>,
    pub(super) stream_with_header: bool,
    axes: u8,
    tare: [f64; 4],
    attitude: Attitude,
    clock_set_at_s: f64,
    clock_set_us: f64,
    rate: f64,
    settings: HashMap<String, Vec<u8>>,
    pub(super) mode: TimestampMode,
    /// Sample mode: the track row whose exact values the next payload carries.
    exact_row: Option<usize>,
    /// The clock setting before the last `set_clock` (set at s, value µs).
    prev_clock: Option<(f64, f64)>,
    /// A command this sensor's firmware refuses as a streaming slot (fault switch; kept
    /// across power cycles).
    pub(super) refused_slot: Option<u8>,
    /// 0x25 is filled from a sample [`APART_S`] earlier than the other slots (fault switch:
    /// a firmware that samples slots apart; kept across power cycles).
    pub(super) copies_apart: bool,
}

/// How much earlier 0x25 is sampled than 0x26/0x27 with `copies_apart`, s.
pub const APART_S: f64 = 0.002;

impl SensorState {
    pub(super) fn new(spec: SensorSpec, wireless: bool) -> SensorState {
        let rate = 1.0 + spec.clock_drift_ppm * 1e-6;
        let offset = f64::from(spec.clock_offset_us);
        let mut s = SensorState {
            spec,
            wireless,
            wired_header: HeaderFields::NONE,
            slots: StreamSlots::default(),
            interval_us: 0,
            duration_us: u32::MAX,
            delay_us: 0,
            run: None,
            stream_with_header: false,
            axes: 0,
            tare: [0.0, 0.0, 0.0, 1.0],
            attitude: Attitude {
                q: [0.0, 0.0, 0.0, 1.0],
                last_s: None,
            },
            clock_set_at_s: 0.0,
            clock_set_us: offset,
            rate,
            settings: HashMap::new(),
            mode: TimestampMode::Grid,
            exact_row: None,
            prev_clock: None,
            refused_slot: None,
            copies_apart: false,
        };
        s.reset(0.0, false);
        s
    }

    /// Power-on defaults; `restart_clock` sets the clock to 0 µs at `now_s`.
    pub(super) fn reset(&mut self, now_s: f64, restart_clock: bool) {
        self.wired_header = HeaderFields::NONE;
        self.slots = StreamSlots::default();
        self.interval_us = 0;
        self.duration_us = u32::MAX;
        self.delay_us = 0;
        self.run = None;
        self.stream_with_header = false;
        self.axes = 0;
        self.tare = [0.0, 0.0, 0.0, 1.0];
        self.settings.clear();
        if restart_clock {
            self.clock_set_at_s = now_s;
            self.clock_set_us = 0.0;
            self.prev_clock = None;
        }
    }

    /// The sensor's clock at host time `now_s`, µs (u32, wrapping). A time before the
    /// clock was last set reads the clock as it ran then (a sample taken just before a
    /// clock reset keeps its old stamp).
    pub(super) fn clock_us(&self, now_s: f64) -> u32 {
        let (at, set) = match self.prev_clock {
            Some((at, set)) if now_s < self.clock_set_at_s => (at, set),
            _ => (self.clock_set_at_s, self.clock_set_us),
        };
        let us = set + (now_s - at) * 1e6 * self.rate;
        (us.rem_euclid(4_294_967_296.0)) as u64 as u32
    }

    fn interval(&self) -> u32 {
        if self.interval_us == 0 {
            FASTEST_INTERVAL_US
        } else {
            self.interval_us
        }
    }

    /// Sample mode is possible: a track with at least two rows over a positive span.
    fn sampled(&self) -> bool {
        self.mode == TimestampMode::Sample && self.track_period().is_some()
    }

    /// Loop period of the track, s (as [`sample_track`] loops it).
    fn track_period(&self) -> Option<f64> {
        let t = &self.spec.track;
        let (first, last) = (t.first()?, t.last()?);
        let span = last.time_s - first.time_s;
        (t.len() >= 2 && span > 0.0 && last.time_s > 0.0)
            .then(|| last.time_s + span / (t.len() - 1) as f64)
    }

    /// The first track sample strictly after host time `t`: (host time, row).
    fn sample_after(&self, t: f64) -> Option<(f64, usize)> {
        let period = self.track_period()?;
        let track = &self.spec.track;
        let n = (t / period).floor();
        let tt = t - n * period;
        let i = track.partition_point(|s| s.time_s <= tt);
        Some(if i < track.len() {
            (n * period + track[i].time_s, i)
        } else {
            ((n + 1.0) * period + track[0].time_s, 0)
        })
    }

    /// The newest track sample at or before host time `t`: (host time, row).
    fn sample_at_or_before(&self, t: f64) -> Option<(f64, usize)> {
        let period = self.track_period()?;
        let track = &self.spec.track;
        let n = (t / period).floor();
        let tt = t - n * period;
        let i = track.partition_point(|s| s.time_s <= tt);
        if i > 0 {
            Some((n * period + track[i - 1].time_s, i - 1))
        } else if n >= 1.0 {
            Some((
                (n - 1.0) * period + track[track.len() - 1].time_s,
                track.len() - 1,
            ))
        } else {
            None
        }
    }

    /// Host time of streaming tick `k` of the current run.
    fn tick_time(&self, run: &StreamRun, k: u64) -> f64 {
        let sensor_us = f64::from(self.delay_us) + k as f64 * f64::from(self.interval());
        run.started_s + sensor_us * 1e-6 / self.rate
    }

    fn past_duration(&self, k: u64) -> bool {
        self.duration_us != u32::MAX
            && k as f64 * f64::from(self.interval()) > f64::from(self.duration_us)
    }

    /// Host time of the next frame, if streaming with at least one slot.
    pub(super) fn next_frame_time(&self) -> Option<f64> {
        let run = self.run.as_ref()?;
        self.slots.active().next()?;
        if self.sampled() {
            // The first tick at or after the next sample not sent yet.
            let (s_next, _) = self.sample_after(run.last_sample_s)?;
            let tick_s = f64::from(self.interval()) * 1e-6 / self.rate;
            let base = self.tick_time(run, 0);
            let k = (((s_next - base) / tick_s).ceil().max(0.0) as u64).max(run.next_k);
            if self.past_duration(k) {
                return None;
            }
            return Some(self.tick_time(run, k));
        }
        if self.past_duration(run.next_k) {
            return None;
        }
        Some(self.tick_time(run, run.next_k))
    }

    /// Builds the frame due at host time `t` and advances the schedule: (timestamp µs,
    /// payload). Sample mode: the newest sample at or before `t`, stamped with the sensor
    /// clock at its own time.
    pub(super) fn take_frame(&mut self, t: f64) -> Option<(u32, Vec<u8>)> {
        if self.sampled() {
            let (s_t, row) = self.sample_at_or_before(t)?;
            let tick_s = f64::from(self.interval()) * 1e-6 / self.rate;
            let run = self.run.as_mut()?;
            run.last_sample_s = s_t.max(run.last_sample_s);
            run.next_k = ((t - run.started_s) / tick_s + 1e-9).floor() as u64 + 1;
            let ts = self.clock_us(s_t);
            self.exact_row = Some(row);
            let payload = self.batch(s_t);
            self.exact_row = None;
            return Some((ts, payload));
        }
        let interval = u64::from(self.interval());
        let delay = u64::from(self.delay_us);
        let run = self.run.as_mut()?;
        let k = run.next_k;
        run.next_k += 1;
        let ts = ((u64::from(run.start_us) + delay + k * interval) % (1u64 << 32)) as u32;
        let payload = self.batch(t);
        Some((ts, payload))
    }

    /// Sets the sensor's clock to `to_us` at host time `now_s` (0x5F, or a clock reset
    /// fault) while it may be streaming: the grid continues from the new clock value.
    pub(super) fn set_clock(&mut self, now_s: f64, to_us: u32) {
        self.prev_clock = Some((self.clock_set_at_s, self.clock_set_us));
        self.clock_set_at_s = now_s;
        self.clock_set_us = f64::from(to_us);
        let interval = u64::from(self.interval());
        let delay = u64::from(self.delay_us);
        if let Some(run) = self.run.clone() {
            let t_next = self.tick_time(&run, run.next_k);
            let at_next = u64::from(self.clock_us(t_next));
            let back = (delay + run.next_k * interval) % (1u64 << 32);
            if let Some(r) = self.run.as_mut() {
                r.start_us = ((at_next + (1u64 << 32) - back) % (1u64 << 32)) as u32;
            }
        }
    }

    /// Stops streaming.
    pub(super) fn stop_streaming(&mut self) {
        self.run = None;
    }

    /// Gyro (0x26, else 0x25's first three) and accel (0x27, else 0x25's second three) in
    /// a streamed payload built from the current slots.
    pub(super) fn gyro_accel_of(&self, payload: &[u8]) -> (Option<[f32; 3]>, Option<[f32; 3]>) {
        let class = if self.wireless {
            DeviceClass::Wl
        } else {
            DeviceClass::Usb
        };
        let Some(parts) = self.slots.split(class, payload) else {
            return (None, None);
        };
        let v3 = |p: &[u8], at: usize| crate::codec::be::f32s_at::<3>(p, at).ok();
        // 0x26/0x27 first: with both (the driver's 3-slot set), the values the driver
        // takes; 0x25's are the same unless the copies are apart.
        let (mut g, mut a, mut g25, mut a25) = (None, None, None, None);
        for (c, p) in parts {
            match c {
                0x26 => g = g.or(v3(p, 0)),
                0x27 => a = a.or(v3(p, 0)),
                0x25 => {
                    g25 = g25.or(v3(p, 0));
                    a25 = a25.or(v3(p, 12));
                }
                _ => {}
            }
        }
        (g.or(g25), a.or(a25))
    }

    /// Skips the schedule forward so that no frame is due before `now_s - 1 s`.
    pub(super) fn catch_up(&mut self, now_s: f64) {
        if self.sampled() {
            if let Some(run) = self.run.as_mut()
                && now_s - run.last_sample_s > 1.0
                && now_s - run.started_s > 1.0
            {
                run.last_sample_s = now_s - 1.0;
            }
            return;
        }
        let interval_s = f64::from(self.interval()) * 1e-6 / self.rate;
        let delay_s = f64::from(self.delay_us) * 1e-6 / self.rate;
        if let Some(run) = self.run.as_mut() {
            let due = run.started_s + delay_s + run.next_k as f64 * interval_s;
            if now_s - due > 1.0 {
                run.next_k = ((now_s - run.started_s - delay_s) / interval_s)
                    .floor()
                    .max(0.0) as u64;
            }
        }
    }

    /// The concatenated slot payloads at host time `t`.
    fn batch(&mut self, t: f64) -> Vec<u8> {
        let mut out = Vec::with_capacity(64);
        let slots = self.slots;
        for c in slots.active() {
            let p = if self.copies_apart && c == crate::codec::cmd::GET_ALL_CORRECTED {
                let row = self.exact_row.take();
                let p = self.data(c, t - APART_S);
                self.exact_row = row;
                p
            } else {
                self.data(c, t)
            };
            if let Some(p) = p {
                out.extend(p);
            }
        }
        out
    }

    /// Interpolated track sample at host time `t` (looping), gyro rad/s and accel g, after
    /// the axis-direction remap.
    fn sample(&self, t: f64) -> ([f64; 3], [f64; 3]) {
        let (g, a) = match self.exact_row.and_then(|i| self.spec.track.get(i)) {
            Some(r) => (r.gyro_rad_s.map(f64::from), r.accel_m_s2.map(f64::from)),
            None => sample_track(&self.spec.track, t),
        };
        // A real sensor saturates at its full scale (the widest 2.x ranges).
        let a_g = a.map(|v| (v / f64::from(STANDARD_GRAVITY)).clamp(-FULL_SCALE_G, FULL_SCALE_G));
        let g = g.map(|v| v.clamp(-FULL_SCALE_RAD_S, FULL_SCALE_RAD_S));
        (g, a_g)
    }

    /// The sensor's output axes for a vector given in the recording's (right-handed) sensor
    /// frame. The emulated sensor's natural axes are those of a real 3-Space sensor: the
    /// recording frame with y and z swapped (left-handed), so that axis directions 0x01
    /// (order XZY, the right-handed setting VRPN and the driver use) gives back the
    /// recording's values unchanged. Then bits 0–2 select the order (0 XYZ, 1 XZY, 2 YXZ,
    /// 3 YZX, 4 ZXY, 5 ZYX: output axis i is natural axis order[i]) and bits 5/4/3 negate
    /// output x/y/z.
    fn remap(&self, r: [f64; 3]) -> [f64; 3] {
        let v = [r[0], r[2], r[1]];
        let order = match self.axes & 0x07 {
            1 => [0, 2, 1],
            2 => [1, 0, 2],
            3 => [1, 2, 0],
            4 => [2, 0, 1],
            5 => [2, 1, 0],
            _ => [0, 1, 2],
        };
        let mut o = [v[order[0]], v[order[1]], v[order[2]]];
        if self.axes & 0x20 != 0 {
            o[0] = -o[0];
        }
        if self.axes & 0x10 != 0 {
            o[1] = -o[1];
        }
        if self.axes & 0x08 != 0 {
            o[2] = -o[2];
        }
        o
    }

    /// Advances the gyro-integrated attitude to `t` and returns it.
    fn attitude(&mut self, t: f64) -> [f64; 4] {
        let last = self.attitude.last_s.unwrap_or(t);
        if t > last {
            // Integrate in steps of at most 5 ms.
            let steps = ((t - last) / 0.005).ceil().clamp(1.0, 2000.0) as usize;
            let dt = (t - last) / steps as f64;
            for k in 0..steps {
                let (g, _) = sample_track(&self.spec.track, last + (k as f64 + 0.5) * dt);
                self.attitude.q = quat_normalize(quat_mul(
                    self.attitude.q,
                    quat_from_rotvec(g.map(|w| w * dt)),
                ));
            }
        }
        self.attitude.last_s = Some(t.max(last));
        self.attitude.q
    }

    /// The return payload of data command `c` at host time `t`, or None if `c` is not a
    /// data command.
    fn data(&mut self, c: u8, t: f64) -> Option<Vec<u8>> {
        let (g, a) = self.sample(t);
        let (g, a) = (self.remap(g), self.remap(a));
        let q = self.attitude(t);
        let tared = quat_mul(quat_conj(self.tare), q);
        // Earth field ~0.5 gauss, pointing north and down, seen in the sensor frame.
        let m = self.remap(quat_rotate(quat_conj(q), [0.2, 0.0, -0.45]));
        let norm = |v: [f64; 3]| {
            let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            if n > 0.0 { v.map(|x| x / n) } else { v }
        };
        let vals: Vec<f64> = match c {
            0x00 => tared.to_vec(),
            0x06 => q.to_vec(),
            0x01 => euler(tared).to_vec(),
            0x07 => euler(q).to_vec(),
            0x02 => rotmat(tared).to_vec(),
            0x08 => rotmat(q).to_vec(),
            0x03 => axis_angle(tared).to_vec(),
            0x09 => axis_angle(q).to_vec(),
            0x20 => [g, norm(a), norm(m)].concat(),
            0x21 => g.to_vec(),
            0x22 => norm(a).to_vec(),
            0x23 => norm(m).to_vec(),
            0x25 => [g, a, m].concat(),
            0x26 => g.to_vec(),
            0x27 => a.to_vec(),
            0x28 => m.to_vec(),
            0x29 => {
                let w = quat_rotate(q, a);
                vec![w[0], w[1], w[2] - 1.0]
            }
            0x2B => vec![25.0],
            0x2C => vec![77.0],
            0x2D => vec![1.0],
            // Raw data, sensor counts: gyro ~ 14.375 LSB per deg/s, accel 1024 LSB/g,
            // compass 1090 LSB/gauss.
            0x40 => [
                g.map(|x| x.to_degrees() * 14.375),
                a.map(|x| x * 1024.0),
                m.map(|x| x * 1090.0),
            ]
            .concat(),
            0x41 => g.map(|x| x.to_degrees() * 14.375).to_vec(),
            0x42 => a.map(|x| x * 1024.0).to_vec(),
            0x43 => m.map(|x| x * 1090.0).to_vec(),
            0x80 => self.tare.to_vec(),
            0x9F => vec![0.0, 0.0, 0.0, 1.0],
            _ => return None,
        };
        let mut out = Vec::with_capacity(vals.len() * 4);
        for v in vals {
            out.extend_from_slice(&(v as f32).to_be_bytes());
        }
        Some(out)
    }

    /// Handles one command (known to `class`'s table) at host time `now_s`.
    pub(super) fn handle(
        &mut self,
        c: u8,
        args: &[u8],
        framing: Framing,
        now_s: f64,
        class: DeviceClass,
    ) -> Outcome {
        let u32_at =
            |i: usize| u32::from_be_bytes([args[i], args[i + 1], args[i + 2], args[i + 3]]);
        let f32_at = |i: usize| {
            f64::from(f32::from_be_bytes([
                args[i],
                args[i + 1],
                args[i + 2],
                args[i + 3],
            ]))
        };
        match c {
            cmd::SET_STREAMING_SLOTS => {
                let mut slots = [cmd::EMPTY_SLOT; 8];
                slots.copy_from_slice(&args[..8]);
                let s = StreamSlots(slots);
                // Every slot must be a command with a return value; the frame must fit the
                // u8 length field.
                let ok = s.active().all(|c| {
                    class
                        .lookup(c)
                        .is_some_and(|sp| sp.out_len > 0 && sp.in_len == 0)
                }) && s.payload_len(class).is_some_and(|n| n <= 255)
                    && self.refused_slot.is_none_or(|r| s.active().all(|c| c != r));
                if !ok {
                    return Outcome::Fail;
                }
                self.slots = s;
                Outcome::Ok(vec![])
            }
            cmd::GET_STREAMING_SLOTS => Outcome::Ok(self.slots.0.to_vec()),
            cmd::SET_STREAMING_TIMING => {
                self.interval_us = u32_at(0);
                self.duration_us = u32_at(4);
                self.delay_us = u32_at(8);
                Outcome::Ok(vec![])
            }
            cmd::GET_STREAMING_TIMING => {
                let mut v = Vec::with_capacity(12);
                for x in [self.interval_us, self.duration_us, self.delay_us] {
                    v.extend_from_slice(&x.to_be_bytes());
                }
                Outcome::Ok(v)
            }
            cmd::GET_STREAMING_BATCH => Outcome::Ok(self.batch(now_s)),
            cmd::START_STREAMING => {
                self.run = Some(StreamRun {
                    started_s: now_s,
                    start_us: self.clock_us(now_s),
                    next_k: 0,
                    last_sample_s: now_s,
                });
                self.stream_with_header = !matches!(framing, Framing::Plain);
                Outcome::Ok(vec![])
            }
            cmd::STOP_STREAMING => {
                self.run = None;
                Outcome::Ok(vec![])
            }
            cmd::SET_TIMESTAMP => {
                self.set_clock(now_s, u32_at(0));
                Outcome::Ok(vec![])
            }
            cmd::TARE_CURRENT => {
                self.tare = self.attitude(now_s);
                Outcome::Ok(vec![])
            }
            0x61 => {
                self.tare = quat_normalize([f32_at(0), f32_at(4), f32_at(8), f32_at(12)]);
                Outcome::Ok(vec![])
            }
            cmd::SET_AXIS_DIRECTIONS => {
                if args[0] & 0x07 > 5 {
                    return Outcome::Fail;
                }
                self.axes = args[0];
                Outcome::Ok(vec![])
            }
            cmd::GET_AXIS_DIRECTIONS => Outcome::Ok(vec![self.axes]),
            cmd::SET_WIRED_HEADER => {
                self.wired_header = HeaderFields::from_u32(u32_at(0));
                Outcome::Ok(vec![])
            }
            cmd::GET_WIRED_HEADER => Outcome::Ok(self.wired_header.to_u32().to_be_bytes().to_vec()),
            cmd::GET_FIRMWARE_VERSION => Outcome::Ok(FIRMWARE_VERSION.as_bytes().to_vec()),
            cmd::GET_HARDWARE_VERSION => {
                Outcome::Ok(hardware_version(if self.wireless { "WL" } else { "USB" }))
            }
            cmd::GET_SERIAL_NUMBER => Outcome::Ok(self.spec.serial.to_be_bytes().to_vec()),
            cmd::GET_BATTERY_VOLTAGE => Outcome::Ok(3.92f32.to_be_bytes().to_vec()),
            cmd::GET_BATTERY_PERCENT => Outcome::Ok(vec![87]),
            cmd::GET_BATTERY_STATUS => Outcome::Ok(vec![3]), // discharging
            0xE2 => {
                self.reset(now_s, true);
                Outcome::Ok(vec![])
            }
            0x84 => Outcome::Ok(
                1_000_000u32
                    .div_euclid(self.interval().max(1))
                    .max(1)
                    .to_be_bytes()
                    .to_vec(),
            ),
            _ => {
                if let Some(p) = self.data(c, now_s) {
                    return Outcome::Ok(p);
                }
                generic_setting(&mut self.settings, class, c, args)
            }
        }
    }
}

/// Setters store their argument under the setting's name (`setFooBar`/`_setFooBar` →
/// `FooBar`); the matching getter returns it, or zeros of its return length if it was
/// never set (a getter with arguments returns zeros). Anything else known succeeds.
pub(super) fn generic_setting(
    settings: &mut HashMap<String, Vec<u8>>,
    class: DeviceClass,
    c: u8,
    args: &[u8],
) -> Outcome {
    let Some(spec) = class.lookup(c) else {
        return Outcome::Fail;
    };
    let name = spec.name.trim_start_matches('_');
    if let Some(key) = name.strip_prefix("set")
        && spec.out_len == 0
    {
        settings.insert(key.to_string(), args.to_vec());
        return Outcome::Ok(vec![]);
    }
    if let Some(key) = name.strip_prefix("get") {
        let stored = settings
            .get(key)
            .filter(|v| v.len() == spec.out_len as usize && spec.in_len == 0);
        return Outcome::Ok(
            stored
                .cloned()
                .unwrap_or_else(|| default_value(c, spec.out_len as usize)),
        );
    }
    Outcome::Ok(vec![0; spec.out_len as usize])
}

/// Plausible defaults for getters that were never set.
fn default_value(c: u8, len: usize) -> Vec<u8> {
    let v: Option<Vec<u8>> = match c {
        0x98 => Some(vec![1]),                           // filter mode: Kalman
        0x90 => Some(vec![1]),                           // oversample rate
        0x92 => Some(1000u32.to_be_bytes().to_vec()),    // desired update rate, Hz? (vendor u32)
        0xE8 => Some(115_200u32.to_be_bytes().to_vec()), // UART baud
        0xEF => Some(
            [0.0f32, 0.0, 1.0]
                .iter()
                .flat_map(|f| f.to_be_bytes())
                .collect(),
        ), // LED blue
        0xC0 => Some(1u16.to_be_bytes().to_vec()),       // PAN id
        0xC2 => Some(vec![26]),                          // channel
        0xC6 => Some(0x1234u16.to_be_bytes().to_vec()),  // radio address
        0xD4 => Some(vec![3]),                           // wireless retries
        _ => None,
    };
    v.filter(|v| v.len() == len).unwrap_or_else(|| vec![0; len])
}

/// Linear interpolation of a looping track at time `t` (seconds since playback started):
/// (gyro rad/s, accel m/s²). Track times count from the same origin (0 = playback start);
/// the track loops with period `last time + mean sample step`. Before the first sample the
/// first sample holds. An empty track is a sensor at rest with z up.
pub(super) fn sample_track(track: &Arc<Vec<TrackSample>>, t: f64) -> ([f64; 3], [f64; 3]) {
    let rest = ([0.0; 3], [0.0, 0.0, f64::from(STANDARD_GRAVITY)]);
    let (Some(first), Some(last)) = (track.first(), track.last()) else {
        return rest;
    };
    let to64 = |v: [f32; 3]| v.map(f64::from);
    let span = last.time_s - first.time_s;
    if track.len() == 1 || span.is_nan() || span <= 0.0 || last.time_s <= 0.0 {
        return (to64(first.gyro_rad_s), to64(first.accel_m_s2));
    }
    let period = last.time_s + span / (track.len() - 1) as f64;
    let tt = t.rem_euclid(period);
    let i = track.partition_point(|s| s.time_s <= tt);
    if i == 0 {
        return (to64(first.gyro_rad_s), to64(first.accel_m_s2));
    }
    let a = &track[i - 1];
    let (b, tb) = if i >= track.len() {
        (first, period + first.time_s.max(0.0))
    } else {
        (&track[i], track[i].time_s)
    };
    let w = if tb > a.time_s {
        ((tt - a.time_s) / (tb - a.time_s)).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let lerp = |x: [f32; 3], y: [f32; 3]| {
        [0, 1, 2].map(|k| f64::from(x[k]) * (1.0 - w) + f64::from(y[k]) * w)
    };
    (
        lerp(a.gyro_rad_s, b.gyro_rad_s),
        lerp(a.accel_m_s2, b.accel_m_s2),
    )
}

/// A built-in single-leg squat track for sensor `name` (`tibia`, `thigh`, `back`; anything
/// else is treated as `back`): `seconds` long at 200 Hz, squats of 4 s period. The sensors
/// sit as interfaces.md §3's nominal placement (sensor x up along the segment); the
/// segments pitch about the sensor's y axis: shank up to 25°, thigh up to 70° the other
/// way, pelvis up to 20°. Gravity (9.80665 m/s²) is rotated accordingly; the centripetal
/// and tangential accelerations of a 0.25 m lever are added.
pub fn builtin_track(name: &str, seconds: f64) -> Vec<TrackSample> {
    let (amp_deg, lever) = match name {
        "tibia" => (25.0f64, 0.3),
        "thigh" => (-70.0, 0.25),
        _ => (20.0, 0.1),
    };
    let amp = amp_deg.to_radians();
    let period = 4.0;
    let w = 2.0 * std::f64::consts::PI / period;
    let n = (seconds * 200.0).round().max(1.0) as usize;
    (0..n)
        .map(|k| {
            let t = k as f64 / 200.0;
            // Pitch angle θ(t) = amp (1 − cos ωt)/2: 0 at standing, amp at the bottom.
            let th = amp * (1.0 - (w * t).cos()) / 2.0;
            let thd = amp * w * (w * t).sin() / 2.0;
            let thdd = amp * w * w * (w * t).cos() / 2.0;
            let g = f64::from(STANDARD_GRAVITY);
            // Sensor x is up along the segment; pitch tilts x towards sensor z.
            let ax = g * th.cos() - lever * thd * thd;
            let az = -g * th.sin() + lever * thdd;
            TrackSample {
                time_s: t,
                gyro_rad_s: [0.0, thd as f32, 0.0],
                accel_m_s2: [ax as f32, 0.0, az as f32],
            }
        })
        .collect()
}

fn quat_mul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    let [ax, ay, az, aw] = a;
    let [bx, by, bz, bw] = b;
    [
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ]
}

fn quat_conj(q: [f64; 4]) -> [f64; 4] {
    [-q[0], -q[1], -q[2], q[3]]
}

fn quat_normalize(q: [f64; 4]) -> [f64; 4] {
    let n = q.iter().map(|x| x * x).sum::<f64>().sqrt();
    if n > 0.0 && n.is_finite() {
        q.map(|x| x / n)
    } else {
        [0.0, 0.0, 0.0, 1.0]
    }
}

fn quat_from_rotvec(v: [f64; 3]) -> [f64; 4] {
    let a = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    if a < 1e-12 {
        return [v[0] / 2.0, v[1] / 2.0, v[2] / 2.0, 1.0];
    }
    let s = (a / 2.0).sin() / a;
    [v[0] * s, v[1] * s, v[2] * s, (a / 2.0).cos()]
}

fn quat_rotate(q: [f64; 4], v: [f64; 3]) -> [f64; 3] {
    let p = quat_mul(quat_mul(q, [v[0], v[1], v[2], 0.0]), quat_conj(q));
    [p[0], p[1], p[2]]
}

fn rotmat(q: [f64; 4]) -> [f64; 9] {
    let c = |v| quat_rotate(q, v);
    let (x, y, z) = (c([1.0, 0.0, 0.0]), c([0.0, 1.0, 0.0]), c([0.0, 0.0, 1.0]));
    [x[0], y[0], z[0], x[1], y[1], z[1], x[2], y[2], z[2]]
}

/// Euler angles (pitch, yaw, roll), radians, the vendor's reported order.
fn euler(q: [f64; 4]) -> [f64; 3] {
    let [x, y, z, w] = q;
    let roll = (2.0 * (w * x + y * z)).atan2(1.0 - 2.0 * (x * x + y * y));
    let pitch = (2.0 * (w * y - z * x)).clamp(-1.0, 1.0).asin();
    let yaw = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
    [pitch, yaw, roll]
}

fn axis_angle(q: [f64; 4]) -> [f64; 4] {
    let q = quat_normalize(q);
    let angle = 2.0 * q[3].clamp(-1.0, 1.0).acos();
    let s = (1.0 - q[3] * q[3]).sqrt();
    if s < 1e-9 {
        [1.0, 0.0, 0.0, 0.0]
    } else {
        [q[0] / s, q[1] / s, q[2] / s, angle]
    }
}
