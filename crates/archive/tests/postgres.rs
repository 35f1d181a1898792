//! The archive on a real PostgreSQL server (docs/archive.md, "Several stations"), one
//! server for the whole binary (`imupose_testkit::pg`): an archive at schema 1 opens and
//! is migrated; two stations index their recordings at the same time and lose nothing
//! (the same file name on both kept apart); a third station reads every session, its
//! curves, its report files and its recording; a patient's delete leaves no row and no
//! byte of theirs in the server's data directory.
//!
//! Skipped with a message when PostgreSQL is not installed, failed under `CI=true`.

use std::path::{Path, PathBuf};

use imupose_archive::{
    Archive, PG_MIGRATIONS, PatientFilter, PgSettings, Store, redacted, report_dir_of,
};
use imupose_testkit::daemon::demo_files;
use imupose_testkit::pg::PgServer;

fn store(url: &str, station: &str) -> Store {
    Store::Postgres(PgSettings {
        url: url.into(),
        station: station.into(),
        password_file: None,
        ca_file: None,
    })
}

/// A daemon-style recording of the demo's squats in `dir`, session `id` of `patient`
/// (header with the session id and the embedded session, the `ended_utc` trailer).
fn daemon_recording(dir: &Path, id: &str, patient: &str, started: &str) -> PathBuf {
    let (rec, session) = demo_files();
    let session = std::fs::read_to_string(session).unwrap().replacen(
        "[subject]\n",
        &format!("[subject]\npatient = \"{patient}\"\n"),
        1,
    );
    let mut out = String::new();
    imupose_formats::recording::push_header(
        &mut out,
        started,
        &[format!("session id: {id} (POST /api/session)")],
        Some(&session),
    );
    for l in std::fs::read_to_string(rec).unwrap().lines() {
        if !l.starts_with('#') && !l.starts_with("time_s") {
            out.push_str(l);
            out.push('\n');
        }
    }
    out.push_str("# ended_utc: 2026-12-20T10:00:23Z\n");
    let p = dir.join(format!("{id}.csv"));
    std::fs::write(&p, out).unwrap();
    p
}

#[test]
fn the_archive_on_postgresql() {
    let Some(server) = PgServer::start() else {
        return;
    };
    let t = std::time::Instant::now();
    an_archive_at_schema_1_is_migrated(&server);
    tls_to_the_server_is_used_and_checked(&server);
    two_stations_at_once_lose_nothing_and_a_delete_leaves_nothing(&server);
    eprintln!("PostgreSQL tests: {:.1} s", t.elapsed().as_secs_f64());
}

fn an_archive_at_schema_1_is_migrated(server: &PgServer) {
    let url = server.create_db("old");
    server.psql("old", PG_MIGRATIONS[0]);
    server.psql(
        "old",
        "CREATE TABLE imupose_schema (version BIGINT NOT NULL);
         INSERT INTO imupose_schema VALUES (1);
         INSERT INTO sessions (id, station, session_id, patient, started_utc, state, pid, leg, recording, reps)
           VALUES ('st.S2-2026-12-01T09-00-00Z', 'st', 'S2-2026-12-01T09-00-00Z', 'P-0007', '2026-12-01T09:00:00Z',
                   'ended', NULL, 'left', 'S2-2026-12-01T09-00-00Z.csv', 2),
                  ('st.S3-2026-12-01T10-00-00Z', 'st', NULL, NULL, '2026-12-01T10:00:00Z', 'live', 999999999,
                   'right', 'S3-2026-12-01T10-00-00Z.csv', NULL),
                  ('other.S1-2026-12-01T10-00-00Z', 'other', NULL, NULL, '2026-12-01T10:00:00Z', 'live', 999999999,
                   'right', 'S1-2026-12-01T10-00-00Z.csv', NULL);
         INSERT INTO reps (session, rep, start_s, end_s, duration_s, peak_knee_flexion_deg, returned_to_standing)
           VALUES ('st.S2-2026-12-01T09-00-00Z', 1, 1.0, 3.0, 2.0, 62.1, 1),
                  ('st.S2-2026-12-01T09-00-00Z', 2, 4.0, 6.5, 2.5, 58.4, 1);",
    );
    let dir = imupose_testkit::temp_dir("pg-old");
    let a = Archive::open_with(&dir, &store(&url, "st")).expect("a schema-1 archive opens");
    assert_eq!(a.schema_version().unwrap(), PG_MIGRATIONS.len() as i64);
    assert_eq!(
        server
            .psql("old", "SELECT version FROM imupose_schema")
            .trim(),
        PG_MIGRATIONS.len().to_string()
    );
    let p = a
        .sessions(&PatientFilter::Patient("P-0007".into()))
        .unwrap();
    assert_eq!(p.len(), 1);
    assert_eq!(p[0].station.as_deref(), Some("st"));
    assert_eq!(p[0].reps, Some(2));
    assert_eq!(p[0].quality, None, "schema 1 had no quality");
    let m = p[0].peak_knee_flexion_deg;
    assert!((m.mean.unwrap() - 60.25).abs() < 1e-9, "{m:?}");
    let d = a.session("S2-2026-12-01T09-00-00Z").unwrap().unwrap();
    assert_eq!(d.repetitions[1].peak_knee_flexion_deg, Some(58.4));
    // this station's session, live under a process long gone: crashed; another
    // station's live session is not this station's to judge
    let u = a.sessions(&PatientFilter::Unassigned).unwrap();
    let state = |id: &str| u.iter().find(|s| s.id == id).unwrap().state.clone();
    assert_eq!(state("st.S3-2026-12-01T10-00-00Z"), "crashed");
    assert_eq!(state("other.S1-2026-12-01T10-00-00Z"), "live");
    // opening again (a second station on the migrated schema) changes nothing
    drop(a);
    let b = Archive::open_with(&dir, &store(&url, "st2")).unwrap();
    assert_eq!(b.sessions(&PatientFilter::All).unwrap().len(), 3);
    // a server newer than this build is refused, clearly
    server.psql("old", "UPDATE imupose_schema SET version = 99");
    let e = Archive::open_with(&dir, &store(&url, "st")).err().unwrap();
    assert!(format!("{e:#}").contains("newer"), "{e:#}");
    // an unreachable server is an error naming it without a password
    let e = Archive::open_with(
        &dir,
        &store("postgres://imu:s3cret@%2Fnonexistent%2Fsock/x", "st"),
    )
    .err()
    .unwrap();
    let msg = format!("{e:#}");
    assert!(
        msg.contains("cannot connect") && !msg.contains("s3cret"),
        "{msg}"
    );
    assert!(redacted("postgres://imu:s3cret@h/x").contains("***"));
}

