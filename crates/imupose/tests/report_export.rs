//! `imupose report` and `imupose export` end to end: repetitions found on simulated
//! sessions against the simulator's truth, the report files, the OpenSim files, and bad
//! input giving one-line errors.

use imupose_testkit::{assert_clean_failure, bin, temp_dir};
use std::path::Path;
use std::process::Output;

fn run(args: &[&std::ffi::OsStr]) -> Output {
    bin().args(args).output().unwrap()
}

use imupose_testkit::ok_stdout as ok;

fn os(s: &str) -> &std::ffi::OsStr {
    std::ffi::OsStr::new(s)
}

/// Rows of a CSV without comment lines: header and records.
fn csv(path: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines().filter(|l| !l.starts_with('#'));
    let header = lines.next().unwrap().split(',').map(String::from).collect();
    let rows = lines
        .map(|l| l.split(',').map(String::from).collect())
        .collect();
    (header, rows)
}

/// Squats of the simulator's truth, found independently of the report's detector: the
/// stretches where knee flexion is more than 10° above quiet standing (the first second).
/// Each: (time of the knee peak s, peak knee, hip flexion, hip adduction, ankle flexion).
fn truth_squats(truth: &Path) -> Vec<(f64, [f64; 4])> {
    let (_, rows) = csv(truth);
    let v: Vec<Vec<f64>> = rows
        .iter()
        .map(|r| r.iter().map(|x| x.parse().unwrap()).collect())
        .collect();
    let mut standing: Vec<f64> = v.iter().take(200).map(|r| r[4]).collect();
    standing.sort_by(f64::total_cmp);
    let base = standing[standing.len() / 2];
    let mut out = Vec::new();
    let mut i = 0;
    while i < v.len() {
        if v[i][4] > base + 10.0 {
            let mut j = i;
            let mut pk = [f64::NEG_INFINITY; 4];
            let mut t = 0.0;
            while j < v.len() && v[j][4] > base + 10.0 {
                if v[j][4] > pk[0] {
                    pk[0] = v[j][4];
                    t = v[j][0];
                }
                pk[1] = pk[1].max(v[j][5]);
                pk[2] = pk[2].max(v[j][6]);
                pk[3] = pk[3].max(v[j][3]);
                j += 1;
            }
            out.push((t, pk));
            i = j;
        } else {
            i += 1;
        }
    }
    out
}

fn simulate_and_replay(dir: &Path, seed: u64, leg: &str) {
    let d = dir.as_os_str();
    ok(&bin()
        .args([
            "simulate",
            "--seed",
            &seed.to_string(),
            "--leg",
            leg,
            "--out",
        ])
        .arg(d)
        .output()
        .unwrap());
    ok(&bin()
        .arg("replay")
        .arg(dir.join("recording.csv"))
        .arg("--session")
        .arg(dir.join("session.toml"))
        .arg("--calibration")
        .arg(dir.join("calibration.csv"))
        .arg("--out")
        .arg(dir.join("angles.csv"))
        .output()
        .unwrap());
}

/// Reports `angles` and matches its repetitions 1:1 with the truth's squats; returns the
/// largest peak errors (knee, hip flexion, hip adduction, ankle flexion), degrees.
fn report_and_match(dir: &Path, angles: &str, out: &str) -> [f64; 4] {
    let rep = dir.join(out);
    ok(&bin()
        .arg("report")
        .arg(dir.join(angles))
        .arg("--recording")
        .arg(dir.join("recording.csv"))
        .arg("--session")
        .arg(dir.join("session.toml"))
        .arg("--out")
        .arg(&rep)
        .output()
        .unwrap());
    let truth = truth_squats(&dir.join("truth.csv"));
    assert_eq!(truth.len(), 5, "the simulator makes 5 squats by default");
    let (h, rows) = csv(&rep.join("reps.csv"));
    assert_eq!(
        h[..7],
        [
            "rep",
            "start_s",
            "end_s",
            "peak_knee_flexion_deg",
            "peak_hip_flexion_deg",
            "peak_hip_adduction_deg",
            "peak_ankle_flexion_deg"
        ]
    );
    assert_eq!(
        rows.len(),
        truth.len(),
        "{}: reps found vs squats made",
        dir.display()
    );
    let mut worst = [0.0f64; 4];
    for (t, pk) in &truth {
        let m: Vec<&Vec<String>> = rows
            .iter()
            .filter(|r| r[1].parse::<f64>().unwrap() <= *t && *t <= r[2].parse::<f64>().unwrap())
            .collect();
        assert_eq!(m.len(), 1, "squat at {t} s: one rep holds its peak");
        for k in 0..4 {
            let found: f64 = m[0][3 + k].parse().unwrap();
            worst[k] = worst[k].max((found - pk[k]).abs());
        }
    }
    worst
}

