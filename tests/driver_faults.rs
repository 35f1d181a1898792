//! End-to-end: the 3-Space driver against `imupose emulate` with faults: unplug and replug,
//! and per-sensor clock drift (host timestamps must align across sensors within 1 ms).

use std::collections::HashMap;
use std::time::{Duration, Instant};

use imupose_e2e::pty::{EmulatorProcess, Recorder, SentFrame, read_sent_log};
use imupose_testkit::proc::wait_until;
use imupose_testkit::temp_dir;
use imupose_threespace::driver::{
    DongleConfig, DongleSensor, Driver, DriverConfig, DriverEvent, Guard, STANDARD_GRAVITY,
    SensorId, SensorMatch, WiredSensor,
};

/// Unplug at ~1.2 s, replug at ~2.2 s (the emulator repeats the cycle: unplugged again at
/// ~3.4 s). Checks that every sensor's loss is reported within 250 ms of its last sample and
/// that each streams again after the replug, with real frames of the new session.
fn replug_case(tag: &str, emu_args: &[&str], cfg: DriverConfig, roles: &[SensorId]) {
    let dir = temp_dir(tag);
    let link = dir.join("port");
    let log = dir.join("sent.csv");
    let mut args = emu_args.to_vec();
    let log_s = log.to_str().unwrap().to_string();
    args.extend([
        "--disconnect-after",
        "1.2",
        "--reconnect-after",
        "1",
        "--sent-log",
        &log_s,
        "--duration",
        "30",
    ]);
    let emu = EmulatorProcess::spawn(&link, &args).expect("emulator");
    let started = Instant::now();
    let rec = Recorder::default();
    let mut cfg = cfg;
    for w in &mut cfg.wired {
        w.port = link.clone();
    }
    for d in &mut cfg.dongles {
        d.port = link.clone();
    }
    let h = Driver::start(cfg, rec.clone()).expect("driver");
    // The driver waits for the node to reappear and reopens it at once: back by ~2.3 s on
    // a quiet machine. Wait until every sensor has streamed 60 samples after its replug.
    rec.wait_for(
        "every sensor back after the replug",
        Duration::from_secs(60),
        |r| {
            roles.iter().all(|&role| {
                let disc = r.events.iter().find_map(|(t, e)| {
                    matches!(e, DriverEvent::Disconnected { role: x, .. } if *x == role)
                        .then_some(*t)
                });
                let back = disc.and_then(|d| {
                    r.events.iter().find_map(|(t, e)| {
                        (*t > d
                            && matches!(e, DriverEvent::Connected { role: x, .. } if *x == role))
                        .then_some(*t)
                    })
                });
                back.is_some_and(|b| {
                    r.samples
                        .iter()
                        .filter(|s| s.sample.sensor == role && s.arrival > b)
                        .count()
                        >= 60
                })
            })
        },
    );
    let counters = h.all_counters();
    h.stop();
    emu.terminate().expect("emulator exits");
    let r = rec.snapshot();
    let sent = read_sent_log(&log).expect("sent-log");
    for (t, e) in &r.events {
        eprintln!(
            "{tag} {:>7.3} s  {e:?}",
            t.duration_since(started).as_secs_f64()
        );
    }
    for &role in roles {
        let c = counters.iter().find(|(r, _)| *r == role).unwrap().1;
        eprintln!("{tag} {role}: {c:?}");
        let (t_disc, since) = r
            .events
            .iter()
            .find_map(|(t, e)| match e {
                DriverEvent::Disconnected {
                    role: r,
                    since_last_frame,
                    ..
                } if *r == role => Some((*t, *since_last_frame)),
                _ => None,
            })
            .expect("the unplug is reported");
        assert!(
            since < Duration::from_millis(250),
            "{role}: noticed after {since:?}"
        );
        let mine: Vec<_> = r
            .samples
            .iter()
            .filter(|s| s.sample.sensor == role)
            .collect();
        let last_before = mine
            .iter()
            .filter(|s| s.arrival <= t_disc)
            .map(|s| s.arrival)
            .max()
            .expect("samples before the unplug");
        assert!(
            t_disc - last_before < Duration::from_millis(250),
            "{role}: unplug noticed {:?} after the last sample",
            t_disc - last_before
        );
        let reconnected = r
            .events
            .iter()
            .find(|(t, e)| {
                *t > t_disc && matches!(e, DriverEvent::Connected { role: r, .. } if *r == role)
            })
            .map(|(t, _)| *t)
            .expect("connected again after the replug");
        assert!(c.reconnects >= 1, "{role}: {c:?}");
        let after: Vec<_> = mine.iter().filter(|s| s.arrival > reconnected).collect();
        assert!(
            after.len() >= 40,
            "{role}: only {} samples after the replug",
            after.len()
        );
        // The samples after the replug are real frames of this sensor's new session.
        let sent_ts: std::collections::HashSet<u32> = sent
            .iter()
            .filter(|f| f.sensor == role.as_str())
            .map(|f| f.timestamp_us)
            .collect();
        assert!(
            after
                .iter()
                .all(|s| sent_ts.contains(&(s.sensor_time_us as u32)))
        );
        // Host time never goes backwards across the reconnect.
        assert!(
            mine.windows(2)
                .all(|w| w[1].sample.time_s >= w[0].sample.time_s)
        );
    }
}