/// Over TCP the server takes TLS only (`hostssl`): the archive connects with rustls, the
/// server's certificate checked against the CA it is given, and refused without it.
fn tls_to_the_server_is_used_and_checked(server: &PgServer) {
    server.create_db("tls");
    let url = server.tcp_url("tls");
    let dir = imupose_testkit::temp_dir("pg-tls");
    let tls = |ca: Option<PathBuf>, url: &str| {
        Archive::open_with(
            &dir,
            &Store::Postgres(PgSettings {
                url: url.into(),
                station: "st".into(),
                password_file: None,
                ca_file: ca,
            }),
        )
    };
    let a = tls(Some(server.ca_file()), &url).expect("TLS with the test CA");
    assert_eq!(a.schema_version().unwrap(), PG_MIGRATIONS.len() as i64);
    assert!(a.sessions(&PatientFilter::All).unwrap().is_empty());
    // the same server without its CA: the certificate is not trusted
    let e = format!("{:#}", tls(None, &url).err().unwrap());
    assert!(
        e.contains("cannot connect") && e.to_lowercase().contains("certificate"),
        "{e}"
    );
    // and without TLS the server refuses TCP: the connection above was TLS
    let plain = url.replace("sslmode=require", "sslmode=disable");
    let e = format!("{:#}", tls(Some(server.ca_file()), &plain).err().unwrap());
    assert!(e.contains("no encryption") || e.contains("pg_hba"), "{e}");
}

