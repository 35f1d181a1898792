//! Schema 3: each repetition's time-normalised curves, stored when a session is indexed
//! and read back with their mean ± SD ([`Archive::curves`]); a schema-2 index opens,
//! migrated, its sessions without curves until reindexed; a session's report files are
//! found by plain name only ([`Archive::report_file`]).

use std::path::{Path, PathBuf};

use imupose_archive::{Archive, CURVE_POINTS, CURVE_QUANTITIES, MIGRATIONS, SCHEMA_VERSION};
use imupose_testkit::daemon::demo_files;

const ID: &str = "S2-2026-12-20T10-00-00Z";

/// A daemon-style recording of the demo's squats in `dir` (header with the session id and
/// the embedded session, the demo's rows, the `ended_utc` trailer).
fn daemon_recording(dir: &Path) -> PathBuf {
    let (rec, session) = demo_files();
    let session = std::fs::read_to_string(session).unwrap().replacen(
        "[subject]\n",
        "[subject]\npatient = \"P-0042\"\n",
        1,
    );
    assert!(session.contains("P-0042"));
    let mut text = String::new();
    imupose_formats::recording::push_header(
        &mut text,
        "2026-12-20T10:00:00Z",
        &[format!("session id: {ID} (POST /api/session)")],
        Some(&session),
    );
    let mut out = text;
    for l in std::fs::read_to_string(rec).unwrap().lines() {
        if !l.starts_with('#') && !l.starts_with("time_s") {
            out.push_str(l);
            out.push('\n');
        }
    }
    out.push_str("# ended_utc: 2026-12-20T10:00:23Z\n");
    let p = dir.join(format!("{ID}.csv"));
    std::fs::write(&p, out).unwrap();
    p
}

#[test]
fn curves_are_stored_and_read_with_mean_and_sd() {
    let dir = imupose_testkit::temp_dir("archive-curves");
    let rec = daemon_recording(&dir);
    let a = Archive::open(&dir).unwrap();
    assert_eq!(a.index_recording(&rec).unwrap(), ID);
    let d = a.session(ID).unwrap().expect("indexed");
    assert_eq!(d.summary.patient.as_deref(), Some("P-0042"));
    let n = d.repetitions.len();
    assert!(n >= 3, "the demo's squats: {n}");
    let c = a.curves(ID).unwrap().expect("curves");
    assert_eq!(c.id, ID);
    assert_eq!(c.points, CURVE_POINTS);
    assert_eq!(c.reps, (1..=n as u64).collect::<Vec<_>>());
    assert_eq!(c.curves.len(), CURVE_QUANTITIES.len());
    let knee = &c.curves["knee_flexion"];
    assert_eq!(knee.reps.len(), n);
    assert!(knee.reps.iter().all(|r| r.len() == CURVE_POINTS));
    // each repetition's curve peaks near its stored peak knee flexion (the curve is the
    // smoothed angle resampled: within a few degrees)
    for (r, row) in knee.reps.iter().zip(&d.repetitions) {
        let top = r.iter().flatten().cloned().fold(f64::MIN, f64::max);
        let peak = row.peak_knee_flexion_deg.unwrap();
        assert!((top - peak).abs() < 5.0, "curve top {top} vs peak {peak}");
        // standing at both ends, deep in between
        assert!(top > r[0].unwrap() + 20.0, "{r:?}");
        assert!(top > r[100].unwrap() + 20.0, "{r:?}");
    }
    // the mean and SD are those of the repetitions at each point
    for i in [0, 37, 50, 100] {
        let v: Vec<f64> = knee.reps.iter().map(|r| r[i].unwrap()).collect();
        let m = v.iter().sum::<f64>() / v.len() as f64;
        let sd = (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len() - 1) as f64).sqrt();
        assert!((knee.mean[i].unwrap() - m).abs() < 1e-9, "point {i}");
        assert!((knee.sd[i].unwrap() - sd).abs() < 1e-9, "point {i}");
    }
    // by the daemon's session id too; unknown: none
    assert_eq!(a.curves(ID).unwrap().unwrap().reps.len(), n);
    assert!(a.curves("S9-nothing").unwrap().is_none());
    // indexed again (reindex): replaced, not doubled
    a.index_recording(&rec).unwrap();
    assert_eq!(a.curves(ID).unwrap().unwrap().curves["fppa"].reps.len(), n);

    // report files: plain names of regular files in the session's report directory only
    let html = a.report_file(ID, "report.html").unwrap().expect("report");
    assert!(html.ends_with(format!("{ID}-report/report.html")));
    assert!(a.report_file(ID, "reps.csv").unwrap().is_some());
    std::fs::write(dir.join("secret.txt"), "x").unwrap();
    let report_dir = dir.join(format!("{ID}-report"));
    std::fs::create_dir_all(report_dir.join("sub")).unwrap();
    std::os::unix::fs::symlink(dir.join("secret.txt"), report_dir.join("link.txt")).unwrap();
    std::fs::write(report_dir.join(".hidden"), "x").unwrap();
    for bad in [
        "../secret.txt",
        "..",
        ".",
        "",
        ".hidden",
        "sub",
        "link.txt",
        "nothing.html",
        "/etc/passwd",
        "report.html/",
        "a\\b",
    ] {
        assert_eq!(a.report_file(ID, bad).unwrap(), None, "{bad:?}");
    }
    assert_eq!(a.report_file("S9-nothing", "report.html").unwrap(), None);

    // deleting the patient takes the curves too (cascade)
    drop(a);
    let a = Archive::open(&dir).unwrap();
    a.delete_patient("P-0042").unwrap();
    assert!(a.curves(ID).unwrap().is_none());
    drop(a);
    let a = Archive::open(&dir).unwrap();
    assert_eq!(a.integrity().unwrap(), "ok");
}