#[test]
fn unplug_is_noticed_and_the_sensor_comes_back() {
    replug_case(
        "replug-wired",
        &["--sensors", "thigh"],
        DriverConfig {
            wired: vec![WiredSensor {
                role: SensorId::Thigh,
                port: "set-by-replug_case".into(),
                serial: None,
            }],
            ..imupose_e2e::pty::driver_defaults()
        },
        &[SensorId::Thigh],
    );
}

#[test]
fn unplugged_dongle_comes_back_with_all_sensors() {
    replug_case(
        "replug-dongle",
        &["--dongle", "--sensors", "tibia,thigh,back"],
        imupose_e2e::pty::dongle_of_three(std::path::Path::new("set-by-replug_case")),
        &SensorId::ALL,
    );
}

/// Checks that samples the emulator sent at the same wall time (CLOCK_MONOTONIC, the
/// sent-log's `wall_s`) got host times within 1 ms of each other, once the estimates
/// settled (from 1.5 s after the first sample).
fn check_alignment(tag: &str, r: &imupose_e2e::pty::Recorded, sent: &[SentFrame]) {
    let idx: HashMap<(String, u32), &SentFrame> = sent
        .iter()
        .map(|f| ((f.sensor.clone(), f.timestamp_us), f))
        .collect();
    // host_time_s − wall_s per sample: a constant (the epochs' difference plus the minimum
    // transport delay) when the mapping is right, so its spread across the three sensors
    // is how far apart simultaneous samples land.
    let mut resid: Vec<(SensorId, f64, f64)> = Vec::new();
    for s in &r.samples {
        let f = idx
            .get(&(
                s.sample.sensor.as_str().to_string(),
                s.sensor_time_us as u32,
            ))
            .expect("every sample was sent");
        resid.push((s.sample.sensor, f.wall_s, s.sample.time_s - f.wall_s));
    }
    let first_wall = resid.iter().map(|x| x.1).fold(f64::INFINITY, f64::min);
    let settled: Vec<_> = resid.iter().filter(|x| x.1 >= first_wall + 1.5).collect();
    let mut per: HashMap<SensorId, (f64, f64, usize)> = HashMap::new();
    for (role, _, d) in &settled {
        let e = per
            .entry(*role)
            .or_insert((f64::INFINITY, f64::NEG_INFINITY, 0));
        e.0 = e.0.min(*d);
        e.1 = e.1.max(*d);
        e.2 += 1;
    }
    for (role, (lo, hi, n)) in &per {
        eprintln!(
            "{tag} {role}: {n} settled samples, host−wall in [{:.3}, {:.3}] ms (relative)",
            (lo - settled[0].2) * 1e3,
            (hi - settled[0].2) * 1e3
        );
    }
    assert_eq!(per.len(), 3, "all three sensors stream");
    assert!(per.values().all(|p| p.2 >= 300), "{per:?}");
    let lo = settled.iter().map(|x| x.2).fold(f64::INFINITY, f64::min);
    let hi = settled
        .iter()
        .map(|x| x.2)
        .fold(f64::NEG_INFINITY, f64::max);
    eprintln!(
        "{tag}: spread of host−wall over all settled samples {:.3} ms",
        (hi - lo) * 1e3
    );
    assert!(
        hi - lo < 1e-3,
        "host times of simultaneous samples differ by {} ms",
        (hi - lo) * 1e3
    );
}