#[test]
fn repetitions_on_simulated_sessions_match_the_squats_made() {
    for (seed, leg) in [(2u64, "right"), (7, "left"), (11, "left")] {
        let dir = temp_dir(&format!("sim{seed}{leg}"));
        simulate_and_replay(&dir, seed, leg);
        // on the estimated angles: the estimator's error plus the detector's
        let e = report_and_match(&dir, "angles.csv", "rep");
        assert!(
            e.iter().all(|x| *x < 4.0),
            "seed {seed} {leg}: peak errors {e:?}"
        );
        // on the truth itself the detector alone: peaks within 0.1°
        let e = report_and_match(&dir, "truth.csv", "rep-truth");
        assert!(e.iter().all(|x| *x < 0.1), "seed {seed} {leg} truth: {e:?}");
        let html = std::fs::read_to_string(dir.join("rep/report.html")).unwrap();
        assert!(html.contains("<svg") && html.contains("Mean ± SD"));
        assert!(html.contains(if leg == "left" { ">Left<" } else { ">Right<" }));
        assert!(
            !html.contains("<script") && !html.contains("http://") && !html.contains("https://")
        );
        let (h, rows) = csv(&dir.join("rep/curves.csv"));
        assert_eq!(h[0], "percent");
        assert_eq!(rows.len(), 101);
        std::fs::remove_dir_all(&dir).ok();
    }
}

/// A synthetic angle file: `n` squats of 70° knee flexion, 3 s each, 2 s standing around.
fn squat_file(path: &Path, n: usize, mutate: impl Fn(f64, &mut [f64; 7]) -> bool) {
    let mut s = String::from(
        "time_s,ankle_internal_rotation,ankle_adduction,ankle_flexion,knee_flexion,hip_flexion,hip_adduction,hip_internal_rotation\n",
    );
    let dur = 4.0 + 3.0 * n as f64;
    let mut i = 0;
    loop {
        let t = i as f64 * 0.005;
        if t > dur {
            break;
        }
        let tau = t - 2.0;
        let b = if tau > 0.0 && tau < 3.0 * n as f64 {
            0.5 * (1.0 - (std::f64::consts::TAU * tau / 3.0).cos())
        } else {
            0.0
        };
        let k = 70.0 * b * b;
        let mut a = [0.1 * k, 0.05 * k, 0.3 * k, k, 0.6 * k, 0.12 * k, 0.08 * k];
        if mutate(t, &mut a) {
            s.push_str(&format!("{t:.3}"));
            for v in a {
                if v.is_nan() {
                    s.push_str(",NaN");
                } else {
                    s.push_str(&format!(",{v:.4}"));
                }
            }
            s.push('\n');
        }
        i += 1;
    }
    std::fs::write(path, s).unwrap();
}

