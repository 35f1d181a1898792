//! A protocol-faithful YEI 3-Space 2.x emulator: one wired sensor (device type USB), or a
//! wireless dongle (DNG) with wireless sensors (WL) paired at logical ids 0, 1, 2, ...
//!
//! [`Emulator`] is the device logic with time passed in explicitly (seconds of host time
//! since the emulator started): feed it the host's bytes with [`Emulator::handle_input`],
//! collect the replies, and collect streamed frames with [`Emulator::poll_stream`]. The
//! [`pty`] module serves it behind a pseudo-terminal, with fault injection.
//!
//! Each emulated sensor plays a [`TrackSample`] track (gyro rad/s and accelerometer m/s² in
//! the sensor frame; sent as rad/s and g), looping, sampled by linear interpolation at the
//! emulator's stream times. Each sensor has its own clock: u32 µs with an offset and a
//! drift (ppm), as real sensors have.

pub mod pty;
mod sensor;

use crate::codec::{
    CommandParser, DeviceClass, Framing, HeaderFields, MAX_LOGICAL_IDS, ParsedCommand,
    ResponseHeader, cmd, encode_mini_reply, encode_reply,
};
use sensor::{Outcome, SensorState};
use std::collections::VecDeque;
use std::sync::Arc;

pub use sensor::{TimestampMode, builtin_track};

/// Standard gravity, m/s² per g (the accelerometer is sent in g).
pub const STANDARD_GRAVITY: f32 = 9.80665;

/// Firmware version string every emulated device reports (12 bytes; ≥ 08Aug2013 gives the
/// vendor library compatibility level 3).
pub const FIRMWARE_VERSION: &str = "21Jun2014A00";

/// One sample of a sensor's data track.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrackSample {
    /// Time, seconds (any origin; non-decreasing).
    pub time_s: f64,
    /// Angular velocity in the sensor frame, rad/s.
    pub gyro_rad_s: [f32; 3],
    /// Specific force in the sensor frame, m/s² (+9.81 up at rest).
    pub accel_m_s2: [f32; 3],
}

/// One emulated sensor.
#[derive(Clone, Debug)]
pub struct SensorSpec {
    /// Name used in logs, e.g. `tibia`.
    pub name: String,
    /// Serial number reported by 0xED and paired on the dongle.
    pub serial: u32,
    /// The data the sensor plays (looping); an empty track gives a sensor at rest, z up.
    pub track: Arc<Vec<TrackSample>>,
    /// Clock value at emulator start, µs.
    pub clock_offset_us: u32,
    /// Clock rate error, ppm (positive: the sensor's clock runs fast). Real crystals: ±100.
    pub clock_drift_ppm: f64,
}

/// What kind of device is emulated.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DeviceKind {
    /// One wired USB sensor (the first of the specs).
    Wired,
    /// A dongle with the sensors paired at logical ids 0, 1, 2, ...
    Dongle,
}

/// Serial number of the emulated dongle.
pub const DONGLE_SERIAL: u32 = 0x1000_D001;

/// A streamed frame as the emulator produced it (before any fault injection).
#[derive(Clone, Debug, PartialEq)]
pub struct SentFrame {
    /// Host time the frame was due, seconds since the emulator started.
    pub host_time_s: f64,
    /// Index of the sensor in the specs.
    pub sensor: usize,
    /// Logical id (dongle mode).
    pub logical_id: Option<u8>,
    /// The sensor's timestamp of the frame, µs.
    pub timestamp_us: u32,
    /// The payload read as big-endian f32 values, slot order.
    pub values: Vec<f32>,
    /// The corrected gyro (rad/s) sent, when a slot holds 0x26 or 0x25 (0x26 when both).
    pub gyro_rad_s: Option<[f32; 3]>,
    /// The corrected accelerometer (g) sent, when a slot holds 0x27 or 0x25 (0x27 when
    /// both).
    pub accel_g: Option<[f32; 3]>,
    /// The bytes as they go onto the wire (header + payload).
    pub bytes: Vec<u8>,
    /// The sensor was muted ([`Emulator::set_mute`]): the frame is lost, never sent.
    pub muted: bool,
}

