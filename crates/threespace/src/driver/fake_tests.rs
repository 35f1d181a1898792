//! The whole driver (threads, port layer, connect sequence, streaming, reconnect) against a
//! small scripted wired sensor on an in-process pty pair. The end-to-end tests in the
//! repository's `tests/driver_*.rs` do the same against `imupose emulate`.

use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serialport::{SerialPort, TTYPort};

use super::*;
use crate::codec::{
    CommandParser, DeviceClass, Framing, HeaderFields, ResponseHeader, cmd, encode_reply,
};

/// Gyro x of the frame stamped `ts`: lets the test check every sample's values.
fn gyro_x_of(ts: u32) -> f32 {
    ((ts / 5000) % 1000) as f32 * 0.001
}

struct FakeOpts {
    serial: u32,
    /// Corrupt each streamed byte with this probability.
    corrupt_rate: f64,
    /// Unplug after this long, replug after `replug_after`.
    unplug_after: Option<Duration>,
    replug_after: Duration,
    /// The first this many firmware-version replies have one byte changed.
    bad_firmware_replies: u32,
}

/// A frame the fake corrupted: its timestamp, and whether its checksum byte was hit.
#[derive(Clone, Copy, Debug)]
struct Corrupted {
    ts: u32,
    checksum_byte: bool,
}