/// The estimated drift of each sensor (tibia +100, thigh −100, back 0 ppm on the sensor
/// clock, i.e. −100, +100, 0 ppm of the host clock against the sensor's) within `tol_ppm`
/// once settled. After ~6 s of fitting on a loaded machine the estimate scatters by
/// tens of ppm (it tightens as the 10 s window fills; the alignment, which is what matters,
/// is checked separately), so the tolerance is wide: it catches a wrong sign or a drift
/// that is not fitted at all, not an error of a few tens of ppm.
fn check_drift(
    tag: &str,
    counters: &[(SensorId, imupose_threespace::driver::CounterSnapshot)],
    tol_ppm: f64,
) {
    for (role, c) in counters {
        let want = match role {
            SensorId::Tibia => -100.0,
            SensorId::Thigh => 100.0,
            SensorId::Back => 0.0,
        };
        eprintln!(
            "{tag} {role}: estimated drift {:+.1} ppm (true {want:+.0}), settled {}",
            c.clock_drift_ppm, c.clock_settled
        );
        assert!(c.clock_settled, "{role}: {c:?}");
        assert!(
            (c.clock_drift_ppm - want).abs() < tol_ppm,
            "{role}: drift {} ppm, true {want}",
            c.clock_drift_ppm
        );
    }
}

/// Waits until every sensor has 320 samples from 1.7 s after the first one on
/// (check_alignment counts from 1.5 s), over 8 s of host time (most of the 10 s fit window:
/// the drift fit follows the lower envelope of the arrivals, which a loaded machine delays
/// at times), and every clock estimate has settled.
fn wait_for_settled_drift(rec: &Recorder, h: &imupose_threespace::driver::DriverHandle) {
    rec.wait_for(
        "8 s of samples from every sensor",
        Duration::from_secs(60),
        |r| {
            let Some(t0) = r.samples.iter().map(|s| s.sample.time_s).reduce(f64::min) else {
                return false;
            };
            SensorId::ALL.iter().all(|&role| {
                let mine = r
                    .samples
                    .iter()
                    .filter(|s| s.sample.sensor == role && s.sample.time_s >= t0 + 1.7);
                let (n, last) = mine.fold((0, t0), |(n, l), s| (n + 1, s.sample.time_s.max(l)));
                n >= 320 && last >= t0 + 8.0
            })
        },
    );
    wait_until(
        "every clock estimate settled",
        Duration::from_secs(60),
        || h.all_counters().iter().all(|(_, c)| c.clock_settled),
    );
}

/// A dongle with three sensors whose clocks drift by +100, −100 and 0 ppm, with
/// wireless-style bursty delivery (`--jitter`).
#[test]
fn drifting_clocks_align_within_1ms() {
    let dir = temp_dir("drift");
    let link = dir.join("dongle");
    let log = dir.join("sent.csv");
    let emu = EmulatorProcess::spawn(
        &link,
        &[
            "--dongle",
            "--sensors",
            "tibia,thigh,back",
            "--clock-drift-ppm",
            "100,-100,0",
            "--jitter",
            "--sent-log",
            log.to_str().unwrap(),
            "--duration",
            "30",
        ],
    )
    .expect("emulator");
    let rec = Recorder::default();
    let h = Driver::start(imupose_e2e::pty::dongle_of_three(&link), rec.clone()).expect("driver");
    wait_for_settled_drift(&rec, &h);
    let counters = h.all_counters();
    h.stop();
    emu.terminate().expect("emulator exits");
    let sent = read_sent_log(&log).expect("sent-log");
    check_alignment("drift-dongle", &rec.snapshot(), &sent);
    check_drift("drift-dongle", &counters, 80.0);
}