fn two_stations_at_once_lose_nothing_and_a_delete_leaves_nothing(server: &PgServer) {
    let url = server.create_db("clinic");
    let root = imupose_testkit::temp_dir("pg-stations");
    let (da, db) = (root.join("a"), root.join("b"));
    std::fs::create_dir_all(&da).unwrap();
    std::fs::create_dir_all(&db).unwrap();
    // five sessions: three on station A, two on B; the same file name on both
    for (dir, id, patient, started) in [
        (
            &da,
            "S2-2026-12-20T10-00-00Z",
            "P-0042",
            "2026-12-20T10:00:00Z",
        ),
        (
            &da,
            "S3-2026-12-21T10-00-00Z",
            "P-0099",
            "2026-12-21T10:00:00Z",
        ),
        (
            &da,
            "S4-2026-12-22T10-00-00Z",
            "P-0042",
            "2026-12-22T10:00:00Z",
        ),
        (
            &db,
            "S2-2026-12-20T10-00-00Z",
            "P-0042",
            "2026-12-20T10:00:30Z",
        ),
        (
            &db,
            "S3-2026-12-23T10-00-00Z",
            "P-0042",
            "2026-12-23T10:00:00Z",
        ),
    ] {
        daemon_recording(dir, id, patient, started);
    }
    // both stations upload at once (`archive reindex` on each)
    let (ua, ub) = (url.clone(), url.clone());
    let (pa, pb) = (da.clone(), db.clone());
    let ta = std::thread::spawn(move || Archive::reindex_with(&pa, &store(&ua, "station-a")));
    let tb = std::thread::spawn(move || Archive::reindex_with(&pb, &store(&ub, "station-b")));
    let (_, ra) = ta.join().unwrap().expect("station A indexes");
    let (_, rb) = tb.join().unwrap().expect("station B indexes");
    assert_eq!((ra.indexed, rb.indexed), (3, 2), "{ra:?} {rb:?}");
    assert!(ra.skipped.is_empty() && rb.skipped.is_empty());
    // nothing written beside the recordings but the reports (no SQLite index)
    assert!(!Archive::index_path(&da).exists());

    // a third station, with no recording of its own, sees all five
    let dc = root.join("c");
    let c = Archive::open_with(&dc, &store(&url, "station-c")).unwrap();
    let all = c.sessions(&PatientFilter::All).unwrap();
    assert_eq!(all.len(), 5, "{all:?}");
    assert_eq!(
        all.iter()
            .filter(|s| s.station.as_deref() == Some("station-a"))
            .count(),
        3
    );
    let ids: Vec<&str> = all.iter().map(|s| s.id.as_str()).collect();
    assert!(
        ids.contains(&"station-a.S2-2026-12-20T10-00-00Z"),
        "{ids:?}"
    );
    assert!(
        ids.contains(&"station-b.S2-2026-12-20T10-00-00Z"),
        "{ids:?}"
    );
    assert!(
        all.iter()
            .all(|s| s.state == "ended" && s.reps.unwrap() >= 3)
    );
    let pats = c.patients().unwrap();
    assert_eq!(pats.len(), 2);
    assert_eq!(pats[0].patient, "P-0042");
    assert_eq!(pats[0].sessions, 4);
    let p42 = c
        .sessions(&PatientFilter::Patient("P-0042".into()))
        .unwrap();
    assert_eq!(p42.len(), 4);
    // oldest first, across stations
    assert_eq!(p42[1].id, "station-b.S2-2026-12-20T10-00-00Z");
    // what History and the report need, from another station's session
    let id = "station-b.S3-2026-12-23T10-00-00Z";
    let curves = c.curves(id).unwrap().unwrap();
    assert!(curves.reps.len() >= 3);
    assert!(curves.curves["knee_flexion"].mean.iter().flatten().count() > 90);
    let html = c.report_bytes(id, "report.html").unwrap().expect("report");
    let local =
        std::fs::read(report_dir_of(&db.join("S3-2026-12-23T10-00-00Z.csv")).join("report.html"))
            .unwrap();
    assert_eq!(html, local, "the report as station B wrote it");
    assert!(c.report_bytes(id, "../report.html").unwrap().is_none());
    assert!(c.report_bytes(id, "nothing.csv").unwrap().is_none());
    assert!(
        c.report_file(id, "report.html").unwrap().is_none(),
        "no local path"
    );
    // the export from station C carries every station's files
    let out = root.join("export");
    let e = c.export_patient("P-0042", &out).unwrap();
    assert_eq!(e.sessions, 4);
    let rec = std::fs::read(out.join(format!("{id}.csv"))).unwrap();
    assert_eq!(
        rec,
        std::fs::read(db.join("S3-2026-12-23T10-00-00Z.csv")).unwrap()
    );
    assert!(out.join(format!("{id}-report/reps.csv")).is_file());
    let reps = std::fs::read_to_string(out.join("repetitions.csv")).unwrap();
    assert!(reps.lines().count() > 12, "{reps}");

    // reindex again on A: the same rows, nothing doubled; a vanished recording dropped
    std::fs::remove_file(da.join("S4-2026-12-22T10-00-00Z.csv")).unwrap();
    let (_, r) = Archive::reindex_with(&da, &store(&url, "station-a")).unwrap();
    assert_eq!((r.indexed, r.dropped), (2, 1), "{r:?}");
    assert_eq!(c.sessions(&PatientFilter::All).unwrap().len(), 4);

    // delete from station C: no row and no byte of P-0042 on the server
    server.psql("clinic", "CHECKPOINT");
    assert!(
        !server.files_holding(b"P-0042").is_empty(),
        "the search finds the patient before the delete"
    );
    let d = c.delete_patient("P-0042").unwrap();
    assert_eq!(d.sessions, 3);
    assert_eq!(d.other_stations, ["station-a", "station-b"]);
    assert_eq!(
        d.note, None,
        "the superuser switches the WAL and checkpoints"
    );
    for table in ["reps", "rep_curves", "files"] {
        let n = server.psql(
            "clinic",
            &format!("SELECT COUNT(*) FROM {table} WHERE session NOT IN (SELECT id FROM sessions)"),
        );
        assert_eq!(n.trim(), "0", "{table}: orphans");
    }
    assert_eq!(
        server
            .psql(
                "clinic",
                "SELECT COUNT(*) FROM sessions WHERE patient = 'P-0042'"
            )
            .trim(),
        "0"
    );
    assert_eq!(c.sessions(&PatientFilter::All).unwrap().len(), 1);
    server.psql("clinic", "CHECKPOINT");
    assert_eq!(
        server.files_holding(b"P-0042"),
        Vec::<PathBuf>::new(),
        "the server's files after the delete and a checkpoint"
    );
    // the other patient's bytes are still there
    assert!(!server.files_holding(b"P-0099").is_empty());
}