/// An index written at schema 2 (before the curves) with one session opens, migrated to
/// schema 3: the session reads as before, with no curves (empty, not an error).
#[test]
fn a_schema_2_index_opens_without_curves() {
    let dir = imupose_testkit::temp_dir("archive-v2");
    {
        let c = rusqlite::Connection::open(Archive::index_path(&dir)).unwrap();
        for sql in &MIGRATIONS[..2] {
            c.execute_batch(sql).unwrap();
        }
        c.pragma_update(None, "user_version", 2).unwrap();
        c.execute_batch(
            "INSERT INTO sessions (id, session_id, patient, started_utc, ended_utc, state, leg, height_m, sex, recording, report, reps, quality)
             VALUES ('S2-2026-12-02T09-00-00Z', 'S2-2026-12-02T09-00-00Z', 'P-0007', '2026-12-02T09:00:00Z', '2026-12-02T09:05:00Z',
                     'ended', 'left', 1.64, 'female', 'S2-2026-12-02T09-00-00Z.csv', NULL, 1, 'ok');
             INSERT INTO reps (session, rep, start_s, end_s, duration_s, peak_knee_flexion_deg, returned_to_standing)
             VALUES ('S2-2026-12-02T09-00-00Z', 1, 1.0, 4.0, 3.0, 61.5, 1);",
        )
        .unwrap();
    }
    let a = Archive::open_existing(&dir).unwrap();
    assert_eq!(SCHEMA_VERSION, 3);
    assert_eq!(a.schema_version().unwrap(), 3);
    let d = a.session("S2-2026-12-02T09-00-00Z").unwrap().unwrap();
    assert_eq!(d.summary.quality.as_deref(), Some("ok"));
    assert_eq!(d.repetitions[0].peak_knee_flexion_deg, Some(61.5));
    let c = a.curves("S2-2026-12-02T09-00-00Z").unwrap().unwrap();
    assert!(c.reps.is_empty());
    assert!(c.curves["knee_flexion"].reps.is_empty());
    assert!(c.curves["knee_flexion"].mean.iter().all(Option::is_none));
    assert_eq!(
        a.report_file("S2-2026-12-02T09-00-00Z", "report.html")
            .unwrap(),
        None
    );
}
