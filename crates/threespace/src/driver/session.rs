//! The reader thread of one port: open, connect sequence, stream, notice loss, reopen with
//! backoff.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use super::node::{node_absent, wait_for_node};
use super::port::{Port, ReadOutcome};
use super::stream::{Guard, StreamProcessor, StreamSensor};
use super::{
    DongleConfig, DriverConfig, DriverEvent, PortCounters, SampleSink, SensorCounters, SensorId,
    SensorMatch, WiredSensor,
};
use crate::codec::{
    CommandPacket, Decoder, DecoderConfig, Expect, Framing, HeaderFields, Item, MAX_LOGICAL_IDS,
    Payload, Reply, cmd, request,
};

/// What a reader thread serves.
#[derive(Clone, Debug)]
pub(crate) enum PortJob {
    Wired(WiredSensor),
    Dongle(DongleConfig),
}

impl PortJob {
    pub(crate) fn roles(&self) -> Vec<SensorId> {
        match self {
            PortJob::Wired(w) => vec![w.role],
            PortJob::Dongle(d) => d.sensors.iter().map(|s| s.role).collect(),
        }
    }
    pub(crate) fn path(&self) -> &Path {
        match self {
            PortJob::Wired(w) => &w.port,
            PortJob::Dongle(d) => &d.port,
        }
    }
}

/// A connect failure (reported as an event, then retried).
type ConnectResult<T> = Result<T, String>;

/// Facts learned while connecting one sensor.
struct Connected {
    role: SensorId,
    serial: u32,
    lid: Option<u8>,
    device_type: String,
    /// Set when this (wireless) sensor could not be configured; the others stream.
    missing: Option<String>,
    /// How its frames are guarded, and why not with the copies when not.
    guard: (Guard, Option<String>),
}

pub(crate) struct Worker {
    cfg: Arc<DriverConfig>,
    job: PortJob,
    sink: Box<dyn SampleSink>,
    stop: Arc<AtomicBool>,
    port_counters: Arc<PortCounters>,
    sensors: Vec<(SensorId, Arc<SensorCounters>)>,
    epoch: Instant,
    buf: Box<[u8; 4096]>,
}

fn ascii(p: &[u8]) -> String {
    p.iter()
        .map(|&b| {
            if b.is_ascii_graphic() || b == b' ' {
                b as char
            } else {
                '?'
            }
        })
        .collect()
}

/// Device type from the 32-byte hardware version string: `s[4..len-8].trim()`.
fn device_type(hw: &[u8]) -> String {
    if hw.len() < 12 {
        return String::new();
    }
    ascii(&hw[4..hw.len() - 8]).trim().to_string()
}

fn u32_of(p: &Payload) -> Option<u32> {
    let s = p.as_slice();
    (s.len() == 4).then(|| u32::from_be_bytes([s[0], s[1], s[2], s[3]]))
}

impl Worker {
    pub(crate) fn new(
        cfg: Arc<DriverConfig>,
        job: PortJob,
        sink: Box<dyn SampleSink>,
        stop: Arc<AtomicBool>,
        port_counters: Arc<PortCounters>,
        sensors: Vec<(SensorId, Arc<SensorCounters>)>,
        epoch: Instant,
    ) -> Self {
        Worker {
            cfg,
            job,
            sink,
            stop,
            port_counters,
            sensors,
            epoch,
            buf: Box::new([0; 4096]),
        }
    }

    pub(crate) fn thread_name(&self) -> String {
        match &self.job {
            PortJob::Wired(w) => w.role.to_string(),
            PortJob::Dongle(_) => "dongle".into(),
        }
    }

    fn stopping(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }

    /// Sleeps `d` in small steps; false when asked to stop meanwhile.
    fn sleep(&self, d: Duration) -> bool {
        let end = Instant::now() + d;
        while Instant::now() < end {
            if self.stopping() {
                return false;
            }
            std::thread::sleep((end - Instant::now()).min(Duration::from_millis(10)));
        }
        !self.stopping()
    }

    /// Like [`Worker::sleep`], but a node that disappears during the wait cuts it short
    /// (the next open then fails on the absent node and waits for it to reappear instead).
    fn sleep_unless_replugged(&self, d: Duration, path: &Path) -> bool {
        let end = Instant::now() + d;
        while Instant::now() < end {
            if self.stopping() {
                return false;
            }
            if node_absent(path) {
                return true;
            }
            std::thread::sleep((end - Instant::now()).min(Duration::from_millis(10)));
        }
        !self.stopping()
    }

