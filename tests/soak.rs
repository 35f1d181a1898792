//! Fault-and-soak suite (docs/soak.md): `imupose run` on `imupose emulate` (a dongle with
//! three wireless sensors, and three wired sensors), recording on, ten clients each (seven
//! readers, one of them reconnecting and two at 50 Hz; one that stalls, one that floods
//! requests, one that sends a line without end), faults on a schedule (1e-3/byte
//! corruption, 5 % frame loss, unplug/replug of every sensor (a wired replug restarts the
//! sensor's clock from 0), a sensor's clock reset while it streams (dongle: thigh back to 0;
//! wired: back jumps ahead), wireless sensors falling silent, the dongle unplugged), then
//! `kill -9`.
//!
//! Checks: RSS grows ≤ 1 MiB after the first minute; every reading client sees `seq`
//! without gaps; every frame gap and every stale run of a sensor (≥ 0.25 s) falls in an
//! injected fault's window; the recording parses, replays, and holds everything up to
//! ≤ 0.5 s before the kill. Prints RSS and CPU over time and frames produced vs expected.
//!
//! Not in the default `cargo test` (ignored). Duration from `IMUPOSE_SOAK_S` (default 120):
//!
//! ```text
//! IMUPOSE_SOAK_S=120  cargo test --release --test soak -- --ignored --nocapture
//! IMUPOSE_SOAK_S=1800 cargo test --release --test soak -- --ignored --nocapture
//! ```

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering::Relaxed};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use imupose_e2e::pty::EmulatorProcess;
use imupose_testkit::daemon::{DaemonProc, demo_files};
use imupose_testkit::imupose_bin;
use imupose_testkit::proc::rss_cpu;
use imupose_testkit::temp_dir;

const SENSORS: [&str; 3] = ["tibia", "thigh", "back"];
/// A sensor gap is explained by a fault whose window, widened by this much before and
/// after (the driver notices a silent sensor, reopens the port, configures it), holds it.
const BEFORE_S: f64 = 1.0;
const AFTER_S: f64 = 8.0;

fn soak_seconds() -> f64 {
    std::env::var("IMUPOSE_SOAK_S")
        .ok()
        .and_then(|v| v.parse().ok())
        .filter(|v: &f64| *v >= 30.0)
        .unwrap_or(120.0)
}

/// An injected fault: which sensors it silences (all for the dongle) and when (seconds
/// since the soak's start instant).
#[derive(Debug, Clone)]
struct Fault {
    what: String,
    sensors: [bool; 3],
    start_s: f64,
    end_s: f64,
}

/// The unplug windows of an emulator started at `t0_s` with `--disconnect-after d
/// --reconnect-after r`, up to `until_s`.
fn unplug_windows(
    what: &str,
    sensors: [bool; 3],
    t0_s: f64,
    d: f64,
    r: f64,
    until_s: f64,
) -> Vec<Fault> {
    let mut v = Vec::new();
    let mut t = t0_s + d;
    while t < until_s {
        v.push(Fault {
            what: what.to_string(),
            sensors,
            start_s: t,
            end_s: t + r,
        });
        t += r + d;
    }
    v
}

/// What a reading client saw.
#[derive(Default)]
struct Seen {
    samples: u64,
    gap_msgs: u64,
    seq_breaks: u64,
    /// The first few seq jumps: (from, to, session time_s).
    breaks: Vec<(u64, u64, f64)>,
    hellos: u64,
    errors: u64,
    /// (received, s since the soak start; session time_s; sensor_fresh) of every frame,
    /// for the recording client only.
    frames: Vec<(f64, f64, [bool; 3])>,
    last_time_s: f64,
    last_status: Option<serde_json::Value>,
    /// (uptime_s, status.memory.heap_live_bytes) of every status message.
    heap: Vec<(f64, u64)>,
}