/// State of the dongle itself.
#[derive(Clone, Debug)]
struct DongleState {
    wired_header: HeaderFields,
    wireless_header: HeaderFields,
    auto_flush: bool,
    manual_flush_bitfield: u16,
    pairing: [u32; MAX_LOGICAL_IDS as usize],
    clock_set_at_s: f64,
    clock_set_us: f64,
    settings: std::collections::HashMap<String, Vec<u8>>,
    /// Frames held for manual flush (auto-flush off), per lid, bounded.
    held: Vec<VecDeque<Vec<u8>>>,
}

impl DongleState {
    fn new(pairing: [u32; MAX_LOGICAL_IDS as usize], now_s: f64) -> DongleState {
        DongleState {
            wired_header: HeaderFields::NONE,
            wireless_header: HeaderFields::NONE,
            auto_flush: false,
            manual_flush_bitfield: 0,
            pairing,
            clock_set_at_s: now_s,
            clock_set_us: 0.0,
            settings: Default::default(),
            held: vec![VecDeque::new(); MAX_LOGICAL_IDS as usize],
        }
    }
    fn clock_us(&self, now_s: f64) -> u32 {
        ((self.clock_set_us + (now_s - self.clock_set_at_s) * 1e6).max(0.0) as u64 % (1u64 << 32))
            as u32
    }
}

/// Frames held per lid for manual flush at most.
const HELD_FRAMES: usize = 32;

/// The emulated device.
pub struct Emulator {
    kind: DeviceKind,
    sensors: Vec<SensorState>,
    dongle: Option<DongleState>,
    parser: CommandParser,
    initial_pairing: [u32; MAX_LOGICAL_IDS as usize],
    /// Per sensor: silent from the first host time (s) until the second (None: for good).
    mutes: Vec<Option<(f64, Option<f64>)>>,
    /// Pending clock resets: (sensor, host time s, new clock value µs), applied once.
    clock_resets: Vec<(usize, f64, u32)>,
}

impl Emulator {
    /// A device of `kind` with `sensors` (wired: only the first is used). Errors when there
    /// is no sensor, more than 15 for a dongle, or serials repeat.
    pub fn new(kind: DeviceKind, sensors: Vec<SensorSpec>) -> Result<Emulator, String> {
        if sensors.is_empty() {
            return Err("at least one sensor is needed".into());
        }
        if sensors.len() > MAX_LOGICAL_IDS as usize {
            return Err(format!("at most {MAX_LOGICAL_IDS} sensors can be paired"));
        }
        for (i, s) in sensors.iter().enumerate() {
            if s.serial == 0 || sensors[..i].iter().any(|o| o.serial == s.serial) {
                return Err(format!(
                    "serial {:08X} of {} is 0 or repeated",
                    s.serial, s.name
                ));
            }
        }
        let sensors: Vec<SensorSpec> = match kind {
            DeviceKind::Wired => sensors.into_iter().take(1).collect(),
            DeviceKind::Dongle => sensors,
        };
        let mut pairing = [0u32; MAX_LOGICAL_IDS as usize];
        for (i, s) in sensors.iter().enumerate() {
            pairing[i] = s.serial;
        }
        let wireless = kind == DeviceKind::Dongle;
        let states: Vec<SensorState> = sensors
            .into_iter()
            .map(|s| SensorState::new(s, wireless))
            .collect();
        let (parser, dongle) = match kind {
            DeviceKind::Wired => (CommandParser::new(DeviceClass::Usb, DeviceClass::Usb), None),
            DeviceKind::Dongle => (
                CommandParser::new(DeviceClass::Dongle, DeviceClass::Wl),
                Some(DongleState::new(pairing, 0.0)),
            ),
        };
        let n = states.len();
        Ok(Emulator {
            kind,
            mutes: vec![None; n],
            clock_resets: Vec::new(),
            sensors: states,
            dongle,
            parser,
            initial_pairing: pairing,
        })
    }