    fn counters(&self, role: SensorId) -> &Arc<SensorCounters> {
        &self
            .sensors
            .iter()
            .find(|(r, _)| *r == role)
            .expect("configured role")
            .1
    }

    pub(crate) fn run(mut self) {
        let path = self.job.path().to_path_buf();
        if self.cfg.realtime_priority > 0 {
            let outcome = crate::rt::raise_current_thread(self.cfg.realtime_priority);
            self.sink.event(DriverEvent::Scheduling {
                port: path.clone(),
                outcome,
            });
        }
        let header = match self.job {
            PortJob::Wired(_) => HeaderFields::ROBUST_WIRED,
            PortJob::Dongle(_) => HeaderFields::ROBUST_WIRELESS,
        };
        let mut backoff = self.cfg.backoff_initial;
        let mut sessions = 0u64;
        while !self.stopping() {
            let attempt = Port::open(&path, self.cfg.read_timeout)
                .map_err(|e| format!("open: {e}"))
                .and_then(|mut port| {
                    let c = self.connect(&mut port)?;
                    Ok((port, c))
                });
            let (mut port, connected) = match attempt {
                Ok(x) => x,
                Err(error) => {
                    if self.stopping() {
                        break;
                    }
                    self.port_counters
                        .connect_failures
                        .fetch_add(1, Ordering::Relaxed);
                    if node_absent(&path) {
                        // Unplugged: reopen as soon as the node is back (module `node`),
                        // then back off from the start if it fails. Said again every
                        // `backoff_max` while the node stays absent.
                        let stop = self.stop.clone();
                        loop {
                            self.sink.event(DriverEvent::ConnectFailed {
                                port: path.clone(),
                                error: format!("{error} (reopened when the device node reappears)"),
                                retry_in: Duration::ZERO,
                            });
                            let until = Instant::now() + self.cfg.backoff_max;
                            if wait_for_node(&path, &|| {
                                stop.load(Ordering::Relaxed) || Instant::now() >= until
                            }) || self.stopping()
                            {
                                break;
                            }
                        }
                        if self.stopping() {
                            break;
                        }
                        backoff = self.cfg.backoff_initial;
                        continue;
                    }
                    self.sink.event(DriverEvent::ConnectFailed {
                        port: path.clone(),
                        error,
                        retry_in: backoff,
                    });
                    if !self.sleep_unless_replugged(backoff, &path) {
                        break;
                    }
                    backoff = (backoff * 2).min(self.cfg.backoff_max);
                    continue;
                }
            };
            sessions += 1;
            let firmware = connected.1;
            let mut stream_sensors = Vec::new();
            for c in &connected.0 {
                let counters = self.counters(c.role).clone();
                if sessions > 1 {
                    counters.reconnects.fetch_add(1, Ordering::Relaxed);
                }
                counters
                    .streaming
                    .store(u64::from(c.missing.is_none()), Ordering::Relaxed);
                stream_sensors.push(StreamSensor {
                    role: c.role,
                    lid: c.lid,
                    counters,
                    guard: c.guard.0,
                });
            }
            for c in &connected.0 {
                let e = match &c.missing {
                    None => DriverEvent::Connected {
                        role: c.role,
                        port: path.clone(),
                        serial: c.serial,
                        lid: c.lid,
                        firmware: firmware.clone(),
                        device_type: c.device_type.clone(),
                        guard: c.guard.0,
                    },
                    Some(error) => DriverEvent::SensorMissing {
                        role: c.role,
                        port: path.clone(),
                        lid: c.lid,
                        error: error.clone(),
                    },
                };
                self.sink.event(e);
                if let (None, (_, Some(why))) = (&c.missing, &c.guard) {
                    self.sink.event(DriverEvent::GuardFallback {
                        role: c.role,
                        reason: why.clone(),
                    });
                }
            }
            let mut proc = StreamProcessor::new(
                header,
                self.cfg.interval_us,
                stream_sensors,
                self.cfg.clock,
                self.cfg.timestamp_tolerance_us,
                self.epoch,
                self.port_counters.clone(),
            );
            for (s, c) in proc.sensors_mut().iter_mut().zip(&connected.0) {
                // A missing wireless sensor starts out silent: it is re-armed with backoff
                // and reported as resumed when its frames come.
                s.silent = c.missing.is_some();
            }
            let (reason, since) = self.stream(&mut port, &mut proc);
            proc.finish_session(&mut self.sink);
            for s in proc.sensors() {
                s.counters.streaming.store(0, Ordering::Relaxed);
            }
            if self.stopping() {
                // Best effort: leave the sensors quiet for the next client.
                let lids: Vec<u8> = proc.sensors().iter().filter_map(|s| s.lid).collect();
                self.send_stop(&mut port, &lids);
                break;
            }
            for s in proc.sensors() {
                s.counters.disconnects.fetch_add(1, Ordering::Relaxed);
                self.sink.event(DriverEvent::Disconnected {
                    role: s.role,
                    port: path.clone(),
                    reason: reason.to_string(),
                    since_last_frame: since,
                });
            }
            drop(port);
            // A session that streamed: reopen at once (a replugged device is usually back
            // quickly), failures then back off from the start. A session that configured
            // but never streamed (a flapping device) backs off like a failed open.
            if proc.sensors().iter().any(|s| s.last_frame_at.is_some()) {
                backoff = self.cfg.backoff_initial;
            } else {
                if !self.sleep(backoff) {
                    break;
                }
                backoff = (backoff * 2).min(self.cfg.backoff_max);
            }
        }
    }

