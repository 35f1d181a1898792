//! The stream server in-process, fed by a synthetic 200 Hz frame producer: many clients
//! at once with one stalled client, max_clients, and the recorder's full-disk warning
//! reaching clients through a fault-injecting sink.

use std::io;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Barrier};
use std::thread;
use std::time::{Duration, Instant};

use imupose_daemon::net::{StreamOptions, StreamServer};
use imupose_daemon::publish::FramePublisher;
use imupose_daemon::recorder::{RecordSink, Recorder, RecorderOptions};
use imupose_daemon::stats::Stats;
use imupose_pipeline::types::{ImuSample, JointFrame, SensorId};
use imupose_testkit::daemon::Client;

fn frame(seq: u64) -> JointFrame {
    let t = seq as f64 / 200.0;
    JointFrame {
        seq,
        time_s: t,
        angles_deg: [1.0, 2.0, 3.0, 40.0 + 30.0 * t.sin(), 20.0, 3.0, 2.0],
        velocities_deg_s: [0.0, 0.0, 0.0, 30.0 * t.cos(), 0.0, 0.0, 0.0],
        accelerations_deg_s2: [0.0; 7],
        sensor_fresh: [true; 3],
        joint_fresh: [true; 3],
        joint_valid: [true; 3],
        settled: true,
        in_model: true,
        null_reason: Default::default(),
        mode: Default::default(),
        free_angles_deg: [f64::NAN; 7],
    }
}

/// Publishes frames at 200 Hz until `stop`.
/// A stream client whose socket's receive buffer is 4 KiB (set before connecting, which
/// also turns the kernel's receive autotuning off for it).
fn small_buffer_client(addr: std::net::SocketAddr) -> Client {
    let sock = socket2::Socket::new(socket2::Domain::IPV4, socket2::Type::STREAM, None).unwrap();
    sock.set_recv_buffer_size(4096).unwrap();
    sock.connect(&addr.into()).unwrap();
    let s: std::net::TcpStream = sock.into();
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    Client {
        rd: std::io::BufReader::new(s),
    }
}

fn producer(
    mut p: FramePublisher,
    stats: Arc<Stats>,
    stop: Arc<AtomicBool>,
) -> thread::JoinHandle<u64> {
    thread::spawn(move || {
        let start = Instant::now();
        let mut seq = 0u64;
        while !stop.load(Ordering::Relaxed) {
            let due = start + Duration::from_secs_f64(seq as f64 / 200.0);
            if let Some(w) = due.checked_duration_since(Instant::now()) {
                thread::sleep(w);
            }
            p.publish(&frame(seq), stats.now_ns());
            seq += 1;
        }
        seq
    })
}

fn server(
    f: impl FnOnce(&mut StreamOptions),
) -> (StreamServer, FramePublisher, Arc<Stats>, SocketAddr) {
    let mut o = StreamOptions::new("127.0.0.1:0".parse().unwrap(), "right");
    f(&mut o);
    let stats = Arc::new(Stats::new());
    let (s, p) = StreamServer::start(o, stats.clone()).unwrap();
    let a = s.local_addr();
    (s, p, stats, a)
}

