//! The archive end to end (docs/archive.md): sessions made by `imupose run` (the demo
//! replay standing in for the sensors, `[record]` on), indexed by the daemon at start and
//! end; `kill -9` in the middle of a session; `imupose archive list/show/reindex/export/
//! delete` on what is left; the index deleted and rebuilt from the recordings; a deleted
//! patient's id in no byte of any file of the archive.

use std::path::{Path, PathBuf};
use std::process::Output;
use std::time::{Duration, Instant};

use imupose_testkit::daemon::{demo_files, write_replay_config_of};
use imupose_testkit::http::{WebDaemon, post_json};
use imupose_testkit::{bin, temp_dir};

fn archive(args: &[&str], dir: &Path) -> Output {
    bin()
        .arg("archive")
        .args(args)
        .arg("--dir")
        .arg(dir)
        .output()
        .unwrap()
}

fn ok(out: Output) -> String {
    imupose_testkit::ok_stdout(&out)
}

/// A daemon replaying the demo in real time, looping, recording into `recs`, its config
/// session (S1) for patient `P-0001`.
fn daemon(dir: &Path, recs: &Path) -> WebDaemon {
    let session = dir.join("session.toml");
    std::fs::write(
        &session,
        "[subject]\nheight = 1.72\nsex = \"female\"\nleg = \"right\"\npatient = \"P-0001\"\n",
    )
    .unwrap();
    let (rec, _) = demo_files();
    let cfg = write_replay_config_of(
        dir,
        &rec,
        &session,
        true,
        true,
        &format!(
            "[serve]\ntcp = \"127.0.0.1:0\"\nhttp = \"127.0.0.1:0\"\n[record]\nenabled = true\ndir = {:?}\n",
            recs.display().to_string()
        ),
    );
    WebDaemon::spawn(&cfg)
}

fn start_session(d: &WebDaemon, patient: Option<&str>, height: f64) -> String {
    let p = patient
        .map(|p| format!(", \"patient\": \"{p}\""))
        .unwrap_or_default();
    let body = format!("{{\"subject\": {{\"height\": {height}, \"leg\": \"right\"{p}}}}}");
    let r = post_json(d.http, "/api/session", &body);
    assert_eq!(r.status, 200, "{}", r.text());
    r.json()["id"].as_str().unwrap().to_string()
}

/// `archive list` rows: (session, patient, state, reps, quality).
fn rows(list: &str) -> Vec<Vec<String>> {
    list.lines()
        .skip(1)
        .map(|l| l.split_whitespace().map(String::from).collect())
        .collect()
}

fn every_file(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        let p = e.path();
        if p.is_dir() {
            every_file(&p, out);
        } else {
            out.push(p);
        }
    }
}

fn files_holding(dir: &Path, needle: &[u8]) -> Vec<PathBuf> {
    let mut files = Vec::new();
    every_file(dir, &mut files);
    files
        .into_iter()
        .filter(|p| {
            let b = std::fs::read(p).unwrap_or_default();
            b.windows(needle.len()).any(|w| w == needle)
        })
        .collect()
}

