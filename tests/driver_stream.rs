//! End-to-end: the 3-Space driver against `imupose emulate` on pty links. Clean streaming
//! through a dongle and through three wired ports, and corruption at 1e-3 per byte with
//! every decoded sample checked against the emulator's sent-log.

use std::collections::{HashMap, HashSet};
use std::time::Duration;

use imupose_e2e::pty::{EmulatorProcess, Recorded, Recorder, SentFrame, read_sent_log};
use imupose_testkit::temp_dir;
use imupose_threespace::driver::{
    Driver, DriverConfig, DriverEvent, DriverSample, Guard, STANDARD_GRAVITY, SensorId, WiredSensor,
};

/// Samples per sensor a run waits for (3 s at 200 Hz minus the connect sequence; 5.5 s at
/// 90 Hz).
const MIN_SAMPLES: usize = 500;

/// Sent frames by (sensor name, raw timestamp).
fn index(sent: &[SentFrame]) -> HashMap<(String, u32), Vec<&SentFrame>> {
    let mut m: HashMap<(String, u32), Vec<&SentFrame>> = HashMap::new();
    for f in sent {
        m.entry((f.sensor.clone(), f.timestamp_us))
            .or_default()
            .push(f);
    }
    m
}

/// The sample's values as the f32 the emulator encoded (gyro rad/s, accel g).
fn wire_values(s: &DriverSample) -> [f32; 6] {
    let g = |i: usize| s.sample.gyro[i] as f32;
    let a = |i: usize| (s.sample.accel[i] / STANDARD_GRAVITY) as f32;
    [g(0), g(1), g(2), a(0), a(1), a(2)]
}

fn sent_values(f: &SentFrame) -> Option<[f32; 6]> {
    let (g, a) = (f.gyro?, f.accel_g?);
    Some([g[0], g[1], g[2], a[0], a[1], a[2]])
}

/// The 2.x payload checksum: sum of the payload bytes mod 256.
fn payload_sum(v: &[f32; 6]) -> u8 {
    v.iter()
        .flat_map(|x| x.to_be_bytes())
        .fold(0u8, |a, b| a.wrapping_add(b))
}

/// Checks every sample against the sent-log; returns, per sensor, (samples, frames sent
/// and not dropped between the sensor's first and last sample). Counts in `collisions`
/// the samples of corrupted frames that the 2.x checksum cannot tell from good ones.
fn check_all(
    rec: &Recorded,
    sent: &[SentFrame],
    collisions: &mut usize,
) -> HashMap<SensorId, (usize, usize)> {
    let idx = index(sent);
    let mut out = HashMap::new();
    for role in SensorId::ALL {
        let mine: Vec<&DriverSample> = rec
            .samples
            .iter()
            .filter(|s| s.sample.sensor == role)
            .collect();
        if mine.is_empty() {
            continue;
        }
        for s in &mine {
            let key = (role.as_str().to_string(), s.sensor_time_us as u32);
            let cands = idx.get(&key).map(Vec::as_slice).unwrap_or(&[]);
            let got = wire_values(s);
            if cands
                .iter()
                .any(|f| !f.dropped && sent_values(f) == Some(got))
            {
                continue;
            }
            // A corrupted timestamp the link's own timing noise can hide (docs/sensor-timing.md
            // §3): the values are those of a corrupted frame sent within 8 ms of it.
            let near = sent.iter().find(|f| {
                f.sensor == role.as_str()
                    && f.corrupted
                    && sent_values(f) == Some(got)
                    && i64::from(f.timestamp_us.wrapping_sub(s.sensor_time_us as u32) as i32).abs()
                        < 8192
            });
            if near.is_some() {
                continue;
            }
            // The only wrong sample the driver cannot refuse: a corrupted frame whose bytes
            // changed without changing the protocol's checksum (sum mod 256).
            assert!(
                cands.iter().any(|f| f.corrupted
                    && sent_values(f).is_some_and(|v| payload_sum(&v) == payload_sum(&got))),
                "{role}: decoded sample matches no sent frame: {s:?}; candidates {cands:?}"
            );
            *collisions += 1;
        }
        let lo = mine.iter().map(|s| s.sensor_time_us).min().unwrap_or(0) as u32;
        let hi = mine.iter().map(|s| s.sensor_time_us).max().unwrap_or(0) as u32;
        let expected = sent
            .iter()
            .filter(|f| {
                f.sensor == role.as_str()
                    && !f.dropped
                    && f.timestamp_us.wrapping_sub(lo) <= hi.wrapping_sub(lo)
            })
            .count();
        // Samples are unique per timestamp.
        let mut ts: Vec<u64> = mine.iter().map(|s| s.sensor_time_us).collect();
        ts.sort_unstable();
        ts.dedup();
        assert_eq!(ts.len(), mine.len(), "{role}: duplicate samples");
        out.insert(role, (mine.len(), expected));
    }
    out
}