#[test]
fn fifty_clients_and_one_stalled_client() {
    let (srv, publ, stats, addr) = server(|o| {
        o.buffer_s = 1.0;
        o.client_timeout_s = 60.0;
        o.send_buffer_bytes = Some(4096);
        o.max_clients = 64;
    });
    let stop = Arc::new(AtomicBool::new(false));
    let prod = producer(publ, stats.clone(), stop.clone());

    // The stalled client: reads hello, then nothing for 6 s. Its receive buffer is fixed
    // small: with the kernel's autotuning a loopback socket once held the whole stall
    // (at load 3), no gap came, and the loop below read the live stream for 11 minutes.
    let mut stalled = small_buffer_client(addr);
    assert_eq!(stalled.msg()["type"], "hello");

    let n = 50;
    let barrier = Arc::new(Barrier::new(n + 1));
    let readers: Vec<_> = (0..n)
        .map(|_| {
            let b = barrier.clone();
            thread::spawn(move || {
                let mut c = Client::connect(addr, None);
                assert_eq!(c.msg()["type"], "hello");
                b.wait();
                let mut last: Option<u64> = None;
                let mut count = 0u64;
                let t = Instant::now();
                while t.elapsed() < Duration::from_secs(7) {
                    let m = c.msg();
                    assert_ne!(m["type"], "gap", "a reading client never misses frames");
                    if m["type"] == "sample" {
                        let seq = m["seq"].as_u64().unwrap();
                        if let Some(l) = last {
                            assert_eq!(seq, l + 1, "no seq gaps for a reading client");
                        }
                        last = Some(seq);
                        count += 1;
                    }
                }
                count
            })
        })
        .collect();
    barrier.wait();
    // The stall: until 6 s of frames (1200) have been published since the readers started,
    // far more than the client's 1 s queue and the kernel's socket buffers hold (6 s of wall
    // time on a quiet machine; longer if the producer is starved).
    let from = stats.frames_produced.load(Ordering::Relaxed);
    imupose_testkit::proc::wait_until(
        "1200 more frames published",
        Duration::from_secs(120),
        || stats.frames_produced.load(Ordering::Relaxed) >= from + 1200,
    );
    // The stalled client wakes up: it gets what the kernel buffered, then a gap line
    // (within the frames published so far: a bound, so a missing gap fails, not hangs).
    let bound = stats.frames_produced.load(Ordering::Relaxed) + 1000;
    let mut last_seq: Option<u64> = None;
    let mut read = 0u64;
    let gap = loop {
        let m = stalled.msg();
        read += 1;
        assert!(read < bound, "no gap line in {read} messages");
        match m["type"].as_str() {
            Some("sample") => last_seq = m["seq"].as_u64(),
            Some("gap") => break m,
            _ => {}
        }
    };
    let missed = gap["missed"].as_u64().unwrap();
    assert!(missed > 0, "{gap}");
    assert_eq!(gap["last_seq"].as_u64(), last_seq, "{gap}");
    let next = stalled.next_sample()["seq"].as_u64().unwrap();
    assert_eq!(gap["next_seq"].as_u64(), Some(next), "{gap}");
    assert_eq!(
        next - last_seq.unwrap() - 1,
        missed,
        "missed counts the skipped samples"
    );
    let counts: Vec<u64> = readers
        .into_iter()
        .map(|r| r.join().expect("reader saw no gaps"))
        .collect();
    stop.store(true, Ordering::Relaxed);
    let produced = prod.join().unwrap();
    eprintln!(
        "produced {produced}, per-client samples min {} max {}, stalled missed {missed}, frames dropped {}",
        counts.iter().min().unwrap(),
        counts.iter().max().unwrap(),
        stats.frames_dropped.load(Ordering::Relaxed)
    );
    assert!(counts.iter().all(|c| *c > 1000), "{counts:?}");
    assert!(stats.client_missed.load(Ordering::Relaxed) > 0);
    srv.shutdown();
}

#[test]
fn clients_beyond_max_are_refused_with_a_message() {
    let (srv, publ, stats, addr) = server(|o| o.max_clients = 2);
    let stop = Arc::new(AtomicBool::new(false));
    let prod = producer(publ, stats, stop.clone());
    let mut a = Client::connect(addr, None);
    let mut b = Client::connect(addr, None);
    assert_eq!(a.msg()["type"], "hello");
    assert_eq!(b.msg()["type"], "hello");
    let mut c = Client::connect(addr, None);
    let m = c.msg();
    assert_eq!(m["type"], "error", "{m}");
    assert!(m["message"].as_str().unwrap().contains("too many clients"));
    assert!(c.try_msg().is_none(), "then closed");
    // The first two keep streaming.
    assert_eq!(a.next_sample()["type"], "sample");
    stop.store(true, Ordering::Relaxed);
    prod.join().unwrap();
    srv.shutdown();
    // And get a bye on shutdown.
    let mut saw_bye = false;
    while let Some(m) = b.try_msg() {
        saw_bye |= m["type"] == "bye";
    }
    assert!(saw_bye);
}