#[test]
fn five_sessions_a_kill_9_a_lost_index_and_a_deleted_patient() {
    let dir = temp_dir("archive-e2e");
    let recs = dir.join("recordings");
    let mut d = daemon(&dir, &recs);
    std::thread::sleep(Duration::from_secs(4));
    // S1 (P-0001, from the config), then S2…S5; S5 is live when the daemon is killed
    let mut ids = Vec::new();
    for (patient, height) in [
        (Some("P-0042"), 1.64),
        (Some("P-0099"), 1.80),
        (Some("P-0042"), 1.65),
        (Some("P-0042"), 1.66),
    ] {
        ids.push(start_session(&d, patient, height));
        std::thread::sleep(Duration::from_secs(6));
    }
    // the previous sessions' reports are written on a worker: wait for the last one
    let t = Instant::now();
    while !recs.join(format!("{}-report/reps.csv", ids[2])).exists() {
        assert!(
            t.elapsed() < Duration::from_secs(30),
            "no report of {}",
            ids[2]
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    std::thread::sleep(Duration::from_millis(500));
    d.proc.child.kill().unwrap(); // SIGKILL
    d.proc.child.wait().unwrap();

    // Readable, every session in it, the live one ended by the crash.
    let list = ok(archive(&["list"], &recs));
    eprintln!("after kill -9:\n{list}");
    let r = rows(&list);
    assert_eq!(r.len(), 5, "{list}");
    assert_eq!(r[0][1], "P-0001");
    // the config's session is filed under its id, as the API's are
    assert!(r[0][0].starts_with("S1-"), "{list}");
    let first = recs.join(format!("{}.csv", r[0][0]));
    let head = std::fs::read_to_string(&first).unwrap();
    assert!(
        head.lines()
            .take(12)
            .any(|l| l.starts_with(&format!("# session id: {} ", r[0][0]))),
        "{}",
        first.display()
    );
    for (row, id) in r[1..].iter().zip(&ids) {
        assert_eq!(&row[0], id);
    }
    assert!(r[..4].iter().all(|x| x[3] == "ended"), "{list}");
    assert_eq!(r[4][3], "crashed", "{list}");
    assert!(list.lines().nth(5).unwrap().ends_with("not computed"));
    let show = ok(archive(&["show", &ids[3]], &recs));
    assert!(show.contains("state        crashed"), "{show}");
    let live_rec = recs.join(format!("{}.csv", ids[3]));
    assert!(show.contains(&live_rec.display().to_string()), "{show}");
    let rec = imupose_formats::recording::Recording::read_csv(&live_rec).unwrap();
    assert!(
        rec.samples.len() > 1000,
        "the recording up to the kill: {} samples",
        rec.samples.len()
    );
    // a patient's last body, for the session form
    let pats = ok(archive(&["patients"], &recs));
    assert!(pats.contains("P-0042") && pats.contains("1.66 m"), "{pats}");

    // reindex: the crashed session's metrics, from its recording up to the kill
    ok(bin()
        .args(["archive", "reindex"])
        .arg(&recs)
        .output()
        .unwrap());
    let list = ok(archive(&["list"], &recs));
    assert_eq!(rows(&list)[4][3], "crashed");
    assert!(!list.contains("not computed"), "{list}");
    let json: serde_json::Value =
        serde_json::from_str(&ok(archive(&["show", &ids[0], "--json"], &recs))).unwrap();
    assert_eq!(json["patient"], "P-0042");
    assert!(
        !json["repetitions"].as_array().unwrap().is_empty(),
        "{json}"
    );
    assert!(json["quality"].as_str().unwrap().len() >= 2);
    assert_eq!(
        json["software"],
        format!("imupose {}", env!("CARGO_PKG_VERSION"))
    );

    // The index lost: rebuilt from the recordings, the same.
    for e in std::fs::read_dir(&recs).unwrap().flatten() {
        if e.file_name()
            .to_string_lossy()
            .starts_with("imupose-archive.sqlite")
        {
            std::fs::remove_file(e.path()).unwrap();
        }
    }
    assert!(!archive(&["list"], &recs).status.success());
    ok(bin()
        .args(["archive", "reindex"])
        .arg(&recs)
        .output()
        .unwrap());
    let rebuilt = ok(archive(&["list"], &recs));
    assert_eq!(rebuilt, list, "rebuilt from the recordings");
    // a damaged index is moved aside and rebuilt
    std::fs::write(
        recs.join("imupose-archive.sqlite"),
        b"not a database, just bytes",
    )
    .unwrap();
    let out = ok(bin()
        .args(["archive", "reindex"])
        .arg(&recs)
        .output()
        .unwrap());
    assert!(out.contains("moved aside"), "{out}");
    assert_eq!(ok(archive(&["list"], &recs)), list);
    for e in std::fs::read_dir(&recs).unwrap().flatten() {
        if e.file_name().to_string_lossy().contains(".damaged-") {
            std::fs::remove_file(e.path()).unwrap();
        }
    }

    // Export: the patient's recordings, reports, every repetition.
    let out = dir.join("export");
    ok(bin()
        .args(["archive", "export", "--patient", "P-0042", "--out"])
        .arg(&out)
        .arg("--dir")
        .arg(&recs)
        .output()
        .unwrap());
    for id in [&ids[0], &ids[2], &ids[3]] {
        assert!(out.join(format!("{id}.csv")).is_file(), "{id}");
        assert!(
            out.join(format!("{id}-report/report.html")).is_file(),
            "{id}"
        );
    }
    assert!(
        !out.join(format!("{}.csv", ids[1])).exists(),
        "not another patient's"
    );
    let reps = std::fs::read_to_string(out.join("repetitions.csv")).unwrap();
    assert!(reps.lines().count() >= 4, "{reps}");
    assert!(reps.lines().skip(1).all(|l| !l.starts_with(&ids[1])));

    // Delete: nothing of P-0042 in any byte of any file of the archive.
    assert!(!files_holding(&recs, b"P-0042").is_empty());
    let out = ok(archive(&["delete", "--patient", "P-0042"], &recs));
    assert!(out.starts_with("deleted 3 session(s)"), "{out}");
    assert_eq!(files_holding(&recs, b"P-0042"), Vec::<PathBuf>::new());
    let list = ok(archive(&["list"], &recs));
    let r = rows(&list);
    assert_eq!(r.len(), 2, "{list}");
    assert_eq!(r[0][1], "P-0001");
    assert_eq!(r[1][1], "P-0099");
    let a = imupose_archive::Archive::open_existing(&recs).unwrap();
    assert_eq!(a.integrity().unwrap(), "ok");
    // bad ids never reach a path or a query
    let e = archive(&["delete", "--patient", "../x"], &recs);
    assert!(!e.status.success());
    assert!(String::from_utf8_lossy(&e.stderr).contains("--patient"));
    std::fs::remove_dir_all(&dir).ok();
}

/// `kill -9` at several points of a daemon's life (just started, just after a session
/// switch, during a session) leaves an index SQLite finds intact, with every session whose
/// recording was opened, none left `live`.
#[test]
fn kill_9_at_any_point_leaves_a_readable_index() {
    let dir = temp_dir("archive-kill");
    let recs = dir.join("recordings");
    for (k, (wait_ms, switch)) in [(300u64, false), (1500, true), (2500, false), (800, true)]
        .into_iter()
        .enumerate()
    {
        let mut d = daemon(&dir, &recs);
        if switch {
            std::thread::sleep(Duration::from_millis(wait_ms));
            start_session(&d, Some("P-0007"), 1.7);
        } else {
            std::thread::sleep(Duration::from_millis(wait_ms));
        }
        d.proc.child.kill().unwrap();
        d.proc.child.wait().unwrap();
        let index = recs.join("imupose-archive.sqlite");
        if !index.exists() {
            // killed before its first recording opened: nothing to index yet
            assert_eq!(k, 0, "kill {k}: no index");
            continue;
        }
        let a = imupose_archive::Archive::open_existing(&recs).unwrap();
        assert_eq!(a.integrity().unwrap(), "ok", "kill {k}");
        let all = a.sessions(&imupose_archive::PatientFilter::All).unwrap();
        assert!(all.iter().all(|s| s.state != "live"), "kill {k}: {all:?}");
        let recordings = std::fs::read_dir(&recs)
            .unwrap()
            .flatten()
            .filter(|e| e.file_name().to_string_lossy().ends_with(".csv"))
            .count();
        assert_eq!(all.len(), recordings, "kill {k}: every recording indexed");
        drop(a);
        ok(archive(&["list"], &recs));
    }
    std::fs::remove_dir_all(&dir).ok();
}
