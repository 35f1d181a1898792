//! The binary's verbs end to end: the README's replay on the bundled demo, simulate →
//! replay accuracy, and bad input giving one-line errors with a non-zero exit, never a panic.

use imupose_testkit::{assert_clean_failure, bin, repo_root, stdout_of, temp_dir};

#[test]
fn replay_of_the_bundled_demo_writes_the_contract_csv() {
    let demo = repo_root().join("config/demo");
    let d = temp_dir("demo");
    let out_csv = d.join("angles.csv");
    let out = bin()
        .arg("replay")
        .arg(demo.join("recording.csv"))
        .arg("--session")
        .arg(demo.join("session.toml"))
        .arg("--calibration")
        .arg(demo.join("calibration.csv"))
        .arg("--truth")
        .arg(demo.join("truth.csv"))
        .arg("--out")
        .arg(&out_csv)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("knee_flexion") && stdout.contains("mean rms error"),
        "{stdout}"
    );
    // the filters' accelerometer-bias estimates, three sensors, none at its bound
    let bias = stdout
        .lines()
        .find(|l| l.starts_with("accelerometer bias estimates (mg, sensor axes):"))
        .unwrap_or_else(|| panic!("no bias line in {stdout}"));
    let mg: Vec<f64> = bias
        .split(['[', ']', ','])
        .filter_map(|w| w.trim().parse().ok())
        .collect();
    assert_eq!(mg.len(), 9, "{bias}");
    assert!(mg.iter().all(|v| v.abs() < 100.0), "{bias}");
    assert!(!stdout.contains("warning:"), "{stdout}");
    let text = std::fs::read_to_string(&out_csv).unwrap();
    let mut lines = text.lines();
    assert_eq!(
        lines.next().unwrap(),
        "time_s,ankle_internal_rotation,ankle_adduction,ankle_flexion,knee_flexion,hip_flexion,hip_adduction,hip_internal_rotation,mode",
        "the contract's eight columns, then the documented mode column"
    );
    let rows: Vec<Vec<f64>> = lines
        .map(|l| {
            let (values, mode) = l.rsplit_once(',').unwrap();
            assert!(mode == "chain" || mode == "free", "{l}");
            values.split(',').map(|v| v.parse().unwrap()).collect()
        })
        .collect();
    assert!(rows.len() > 4000);
    // 200 Hz grid
    assert!(
        rows.windows(2)
            .all(|w| ((w[1][0] - w[0][0]) - 0.005).abs() < 1e-6)
    );
    // the squats are there: knee flexion reaches > 50°
    assert!(rows.iter().any(|r| r[4] > 50.0));
    // calibrated accuracy on the demo
    let mean: f64 = stdout
        .lines()
        .find(|l| l.starts_with("mean rms error"))
        .unwrap()
        .split_whitespace()
        .nth(3)
        .unwrap()
        .parse()
        .unwrap();
    assert!(mean < 2.0, "{stdout}");
}

#[test]
fn simulate_then_replay_left_leg() {
    let d = temp_dir("sim");
    let out = bin()
        .args([
            "simulate",
            "--seed",
            "77",
            "--leg",
            "left",
            "--knee-axis-tilt-deg",
            "-6",
            "--out",
        ])
        .arg(&d)
        .output()
        .unwrap();
    assert!(out.status.success());
    for f in [
        "recording.csv",
        "calibration.csv",
        "truth.csv",
        "session.toml",
        "session-true.toml",
    ] {
        assert!(d.join(f).exists(), "{f}");
    }
    let out = bin()
        .arg("replay")
        .arg(d.join("recording.csv"))
        .arg("--session")
        .arg(d.join("session-true.toml"))
        .arg("--out")
        .arg(d.join("a.csv"))
        .output()
        .unwrap();
    assert!(out.status.success());
    let out = bin()
        .arg("compare")
        .arg(d.join("a.csv"))
        .arg(d.join("truth.csv"))
        .output()
        .unwrap();
    let s = String::from_utf8_lossy(&out.stdout);
    let mean: f64 = s
        .lines()
        .find(|l| l.starts_with("mean"))
        .unwrap()
        .split_whitespace()
        .nth(1)
        .unwrap()
        .parse()
        .unwrap();
    assert!(mean < 2.5, "{s}");
    // the true session carries the oblique knee axis; the subject-only one lets replay
    // identify it when asked (`--knee-axis`; off by default, docs/estimator.md)
    assert!(
        std::fs::read_to_string(d.join("session-true.toml"))
            .unwrap()
            .contains("knee_axis")
    );
    let out = bin()
        .arg("replay")
        .arg(d.join("recording.csv"))
        .arg("--session")
        .arg(d.join("session.toml"))
        .arg("--knee-axis")
        .arg("--out")
        .arg(d.join("b.csv"))
        .output()
        .unwrap();
    let s = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && s.contains("knee axis from the squats") && s.contains("axis ["),
        "{s}"
    );
}

