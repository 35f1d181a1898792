//! `imupose run` end to end over the bundled demo recording: stream contents, decimation,
//! SIGTERM with a recording in progress, sd_notify and the watchdog, the end of a
//! non-looping replay, `imupose watch --plain` including its reconnection, SIGINT/SIGTERM
//! of `imupose replay --serve`, and recording-directory faults (missing, read-only, full,
//! deleted while running).

use std::io::{BufRead, BufReader};
use std::os::unix::net::UnixDatagram;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use imupose_testkit::daemon::{Client, DaemonProc, write_replay_config};
use imupose_testkit::imupose_bin;
use imupose_testkit::proc::{ServeProc, Tmpfs, next_matching, wait_until};
use imupose_testkit::temp_dir;

#[test]
fn hello_then_samples_with_consecutive_seq() {
    let d = temp_dir("run-hello");
    let cfg = write_replay_config(&d, true, true, "[serve]\ntcp = \"127.0.0.1:0\"\n");
    let daemon = DaemonProc::spawn(&cfg, &[]);
    let mut c = Client::connect(daemon.addr, None);
    let hello = c.msg();
    assert_eq!(hello["type"], "hello", "{hello}");
    assert_eq!(hello["schema"], 1);
    assert_eq!(hello["rate_hz"], 200.0);
    assert_eq!(hello["leg"], "right");
    assert_eq!(hello["units"]["angles"], "deg");
    assert_eq!(hello["angles"][3], "knee_flexion");
    let mut last: Option<(u64, f64)> = None;
    for _ in 0..300 {
        let s = c.next_sample();
        let seq = s["seq"].as_u64().unwrap();
        let t = s["time_s"].as_f64().unwrap();
        assert_eq!(s["angles"].as_array().unwrap().len(), 7);
        assert_eq!(s["velocities"].as_array().unwrap().len(), 7);
        assert_eq!(s["sensor_fresh"].as_array().unwrap().len(), 3);
        if let Some((ls, lt)) = last {
            assert_eq!(seq, ls + 1, "consecutive seq");
            assert!((t - lt - 0.005).abs() < 1e-5, "200 Hz grid: {lt} -> {t}");
        }
        last = Some((seq, t));
    }
}

#[test]
fn rate_request_decimates() {
    let d = temp_dir("run-rate");
    let cfg = write_replay_config(&d, true, true, "[serve]\ntcp = \"127.0.0.1:0\"\n");
    let daemon = DaemonProc::spawn(&cfg, &[]);
    let mut c = Client::connect(daemon.addr, Some("{\"rate_hz\": 50}"));
    let hello = c.msg();
    assert_eq!(hello["rate_hz"], 50.0, "{hello}");
    assert_eq!(hello["decimation"], 4);
    let mut last = None;
    for _ in 0..40 {
        let seq = c.next_sample()["seq"].as_u64().unwrap();
        assert_eq!(seq % 4, 0);
        if let Some(l) = last {
            assert_eq!(seq, l + 4);
        }
        last = Some(seq);
    }
}