/// A reader: reads everything until EOF or `stop`; with `reconnect_every`, reconnects.
fn reader(
    addr: SocketAddr,
    start: Instant,
    stop: Arc<AtomicBool>,
    first_line: Option<&'static str>,
    record: bool,
    reconnect_every: Option<Duration>,
) -> JoinHandle<Seen> {
    std::thread::spawn(move || {
        let mut seen = Seen::default();
        'outer: while !stop.load(Relaxed) {
            let Ok(s) = TcpStream::connect(addr) else {
                break;
            };
            s.set_read_timeout(Some(Duration::from_secs(15))).unwrap();
            if let Some(l) = first_line {
                let _ = (&s).write_all(format!("{l}\n").as_bytes());
            }
            let connected = Instant::now();
            let mut rd = BufReader::new(s);
            let mut line = String::new();
            let mut last_seq: Option<u64> = None;
            loop {
                if stop.load(Relaxed) {
                    break 'outer;
                }
                if reconnect_every.is_some_and(|e| connected.elapsed() >= e) {
                    continue 'outer;
                }
                line.clear();
                match rd.read_line(&mut line) {
                    Ok(0) | Err(_) => break 'outer,
                    Ok(_) => {}
                }
                let Ok(m) = serde_json::from_str::<serde_json::Value>(&line) else {
                    panic!("not JSON from the daemon: {line:?}");
                };
                match m["type"].as_str().unwrap_or("") {
                    "sample" => {
                        seen.samples += 1;
                        let seq = m["seq"].as_u64().unwrap();
                        let t = m["time_s"].as_f64().unwrap();
                        if let Some(l) = last_seq {
                            let step = if first_line.is_some() { 4 } else { 1 };
                            // seq counts 5 ms grid steps: across a frame gap (checked
                            // below against the faults) it jumps by the gap's length.
                            let grid = ((t - seen.last_time_s) / 0.005).round() as u64;
                            if seq != l + step && seq != l + grid {
                                seen.seq_breaks += 1;
                                if seen.breaks.len() < 10 {
                                    seen.breaks.push((l, seq, t));
                                }
                            }
                        }
                        last_seq = Some(seq);
                        seen.last_time_s = t;
                        if record {
                            let f = m["sensor_fresh"].as_array().unwrap();
                            let fresh = std::array::from_fn(|i| f[i].as_bool().unwrap());
                            seen.frames.push((start.elapsed().as_secs_f64(), t, fresh));
                        }
                    }
                    "gap" => seen.gap_msgs += 1,
                    "hello" => seen.hellos += 1,
                    "error" => seen.errors += 1,
                    "status" => {
                        if let (Some(t), Some(h)) = (
                            m["uptime_s"].as_f64(),
                            m["memory"]["heap_live_bytes"].as_u64(),
                        ) {
                            seen.heap.push((t, h));
                        }
                        seen.last_status = Some(m);
                    }
                    _ => {}
                }
            }
        }
        seen
    })
}

/// Connects and reads nothing for 30 s (once the kernel buffers are full, the daemon
/// drops it after `client_timeout_s`, 5 s), then reconnects and stalls again. Returns how often it connected.
fn staller(addr: SocketAddr, stop: Arc<AtomicBool>) -> JoinHandle<u64> {
    std::thread::spawn(move || {
        let mut n = 0;
        while !stop.load(Relaxed) {
            let Ok(s) = TcpStream::connect(addr) else {
                break;
            };
            n += 1;
            let t = Instant::now();
            while !stop.load(Relaxed) && t.elapsed() < Duration::from_secs(30) {
                std::thread::sleep(Duration::from_millis(100)); // stalling on purpose
            }
            drop(s);
        }
        n
    })
}

/// Floods request lines (valid and not; 20,000 a second) while reading the answers.
/// Returns (lines sent, bytes read).
fn flooder(addr: SocketAddr, stop: Arc<AtomicBool>) -> JoinHandle<(u64, u64)> {
    std::thread::spawn(move || {
        let (mut sent, mut got) = (0u64, 0u64);
        while !stop.load(Relaxed) {
            let Ok(s) = TcpStream::connect(addr) else {
                break;
            };
            s.set_write_timeout(Some(Duration::from_secs(1))).unwrap();
            let r = s.try_clone().unwrap();
            let stop2 = stop.clone();
            let rd = std::thread::spawn(move || {
                let mut r = r;
                let mut buf = vec![0u8; 64 * 1024];
                let mut n = 0u64;
                while !stop2.load(Relaxed) {
                    match r.read(&mut buf) {
                        Ok(0) | Err(_) => break,
                        Ok(k) => n += k as u64,
                    }
                }
                n
            });
            let lines: [&[u8]; 4] = [
                b"{\"rate_hz\": 50}\n",
                b"not json\n",
                b"{\"rate_hz\": -1}\n",
                b"{\"rate_hz\": 200}\n",
            ];
            let mut w = &s;
            let mut i = 0;
            'conn: while !stop.load(Relaxed) {
                // Bursts of 200 lines every 10 ms: 20,000 requests a second.
                for _ in 0..200 {
                    if w.write_all(lines[i % 4]).is_err() {
                        break 'conn;
                    }
                    i += 1;
                    sent += 1;
                }
                std::thread::sleep(Duration::from_millis(10)); // pacing the flood
            }
            let _ = s.shutdown(std::net::Shutdown::Both);
            got += rd.join().unwrap_or(0);
        }
        (sent, got)
    })
}