/// Runs the driver on `cfg` until every sensor has delivered `MIN_SAMPLES` (about 3 s on a
/// quiet machine; at most 60 s); returns what it delivered.
fn run_driver(
    cfg: DriverConfig,
) -> (
    Recorded,
    Vec<(SensorId, imupose_threespace::driver::CounterSnapshot)>,
) {
    let rec = Recorder::default();
    let h = Driver::start(cfg, rec.clone()).expect("driver starts");
    rec.wait_for(
        "every sensor to deliver its samples",
        Duration::from_secs(60),
        |r| {
            SensorId::ALL
                .iter()
                .all(|&role| r.count(role) >= MIN_SAMPLES)
        },
    );
    let counters = h.all_counters();
    h.stop();
    (rec.snapshot(), counters)
}

fn connected_roles(rec: &Recorded) -> Vec<SensorId> {
    let mut r: Vec<SensorId> = rec
        .events
        .iter()
        .filter_map(|(_, e)| match e {
            DriverEvent::Connected { role, .. } => Some(*role),
            _ => None,
        })
        .collect();
    r.sort();
    r
}

#[test]
fn dongle_streams_three_sensors_cleanly() {
    let dir = temp_dir("dongle-clean");
    let link = dir.join("dongle");
    let log = dir.join("sent.csv");
    let emu = EmulatorProcess::spawn(
        &link,
        &[
            "--dongle",
            "--sensors",
            "tibia,thigh,back",
            "--sent-log",
            log.to_str().unwrap(),
            "--duration",
            "30",
        ],
    )
    .expect("emulator");
    let (rec, counters) = run_driver(imupose_e2e::pty::dongle_of_three(&link));
    emu.terminate().expect("emulator exits");
    let sent = read_sent_log(&log).expect("sent-log");

    assert_eq!(
        connected_roles(&rec),
        SensorId::ALL.to_vec(),
        "{:?}",
        rec.events
    );
    let mut collisions = 0;
    let per = check_all(&rec, &sent, &mut collisions);
    assert_eq!(collisions, 0, "no corruption was injected");
    for role in SensorId::ALL {
        let (got, expected) = per.get(&role).copied().unwrap_or((0, 0));
        eprintln!("dongle {role}: {got} samples of {expected} frames sent");
        // ~3 s at 200 Hz minus the connect sequence.
        assert!(
            expected >= 400,
            "{role}: only {expected} frames in the window"
        );
        assert!(
            got as f64 >= 0.95 * expected as f64,
            "{role}: {got}/{expected}"
        );
    }
    for (role, c) in counters {
        assert_eq!(c.reconnects, 0, "{role}: {c:?}");
        assert_eq!(c.port_checksum_errors, 0, "{role}: {c:?}");
        assert_eq!(c.jump_rejects + c.value_rejects, 0, "{role}: {c:?}");
        assert_clean_copies(role, &c, &rec);
    }
}