/// Three wired sensors (three emulator processes, three ports) drifting by +100, −100 and
/// 0 ppm: the alignment holds across ports too.
#[test]
fn drifting_clocks_on_three_ports_align_within_1ms() {
    let dir = temp_dir("drift-wired");
    let mut emus = Vec::new();
    let mut logs = Vec::new();
    let mut wired = Vec::new();
    for (role, ppm) in SensorId::ALL.into_iter().zip(["100", "-100", "0"]) {
        let link = dir.join(role.as_str());
        let log = dir.join(format!("sent-{role}.csv"));
        emus.push(
            EmulatorProcess::spawn(
                &link,
                &[
                    "--sensors",
                    role.as_str(),
                    "--clock-drift-ppm",
                    ppm,
                    "--sent-log",
                    log.to_str().unwrap(),
                    "--duration",
                    "30",
                ],
            )
            .expect("emulator"),
        );
        logs.push(log);
        wired.push(WiredSensor {
            role,
            port: link,
            serial: None,
        });
    }
    let rec = Recorder::default();
    let h = Driver::start(
        DriverConfig {
            wired,
            ..imupose_e2e::pty::driver_defaults()
        },
        rec.clone(),
    )
    .expect("driver");
    wait_for_settled_drift(&rec, &h);
    let counters = h.all_counters();
    h.stop();
    let mut sent = Vec::new();
    for (e, l) in emus.into_iter().zip(&logs) {
        e.terminate().expect("emulator exits");
        sent.extend(read_sent_log(l).expect("sent-log"));
    }
    check_alignment("drift-wired", &rec.snapshot(), &sent);
    check_drift("drift-wired", &counters, 50.0);
}

/// Sensors found by serial number, and one configured sensor that is not there: the two
/// present stream (each routed to its own role), the absent one is reported, not fatal.
#[test]
fn dongle_matches_by_serial_and_survives_a_missing_sensor() {
    let dir = temp_dir("missing");
    let link = dir.join("dongle");
    let log = dir.join("sent.csv");
    // Paired: thigh at lid 0, tibia at lid 1 (the order given); nothing at lid 2.
    let emu = EmulatorProcess::spawn(
        &link,
        &[
            "--dongle",
            "--sensors",
            "thigh,tibia",
            "--sent-log",
            log.to_str().unwrap(),
            "--duration",
            "30",
        ],
    )
    .expect("emulator");
    let rec = Recorder::default();
    let serial = |role| match role {
        // The emulator's serial numbers (crates/imupose/src/cmd/emulate.rs).
        SensorId::Tibia => 0x1000_0A01,
        SensorId::Thigh => 0x1000_0A02,
        SensorId::Back => 0x1000_0A03,
    };
    let h = Driver::start(
        DriverConfig {
            dongles: vec![DongleConfig {
                port: link.clone(),
                sensors: vec![
                    DongleSensor {
                        role: SensorId::Tibia,
                        matcher: SensorMatch::Serial(serial(SensorId::Tibia)),
                    },
                    DongleSensor {
                        role: SensorId::Thigh,
                        matcher: SensorMatch::Serial(serial(SensorId::Thigh)),
                    },
                    DongleSensor {
                        role: SensorId::Back,
                        matcher: SensorMatch::LogicalId(2),
                    },
                ],
            }],
            ..imupose_e2e::pty::driver_defaults()
        },
        rec.clone(),
    )
    .expect("driver");
    // 1.5 s on a quiet machine: both present sensors streamed 200 samples and the
    // missing one was reported.
    rec.wait_for(
        "two sensors streaming, one missing",
        Duration::from_secs(60),
        |r| {
            r.count(SensorId::Tibia) >= 200
                && r.count(SensorId::Thigh) >= 200
                && r.events
                    .iter()
                    .any(|(_, e)| matches!(e, DriverEvent::SensorMissing { .. }))
        },
    );
    let counters = h.all_counters();
    h.stop();
    emu.terminate().expect("emulator exits");
    let r = rec.snapshot();
    let sent = read_sent_log(&log).expect("sent-log");
    for (_, e) in &r.events {
        eprintln!("{e:?}");
    }
    let lid_of = |role: SensorId| {
        r.events.iter().find_map(|(_, e)| match e {
            DriverEvent::Connected {
                role: r,
                lid,
                serial: s,
                ..
            } if *r == role => {
                assert_eq!(*s, serial(role));
                *lid
            }
            _ => None,
        })
    };
    assert_eq!(lid_of(SensorId::Thigh), Some(0));
    assert_eq!(lid_of(SensorId::Tibia), Some(1));
    assert!(r.events.iter().any(|(_, e)| matches!(
        e,
        DriverEvent::SensorMissing {
            role: SensorId::Back,
            lid: Some(2),
            ..
        }
    )));
    let idx: HashMap<(String, u32), &SentFrame> = sent
        .iter()
        .map(|f| ((f.sensor.clone(), f.timestamp_us), f))
        .collect();
    for role in [SensorId::Tibia, SensorId::Thigh] {
        let mine: Vec<_> = r
            .samples
            .iter()
            .filter(|s| s.sample.sensor == role)
            .collect();
        assert!(mine.len() >= 200, "{role}: {} samples", mine.len());
        for s in mine {
            let f = idx
                .get(&(role.as_str().to_string(), s.sensor_time_us as u32))
                .expect("sent by this sensor");
            assert_eq!(Some(s.sample.gyro[0] as f32), f.gyro.map(|g| g[0]));
        }
    }
    assert!(r.samples.iter().all(|s| s.sample.sensor != SensorId::Back));
    assert!(
        !r.events.iter().any(|(_, e)| matches!(
            e,
            DriverEvent::SensorResumed { .. } | DriverEvent::SensorSilent { .. }
        )),
        "the missing sensor never streamed, the others never stopped"
    );
    for (role, c) in counters {
        assert_eq!(c.streaming, role != SensorId::Back, "{role}: {c:?}");
        assert_eq!(c.reconnects, 0, "{role}: {c:?}");
    }
}