/// Sends one line that never ends (1.6 MB/s) while reading; reconnects when dropped.
/// Returns the bytes sent.
fn endless_line(addr: SocketAddr, stop: Arc<AtomicBool>) -> JoinHandle<u64> {
    std::thread::spawn(move || {
        let mut sent = 0u64;
        while !stop.load(Relaxed) {
            let Ok(s) = TcpStream::connect(addr) else {
                break;
            };
            s.set_write_timeout(Some(Duration::from_millis(500)))
                .unwrap();
            let r = s.try_clone().unwrap();
            let stop2 = stop.clone();
            let rd = std::thread::spawn(move || {
                let mut r = r;
                let mut buf = vec![0u8; 64 * 1024];
                while !stop2.load(Relaxed) {
                    match r.read(&mut buf) {
                        Ok(0) | Err(_) => break,
                        Ok(_) => {}
                    }
                }
            });
            let chunk = vec![b'x'; 16 * 1024];
            let mut w = &s;
            while !stop.load(Relaxed) {
                match w.write(&chunk) {
                    Ok(n) => sent += n as u64,
                    Err(e)
                        if e.kind() == std::io::ErrorKind::WouldBlock
                            || e.kind() == std::io::ErrorKind::TimedOut => {}
                    Err(_) => break,
                }
                std::thread::sleep(Duration::from_millis(10)); // 1.6 MB/s
            }
            let _ = s.shutdown(std::net::Shutdown::Both);
            let _ = rd.join();
            // Dropped by the daemon: come back a second later with another endless line.
            let t = Instant::now();
            while !stop.load(Relaxed) && t.elapsed() < Duration::from_secs(1) {
                std::thread::sleep(Duration::from_millis(50));
            }
        }
        sent
    })
}

struct Sample {
    at_s: f64,
    rss_kb: u64,
    cpu_s: f64,
}

/// Runs of ≥ 0.25 s of session time with `sensor` stale: (first, last) frame times, mapped
/// to seconds since the soak's start with `offset` (receive time − session time).
fn intervals_of_stale(
    frames: &[(f64, f64, [bool; 3])],
    sensor: usize,
    offset: f64,
) -> Vec<(f64, f64)> {
    let mut v = Vec::new();
    let mut run: Option<f64> = None;
    let mut last_t = 0.0;
    for f in frames {
        if !f.2[sensor] {
            run.get_or_insert(f.1);
        } else if let Some(t0) = run.take()
            && last_t - t0 >= 0.25
        {
            v.push((t0 + offset, last_t + offset));
        }
        last_t = f.1;
    }
    if let Some(t0) = run
        && last_t - t0 >= 0.25
    {
        v.push((t0 + offset, last_t + offset));
    }
    v
}

fn explained(faults: &[Fault], sensor: Option<usize>, from: f64, to: f64) -> Option<String> {
    faults
        .iter()
        .find(|f| {
            sensor.is_none_or(|s| f.sensors[s])
                && from >= f.start_s - BEFORE_S
                && from <= f.end_s + AFTER_S
                && to <= f.end_s + AFTER_S
        })
        .map(|f| f.what.clone())
}