#[test]
fn bad_inputs_fail_with_one_line_naming_the_place() {
    let d = temp_dir("bad");
    let demo = repo_root().join("config/demo");
    let session = d.join("s.toml");
    std::fs::write(&session, "[subject]\nheight = 1.7\n").unwrap();
    let good = std::fs::read_to_string(demo.join("recording.csv")).unwrap();
    let cases: Vec<(&str, String, Vec<&str>)> = vec![
        (
            "unknown-sensor.csv",
            good.replacen(",thigh,", ",knee,", 1),
            vec!["unknown-sensor.csv:", "unknown sensor"],
        ),
        (
            "nan.csv",
            good.replacen(",back,", ",back,NaN", 1),
            vec!["nan.csv:"],
        ),
        (
            "missing.csv",
            good.lines()
                .filter(|l| !l.contains(",back,"))
                .collect::<Vec<_>>()
                .join("\n")
                + "\n",
            vec!["missing.csv", "back"],
        ),
        (
            "short.csv",
            good.lines().take(5).collect::<Vec<_>>().join("\n")
                + "\n0.5,tibia,1,2\n"
                + &good.lines().skip(5).take(3).collect::<Vec<_>>().join("\n")
                + "\n",
            vec!["short.csv:", "truncated"],
        ),
    ];
    for (name, text, words) in &cases {
        let p = d.join(name);
        std::fs::write(&p, text).unwrap();
        let out = bin()
            .arg("replay")
            .arg(&p)
            .arg("--session")
            .arg(&session)
            .arg("--out")
            .arg(d.join("o.csv"))
            .output()
            .unwrap();
        assert_clean_failure(&out, words);
    }
    // bad session files
    for (text, words) in [
        (
            "[subject]\nheight = 1.7\ncolour = 3\n",
            vec!["bad.toml:3", "colour"],
        ),
        ("[subject]\nheight = -1.0\n", vec!["bad.toml:2", "height"]),
        (
            "[subject]\nheight = 1.7\n[sensors.back]\norientation = [2.0, 0.0, 0.0, 0.0]\n",
            vec!["bad.toml:4", "unit quaternion"],
        ),
        ("[subject]\nheight = \"x\"\n", vec!["bad.toml:2"]),
    ] {
        let s = d.join("bad.toml");
        std::fs::write(&s, text).unwrap();
        let out = bin()
            .arg("replay")
            .arg(demo.join("recording.csv"))
            .arg("--session")
            .arg(&s)
            .arg("--out")
            .arg(d.join("o.csv"))
            .output()
            .unwrap();
        assert_clean_failure(&out, &words);
    }
    // a missing file
    let out = bin()
        .arg("replay")
        .arg(d.join("nope.csv"))
        .arg("--session")
        .arg(&session)
        .arg("--out")
        .arg(d.join("o.csv"))
        .output()
        .unwrap();
    assert_clean_failure(&out, &["nope.csv"]);
    // a calibration recording that starts while the sensors are already moving (its still
    // table phase cut off)
    let cal = std::fs::read_to_string(demo.join("calibration.csv")).unwrap();
    let moving: Vec<&str> = cal
        .lines()
        .filter(|l| {
            l.starts_with('#')
                || l.starts_with("time_s")
                || l.split(',')
                    .next()
                    .and_then(|t| t.parse::<f64>().ok())
                    .is_some_and(|t| t > 5.0)
        })
        .collect();
    let cal_path = d.join("moving-cal.csv");
    std::fs::write(&cal_path, moving.join("\n") + "\n").unwrap();
    let out = bin()
        .arg("replay")
        .arg(demo.join("recording.csv"))
        .arg("--session")
        .arg(&session)
        .arg("--calibration")
        .arg(&cal_path)
        .arg("--out")
        .arg(d.join("o.csv"))
        .output()
        .unwrap();
    assert_clean_failure(&out, &["moving-cal.csv", "still table"]);
}