/// A dongle configured as a wired sensor, and a wired sensor configured as a dongle: both
/// are refused with a clear reason and retried, never streamed.
#[test]
fn wrong_device_kind_is_refused_and_retried() {
    let dir = temp_dir("kind");
    let dongle_link = dir.join("dongle");
    let wired_link = dir.join("wired");
    let _d =
        EmulatorProcess::spawn(&dongle_link, &["--dongle", "--duration", "30"]).expect("emulator");
    let _w = EmulatorProcess::spawn(&wired_link, &["--sensors", "back", "--duration", "30"])
        .expect("emulator");
    let rec = Recorder::default();
    let h = Driver::start(
        DriverConfig {
            wired: vec![WiredSensor {
                role: SensorId::Tibia,
                port: dongle_link.clone(),
                serial: None,
            }],
            dongles: vec![DongleConfig {
                port: wired_link.clone(),
                sensors: vec![DongleSensor {
                    role: SensorId::Back,
                    matcher: SensorMatch::LogicalId(0),
                }],
            }],
            ..imupose_e2e::pty::driver_defaults()
        },
        rec.clone(),
    )
    .expect("driver");
    // Until both ports were refused for their kind (1.2 s on a quiet machine), and for as
    // long again: nothing may stream meanwhile.
    let t0 = Instant::now();
    rec.wait_for("both ports refused", Duration::from_secs(60), |r| {
        let refused = |port: &std::path::Path| {
            r.events
                .iter()
                .any(|(_, e)| matches!(e, DriverEvent::ConnectFailed { port: p, .. } if p == port))
        };
        refused(&dongle_link) && refused(&wired_link)
    });
    std::thread::sleep(t0.elapsed()); // a window in which nothing must stream
    let counters = h.all_counters();
    h.stop();
    let r = rec.snapshot();
    assert!(r.samples.is_empty());
    let failed = |port: &std::path::Path, what: &str| {
        r.events.iter().any(|(_, e)| {
            matches!(e, DriverEvent::ConnectFailed { port: p, error, .. }
                if p == port && error.contains(what))
        })
    };
    assert!(failed(&dongle_link, "dongle"), "{:?}", r.events);
    assert!(failed(&wired_link, "expected DNG"), "{:?}", r.events);
    for (role, c) in counters {
        assert!(c.port_connect_failures >= 1, "{role}: {c:?}");
        assert!(!c.streaming);
    }
}