#[test]
fn bad_control_line_gets_an_error_and_the_stream_goes_on() {
    let (srv, publ, stats, addr) = server(|_| {});
    let stop = Arc::new(AtomicBool::new(false));
    let prod = producer(publ, stats, stop.clone());
    let mut c = Client::connect(addr, Some("{\"rate_hz\": \"fast\"}"));
    assert_eq!(c.msg()["type"], "hello");
    assert_eq!(c.msg()["type"], "error");
    let a = c.next_sample()["seq"].as_u64().unwrap();
    let b = c.next_sample()["seq"].as_u64().unwrap();
    assert_eq!(b, a + 1, "full rate");
    stop.store(true, Ordering::Relaxed);
    prod.join().unwrap();
    srv.shutdown();
}

/// A disk that is always full.
struct FullDisk;

impl RecordSink for FullDisk {
    fn write(&mut self, _buf: &[u8]) -> io::Result<usize> {
        Err(io::Error::from_raw_os_error(28)) // ENOSPC
    }
    fn sync(&mut self) -> io::Result<()> {
        Ok(())
    }
    fn truncate(&mut self, _len: u64) -> io::Result<()> {
        Ok(())
    }
}

#[test]
fn full_disk_warning_reaches_clients_and_streaming_goes_on() {
    let (srv, publ, stats, addr) = server(|_| {});
    let stop = Arc::new(AtomicBool::new(false));
    let prod = producer(publ, stats.clone(), stop.clone());
    let mut c = Client::connect(addr, None);
    assert_eq!(c.msg()["type"], "hello");
    let warner = srv.warner();
    let (rec, mut tx) = Recorder::start_with_sink(
        Box::new(FullDisk),
        "2026-12-14T00:00:00Z",
        RecorderOptions {
            flush_interval_s: 0.05,
            ..Default::default()
        },
        stats.clone(),
        Box::new(move |m| warner.warn(m)),
    )
    .unwrap();
    for i in 0..100 {
        tx.push(&ImuSample {
            sensor: SensorId::Tibia,
            time_s: i as f64 * 0.01,
            gyro: [0.0; 3],
            accel: [0.0, 0.0, 9.81],
            mag: None,
        });
    }
    let t = Instant::now();
    let warning = loop {
        let m = c.msg();
        if m["type"] == "warning" {
            break m;
        }
        assert!(t.elapsed() < Duration::from_secs(5), "a warning within 5 s");
    };
    assert!(
        warning["message"].as_str().unwrap().contains("disk full"),
        "{warning}"
    );
    // Streaming goes on.
    let a = c.next_sample()["seq"].as_u64().unwrap();
    let b = c.next_sample()["seq"].as_u64().unwrap();
    assert_eq!(b, a + 1);
    drop(rec);
    assert!(stats.record_errors.load(Ordering::Relaxed) >= 1);
    assert_eq!(stats.record_written.load(Ordering::Relaxed), 0);
    stop.store(true, Ordering::Relaxed);
    prod.join().unwrap();
    srv.shutdown();
}

/// An estimator that dies after a few frames (and says so in [`DIED`] first).
struct Dying(u64);

static DIED: AtomicBool = AtomicBool::new(false);

impl imupose_daemon::Estimator for Dying {
    fn push(&mut self, _s: ImuSample) -> bool {
        true
    }
    fn pop(&mut self) -> Option<JointFrame> {
        self.0 += 1;
        if self.0 >= 50 {
            DIED.store(true, Ordering::SeqCst);
            panic!("estimator bug (deliberate, for the test)");
        }
        Some(frame(self.0))
    }
}

#[test]
fn a_dead_estimator_thread_is_reported_as_a_failure() {
    let d = imupose_testkit::temp_dir("dying");
    let cfg = imupose_testkit::daemon::write_replay_config(
        &d,
        true,
        true,
        "[serve]\ntcp = \"127.0.0.1:0\"\n",
    );
    let config = imupose_daemon::config::Config::load(&cfg).unwrap();
    let samples: Vec<ImuSample> = (0..1000)
        .map(|i| ImuSample {
            sensor: SensorId::ALL[i % 3],
            time_s: i as f64 * 0.003,
            gyro: [0.0; 3],
            accel: [0.0, 0.0, 9.81],
            mag: None,
        })
        .collect();
    let daemon = imupose_daemon::Daemon::start(
        &config,
        imupose_daemon::DaemonParts {
            estimator: Box::new(Dying(0)),
            source: Box::new(
                imupose_daemon::replay_source::ReplayFeed::new(samples, true, true, "synthetic")
                    .unwrap(),
            ),
            leg: "right".into(),
            session_text: None,
        },
    )
    .unwrap();
    imupose_testkit::proc::wait_until(
        "the estimator thread to panic",
        Duration::from_secs(60),
        || DIED.load(Ordering::SeqCst),
    );
    assert!(
        !daemon.shutdown(),
        "shutdown reports the estimator thread's panic"
    );
}