    /// Best-effort stop: each wireless sensor (relayed), then the device itself.
    fn send_stop(&self, port: &mut Port, lids: &[u8]) {
        for &lid in lids {
            let p = request::simple(Framing::WirelessMini(lid), cmd::STOP_STREAMING);
            let _ = port.write_all(p.as_bytes());
        }
        let _ = port.write_all(request::simple(Framing::Plain, cmd::STOP_STREAMING).as_bytes());
    }

    /// Streams until the port is lost or stop is requested. Returns why, and the time since
    /// the last valid frame.
    ///
    /// The reason is borrowed when static: a stop allocates nothing before the frames
    /// still held by the neighbour test are emitted (`tests/driver_alloc.rs`).
    fn stream(
        &mut self,
        port: &mut Port,
        proc: &mut StreamProcessor,
    ) -> (std::borrow::Cow<'static, str>, Duration) {
        let started = Instant::now();
        let mut last_any = started;
        // Never shorter than 2.5 streaming intervals (slow streams).
        let silence = self.cfg.silence_timeout.max(Duration::from_micros(
            u64::from(self.cfg.interval_us) * 5 / 2,
        ));
        let mut rearm_at: Vec<(Instant, Duration)> =
            vec![(started, self.cfg.backoff_initial); proc.sensors().len()];
        loop {
            if self.stopping() {
                return ("stopped".into(), last_any.elapsed());
            }
            let n = match port.read(&mut self.buf[..]) {
                ReadOutcome::Data(n) => n,
                ReadOutcome::Timeout => 0,
                ReadOutcome::Disconnected(why) => return (why.into(), last_any.elapsed()),
            };
            let now = Instant::now();
            if n > 0 {
                proc.feed(&self.buf[..n], now, &mut self.sink);
            } else {
                proc.release_stale(now, &mut self.sink);
            }
            // A sensor whose copies came apart: the 2-slot set, and say why (once).
            while let Some((i, why)) = proc.take_fallback() {
                let s = &proc.sensors()[i];
                let f = s.lid.map_or(Framing::Header, Framing::WirelessHeader);
                let pkts = [
                    request::set_streaming_slots(f, &Guard::Neighbours.slots()),
                    request::set_streaming_timing(f, self.cfg.interval_us, u32::MAX, 0),
                    request::simple(f, cmd::START_STREAMING),
                ];
                self.sink.event(DriverEvent::GuardFallback {
                    role: s.role,
                    reason: why,
                });
                for p in pkts {
                    if let Err(e) = port.write_all(p.as_bytes()) {
                        return (format!("write: {e}").into(), last_any.elapsed());
                    }
                }
            }
            // Newest valid frame of any sensor on the port.
            let newest = proc
                .sensors()
                .iter()
                .filter_map(|s| s.last_frame_at)
                .max()
                .unwrap_or(started);
            last_any = newest.max(started);
            if now.duration_since(last_any) > silence {
                return (
                    format!("no valid frame for {} ms", silence.as_millis()).into(),
                    now.duration_since(last_any),
                );
            }
            // Dongle: a single silent sensor is re-armed, the port stays up.
            if proc.sensors().len() > 1 {
                let interval = self.cfg.interval_us;
                let axes = self.cfg.axis_directions;
                for (i, s) in proc.sensors_mut().iter_mut().enumerate() {
                    let age = now.duration_since(s.last_frame_at.unwrap_or(started));
                    if age > silence {
                        if !s.silent {
                            s.silent = true;
                            s.counters.streaming.store(0, Ordering::Relaxed);
                            self.sink.event(DriverEvent::SensorSilent {
                                role: s.role,
                                since_last_frame: age,
                            });
                            rearm_at[i] = (now, self.cfg.backoff_initial);
                        }
                        if now >= rearm_at[i].0
                            && let Some(lid) = s.lid
                        {
                            let f = Framing::WirelessHeader(lid);
                            let pkts = [
                                request::set_axis_directions(f, axes),
                                request::set_streaming_slots(f, &s.guard.slots()),
                                request::set_streaming_timing(f, interval, u32::MAX, 0),
                                request::simple(f, cmd::START_STREAMING),
                            ];
                            for p in pkts {
                                if let Err(e) = port.write_all(p.as_bytes()) {
                                    return (format!("write: {e}").into(), age);
                                }
                            }
                            let next = (rearm_at[i].1 * 2).min(self.cfg.backoff_max);
                            rearm_at[i] = (now + rearm_at[i].1, next);
                        }
                    } else if s.silent && s.last_frame_at.is_some() {
                        s.silent = false;
                        s.counters.streaming.store(1, Ordering::Relaxed);
                        self.sink.event(DriverEvent::SensorResumed { role: s.role });
                    }
                }
            }
        }
    }