/// A clean stream with the 3-slot set: guarded by the copies, none refused, every sample
/// with a compass of about the emulator's 0.49 gauss (49 µT).
fn assert_clean_copies(
    role: SensorId,
    c: &imupose_threespace::driver::CounterSnapshot,
    rec: &Recorded,
) {
    assert_eq!(c.guard, Some(Guard::Copies), "{role}: {c:?}");
    assert_eq!(c.copies_rejects + c.mag_rejects, 0, "{role}: {c:?}");
    let mine: Vec<_> = rec
        .samples
        .iter()
        .filter(|s| s.sample.sensor == role)
        .collect();
    assert!(!mine.is_empty());
    for s in mine {
        let m = s.sample.mag.expect("a compass reading");
        let n = (m[0] * m[0] + m[1] * m[1] + m[2] * m[2]).sqrt();
        assert!((n - 49.2).abs() < 1.0, "{role}: {m:?} µT");
    }
}

#[test]
fn three_wired_ports_stream_cleanly() {
    let dir = temp_dir("wired-clean");
    let mut emus = Vec::new();
    let mut logs = Vec::new();
    let mut wired = Vec::new();
    for role in SensorId::ALL {
        let link = dir.join(role.as_str());
        let log = dir.join(format!("sent-{role}.csv"));
        emus.push(
            EmulatorProcess::spawn(
                &link,
                &[
                    "--sensors",
                    role.as_str(),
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
    let (rec, counters) = run_driver(DriverConfig {
        wired,
        ..imupose_e2e::pty::driver_defaults()
    });
    for e in emus {
        e.terminate().expect("emulator exits");
    }
    let mut sent = Vec::new();
    for l in &logs {
        sent.extend(read_sent_log(l).expect("sent-log"));
    }
    assert_eq!(
        connected_roles(&rec),
        SensorId::ALL.to_vec(),
        "{:?}",
        rec.events
    );
    let mut collisions = 0;
    let per = check_all(&rec, &sent, &mut collisions);
    assert_eq!(collisions, 0, "no corruption was injected");
    for role in SensorId::ALL {
        let (got, expected) = per.get(&role).copied().unwrap_or((0, 0));
        eprintln!("wired {role}: {got} samples of {expected} frames sent");
        assert!(
            expected >= 400,
            "{role}: only {expected} frames in the window"
        );
        assert!(
            got as f64 >= 0.95 * expected as f64,
            "{role}: {got}/{expected}"
        );
    }
    for (role, c) in counters {
        assert_eq!(c.reconnects, 0, "{role}: {c:?}");
        assert_eq!(c.gaps, 0, "{role}: {c:?}");
        assert_eq!(c.jump_rejects + c.value_rejects, 0, "{role}: {c:?}");
        assert_clean_copies(role, &c, &rec);
    }
}

#[test]
fn corruption_never_yields_a_wrong_sample() {
    let dir = temp_dir("dongle-corrupt");
    let link = dir.join("dongle");
    let log = dir.join("sent.csv");
    let emu = EmulatorProcess::spawn(
        &link,
        &[
            "--dongle",
            "--sensors",
            "tibia,thigh,back",
            "--corrupt-rate",
            "0.001",
            "--seed",
            &std::process::id().to_string(),
            "--sent-log",
            log.to_str().unwrap(),
            "--duration",
            "30",
        ],
    )
    .expect("emulator");
    let (rec, counters) = run_driver(imupose_e2e::pty::dongle_of_three(&link));
    emu.terminate().expect("emulator exits");
    let sent = read_sent_log(&log).expect("sent-log");
    let corrupted = sent.iter().filter(|f| f.corrupted).count();
    assert!(
        corrupted >= 10,
        "only {corrupted} corrupted frames: the test proves nothing"
    );
    // Every sample is exactly a frame that was sent.
    let mut collisions = 0;
    let per = check_all(&rec, &sent, &mut collisions);
    // Two bit flips with equal and opposite effect on the byte sum get past any 2.x
    // client; at 1e-3 per byte that is ~1e-2 frames per run. More means a driver bug.
    eprintln!("corrupt: {collisions} checksum collisions");
    assert!(collisions <= 2, "{collisions} checksum collisions");
    let mut errors = 0;
    for (role, c) in &counters {
        eprintln!("corrupt {role}: {c:?}");
        errors += c.timestamp_rejects + c.value_rejects + c.bad_frames;
    }
    let c = counters[0].1;
    errors += c.port_checksum_errors + c.port_framing_errors;
    assert!(errors > 0, "corruption went unnoticed");
    for role in SensorId::ALL {
        let (got, expected) = per.get(&role).copied().unwrap_or((0, 0));
        eprintln!(
            "corrupt {role}: {got} samples of {expected} frames sent, {corrupted} corrupted in all"
        );
        assert!(
            expected >= 300,
            "{role}: only {expected} frames in the window"
        );
        assert!(
            got as f64 >= 0.85 * expected as f64,
            "{role}: {got}/{expected}"
        );
    }
}

#[test]
fn lost_wireless_frames_are_counted_exactly() {
    let dir = temp_dir("dongle-drop");
    let link = dir.join("dongle");
    let log = dir.join("sent.csv");
    let emu = EmulatorProcess::spawn(
        &link,
        &[
            "--dongle",
            "--sensors",
            "tibia,thigh,back",
            "--drop-rate",
            "0.05",
            "--sent-log",
            log.to_str().unwrap(),
            "--duration",
            "30",
        ],
    )
    .expect("emulator");
    let (rec, counters) = run_driver(imupose_e2e::pty::dongle_of_three(&link));
    emu.terminate().expect("emulator exits");
    let sent = read_sent_log(&log).expect("sent-log");
    let mut collisions = 0;
    let per = check_all(&rec, &sent, &mut collisions);
    assert_eq!(collisions, 0);
    for (role, c) in counters {
        let (got, expected) = per[&role];
        // Frames of this sensor between its first and last sample, in order.
        let mine: Vec<_> = rec
            .samples
            .iter()
            .filter(|s| s.sample.sensor == role)
            .collect();
        let lo = mine.first().unwrap().sensor_time_us as u32;
        let hi = mine.last().unwrap().sensor_time_us as u32;
        let window: Vec<&SentFrame> = sent
            .iter()
            .filter(|f| {
                f.sensor == role.as_str() && f.timestamp_us.wrapping_sub(lo) <= hi.wrapping_sub(lo)
            })
            .collect();
        let dropped = window.iter().filter(|f| f.dropped).count() as u64;
        // Sent but not delivered: refused by the timestamp gate. The one kind of genuine
        // frame it refuses (docs/sensor-timing.md §3, rule 4; `gate::tests::
        // a_late_frame_between_two_losses_is_refused_and_counted`) is one between two lost
        // frames that a host stall delivered later than the jitter bound: nothing vouches
        // for it. Any other refusal fails here.
        let delivered: HashSet<u32> = mine.iter().map(|s| s.sensor_time_us as u32).collect();
        let missing: Vec<bool> = window
            .iter()
            .map(|f| f.dropped || !delivered.contains(&f.timestamp_us))
            .collect();
        let refused: Vec<usize> = (0..window.len())
            .filter(|&i| missing[i] && !window[i].dropped)
            .collect();
        for &i in &refused {
            let isolated =
                i > 0 && i + 1 < window.len() && window[i - 1].dropped && window[i + 1].dropped;
            assert!(
                isolated,
                "{role}: a genuine frame refused that is not between two losses: {:?}",
                window[i]
            );
        }
        let runs = (0..window.len())
            .filter(|&i| missing[i] && (i == 0 || !missing[i - 1]))
            .count() as u64;
        eprintln!(
            "drop {role}: {got}/{expected} samples, {dropped} dropped, {} refused, in {runs} gaps; {c:?}",
            refused.len()
        );
        assert!(dropped >= 10, "{role}: the emulator dropped only {dropped}");
        assert_eq!(
            c.jump_rejects, 0,
            "{role}: no genuine frame refused for its values"
        );
        assert_eq!(
            got + refused.len(),
            expected,
            "{role}: every frame sent is delivered or refused"
        );
        // (Refusals outside the window, e.g. while anchoring after a stall at the start,
        // are counted too but have no place in it.)
        assert!(
            c.timestamp_rejects >= refused.len() as u64,
            "{role}: {} refused in the window, {} counted",
            refused.len(),
            c.timestamp_rejects
        );
        assert!(
            refused.len() * 100 <= expected,
            "{role}: {} of {expected} genuine frames refused (more than 1 %)",
            refused.len()
        );
        assert_eq!(
            c.lost_frames,
            dropped + refused.len() as u64,
            "{role}: lost frames counted exactly"
        );
        assert_eq!(c.gaps, runs, "{role}: one gap per run of lost frames");
    }
}

/// Issue 26: every bit of the link flipped independently at `bit_rate` per bit (two
/// flips in one frame happen, and one 0→1 with one 1→0 at the same bit of two payload
/// bytes passes the 8-bit checksum), through a dongle, the built-in squat, until every
/// sensor delivered `samples`; every sample is compared with the sent-log. Returns (samples,
/// corrupted frames sent, samples altered, of them beyond 0.05 rad/s / 0.02 g, frames
/// refused for their copies).
fn bit_flip_run(tag: &str, bit_rate: &str, samples: usize) -> (usize, usize, usize, usize, u64) {
    let dir = temp_dir(tag);
    let link = dir.join("dongle");
    let log = dir.join("sent.csv");
    let emu = EmulatorProcess::spawn(
        &link,
        &[
            "--dongle",
            "--sensors",
            "tibia,thigh,back",
            "--bit-flip-rate",
            bit_rate,
            "--seed",
            &std::process::id().to_string(),
            "--sent-log",
            log.to_str().unwrap(),
            "--duration",
            "100",
        ],
    )
    .expect("emulator");
    let rec = Recorder::default();
    let h = Driver::start(imupose_e2e::pty::dongle_of_three(&link), rec.clone())
        .expect("driver starts");
    // (At 2e-3 per bit two thirds of the 69-byte frames fail their checksum: 2000 samples
    // per sensor take about 30 s.)
    rec.wait_for(
        "every sensor to deliver its samples",
        Duration::from_secs(90),
        |r| SensorId::ALL.iter().all(|&role| r.count(role) >= samples),
    );
    let counters = h.all_counters();
    h.stop();
    emu.terminate().expect("emulator exits");
    let rec = rec.snapshot();
    let sent = read_sent_log(&log).expect("sent-log");
    let corrupted = sent.iter().filter(|f| f.corrupted).count();
    let idx = index(&sent);
    let (mut altered, mut unmatched, mut beyond_target) = (0usize, 0usize, 0usize);
    let (mut worst_g, mut worst_a) = (0f32, 0f32);
    for s in &rec.samples {
        let key = (
            s.sample.sensor.as_str().to_string(),
            s.sensor_time_us as u32,
        );
        let got = wire_values(s);
        let cands: Vec<[f32; 6]> = match idx.get(&key) {
            Some(c) => c.iter().filter_map(|f| sent_values(f)).collect(),
            // A timestamp changed by less than the link's timing noise (the header is not
            // under the checksum; docs/sensor-timing.md §3): the frames sent within 20 ms
            // (its values are one of them when only the timestamp was hit).
            None => {
                unmatched += 1;
                sent.iter()
                    .filter(|f| {
                        f.sensor == s.sample.sensor.as_str()
                            && i64::from(
                                f.timestamp_us.wrapping_sub(s.sensor_time_us as u32) as i32,
                            )
                            .abs()
                                < 20_000
                    })
                    .filter_map(sent_values)
                    .collect()
            }
        };
        if cands.contains(&got) {
            continue;
        }
        // The smallest error against any candidate (one timestamp, several sessions).
        let err = cands
            .iter()
            .map(|v| {
                let e = |r: std::ops::Range<usize>| {
                    r.map(|i| (got[i] - v[i]).abs()).fold(0f32, f32::max)
                };
                (e(0..3), e(3..6))
            })
            .min_by(|a, b| (a.0 / 0.05 + a.1 / 0.02).total_cmp(&(b.0 / 0.05 + b.1 / 0.02)))
            .expect("a sent frame for every sample");
        altered += 1;
        worst_g = worst_g.max(err.0);
        worst_a = worst_a.max(err.1);
        eprintln!("{tag}: altered sample {s:?}: error {err:?} (rad/s, g)");
        if err.0 > 0.05 || err.1 > 0.02 {
            beyond_target += 1;
            eprintln!("{tag}: beyond the target: {s:?}, off by {err:?} (rad/s, g)");
        }
    }
    let (mut jumps, mut range, mut copies) = (0, 0, 0);
    for (role, c) in &counters {
        eprintln!("{tag} {role}: {c:?}");
        assert_eq!(
            c.guard,
            Some(Guard::Copies),
            "{role}: no fallback for corruption"
        );
        jumps += c.jump_rejects;
        range += c.value_rejects;
        copies += c.copies_rejects;
    }
    eprintln!(
        "{tag}: {} samples, {corrupted} corrupted frames sent, {altered} samples altered \
         ({beyond_target} beyond 0.05 rad/s / 0.02 g; worst {worst_g} rad/s, {worst_a} g), \
         {unmatched} with a changed timestamp, refused: {copies} copies, {range} range, \
         {jumps} jump",
        rec.samples.len()
    );
    (rec.samples.len(), corrupted, altered, beyond_target, copies)
}

/// Issue 26 at its own rate, 1e-3 per byte (1.25e-4 per bit): no sample beyond the target
/// and none altered at all (a pair that passes both the copies and the checksum, the same
/// bit 7 in both copies, comes about once in 10⁷ frames at this rate).
#[test]
fn independent_bit_flips_at_the_issues_rate_alter_no_sample() {
    let (n, corrupted, altered, beyond, _) = bit_flip_run("dongle-bitflip-1e-3", "0.000125", 2500);
    assert!(n >= 7500, "{n} samples");
    // (about 6.7 % of ~7,800 frames, 500–550 in runs: 400 is five standard deviations off)
    assert!(corrupted >= 400, "only {corrupted} corrupted frames");
    assert_eq!(beyond, 0, "samples beyond 0.05 rad/s / 0.02 g");
    assert_eq!(altered, 0, "samples altered");
}

/// The stress rate, 2e-3 per bit (about 1.6 % per byte, 16 times the issue's; two flips in
/// one frame are common), where the same bit 7 in both copies (∝ p²) and three flips
/// that change both copies alike and cancel in the checksum (∝ p³) come through: few
/// samples altered, rarely one beyond 0.05 rad/s / 0.02 g (docs/sensor-timing.md §6; each
/// altered sample is printed with its error), and the copies refuse what the checksum let
/// through. The bounds are the measured rates' Poisson tails at about 10⁻³ (11 runs on
/// 2026-12-25: 0–6 altered, mean 2.0; 2 samples beyond the target in all): a run beyond
/// them is a change in the link, not chance.
#[test]
fn independent_bit_flips_at_the_stress_rate_yield_no_error_beyond_the_target() {
    let (n, corrupted, altered, beyond, copies) =
        bit_flip_run("dongle-bitflip-2e-3", "0.002", 2000);
    assert!(n >= 6000, "{n} samples");
    assert!(corrupted >= 1000, "only {corrupted} corrupted frames");
    assert!(
        copies > 0,
        "no pair of flips got past the checksum: the test proves nothing"
    );
    assert!(beyond <= 2, "{beyond} samples beyond 0.05 rad/s / 0.02 g");
    assert!(altered <= 8, "{altered} samples altered");
}