#[test]
fn realtime_replay_is_paced_at_recording_speed() {
    let d = temp_dir("rt");
    let demo = repo_root().join("config/demo");
    let text = std::fs::read_to_string(demo.join("recording.csv")).unwrap();
    // the first ~1.2 s of the demo
    let short: Vec<&str> = text
        .lines()
        .take_while(|l| {
            l.starts_with('#')
                || l.starts_with("time_s")
                || l.split(',')
                    .next()
                    .and_then(|t| t.parse::<f64>().ok())
                    .is_some_and(|t| t < 1.2)
        })
        .collect();
    let rec = d.join("short.csv");
    std::fs::write(&rec, short.join("\n") + "\n").unwrap();
    let t = std::time::Instant::now();
    let out = bin()
        .arg("replay")
        .arg(&rec)
        .arg("--session")
        .arg(demo.join("session.toml"))
        .arg("--realtime")
        .arg("--out")
        .arg(d.join("a.csv"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // paced: it cannot finish before the recording's own duration (a lower bound only)
    assert!(t.elapsed().as_secs_f64() > 1.0, "{:?}", t.elapsed());
}

/// The diagnosis flags of `evaluate` reach the simulator: seed 5017 stands with its ankle
/// internally rotated by 2.3° (unobservable without a foot sensor, so the estimate keeps
/// a constant error of that size); with that posture switched off the constant part goes.
#[test]
fn evaluate_splits_the_error_and_switches_the_standing_posture_off() {
    let run = |extra: &[&str]| {
        let mut args = vec![
            "evaluate",
            "--first-seed",
            "5017",
            "--sessions",
            "1",
            "--split-offsets",
        ];
        args.extend_from_slice(extra);
        let text = stdout_of(&args);
        // A squat session never leaves the model, in any placement.
        assert!(
            text.contains(
                "frames out of the model (true / calibration / nominal; squats: none expected): 0 / 0 / 0"
            ),
            "{text}"
        );
        // "ankle_internal_rotation    1.04 / 0.54   ..." (true placement first)
        let line = text
            .lines()
            .find(|l| l.starts_with("ankle_internal_rotation") && l.contains(" / "))
            .unwrap_or_else(|| panic!("no split row in {text}"));
        let f: Vec<f64> = line
            .split_whitespace()
            .filter_map(|w| w.parse().ok())
            .collect();
        assert_eq!(f.len(), 6, "{line}");
        (f[0], f[1])
    };
    let (constant, varying) = run(&[]);
    assert!(constant > 1.5, "constant ankle IR error {constant}°");
    let (c_off, v_off) = run(&["--standing-off", "ankle_internal_rotation"]);
    assert!(c_off < 0.8 * constant - 0.5, "{c_off}° against {constant}°");
    // (the motion is the same: the varying part barely moves)
    assert!((v_off - varying).abs() < 0.3, "{v_off}° against {varying}°");

    let out = bin()
        .args([
            "evaluate",
            "--sessions",
            "1",
            "--standing-off",
            "ankle_rotation",
        ])
        .output()
        .unwrap();
    assert_clean_failure(
        &out,
        &["--standing-off", "ankle_rotation", "hip_internal_rotation"],
    );
}

/// The filters' accelerometer-bias states (on by default) against the ablation
/// `--accel-bias-mg 0`, on the twenty held-out family sessions whose only sensor error is
/// the constant accelerometer bias (20 mg per axis): the mean RMS error drops, 0.97 /
/// 1.09 / 1.29 against 1.03 / 1.11 / 1.30 (asserted: by more than 0.03° in the true
/// placement and 0.01° with the calibration, not worse in the nominal one), hip flexion
/// in the true placement 1.20 against 1.27 (asserted: by more than 0.04°; in the other two
/// it rises by 0.04–0.05°). With the bias switched off in the simulator as well, the
/// estimate is the ablation's within 0.01° (0.90 / 1.06 / 1.27 against 0.91 / 1.06 /
/// 1.27). (Measured on the family with the pelvis' turn and the yaw aids of 2026-12-21,
/// docs/estimator.md "The pelvis turns"; before them 0.97 / 1.08 / 1.27 against 1.02 /
/// 1.10 / 1.29.) (Until the simulator's zero spreads kept their draws, four
/// sessions whose later draws `--errors-off` had changed showed 0.04–0.07° and a hip
/// flexion gain of 0.28°.) Bad values and sensor names are refused in one line.
#[test]
fn evaluate_estimates_the_accelerometer_bias() {
    let means = |extra: &[&str]| -> ([f64; 3], f64) {
        let mut args = vec![
            "evaluate",
            "--errors-off",
            "gyro-noise,accel-noise,gyro-bias,gyro-walk,accel-walk,scale,cross-axis",
        ];
        args.extend_from_slice(extra);
        let text = stdout_of(&args);
        let row = |name: &str| -> Vec<f64> {
            let line = text
                .lines()
                .find(|l| {
                    let mut w = l.split_whitespace();
                    w.next() == Some(name) && w.next().is_some_and(|v| v.parse::<f64>().is_ok())
                })
                .unwrap_or_else(|| panic!("no {name} row in {text}"));
            line.split_whitespace()
                .filter_map(|w| w.parse().ok())
                .collect()
        };
        let m = row("mean");
        assert_eq!(m.len(), 3, "{text}");
        ([m[0], m[1], m[2]], row("hip_flexion")[0])
    };
    let (on, hip_on) = means(&[]);
    let (off, hip_off) = means(&["--accel-bias-mg", "0"]);
    for k in 0..3 {
        let by = [0.03, 0.01, -0.005][k];
        assert!(
            on[k] < off[k] - by,
            "mode {k}: {} against {}",
            on[k],
            off[k]
        );
    }
    assert!(
        hip_on < hip_off - 0.04,
        "hip flexion {hip_on} against {hip_off}"
    );
    // Nothing to learn: the estimate changes little.
    let all = ["--accel-bias-off", "tibia,thigh,back"];
    let (none_on, _) = means(&all);
    let (none_off, _) = means(&[&all[..], &["--accel-bias-mg", "0"]].concat());
    for k in 0..3 {
        assert!(
            (none_on[k] - none_off[k]).abs() < 0.02,
            "mode {k}: {} against {}",
            none_on[k],
            none_off[k]
        );
    }
    for (flag, value, expect) in [
        ("--accel-bias-mg", "-1", "-1"),
        ("--accel-bias-walk-mg", "NaN", "NaN"),
        ("--accel-bias-off", "knee", "tibia, thigh or back"),
        ("--postural-sway-deg", "9", "0 to 5 degrees"),
        ("--postural-sway-deg", "NaN", "0 to 5 degrees"),
    ] {
        let out = bin()
            .args(["evaluate", "--sessions", "1", &format!("{flag}={value}")])
            .output()
            .unwrap();
        assert_clean_failure(&out, &[flag, expect]);
    }
}

#[test]
fn simulate_with_a_walk_then_replay_reports_the_episode() {
    let d = temp_dir("walk");
    let dir = d.display().to_string();
    let sim = stdout_of(&["simulate", "--squats", "1", "--walk-s", "3", "--out", &dir]);
    assert!(sim.contains("walking and turning from"), "{sim}");
    let rec = d.join("recording.csv").display().to_string();
    let session = d.join("session.toml").display().to_string();
    let out = d.join("a.csv").display().to_string();
    let replay = stdout_of(&["replay", &rec, "--session", &session, "--out", &out]);
    assert!(
        replay.contains("1 episode(s)") && replay.contains("1 ended by a restart"),
        "{replay}"
    );
    // Without the walk: no episode, no line.
    let plain = temp_dir("nowalk");
    let pdir = plain.display().to_string();
    stdout_of(&["simulate", "--squats", "1", "--out", &pdir]);
    let replay = stdout_of(&[
        "replay",
        &plain.join("recording.csv").display().to_string(),
        "--session",
        &plain.join("session.toml").display().to_string(),
        "--out",
        &plain.join("a.csv").display().to_string(),
    ]);
    assert!(!replay.contains("(the foot off the ground)"), "{replay}");
    // ...and the margin it kept: "largest innovation mean in the model 0.0081 (an episode
    // starts above 0.12)".
    let line = replay
        .lines()
        .find(|l| l.starts_with("largest innovation mean in the model"))
        .unwrap_or_else(|| panic!("no margin line in {replay}"));
    let words: Vec<f64> = line
        .split(|c: char| c.is_whitespace() || c == '(' || c == ')')
        .filter_map(|w| w.parse().ok())
        .collect();
    assert!(
        words.len() == 2 && words[0] >= 0.0 && words[0] < 0.5 * words[1],
        "{line}"
    );
    let bad = bin()
        .args(["simulate", "--walk-s", "601", "--out"])
        .arg(&d)
        .output()
        .unwrap();
    assert_clean_failure(&bad, &["--walk-s", "601"]);
}

/// The bundled demo (`config/demo`, a simulated session with its truth) as a recorded
/// trial in `dir`: the recording, the reference with `ankle_adduction` left empty (as a
/// marker set without a foot frame leaves it), the true and the nominal placement, and a
/// `phases.csv`.
fn demo_trial(dir: &std::path::Path) {
    let demo = repo_root().join("config/demo");
    std::fs::copy(demo.join("recording.csv"), dir.join("recording.csv")).unwrap();
    std::fs::copy(
        demo.join("session-true.toml"),
        dir.join("session-known.toml"),
    )
    .unwrap();
    std::fs::write(
        dir.join("session-nominal.toml"),
        "[subject]\nheight = 1.72\nsex = \"female\"\nleg = \"right\"\n",
    )
    .unwrap();
    let truth = std::fs::read_to_string(demo.join("truth.csv")).unwrap();
    let mut out = String::new();
    for line in truth.lines() {
        if line.starts_with('#') || line.starts_with("time_s") {
            out += line;
        } else {
            let mut cols: Vec<&str> = line.split(',').collect();
            cols[2] = "";
            out += &cols.join(",");
        }
        out.push('\n');
    }
    std::fs::write(dir.join("truth.csv"), out).unwrap();
    std::fs::write(
        dir.join("phases.csv"),
        "phase,start_s,end_s\nstanding,0.5,2.9\nsquats,3.0,20.5\n",
    )
    .unwrap();
}

/// `evaluate --real` on a trial in the contract's formats: per variant and phase, the
/// share in the model and valid, RMS per angle (empty reference cells skipped), the
/// repetitions counted and the knee's lag; bad trials fail with one line.
#[test]
fn evaluate_real_scores_a_trial_per_variant_and_phase() {
    let dir = temp_dir("real");
    demo_trial(&dir);
    let json = dir.join("scores.json");
    let text = stdout_of(&[
        "evaluate",
        "--real",
        dir.to_str().unwrap(),
        "--phase",
        "tail=20.6:22.5",
        "--json",
        json.to_str().unwrap(),
    ]);
    assert!(
        text.contains("== known") && text.contains("== nominal"),
        "{text}"
    );
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let variants = v.as_array().unwrap();
    assert_eq!(variants.len(), 2);
    for var in variants {
        let name = var["variant"].as_str().unwrap();
        let phases: Vec<&str> = var["phases"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| p["phase"].as_str().unwrap())
            .collect();
        assert_eq!(phases, ["whole", "standing", "squats", "tail"], "{name}");
        let squats = &var["phases"][2];
        assert!(squats["frames"].as_u64().unwrap() > 3400, "{name}");
        assert_eq!(squats["in_model_fresh"], 1.0, "{name}");
        assert_eq!(squats["valid"], 1.0, "{name}");
        // the empty reference column is not scored; the others are
        assert!(squats["rms_all_deg"]["ankle_adduction"].is_null(), "{name}");
        let knee = squats["rms_sent_deg"]["knee_flexion"].as_f64().unwrap();
        assert!(knee > 0.0 && knee < 1.5, "{name}: knee {knee}");
        for a in ["ankle_flexion", "hip_flexion", "hip_internal_rotation"] {
            let e = squats["rms_all_deg"][a].as_f64().unwrap();
            assert!(e > 0.0 && e < 3.0, "{name}: {a} {e}");
        }
        assert_eq!(squats["sent"]["knee_flexion"], 1.0, "{name}");
        // five squats, counted alike on the CSV, on the stream's view and on the reference
        assert_eq!(var["reps"]["reference"], 5, "{name}");
        assert_eq!(var["reps"]["csv"], 5, "{name}");
        assert_eq!(var["reps"]["stream"], 5, "{name}");
        // the estimator's own delay (the same clock): under 5 ms
        let lag = var["knee_lag_ms"].as_f64().unwrap();
        assert!(lag.abs() < 5.0, "{name}: knee lag {lag} ms");
        assert_eq!(var["episodes_out_of_model"], 0, "{name}");
    }

    // A trial without a reference, a phases file with the wrong header, a bad --phase.
    let bare = temp_dir("real-bare");
    std::fs::copy(dir.join("recording.csv"), bare.join("recording.csv")).unwrap();
    std::fs::copy(dir.join("session-known.toml"), bare.join("session.toml")).unwrap();
    let out = bin()
        .args(["evaluate", "--real"])
        .arg(&bare)
        .output()
        .unwrap();
    assert_clean_failure(&out, &["truth.csv"]);
    std::fs::write(dir.join("phases.csv"), "name,from,to\nx,1,2\n").unwrap();
    let out = bin()
        .args(["evaluate", "--real"])
        .arg(&dir)
        .output()
        .unwrap();
    assert_clean_failure(&out, &["phases.csv:1", "phase,start_s,end_s"]);
    std::fs::remove_file(dir.join("phases.csv")).unwrap();
    let out = bin()
        .args(["evaluate", "--real"])
        .arg(&dir)
        .args(["--phase", "walking=5:2"])
        .output()
        .unwrap();
    assert_clean_failure(&out, &["walking=5:2"]);
    let out = bin()
        .args(["evaluate", "--real"])
        .arg(&dir)
        .args(["--detector", "sometimes"])
        .output()
        .unwrap();
    assert_clean_failure(&out, &["--detector", "fixed-foot"]);
    let out = bin()
        .args([
            "evaluate",
            "--activities",
            "--sessions",
            "1",
            "--placement",
            "wherever",
        ])
        .output()
        .unwrap();
    assert_clean_failure(&out, &["--placement", "known or nominal"]);
}

/// `evaluate --whole-sessions`: one 3-minute clinic session, its tables per phase group and
/// the JSON; bad --minutes, --gyro-bias-walk-deg and --placement give one line each.
#[test]
fn evaluate_whole_sessions_scores_a_clinic_session() {
    let d = temp_dir("whole-sessions");
    let json = d.join("scores.json");
    let out = bin()
        .args([
            "evaluate",
            "--whole-sessions",
            "--minutes",
            "3",
            "--first-seed",
            "7000",
            "--sessions",
            "1",
            "--json",
        ])
        .arg(&json)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for row in [
        "whole sessions of 3 min",
        "squats",
        "standing",
        "whole session",
        "per phase kind",
        "squat sets",
        "while turned",
        "out of the model",
    ] {
        assert!(text.contains(row), "{row}:\n{text}");
    }
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(j["sessions"], 1);
    assert!(j["groups"]["squats"]["valid_share"].as_f64().unwrap() > 0.99);
    assert!(j["sets"].as_array().unwrap().len() >= 2);
    for (flag, value, words) in [
        ("--minutes", "2", &["--minutes", "3 to 30"][..]),
        ("--gyro-bias-walk-deg", "-1", &["--gyro-bias-walk-deg"][..]),
        (
            "--placement",
            "wherever",
            &["--placement", "known or nominal"][..],
        ),
    ] {
        let out = bin()
            .args(["evaluate", "--whole-sessions", "--sessions", "1"])
            .arg(format!("{flag}={value}"))
            .output()
            .unwrap();
        assert_clean_failure(&out, words);
    }
}

#[test]
fn a_room_that_does_not_exist_is_named() {
    let out = bin()
        .args([
            "evaluate",
            "--whole-sessions",
            "--room",
            "kitchen",
            "--compass",
        ])
        .output()
        .unwrap();
    assert_clean_failure(
        &out,
        &[
            "--room",
            "kitchen",
            "exact, homogeneous, table or treadmill",
        ],
    );
}