    /// Makes sensor `sensor` (index in the specs) fall silent from host time `after_s` for
    /// `for_s` seconds (None: for good), as a wireless sensor out of range or with a flat
    /// battery: its streamed frames are lost (it keeps streaming on its own clock, so frames
    /// resume on the same grid), commands to it get no reply at all, and the dongle's
    /// reception bitfield drops its bit. A wired sensor muted the same way stalls.
    pub fn set_mute(
        &mut self,
        sensor: usize,
        after_s: f64,
        for_s: Option<f64>,
    ) -> Result<(), String> {
        if sensor >= self.sensors.len() {
            return Err(format!("no sensor {sensor} to mute"));
        }
        if !(after_s.is_finite() && after_s >= 0.0)
            || for_s.is_some_and(|f| !(f.is_finite() && f > 0.0))
        {
            return Err("mute times must be finite, start >= 0, duration > 0".into());
        }
        self.mutes[sensor] = Some((after_s, for_s.map(|f| after_s + f)));
        Ok(())
    }

    /// Makes sensor `sensor`'s firmware refuse `slot` as a streaming slot: a set-slots
    /// command (0x50) holding it fails (failure status), as an older firmware that lacks a
    /// command would.
    pub fn set_refused_slot(&mut self, sensor: usize, slot: u8) -> Result<(), String> {
        let s = self
            .sensors
            .get_mut(sensor)
            .ok_or_else(|| format!("no sensor {sensor}"))?;
        s.refused_slot = Some(slot);
        Ok(())
    }

    /// Makes sensor `sensor` fill slot 0x25 (all corrected) from a sample 2 ms earlier
    /// than its other slots, as a firmware that samples each slot
    /// apart would: in motion the copies of gyro and accelerometer then differ.
    pub fn set_copies_apart(&mut self, sensor: usize, apart: bool) -> Result<(), String> {
        let s = self
            .sensors
            .get_mut(sensor)
            .ok_or_else(|| format!("no sensor {sensor}"))?;
        s.copies_apart = apart;
        Ok(())
    }

    /// How every sensor stamps and schedules its streamed frames (default
    /// [`TimestampMode::Grid`]).
    pub fn set_timestamps(&mut self, mode: TimestampMode) {
        for s in &mut self.sensors {
            s.mode = mode;
        }
    }

    /// Makes sensor `sensor`'s clock jump to `to_us` (µs) at host time `at_s` while it
    /// keeps streaming, as a firmware restart of its timer or a 0x5F from another host
    /// would: its timestamps jump back (or ahead) and go on from there.
    pub fn set_clock_reset(&mut self, sensor: usize, at_s: f64, to_us: u32) -> Result<(), String> {
        if sensor >= self.sensors.len() {
            return Err(format!("no sensor {sensor} to reset"));
        }
        if !(at_s.is_finite() && at_s >= 0.0) {
            return Err("the clock reset time must be finite and >= 0".into());
        }
        self.clock_resets.push((sensor, at_s, to_us));
        Ok(())
    }

    fn apply_clock_resets(&mut self, t: f64) {
        let mut k = 0;
        while k < self.clock_resets.len() {
            let (i, at, to) = self.clock_resets[k];
            if at <= t {
                self.sensors[i].set_clock(at, to);
                self.clock_resets.swap_remove(k);
            } else {
                k += 1;
            }
        }
    }

    fn muted(&self, sensor: usize, t: f64) -> bool {
        matches!(self.mutes.get(sensor), Some(Some((a, end))) if t >= *a && end.is_none_or(|e| t < e))
    }

    /// The kind of device.
    pub fn kind(&self) -> DeviceKind {
        self.kind
    }

    /// Names of the emulated sensors, in spec order.
    pub fn sensor_names(&self) -> Vec<String> {
        self.sensors.iter().map(|s| s.spec.name.clone()).collect()
    }

    /// A power cycle, as after unplugging and replugging the USB device: a wired sensor
    /// restarts (streaming off, header 0, slots and timing reset, clock from 0); a dongle
    /// restarts (headers 0, auto-flush off, pairing table as configured, held frames
    /// dropped) while its battery-powered wireless sensors keep their clocks; they stop
    /// streaming (the dongle's radio session ended) but keep their slots and timing.
    pub fn power_cycle(&mut self, now_s: f64) {
        self.parser.clear();
        match self.kind {
            DeviceKind::Wired => {
                for s in &mut self.sensors {
                    s.reset(now_s, true);
                }
            }
            DeviceKind::Dongle => {
                self.dongle = Some(DongleState::new(self.initial_pairing, now_s));
                for s in &mut self.sensors {
                    s.stop_streaming();
                }
            }
        }
    }