#[test]
fn sigterm_while_streaming_exits_0_quickly_with_a_parseable_recording() {
    let d = temp_dir("run-sigterm");
    let rec_dir = d.join("recs");
    let extra = format!(
        "[serve]\ntcp = \"127.0.0.1:0\"\n[record]\nenabled = true\ndir = {:?}\n",
        rec_dir.display().to_string()
    );
    let cfg = write_replay_config(&d, true, true, &extra);
    let mut daemon = DaemonProc::spawn(&cfg, &[]);
    let mut c = Client::connect(daemon.addr, None);
    assert_eq!(c.msg()["type"], "hello");
    for _ in 0..200 {
        c.next_sample();
    }
    daemon.signal("TERM");
    let (code, took) = daemon.wait_exit(Duration::from_secs(5));
    assert_eq!(code, Some(0), "exit status; log: {:?}", daemon.drain_log());
    eprintln!("SIGTERM -> exit took {took:?}");
    assert!(
        took < Duration::from_secs(1),
        "exit within 1 s, took {took:?}"
    );
    // The client was told.
    let mut saw_bye = false;
    while let Some(m) = c.try_msg() {
        saw_bye |= m["type"] == "bye";
    }
    assert!(saw_bye, "clients get a bye line");
    // One recording, parseable by the replay reader, holding the session file.
    let files: Vec<_> = std::fs::read_dir(&rec_dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        // the recordings (beside them: the archive's index, docs/archive.md)
        .filter(|p| p.extension().is_some_and(|x| x == "csv"))
        .collect();
    assert_eq!(files.len(), 1, "{files:?}");
    let name = files[0].file_name().unwrap().to_string_lossy().to_string();
    assert!(
        name.ends_with("Z.csv") && name.starts_with("20"),
        "named by UTC start: {name}"
    );
    let rec = imupose_formats::recording::Recording::read_csv(&files[0]).expect("recording parses");
    assert!(rec.samples.len() > 200, "{} samples", rec.samples.len());
    assert!(!rec.truncated_tail, "a clean shutdown leaves whole lines");
    let text = std::fs::read_to_string(&files[0]).unwrap();
    let session = imupose_formats::recording::embedded_session(&text).expect("embedded session");
    assert!(session.contains("height = 1.72"), "{session}");
}

#[test]
fn sd_notify_ready_watchdog_status_stopping() {
    let d = temp_dir("run-notify");
    let sock_path = d.join("notify.sock");
    let sock = UnixDatagram::bind(&sock_path).unwrap();
    sock.set_read_timeout(Some(Duration::from_secs(10)))
        .unwrap();
    let cfg = write_replay_config(
        &d,
        true,
        true,
        "[serve]\ntcp = \"127.0.0.1:0\"\nstatus_interval_s = 0.2\n",
    );
    let sp = sock_path.display().to_string();
    let mut daemon =
        DaemonProc::spawn(&cfg, &[("NOTIFY_SOCKET", &sp), ("WATCHDOG_USEC", "400000")]);
    let mut buf = [0u8; 4096];
    let mut recv = || -> String {
        let n = sock.recv(&mut buf).expect("a notification");
        String::from_utf8_lossy(&buf[..n]).into_owned()
    };
    let first = recv();
    assert!(
        first.contains("READY=1"),
        "first message is READY: {first:?}"
    );
    assert!(first.contains("STATUS="), "{first:?}");
    // READY means the listener is bound.
    std::net::TcpStream::connect(daemon.addr).expect("listening once READY");
    let (mut watchdog, mut status) = (0, 0);
    let t = Instant::now();
    while (watchdog < 3 || status < 2) && t.elapsed() < Duration::from_secs(10) {
        let m = recv();
        watchdog += usize::from(m.contains("WATCHDOG=1"));
        if m.contains("STATUS=") && m.contains("sensors streaming") {
            status += 1;
        }
    }
    assert!(watchdog >= 3, "watchdog pings while frames flow");
    assert!(status >= 2, "STATUS lines");
    daemon.signal("TERM");
    let mut stopping = false;
    let t = Instant::now();
    while !stopping && t.elapsed() < Duration::from_secs(5) {
        stopping = recv().contains("STOPPING=1");
    }
    assert!(stopping, "STOPPING=1 on SIGTERM");
    assert_eq!(daemon.wait_exit(Duration::from_secs(5)).0, Some(0));
}

#[test]
fn non_looping_fast_replay_ends_and_exits_0() {
    let d = temp_dir("run-end");
    // As fast as possible, no loop: the daemon serves the whole recording and exits.
    let cfg = write_replay_config(&d, false, false, "[serve]\ntcp = \"127.0.0.1:0\"\n");
    let mut daemon = DaemonProc::spawn(&cfg, &[]);
    let (code, _) = daemon.wait_exit(Duration::from_secs(60));
    assert_eq!(code, Some(0), "{:?}", daemon.drain_log());
    let log = imupose_testkit::proc::rest_of(&daemon.log).join("\n");
    assert!(log.contains("end of source"), "{log}");
}

#[test]
fn hardware_source_with_missing_port_stays_up_and_reports_absent_sensors() {
    // A dongle that is not plugged in: the daemon starts, serves, and says so in status
    // (the driver keeps retrying), instead of exiting.
    let d = temp_dir("run-hw-absent");
    let (_, session) = imupose_testkit::daemon::demo_files();
    let p = d.join("hw.toml");
    std::fs::write(
        &p,
        format!(
            "session = {:?}\n[serve]\ntcp = \"127.0.0.1:0\"\nstatus_interval_s = 0.2\n[record]\nenabled = false\n[[dongle]]\nport = \"{}\"\nsensors = {{ tibia = 0, thigh = 1, back = 2 }}\n",
            session.display().to_string(),
            d.join("no-such-tty").display()
        ),
    )
    .unwrap();
    let mut daemon = DaemonProc::spawn(&p, &[]);
    let mut c = Client::connect(daemon.addr, None);
    assert_eq!(c.msg()["type"], "hello");
    let mut saw_warning = false;
    let status = loop {
        let m = c.msg();
        saw_warning |=
            m["type"] == "warning" && m["message"].as_str().unwrap().contains("cannot connect");
        if m["type"] == "status" && saw_warning {
            break m;
        }
    };
    assert_eq!(status["sensors"]["tibia"]["state"], "absent", "{status}");
    // The binary installs the heap gauge: status.memory holds live numbers.
    let mem = &status["memory"];
    let live = mem["heap_live_bytes"]
        .as_u64()
        .expect("heap gauge installed");
    let peak = mem["heap_peak_bytes"].as_u64().unwrap();
    assert!(live > 10_000 && live <= peak, "{mem}");
    assert!(mem["allocations"].as_u64().unwrap() > 100, "{mem}");
    assert!(mem["rss_kb"].as_u64().unwrap() * 1024 > live, "{mem}");
    daemon.signal("TERM");
    assert_eq!(daemon.wait_exit(Duration::from_secs(5)).0, Some(0));
}

#[test]
fn watch_plain_reads_the_daemon_and_reconnects() {
    let d = temp_dir("run-watch");
    // The daemon binds an ephemeral port itself; the restarted daemon takes the same one
    // (the first has exited), so that `watch` can find it again.
    let cfg = write_replay_config(&d, true, true, "[serve]\ntcp = \"127.0.0.1:0\"\n");
    let mut daemon = DaemonProc::spawn(&cfg, &[]);
    let port = daemon.addr.port();
    let mut watch = Command::new(imupose_bin())
        .args([
            "watch",
            &format!("127.0.0.1:{port}"),
            "--plain",
            "--rate",
            "20",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    let stdout = watch.stdout.take().unwrap();
    std::thread::spawn(move || {
        for l in BufReader::new(stdout).lines().map_while(Result::ok) {
            if tx.send(l).is_err() {
                break;
            }
        }
    });
    let sample_line = |timeout: Duration| -> String {
        let t = Instant::now();
        loop {
            let l = rx
                .recv_timeout(timeout.saturating_sub(t.elapsed()))
                .expect("a watch line");
            if l.starts_with("seq=") {
                return l;
            }
        }
    };
    let seq_of = |l: &str| -> u64 {
        l["seq=".len()..]
            .split(' ')
            .next()
            .unwrap()
            .parse()
            .unwrap()
    };
    let mut last = 0;
    for _ in 0..10 {
        let l = sample_line(Duration::from_secs(10));
        assert!(l.contains(" knee_flexion="), "{l}");
        assert!(l.contains(" stale="), "{l}");
        last = seq_of(&l);
        assert_eq!(last % 10, 0, "20 Hz = every 10th step: {l}");
    }
    assert!(last >= 90);
    // Restart the daemon on the same port: watch reconnects and the stream starts over.
    daemon.signal("TERM");
    assert_eq!(daemon.wait_exit(Duration::from_secs(5)).0, Some(0));
    drop(daemon);
    let cfg = write_replay_config(
        &d,
        true,
        true,
        &format!("[serve]\ntcp = \"127.0.0.1:{port}\"\n"),
    );
    let daemon2 = DaemonProc::spawn(&cfg, &[]);
    // Watch says it connected again, and samples follow.
    let t = Instant::now();
    loop {
        let l = rx
            .recv_timeout(Duration::from_secs(15))
            .expect("watch goes on");
        if l.starts_with("# connected to") {
            break;
        }
        assert!(
            t.elapsed() < Duration::from_secs(15),
            "watch reconnected to the restarted daemon"
        );
    }
    let l = sample_line(Duration::from_secs(10));
    assert!(l.contains(" knee_flexion="), "{l}");
    // Ctrl-C: clean exit.
    Command::new("kill")
        .arg("-INT")
        .arg(watch.id().to_string())
        .status()
        .unwrap();
    let t = Instant::now();
    let code = loop {
        if let Some(st) = watch.try_wait().unwrap() {
            break st.code();
        }
        assert!(
            t.elapsed() < Duration::from_secs(5),
            "watch exits on SIGINT"
        );
        std::thread::sleep(Duration::from_millis(10)); // polling its exit
    };
    assert_eq!(code, Some(0));
    drop(daemon2);
}

#[test]
fn kill_9_leaves_a_parseable_recording_missing_at_most_half_a_second() {
    let d = temp_dir("run-kill9");
    let rec_dir = d.join("recs");
    let extra = format!(
        "[serve]\ntcp = \"127.0.0.1:0\"\n[record]\nenabled = true\ndir = {:?}\n",
        rec_dir.display().to_string()
    );
    let cfg = write_replay_config(&d, true, true, &extra);
    let mut daemon = DaemonProc::spawn(&cfg, &[]);
    let mut c = Client::connect(daemon.addr, None);
    let mut last_t = 0.0;
    for _ in 0..300 {
        last_t = c.next_sample()["time_s"].as_f64().unwrap();
    }
    daemon.child.kill().unwrap(); // SIGKILL: no flush, no cleanup
    daemon.child.wait().unwrap();
    let files: Vec<_> = std::fs::read_dir(&rec_dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        // the recordings (beside them: the archive's index, docs/archive.md)
        .filter(|p| p.extension().is_some_and(|x| x == "csv"))
        .collect();
    assert_eq!(files.len(), 1);
    let rec =
        imupose_formats::recording::Recording::read_csv(&files[0]).expect("parses after kill -9");
    let newest = rec
        .samples
        .iter()
        .map(|s| s.time_s)
        .fold(f64::NEG_INFINITY, f64::max);
    eprintln!("last streamed frame at {last_t:.3} s, newest recorded sample at {newest:.3} s");
    // Lines reach the file every flush_interval_s (0.25 s by default, at most 0.5 s).
    assert!(
        newest > last_t - 0.5,
        "at most the last half second is lost: frame {last_t}, recorded {newest}"
    );
}

/// A hardware config whose dongle is not plugged in (`[record]` from `record`).
fn absent_dongle_config(d: &std::path::Path, record: &str) -> std::path::PathBuf {
    let (_, session) = imupose_testkit::daemon::demo_files();
    let p = d.join("hw.toml");
    std::fs::write(
        &p,
        format!(
            "session = {:?}\n[serve]\ntcp = \"127.0.0.1:0\"\nstatus_interval_s = 0.2\n{record}\n[[dongle]]\nport = \"{}\"\nsensors = {{ tibia = 0, thigh = 1, back = 2 }}\n",
            session.display().to_string(),
            d.join("no-such-tty").display()
        ),
    )
    .unwrap();
    p
}

#[test]
fn watchdog_pings_while_every_sensor_is_absent() {
    // No sensor streams at all: the daemon's own loops are alive, so the watchdog is fed
    // (systemd must not restart it over and over); STATUS= says what is missing.
    let d = temp_dir("run-watchdog-absent");
    let sock_path = d.join("notify.sock");
    let sock = UnixDatagram::bind(&sock_path).unwrap();
    sock.set_read_timeout(Some(Duration::from_secs(10)))
        .unwrap();
    let cfg = absent_dongle_config(&d, "[record]\nenabled = false");
    let sp = sock_path.display().to_string();
    let mut daemon =
        DaemonProc::spawn(&cfg, &[("NOTIFY_SOCKET", &sp), ("WATCHDOG_USEC", "400000")]);
    let mut buf = [0u8; 4096];
    let mut pings = 0;
    let mut status = String::new();
    let t = Instant::now();
    // 2 s = five watchdog periods without a single frame.
    while t.elapsed() < Duration::from_secs(2) {
        let n = sock.recv(&mut buf).expect("a notification");
        let m = String::from_utf8_lossy(&buf[..n]).into_owned();
        pings += usize::from(m.contains("WATCHDOG=1"));
        if let Some(s) = m.lines().find_map(|l| l.strip_prefix("STATUS=")) {
            status = s.to_string();
        }
    }
    assert!(pings >= 8, "pings every ≤ 100 ms for 2 s, got {pings}");
    assert!(
        status.contains("0/3 sensors streaming") && status.contains("0 frames"),
        "{status}"
    );
    daemon.signal("TERM");
    assert_eq!(daemon.wait_exit(Duration::from_secs(5)).0, Some(0));
}

/// `imupose replay --realtime --serve` of the demo: a signal 1 s in ends it like `run`.
fn replay_serve_signal(signal: &str) {
    let d = temp_dir(&format!("replay-serve-{signal}"));
    let (rec, session) = imupose_testkit::daemon::demo_files();
    let out = d.join("angles.csv");
    let mut p = ServeProc::spawn(&[
        rec.as_os_str(),
        "--session".as_ref(),
        session.as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
        "--realtime".as_ref(),
    ]);
    let mut c = Client::connect(p.addr, None);
    assert_eq!(c.msg()["type"], "hello");
    let mut last_seq = 0;
    for _ in 0..200 {
        last_seq = c.next_sample()["seq"].as_u64().unwrap();
    }
    p.signal(signal);
    let (code, took) = p.wait_exit(Duration::from_secs(5));
    let log = imupose_testkit::proc::rest_of(&p.log);
    assert_eq!(code, Some(0), "exit 0 on SIG{signal}: {log:?}");
    eprintln!("SIG{signal} -> exit took {took:?}");
    assert!(
        took < Duration::from_secs(1),
        "stops at once, took {took:?}"
    );
    assert!(log.iter().any(|l| l.contains("signal received")), "{log:?}");
    let mut saw_bye = false;
    while let Some(m) = c.try_msg() {
        if m["type"] == "sample" {
            last_seq = m["seq"].as_u64().unwrap();
        }
        saw_bye |= m["type"] == "bye";
    }
    assert!(saw_bye, "clients get a bye line");
    // The CSV is complete: every frame streamed is in it, and it is flushed whole.
    let table = imupose_formats::recording::read_angles(&out).expect("the --out CSV parses");
    let rows = table.len() as u64;
    assert!(
        rows > last_seq,
        "{rows} rows in the CSV, last streamed seq {last_seq}"
    );
    assert!(
        rows < 200 * 5,
        "stopped long before the 20 s recording ends ({rows} rows)"
    );
    let stdout = imupose_testkit::proc::rest_of(&p.out);
    assert!(
        stdout
            .iter()
            .any(|l| l.starts_with("interrupted: wrote the")),
        "{stdout:?}"
    );
}

#[test]
fn replay_serve_sigint_sends_bye_flushes_and_exits_0() {
    replay_serve_signal("INT");
}

#[test]
fn replay_serve_sigterm_sends_bye_flushes_and_exits_0() {
    replay_serve_signal("TERM");
}

#[test]
fn run_sigint_sends_bye_and_exits_0() {
    let d = temp_dir("run-sigint");
    let cfg = write_replay_config(&d, true, true, "[serve]\ntcp = \"127.0.0.1:0\"\n");
    let mut daemon = DaemonProc::spawn(&cfg, &[]);
    let mut c = Client::connect(daemon.addr, None);
    for _ in 0..100 {
        c.next_sample();
    }
    daemon.signal("INT");
    let (code, took) = daemon.wait_exit(Duration::from_secs(5));
    assert_eq!(code, Some(0), "{:?}", daemon.drain_log());
    assert!(took < Duration::from_secs(1), "took {took:?}");
    let mut saw_bye = false;
    while let Some(m) = c.try_msg() {
        saw_bye |= m["type"] == "bye";
    }
    assert!(saw_bye);
}

/// A daemon replaying the demo in real time, recording into `rec_dir`, with a client.
fn recording_daemon(d: &std::path::Path, rec_dir: &std::path::Path) -> (DaemonProc, Client) {
    let extra = format!(
        "[serve]\ntcp = \"127.0.0.1:0\"\nstatus_interval_s = 0.2\n[record]\nenabled = true\nflush_interval_s = 0.05\ndir = {:?}\n",
        rec_dir.display().to_string()
    );
    let cfg = write_replay_config(d, true, true, &extra);
    let daemon = DaemonProc::spawn(&cfg, &[]);
    let c = Client::connect(daemon.addr, None);
    (daemon, c)
}

/// Reads `c` until a `warning` containing `needle`; asserts samples keep flowing meanwhile.
fn expect_warning(c: &mut Client, needle: &str) -> String {
    let mut samples = 0;
    let m = next_matching(
        c,
        Duration::from_secs(15),
        |m| samples += usize::from(m["type"] == "sample"),
        |m| m["type"] == "warning" && m["message"].as_str().unwrap_or("").contains(needle),
    )
    .unwrap_or_else(|| panic!("no warning containing {needle:?}"));
    m["message"].as_str().unwrap().to_string()
}

/// Reads `c` until a `status` whose recording error satisfies `f`; returns it.
fn expect_status(
    c: &mut Client,
    mut f: impl FnMut(&serde_json::Value) -> bool,
) -> serde_json::Value {
    next_matching(
        c,
        Duration::from_secs(15),
        |_| {},
        |m| m["type"] == "status" && f(&m["recording"]["error"]),
    )
    .expect("a matching status")
}

/// Samples keep coming, with consecutive `seq`.
fn assert_streaming(c: &mut Client, n: usize) {
    let mut last: Option<u64> = None;
    for _ in 0..n {
        let s = c.next_sample()["seq"].as_u64().unwrap();
        if let Some(l) = last {
            assert_eq!(s, l + 1, "the stream goes on without gaps");
        }
        last = Some(s);
    }
}

fn csv_files(dir: &std::path::Path) -> Vec<std::path::PathBuf> {
    let mut v: Vec<_> = std::fs::read_dir(dir)
        .map(|r| r.filter_map(|e| e.ok().map(|e| e.path())).collect())
        .unwrap_or_default();
    v.retain(|p: &std::path::PathBuf| p.extension().is_some_and(|e| e == "csv"));
    v.sort();
    v
}

#[test]
fn recording_directory_that_cannot_be_created_is_retried() {
    // Missing and not creatable (its parent is a regular file: ENOTDIR, even for root).
    let d = temp_dir("run-rec-missing");
    let blocker = d.join("blocker");
    std::fs::write(&blocker, "a file where the directory's parent should be").unwrap();
    let rec_dir = blocker.join("recs");
    let (mut daemon, mut c) = recording_daemon(&d, &rec_dir);
    let status = expect_status(&mut c, |e| {
        e.as_str()
            .is_some_and(|e| e.contains("cannot create recording directory"))
    });
    assert!(status["recording"]["dropped"].as_u64().is_some());
    assert_streaming(&mut c, 100);
    std::fs::remove_file(&blocker).unwrap();
    let w = expect_warning(&mut c, "recording resumed");
    assert!(w.contains("samples were lost"), "{w}");
    expect_status(&mut c, serde_json::Value::is_null);
    wait_until("rows in the new file", Duration::from_secs(10), || {
        csv_files(&rec_dir).first().is_some_and(|f| {
            imupose_formats::recording::Recording::read_csv(f).is_ok_and(|r| r.samples.len() > 50)
        })
    });
    daemon.signal("TERM");
    assert_eq!(daemon.wait_exit(Duration::from_secs(5)).0, Some(0));
}

#[test]
fn recording_directory_deleted_while_running_starts_a_new_file() {
    let d = temp_dir("run-rec-deleted");
    let rec_dir = d.join("recs");
    let (mut daemon, mut c) = recording_daemon(&d, &rec_dir);
    assert_streaming(&mut c, 100);
    wait_until("a recording", Duration::from_secs(10), || {
        !csv_files(&rec_dir).is_empty()
    });
    std::fs::remove_dir_all(&rec_dir).unwrap();
    let w = expect_warning(&mut c, "was deleted");
    assert!(w.contains("new file"), "{w}");
    assert_streaming(&mut c, 100);
    wait_until("a new recording", Duration::from_secs(10), || {
        csv_files(&rec_dir).first().is_some_and(|f| {
            imupose_formats::recording::Recording::read_csv(f).is_ok_and(|r| r.samples.len() > 50)
        })
    });
    daemon.signal("TERM");
    assert_eq!(daemon.wait_exit(Duration::from_secs(5)).0, Some(0));
    let files = csv_files(&rec_dir);
    assert_eq!(files.len(), 1, "{files:?}");
    let rec = imupose_formats::recording::Recording::read_csv(&files[0]).unwrap();
    assert!(!rec.truncated_tail);
}

#[test]
fn recording_on_a_full_filesystem_warns_and_resumes_when_space_returns() {
    let d = temp_dir("run-rec-full");
    let rec_dir = d.join("recs");
    let Some(_fs) = Tmpfs::mount(&rec_dir, "64k") else {
        eprintln!(
            "skipped: cannot mount a tmpfs here (not root); the injected-writer test in recorder.rs covers ENOSPC"
        );
        return;
    };
    // 32 KiB of filler that is deleted later to make room.
    let filler = rec_dir.join("filler");
    std::fs::write(&filler, vec![b'x'; 32 * 1024]).unwrap();
    let (mut daemon, mut c) = recording_daemon(&d, &rec_dir);
    expect_warning(&mut c, "disk full");
    expect_status(&mut c, |e| {
        e.as_str().is_some_and(|e| e.contains("disk full"))
    });
    assert_streaming(&mut c, 200);
    std::fs::remove_file(&filler).unwrap();
    let w = expect_warning(&mut c, "recording resumed");
    assert!(w.contains("samples were lost"), "{w}");
    daemon.signal("TERM");
    assert_eq!(daemon.wait_exit(Duration::from_secs(5)).0, Some(0));
    // Whatever made it to disk is a whole, parseable recording.
    let files = csv_files(&rec_dir);
    assert_eq!(files.len(), 1, "{files:?}");
    let rec = imupose_formats::recording::Recording::read_csv(&files[0]).expect("parses");
    assert!(!rec.truncated_tail);
    assert!(!rec.samples.is_empty());
}

#[test]
fn read_only_recording_directory_warns_and_resumes_when_writable() {
    let d = temp_dir("run-rec-ro");
    let rec_dir = d.join("recs");
    let Some(fs) = Tmpfs::mount(&rec_dir, "4m") else {
        eprintln!("skipped: cannot mount a tmpfs here (not root)");
        return;
    };
    fs.set_read_only(true);
    let (mut daemon, mut c) = recording_daemon(&d, &rec_dir);
    expect_status(&mut c, |e| {
        e.as_str()
            .is_some_and(|e| e.contains("Read-only file system"))
    });
    assert_streaming(&mut c, 100);
    fs.set_read_only(false);
    expect_warning(&mut c, "recording resumed");
    wait_until("rows on disk", Duration::from_secs(10), || {
        csv_files(&rec_dir).first().is_some_and(|f| {
            imupose_formats::recording::Recording::read_csv(f).is_ok_and(|r| r.samples.len() > 50)
        })
    });
    // (A filesystem with a file open for writing cannot be remounted read-only: EBUSY.
    // Write errors on an open file are the full-disk test's case.)
    daemon.signal("TERM");
    assert_eq!(daemon.wait_exit(Duration::from_secs(5)).0, Some(0));
}

#[test]
fn a_request_line_without_end_is_cut_off_and_the_stream_goes_on() {
    use std::io::Write as _;
    let d = temp_dir("run-endless-line");
    let cfg = write_replay_config(&d, true, true, "[serve]\ntcp = \"127.0.0.1:0\"\n");
    let daemon = DaemonProc::spawn(&cfg, &[]);
    let mut reader = Client::connect(daemon.addr, None);
    assert_eq!(reader.msg()["type"], "hello");
    let (rss0, _) = imupose_testkit::proc::rss_cpu(daemon.child.id()).unwrap();
    // 64 MiB of one line: the daemon must close the connection long before (it buffers at
    // most 4 KiB of a request line), not hold it all in memory.
    let s = std::net::TcpStream::connect(daemon.addr).unwrap();
    s.set_write_timeout(Some(Duration::from_secs(10))).unwrap();
    let chunk = vec![b'x'; 64 * 1024];
    let mut sent = 0usize;
    let mut w = &s;
    while sent < 64 << 20 {
        match w.write(&chunk) {
            Ok(n) => sent += n,
            Err(_) => break,
        }
    }
    assert!(sent < 64 << 20, "the daemon took a 64 MiB line");
    eprintln!("the daemon cut the endless line off after {sent} bytes were sent");
    let (rss1, _) = imupose_testkit::proc::rss_cpu(daemon.child.id()).unwrap();
    assert!(
        rss1 < rss0 + 1024,
        "RSS {rss0} kB -> {rss1} kB after an endless line"
    );
    let mut last = reader.next_sample()["seq"].as_u64().unwrap();
    for _ in 0..50 {
        let seq = reader.next_sample()["seq"].as_u64().unwrap();
        assert_eq!(seq, last + 1);
        last = seq;
    }
}

#[test]
fn status_reports_the_estimator_and_its_accelerometer_biases() {
    let d = temp_dir("run-estimator-status");
    let cfg = write_replay_config(&d, true, true, "[serve]\ntcp = \"127.0.0.1:0\"\n");
    let daemon = DaemonProc::spawn(&cfg, &[]);
    let mut c = Client::connect(daemon.addr, None);
    // The estimates are published a few times a second once the estimator runs.
    let status = next_matching(
        &mut c,
        Duration::from_secs(20),
        |_| {},
        |m| {
            m["type"] == "status"
                && !m["estimator"]["accel_bias_mg"].is_null()
                && !m["estimator"]["innovation_peak"].is_null()
        },
    )
    .expect("a status with bias estimates");
    let e = &status["estimator"];
    assert_eq!(e["in_model"], true, "{e}");
    assert_eq!(e["episodes_out_of_model"], 0, "{e}");
    // the demo's sensors stay put: no move found, none refitted
    assert_eq!(e["mount_moves"], 0, "{e}");
    for k in ["tibia", "thigh", "declined"] {
        assert_eq!(e["mount_refits"][k], 0, "{k}: {e}");
    }
    // How close the squats came to an episode: well below the limit.
    let (peak, limit) = (
        e["innovation_peak"].as_f64().expect("innovation_peak"),
        e["innovation_limit"].as_f64().expect("innovation_limit"),
    );
    assert!(peak >= 0.0 && peak < 0.5 * limit, "{e}");
    assert!(
        e["accel_bias_at_bound"]
            .as_array()
            .is_some_and(|a| a.is_empty()),
        "{e}"
    );
    for name in ["tibia", "thigh", "back"] {
        let v = e["accel_bias_mg"][name].as_array().expect(name);
        assert_eq!(v.len(), 3, "{e}");
        for x in v {
            let x = x.as_f64().expect("a number");
            assert!(x.abs() < 100.0, "{name}: {x} mg");
        }
    }
}

/// `[estimator] compass = true` (docs/estimator.md, "The compass"): the daemon's estimator
/// uses the compass of a recording that carries one, and `status.estimator.compass` counts
/// the readings used and refused per sensor; without the key (the default) it is `null`.
#[test]
fn the_estimator_key_turns_the_compass_on() {
    let d = temp_dir("run-compass");
    let (demo, session) = imupose_testkit::daemon::demo_files();
    let mut rec = imupose_formats::recording::Recording::read_csv(&demo).unwrap();
    // A field fixed in each sensor's frame (µT): the world sees it constant while the
    // sensor is still (the standings), turned while it moves (refused there).
    for s in &mut rec.samples {
        s.mag = Some([20.0, -5.0, -40.0]);
    }
    let with_mag = d.join("with-mag.csv");
    rec.write_csv(&with_mag).unwrap();
    let status = |extra: &str| {
        let dd = d.join(if extra.is_empty() { "off" } else { "on" });
        std::fs::create_dir_all(&dd).unwrap();
        let cfg = imupose_testkit::daemon::write_replay_config_of(
            &dd,
            &with_mag,
            &session,
            true,
            true,
            &format!("[serve]\ntcp = \"127.0.0.1:0\"\nstatus_interval_s = 0.2\n{extra}"),
        );
        let daemon = DaemonProc::spawn(&cfg, &[]);
        let mut c = Client::connect(daemon.addr, None);
        // the first standing (1.5 s), the compass reference (0.5 s), then readings
        next_matching(
            &mut c,
            Duration::from_secs(20),
            |_| {},
            |m| {
                m["type"] == "status"
                    && (m["estimator"]["compass"]["used"]["tibia"].as_u64() > Some(50)
                        || (m["estimator"]["compass"].is_null()
                            && m["uptime_s"].as_f64().is_some_and(|t| t > 4.0)))
            },
        )
        .expect("a status")
    };
    let on = status("[estimator]\ncompass = true\n");
    let compass = &on["estimator"]["compass"];
    for k in ["tibia", "thigh", "back"] {
        assert!(compass["used"][k].as_u64().unwrap() > 0, "{compass}");
        assert!(compass["refused"][k].is_u64(), "{compass}");
    }
    let off = status("");
    assert!(
        off["estimator"]["compass"].is_null(),
        "{}",
        off["estimator"]
    );
}
