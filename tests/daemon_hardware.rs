//! `imupose run` with hardware sources, against `imupose emulate` behind pseudo-terminals:
//! the real 3-Space driver, estimator, stream and recorder, end to end.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use imupose_e2e::daemon::{Client, DaemonProc, demo_files, temp_dir};
use imupose_e2e::imupose_bin;

/// An emulator child process, killed on drop.
struct Emulator(Child);

impl Drop for Emulator {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Starts `imupose emulate --link LINK ...` and waits until it prints the link path.
fn emulate(link: &Path, args: &[&str]) -> Emulator {
    let (rec, _) = demo_files();
    let mut child = Command::new(imupose_bin())
        .arg("emulate")
        .arg("--link")
        .arg(link)
        .arg("--recording")
        .arg(&rec)
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("spawn emulator");
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .expect("emulator prints its link");
    assert_eq!(line.trim(), link.display().to_string());
    Emulator(child)
}

/// A streamed sample: (seq, time s, angles deg).
type Streamed = (u64, f64, [f64; 7]);

fn sample_of(m: &serde_json::Value) -> Streamed {
    let a = m["angles"].as_array().unwrap();
    (
        m["seq"].as_u64().unwrap(),
        m["time_s"].as_f64().unwrap(),
        std::array::from_fn(|i| a[i].as_f64().unwrap()),
    )
}

/// Over `secs` seconds of stream: ≥ 99.5% of the expected 200 Hz frames, `seq` without
/// gaps for this reading client. Returns the samples.
fn collect_complete(c: &mut Client, secs: f64) -> Vec<Streamed> {
    let mut got: Vec<Streamed> = Vec::new();
    let t = Instant::now();
    while t.elapsed().as_secs_f64() < secs {
        let m = c.msg();
        assert_ne!(m["type"], "gap", "a reading client must not lag: {m}");
        if m["type"] == "sample" {
            got.push(sample_of(&m));
        }
    }
    for w in got.windows(2) {
        assert_eq!(w[1].0, w[0].0 + 1, "seq gap");
    }
    let span = got.last().unwrap().1 - got[0].1;
    let expected = span / 0.005 + 1.0;
    let ratio = got.len() as f64 / expected;
    eprintln!(
        "{} frames over {span:.2} s of session time: {:.2}% of 200 Hz",
        got.len(),
        100.0 * ratio
    );
    assert!(ratio >= 0.995, "{ratio}");
    assert!(span > secs - 1.0, "{span}");
    got
}

/// `imupose replay --online-knee` (the daemon's own processing) of the daemon's recording
/// with the same session gives the angles the daemon streamed. Returns the largest difference, degrees.
fn compare_with_replay(recording: &Path, session: &Path, streamed: &[Streamed], dir: &Path) -> f64 {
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
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let replayed = imupose::recording::read_angles(&out).unwrap();
    let by_time: std::collections::HashMap<i64, [f64; 7]> = replayed
        .iter()
        .map(|(t, a)| ((t / 0.005).round() as i64, *a))
        .collect();
    // Frames near the end of the recording are left out: the last samples the daemon saw
    // may not have reached the file before SIGTERM, and a model refinement (the online knee
    // axis) that one side reached there and the other not would make them differ.
    let last_recorded = imupose::recording::Recording::read_csv(recording)
        .unwrap()
        .samples
        .last()
        .unwrap()
        .time_s;
    let streamed: Vec<&Streamed> = streamed
        .iter()
        .filter(|s| s.1 < last_recorded - 0.5)
        .collect();
    let mut worst: f64 = 0.0;
    let mut matched = 0;
    for (_, t, a) in streamed.iter().copied() {
        if let Some(r) = by_time.get(&((t / 0.005).round() as i64)) {
            matched += 1;
            for i in 0..7 {
                worst = worst.max((a[i] - r[i]).abs());
            }
        }
    }
    assert!(
        matched as f64 > 0.95 * streamed.len() as f64,
        "{matched} of {}",
        streamed.len()
    );
    worst
}

fn run_and_check(dir: &Path, sources: &str) {
    let (_, session) = demo_files();
    let recs = dir.join("recs");
    let cfg: PathBuf = dir.join("imupose.toml");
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
    assert_eq!(c.msg()["type"], "hello");
    // Samples with all three sensors fresh, then a status that says all are streaming.
    let t = Instant::now();
    let mut fresh_run = 0;
    while fresh_run < 200 {
        assert!(
            t.elapsed() < Duration::from_secs(20),
            "sensors connect and stream"
        );
        let s = c.next_sample();
        if s["sensor_fresh"]
            .as_array()
            .unwrap()
            .iter()
            .all(|v| v == true)
        {
            fresh_run += 1;
        }
    }
    let streamed = collect_complete(&mut c, 10.0);
    let status = loop {
        let m = c.msg();
        if m["type"] == "status" {
            break m;
        }
    };
    for name in ["tibia", "thigh", "back"] {
        assert_eq!(status["sensors"][name]["state"], "streaming", "{status}");
        assert!(
            status["sensors"][name]["samples_in"].as_u64().unwrap() > 50,
            "{status}"
        );
    }
    daemon.signal("TERM");
    let (code, took) = daemon.wait_exit(Duration::from_secs(5));
    assert_eq!(code, Some(0), "{:?}", daemon.drain_log());
    eprintln!("SIGTERM -> exit {took:?}");
    let files: Vec<_> = std::fs::read_dir(&recs)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(files.len(), 1);
    let rec =
        imupose::recording::Recording::read_csv(&files[0]).expect("the live recording parses");
    for id in imupose_pipeline::types::SensorId::ALL {
        assert!(
            rec.samples.iter().filter(|s| s.sensor == id).count() > 50,
            "{id} recorded"
        );
    }
    // Stream angles are rounded to 3 decimals and recorded values to 5–6, so the online
    // knee-axis stage can fire a frame apart on the two sides: allow 0.2° (a real mismatch,
    // e.g. a sample lost or reordered, shows as degrees).
    let worst = compare_with_replay(&files[0], &session, &streamed, dir);
    eprintln!("daemon vs replay of its recording: largest angle difference {worst:.4} deg");
    assert!(worst < 0.2, "{worst}");
}

#[test]
fn dongle_with_three_wireless_sensors() {
    let d = temp_dir("hw-dongle");
    let link = d.join("dongle");
    let _emu = emulate(&link, &["--dongle", "--sensors", "tibia,thigh,back"]);
    run_and_check(
        &d,
        &format!(
            "[[dongle]]\nport = {:?}\nsensors = {{ tibia = 0, thigh = 1, back = 2 }}\n",
            link.display().to_string()
        ),
    );
}

#[test]
fn three_wired_sensors() {
    let d = temp_dir("hw-wired");
    let mut emus = Vec::new();
    let mut sources = String::new();
    for name in ["tibia", "thigh", "back"] {
        let link = d.join(name);
        emus.push(emulate(&link, &["--sensors", name]));
        sources.push_str(&format!(
            "[[sensor]]\nname = \"{name}\"\nport = {:?}\n",
            link.display().to_string()
        ));
    }
    run_and_check(&d, &sources);
}

#[test]
fn a_sensor_unplugged_and_replugged_mid_session() {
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