    /// Feeds host → device bytes received at `now_s` and appends the replies to `out`.
    pub fn handle_input(&mut self, bytes: &[u8], now_s: f64, out: &mut Vec<u8>) {
        let mut cmds: Vec<ParsedCommand> = Vec::new();
        self.parser.feed(bytes, |c| cmds.push(c));
        for c in cmds {
            self.handle_command(&c, now_s, out);
        }
    }

    /// Host time (s) of the next streamed frame due, if any sensor is streaming.
    pub fn next_stream_time(&self) -> Option<f64> {
        self.sensors
            .iter()
            .filter_map(|s| s.next_frame_time())
            .min_by(f64::total_cmp)
    }

    /// Skips streamed frames due more than 1 s before `now_s` (a server that stalled
    /// resumes at the present instead of bursting a backlog, as a sensor's FIFO overflows).
    pub fn skip_stale(&mut self, now_s: f64) {
        for s in &mut self.sensors {
            s.catch_up(now_s);
        }
    }

    /// Produces every streamed frame due at or before `now_s`, in time order. In dongle
    /// mode with auto-flush off, frames are held for manual flush (0xB4) instead and are
    /// not returned.
    pub fn poll_stream(&mut self, now_s: f64) -> Vec<SentFrame> {
        let mut frames = Vec::new();
        while let Some((i, t)) = self
            .sensors
            .iter()
            .enumerate()
            .filter_map(|(i, s)| s.next_frame_time().map(|t| (i, t)))
            .min_by(|a, b| a.1.total_cmp(&b.1))
        {
            if t > now_s {
                break;
            }
            self.apply_clock_resets(t);
            let Some((timestamp_us, payload)) = self.sensors[i].take_frame(t) else {
                continue;
            };
            let values = payload
                .chunks_exact(4)
                .map(|c| f32::from_be_bytes([c[0], c[1], c[2], c[3]]))
                .collect();
            let (gyro_rad_s, accel_g) = self.sensors[i].gyro_accel_of(&payload);
            let muted = self.muted(i, t);
            let mut bytes = Vec::new();
            let (lid, keep) = match &mut self.dongle {
                None => {
                    let s = &self.sensors[i];
                    let fields = if s.stream_with_header {
                        s.wired_header
                    } else {
                        HeaderFields::NONE
                    };
                    let h = ResponseHeader {
                        timestamp_us,
                        echo: cmd::STREAM_ECHO,
                        serial: s.spec.serial,
                        ..Default::default()
                    };
                    let _ = encode_reply(fields, &h, &payload, &mut bytes);
                    (None, true)
                }
                Some(d) => {
                    let serial = self.sensors[i].spec.serial;
                    let Some(lid) = d.pairing.iter().position(|&p| p == serial).map(|l| l as u8)
                    else {
                        continue; // not paired: the dongle does not hear it
                    };
                    let h = ResponseHeader {
                        timestamp_us,
                        echo: cmd::STREAM_ECHO,
                        logical_id: lid,
                        serial,
                        ..Default::default()
                    };
                    let _ = encode_reply(d.wireless_header, &h, &payload, &mut bytes);
                    if d.auto_flush || muted {
                        (Some(lid), true)
                    } else {
                        let q = &mut d.held[lid as usize];
                        if q.len() == HELD_FRAMES {
                            q.pop_front();
                        }
                        q.push_back(payload.clone());
                        (Some(lid), false)
                    }
                }
            };
            if keep {
                frames.push(SentFrame {
                    host_time_s: t,
                    sensor: i,
                    logical_id: lid,
                    timestamp_us,
                    values,
                    gyro_rad_s,
                    accel_g,
                    bytes,
                    muted,
                });
            }
        }
        frames
    }

    fn sensor_at_lid(&self, lid: u8) -> Option<usize> {
        let d = self.dongle.as_ref()?;
        let serial = *d.pairing.get(lid as usize)?;
        if serial == 0 {
            return None;
        }
        self.sensors.iter().position(|s| s.spec.serial == serial)
    }

