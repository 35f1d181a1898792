//! Measures (prints, does not assert) the daemon's CPU share of one core and its RSS
//! while it streams the demo replay live at 200 Hz to 10 clients; and the latency from
//! the newest input to the fan-out (the `status` message's `latency_ms.p99`, over the last
//! 1024 frames) with three emulated wired sensors, at normal and at raised priority, with
//! the machine quiet and with two CPU-bound processes beside the daemon.
//!
//! `cargo test --release -p imupose-e2e --test stream_measure -- --nocapture --include-ignored --test-threads 1`
//! (`IMUPOSE_MEASURE_S` sets the measuring window, default 10 s).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use imupose_e2e::pty::EmulatorProcess;
use imupose_testkit::daemon::{Client, DaemonProc, demo_files, write_replay_config};
use imupose_testkit::imupose_bin;
use imupose_testkit::temp_dir;

fn cpu_ticks(pid: u32) -> u64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap();
    // Fields after the parenthesised command: state is field 3; utime 14, stime 15.
    let rest = &stat[stat.rfind(')').unwrap() + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    f[11].parse::<u64>().unwrap() + f[12].parse::<u64>().unwrap()
}

fn rss_kib(pid: u32) -> u64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    let line = status.lines().find(|l| l.starts_with("VmRSS:")).unwrap();
    line.split_whitespace().nth(1).unwrap().parse().unwrap()
}

#[test]
fn cpu_and_rss_with_ten_clients_at_200_hz() {
    let secs: f64 = std::env::var("IMUPOSE_MEASURE_S")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(10.0);
    let d = temp_dir("measure");
    let cfg = write_replay_config(&d, true, true, "[serve]\ntcp = \"127.0.0.1:0\"\n");
    let mut daemon = DaemonProc::spawn(&cfg, &[]);
    let pid = daemon.child.id();
    let stop = Arc::new(AtomicBool::new(false));
    let received = Arc::new(AtomicU64::new(0));
    let addr = daemon.addr;
    let clients: Vec<_> = (0..10)
        .map(|_| {
            let (stop, received) = (stop.clone(), received.clone());
            std::thread::spawn(move || {
                let mut c = Client::connect(addr, None);
                while !stop.load(Ordering::Relaxed) {
                    if c.msg()["type"] == "sample" {
                        received.fetch_add(1, Ordering::Relaxed);
                    }
                }
            })
        })
        .collect();
    // Warm-up: until the clients receive.
    let t_wait = Instant::now();
    while received.load(Ordering::Relaxed) < 2000 {
        assert!(t_wait.elapsed() < Duration::from_secs(20), "no stream");
        std::thread::sleep(Duration::from_millis(20));
    }
    let (t0, c0, r0) = (
        Instant::now(),
        cpu_ticks(pid),
        received.load(Ordering::Relaxed),
    );
    std::thread::sleep(Duration::from_secs_f64(secs));
    let (el, c1, r1) = (
        t0.elapsed().as_secs_f64(),
        cpu_ticks(pid),
        received.load(Ordering::Relaxed),
    );
    let rss = rss_kib(pid);
    stop.store(true, Ordering::Relaxed);
    for c in clients {
        c.join().unwrap();
    }
    let share = (c1 - c0) as f64 / 100.0 / el; // CLK_TCK = 100 on Linux
    eprintln!(
        "MEASURE daemon ({}): CPU {:.1} % of one core over {el:.1} s, RSS {} KiB, {:.0} samples/s received by 10 clients ({:.0} per client)",
        if cfg!(debug_assertions) {
            "test-profile binary"
        } else {
            "release binary"
        },
        share * 100.0,
        rss,
        (r1 - r0) as f64 / el,
        (r1 - r0) as f64 / el / 10.0
    );
    // A measurement is only meaningful if the stream flowed.
    assert!(
        (r1 - r0) as f64 / el > 10.0 * 150.0,
        "clients received the 200 Hz stream"
    );
    daemon.signal("TERM");
    assert_eq!(daemon.wait_exit(Duration::from_secs(5)).0, Some(0));
}

/// A CPU-bound process (a shell busy loop), killed on drop.
struct Burner(std::process::Child);

