//! The archive on PostgreSQL end to end (docs/archive.md, "Several stations"): two
//! daemons (`imupose run` replaying the demo, `[archive] url` naming one server, two
//! station names) record six sessions at the same time, five of one patient; the History
//! routes of one
//! (`GET /api/patients`, `/api/patients/{id}/sessions`, `/api/sessions/{id}`, its report)
//! show the other's sessions too; `imupose archive list/delete --config` on the server;
//! after the delete no byte of the patient is in any file of the server's data directory;
//! a daemon whose server cannot be reached records anyway and uploads with `reindex`.
//!
//! One server (`imupose_testkit::pg`) for the binary; skipped with a message when
//! PostgreSQL is not installed, failed under `CI=true`.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use imupose_testkit::daemon::{demo_files, write_replay_config_of};
use imupose_testkit::http::{WebDaemon, get, post_json};
use imupose_testkit::pg::PgServer;
use imupose_testkit::{bin, ok_stdout, temp_dir};

/// A station: its directory, config and recordings.
struct Station {
    cfg: PathBuf,
    recs: PathBuf,
}

fn station(root: &Path, name: &str, url: &str, patient: &str) -> Station {
    let dir = root.join(name);
    std::fs::create_dir_all(&dir).unwrap();
    let recs = dir.join("recordings");
    let session = dir.join("session.toml");
    std::fs::write(
        &session,
        format!(
            "[subject]\nheight = 1.70\nsex = \"female\"\nleg = \"right\"\npatient = \"{patient}\"\n"
        ),
    )
    .unwrap();
    let (rec, _) = demo_files();
    let cfg = write_replay_config_of(
        &dir,
        &rec,
        &session,
        true,
        true,
        &format!(
            "[serve]\ntcp = \"127.0.0.1:0\"\nhttp = \"127.0.0.1:0\"\n[record]\nenabled = true\ndir = {:?}\n[archive]\nurl = {url:?}\nstation = {name:?}\n",
            recs.display().to_string()
        ),
    );
    Station { cfg, recs }
}

fn start_session(d: &WebDaemon, patient: &str, height: f64) -> String {
    let body = format!(
        "{{\"subject\": {{\"height\": {height}, \"leg\": \"right\", \"patient\": \"{patient}\"}}}}"
    );
    let r = post_json(d.http, "/api/session", &body);
    assert_eq!(r.status, 200, "{}", r.text());
    r.json()["id"].as_str().unwrap().to_string()
}