/// One soak: `dongle` or `wired`.
fn soak(kind: &str) {
    let secs = soak_seconds();
    let tmp = temp_dir(&format!("soak-{kind}"));
    let (rec, session) = demo_files();
    let rec_s = rec.display().to_string();
    let start = Instant::now();
    let now_s = || start.elapsed().as_secs_f64();
    // Fault schedule, scaled to the soak's length.
    let period = (secs / 3.0).clamp(30.0, 300.0);
    let mut faults: Vec<Fault> = Vec::new();
    let mut emus: Vec<EmulatorProcess> = Vec::new();
    let common = [
        "--recording",
        &rec_s,
        "--corrupt-rate",
        "1e-3",
        "--drop-rate",
        "0.05",
    ];
    let ports: String;
    if kind == "dongle" {
        let link = tmp.join("dongle");
        let d = period * 1.3;
        let mut args: Vec<String> = common.iter().map(|s| s.to_string()).collect();
        args.extend(
            [
                "--dongle",
                "--sensors",
                "tibia,thigh,back",
                "--seed",
                "11",
                "--disconnect-after",
                &format!("{d}"),
                "--reconnect-after",
                "2",
            ]
            .map(String::from),
        );
        // Each wireless sensor falls silent once for 3 s (out of range, battery pulled).
        let mut mutes = Vec::new();
        for (i, s) in SENSORS.iter().enumerate() {
            let at = secs * (i as f64 + 1.0) / 4.0 - 7.0;
            args.push("--mute".into());
            args.push(format!("{s}:{at}:3"));
            mutes.push((i, at));
        }
        // The thigh's clock restarts from 0 once while it streams (a firmware timer reset).
        let reset_at = secs * 0.6;
        args.push("--clock-reset".into());
        args.push(format!("thigh:{reset_at}"));
        let a: Vec<&str> = args.iter().map(String::as_str).collect();
        let e = EmulatorProcess::spawn(&link, &a).expect("dongle emulator");
        let t0 = now_s();
        faults.push(Fault {
            what: "thigh clock reset to 0".into(),
            sensors: [false, true, false],
            start_s: t0 + reset_at,
            end_s: t0 + reset_at + 0.5,
        });
        for (i, at) in mutes {
            let mut sensors = [false; 3];
            sensors[i] = true;
            faults.push(Fault {
                what: format!("{} muted", SENSORS[i]),
                sensors,
                start_s: t0 + at,
                end_s: t0 + at + 3.0,
            });
        }
        faults.extend(unplug_windows(
            "dongle unplugged",
            [true; 3],
            t0,
            d,
            2.0,
            secs + 60.0,
        ));
        emus.push(e);
        ports = format!(
            "[sensors]\nstream_interval_us = 10000\n[[dongle]]\nport = {:?}\nsensors = {{ tibia = 0, thigh = 1, back = 2 }}\n",
            link.display().to_string()
        );
    } else {
        let mut p = String::new();
        for (i, s) in SENSORS.iter().enumerate() {
            let link = tmp.join(s);
            let d = period * (1.0 + 0.3 * i as f64);
            let seed = format!("{}", 21 + i);
            let df = format!("{d}");
            let mut a: Vec<&str> = common.to_vec();
            a.extend([
                "--sensors",
                s,
                "--seed",
                &seed,
                "--disconnect-after",
                &df,
                "--reconnect-after",
                "2",
            ]);
            // The back sensor's clock jumps ahead by ~71 min once, between its unplugs.
            let reset_at = secs * 0.45;
            let reset = format!("back:{reset_at}:4294000000");
            if *s == "back" {
                a.extend(["--clock-reset", &reset]);
            }
            let e = EmulatorProcess::spawn(&link, &a).expect("wired emulator");
            let mut sensors = [false; 3];
            sensors[i] = true;
            if *s == "back" {
                let t0 = now_s();
                faults.push(Fault {
                    what: "back clock jumped ahead".into(),
                    sensors,
                    start_s: t0 + reset_at,
                    end_s: t0 + reset_at + 0.5,
                });
            }
            faults.extend(unplug_windows(
                &format!("{s} unplugged (clock restarts at replug)"),
                sensors,
                now_s(),
                d,
                2.0,
                secs + 60.0,
            ));
            emus.push(e);
            p.push_str(&format!(
                "[[sensor]]\nname = \"{s}\"\nport = {:?}\n",
                link.display().to_string()
            ));
        }
        ports = p;
    }
    let rec_dir = tmp.join("recs");
    let cfg = tmp.join("imupose.toml");
    std::fs::write(
        &cfg,
        format!(
            "session = {:?}\n[serve]\ntcp = \"127.0.0.1:0\"\nstatus_interval_s = 1.0\nclient_timeout_s = 5.0\nsend_buffer_bytes = 65536\n[record]\nenabled = true\ndir = {:?}\nflush_interval_s = 0.25\n{ports}",
            session.display().to_string(),
            rec_dir.display().to_string()
        ),
    )
    .unwrap();
    // Diagnosis: IMUPOSE_SOAK_HEAPTRACK=DIR runs the daemon with heaptrack's preload,
    // writing its raw trace to DIR/heaptrack-KIND.raw (docs/soak.md, "Memory").
    let trace = std::env::var("IMUPOSE_SOAK_HEAPTRACK")
        .ok()
        .map(|d| format!("{d}/heaptrack-{kind}.raw"));
    let env: Vec<(&str, &str)> = match &trace {
        Some(t) => vec![
            ("LD_PRELOAD", "/usr/lib/heaptrack/libheaptrack_preload.so"),
            ("DUMP_HEAPTRACK_OUTPUT", t.as_str()),
        ],
        None => vec![],
    };
    let mut daemon = DaemonProc::spawn(&cfg, &env);
    let pid = daemon.child.id();
    let addr = daemon.addr;
    let daemon_start_s = now_s();
    let stop = Arc::new(AtomicBool::new(false));
    let mut readers = vec![reader(addr, start, stop.clone(), None, true, None)];
    for k in 1..7 {
        let first = (k <= 2).then_some("{\"rate_hz\": 50}");
        let again = (k == 3).then_some(Duration::from_secs(15));
        readers.push(reader(addr, start, stop.clone(), first, false, again));
    }
    let stall = staller(addr, stop.clone());
    let flood = flooder(addr, stop.clone());
    let endless = endless_line(addr, stop.clone());

    // Monitor RSS and CPU.
    let every = if secs > 300.0 { 30.0 } else { 5.0 };
    let mut samples: Vec<Sample> = Vec::new();
    let mut next = daemon_start_s;
    let mut last_tick = now_s();
    let mut host_stalls: Vec<Fault> = Vec::new();
    while now_s() < daemon_start_s + secs {
        // A 100 ms tick that comes more than 250 ms late: this machine did not schedule us
        // (other load); such a stall is reported, and explains a gap only if it is there.
        let t = now_s();
        if t - last_tick > 0.35 {
            host_stalls.push(Fault {
                what: format!(
                    "host stall: the soak's monitor thread slept {:.0} ms for 100",
                    1000.0 * (t - last_tick)
                ),
                sensors: [true; 3],
                start_s: last_tick,
                end_s: t,
            });
        }
        last_tick = t;
        if now_s() >= next {
            let (rss_kb, cpu_s) = rss_cpu(pid).expect("daemon alive");
            samples.push(Sample {
                at_s: now_s() - daemon_start_s,
                rss_kb,
                cpu_s,
            });
            next += every;
        }
        assert!(
            daemon.child.try_wait().unwrap().is_none(),
            "the daemon died: {:?}",
            daemon.drain_log()
        );
        std::thread::sleep(Duration::from_millis(100)); // the monitor's sampling tick
    }
    let (rss_kb, cpu_s) = rss_cpu(pid).expect("daemon alive");
    samples.push(Sample {
        at_s: now_s() - daemon_start_s,
        rss_kb,
        cpu_s,
    });
    let killed_at_s = now_s();
    let n_host_stalls = host_stalls.len();
    // A host stall explains a gap that starts while it lasts (no allowance for recovery
    // beyond the sensors' stale threshold).
    faults.extend(host_stalls.into_iter().map(|mut f| {
        f.end_s -= AFTER_S - 0.5;
        f
    }));
    daemon.child.kill().unwrap(); // SIGKILL
    daemon.child.wait().unwrap();
    stop.store(true, Relaxed);
    let seen: Vec<Seen> = readers.into_iter().map(|r| r.join().unwrap()).collect();
    let stalls = stall.join().unwrap();
    let (flood_sent, flood_read) = flood.join().unwrap();
    let endless_sent = endless.join().unwrap();
    let log = daemon.drain_log();
    drop(emus);

    // ---- report
    let mut report = String::new();
    let mut say = |s: String| {
        println!("[soak {kind}] {s}");
        report.push_str(&s);
        report.push('\n');
    };
    say(format!(
        "duration {secs:.0} s, faults: {} scheduled, {n_host_stalls} host stalls seen",
        faults.len() - n_host_stalls
    ));
    for f in &faults {
        if f.start_s < killed_at_s && !f.what.starts_with("host stall") {
            say(format!(
                "  fault {:>7.1}..{:>7.1} s  {}",
                f.start_s - daemon_start_s,
                f.end_s - daemon_start_s,
                f.what
            ));
        }
    }
    // The daemon's own heap gauge (status.memory), at the newest status before each sample.
    let heap_at = |t: f64| {
        seen[0]
            .heap
            .iter()
            .take_while(|h| h.0 <= t)
            .last()
            .map(|h| h.1 / 1024)
    };
    say("  t_s     rss_kB   heap_kB   cpu_%".into());
    for w in samples.windows(2) {
        let cpu = 100.0 * (w[1].cpu_s - w[0].cpu_s) / (w[1].at_s - w[0].at_s);
        let heap = heap_at(w[1].at_s).map_or("-".to_string(), |h| h.to_string());
        say(format!(
            "  {:>6.0} {:>9} {:>9} {:>7.1}",
            w[1].at_s, w[1].rss_kb, heap, cpu
        ));
    }
    let base = samples
        .iter()
        .find(|s| s.at_s >= 60.0)
        .map_or(samples[0].rss_kb, |s| s.rss_kb);
    let max_after = samples
        .iter()
        .filter(|s| s.at_s >= 60.0)
        .map(|s| s.rss_kb)
        .max()
        .unwrap_or(base);
    let heap_base = heap_at(60.0).unwrap_or(0);
    let heap_max_after = seen[0]
        .heap
        .iter()
        .filter(|h| h.0 >= 60.0)
        .map(|h| h.1 / 1024)
        .max()
        .unwrap_or(heap_base);
    let heap_last = seen[0].heap.last().map_or(0, |h| h.1 / 1024);
    say(format!(
        "heap (status.memory) at 60 s {heap_base} kB, max after {heap_max_after} kB, last {heap_last} kB"
    ));
    let total_cpu = samples.last().unwrap().cpu_s - samples[0].cpu_s;
    let span = samples.last().unwrap().at_s - samples[0].at_s;
    say(format!(
        "RSS at 60 s {base} kB, max after {max_after} kB (growth {} kB); mean CPU {:.1} %",
        max_after as i64 - base as i64,
        100.0 * total_cpu / span
    ));
    let status = seen[0].last_status.clone().unwrap_or_default();
    let produced = status["frames"]["produced"].as_u64().unwrap_or(0);
    let expected = (seen[0].last_time_s * 200.0).round() as u64;
    say(format!(
        "frames produced {produced} (last status), expected {expected} for {:.1} s of session time: {:.2} %",
        seen[0].last_time_s,
        100.0 * produced as f64 / expected.max(1) as f64
    ));
    say(format!(
        "status: clients_dropped_slow {}, clients_missed {}, frames dropped {}, recording {}",
        status["clients_dropped_slow"],
        status["clients_missed"],
        status["frames"]["dropped"],
        status["recording"]
    ));
    for s in SENSORS {
        let c = &status["sensors"][s];
        say(format!(
            "  {s}: samples_in {} fresh {} stale {} dropped {} refused {} reconnects {}",
            c["samples_in"],
            c["fresh_frames"],
            c["stale_frames"],
            c["dropped"],
            c["refused"],
            c["reconnects"]
        ));
    }
    for (k, s) in seen.iter().enumerate() {
        say(format!(
            "  reader {k}: {} samples, {} hello, {} gap msgs, {} seq breaks {:?}, {} errors",
            s.samples, s.hellos, s.gap_msgs, s.seq_breaks, s.breaks, s.errors
        ));
    }
    say(format!(
        "  staller connected {stalls} times; flooder sent {flood_sent} lines, read {flood_read} bytes; endless line sent {endless_sent} bytes"
    ));
    let warnings: Vec<&String> = log.iter().filter(|l| l.contains("warning")).collect();
    say(format!(
        "daemon log: {} lines, {} warnings",
        log.len(),
        warnings.len()
    ));

    // ---- gaps: frames and stale runs, each inside a fault window
    let frames = &seen[0].frames;
    // Session time → soak time: the smallest receive delay (frames arrive within ms).
    let offset = frames
        .iter()
        .map(|f| f.0 - f.1)
        .fold(f64::INFINITY, f64::min);
    let mut unexplained = Vec::new();
    // Stale runs no fault or monitored stall explains: (sensor, session-time start, end),
    // judged against the recording below.
    let mut stale_unexplained: Vec<(usize, f64, f64)> = Vec::new();
    let mut frame_gaps = 0;
    for w in frames.windows(2) {
        if w[1].1 - w[0].1 > 0.0075 {
            frame_gaps += 1;
            match explained(&faults, None, w[0].1 + offset, w[1].1 + offset) {
                Some(why) => say(format!(
                    "  frame gap {:.3}..{:.3} s session time ({:.1} s): {why}",
                    w[0].1,
                    w[1].1,
                    w[1].1 - w[0].1
                )),
                None => unexplained.push(format!("frame gap {:.3}..{:.3}", w[0].1, w[1].1)),
            }
        }
    }
    for (i, s) in SENSORS.iter().enumerate() {
        for (a, b) in intervals_of_stale(frames, i, offset) {
            match explained(&faults, Some(i), a, b) {
                Some(why) => say(format!(
                    "  {s} stale {:.1}..{:.1} s ({:.1} s): {why}",
                    a - daemon_start_s,
                    b - daemon_start_s,
                    b - a
                )),
                None => stale_unexplained.push((i, a - offset, b - offset)),
            }
        }
    }

    // ---- the recording after kill -9
    let files: Vec<PathBuf> = std::fs::read_dir(&rec_dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        // the recordings (beside them: the archive's index, docs/archive.md)
        .filter(|p| p.extension().is_some_and(|x| x == "csv"))
        .collect();
    assert_eq!(files.len(), 1, "one recording: {files:?}");
    let recording =
        imupose_formats::recording::Recording::read_csv(&files[0]).expect("recording parses");
    // A stale run whose samples are all in the recording lost nothing: the sensor's
    // frames reached the estimator more than its 100 ms wait late (a host stall of the
    // pty's or the daemon's delivery that the soak's own monitor thread did not share),
    // and the stream marked the sensor stale meanwhile, as it must. Anything else is a gap
    // without a cause.
    let mut late_delivery = 0;
    for (i, a, b) in stale_unexplained {
        let times: Vec<f64> = recording
            .samples
            .iter()
            .filter(|r| r.sensor.index() == i && r.time_s >= a - 0.1 && r.time_s <= b + 0.1)
            .map(|r| r.time_s)
            .collect();
        let covered = recorded_throughout(&times, a, b);
        let label = format!(
            "{} stale {:.1}..{:.1} s",
            SENSORS[i],
            a + offset - daemon_start_s,
            b + offset - daemon_start_s
        );
        if covered {
            late_delivery += 1;
            say(format!(
                "  {label} ({:.1} s): delivered late: its {} samples are all in the recording",
                b - a,
                times.len()
            ));
        } else {
            unexplained.push(label);
        }
    }
    say(format!(
        "{frame_gaps} frame gaps; {late_delivery} stale runs from late delivery; unexplained gaps: {unexplained:?}"
    ));
    if !unexplained.is_empty() {
        for l in &log {
            say(format!("  daemon: {l}"));
        }
    }
    let newest = recording
        .samples
        .iter()
        .map(|s| s.time_s)
        .fold(f64::NEG_INFINITY, f64::max);
    let lost_s = seen[0].last_time_s - newest;
    say(format!(
        "recording: {} samples, newest {newest:.3} s, last streamed frame {:.3} s: {:.3} s missing after kill -9",
        recording.samples.len(),
        seen[0].last_time_s,
        lost_s.max(0.0)
    ));
    let replayed = replay(&files[0], &session, tmp.path());
    say(format!("replay of the recording: {replayed} frames"));
    if let Ok(dir) = std::env::var("IMUPOSE_SOAK_REPORT_DIR") {
        let _ = std::fs::create_dir_all(&dir);
        let _ = std::fs::write(Path::new(&dir).join(format!("soak-{kind}.txt")), &report);
    }

    // ---- verdicts
    assert!(
        max_after <= base + 1024,
        "RSS grew by {} kB after the first minute",
        max_after - base
    );
    assert!(
        unexplained.is_empty(),
        "gaps without a fault: {unexplained:?}"
    );
    for (k, s) in seen.iter().enumerate() {
        assert_eq!(s.gap_msgs, 0, "reader {k} lagged");
        assert_eq!(s.seq_breaks, 0, "reader {k} saw seq jump");
        assert!(s.samples > 0, "reader {k} got samples");
    }
    assert!(seen[3].hellos >= 2, "the reconnecting reader reconnected");
    assert!(
        lost_s <= 0.5,
        "{lost_s:.3} s missing from the recording after kill -9"
    );
    assert!(!recording.truncated_tail, "whole lines after kill -9");
    // The three misbehaving clients did not stop the daemon's work: frames were produced
    // for nearly all of the session time outside the faults.
    assert!(
        produced as f64 > 0.8 * expected as f64,
        "{produced} of {expected}"
    );
    assert!(
        status["clients_dropped_slow"].as_u64().unwrap_or(0) >= 1,
        "the stalled client was dropped"
    );
    assert!(
        replayed as f64 > 0.8 * recording.samples.len() as f64 / 3.0 * 0.5,
        "{replayed}"
    );
}

/// `imupose replay` of a recording: the number of frames written.
fn replay(recording: &Path, session: &Path, dir: &Path) -> usize {
    let out = dir.join("replayed.csv");
    let st = Command::new(imupose_bin())
        .arg("replay")
        .arg(recording)
        .arg("--session")
        .arg(session)
        .arg("--online-knee")
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "replay of the soak recording: {}",
        String::from_utf8_lossy(&st.stderr)
    );
    imupose_formats::recording::read_angles(&out).unwrap().len()
}