    fn handle_command(&mut self, c: &ParsedCommand, now_s: f64, out: &mut Vec<u8>) {
        match c.framing {
            Framing::Plain | Framing::Header => {
                if self.kind == DeviceKind::Wired && self.muted(0, now_s) {
                    return; // a stalled sensor answers nothing
                }
                let outcome = if c.known {
                    match self.kind {
                        DeviceKind::Wired => self.sensors[0].handle(
                            c.cmd,
                            c.args(),
                            c.framing,
                            now_s,
                            DeviceClass::Usb,
                        ),
                        DeviceKind::Dongle => self.dongle_command(c.cmd, c.args(), now_s),
                    }
                } else {
                    Outcome::Fail
                };
                let (fields, ts, serial) = match (&self.dongle, self.kind) {
                    (Some(d), DeviceKind::Dongle) => {
                        (d.wired_header, d.clock_us(now_s), DONGLE_SERIAL)
                    }
                    _ => {
                        let s = &self.sensors[0];
                        (s.wired_header, s.clock_us(now_s), s.spec.serial)
                    }
                };
                // A reply to a header-changing command uses the new header, like the device.
                reply(c.framing, fields, ts, c.cmd, 0, serial, outcome, out);
            }
            Framing::WirelessMini(lid) | Framing::WirelessHeader(lid) => {
                let Some(d) = &self.dongle else {
                    return; // a wired sensor ignores F8/FA packets
                };
                let wireless_header = d.wireless_header;
                if self
                    .sensor_at_lid(lid)
                    .is_some_and(|i| self.muted(i, now_s))
                {
                    return; // out of range: the radio packet is lost, no reply
                }
                let (outcome, ts, serial) = match self.sensor_at_lid(lid) {
                    Some(i) if c.known => {
                        let o = self.sensors[i].handle(
                            c.cmd,
                            c.args(),
                            c.framing,
                            now_s,
                            DeviceClass::Wl,
                        );
                        (
                            o,
                            self.sensors[i].clock_us(now_s),
                            self.sensors[i].spec.serial,
                        )
                    }
                    Some(i) => (
                        Outcome::Fail,
                        self.sensors[i].clock_us(now_s),
                        self.sensors[i].spec.serial,
                    ),
                    None => (Outcome::Fail, d.clock_us(now_s), 0),
                };
                reply(
                    c.framing,
                    wireless_header,
                    ts,
                    c.cmd,
                    lid,
                    serial,
                    outcome,
                    out,
                );
            }
        }
    }