/// Issue 26 item 5: a dongle unplugged for 2 s, ten times. The driver waits for the port's
/// node to reappear (inotify) instead of backing off, so every replug streams again within
/// the connect sequence's time of the node's return; with the old back-off (0.1 → 1.6 s)
/// the port was reopened up to 1.1 s late. Prints the median and worst time from the node
/// reappearing to the first frame read (docs/sensor-timing.md §7); fails if any replug
/// takes longer than 0.8 s (four times the 0.2 s target: a loaded CI host).
#[test]
fn a_replugged_dongle_is_read_again_at_once() {
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::{Arc, Mutex};
    let dir = temp_dir("replug-fast");
    let link = dir.join("port");
    let emu = EmulatorProcess::spawn(
        &link,
        &[
            "--dongle",
            "--sensors",
            "tibia,thigh,back",
            "--disconnect-after",
            "0.5",
            "--reconnect-after",
            "2",
            "--duration",
            "60",
        ],
    )
    .expect("emulator");
    // The node's appearances, seen by polling every millisecond.
    let appeared: Arc<Mutex<Vec<Instant>>> = Arc::default();
    let done = Arc::new(AtomicBool::new(false));
    let watcher = {
        let (appeared, done, link) = (appeared.clone(), done.clone(), link.clone());
        std::thread::spawn(move || {
            let mut was = true;
            while !done.load(Ordering::Relaxed) {
                let is = std::fs::metadata(&link).is_ok();
                if is && !was {
                    appeared.lock().unwrap().push(Instant::now());
                }
                was = is;
                std::thread::sleep(Duration::from_millis(1));
            }
        })
    };
    let cfg = imupose_e2e::pty::dongle_of_three(&link);
    let rec = Recorder::default();
    let h = Driver::start(cfg, rec.clone()).expect("driver");
    let replugs = 10;
    wait_until("ten replugs", Duration::from_secs(50), || {
        let a = appeared.lock().unwrap();
        a.len() >= replugs
            && a.last()
                .is_some_and(|t| t.elapsed() > Duration::from_millis(1000))
    });
    h.stop();
    done.store(true, Ordering::Relaxed);
    watcher.join().unwrap();
    emu.terminate().expect("emulator exits");
    let r = rec.snapshot();
    let appeared = appeared.lock().unwrap().clone();
    let mut to_frame = Vec::new();
    let mut to_connected = Vec::new();
    for &a in &appeared {
        let first = r
            .samples
            .iter()
            .map(|s| s.arrival)
            .filter(|&t| t > a)
            .min()
            .expect("frames after every replug");
        let connected = r
            .events
            .iter()
            .filter(|(t, e)| *t > a && matches!(e, DriverEvent::Connected { .. }))
            .map(|(t, _)| *t)
            .min()
            .expect("connected after every replug");
        to_frame.push(first - a);
        to_connected.push(connected - a);
    }
    let median = |v: &mut Vec<Duration>| {
        v.sort();
        v[v.len() / 2]
    };
    let worst = to_frame.iter().max().copied().unwrap();
    eprintln!(
        "replug: {} replugs; node back → connected: median {:?}; node back → first frame: median {:?}, worst {worst:?}; all {to_frame:?}",
        appeared.len(),
        median(&mut to_connected),
        median(&mut to_frame.clone()),
    );
    assert!(appeared.len() >= replugs);
    assert!(
        worst < Duration::from_millis(800),
        "a replugged port read again only after {worst:?}: {to_frame:?}"
    );
}