    // ----- connect ------------------------------------------------------------------------

    /// Runs the connect sequence; returns the connected sensors and the firmware string.
    fn connect(&mut self, port: &mut Port) -> ConnectResult<(Vec<Connected>, String)> {
        let mut dec = Decoder::new(DecoderConfig {
            header: HeaderFields::NONE,
            stream_payload_len: Some(1),
            strict_replies: true,
        });
        match self.job.clone() {
            PortJob::Wired(w) => self.connect_wired(port, &mut dec, &w),
            PortJob::Dongle(d) => self.connect_dongle(port, &mut dec, &d),
        }
    }

    fn write(&self, port: &mut Port, p: &CommandPacket) -> ConnectResult<()> {
        port.write_all(p.as_bytes())
            .map_err(|e| format!("write {:02x}: {e}", p.cmd()))
    }

    /// Sends `p` and waits for its reply (with retries). `expect` is the expectation for
    /// F7/F8 commands; F9/FA replies are matched by echo (and logical id).
    fn transact(
        &mut self,
        port: &mut Port,
        dec: &mut Decoder,
        p: CommandPacket,
        expect: Option<Expect>,
    ) -> ConnectResult<Reply> {
        let mut last_err = String::new();
        for _ in 0..self.cfg.command_attempts.max(1) {
            if self.stopping() {
                return Err("stopping".into());
            }
            // Drop leftovers of an earlier (corrupt, late or timed-out) reply: nothing
            // streams during the connect sequence, so buffered bytes are garbage.
            dec.reset();
            if let Some(e) = expect {
                dec.expect(e).map_err(|e| e.to_string())?;
            }
            self.write(port, &p)?;
            let deadline = Instant::now() + self.cfg.command_timeout;
            let want_lid = p.framing().logical_id();
            while Instant::now() < deadline {
                if self.stopping() {
                    return Err("stopping".into());
                }
                let n = match port.read(&mut self.buf[..]) {
                    ReadOutcome::Data(n) => n,
                    ReadOutcome::Timeout => continue,
                    ReadOutcome::Disconnected(why) => return Err(why),
                };
                let mut found = None;
                dec.feed(&self.buf[..n], |item| {
                    if let Item::Reply(r) = item
                        && found.is_none()
                        && r.cmd == Some(p.cmd())
                        && (want_lid.is_none() || r.logical_id() == want_lid)
                    {
                        found = Some(r);
                    }
                });
                if let Some(r) = found {
                    return Ok(r);
                }
            }
            last_err = format!("no reply to command 0x{:02x}", p.cmd());
        }
        Err(last_err)
    }

