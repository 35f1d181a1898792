//! An index written at schema 1 (`tests/data/index-v1.sqlite`: made with schema 1's SQL,
//! `MIGRATIONS[0]`, before the quality columns existed) opens after an upgrade: it is
//! migrated to the current schema, its sessions and repetitions read as before, the
//! metrics it lacks read as not computed, and a session its dead daemon left `live` reads
//! as `crashed`.

use imupose_archive::{Archive, PatientFilter, SCHEMA_VERSION};

#[test]
fn a_schema_1_index_opens_and_is_migrated() {
    let dir = imupose_testkit::temp_dir("archive-migration");
    std::fs::create_dir_all(&dir).unwrap();
    let fixture =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/index-v1.sqlite");
    std::fs::copy(&fixture, Archive::index_path(&dir)).unwrap();
    let a = Archive::open_existing(&dir).expect("an old index opens");
    assert_eq!(a.schema_version().unwrap(), SCHEMA_VERSION);
    let all = a.sessions(&PatientFilter::All).unwrap();
    assert_eq!(all.len(), 2);
    let p = a
        .sessions(&PatientFilter::Patient("P-0007".into()))
        .unwrap();
    assert_eq!(p.len(), 1);
    let s = &p[0];
    assert_eq!(s.state, "ended");
    assert_eq!(s.leg.as_deref(), Some("left"));
    assert_eq!(s.reps, Some(2));
    assert_eq!(s.quality, None, "schema 1 had no quality: not computed");
    let m = s.peak_knee_flexion_deg;
    assert!((m.mean.unwrap() - 60.25).abs() < 1e-9, "{m:?}");
    let d = a.session("S2-2026-12-01T09-00-00Z").unwrap().unwrap();
    assert_eq!(d.repetitions.len(), 2);
    assert_eq!(d.repetitions[1].peak_knee_flexion_deg, Some(58.4));
    // the unassigned one was live under a process that is long gone
    let u = a.sessions(&PatientFilter::Unassigned).unwrap();
    assert_eq!(u.len(), 1);
    assert_eq!(u[0].state, "crashed");
    let pats = a.patients().unwrap();
    assert_eq!(pats.len(), 1);
    assert_eq!(pats[0].last_height_m, Some(1.64));
    // opened again: nothing more to migrate
    drop(a);
    let a = Archive::open(&dir).unwrap();
    assert_eq!(a.schema_version().unwrap(), SCHEMA_VERSION);
    // the fixture itself is untouched (a copy was migrated)
    let head = std::fs::read(&fixture).unwrap();
    assert_eq!(&head[..16], b"SQLite format 3\0");
}

#[test]
fn an_index_from_a_newer_imupose_is_refused_with_a_reason() {
    let dir = imupose_testkit::temp_dir("archive-newer");
    std::fs::create_dir_all(&dir).unwrap();
    {
        let a = Archive::open(&dir).unwrap();
        drop(a);
    }
    let c = rusqlite_free_bump(&dir);
    let e = Archive::open(&dir).err().expect("refused");
    let msg = format!("{e:#}");
    assert!(msg.contains("newer than this imupose"), "{msg} ({c})");
}

/// Sets the index's `user_version` past this build's, with the sqlite3 file format's own
/// header field (offset 60, big-endian), as a newer imupose would leave it.
fn rusqlite_free_bump(dir: &std::path::Path) -> u32 {
    let p = Archive::index_path(dir);
    // fold the WAL into the file first: open and close once more
    drop(Archive::open(dir).unwrap());
    let mut b = std::fs::read(&p).unwrap();
    let v = (SCHEMA_VERSION as u32) + 1;
    b[60..64].copy_from_slice(&v.to_be_bytes());
    std::fs::write(&p, b).unwrap();
    v
}

/// A new index opened by several processes at once (the recorder at a session's start and
/// an HTTP route; two daemons on one directory): every open succeeds and the schema is
/// made once (before 2026-12-24 the second migrator failed with "table sessions already
/// exists", and the History's first request answered 500).
#[test]
fn a_new_index_opened_at_once_from_many_connections_is_made_once() {
    for round in 0..5 {
        let dir = imupose_testkit::temp_dir(&format!("archive-race-{round}"));
        std::fs::create_dir_all(&dir).unwrap();
        let barrier = std::sync::Arc::new(std::sync::Barrier::new(8));
        let opens: Vec<_> = (0..8)
            .map(|_| {
                let (dir, barrier) = (dir.to_path_buf(), barrier.clone());
                std::thread::spawn(move || {
                    barrier.wait();
                    Archive::open(&dir).map(|a| a.schema_version().unwrap())
                })
            })
            .collect();
        for o in opens {
            let v = o.join().unwrap().expect("every open succeeds");
            assert_eq!(v, SCHEMA_VERSION);
        }
        let a = Archive::open(&dir).unwrap();
        assert_eq!(a.integrity().unwrap(), "ok");
        assert!(a.sessions(&PatientFilter::All).unwrap().is_empty());
    }
}