/// The fallbacks of the copies guard (bad input → degraded but alive): behind one dongle,
/// the thigh's firmware refuses 0x25 as a slot (`--refuse-slot`) and the back's fills 0x25
/// from another sample than 0x26/0x27 (`--copies-apart`). Both stream with the 2-slot set
/// and the neighbour test, each says why once, the tibia keeps the copies, and every sample
/// of the three is a frame that was sent (0x26/0x27's values).
#[test]
fn sensors_without_usable_copies_fall_back_to_the_neighbour_test() {
    let dir = temp_dir("fallback");
    let link = dir.join("dongle");
    let log = dir.join("sent.csv");
    let emu = EmulatorProcess::spawn(
        &link,
        &[
            "--dongle",
            "--sensors",
            "tibia,thigh,back",
            "--refuse-slot",
            "thigh:0x25",
            "--copies-apart",
            "back",
            "--sent-log",
            log.to_str().unwrap(),
            "--duration",
            "30",
        ],
    )
    .expect("emulator");
    let rec = Recorder::default();
    let h = Driver::start(imupose_e2e::pty::dongle_of_three(&link), rec.clone()).expect("driver");
    rec.wait_for(
        "every sensor to deliver 600 samples",
        Duration::from_secs(40),
        |r| SensorId::ALL.iter().all(|&role| r.count(role) >= 600),
    );
    let counters: HashMap<SensorId, _> = h.all_counters().into_iter().collect();
    h.stop();
    emu.terminate().expect("emulator exits");
    let rec = rec.snapshot();
    let sent = read_sent_log(&log).expect("sent-log");
    let fallbacks: Vec<(SensorId, &String)> = rec
        .events
        .iter()
        .filter_map(|(_, e)| match e {
            DriverEvent::GuardFallback { role, reason } => Some((*role, reason)),
            _ => None,
        })
        .collect();
    eprintln!("fallbacks: {fallbacks:?}");
    for (role, c) in &counters {
        eprintln!("fallback {role}: {c:?}");
        assert_eq!(c.reconnects, 0, "{role}: alive, no reconnect");
    }
    let tibia = &counters[&SensorId::Tibia];
    assert_eq!(tibia.guard, Some(Guard::Copies));
    assert_eq!(tibia.copies_rejects, 0);
    let thigh = &counters[&SensorId::Thigh];
    assert_eq!(thigh.guard, Some(Guard::Neighbours));
    assert_eq!(thigh.copies_rejects, 0, "never streamed 0x25");
    let back = &counters[&SensorId::Back];
    assert_eq!(back.guard, Some(Guard::Neighbours));
    // Decided as soon as more than 10 frames came apart.
    assert!(
        (11..=20).contains(&back.copies_rejects),
        "{}",
        back.copies_rejects
    );
    assert_eq!(fallbacks.len(), 2, "once each: {fallbacks:?}");
    assert!(
        fallbacks
            .iter()
            .any(|(r, why)| *r == SensorId::Thigh && why.contains("refused"))
    );
    assert!(
        fallbacks
            .iter()
            .any(|(r, why)| *r == SensorId::Back && why.contains("different samples"))
    );
    // Every sample is 0x26/0x27 of a frame sent with its timestamp; the compass only where
    // the copies guard it.
    for s in &rec.samples {
        let role = s.sample.sensor;
        let f = sent
            .iter()
            .find(|f| f.sensor == role.as_str() && f.timestamp_us == s.sensor_time_us as u32)
            .unwrap_or_else(|| panic!("{role}: no frame sent for {s:?}"));
        let (g, a) = (f.gyro.unwrap(), f.accel_g.unwrap());
        for i in 0..3 {
            assert_eq!(s.sample.gyro[i] as f32, g[i], "{role}: {s:?}");
            assert_eq!(
                (s.sample.accel[i] / STANDARD_GRAVITY) as f32,
                a[i],
                "{role}: {s:?}"
            );
        }
        assert_eq!(s.sample.mag.is_some(), role == SensorId::Tibia, "{s:?}");
    }
    for role in SensorId::ALL {
        assert_eq!(
            counters[&role].jump_rejects, 0,
            "{role}: no genuine frame refused"
        );
    }
}