    fn dongle_command(&mut self, c: u8, args: &[u8], now_s: f64) -> Outcome {
        let n_sensors = self.sensors.len();
        let live: Vec<u32> = (0..self.sensors.len())
            .filter(|&i| !self.muted(i, now_s))
            .map(|i| self.sensors[i].spec.serial)
            .collect();
        let Some(d) = self.dongle.as_mut() else {
            return Outcome::Fail;
        };
        match c {
            cmd::STOP_STREAMING | cmd::START_STREAMING | 0xB5 | 0xB6 | 0xC5 | 0xE1 => {
                Outcome::Ok(vec![])
            }
            cmd::SET_TIMESTAMP => {
                d.clock_set_at_s = now_s;
                d.clock_set_us =
                    f64::from(u32::from_be_bytes([args[0], args[1], args[2], args[3]]));
                Outcome::Ok(vec![])
            }
            cmd::DONGLE_SET_AUTO_FLUSH => {
                d.auto_flush = args[0] != 0;
                Outcome::Ok(vec![])
            }
            cmd::DONGLE_GET_AUTO_FLUSH => Outcome::Ok(vec![u8::from(d.auto_flush)]),
            0xB2 => {
                d.manual_flush_bitfield = u16::from_be_bytes([args[0], args[1]]);
                Outcome::Ok(vec![])
            }
            0xB3 => Outcome::Ok(d.manual_flush_bitfield.to_be_bytes().to_vec()),
            cmd::DONGLE_MANUAL_FLUSH_SINGLE => {
                let lid = args[0];
                match d.held.get_mut(lid as usize).and_then(|q| q.pop_front()) {
                    Some(p) => {
                        let mut v = Vec::new();
                        let _ = encode_mini_reply(lid, Some(&p), 0, &mut v);
                        Outcome::Ok(v)
                    }
                    None => Outcome::Fail,
                }
            }
            cmd::DONGLE_GET_RECEPTION_BITFIELD => {
                let mut bits = 0u16;
                for (lid, serial) in d.pairing.iter().enumerate() {
                    if *serial != 0 && live.contains(serial) {
                        bits |= 1 << lid;
                    }
                }
                Outcome::Ok(bits.to_be_bytes().to_vec())
            }
            cmd::DONGLE_GET_SERIAL_AT_LID => match d.pairing.get(args[0] as usize) {
                Some(s) => Outcome::Ok(s.to_be_bytes().to_vec()),
                None => Outcome::Fail,
            },
            cmd::DONGLE_SET_SERIAL_AT_LID => match d.pairing.get_mut(args[0] as usize) {
                Some(slot) => {
                    *slot = u32::from_be_bytes([args[1], args[2], args[3], args[4]]);
                    Outcome::Ok(vec![])
                }
                None => Outcome::Fail,
            },
            cmd::DONGLE_SET_WIRELESS_HEADER => {
                d.wireless_header = HeaderFields::from_u32(u32::from_be_bytes([
                    args[0], args[1], args[2], args[3],
                ]));
                Outcome::Ok(vec![])
            }
            cmd::DONGLE_GET_WIRELESS_HEADER => {
                Outcome::Ok(d.wireless_header.to_u32().to_be_bytes().to_vec())
            }
            cmd::SET_WIRED_HEADER => {
                d.wired_header = HeaderFields::from_u32(u32::from_be_bytes([
                    args[0], args[1], args[2], args[3],
                ]));
                Outcome::Ok(vec![])
            }
            cmd::GET_WIRED_HEADER => Outcome::Ok(d.wired_header.to_u32().to_be_bytes().to_vec()),
            cmd::GET_FIRMWARE_VERSION => Outcome::Ok(FIRMWARE_VERSION.as_bytes().to_vec()),
            cmd::GET_HARDWARE_VERSION => Outcome::Ok(hardware_version("DNG")),
            cmd::GET_SERIAL_NUMBER => Outcome::Ok(DONGLE_SERIAL.to_be_bytes().to_vec()),
            0xE2 => {
                *d = DongleState::new(self.initial_pairing, now_s);
                Outcome::Ok(vec![])
            }
            0x19 => Outcome::Ok(vec![0]),
            0xD5 => Outcome::Ok(vec![(MAX_LOGICAL_IDS as usize - n_sensors) as u8]),
            0xD6 => Outcome::Ok(vec![200]),
            _ => sensor::generic_setting(&mut d.settings, DeviceClass::Dongle, c, args),
        }
    }
}

/// The 32-byte hardware version string: `TSS-`, the device type padded to 20, an 8-byte
/// revision (the vendor takes `s[4:-8].strip()` as the type).
pub fn hardware_version(dev_type: &str) -> Vec<u8> {
    let s = format!("TSS-{dev_type:<20}{:<8}", "Rev2.0.0");
    s.as_bytes()[..32].to_vec()
}

/// Appends the reply to one command under its framing.
#[allow(clippy::too_many_arguments)]
fn reply(
    framing: Framing,
    fields: HeaderFields,
    ts: u32,
    c: u8,
    lid: u8,
    serial: u32,
    outcome: Outcome,
    out: &mut Vec<u8>,
) {
    let ok = matches!(outcome, Outcome::Ok(_));
    let payload = match outcome {
        Outcome::Ok(p) => p,
        Outcome::Fail => Vec::new(),
    };
    match framing {
        Framing::Plain => out.extend_from_slice(&payload),
        Framing::Header | Framing::WirelessHeader(_) => {
            let h = ResponseHeader {
                status: u8::from(!ok),
                timestamp_us: ts,
                echo: c,
                logical_id: lid,
                serial,
                ..Default::default()
            };
            let _ = encode_reply(fields, &h, &payload, out);
        }
        Framing::WirelessMini(_) => {
            let _ = encode_mini_reply(lid, ok.then_some(&payload[..]), 1, out);
        }
    }
}

#[cfg(test)]
mod tests;