    /// F7 getter with a fixed-length bare reply.
    fn get_plain(
        &mut self,
        port: &mut Port,
        dec: &mut Decoder,
        c: u8,
        args: &[u8],
        len: u8,
    ) -> ConnectResult<Payload> {
        let p = CommandPacket::new(Framing::Plain, c, args).map_err(|e| e.to_string())?;
        let r = self.transact(port, dec, p, Some(Expect::Plain { cmd: c, len }))?;
        Ok(r.payload)
    }

    /// Header command (F9 or FA), which must succeed.
    fn header_cmd(
        &mut self,
        port: &mut Port,
        dec: &mut Decoder,
        p: CommandPacket,
    ) -> ConnectResult<Payload> {
        let r = self.transact(port, dec, p, None)?;
        if !r.is_success() {
            return Err(format!(
                "command 0x{:02x}{} failed",
                p.cmd(),
                p.framing()
                    .logical_id()
                    .map(|l| format!(" (lid {l})"))
                    .unwrap_or_default()
            ));
        }
        Ok(r.payload)
    }

    fn stop_settle_flush(&mut self, port: &mut Port, dec: &mut Decoder) -> ConnectResult<()> {
        self.write(port, &request::simple(Framing::Plain, cmd::STOP_STREAMING))?;
        port.drain_for(self.cfg.settle)
            .map_err(|e| format!("settle: {e}"))?;
        dec.reset();
        Ok(())
    }

    /// Firmware, hardware version (device type) and serial with F7.
    fn identify(
        &mut self,
        port: &mut Port,
        dec: &mut Decoder,
    ) -> ConnectResult<(String, String, u32)> {
        // Plain replies carry no checksum: a version that is not one (a corrupted byte)
        // is asked again, up to three times in all; the last answer is kept (it is only
        // reported).
        let mut fw = self.get_plain(port, dec, cmd::GET_FIRMWARE_VERSION, &[], 12)?;
        for _ in 1..3 {
            if firmware_plausible(ascii(&fw).trim()) {
                break;
            }
            fw = self.get_plain(port, dec, cmd::GET_FIRMWARE_VERSION, &[], 12)?;
        }
        let hw = self.get_plain(port, dec, cmd::GET_HARDWARE_VERSION, &[], 32)?;
        let sn = self.get_plain(port, dec, cmd::GET_SERIAL_NUMBER, &[], 4)?;
        let serial = u32_of(&sn).ok_or("short serial number reply")?;
        Ok((ascii(&fw).trim().to_string(), device_type(&hw), serial))
    }

    /// Sets a header bitfield with F7 and reads it back.
    fn set_header(
        &mut self,
        port: &mut Port,
        dec: &mut Decoder,
        set: CommandPacket,
        get: u8,
        want: HeaderFields,
    ) -> ConnectResult<()> {
        self.write(port, &set)?;
        let got = self.get_plain(port, dec, get, &[], 4)?;
        let v = u32_of(&got).ok_or("short header reply")?;
        if HeaderFields::from_u32(v) != want {
            return Err(format!(
                "response header read back as 0x{v:02x}, wanted 0x{:02x}",
                want.0
            ));
        }
        Ok(())
    }

    /// Axis directions, slots, timing and start on one sensor (F9 or FA framing). Returns
    /// how its frames are guarded: [`Guard::Copies`] when it took the 3-slot set and reads
    /// it back, else [`Guard::Neighbours`] and why.
    fn configure_stream(
        &mut self,
        port: &mut Port,
        dec: &mut Decoder,
        f: Framing,
    ) -> ConnectResult<(Guard, Option<String>)> {
        let axes = self.cfg.axis_directions;
        self.header_cmd(port, dec, request::set_axis_directions(f, axes))?;
        let back = self.header_cmd(port, dec, request::simple(f, cmd::GET_AXIS_DIRECTIONS))?;
        if back.as_slice() != [axes] {
            return Err(format!(
                "axis directions read back as {:?}, wanted 0x{axes:02x}",
                back.as_slice()
            ));
        }
        let want = Guard::Copies.slots();
        let r = self.transact(port, dec, request::set_streaming_slots(f, &want), None)?;
        let why = if !r.is_success() {
            Some("the sensor refused slots 0x25, 0x26, 0x27 (failure status)".to_string())
        } else {
            match self.header_cmd(port, dec, request::simple(f, cmd::GET_STREAMING_SLOTS)) {
                Err(e) if e == "stopping" => return Err(e),
                Err(e) => Some(format!("slots 0x25, 0x26, 0x27 not read back ({e})")),
                Ok(back) => (back.as_slice() != want.0).then(|| {
                    format!(
                        "slots 0x25, 0x26, 0x27 read back as {:02x?}",
                        back.as_slice()
                    )
                }),
            }
        };
        let guard = if why.is_some() {
            self.header_cmd(
                port,
                dec,
                request::set_streaming_slots(f, &Guard::Neighbours.slots()),
            )?;
            Guard::Neighbours
        } else {
            Guard::Copies
        };
        let interval = self.cfg.interval_us;
        self.header_cmd(
            port,
            dec,
            request::set_streaming_timing(f, interval, u32::MAX, 0),
        )?;
        self.header_cmd(port, dec, request::simple(f, cmd::START_STREAMING))?;
        Ok((
            guard,
            why.map(|w| format!("{w}: slots 0x26, 0x27 and the neighbour test")),
        ))
    }