/// Stops a daemon as systemd does (its last session ends and is indexed); returns its
/// log.
fn stop(mut d: WebDaemon) -> Vec<String> {
    d.proc.signal("TERM");
    let t = Instant::now();
    while d.proc.child.try_wait().unwrap().is_none() {
        assert!(
            t.elapsed() < Duration::from_secs(30),
            "the daemon did not stop"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let mut log = Vec::new();
    while let Ok(l) = d.proc.log.recv_timeout(Duration::from_secs(2)) {
        log.push(l);
    }
    log
}

fn archive(args: &[&str], cfg: &Path) -> String {
    ok_stdout(
        &bin()
            .arg("archive")
            .args(args)
            .arg("--config")
            .arg(cfg)
            .output()
            .unwrap(),
    )
}

#[test]
fn two_stations_share_one_postgresql_archive() {
    let Some(server) = PgServer::start() else {
        return;
    };
    let t0 = Instant::now();
    let url = server.create_db("clinic");
    let root = temp_dir("archive-pg");
    let a = station(&root, "station-a", &url, "P-0042");
    let b = station(&root, "station-b", &url, "P-0042");
    // a third station whose server cannot be reached (a password in its URL)
    let sc = station(
        &root,
        "station-c",
        "postgres://postgres:s3cret@%2Fnonexistent%2Fsock/clinic",
        "P-0077",
    );
    let dc = WebDaemon::spawn(&sc.cfg);
    // both daemons record at once, three sessions each: P-0042's five, P-0099's one
    let (da, db) = (WebDaemon::spawn(&a.cfg), WebDaemon::spawn(&b.cfg));
    std::thread::sleep(Duration::from_secs(4));
    let a2 = start_session(&da, "P-0042", 1.71);
    let b2 = start_session(&db, "P-0042", 1.71);
    std::thread::sleep(Duration::from_secs(5));
    let a3 = start_session(&da, "P-0042", 1.72);
    let b3 = start_session(&db, "P-0099", 1.80);
    std::thread::sleep(Duration::from_secs(5));
    stop(db);
    // C recorded all along, warning that its sessions are not in the archive, never
    // printing the password
    let c_log = stop(dc).join("\n");
    assert!(c_log.contains("cannot connect"), "{c_log}");
    assert!(!c_log.contains("s3cret"), "{c_log}");
    assert!(
        std::fs::read_dir(&sc.recs)
            .unwrap()
            .flatten()
            .any(|e| e.file_name().to_string_lossy().ends_with(".csv")),
        "C's recording"
    );

    // A's History routes show B's sessions (B's recordings are on B only)
    let t = Instant::now();
    let sessions = loop {
        let r = get(da.http, "/api/patients/P-0042/sessions");
        assert_eq!(r.status, 200, "{}", r.text());
        let j = r.json();
        let s = j["sessions"].as_array().unwrap().clone();
        let ended = s.iter().filter(|x| x["state"] == "ended").count();
        // A's S1 and S2 ended, its S3 live; B's S1 and S2 ended
        if s.len() == 5 && ended == 4 {
            break s;
        }
        assert!(t.elapsed() < Duration::from_secs(30), "{j}");
        std::thread::sleep(Duration::from_millis(300));
    };
    let stations: Vec<&str> = sessions
        .iter()
        .map(|s| s["station"].as_str().unwrap())
        .collect();
    assert_eq!(stations.iter().filter(|s| **s == "station-b").count(), 2);
    // oldest first across the stations: each station's sessions in their order
    let b_ids: Vec<&str> = sessions
        .iter()
        .filter(|s| s["station"] == "station-b")
        .map(|s| s["id"].as_str().unwrap())
        .collect();
    assert_eq!(b_ids[1], format!("station-b.{b2}"), "{b_ids:?}");
    let b1 = sessions
        .iter()
        .find(|s| s["station"] == "station-b")
        .unwrap();
    let b1_id = b1["id"].as_str().unwrap().to_string();
    assert!(b1_id.starts_with("station-b."), "{b1_id}");
    // (its 4 s may hold no whole squat: the repetitions are checked on B's second)
    assert!(b1["reps"].is_u64(), "{b1}");
    let pats = get(da.http, "/api/patients").json();
    let p = pats["patients"].as_array().unwrap();
    assert_eq!(p.len(), 2, "{pats}");
    assert_eq!(p[1]["patient"], "P-0099");
    let d = get(da.http, &format!("/api/sessions/{b1_id}")).json();
    assert_eq!(d["patient"], "P-0042");
    let curves = get(da.http, &format!("/api/sessions/{b1_id}/curves"));
    assert_eq!(curves.status, 200);
    // B's report, served by A from the server, as B wrote it
    let rep = get(da.http, &format!("/api/sessions/{b1_id}/report"));
    assert_eq!(rep.status, 200, "{}", rep.text());
    let stem = b1_id.strip_prefix("station-b.").unwrap();
    let local = std::fs::read(b.recs.join(format!("{stem}-report/report.html"))).unwrap();
    assert_eq!(rep.body, local);
    // B's third session, by the archive's id (the daemon's session id names A's own
    // first: A's daemon may have given the same one)
    let d = get(da.http, &format!("/api/sessions/station-b.{b3}")).json();
    assert_eq!(d["patient"], "P-0099");
    assert_eq!(d["station"], "station-b");
    assert!(!d["repetitions"].as_array().unwrap().is_empty(), "{d}");
    let id = d["id"].as_str().unwrap();
    let c = get(da.http, &format!("/api/sessions/{id}/curves")).json();
    assert!(!c["reps"].as_array().unwrap().is_empty(), "{c}");
    stop(da);

    // the CLI on A's config: every session of both stations, all ended
    let t = Instant::now();
    let list = loop {
        let l = archive(&["list"], &a.cfg);
        if l.lines().skip(1).filter(|l| l.contains(" ended ")).count() == 6 {
            break l;
        }
        assert!(t.elapsed() < Duration::from_secs(30), "{l}");
        std::thread::sleep(Duration::from_millis(300));
    };
    assert_eq!(list.lines().count(), 7, "{list}");
    for id in [
        format!("station-a.{a2}"),
        format!("station-a.{a3}"),
        format!("station-b.{b2}"),
        format!("station-b.{b3}"),
    ] {
        assert!(list.contains(&id), "{id}: {list}");
    }
    // no SQLite index beside the recordings: the server is the archive
    assert!(!imupose_archive::Archive::index_path(&a.recs).exists());

    // delete from A: every row of P-0042 from both stations, and their bytes
    server.psql("clinic", "CHECKPOINT");
    assert!(!server.files_holding(b"P-0042").is_empty());
    let out = archive(&["delete", "--patient", "P-0042"], &a.cfg);
    assert!(out.starts_with("deleted 5 session(s)"), "{out}");
    assert!(out.contains("other stations too: station-b"), "{out}");
    server.psql("clinic", "CHECKPOINT");
    assert_eq!(server.files_holding(b"P-0042"), Vec::<PathBuf>::new());
    let list = archive(&["list"], &a.cfg);
    assert_eq!(list.lines().count(), 2, "{list}");
    assert!(list.contains("P-0099"));
    // A's own recordings of the patient went with it; B keeps its own until deleted there
    let holding = |dir: &Path| {
        std::fs::read_dir(dir)
            .unwrap()
            .flatten()
            .filter(|e| e.path().is_file())
            .filter(|e| {
                std::fs::read(e.path())
                    .unwrap()
                    .windows(6)
                    .any(|w| w == b"P-0042")
            })
            .count()
    };
    assert_eq!(holding(&a.recs), 0);
    assert!(holding(&b.recs) > 0);
    // B reindexes: its recordings go back to the server (the source of truth is local)
    ok_stdout(
        &bin()
            .args(["archive", "reindex"])
            .arg(&b.recs)
            .arg("--config")
            .arg(&b.cfg)
            .output()
            .unwrap(),
    );
    // header, B1 and B2 (P-0042) back, B3 (P-0099)
    assert_eq!(archive(&["list"], &a.cfg).lines().count(), 4);
    let out = archive(&["delete", "--patient", "P-0042"], &b.cfg);
    assert!(out.starts_with("deleted 2 session(s)"), "{out}");
    assert_eq!(holding(&b.recs), 0);
    server.psql("clinic", "CHECKPOINT");
    assert_eq!(server.files_holding(b"P-0042"), Vec::<PathBuf>::new());
    // C's server back: `reindex --config` uploads what it recorded meanwhile
    let good = std::fs::read_to_string(&sc.cfg).unwrap().replace(
        "postgres://postgres:s3cret@%2Fnonexistent%2Fsock/clinic",
        &url,
    );
    let fixed = sc.cfg.with_file_name("fixed.toml");
    std::fs::write(&fixed, good).unwrap();
    ok_stdout(
        &bin()
            .args(["archive", "reindex"])
            .arg(&sc.recs)
            .arg("--config")
            .arg(&fixed)
            .output()
            .unwrap(),
    );
    let list = archive(&["list", "--patient", "P-0077"], &a.cfg);
    assert_eq!(list.lines().count(), 2, "{list}");
    assert!(list.contains("station-c."), "{list}");
    eprintln!(
        "two stations on PostgreSQL: {:.1} s",
        t0.elapsed().as_secs_f64()
    );
}
