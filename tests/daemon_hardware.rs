//! `imupose run` with hardware sources, against `imupose emulate` behind pseudo-terminals:
//! the real 3-Space driver, estimator, stream and recorder, end to end.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use imupose_e2e::pty::{EmulatorProcess, read_sent_log};
use imupose_testkit::daemon::{Client, DaemonProc, demo_files};
use imupose_testkit::imupose_bin;
use imupose_testkit::temp_dir;

/// The tests of this file each start several daemons and emulators; run one at a time so
/// that they do not load the machine for each other.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Starts `imupose emulate --link LINK --recording DEMO ARGS...` (the shared fixture: it
/// waits until the emulator prints its link, runs it at real-time priority unless ARGS say
/// otherwise, and kills it on drop).
fn emulate(link: &Path, args: &[&str]) -> EmulatorProcess {
    let (rec, _) = demo_files();
    let rec = rec.display().to_string();
    let mut a = vec!["--recording", rec.as_str()];
    a.extend_from_slice(args);
    EmulatorProcess::spawn(link, &a).expect("spawn emulator")
}

/// A streamed sample: (seq, time s, angles deg; NaN for `null`, knee fresh).
type Streamed = (u64, f64, [f64; 7], bool);

/// The live stream equals the replay of the daemon's own recording to within this, °:
/// the estimator is fed the values the recording stores (`recording::as_recorded`) and
/// does not depend on how the sensors' samples interleave (`arrival_order.rs`), so only
/// the two outputs' rounding (0.001°) separates them. (Before both: 0.001–0.05°, with rare
/// excursions to 0.7° and 6.9° under load.)
const EXACT_DEG: f64 = 0.01;

fn sample_of(m: &serde_json::Value) -> Streamed {
    let a = m["angles"].as_array().unwrap();
    (
        m["seq"].as_u64().unwrap(),
        m["time_s"].as_f64().unwrap(),
        std::array::from_fn(|i| a[i].as_f64().unwrap_or(f64::NAN)),
        m["joint_fresh"][1] == true,
    )
}

/// `imupose replay --online-knee` of `recording` with `session`: (time s, angles deg).
fn replay(recording: &Path, session: &Path, out: &Path) -> Vec<(f64, [f64; 7])> {
    let st = Command::new(imupose_bin())
        .arg("replay")
        .arg(recording)
        .arg("--session")
        .arg(session)
        .arg("--online-knee")
        .arg("--out")
        .arg(out)
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    imupose_formats::recording::read_angles(out).unwrap()
}