    fn connect_wired(
        &mut self,
        port: &mut Port,
        dec: &mut Decoder,
        w: &WiredSensor,
    ) -> ConnectResult<(Vec<Connected>, String)> {
        self.stop_settle_flush(port, dec)?;
        let (fw, dev, serial) = self.identify(port, dec)?;
        if dev == "DNG" {
            return Err("the device on this port is a dongle, configured as a wired sensor".into());
        }
        if let Some(want) = w.serial
            && want != serial
        {
            return Err(format!(
                "serial number {serial:08X} on this port, configured {want:08X}"
            ));
        }
        let h = HeaderFields::ROBUST_WIRED;
        self.set_header(
            port,
            dec,
            request::set_wired_header(Framing::Plain, h),
            cmd::GET_WIRED_HEADER,
            h,
        )?;
        // Streamed frames of 24 or 60 bytes may follow the start: the length field delimits.
        dec.set_config(DecoderConfig {
            header: h,
            stream_payload_len: None,
            strict_replies: true,
        });
        let guard = self.configure_stream(port, dec, Framing::Header)?;
        Ok((
            vec![Connected {
                role: w.role,
                serial,
                lid: None,
                device_type: dev,
                missing: None,
                guard,
            }],
            fw,
        ))
    }

    fn connect_dongle(
        &mut self,
        port: &mut Port,
        dec: &mut Decoder,
        d: &DongleConfig,
    ) -> ConnectResult<(Vec<Connected>, String)> {
        self.stop_settle_flush(port, dec)?;
        // Pairing table, then stop every paired sensor (a stale wireless stream).
        let mut table = [0u32; MAX_LOGICAL_IDS as usize];
        for lid in 0..MAX_LOGICAL_IDS {
            let p = match self.get_plain(port, dec, cmd::DONGLE_GET_SERIAL_AT_LID, &[lid], 4) {
                Ok(p) => p,
                Err(e) if lid == 0 => {
                    // Say what the device is when it is not a dongle at all.
                    let (_, dev, _) = self.identify(port, dec)?;
                    if dev != "DNG" {
                        return Err(format!(
                            "device type {dev:?} on a port configured as a dongle (expected DNG)"
                        ));
                    }
                    return Err(e);
                }
                Err(e) => return Err(e),
            };
            table[lid as usize] = u32_of(&p).ok_or("short pairing-table reply")?;
        }
        for lid in 0..MAX_LOGICAL_IDS {
            if table[lid as usize] != 0 {
                let p = request::simple(Framing::WirelessMini(lid), cmd::STOP_STREAMING);
                // A sensor that is off does not answer: not an error here.
                let _ = self.transact(
                    port,
                    dec,
                    p,
                    Some(Expect::Mini {
                        cmd: cmd::STOP_STREAMING,
                        lid,
                    }),
                );
            }
        }
        port.drain_for(self.cfg.settle)
            .map_err(|e| format!("settle: {e}"))?;
        dec.reset();
        let (fw, dev, _dongle_serial) = self.identify(port, dec)?;
        if dev != "DNG" {
            return Err(format!(
                "device type {dev:?} on a port configured as a dongle (expected DNG)"
            ));
        }
        let h = HeaderFields::ROBUST_WIRELESS;
        self.set_header(
            port,
            dec,
            request::set_wired_header(Framing::Plain, h),
            cmd::GET_WIRED_HEADER,
            h,
        )?;
        self.set_header(
            port,
            dec,
            request::set_wireless_header(Framing::Plain, h),
            cmd::DONGLE_GET_WIRELESS_HEADER,
            h,
        )?;
        dec.set_config(DecoderConfig {
            header: h,
            stream_payload_len: None,
            strict_replies: true,
        });
        self.header_cmd(port, dec, request::set_auto_flush(Framing::Header, true))?;
        let mut out = Vec::new();
        for s in &d.sensors {
            let lid = match s.matcher {
                SensorMatch::LogicalId(l) => Some(l),
                SensorMatch::Serial(sn) => table.iter().position(|&t| t == sn).map(|i| i as u8),
            };
            let result = match lid {
                None => Err(format!(
                    "serial number {:08X} is not paired with the dongle",
                    match s.matcher {
                        SensorMatch::Serial(sn) => sn,
                        SensorMatch::LogicalId(_) => 0,
                    }
                )),
                Some(lid) => self.connect_wireless(port, dec, lid),
            };
            match result {
                Ok((serial, device_type, guard)) => out.push(Connected {
                    role: s.role,
                    serial,
                    lid,
                    device_type,
                    missing: None,
                    guard,
                }),
                Err(e) if e == "stopping" => return Err(e),
                Err(e) => out.push(Connected {
                    role: s.role,
                    serial: lid.map_or(0, |l| table[l as usize]),
                    lid,
                    device_type: String::new(),
                    missing: Some(e),
                    guard: (Guard::Copies, None),
                }),
            }
        }
        if out.iter().all(|c| c.missing.is_some()) {
            let why: Vec<String> = out
                .iter()
                .map(|c| format!("{}: {}", c.role, c.missing.as_deref().unwrap_or("")))
                .collect();
            return Err(format!("no wireless sensor answers ({})", why.join("; ")));
        }
        Ok((out, fw))
    }