#[test]
fn a_request_without_newline_is_cut_at_4_kib_and_the_client_closed() {
    use std::io::{BufRead, BufReader, Write};
    let (srv, publ, stats, addr) = server(|_| {});
    let stop = Arc::new(AtomicBool::new(false));
    let prod = producer(publ, stats, stop.clone());
    let mut good = Client::connect(addr, None);
    assert_eq!(good.msg()["type"], "hello");

    let sock = std::net::TcpStream::connect(addr).unwrap();
    sock.set_write_timeout(Some(Duration::from_secs(10)))
        .unwrap();
    let mut w = sock.try_clone().unwrap();
    // Bytes with no newline, up to 256 MiB: the daemon must stop reading (and close)
    // after 4 KiB, so the kernel's buffers fill and writes fail long before the end.
    let sender = thread::spawn(move || {
        let chunk = vec![b'x'; 64 * 1024];
        let mut sent = 0usize;
        while sent < 256 << 20 {
            match w.write(&chunk) {
                Ok(n) => sent += n,
                Err(_) => break,
            }
        }
        sent
    });
    let mut rd = BufReader::new(sock);
    let mut saw_error = None;
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut line = String::new();
    while Instant::now() < deadline {
        line.clear();
        match rd.read_line(&mut line) {
            Ok(0) | Err(_) => break,
            Ok(_) => {
                let v: serde_json::Value = serde_json::from_str(&line).unwrap();
                if v["type"] == "error" {
                    saw_error = Some(v["message"].as_str().unwrap().to_string());
                }
            }
        }
    }
    drop(rd);
    let sent = sender.join().unwrap();
    let e = saw_error.expect("an error line before the close");
    assert!(e.contains("longer than 4096 bytes"), "{e}");
    assert!(
        sent < 32 << 20,
        "the daemon kept reading an endless line: {sent} bytes accepted"
    );
    // The other client streams on.
    let a = good.next_sample()["seq"].as_u64().unwrap();
    let b = good.next_sample()["seq"].as_u64().unwrap();
    assert!(b > a);
    stop.store(true, Ordering::Relaxed);
    prod.join().unwrap();
    srv.shutdown();
}

/// Frames that never reached the network thread (the estimator's ring was full) make a
/// `seq` jump: every client is told with a `gap` line, at its own decimated rate.
#[test]
fn frames_lost_before_the_hub_are_announced_as_a_gap() {
    let (_srv, mut publ, stats, addr) = server(|_| {});
    let mut full = Client::connect(addr, None);
    assert_eq!(full.msg()["type"], "hello");
    let mut slow = Client::connect(addr, Some("{\"rate_hz\": 50}"));
    let hello = slow.msg();
    assert_eq!(hello["type"], "hello", "{hello}");
    // Both clients are registered once they got their hello; 0..40, then 100..140.
    for seq in (0..40).chain(100..140) {
        assert!(publ.publish(&frame(seq), stats.now_ns()));
    }
    let read_until_gap = |c: &mut Client| {
        let mut last = None;
        loop {
            let m = c.msg();
            match m["type"].as_str() {
                Some("sample") => last = m["seq"].as_u64(),
                Some("gap") => return (last, m),
                _ => {}
            }
        }
    };
    let (last, gap) = read_until_gap(&mut full);
    assert_eq!(last, Some(39));
    assert_eq!(gap["last_seq"], 39, "{gap}");
    assert_eq!(gap["next_seq"], 100, "{gap}");
    assert_eq!(gap["missed"], 60, "{gap}");
    assert_eq!(full.next_sample()["seq"], 100);
    // 50 Hz: multiples of 4.
    let (last, gap) = read_until_gap(&mut slow);
    assert_eq!(last, Some(36));
    assert_eq!(gap["next_seq"], 100, "{gap}");
    assert_eq!(gap["missed"], 15, "{gap}");
}