/// `imupose replay --online-knee` (the daemon's own processing) of the daemon's recording
/// with the same session gives the angles the daemon streamed. Returns the largest
/// difference, degrees, outside the time windows `skip` (s, from–to) and inside them.
fn compare_with_replay(
    recording: &Path,
    session: &Path,
    streamed: &[Streamed],
    dir: &Path,
    skip: &[(f64, f64)],
) -> (f64, f64) {
    let replayed = replay(recording, session, &dir.join("replayed.csv"));
    let by_time: std::collections::HashMap<i64, [f64; 7]> = replayed
        .iter()
        .map(|(t, a)| ((t / 0.005).round() as i64, *a))
        .collect();
    // Frames near the end of the recording are left out: the last samples the daemon saw
    // may not have reached the file before SIGTERM, and a model refinement (the online knee
    // axis) that one side reached there and the other not would make them differ.
    let rec = imupose_formats::recording::Recording::read_csv(recording).unwrap();
    let last_recorded = rec.samples.last().unwrap().time_s;
    // The sensors stream their compass (slot 0x25) and the recording keeps it: the Earth's
    // field of the emulator, tens of µT.
    let with_mag = rec
        .samples
        .iter()
        .filter(|s| {
            s.mag.is_some_and(|m| {
                (5.0..200.0).contains(&m.iter().map(|v| v * v).sum::<f64>().sqrt())
            })
        })
        .count();
    assert!(
        with_mag * 10 >= rec.samples.len() * 9,
        "{}: {with_mag} of {} samples carry a compass reading",
        recording.display(),
        rec.samples.len()
    );
    // The first 2 s after every sensor is fresh are left out too: the live start (sensors
    // connecting one after the other, the timestamp gates anchoring) is not what a replay of
    // the file sees, and the filters take a moment to forget it.
    let from = streamed.first().map_or(0.0, |s| s.1) + 2.0;
    let streamed: Vec<&Streamed> = streamed
        .iter()
        .filter(|s| s.1 < last_recorded - 1.0 && s.1 >= from)
        .collect();
    let mut worst: f64 = 0.0;
    let mut worst_skipped: f64 = 0.0;
    let mut at = (0.0, 0);
    let mut matched = 0;
    for (_, t, a, _) in streamed.iter().copied() {
        if let Some(r) = by_time.get(&((t / 0.005).round() as i64)) {
            matched += 1;
            let skipped = skip.iter().any(|(from, to)| (*from..=*to).contains(t));
            for i in 0..7 {
                // A joint the stream sends as `null` (stale for 1 s, docs/stream.md) is held
                // in replay's CSV by design: nothing to compare.
                if a[i].is_nan() {
                    continue;
                }
                let d = (a[i] - r[i]).abs();
                // A value on the stream only (NaN in the replay) counts as infinitely far.
                let d = if d.is_nan() { f64::INFINITY } else { d };
                if !(a[i].is_finite() || r[i].is_finite()) {
                    continue;
                }
                if skipped {
                    worst_skipped = worst_skipped.max(d);
                } else if d > worst {
                    worst = d;
                    at = (*t, i);
                }
            }
        }
    }
    if worst >= EXACT_DEG {
        eprintln!(
            "{}: largest difference {worst:.3} deg at t = {:.3} s, angle {} (stream from {:.3} s)",
            dir.display(),
            at.0,
            at.1,
            streamed.first().map_or(0.0, |s| s.1)
        );
    }
    assert!(
        matched as f64 > 0.95 * streamed.len() as f64,
        "{matched} of {}",
        streamed.len()
    );
    (worst, worst_skipped)
}

// ---------------------------------------------------------------------------------------
// The matrix: wired × dongle × {grid, sample} × {clean, lossy, corrupt, drift, unplug}.