impl Burner {
    fn start() -> Burner {
        Burner(
            std::process::Command::new("sh")
                .args(["-c", "while :; do :; done"])
                .spawn()
                .expect("spawn a busy loop"),
        )
    }
}

impl Drop for Burner {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// p50 and p99 (ms) of newest input -> fan-out, from the `status` messages over `secs`
/// after the window filled, for one daemon setting.
fn latency_run(priority: u8, loaded: bool, secs: f64) -> (f64, f64, f64) {
    let d = temp_dir(&format!("latency-{priority}-{loaded}"));
    let (rec, session) = demo_files();
    let mut emus = Vec::new();
    let mut sources = String::new();
    for name in ["tibia", "thigh", "back"] {
        let link = d.join(name);
        emus.push(
            EmulatorProcess::spawn(
                &link,
                &[
                    "--sensors",
                    name,
                    "--recording",
                    rec.to_str().unwrap(),
                    "--timestamps",
                    "sample",
                    "--realtime",
                    "30",
                ],
            )
            .unwrap(),
        );
        sources.push_str(&format!(
            "[[sensor]]\nname = \"{name}\"\nport = {:?}\n",
            link.display().to_string()
        ));
    }
    let cfg = d.join("imupose.toml");
    std::fs::write(
        &cfg,
        format!(
            "session = {:?}\n[serve]\ntcp = \"127.0.0.1:0\"\n[record]\nenabled = false\n[realtime]\npriority = {priority}\n{sources}",
            session.display().to_string()
        ),
    )
    .unwrap();
    let _burners: Vec<Burner> = if loaded {
        (0..2).map(|_| Burner::start()).collect()
    } else {
        Vec::new()
    };
    let mut daemon = DaemonProc::spawn(&cfg, &[]);
    let mut c = Client::connect(daemon.addr, None);
    // Until the 1024-frame window is full of streaming (≈ 5 s), then the worst p99 of the
    // status messages over `secs`.
    let t0 = Instant::now();
    let (mut p50s, mut p99s) = (Vec::new(), Vec::new());
    while t0.elapsed().as_secs_f64() < 6.0 + secs {
        let m = c.msg();
        if m["type"] == "status" && t0.elapsed().as_secs_f64() > 6.0 {
            p50s.push(m["latency_ms"]["p50"].as_f64().unwrap());
            p99s.push(m["latency_ms"]["p99"].as_f64().unwrap());
        }
    }
    daemon.signal("TERM");
    let _ = daemon.wait_exit(Duration::from_secs(5));
    drop(emus);
    let med = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let worst = p99s.iter().copied().fold(0.0, f64::max);
    (med(&mut p50s), med(&mut p99s), worst)
}

fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .unwrap_or_default()
        .trim()
        .to_string()
}

/// Prints p99 of newest input -> fan-out: normal vs raised priority, quiet vs two
/// CPU-bound processes (issue 8 saw 4.8 ms loaded on 2 cores). A measurement of about a
/// minute, not a check: run it with `--ignored`.
#[test]
#[ignore = "measurement (about 1 min): cargo test --release -p imupose-e2e --test stream_measure -- --ignored --nocapture"]
fn latency_p99_quiet_and_under_load() {
    let secs: f64 = std::env::var("IMUPOSE_MEASURE_S")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(10.0);
    let _ = imupose_bin();
    eprintln!(
        "MEASURE latency (newest input -> fan-out), {} cores, load average before: {}",
        std::thread::available_parallelism().map_or(0, |n| n.get()),
        load_average()
    );
    for (priority, loaded) in [(0u8, false), (0, true), (10, false), (10, true)] {
        let (p50, p99, worst) = latency_run(priority, loaded, secs);
        eprintln!(
            "MEASURE priority {priority:>2} ({}), {}: p50 {p50:.3} ms, p99 {p99:.3} ms (median of the status messages), worst p99 {worst:.3} ms; load average {}",
            if priority == 0 {
                "normal scheduling"
            } else {
                "SCHED_FIFO"
            },
            if loaded {
                "2 CPU-bound processes"
            } else {
                "no added load"
            },
            load_average()
        );
        assert!(p99 > 0.0, "latency measured");
    }
}