#[test]
fn report_survives_nan_rows_gaps_and_partial_reps() {
    let dir = temp_dir("robust");
    let f = dir.join("a.csv");
    // starts mid-squat (t ≥ 2.9 s), NaN burst in rep 2, 1.5 s hole in rep 4
    squat_file(&f, 5, |t, a| {
        if (5.5..5.7).contains(&t) {
            *a = [f64::NAN; 7];
        }
        t >= 2.9 && !(12.0..13.5).contains(&t)
    });
    let out = ok(&run(&[
        os("report"),
        f.as_os_str(),
        os("--leg"),
        os("left"),
        os("--out"),
        dir.join("r").as_os_str(),
    ]));
    assert!(
        out.contains("3 repetition(s) counted, 2 peak(s) not counted"),
        "{out}"
    );
    let (_, rows) = csv(&dir.join("r/reps.csv"));
    assert_eq!(rows.len(), 3);
    for r in &rows {
        let k: f64 = r[3].parse().unwrap();
        assert!((k - 70.0).abs() < 0.2, "{r:?}");
    }
    let html = std::fs::read_to_string(dir.join("r/report.html")).unwrap();
    assert!(
        html.contains("partial repetition") && html.contains("missing data"),
        "rejections shown"
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// `reps.csv` read with a CSV reader (as a spreadsheet or pandas would): every column
/// name once; the report's header names the session and date from `--session` and the
/// angle file's comments; its links are to imupose's own docs.
#[test]
fn reps_csv_columns_are_unique_and_the_header_is_filled() {
    let dir = temp_dir("header");
    let plain = dir.join("plain.csv");
    squat_file(&plain, 3, |_, _| true);
    let f = dir.join("S4-angles.csv");
    std::fs::write(
        &f,
        format!(
            "# session_id: S4-2026-12-20T10-00-00Z\n# started_utc: 2026-12-20T10:00:00Z\n{}",
            std::fs::read_to_string(&plain).unwrap()
        ),
    )
    .unwrap();
    let session = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/demo/session.toml");
    ok(&run(&[
        os("report"),
        f.as_os_str(),
        os("--session"),
        session.as_os_str(),
        os("--out"),
        dir.join("r").as_os_str(),
    ]));
    let mut rd = csv::Reader::from_path(dir.join("r/reps.csv")).unwrap();
    let headers: Vec<String> = rd.headers().unwrap().iter().map(String::from).collect();
    let unique: std::collections::BTreeSet<&String> = headers.iter().collect();
    assert_eq!(
        unique.len(),
        headers.len(),
        "column names repeat: {headers:?}"
    );
    for a in [
        "ankle_internal_rotation",
        "ankle_adduction",
        "ankle_flexion",
        "knee_flexion",
        "hip_flexion",
        "hip_adduction",
        "hip_internal_rotation",
    ] {
        assert!(headers.contains(&format!("peak_{a}_deg")), "peak of {a}");
    }
    let rows: Vec<csv::StringRecord> = rd.records().map(|r| r.unwrap()).collect();
    assert_eq!(rows.len(), 3);
    assert!(rows.iter().all(|r| r.len() == headers.len()));
    let html = std::fs::read_to_string(dir.join("r/report.html")).unwrap();
    assert!(
        html.contains("<dt>Session</dt><dd>S4-2026-12-20T10-00-00Z</dd>")
            && html.contains("<dt>Date</dt><dd>2026-12-20T10:00:00Z</dd>")
            && html.contains("<dt>Height</dt><dd>1.72 m</dd>"),
        "header filled"
    );
    assert!(!html.contains("../shared") && !html.contains("interfaces.md"));
    assert!(html.contains("imupose docs report") && html.contains("docs/formats.md"));
    // without comments: the file's name names the session, the date says why it is missing
    ok(&run(&[
        os("report"),
        plain.as_os_str(),
        os("--session"),
        session.as_os_str(),
        os("--out"),
        dir.join("r2").as_os_str(),
    ]));
    let html = std::fs::read_to_string(dir.join("r2/report.html")).unwrap();
    assert!(html.contains("<dt>Session</dt><dd>plain</dd>"), "file stem");
    assert!(html.contains("<dt>Date</dt><dd>not recorded"));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn report_without_a_squat_says_so() {
    let dir = temp_dir("flat");
    let f = dir.join("a.csv");
    squat_file(&f, 0, |_, _| true);
    let out = ok(&run(&[
        os("report"),
        f.as_os_str(),
        os("--leg"),
        os("right"),
        os("--out"),
        dir.join("r").as_os_str(),
    ]));
    assert!(out.contains("no complete repetition"), "{out}");
    let (_, rows) = csv(&dir.join("r/reps.csv"));
    assert!(rows.is_empty());
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn report_bad_input_gives_one_line_errors() {
    let dir = temp_dir("bad");
    let out_dir = dir.join("r");
    let report = |file: &Path, extra: &[&str]| {
        let mut c = bin();
        c.arg("report")
            .arg(file)
            .arg("--out")
            .arg(&out_dir)
            .args(extra);
        c.output().unwrap()
    };
    let missing = dir.join("missing.csv");
    assert_clean_failure(
        &report(&missing, &["--leg", "right"]),
        &["missing.csv", "cannot read"],
    );
    let empty = dir.join("empty.csv");
    std::fs::write(&empty, "").unwrap();
    assert_clean_failure(
        &report(&empty, &["--leg", "right"]),
        &["empty.csv", "empty"],
    );
    let header_only = dir.join("header.csv");
    squat_file(&header_only, 1, |_, _| false);
    assert_clean_failure(
        &report(&header_only, &["--leg", "right"]),
        &["header.csv", "no joint-angle rows"],
    );
    let bad_header = dir.join("badheader.csv");
    std::fs::write(&bad_header, "t,knee\n0,1\n").unwrap();
    assert_clean_failure(
        &report(&bad_header, &["--leg", "right"]),
        &["badheader.csv:1", "expected the header"],
    );
    let garbage = dir.join("garbage.csv");
    squat_file(&garbage, 1, |_, _| true);
    let text = std::fs::read_to_string(&garbage)
        .unwrap()
        .replacen("0.0000", "abc", 1);
    std::fs::write(&garbage, text).unwrap();
    assert_clean_failure(
        &report(&garbage, &["--leg", "right"]),
        &["garbage.csv:2:", "not a finite number"],
    );
    let all_nan = dir.join("nan.csv");
    squat_file(&all_nan, 1, |_, a| {
        *a = [f64::NAN; 7];
        true
    });
    assert_clean_failure(&report(&all_nan, &["--leg", "right"]), &["nan.csv", "NaN"]);
    let short = dir.join("short.csv");
    squat_file(&short, 1, |t, _| t < 0.5);
    assert_clean_failure(
        &report(&short, &["--leg", "right"]),
        &["short.csv", "too short for a repetition"],
    );
    let good = dir.join("good.csv");
    squat_file(&good, 2, |_, _| true);
    assert_clean_failure(&report(&good, &[]), &["leg is not known", "--leg"]);
    assert_clean_failure(
        &report(&good, &["--leg", "both"]),
        &["--leg", "right or left"],
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn write_report_reads_the_session_from_a_recording_header() {
    let dir = temp_dir("lib");
    let rec = dir.join("rec.csv");
    std::fs::write(
        &rec,
        "# imupose recording (interfaces.md §2 CSV)\n# started_utc: 2026-12-14T03:21:42Z\n# session_id: S-0042\n# --- session file begin ---\n# [subject]\n# height = 1.64\n# sex = \"male\"\n# leg = \"left\"\n# --- session file end ---\ntime_s,sensor,gyro_x,gyro_y,gyro_z,accel_x,accel_y,accel_z\n",
    )
    .unwrap();
    let f = dir.join("a.csv");
    squat_file(&f, 3, |_, _| true);
    let (angles, _) = imupose_formats::recording::read_angles_with(&f, true).unwrap();
    let w = imupose_offline::report::write_report(&angles, Some(&rec), &dir.join("r")).unwrap();
    assert_eq!(w.reps, 3);
    let html = std::fs::read_to_string(dir.join("r/report.html")).unwrap();
    for s in ["S-0042", "2026-12-14T03:21:42Z", ">Left<", "1.64 m", "male"] {
        assert!(html.contains(s), "{s} not in the report");
    }
    let e = imupose_offline::report::write_report(&angles, None, &dir.join("r2")).unwrap_err();
    assert!(format!("{e:#}").contains("leg is not known"));
    std::fs::remove_dir_all(&dir).ok();
}

fn mot(path: &Path) -> (Vec<String>, Vec<String>, Vec<Vec<f64>>) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut header = Vec::new();
    let mut lines = text.lines();
    for l in lines.by_ref() {
        header.push(l.to_string());
        if l == "endheader" {
            break;
        }
    }
    let cols: Vec<String> = lines
        .next()
        .unwrap()
        .split('\t')
        .map(String::from)
        .collect();
    let rows = lines
        .map(|l| l.split('\t').map(|v| v.parse().unwrap()).collect())
        .collect();
    (header, cols, rows)
}

#[test]
fn export_writes_opensim_files_for_either_leg() {
    let dir = temp_dir("export");
    let f = dir.join("a.csv");
    squat_file(&f, 2, |t, a| {
        if (3.0..3.01).contains(&t) {
            a[4] = f64::NAN;
        }
        true
    });
    for (leg, s) in [("right", "r"), ("left", "l")] {
        for fmt in ["mot", "sto"] {
            let out = dir.join(format!("a_{leg}.{fmt}"));
            let msg = ok(&run(&[
                os("export"),
                f.as_os_str(),
                os("--format"),
                os(fmt),
                os("--leg"),
                os(leg),
                os("--out"),
                out.as_os_str(),
            ]));
            assert!(msg.contains("rows with NaN angles left out"), "{msg}");
            let (h, cols, rows) = mot(&out);
            assert_eq!(h[0], "a");
            assert_eq!(
                &h[1..],
                [
                    "version=1",
                    &format!("nRows={}", rows.len()),
                    "nColumns=8",
                    "inDegrees=yes",
                    "endheader"
                ]
            );
            let want: Vec<String> = [
                "time",
                "hip_flexion_",
                "hip_adduction_",
                "hip_rotation_",
                "knee_angle_",
                "ankle_angle_",
                "imupose_ankle_internal_rotation_",
                "imupose_ankle_adduction_",
            ]
            .iter()
            .enumerate()
            .map(|(i, c)| {
                if i == 0 {
                    c.to_string()
                } else {
                    format!("{c}{s}")
                }
            })
            .collect();
            assert_eq!(cols, want);
            let (_, src) = csv(&f);
            assert_eq!(rows.len(), src.len() - 2, "two NaN rows dropped");
            // the deepest row: knee negative in flexion, ankle = dorsiflexion
            let deep = rows.iter().max_by(|a, b| b[4].total_cmp(&a[4])).unwrap();
            assert!((deep[4] + 70.0).abs() < 0.01, "{deep:?}");
            assert!((deep[5] - 21.0).abs() < 0.01);
            assert!((deep[6] - 7.0).abs() < 0.01 && (deep[7] - 3.5).abs() < 0.01);
            // the hip coordinates differ from the contract's angles by the rotation order
            assert!(deep[1] > 30.0 && deep[2] > 0.0);
        }
    }
    // csv: the contract's columns, a time window, re-timed
    let out = dir.join("cut.csv");
    ok(&run(&[
        os("export"),
        f.as_os_str(),
        os("--format"),
        os("csv"),
        os("--from"),
        os("2.5"),
        os("--to"),
        os("4.5"),
        os("--zero-time"),
        os("--out"),
        out.as_os_str(),
    ]));
    let (angles, _) = imupose_formats::recording::read_angles_with(&out, false).unwrap();
    assert_eq!(angles.len(), 401 - 2);
    assert!((angles[0].0).abs() < 1e-9 && (angles.last().unwrap().0 - 2.0).abs() < 1e-9);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn export_bad_input_gives_one_line_errors() {
    let dir = temp_dir("exportbad");
    let f = dir.join("a.csv");
    squat_file(&f, 1, |_, _| true);
    let out = dir.join("o.mot");
    let export = |args: &[&str]| {
        let mut c = bin();
        c.arg("export").arg(&f).arg("--out").arg(&out).args(args);
        c.output().unwrap()
    };
    assert_clean_failure(
        &export(&["--format", "c3d", "--leg", "right"]),
        &["--format", "mot, sto or csv"],
    );
    assert_clean_failure(&export(&["--format", "mot"]), &["leg is not known"]);
    assert_clean_failure(
        &export(&["--format", "mot", "--leg", "right", "--from", "100"]),
        &["a.csv", "no rows to export"],
    );
    let missing = dir.join("nope.csv");
    let o = bin()
        .arg("export")
        .arg(&missing)
        .args(["--format", "mot", "--leg", "right", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert_clean_failure(&o, &["nope.csv", "cannot read"]);
    let o = bin()
        .arg("export")
        .arg(&f)
        .args(["--format", "mot", "--leg", "right", "--out"])
        .arg(dir.join("no/such/dir/o.mot"))
        .output()
        .unwrap();
    assert_clean_failure(&o, &["o.mot", "cannot create"]);
    std::fs::remove_dir_all(&dir).ok();
}