    /// Serial number, device type, then the stream configuration of the wireless sensor at
    /// `lid`.
    fn connect_wireless(
        &mut self,
        port: &mut Port,
        dec: &mut Decoder,
        lid: u8,
    ) -> ConnectResult<(u32, String, (Guard, Option<String>))> {
        let f = Framing::WirelessHeader(lid);
        let sn = self.header_cmd(port, dec, request::simple(f, cmd::GET_SERIAL_NUMBER))?;
        let serial = u32_of(&sn).ok_or("short serial number reply")?;
        let hw = self.header_cmd(port, dec, request::simple(f, cmd::GET_HARDWARE_VERSION))?;
        let guard = self.configure_stream(port, dec, f)?;
        Ok((serial, device_type(&hw), guard))
    }
}

/// True for a firmware version as the 3-Space 2.x reports it (0xDF: `%d%b%Y` and up to
/// three more letters or digits, e.g. `21Jun2014A00`).
fn firmware_plausible(s: &str) -> bool {
    const MONTHS: [&str; 12] = [
        "Jan", "Feb", "Mar", "Apr", "May", "Jun", "Jul", "Aug", "Sep", "Oct", "Nov", "Dec",
    ];
    let b = s.as_bytes();
    let day = b.iter().take_while(|c| c.is_ascii_digit()).count();
    if !(1..=2).contains(&day) || b.len() < day + 7 {
        return false;
    }
    let d = b[..day]
        .iter()
        .fold(0u32, |a, c| 10 * a + u32::from(c - b'0'));
    let month = &b[day..day + 3];
    let year = &b[day + 3..day + 7];
    let rest = &b[day + 7..];
    (1..=31).contains(&d)
        && MONTHS.iter().any(|m| m.as_bytes() == month)
        && year.iter().all(u8::is_ascii_digit)
        && year.starts_with(b"20")
        && rest.len() <= 3
        && rest.iter().all(u8::is_ascii_alphanumeric)
}

#[cfg(test)]
mod firmware_tests {
    use super::firmware_plausible;

    #[test]
    fn firmware_versions_are_told_from_corrupted_ones() {
        for ok in ["21Jun2014A00", "1Jun2014A00", "25Apr2013A00", "2Feb2016"] {
            assert!(firmware_plausible(ok), "{ok}");
        }
        // One byte changed (soak finding), cut, shifted, or not ASCII text.
        for bad in [
            "2u1Jun2014A0",
            "21Jux2014A00",
            "21Jun2O14A00",
            "21Jun19",
            "",
            "Jun2014A00",
            "41Jun2014A00",
            "21Jun2014A0\u{1}",
            "21Jun2014A000",
            "21J\u{fc}n2014A0",
        ] {
            assert!(!firmware_plausible(bad), "{bad}");
        }
    }
}