#[derive(Clone, Copy, Debug, PartialEq)]
enum Link {
    Wired,
    Dongle,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Fault {
    Clean,
    /// 2 % loss, 3 ms jitter, bursts of up to 4.
    Lossy,
    /// 1e-3 per byte.
    Corrupt,
    /// ±100 ppm.
    Drift,
    /// The thigh (wired) or the dongle unplugged at 5 s for 1 s.
    Unplug,
}

#[derive(Clone, Copy, Debug)]
struct Cell {
    link: Link,
    stamps: &'static str,
    fault: Fault,
}

impl Cell {
    fn name(&self) -> String {
        format!("{:?}-{}-{:?}", self.link, self.stamps, self.fault).to_lowercase()
    }
}

/// What one cell measured.
#[derive(Debug, Default)]
struct CellResult {
    /// Per sensor: (sent, intact sent, accepted, wrong) over the matched span.
    per_sensor: Vec<(String, usize, usize, usize, usize)>,
    worst_angle_deg: f64,
    peak_stream_deg: f64,
    peak_replay_deg: f64,
    frames: usize,
    /// Every stale run: (session time of its first frame, s; frames).
    stale_runs: Vec<(f64, usize)>,
    /// The stale runs no fault of the cell explains (late delivery by the loaded host).
    late_runs: Vec<(f64, usize)>,
    /// Largest difference from the replay inside the windows of `late_runs`, degrees
    /// (`worst_angle_deg` is outside them).
    worst_in_late_deg: f64,
    status: serde_json::Value,
}

const NAMES: [&str; 3] = ["tibia", "thigh", "back"];

/// After a late-delivery stale run the live filters have coasted where the replay had
/// data; the window compared loosely ([`LATE_IN_DEG`]) ends this long after the run, s.
const LATE_SETTLE_S: f64 = 2.0;
/// Outside the late runs' windows a cell with late delivery still agrees with its replay
/// within this, degrees: what the coasting leaves in the slow states (the coupling gain's
/// online fit) does not vanish at once. Measured with the daemon stopped 120–250 ms about
/// once a second (`tests/support/stall-daemon.sh`, docs/testing.md): up to 2.3° outside
/// 1 s windows; with 2 s windows 0.001–1.36° outside and up to 8.6° inside (two runs).
const LATE_DEG: f64 = 2.0;
/// See [`LATE_DEG`]: the coast itself, a fraction of a second of extrapolated motion.
const LATE_IN_DEG: f64 = 10.0;

/// A stale run at least this long (0.5 s of frames) is an unplug: the cells' unplug lasts
/// 1 s plus the reconnect. Late delivery under load gives runs of a few frames.
const UNPLUG_RUN_FRAMES: usize = 100;

/// The stale runs of `stale` (one flag per streamed frame) as index ranges.
fn runs(stale: &[bool]) -> Vec<(usize, usize)> {
    let mut out: Vec<(usize, usize)> = Vec::new();
    for (i, &s) in stale.iter().enumerate() {
        match out.last_mut() {
            Some(r) if s && r.1 == i => r.1 = i + 1,
            _ if s => out.push((i, i + 1)),
            _ => {}
        }
    }
    out
}

/// The stale runs that an unplug does not explain: those shorter than
/// [`UNPLUG_RUN_FRAMES`]. (Without late delivery an unplug cell streams one stale run,
/// 312–325 frames in the four cells, and no flicker around it; under a stall a short run
/// may follow the reconnect closely, and it is late delivery too.)
fn late_runs(stale: &[bool]) -> Vec<(usize, usize)> {
    runs(stale)
        .into_iter()
        .filter(|(a, b)| b - a < UNPLUG_RUN_FRAMES)
        .collect()
}

/// Index ranges as (time of their first frame in `got`, s; length, frames).
fn timed(runs: Vec<(usize, usize)>, got: &[Streamed]) -> Vec<(f64, usize)> {
    runs.into_iter().map(|(a, b)| (got[a].1, b - a)).collect()
}

#[test]
fn late_delivery_is_told_from_an_unplug_by_its_runs() {
    let late_frames =
        |stale: &[bool]| -> usize { late_runs(stale).iter().map(|(a, b)| b - a).sum() };
    assert_eq!(
        runs(&[true, true, false, true, false, false, true]),
        [(0, 2), (3, 4), (6, 7)]
    );
    let frames = |runs: &[(usize, usize)], n: usize| {
        let mut v = vec![false; n];
        for &(a, b) in runs {
            v[a..b].fill(true);
        }
        v
    };
    // the unplug alone: no late delivery
    assert_eq!(late_frames(&frames(&[(500, 812)], 1500)), 0);
    // blips before the unplug, right after its reconnect and well after it: late delivery
    assert_eq!(
        late_frames(&frames(
            &[(300, 303), (500, 812), (820, 833), (1200, 1202)],
            1500
        )),
        18
    );
    // no unplug at all: every short run counts; a long one alone does not
    assert_eq!(late_frames(&frames(&[(10, 11), (40, 44)], 300)), 5);
    assert_eq!(late_frames(&frames(&[(10, 200)], 300)), 0);
    assert_eq!(late_frames(&[]), 0);
}

/// Emulator arguments of sensor `k` (`sensors` = its `--sensors` list).
fn emulator_args(cell: &Cell, sensors: &str, k: usize, log: &Path) -> Vec<String> {
    let mut a: Vec<String> = vec![
        "--sensors".into(),
        sensors.into(),
        "--timestamps".into(),
        cell.stamps.into(),
        "--sent-log".into(),
        log.display().to_string(),
        "--seed".into(),
        (11 + k).to_string(),
        // The emulated sensors must not stall when the CI machine is busy: hardware does
        // not (the daemon's own threads run at its configured priority).
        "--realtime".into(),
        "20".into(),
    ];
    if cell.link == Link::Dongle {
        a.push("--dongle".into());
    }
    let mut push = |v: &[&str]| a.extend(v.iter().map(|s| s.to_string()));
    match cell.fault {
        Fault::Clean => {}
        Fault::Lossy => push(&["--drop-rate", "0.02", "--jitter-ms", "3", "--burst", "4"]),
        Fault::Corrupt => push(&["--corrupt-rate", "0.001"]),
        Fault::Drift => match cell.link {
            Link::Dongle => push(&["--clock-drift-ppm", "100,-100,50"]),
            Link::Wired => push(&["--clock-drift-ppm", ["100", "-100", "50"][k]]),
        },
        Fault::Unplug => {
            if cell.link == Link::Dongle || k == 1 {
                push(&["--disconnect-after", "5", "--reconnect-after", "1"]);
            }
        }
    }
    a
}

/// Runs one cell end to end and checks it; returns the measurements.
fn run_cell(cell: Cell, replay_of_demo: &[(f64, [f64; 7])]) -> CellResult {
    let name = cell.name();
    let d = temp_dir(&format!("matrix-{name}"));
    let (rec, session) = demo_files();
    let t_emu = Instant::now();
    let mut emus = Vec::new();
    let mut logs = Vec::new();
    let mut sources = String::new();
    match cell.link {
        Link::Dongle => {
            let link = d.join("dongle");
            let log = d.join("sent.csv");
            let args = emulator_args(&cell, "tibia,thigh,back", 0, &log);
            let args: Vec<&str> = args.iter().map(String::as_str).collect();
            emus.push(emulate(&link, &args));
            logs.push(log);
            sources = format!(
                "[sensors]\nstream_interval_us = 10000\n[[dongle]]\nport = {:?}\nsensors = {{ tibia = 0, thigh = 1, back = 2 }}\n",
                link.display().to_string()
            );
        }
        Link::Wired => {
            for (k, n) in NAMES.iter().enumerate() {
                let link = d.join(n);
                let log = d.join(format!("sent-{n}.csv"));
                let args = emulator_args(&cell, n, k, &log);
                let args: Vec<&str> = args.iter().map(String::as_str).collect();
                emus.push(emulate(&link, &args));
                logs.push(log);
                sources.push_str(&format!(
                    "[[sensor]]\nname = \"{n}\"\nport = {:?}\n",
                    link.display().to_string()
                ));
            }
        }
    }
    let _ = rec;
    let cfg = d.join("imupose.toml");
    std::fs::write(
        &cfg,
        format!(
            "session = {:?}\n[serve]\ntcp = \"127.0.0.1:0\"\n[record]\ndir = \"recs\"\n{sources}",
            session.display().to_string()
        ),
    )
    .unwrap();
    let t_daemon = Instant::now();
    let mut daemon = DaemonProc::spawn(&cfg, &[]);
    // Emulator time (its track's time) = daemon session time + this offset (±0.1 s).
    let offset_s = t_daemon.duration_since(t_emu).as_secs_f64();
    let mut c = Client::connect(daemon.addr, None);
    assert_eq!(c.msg()["type"], "hello");
    let mut got: Vec<Streamed> = Vec::new();
    let mut status = serde_json::Value::Null;
    let mut warnings = Vec::new();
    let mut started = false;
    let mut stale = Vec::new();
    // Until the emulators' tracks reach 9.6 s (two squats; the unplug cells lose the
    // first one), from the first frame with every sensor fresh.
    while t_emu.elapsed() < Duration::from_secs_f64(9.6) {
        assert!(
            t_emu.elapsed() < Duration::from_secs(30),
            "{name}: no stream"
        );
        let m = c.msg();
        match m["type"].as_str() {
            Some("gap") => panic!("{name}: a reading client must not lag: {m}"),
            Some("status") => status = m,
            Some("warning") => warnings.push(m["message"].to_string()),
            Some("sample") => {
                let all_fresh = m["sensor_fresh"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .all(|v| v == true);
                started |= all_fresh;
                if started {
                    got.push(sample_of(&m));
                    stale.push(!all_fresh);
                }
            }
            _ => {}
        }
    }
    assert!(got.len() > 400, "{name}: only {} frames", got.len());
    // seq without gaps, also across a dongle unplug: the first sample after a total
    // outage completes all of its grid points at once, and none may be lost.
    for w in got.windows(2) {
        assert_eq!(
            w[1].0,
            w[0].0 + 1,
            "{name}: seq gap at session time {:.3} s",
            w[0].1
        );
    }
    daemon.signal("TERM");
    let (code, _) = daemon.wait_exit(Duration::from_secs(10));
    assert_eq!(code, Some(0), "{name}: {:?}", daemon.drain_log());
    // SIGTERM to all first (they flush their sent-logs), then wait for each.
    for e in &emus {
        let _ = Command::new("kill")
            .arg("-TERM")
            .arg(e.id().to_string())
            .status();
    }
    for e in &mut emus {
        let _ = e.wait_timeout(Duration::from_secs(10));
    }
    let files: Vec<_> = std::fs::read_dir(d.join("recs"))
        .unwrap()
        .map(|e| e.unwrap().path())
        // the recordings (beside them: the archive's index, docs/archive.md)
        .filter(|p| p.extension().is_some_and(|x| x == "csv"))
        .collect();
    assert_eq!(files.len(), 1, "{name}");
    let recording = imupose_formats::recording::Recording::read_csv(&files[0]).unwrap();
    let mut sent = Vec::new();
    for l in &logs {
        sent.extend(read_sent_log(l).unwrap());
    }
    let mut res = CellResult {
        frames: got.len(),
        stale_runs: timed(runs(&stale), &got),
        late_runs: if cell.fault == Fault::Unplug {
            timed(late_runs(&stale), &got)
        } else {
            // (no other fault makes a sensor stale: every run is late delivery)
            timed(runs(&stale), &got)
        },
        status,
        ..Default::default()
    };
    for id in imupose_pipeline::types::SensorId::ALL {
        let n = id.name();
        let mine: Vec<&imupose_e2e::pty::SentFrame> = sent
            .iter()
            .filter(|s| s.sensor == n && !s.dropped)
            .collect();
        let recd: Vec<_> = recording
            .samples
            .iter()
            .filter(|s| s.sensor == id)
            .collect();
        assert!(recd.len() > 200, "{name}: {n}: {} recorded", recd.len());
        // Each recorded sample is one the emulator sent (to the recording's precision:
        // gyro 1e-6 rad/s, accel 1e-5 m/s²), in order.
        let same = |r: &imupose_pipeline::types::ImuSample, s: &imupose_e2e::pty::SentFrame| {
            let (g, a) = (s.gyro.unwrap(), s.accel_g.unwrap());
            (0..3).all(|i| {
                (r.gyro[i] - f64::from(g[i])).abs() <= 6e-7
                    && (r.accel[i] - f64::from(a[i]) * 9.80665).abs() <= 6e-6
            })
        };
        let (mut at, mut wrong) = (0usize, 0usize);
        let (mut first, mut last) = (None, 0usize);
        for r in &recd {
            match (at..mine.len().min(at + 2000)).find(|&j| same(r, mine[j])) {
                Some(j) => {
                    first.get_or_insert(j);
                    last = j;
                    at = j + 1;
                }
                None => wrong += 1,
            }
        }
        let first = first.unwrap_or(0);
        let span = &mine[first..=last];
        // Frames written in the last 50 ms before an unplug die in the closed pty's buffer,
        // as bytes in flight die with a real cable: not counted as sent.
        let all: Vec<&imupose_e2e::pty::SentFrame> =
            sent.iter().filter(|s| s.sensor == n).collect();
        let outages: Vec<f64> = all
            .windows(2)
            .filter(|w| !w[0].dropped && w[1].dropped)
            .map(|w| w[1].wall_s)
            .collect();
        let in_flight = |s: &&&imupose_e2e::pty::SentFrame| {
            cell.fault == Fault::Unplug
                && outages
                    .iter()
                    .any(|&o| s.wall_s <= o && o - s.wall_s < 0.05)
        };
        let intact = span
            .iter()
            .filter(|s| !s.corrupted && !in_flight(s))
            .count();
        res.per_sensor
            .push((n.to_string(), span.len(), intact, recd.len() - wrong, wrong));
    }
    // A late run's frames, and the filters' settling after it, are compared loosely.
    let windows: Vec<(f64, f64)> = res
        .late_runs
        .iter()
        .map(|&(t0, n)| (t0 - 0.01, t0 + n as f64 * 0.005 + LATE_SETTLE_S))
        .collect();
    (res.worst_angle_deg, res.worst_in_late_deg) =
        compare_with_replay(&files[0], &session, &got, &d, &windows);
    // The squat: the replay of the emulated recording peaks at t* (emulator time) inside the
    // session (away from its ends and, for the unplug cells, from the outage); the stream's
    // knee (fresh frames) must peak within 5° of it within ±1 s of t*.
    // The offset between the daemon's clock and the emulator's track from the spawn
    // instants is only approximate (a busy machine delays a process start): refine it by
    // the lag (±2 s) that best aligns the streamed knee with the replay's.
    let replay_at = |t: f64| {
        let k = replay_of_demo.partition_point(|(rt, _)| *rt < t);
        replay_of_demo.get(k).map(|(_, a)| a[3])
    };
    let mut best = (f64::INFINITY, 0.0);
    for j in -40..=40 {
        let lag = f64::from(j) * 0.05;
        let (mut sum, mut n) = (0.0, 0u32);
        for s in got.iter().filter(|s| s.3 && s.2[3].is_finite()).step_by(10) {
            if let Some(r) = replay_at(s.1 + offset_s + lag).filter(|r| r.is_finite()) {
                sum += (s.2[3] - r).abs();
                n += 1;
            }
        }
        if n > 50 && sum / f64::from(n) < best.0 {
            best = (sum / f64::from(n), lag);
        }
    }
    let offset_s = offset_s + best.1;
    let (s0, s1) = (
        got[0].1 + offset_s + 1.0,
        got.last().unwrap().1 + offset_s - 1.0,
    );
    let usable = |t: f64| t > s0 && t < s1 && !(cell.fault == Fault::Unplug && t < 7.5);
    let (t_star, peak) = replay_of_demo
        .iter()
        .filter(|(t, a)| usable(*t) && a[3].is_finite())
        .map(|(t, a)| (*t, a[3]))
        .fold(
            (0.0, f64::NEG_INFINITY),
            |b, x| if x.1 > b.1 { x } else { b },
        );
    assert!(
        peak > 40.0,
        "{name}: a squat inside the session ({peak} deg)"
    );
    let stream_peak = got
        .iter()
        .filter(|s| s.3 && (s.1 + offset_s - t_star).abs() <= 1.0)
        .map(|s| s.2[3])
        .fold(f64::NEG_INFINITY, f64::max);
    res.peak_stream_deg = stream_peak;
    res.peak_replay_deg = peak;
    if !warnings.is_empty() {
        eprintln!("{name}: warnings: {warnings:?}");
    }
    // IMUPOSE_MATRIX_KEEP=1 keeps each cell's directory (recording, logs) for diagnosis.
    if std::env::var_os("IMUPOSE_MATRIX_KEEP").is_none() {
        let _ = std::fs::remove_dir_all(&d);
    }
    res
}

/// Runs every cell (a few at a time, each in its own thread) and checks each: ≥ 98 % of
/// the intact frames the emulator sent accepted, no wrong sample, seq without gaps,
/// angles = `replay --online-knee` of the daemon's recording within [`EXACT_DEG`], the squat's
/// knee peak within 5° of `replay` of the emulated recording.
#[test]
fn matrix_of_links_timestamps_and_faults() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let (rec, session) = demo_files();
    let d = temp_dir("matrix-demo");
    let demo = std::sync::Arc::new(replay(&rec, &session, &d.join("demo-angles.csv")));
    let only = std::env::var("IMUPOSE_MATRIX_CELLS").unwrap_or_default();
    let mut cells = Vec::new();
    for link in [Link::Wired, Link::Dongle] {
        for stamps in ["grid", "sample"] {
            for fault in [
                Fault::Clean,
                Fault::Lossy,
                Fault::Corrupt,
                Fault::Drift,
                Fault::Unplug,
            ] {
                let c = Cell {
                    link,
                    stamps,
                    fault,
                };
                if only.split(',').any(|o| c.name().contains(o)) {
                    cells.push(c);
                }
            }
        }
    }
    let parallel: usize = std::env::var("IMUPOSE_MATRIX_PARALLEL")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(3);
    let queue = std::sync::Arc::new(std::sync::Mutex::new(cells.clone()));
    let results = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
    let workers: Vec<_> = (0..parallel)
        .map(|_| {
            let (queue, results, demo) = (queue.clone(), results.clone(), demo.clone());
            std::thread::spawn(move || {
                loop {
                    let Some(cell) = queue.lock().unwrap().pop() else {
                        break;
                    };
                    let r = std::panic::catch_unwind(|| run_cell(cell, &demo));
                    results.lock().unwrap().push((cell, r));
                }
            })
        })
        .collect();
    for w in workers {
        w.join().unwrap();
    }
    let results = std::mem::take(&mut *results.lock().unwrap());
    let mut failures = Vec::new();
    eprintln!(
        "cell | sensor sent/intact/accepted/wrong ... | angle diff | knee peak stream/replay"
    );
    for (cell, r) in &results {
        let name = cell.name();
        match r {
            Err(e) => {
                let msg = e
                    .downcast_ref::<String>()
                    .cloned()
                    .or_else(|| e.downcast_ref::<&str>().map(|s| s.to_string()))
                    .unwrap_or_default();
                failures.push(format!("{name}: panicked: {msg}"));
            }
            Ok(r) => {
                let per: Vec<String> = r
                    .per_sensor
                    .iter()
                    .map(|(n, s, i, a, w)| {
                        format!(
                            "{n} {s}/{i}/{a}/{w} ({:.2} %)",
                            100.0 * *a as f64 / *i as f64
                        )
                    })
                    .collect();
                eprintln!(
                    "{name} | {} | {:.3} deg | {:.1}/{:.1} deg | {} frames | status frames {} latency {} recording dropped {}",
                    per.join(", "),
                    r.worst_angle_deg,
                    r.peak_stream_deg,
                    r.peak_replay_deg,
                    r.frames,
                    r.status["frames"],
                    r.status["latency_ms"],
                    r.status["recording"]["dropped"],
                );
                // A wrong sample is one no sent frame explains. With corruption injected, the
                // 2.x checksum (a byte sum mod 256) lets a pair of compensating bit flips
                // through, which no 2.x client can refuse: about one frame in a few thousand
                // corrupted ones (driver_stream.rs checks each such sample against the wire
                // bytes). Elsewhere there must be none.
                let allowed = if cell.fault == Fault::Corrupt { 2 } else { 0 };
                for (n, _, intact, acc, wrong) in &r.per_sensor {
                    if *wrong > allowed {
                        failures.push(format!("{name}: {n}: {wrong} wrong samples"));
                    } else if *wrong > 0 {
                        eprintln!("{name}: {n}: {wrong} checksum collision(s) of corrupted frames");
                    }
                    if (*acc as f64) < 0.98 * *intact as f64 {
                        failures.push(format!(
                            "{name}: {n}: accepted {acc} of {intact} intact frames; status {}",
                            r.status["sensors"][n]
                        ));
                    }
                }
                // The stream equals the replay of the daemon's own recording only when every
                // sample reached the estimator within the resampler's 100 ms wait: a port the
                // loaded test machine delays longer leaves its sensor stale live, while the
                // replay (sorted by time) has it fresh. Outside the unplug cells no fault
                // makes a sensor stale (2 % loss never loses 60 ms in a row), so stale frames
                // there mean late delivery; in the unplug cells, so do stale runs shorter than
                // the unplug's (`late_runs`; loop run 5 on `6771b36`: 0.098° at
                // 3.185 s in wired-grid-unplug, where any stale frame used to count as the
                // unplug). Within a late run and for [`LATE_SETTLE_S`] after it the live
                // filters coast where the replay has data ([`LATE_IN_DEG`]); elsewhere the two
                // agree within [`LATE_DEG`], the bound that held everywhere before (which the
                // coast itself exceeded: 2.20° during a 24-frame run at load ≈ 8).
                if cell.fault == Fault::Unplug {
                    eprintln!("{name}: stale runs at s, frames: {:?}", r.stale_runs);
                }
                let late = !r.late_runs.is_empty();
                let tol = if late { LATE_DEG } else { EXACT_DEG };
                if late {
                    eprintln!(
                        "{name}: late delivery (stale runs at s, frames: {:?}): {:.3} deg inside their windows (bound {LATE_IN_DEG}), {:.3} deg outside (bound {tol})",
                        r.late_runs, r.worst_in_late_deg, r.worst_angle_deg
                    );
                }
                if r.worst_angle_deg >= tol || r.worst_in_late_deg >= LATE_IN_DEG {
                    failures.push(format!(
                        "{name}: angles differ from replay by {:.3} deg ({:.3} inside late runs' windows; {} stale frames; runs at s, frames: {:?})",
                        r.worst_angle_deg, r.worst_in_late_deg, r.stale_runs.iter().map(|r| r.1).sum::<usize>(), r.stale_runs
                    ));
                }
                if (r.peak_stream_deg - r.peak_replay_deg).abs() > 5.0 {
                    failures.push(format!(
                        "{name}: knee peak {:.1} deg vs replay's {:.1} deg",
                        r.peak_stream_deg, r.peak_replay_deg
                    ));
                }
            }
        }
    }
    assert_eq!(results.len(), cells.len());
    assert!(failures.is_empty(), "{failures:#?}");
}

#[test]
fn a_sensor_unplugged_and_replugged_mid_session() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let d = temp_dir("hw-replug");
    let (_, session) = demo_files();
    let mut emus = Vec::new();
    let mut sources = String::new();
    for name in ["tibia", "thigh", "back"] {
        let link = d.join(name);
        let extra: &[&str] = if name == "thigh" {
            &["--disconnect-after", "4", "--reconnect-after", "1.5"]
        } else {
            &[]
        };
        let mut args = vec!["--sensors", name];
        args.extend_from_slice(extra);
        emus.push(emulate(&link, &args));
        sources.push_str(&format!(
            "[[sensor]]\nname = \"{name}\"\nport = {:?}\n",
            link.display().to_string()
        ));
    }
    let cfg = d.join("imupose.toml");
    std::fs::write(
        &cfg,
        format!(
            "session = {:?}\n[serve]\ntcp = \"127.0.0.1:0\"\n[record]\ndir = \"recs\"\n{sources}",
            session.display().to_string()
        ),
    )
    .unwrap();
    let mut daemon = DaemonProc::spawn(&cfg, &[]);
    let mut c = Client::connect(daemon.addr, None);
    // phases: all fresh, then thigh stale (knee and hip stale, ankle fresh), then all fresh again
    let mut phase = 0;
    let t = Instant::now();
    // while the thigh is stale: knee and hip stop (velocity 0 after 0.1 s), their angles
    // go null after 1 s, the ankle keeps its numbers; once it is back, fresh within 0.5 s
    let (mut stale_frames, mut nulls, mut back_frames) = (0u32, 0u32, 0u32);
    while phase < 3 {
        assert!(
            t.elapsed() < Duration::from_secs(25),
            "phase {phase} not reached"
        );
        let m = c.next_sample();
        let fresh: Vec<bool> = m["sensor_fresh"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_bool().unwrap())
            .collect();
        let joints: Vec<bool> = m["joint_fresh"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_bool().unwrap())
            .collect();
        match phase {
            0 if fresh == [true, true, true] => phase = 1,
            1 if fresh == [true, false, true] => {
                assert_eq!(joints, [true, false, false], "{m}");
                phase = 2;
            }
            // A short stale run before the unplug (under 0.5 s; the unplug lasts 1.5 s
            // plus the reconnect) is a late delivery of the loaded host, not the unplug:
            // the stream rightly marked it, and the phase starts over.
            2 if fresh == [true, true, true] && stale_frames < 100 && nulls == 0 => {
                eprintln!("a {stale_frames}-frame stale run of the thigh before the unplug");
                stale_frames = 0;
                phase = 1;
            }
            2 if fresh == [true, true, true] => phase = 3,
            _ => {}
        }
        if phase == 2 && !fresh[1] {
            stale_frames += 1;
            assert!(m["angles"][0].is_number(), "{m}");
            if stale_frames > 20 {
                assert!(
                    m["velocities"][3] == 0.0 || m["velocities"][3].is_null(),
                    "{m}"
                );
            }
            if m["angles"][3].is_null() {
                assert!(stale_frames >= 190 && m["angles"][6].is_null(), "{m}");
                nulls += 1;
            }
        }
    }
    assert!(nulls > 0, "{stale_frames} stale frames, none null");
    while c.next_sample()["joint_fresh"][1] != true {
        back_frames += 1;
    }
    assert!(
        back_frames <= 100,
        "{back_frames} frames to re-acquire the knee"
    );
    // the filters recovered: the thigh streams fresh for a good while
    let mut fresh_after = 0;
    for _ in 0..400 {
        if c.next_sample()["sensor_fresh"][1] == true {
            fresh_after += 1;
        }
    }
    assert!(fresh_after > 380, "{fresh_after}");
    daemon.signal("TERM");
    let (code, _) = daemon.wait_exit(Duration::from_secs(5));
    assert_eq!(code, Some(0));
}