#[test]
#[ignore = "soak: IMUPOSE_SOAK_S=120 cargo test --release --test soak -- --ignored --nocapture"]
fn soak_dongle() {
    soak("dongle");
}

#[test]
#[ignore = "soak: IMUPOSE_SOAK_S=120 cargo test --release --test soak -- --ignored --nocapture"]
fn soak_wired() {
    soak("wired");
}

/// The late-delivery rule: a stale run from `a` to `b` (session s) lost nothing when the
/// sensor's recorded sample times (sorted, s) reach from at or before `a` to at or after
/// `b` with no hole longer than 60 ms (5 samples at ~90 Hz).
fn recorded_throughout(times: &[f64], a: f64, b: f64) -> bool {
    times.first().is_some_and(|&t| t <= a)
        && times.last().is_some_and(|&t| t >= b)
        && times.windows(2).all(|w| w[1] - w[0] <= 0.06)
}

#[test]
fn a_stale_run_counts_as_late_delivery_only_when_the_recording_covers_it() {
    let every = |from: f64, to: f64, dt: f64| -> Vec<f64> {
        let n = ((to - from) / dt).round() as usize;
        (0..=n).map(|i| from + i as f64 * dt).collect()
    };
    // 90 Hz from 9.9 to 12.1 s covers a stale run 10.0–12.0 s.
    assert!(recorded_throughout(
        &every(9.9, 12.1, 1.0 / 90.0),
        10.0,
        12.0
    ));
    // A hole of 0.2 s inside it: frames were lost, not late.
    let mut holed = every(9.9, 10.8, 1.0 / 90.0);
    holed.extend(every(11.0, 12.1, 1.0 / 90.0));
    assert!(!recorded_throughout(&holed, 10.0, 12.0));
    // Samples that start after the run began, or end before it ended.
    assert!(!recorded_throughout(
        &every(10.2, 12.1, 1.0 / 90.0),
        10.0,
        12.0
    ));
    assert!(!recorded_throughout(
        &every(9.9, 11.8, 1.0 / 90.0),
        10.0,
        12.0
    ));
    // Nothing recorded.
    assert!(!recorded_throughout(&[], 10.0, 12.0));
}