struct Rng(u64);
impl Rng {
    fn f64(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

fn make_pty(link: &Path) -> (TTYPort, TTYPort) {
    let (master, slave) = TTYPort::pair().expect("pty pair");
    let name = slave.name().expect("pty name");
    let _ = std::fs::remove_file(link);
    std::os::unix::fs::symlink(&name, link).expect("symlink");
    (master, slave)
}

/// One plug-in period of the fake sensor; returns when `until` passes or on stop.
fn serve(
    master: &mut TTYPort,
    opts: &FakeOpts,
    until: Option<Instant>,
    stop: &AtomicBool,
    rng: &mut Rng,
    corrupted: &Mutex<Vec<Corrupted>>,
) {
    master.set_timeout(Duration::from_millis(1)).unwrap();
    let mut parser = CommandParser::new(DeviceClass::Usb, DeviceClass::Usb);
    let mut header = HeaderFields::NONE;
    let mut axes = 0u8;
    let mut streaming = false;
    let mut interval = 5000u32;
    let mut slots = [cmd::EMPTY_SLOT; 8];
    let t0 = Instant::now();
    // The sensor clock: starts at an arbitrary value, ticks with the host.
    let clock0 = 3_000_000u32;
    let now_us = || clock0.wrapping_add(t0.elapsed().as_micros() as u32);
    let mut next_ts = 0u32;
    let mut bad_fw = 0u32;
    let mut buf = [0u8; 256];
    loop {
        if stop.load(Ordering::Relaxed) || until.is_some_and(|u| Instant::now() >= u) {
            return;
        }
        let mut cmds = Vec::new();
        match master.read(&mut buf) {
            Ok(n) if n > 0 => parser.feed(&buf[..n], |c| cmds.push(c)),
            _ => {}
        }
        for c in cmds {
            let mut payload: Vec<u8> = Vec::new();
            match c.cmd {
                cmd::STOP_STREAMING => streaming = false,
                cmd::GET_FIRMWARE_VERSION if bad_fw < opts.bad_firmware_replies => {
                    bad_fw += 1;
                    payload.extend_from_slice(b"2u1Jun2014A0")
                }
                cmd::GET_FIRMWARE_VERSION => payload.extend_from_slice(b"21Jun2014A00"),
                cmd::GET_HARDWARE_VERSION => {
                    payload.extend_from_slice(b"TSS-USB                 00000001")
                }
                cmd::GET_SERIAL_NUMBER => payload.extend_from_slice(&opts.serial.to_be_bytes()),
                cmd::SET_WIRED_HEADER => {
                    let a = c.args();
                    header = HeaderFields::from_u32(u32::from_be_bytes([a[0], a[1], a[2], a[3]]))
                }
                cmd::GET_WIRED_HEADER => payload.extend_from_slice(&header.to_u32().to_be_bytes()),
                cmd::SET_AXIS_DIRECTIONS => axes = c.args()[0],
                cmd::GET_AXIS_DIRECTIONS => payload.push(axes),
                cmd::SET_STREAMING_SLOTS => slots.copy_from_slice(&c.args()[..8]),
                cmd::GET_STREAMING_SLOTS => payload.extend_from_slice(&slots),
                cmd::SET_STREAMING_TIMING => {
                    let a = c.args();
                    interval = u32::from_be_bytes([a[0], a[1], a[2], a[3]]);
                }
                cmd::START_STREAMING => {
                    streaming = true;
                    next_ts = now_us();
                }
                _ => {}
            }
            let mut out = Vec::new();
            match c.framing {
                Framing::Plain => out = payload,
                _ => {
                    let h = ResponseHeader {
                        timestamp_us: now_us(),
                        echo: c.cmd,
                        ..Default::default()
                    };
                    encode_reply(header, &h, &payload, &mut out).unwrap();
                }
            }
            if master.write_all(&out).is_err() {
                return;
            }
        }
        if streaming && now_us().wrapping_sub(next_ts) < 1 << 31 {
            let ts = next_ts;
            next_ts = next_ts.wrapping_add(interval);
            let (g, a, m) = (
                [gyro_x_of(ts), 0.5, -0.5],
                [0.0, 0.0, 1.0f32],
                [0.2, 0.0, -0.45f32],
            );
            let mut p = Vec::new();
            for c in slots.iter().take_while(|&&c| c != cmd::EMPTY_SLOT) {
                let v: &[f32] = match *c {
                    cmd::GET_ALL_CORRECTED => {
                        &[g[0], g[1], g[2], a[0], a[1], a[2], m[0], m[1], m[2]]
                    }
                    cmd::GET_CORRECTED_GYRO => &g,
                    cmd::GET_CORRECTED_ACCEL => &a,
                    _ => &[],
                };
                for v in v {
                    p.extend_from_slice(&v.to_be_bytes());
                }
            }
            let h = ResponseHeader {
                timestamp_us: ts,
                echo: cmd::STREAM_ECHO,
                ..Default::default()
            };
            let mut out = Vec::new();
            encode_reply(header, &h, &p, &mut out).unwrap();
            // The checksum byte's place: after status (1), timestamp (4) and echo (1).
            let f = header.to_u32();
            let cs_at = (f & 0x08 != 0)
                .then(|| (f & 1) as usize + 4 * (f >> 1 & 1) as usize + (f >> 2 & 1) as usize);
            let mut hit = None;
            for (i, b) in out.iter_mut().enumerate() {
                if rng.f64() < opts.corrupt_rate {
                    *b ^= 1 << (rng.f64() * 8.0) as u32;
                    let h = hit.get_or_insert(Corrupted {
                        ts,
                        checksum_byte: false,
                    });
                    h.checksum_byte |= Some(i) == cs_at;
                }
            }
            if let Some(h) = hit {
                corrupted.lock().unwrap().push(h);
            }
            if master.write_all(&out).is_err() {
                return;
            }
        }
    }
}

fn spawn_fake(
    link: PathBuf,
    opts: FakeOpts,
    stop: Arc<AtomicBool>,
) -> (std::thread::JoinHandle<()>, Arc<Mutex<Vec<Corrupted>>>) {
    let corrupted = Arc::new(Mutex::new(Vec::new()));
    let c2 = corrupted.clone();
    let (mut master, mut slave) = make_pty(&link);
    let h = std::thread::spawn(move || {
        // The fake device must not stall when the test machine is busy (hardware does
        // not); the driver's reader threads run at raised priority too (`config`).
        let _ = crate::rt::raise_current_thread(20);
        // A fresh seed per run (printed, to reproduce a failure).
        let seed = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(1, |d| d.as_nanos() as u64)
            | 1;
        eprintln!("fake sensor seed {seed:#x}");
        let mut rng = Rng(seed);
        let start = Instant::now();
        serve(
            &mut master,
            &opts,
            opts.unplug_after.map(|d| start + d),
            &stop,
            &mut rng,
            &c2,
        );
        if opts.unplug_after.is_some() && !stop.load(Ordering::Relaxed) {
            // Unplug: the device and its node vanish.
            let _ = std::fs::remove_file(&link);
            drop(master);
            drop(slave);
            std::thread::sleep(opts.replug_after);
            let (m, s) = make_pty(&link);
            master = m;
            slave = s;
            serve(&mut master, &opts, None, &stop, &mut rng, &c2);
        }
        drop(slave);
    });
    (h, corrupted)
}

type Log = (Vec<DriverSample>, Vec<(Instant, DriverEvent)>);

/// Polls `cond` on what the sink got (every 10 ms) until it holds; panics after `limit`.
fn wait_until(sink: &Shared, limit: Duration, what: &str, cond: impl Fn(&Log) -> bool) {
    let t0 = Instant::now();
    loop {
        if cond(&sink.0.lock().unwrap()) {
            return;
        }
        assert!(
            t0.elapsed() < limit,
            "timed out after {limit:?} waiting for {what}"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

fn count_events(l: &Log, f: impl Fn(&DriverEvent) -> bool) -> usize {
    l.1.iter().filter(|(_, e)| f(e)).count()
}

#[derive(Clone, Default)]
struct Shared(Arc<Mutex<Log>>);
impl SampleSink for Shared {
    fn sample(&mut self, s: DriverSample) {
        self.0.lock().unwrap().0.push(s);
    }
    fn event(&mut self, e: DriverEvent) {
        self.0.lock().unwrap().1.push((Instant::now(), e));
    }
}

fn temp_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!(
        "imupose-driver-{tag}-{}-{}",
        std::process::id(),
        Instant::now().elapsed().as_nanos()
    ));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn config(link: &Path, serial: Option<u32>) -> DriverConfig {
    DriverConfig {
        wired: vec![WiredSensor {
            role: SensorRole::Thigh,
            port: link.to_path_buf(),
            serial,
        }],
        realtime_priority: 10,
        ..Default::default()
    }
}

#[test]
fn streams_survives_unplug_and_replug() {
    let dir = temp_dir("replug");
    let link = dir.join("tty");
    let stop = Arc::new(AtomicBool::new(false));
    let (fake, _) = spawn_fake(
        link.clone(),
        FakeOpts {
            serial: 0x1234_5678,
            corrupt_rate: 0.0,
            unplug_after: Some(Duration::from_millis(900)),
            replug_after: Duration::from_millis(500),
            bad_firmware_replies: 0,
        },
        stop.clone(),
    );
    let sink = Shared::default();
    let h = Driver::start(config(&link, Some(0x1234_5678)), sink.clone()).unwrap();
    // Until the second session delivered 100 samples.
    wait_until(
        &sink,
        Duration::from_secs(15),
        "100 samples after the replug",
        |l| {
            let mut reconnected =
                l.1.iter()
                    .filter_map(|(t, e)| matches!(e, DriverEvent::Connected { .. }).then_some(*t));
            reconnected
                .nth(1)
                .is_some_and(|t| l.0.iter().filter(|s| s.arrival > t).count() >= 100)
        },
    );
    let c = h.counters(SensorRole::Thigh).unwrap();
    let epoch = h.epoch();
    h.stop();
    stop.store(true, Ordering::Relaxed);
    fake.join().unwrap();
    let (samples, events) = sink.0.lock().unwrap().clone();

    let connected: Vec<_> = events
        .iter()
        .filter(|(_, e)| {
            matches!(
                e,
                DriverEvent::Connected {
                    serial: 0x1234_5678,
                    ..
                }
            )
        })
        .collect();
    assert_eq!(connected.len(), 2, "{events:#?}");
    // The fake fills 0x25 and 0x26/0x27 from the same values: the copies guard.
    assert!(
        connected.iter().all(|(_, e)| matches!(
            e,
            DriverEvent::Connected {
                guard: Guard::Copies,
                ..
            }
        )),
        "{connected:?}"
    );
    assert_eq!(c.guard, Some(Guard::Copies));
    assert_eq!(c.copies_rejects, 0);
    let (t_disc, since) = events
        .iter()
        .find_map(|(t, e)| match e {
            DriverEvent::Disconnected {
                since_last_frame, ..
            } => Some((*t, *since_last_frame)),
            _ => None,
        })
        .expect("a disconnect event");
    assert!(
        since < Duration::from_millis(250),
        "noticed after {since:?}"
    );
    let last_before = samples
        .iter()
        .filter(|s| s.arrival < t_disc)
        .map(|s| s.arrival)
        .max()
        .unwrap();
    assert!(t_disc - last_before < Duration::from_millis(250));
    assert_eq!(c.reconnects, 1);
    assert_eq!(c.disconnects, 1);
    assert!(c.streaming);
    let after = samples.iter().filter(|s| s.arrival > t_disc).count();
    assert!(after > 80, "only {after} samples after the replug");
    assert!(samples.len() > 250, "{} samples", samples.len());
    for s in &samples {
        assert_eq!(s.sample.gyro[0] as f32, gyro_x_of(s.sensor_time_us as u32));
        assert_eq!(s.sample.accel[2], STANDARD_GRAVITY);
        // The compass of 0x25, gauss → µT.
        let m = s.sample.mag.expect("the compass");
        assert!((m[0] - 20.0).abs() < 1e-4 && m[1] == 0.0 && (m[2] + 45.0).abs() < 1e-4);
    }
    // Host times are monotonic and close to the arrivals.
    assert!(
        samples
            .windows(2)
            .all(|w| w[1].sample.time_s >= w[0].sample.time_s)
    );
    // (A pty's bytes reach the reader through the kernel's tty workqueue, which runs at
    // normal priority: on a loaded machine some arrive late, in clumps, whatever the
    // threads' own priorities. The mapping follows the earliest arrivals: never early,
    // the median within 10 ms, nine in ten within 50 ms.)
    let mut lags: Vec<f64> = samples
        .iter()
        .map(|s| s.arrival.duration_since(epoch).as_secs_f64() - s.sample.time_s)
        .collect();
    for (s, lag) in samples.iter().zip(&lags) {
        assert!((-0.005..1.0).contains(lag), "lag {lag} s for {s:?}");
    }
    lags.sort_by(f64::total_cmp);
    let median = lags[lags.len() / 2];
    let p90 = lags[lags.len() * 9 / 10];
    assert!(median < 0.01, "median lag {median} s");
    assert!(p90 < 0.05, "90th percentile of the lag {p90} s");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_firmware_version_that_is_not_one_is_asked_again() {
    let dir = temp_dir("fw");
    let link = dir.join("tty");
    let stop = Arc::new(AtomicBool::new(false));
    let (fake, _) = spawn_fake(
        link.clone(),
        FakeOpts {
            serial: 7,
            corrupt_rate: 0.0,
            unplug_after: None,
            replug_after: Duration::ZERO,
            bad_firmware_replies: 2,
        },
        stop.clone(),
    );
    let sink = Shared::default();
    let h = Driver::start(config(&link, None), sink.clone()).unwrap();
    wait_until(&sink, Duration::from_secs(15), "connected", |l| {
        l.1.iter()
            .any(|(_, e)| matches!(e, DriverEvent::Connected { .. }))
    });
    h.stop();
    stop.store(true, Ordering::Relaxed);
    fake.join().unwrap();
    let (_, events) = sink.0.lock().unwrap().clone();
    let fw: Vec<&String> = events
        .iter()
        .filter_map(|(_, e)| match e {
            DriverEvent::Connected { firmware, .. } => Some(firmware),
            _ => None,
        })
        .collect();
    assert_eq!(fw, vec!["21Jun2014A00"], "{events:#?}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn corrupted_bytes_never_become_wrong_samples() {
    let dir = temp_dir("corrupt");
    let link = dir.join("tty");
    let stop = Arc::new(AtomicBool::new(false));
    let (fake, corrupted) = spawn_fake(
        link.clone(),
        FakeOpts {
            serial: 7,
            corrupt_rate: 0.003,
            unplug_after: None,
            replug_after: Duration::ZERO,
            bad_firmware_replies: 0,
        },
        stop.clone(),
    );
    let sink = Shared::default();
    let h = Driver::start(config(&link, None), sink.clone()).unwrap();
    wait_until(&sink, Duration::from_secs(15), "500 samples", |l| {
        l.0.len() >= 500
    });
    let c = h.counters(SensorRole::Thigh).unwrap();
    h.stop();
    stop.store(true, Ordering::Relaxed);
    fake.join().unwrap();
    let (samples, events) = sink.0.lock().unwrap().clone();
    let why = format!("{c:?}; events {events:?}");
    let corrupted = corrupted.lock().unwrap().clone();
    assert!(corrupted.len() > 5, "the test must corrupt something");
    assert!(samples.len() > 300, "{} samples", samples.len());
    // The grid's phase: the most common timestamp modulo 5000 (the first sample may itself
    // carry a slightly corrupted timestamp).
    let mut phases = std::collections::HashMap::new();
    for s in &samples {
        *phases.entry(s.sensor_time_us % 5000).or_insert(0usize) += 1;
    }
    let phase = phases
        .iter()
        .max_by_key(|(_, n)| **n)
        .map(|(p, _)| *p)
        .unwrap();
    let hit = |ts: u32| corrupted.iter().find(|c| c.ts == ts);
    let mut collisions = 0;
    let mut ts_errors = 0;
    let mut truth: Vec<(u64, u64)> = Vec::new(); // (accepted, true) sensor times
    for s in &samples {
        // The frame's true timestamp: the grid point whose gyro code (`gyro_x_of`) the
        // payload carries, nearest to the one accepted (the nearest grid point if the
        // payload itself was corrupted: the value check below then judges it).
        let r = ((s.sensor_time_us + 5000 - phase) % 5000) as i64;
        let nearest = s.sensor_time_us as i64 - if r > 2500 { r - 5000 } else { r };
        let code = (s.sample.gyro[0] * 1000.0).round() as i64;
        let true_us = [0, -1, 1, -2, 2, -3, 3]
            .into_iter()
            .map(|k| nearest + 5000 * k)
            .find(|&t| t > 0 && i64::from((t as u32 / 5000) % 1000) == code)
            .unwrap_or(nearest) as u64;
        let err = s.sensor_time_us as i64 - true_us as i64;
        let ts = true_us as u32;
        if err != 0 {
            assert!(hit(ts).is_some(), "off by {err} µs: {s:?}; {why}");
            ts_errors += 1;
        }
        truth.push((s.sensor_time_us, true_us));
        let sent = [gyro_x_of(ts), 0.5, -0.5, 0.0, 0.0, 1.0f32];
        let got = [
            s.sample.gyro[0] as f32,
            s.sample.gyro[1] as f32,
            s.sample.gyro[2] as f32,
            (s.sample.accel[0] / STANDARD_GRAVITY) as f32,
            (s.sample.accel[1] / STANDARD_GRAVITY) as f32,
            (s.sample.accel[2] / STANDARD_GRAVITY) as f32,
        ];
        if got != sent {
            // Only a corruption the 2.x checksum (payload sum mod 256) cannot see may get
            // through: bytes changed with the same sum, or the checksum byte changed along
            // with the payload, in a corrupted frame.
            let sum = |v: &[f32; 6]| {
                v.iter()
                    .flat_map(|x| x.to_be_bytes())
                    .fold(0u8, |a, b| a.wrapping_add(b))
            };
            assert!(
                hit(ts).is_some_and(|c| c.checksum_byte || sum(&got) == sum(&sent)),
                "wrong sample the checksum would have caught: {s:?}; {why}"
            );
            collisions += 1;
        }
    }
    // A corrupted timestamp the gate cannot tell from the link's timing (gate.rs, "What
    // it cannot catch": lowered into the place of frames lost before it, raised by less
    // than half a step) keeps the sample between its true neighbours: accepted times and
    // true times are in the same order.
    for w in truth.windows(2) {
        assert!(
            w[1].0 > w[0].0 && w[1].1 > w[0].1,
            "out of order: {w:?}; {why}"
        );
    }
    eprintln!(
        "{collisions} checksum collisions, {ts_errors} corrupted timestamps accepted in order, among {} corrupted frames",
        corrupted.len()
    );
    assert!(ts_errors * 4 <= corrupted.len(), "{ts_errors}");
    assert!(collisions <= 3, "{collisions} checksum collisions");
    // Every corrupted frame was dropped (or its corruption hit nothing that matters).
    let errors = c.port_checksum_errors
        + c.port_framing_errors
        + c.timestamp_rejects
        + c.value_rejects
        + c.bad_frames;
    assert!(errors > 0, "{c:?}");
    assert!(c.gaps > 0, "{c:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn wrong_serial_is_refused_and_retried() {
    let dir = temp_dir("serial");
    let link = dir.join("tty");
    let stop = Arc::new(AtomicBool::new(false));
    let (fake, _) = spawn_fake(
        link.clone(),
        FakeOpts {
            serial: 1,
            corrupt_rate: 0.0,
            unplug_after: None,
            replug_after: Duration::ZERO,
            bad_firmware_replies: 0,
        },
        stop.clone(),
    );
    let sink = Shared::default();
    let h = Driver::start(config(&link, Some(2)), sink.clone()).unwrap();
    wait_until(
        &sink,
        Duration::from_secs(10),
        "two refused connects",
        |l| {
            count_events(
                l,
                |e| matches!(e, DriverEvent::ConnectFailed { error, .. } if error.contains("serial number")),
            ) >= 2
        },
    );
    let c = h.counters(SensorRole::Thigh).unwrap();
    h.stop();
    stop.store(true, Ordering::Relaxed);
    fake.join().unwrap();
    let (samples, events) = sink.0.lock().unwrap().clone();
    assert!(samples.is_empty());
    assert!(c.port_connect_failures >= 2, "{c:?}");
    assert!(events.iter().any(|(_, e)| matches!(
        e,
        DriverEvent::ConnectFailed { error, .. } if error.contains("serial number")
    )));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn failing_port_backs_off_and_stop_joins_quickly() {
    // A node that is there but is no serial port (a regular file): opening fails.
    let dir = std::env::temp_dir().join(format!("imupose-failing-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let node = dir.join("not-a-tty");
    std::fs::write(&node, b"").unwrap();
    let sink = Shared::default();
    let h = Driver::start(config(&node, None), sink.clone()).unwrap();
    wait_until(
        &sink,
        Duration::from_secs(10),
        "three connect failures",
        |l| count_events(l, |e| matches!(e, DriverEvent::ConnectFailed { .. })) >= 3,
    );
    let t = Instant::now();
    h.stop();
    assert!(t.elapsed() < Duration::from_millis(500));
    let (_, events) = sink.0.lock().unwrap().clone();
    let delays: Vec<Duration> = events
        .iter()
        .filter_map(|(_, e)| match e {
            DriverEvent::ConnectFailed { retry_in, .. } => Some(*retry_in),
            _ => None,
        })
        .collect();
    // 100, 200, 400 ms... within 800 ms: 3 or 4 attempts, doubling.
    assert!((3..=4).contains(&delays.len()), "{delays:?}");
    assert!(delays.windows(2).all(|w| w[1] == w[0] * 2));
    let _ = std::fs::remove_dir_all(&dir);
}

/// An absent node (unplugged) is not retried on a back-off: the driver reports it (again
/// every `backoff_max`, 2 s, while it lasts: once in the 0.7 s here) and waits for the node
/// to reappear (issue 26 item 5); stop still joins quickly.
#[test]
fn absent_port_waits_for_its_node_and_stop_joins_quickly() {
    let sink = Shared::default();
    let h = Driver::start(
        config(Path::new("/nonexistent/imupose-tty"), None),
        sink.clone(),
    )
    .unwrap();
    wait_until(&sink, Duration::from_secs(10), "a connect failure", |l| {
        count_events(l, |e| matches!(e, DriverEvent::ConnectFailed { .. })) >= 1
    });
    std::thread::sleep(Duration::from_millis(700));
    let t = Instant::now();
    h.stop();
    assert!(t.elapsed() < Duration::from_millis(500));
    let (_, events) = sink.0.lock().unwrap().clone();
    let failed: Vec<&DriverEvent> = events
        .iter()
        .map(|(_, e)| e)
        .filter(|e| matches!(e, DriverEvent::ConnectFailed { .. }))
        .collect();
    assert_eq!(
        failed.len(),
        1,
        "no retries while the node is absent: {failed:?}"
    );
    assert!(
        matches!(failed[0], DriverEvent::ConnectFailed { retry_in, error, .. }
            if retry_in.is_zero() && error.contains("reappears")),
        "{failed:?}"
    );
}

/// A scripted dongle with wireless sensors at lids 0 and 1; lid 1 goes out of range
/// (no frames, no replies) between `mute.0` and `mute.1` after the start and comes back
/// not streaming (as after a brown-out), so only the driver's re-arm brings it back.
fn serve_dongle(master: &mut TTYPort, mute: (Duration, Duration), stop: &AtomicBool) {
    let _ = crate::rt::raise_current_thread(20);
    master.set_timeout(Duration::from_millis(1)).unwrap();
    let mut parser = CommandParser::new(DeviceClass::Dongle, DeviceClass::Wl);
    let mut wired_h = HeaderFields::NONE;
    let mut wireless_h = HeaderFields::NONE;
    let mut axes = [0u8; 2];
    let mut slots = [[cmd::EMPTY_SLOT; 8]; 2];
    let mut streaming = [false; 2];
    let t0 = Instant::now();
    let clock0 = [7_000_000u32, 9_000_123];
    let now_us = |l: usize| clock0[l].wrapping_add(t0.elapsed().as_micros() as u32);
    let mut next_ts = [0u32; 2];
    let mut buf = [0u8; 256];
    let muted = |t: Duration| t >= mute.0 && t < mute.1;
    let mut was_muted = false;
    while !stop.load(Ordering::Relaxed) {
        let is_muted = muted(t0.elapsed());
        if was_muted && !is_muted {
            streaming[1] = false; // came back after a brown-out
        }
        was_muted = is_muted;
        let mut cmds = Vec::new();
        if let Ok(n) = master.read(&mut buf)
            && n > 0
        {
            parser.feed(&buf[..n], |c| cmds.push(c));
        }
        for c in cmds {
            let lid = c.framing.logical_id();
            let l = lid.map(usize::from);
            if l.is_some_and(|l| l > 1 || (l == 1 && is_muted)) {
                continue; // nobody there
            }
            let a = c.args();
            let mut payload: Vec<u8> = Vec::new();
            match (l, c.cmd) {
                (None, cmd::STOP_STREAMING) | (None, cmd::DONGLE_SET_AUTO_FLUSH) => {}
                (None, cmd::DONGLE_GET_SERIAL_AT_LID) => {
                    let s: u32 = if a[0] < 2 { 100 + u32::from(a[0]) } else { 0 };
                    payload.extend_from_slice(&s.to_be_bytes());
                }
                (None, cmd::GET_FIRMWARE_VERSION) | (Some(_), cmd::GET_FIRMWARE_VERSION) => {
                    payload.extend_from_slice(b"21Jun2014A00")
                }
                (None, cmd::GET_HARDWARE_VERSION) => {
                    payload.extend_from_slice(b"TSS-DNG                 00000001")
                }
                (Some(_), cmd::GET_HARDWARE_VERSION) => {
                    payload.extend_from_slice(b"TSS-WL                  00000001")
                }
                (None, cmd::GET_SERIAL_NUMBER) => payload.extend_from_slice(&7u32.to_be_bytes()),
                (Some(l), cmd::GET_SERIAL_NUMBER) => {
                    payload.extend_from_slice(&(100 + l as u32).to_be_bytes())
                }
                (None, cmd::SET_WIRED_HEADER) => {
                    wired_h = HeaderFields::from_u32(u32::from_be_bytes([a[0], a[1], a[2], a[3]]))
                }
                (None, cmd::DONGLE_SET_WIRELESS_HEADER) => {
                    wireless_h =
                        HeaderFields::from_u32(u32::from_be_bytes([a[0], a[1], a[2], a[3]]))
                }
                (None, cmd::GET_WIRED_HEADER) => {
                    payload.extend_from_slice(&wired_h.to_u32().to_be_bytes())
                }
                (None, cmd::DONGLE_GET_WIRELESS_HEADER) => {
                    payload.extend_from_slice(&wireless_h.to_u32().to_be_bytes())
                }
                (Some(l), cmd::SET_AXIS_DIRECTIONS) => axes[l] = a[0],
                (Some(l), cmd::GET_AXIS_DIRECTIONS) => payload.push(axes[l]),
                (Some(l), cmd::SET_STREAMING_SLOTS) => slots[l].copy_from_slice(&a[..8]),
                (Some(l), cmd::GET_STREAMING_SLOTS) => payload.extend_from_slice(&slots[l]),
                (Some(l), cmd::STOP_STREAMING) => streaming[l] = false,
                (Some(l), cmd::START_STREAMING) => {
                    streaming[l] = true;
                    next_ts[l] = now_us(l);
                }
                _ => {}
            }
            let mut out = Vec::new();
            match c.framing {
                Framing::Plain => out = payload,
                Framing::WirelessMini(lid) => {
                    crate::codec::encode_mini_reply(lid, Some(&payload), 0, &mut out).unwrap()
                }
                Framing::Header | Framing::WirelessHeader(_) => {
                    let h = ResponseHeader {
                        timestamp_us: now_us(0),
                        echo: c.cmd,
                        logical_id: lid.unwrap_or(0),
                        ..Default::default()
                    };
                    let f = if lid.is_some() { wireless_h } else { wired_h };
                    encode_reply(f, &h, &payload, &mut out).unwrap();
                }
            }
            if master.write_all(&out).is_err() {
                return;
            }
        }
        for l in 0..2 {
            if !streaming[l]
                || (l == 1 && is_muted)
                || now_us(l).wrapping_sub(next_ts[l]) >= 1 << 31
            {
                continue;
            }
            let ts = next_ts[l];
            next_ts[l] = ts.wrapping_add(5000);
            let (g, a) = ([gyro_x_of(ts), l as f32, 0.0], [0.0, 0.0, 1.0f32]);
            let mut p = Vec::new();
            for c in slots[l].iter().take_while(|&&c| c != cmd::EMPTY_SLOT) {
                let v: &[f32] = match *c {
                    cmd::GET_ALL_CORRECTED => {
                        &[g[0], g[1], g[2], a[0], a[1], a[2], 0.2, 0.0, -0.45]
                    }
                    cmd::GET_CORRECTED_GYRO => &g,
                    cmd::GET_CORRECTED_ACCEL => &a,
                    _ => &[],
                };
                for v in v {
                    p.extend_from_slice(&v.to_be_bytes());
                }
            }
            let h = ResponseHeader {
                timestamp_us: ts,
                echo: cmd::STREAM_ECHO,
                logical_id: l as u8,
                ..Default::default()
            };
            let mut out = Vec::new();
            encode_reply(wireless_h, &h, &p, &mut out).unwrap();
            if master.write_all(&out).is_err() {
                return;
            }
        }
    }
}

#[test]
fn a_silent_wireless_sensor_is_reported_rearmed_and_resumes() {
    let dir = temp_dir("mute");
    let link = dir.join("dongle");
    let stop = Arc::new(AtomicBool::new(false));
    let (mut master, slave) = make_pty(&link);
    let stop2 = stop.clone();
    let fake = std::thread::spawn(move || {
        serve_dongle(
            &mut master,
            (Duration::from_millis(600), Duration::from_millis(1300)),
            &stop2,
        );
        drop(slave);
    });
    let sink = Shared::default();
    let started = Instant::now();
    let h = Driver::start(
        DriverConfig {
            dongles: vec![DongleConfig {
                port: link.clone(),
                sensors: vec![
                    DongleSensor {
                        role: SensorRole::Tibia,
                        matcher: SensorMatch::LogicalId(0),
                    },
                    DongleSensor {
                        role: SensorRole::Thigh,
                        matcher: SensorMatch::Serial(101),
                    },
                ],
            }],
            ..Default::default()
        },
        sink.clone(),
    )
    .unwrap();
    // Until the thigh resumed and streamed 60 samples since.
    wait_until(&sink, Duration::from_secs(15), "the thigh to resume", |l| {
        l.1.iter()
            .find_map(|(t, e)| {
                matches!(
                    e,
                    DriverEvent::SensorResumed {
                        role: SensorRole::Thigh
                    }
                )
                .then_some(*t)
            })
            .is_some_and(|t| {
                l.0.iter()
                    .filter(|s| s.sample.sensor == SensorRole::Thigh && s.arrival > t)
                    .count()
                    >= 60
            })
    });
    let counters = h.all_counters();
    h.stop();
    stop.store(true, Ordering::Relaxed);
    fake.join().unwrap();
    let (samples, events) = sink.0.lock().unwrap().clone();
    for (t, e) in &events {
        eprintln!("{:>7.3} s {e:?}", t.duration_since(started).as_secs_f64());
    }
    let (t_silent, since) = events
        .iter()
        .find_map(|(t, e)| match e {
            DriverEvent::SensorSilent {
                role: SensorRole::Thigh,
                since_last_frame,
            } => Some((*t, *since_last_frame)),
            _ => None,
        })
        .expect("thigh reported silent");
    assert!(since < Duration::from_millis(250), "{since:?}");
    let t_back = events
        .iter()
        .find_map(|(t, e)| {
            matches!(
                e,
                DriverEvent::SensorResumed {
                    role: SensorRole::Thigh
                }
            )
            .then_some(*t)
        })
        .expect("thigh resumed");
    assert!(t_back > t_silent);
    assert!(
        !events
            .iter()
            .any(|(_, e)| matches!(e, DriverEvent::Disconnected { .. })),
        "the dongle itself stayed up"
    );
    let thigh_after = samples
        .iter()
        .filter(|s| s.sample.sensor == SensorRole::Thigh && s.arrival > t_back)
        .count();
    assert!(
        thigh_after > 50,
        "{thigh_after} thigh samples after it resumed"
    );
    // The tibia streamed throughout: no gap around the thigh's outage.
    let tibia: Vec<_> = samples
        .iter()
        .filter(|s| s.sample.sensor == SensorRole::Tibia)
        .collect();
    assert!(tibia.len() > 200, "{} tibia samples", tibia.len());
    assert!(
        tibia
            .windows(2)
            .all(|w| w[1].sensor_time_us - w[0].sensor_time_us == 5000)
    );
    for s in &samples {
        assert_eq!(s.sample.gyro[0] as f32, gyro_x_of(s.sensor_time_us as u32));
        let lid = if s.sample.sensor == SensorRole::Tibia {
            0.0
        } else {
            1.0
        };
        assert_eq!(s.sample.gyro[1], lid, "routed by logical id");
    }
    for (role, c) in counters {
        assert!(c.streaming, "{role}: {c:?}");
        assert_eq!(c.reconnects, 0, "{role}: {c:?}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_mute_device_fails_to_connect_and_stop_is_prompt() {
    let dir = temp_dir("mute-device");
    let link = dir.join("tty");
    // A pty nobody answers on (a device that ignores every command).
    let (_master, _slave) = make_pty(&link);
    let sink = Shared::default();
    let h = Driver::start(config(&link, None), sink.clone()).unwrap();
    wait_until(&sink, Duration::from_secs(10), "a failed connect", |l| {
        count_events(l, |e| matches!(e, DriverEvent::ConnectFailed { .. })) >= 1
    });
    let t = Instant::now();
    h.stop();
    let stop_took = t.elapsed();
    let (samples, events) = sink.0.lock().unwrap().clone();
    assert!(samples.is_empty());
    assert!(
        events.iter().any(|(_, e)| matches!(
            e,
            DriverEvent::ConnectFailed { error, .. } if error.contains("no reply to command 0xdf")
        )),
        "{events:?}"
    );
    assert!(
        stop_took < Duration::from_millis(500),
        "stop took {stop_took:?}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
