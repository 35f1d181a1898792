//! The archive: an index of every recorded session in the recording directory
//! (docs/archive.md). One SQLite file, [`INDEX_FILE`], sits beside the recordings; the
//! recordings stay the source of truth, and [`Archive::reindex`] rebuilds the index from
//! them (the metrics recomputed by the running version, which is stored beside them).
//!
//! - The daemon indexes a session when its recording opens ([`Archive::recording_started`],
//!   state `live`) and when it ends ([`Archive::recording_ended`], state `ended`, with the
//!   repetitions and the quality of the end-of-session report). A session whose daemon
//!   died (`kill -9`, power loss) is `crashed`: its row stays, with its recording as far as
//!   it was written, and its metrics are computed at the next [`Archive::recover`].
//! - WAL journal, `synchronous = NORMAL`: a process killed at any point leaves a readable
//!   index; `secure_delete` and a VACUUM after [`Archive::delete_patient`] leave no byte of
//!   a deleted patient in the files.
//! - The schema is versioned ([`MIGRATIONS`], `PRAGMA user_version`); an older index is
//!   migrated when opened.
//! - The queries ([`Archive::patients`], [`Archive::sessions`], [`Archive::session`])
//!   return serialisable values: an HTTP route is a thin call that turns one into JSON.
//!
//! - With `[archive] url = "postgres://…"` ([`Store::Postgres`]) the same schema lives on a
//!   clinic's PostgreSQL server ([`PG_MIGRATIONS`]): every station writes its sessions
//!   there with its name, the files of each session (recording, report, calibration) as
//!   `bytea` rows, and any station reads every session. The recordings on each station
//!   stay the source of truth: [`Archive::reindex_with`] uploads a station's again.
//!
//! Patient ids are the clinic's pseudonyms (`[subject] patient`, checked by
//! [`imupose_formats::session::check_patient_id`]); they are never used in a path, and
//! nothing here logs them.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use imupose_formats::recording::embedded_session;
use imupose_formats::session::{Session, check_patient_id};
use imupose_offline::report::recorded::{RECIPE, RecordedSession, analyse_recording};
use imupose_offline::report::{ReportMeta, ids_in_comments};
use rusqlite::Connection;
use serde::Serialize;

mod db;
mod pg;

use db::{Db, Val, vals};
pub use pg::{
    PG_MIGRATIONS, PgSettings, check_station, check_url, redacted, station_from_hostname,
};

/// The index's file name, in the recording directory (with SQLite's `-wal` and `-shm`
/// beside it while open).
pub const INDEX_FILE: &str = "imupose-archive.sqlite";

/// The software that computes the metrics, stored beside them.
pub const SOFTWARE: &str = concat!("imupose ", env!("CARGO_PKG_VERSION"));

/// The comment line a recording ends with when its session ended normally
/// (`# ended_utc: 2026-12-24T10:00:00Z`, written by the daemon's recorder); a recording
/// without it that is not being written ended by a crash.
pub const ENDED_COMMENT: &str = "ended_utc:";

/// Schema migrations: entry `i` takes an index from version `i` to `i + 1`
/// (`PRAGMA user_version`). Never edit one that has shipped: add the next.
pub const MIGRATIONS: &[&str] = &[
    // 1: sessions and their repetitions
    "CREATE TABLE sessions (
        id TEXT PRIMARY KEY,            -- the recording's file stem (S2-2026-…, or its UTC start)
        session_id TEXT,                -- the daemon's session id, when the header names one
        patient TEXT,                   -- NULL: unassigned
        started_utc TEXT,
        ended_utc TEXT,
        state TEXT NOT NULL,            -- live, ended, crashed
        pid INTEGER,                    -- the recording daemon's process while live
        leg TEXT,
        height_m REAL,
        sex TEXT,
        recording TEXT NOT NULL,        -- file name in the archive directory
        report TEXT,                    -- report directory name, when there is one
        reps INTEGER,
        software TEXT,                  -- what computed the metrics
        indexed_utc TEXT
    );
    CREATE INDEX sessions_by_patient ON sessions (patient, started_utc);
    CREATE TABLE reps (
        session TEXT NOT NULL REFERENCES sessions (id) ON DELETE CASCADE,
        rep INTEGER NOT NULL,
        start_s REAL, end_s REAL, duration_s REAL,
        peak_knee_flexion_deg REAL, peak_hip_flexion_deg REAL,
        peak_hip_adduction_deg REAL, peak_ankle_flexion_deg REAL,
        peak_fppa_deg REAL, knee_flexion_rom_deg REAL,
        returned_to_standing INTEGER,
        PRIMARY KEY (session, rep)
    );",
    // 2: the recipe and calibration behind the metrics, and their quality
    "ALTER TABLE sessions ADD COLUMN recipe TEXT;
    ALTER TABLE sessions ADD COLUMN calibration TEXT;
    ALTER TABLE sessions ADD COLUMN valid_share REAL;
    ALTER TABLE sessions ADD COLUMN baseline_drift_deg REAL;
    ALTER TABLE sessions ADD COLUMN quality TEXT;",
    // 3: each repetition's time-normalised curves (the History view's overlay)
    "CREATE TABLE rep_curves (
        session TEXT NOT NULL REFERENCES sessions (id) ON DELETE CASCADE,
        rep INTEGER NOT NULL,
        quantity TEXT NOT NULL,         -- knee_flexion, hip_flexion, hip_adduction, fppa
        deg TEXT NOT NULL,              -- 101 comma-separated values (0, 1, …, 100 % of the repetition), degrees; empty where undefined
        PRIMARY KEY (session, rep, quantity)
    );",
];

/// The quantities whose time-normalised curves the index keeps per repetition
/// ([`Archive::curves`]): knee flexion, hip flexion, hip adduction and the frontal-plane
/// projection angle, all in degrees (docs/report.md).
pub const CURVE_QUANTITIES: [&str; 4] = ["knee_flexion", "hip_flexion", "hip_adduction", "fppa"];

/// Points of a stored curve: 0, 1, …, 100 % of the repetition.
pub const CURVE_POINTS: usize = imupose_offline::report::CURVE_POINTS;

/// The schema version this build writes.
pub const SCHEMA_VERSION: i64 = MIGRATIONS.len() as i64;

/// Largest file a server archive stores per row, bytes (PostgreSQL's `bytea` holds up to
/// 1 GiB; a recording is read whole to be sent): 512 MiB, about 3 h of three sensors at
/// 200 Hz.
pub const MAX_FILE_BYTES: u64 = 512 << 20;

/// Where the archive is kept.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub enum Store {
    /// SQLite, [`INDEX_FILE`] beside the recordings (the default).
    #[default]
    Sqlite,
    /// A clinic's PostgreSQL server shared by its stations (`[archive] url`).
    Postgres(PgSettings),
}

static PROCESS_STORE: std::sync::RwLock<Option<Store>> = std::sync::RwLock::new(None);

/// Sets where this process's archive is ([`Archive::open`]): the daemon calls it once at
/// start with its config's `[archive]`.
pub fn set_process_store(store: Store) {
    if let Ok(mut s) = PROCESS_STORE.write() {
        *s = Some(store);
    }
}

/// Where this process's archive is: what [`set_process_store`] set, else SQLite.
pub fn process_store() -> Store {
    PROCESS_STORE
        .read()
        .ok()
        .and_then(|s| s.clone())
        .unwrap_or_default()
}

/// Which sessions a query is about.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum PatientFilter {
    /// Every session.
    All,
    /// Sessions without a patient id.
    Unassigned,
    /// One patient's sessions.
    Patient(String),
}

/// One patient: how many sessions, when, and the last session's body (what the session
/// form offers next time).
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct PatientSummary {
    /// The clinic's patient id.
    pub patient: String,
    /// Number of sessions.
    pub sessions: u64,
    /// Start of the first and of the last session (UTC, ISO 8601).
    pub first_utc: Option<String>,
    /// See `first_utc`.
    pub last_utc: Option<String>,
    /// Height, sex and leg of the last session.
    pub last_height_m: Option<f64>,
    /// See `last_height_m`.
    pub last_sex: Option<String>,
    /// See `last_height_m`.
    pub last_leg: Option<String>,
}

/// A session's row, with the mean ± SD of its repetitions' key measures.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct SessionSummary {
    /// The archive's key: the recording's file stem.
    pub id: String,
    /// The daemon's session id, when the recording names one.
    pub session_id: Option<String>,
    /// Patient id, `None` for unassigned.
    pub patient: Option<String>,
    /// Start and end (UTC, ISO 8601).
    pub started_utc: Option<String>,
    /// See `started_utc`.
    pub ended_utc: Option<String>,
    /// `live`, `ended` or `crashed` (the daemon died while recording it).
    pub state: String,
    /// `right` or `left`.
    pub leg: Option<String>,
    /// Subject height, m.
    pub height_m: Option<f64>,
    /// `female` or `male`.
    pub sex: Option<String>,
    /// The recording's path.
    pub recording: PathBuf,
    /// The report's directory, when there is one.
    pub report: Option<PathBuf>,
    /// Counted repetitions (`None` until the metrics are computed).
    pub reps: Option<u64>,
    /// Mean and SD over the repetitions: peak knee flexion, peak FPPA, peak hip adduction
    /// (degrees; `None` without repetitions, SD `None` with one).
    pub peak_knee_flexion_deg: MeanSd,
    /// See `peak_knee_flexion_deg`.
    pub peak_fppa_deg: MeanSd,
    /// See `peak_knee_flexion_deg`.
    pub peak_hip_adduction_deg: MeanSd,
    /// The metrics' quality: `ok`, `check: …`, or `None` until computed.
    pub quality: Option<String>,
    /// Share of the frames in the model and valid, 0–1.
    pub valid_share: Option<f64>,
    /// Drift of the standing knee flexion over the session, degrees.
    pub baseline_drift_deg: Option<f64>,
    /// What computed the metrics (`imupose 0.1.0`) and with which recipe.
    pub software: Option<String>,
    /// See `software`.
    pub recipe: Option<String>,
    /// The station that recorded it (a server archive; `None` on SQLite).
    pub station: Option<String>,
}

/// Mean and sample SD.
#[derive(Clone, Copy, Debug, Default, Serialize, PartialEq)]
pub struct MeanSd {
    /// Mean.
    pub mean: Option<f64>,
    /// Sample standard deviation.
    pub sd: Option<f64>,
}

/// One repetition's metrics.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct RepRow {
    /// 1-based number.
    pub rep: u64,
    /// Start, end (s, the recording's clock) and duration (s).
    pub start_s: f64,
    /// See `start_s`.
    pub end_s: f64,
    /// See `start_s`.
    pub duration_s: f64,
    /// Peaks, degrees (`None` where not defined).
    pub peak_knee_flexion_deg: Option<f64>,
    /// See `peak_knee_flexion_deg`.
    pub peak_hip_flexion_deg: Option<f64>,
    /// See `peak_knee_flexion_deg`.
    pub peak_hip_adduction_deg: Option<f64>,
    /// See `peak_knee_flexion_deg`.
    pub peak_ankle_flexion_deg: Option<f64>,
    /// See `peak_knee_flexion_deg`.
    pub peak_fppa_deg: Option<f64>,
    /// Knee flexion range of motion, degrees.
    pub knee_flexion_rom_deg: Option<f64>,
    /// False when the knee did not come back near standing beside it.
    pub returned_to_standing: bool,
}

/// A session with its repetitions.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct SessionDetail {
    /// The session's row.
    #[serde(flatten)]
    pub summary: SessionSummary,
    /// Its repetitions.
    pub repetitions: Vec<RepRow>,
}

/// One quantity's time-normalised curves over a session's repetitions
/// ([`CURVE_POINTS`] values each, 0–100 % of the repetition, degrees; `None` where
/// undefined).
#[derive(Clone, Debug, Default, Serialize, PartialEq)]
pub struct CurveSet {
    /// Mean over the repetitions at each point, degrees (`None` where no repetition has a
    /// value).
    pub mean: Vec<Option<f64>>,
    /// Sample SD over the repetitions at each point, degrees (`None` with fewer than two
    /// values).
    pub sd: Vec<Option<f64>>,
    /// Each repetition's curve, in the order of [`SessionCurves::reps`], degrees.
    pub reps: Vec<Vec<Option<f64>>>,
}

/// A session's time-normalised repetition curves (for `GET /api/sessions/{id}/curves`):
/// per quantity of [`CURVE_QUANTITIES`], every repetition's curve and their mean ± SD.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct SessionCurves {
    /// The archive's id of the session.
    pub id: String,
    /// Points per curve ([`CURVE_POINTS`]: 0, 1, …, 100 % of the repetition).
    pub points: usize,
    /// The repetitions (1-based numbers) that have curves; empty for a session indexed
    /// before schema 3 until `imupose archive reindex` recomputes it.
    pub reps: Vec<u64>,
    /// Quantity name ([`CURVE_QUANTITIES`]) → its curves, degrees.
    pub curves: std::collections::BTreeMap<String, CurveSet>,
}

/// What [`Archive::reindex`] did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Reindexed {
    /// Recordings indexed with their metrics.
    pub indexed: usize,
    /// Recordings being written by a running daemon, left as they are.
    pub live: usize,
    /// Files that are not session recordings, or could not be analysed: (file, reason).
    pub skipped: Vec<(String, String)>,
    /// Rows dropped because their recording is gone.
    pub dropped: usize,
    /// A damaged index moved aside (its new name), if there was one.
    pub moved_aside: Option<PathBuf>,
}

/// What [`Archive::delete_patient`] removed.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Deleted {
    /// Sessions (index rows) removed.
    pub sessions: usize,
    /// Files and directories removed.
    pub files: Vec<PathBuf>,
    /// Other stations that recorded sessions of the patient (a server archive): their
    /// own recordings stay on them until `imupose archive delete` runs there.
    pub other_stations: Vec<String>,
    /// What is left for the server's administrator, if anything.
    pub note: Option<String>,
}

/// What [`Archive::export_patient`] wrote.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Exported {
    /// Sessions exported.
    pub sessions: usize,
    /// Repetitions in `repetitions.csv`.
    pub repetitions: usize,
}

/// An open archive: the index of one recording directory.
pub struct Archive {
    dir: PathBuf,
    db: Db,
    /// This station's name (a server archive).
    station: Option<String>,
    /// The server's URL without its password (a server archive).
    server: Option<String>,
}

fn now_utc() -> String {
    let s = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    utc(s)
}

/// Unix seconds as `YYYY-MM-DDTHH:MM:SSZ`.
pub fn utc(unix_s: u64) -> String {
    let days = (unix_s / 86_400) as i64;
    let secs = unix_s % 86_400;
    // civil from days (H. Hinnant)
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z",
        secs / 3600,
        (secs / 60) % 60,
        secs % 60
    )
}

/// True while process `pid` runs (Linux: `/proc/PID` exists and is not a zombie).
fn process_alive(pid: i64) -> bool {
    if pid <= 0 {
        return false;
    }
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        // the state follows the command name in parentheses: `Z` is a zombie
        Ok(s) => s
            .rsplit_once(')')
            .is_some_and(|(_, rest)| !rest.trim_start().starts_with('Z')),
        Err(_) => false,
    }
}

/// The comment header of a recording (its `#` lines up to the CSV header, with the `#`).
fn read_header(path: &Path) -> Result<String> {
    use std::io::BufRead as _;
    let f =
        std::fs::File::open(path).with_context(|| format!("{}: cannot read", path.display()))?;
    let mut h = String::new();
    for line in std::io::BufReader::new(f).lines() {
        let line = line.with_context(|| format!("{}: cannot read", path.display()))?;
        if !line.starts_with('#') {
            break;
        }
        h.push_str(&line);
        h.push('\n');
    }
    Ok(h)
}

/// True when the recording's last line is the [`ENDED_COMMENT`] trailer.
fn ended_normally(path: &Path) -> Option<String> {
    use std::io::{Read as _, Seek as _, SeekFrom};
    let mut f = std::fs::File::open(path).ok()?;
    let len = f.metadata().ok()?.len();
    f.seek(SeekFrom::Start(len.saturating_sub(200))).ok()?;
    let mut tail = String::new();
    f.read_to_string(&mut tail).ok()?;
    let last = tail.lines().next_back()?;
    last.strip_prefix('#')
        .and_then(|l| l.trim().strip_prefix(ENDED_COMMENT))
        .map(|v| v.trim().to_string())
}

/// Is `name` a session recording of the directory (not a calibration recording)?
fn is_session_recording(path: &Path) -> bool {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy())
        .unwrap_or_default();
    path.is_file() && name.ends_with(".csv") && !name.starts_with("calibration-")
}

/// What a recording's header says of its session.
struct HeaderInfo {
    session_id: Option<String>,
    started_utc: Option<String>,
    session: Option<Session>,
}

fn header_info(path: &Path, header: &str) -> HeaderInfo {
    let (session_id, started_utc) = ids_in_comments(header.lines());
    let session = embedded_session(header)
        .and_then(|t| Session::parse(&t, &path.with_extension("csv (embedded session)")).ok());
    HeaderInfo {
        session_id,
        started_utc,
        session,
    }
}

fn mean_sd(v: &[f64]) -> MeanSd {
    let (m, s, n) = imupose_offline::report::mean_sd(v.iter().copied());
    MeanSd {
        mean: (n > 0).then_some(m),
        sd: (n > 1).then_some(s),
    }
}

/// Whether `e` is SQLite's "busy" or "locked" (another connection holds the lock).
fn is_busy(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        matches!(
            c.downcast_ref::<rusqlite::Error>(),
            Some(rusqlite::Error::SqliteFailure(f, _))
                if matches!(f.code, rusqlite::ErrorCode::DatabaseBusy | rusqlite::ErrorCode::DatabaseLocked)
        )
    })
}

fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

/// A plain file name: no separator, not hidden, at most 128 of `A-Z a-z 0-9 . _ -`.
fn plain_name(n: &str) -> bool {
    !n.is_empty()
        && n.len() <= 128
        && !n.starts_with('.')
        && n.bytes()
            .all(|b| b.is_ascii_alphanumeric() || b"._-".contains(&b))
}

/// A file read for a server archive, refused above [`MAX_FILE_BYTES`].
fn read_for_upload(p: &Path) -> Result<Vec<u8>> {
    let len = std::fs::metadata(p)
        .with_context(|| format!("{}: cannot read", p.display()))?
        .len();
    if len > MAX_FILE_BYTES {
        bail!(
            "{}: {len} bytes, over the {MAX_FILE_BYTES} a server archive stores per file (the recording stays on this station)",
            p.display()
        );
    }
    std::fs::read(p).with_context(|| format!("{}: cannot read", p.display()))
}

/// Replaces session `id`'s stored files (a server archive's `files` table) by `files`
/// ([`session_files`]), inside the caller's transaction.
fn replace_files(tx: &Db, id: &str, files: Vec<(&'static str, String, Vec<u8>)>) -> Result<()> {
    tx.exec("DELETE FROM files WHERE session = ?1", vals![id])?;
    for (kind, name, bytes) in files {
        tx.exec(
            "INSERT INTO files (session, kind, name, bytes) VALUES (?1, ?2, ?3, ?4)",
            vals![id, kind, name, bytes],
        )?;
    }
    Ok(())
}

/// The files of a session a server archive keeps: (kind, name, bytes) of the recording,
/// the report directory's plain regular files, and the calibration recording.
fn session_files(
    recording: &Path,
    report_dir: Option<&Path>,
    calibration: Option<&Path>,
) -> Result<Vec<(&'static str, String, Vec<u8>)>> {
    let mut out = vec![(
        "recording",
        file_name(recording),
        read_for_upload(recording)?,
    )];
    if let Some(d) = report_dir {
        let mut names: Vec<PathBuf> = std::fs::read_dir(d)
            .with_context(|| format!("{}: cannot list", d.display()))?
            .flatten()
            .filter(|e| e.file_type().is_ok_and(|t| t.is_file()))
            .map(|e| e.path())
            .collect();
        names.sort();
        for p in names {
            let name = file_name(&p);
            if plain_name(&name) {
                out.push(("report", name, read_for_upload(&p)?));
            }
        }
    }
    if let Some(c) = calibration.filter(|c| c.is_file()) {
        let name = file_name(c);
        if plain_name(&name) {
            out.push(("calibration", name, read_for_upload(c)?));
        }
    }
    Ok(out)
}

impl Archive {
    /// The index's path in `dir`.
    pub fn index_path(dir: &Path) -> PathBuf {
        dir.join(INDEX_FILE)
    }

    /// Opens the archive of recording directory `dir` in the process's [`Store`]
    /// ([`set_process_store`]; SQLite beside the recordings unless the daemon's config
    /// names a server): see [`Archive::open_with`].
    pub fn open(dir: &Path) -> Result<Archive> {
        Self::open_with(dir, &process_store())
    }

    /// Whether `dir` has an archive to read in the process's [`Store`]: its index file
    /// exists (SQLite), or always (a server: any station's sessions are there).
    pub fn exists(dir: &Path) -> bool {
        match process_store() {
            Store::Sqlite => Self::index_path(dir).is_file(),
            Store::Postgres(_) => true,
        }
    }

    /// Opens (creating it and `dir` when needed) the archive of recording directory
    /// `dir` in `store`: on SQLite WAL, `secure_delete`, foreign keys; on a server, the
    /// connection (TLS off loopback). The schema is migrated to [`SCHEMA_VERSION`]
    /// (server: [`PG_MIGRATIONS`]); this station's sessions left `live` by a daemon that
    /// no longer runs are marked `crashed`.
    pub fn open_with(dir: &Path, store: &Store) -> Result<Archive> {
        let a = match store {
            Store::Sqlite => Self::open_sqlite(dir)?,
            Store::Postgres(s) => {
                let mut client = pg::connect(s)?;
                pg::migrate(&mut client).with_context(|| {
                    format!(
                        "archive server {}: not a usable archive",
                        pg::redacted(&s.url)
                    )
                })?;
                Archive {
                    dir: dir.to_path_buf(),
                    db: Db::Pg(std::cell::RefCell::new(client)),
                    station: Some(s.station.clone()),
                    server: Some(pg::redacted(&s.url)),
                }
            }
        };
        a.mark_crashed()?;
        Ok(a)
    }

    fn open_sqlite(dir: &Path) -> Result<Archive> {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("{}: cannot create the directory", dir.display()))?;
        let path = Self::index_path(dir);
        let conn = Connection::open(&path)
            .with_context(|| format!("{}: cannot open the index", path.display()))?;
        // Another connection making the same new index (its switch to WAL, its first
        // migration) can answer "database is locked" at once, without the busy timeout:
        // then wait for its write lock (`BEGIN IMMEDIATE` waits with the busy timeout, up
        // to 5 s) and try the setup again, at most 50 times.
        let mut tries = 0;
        loop {
            match setup_sqlite(&conn) {
                Err(e) if tries < 50 && is_busy(&e) => {
                    tries += 1;
                    let _ = conn.execute_batch("BEGIN IMMEDIATE; COMMIT;");
                }
                r => {
                    r.with_context(|| format!("{}: not a usable index", path.display()))?;
                    break;
                }
            }
        }
        Ok(Archive {
            dir: dir.to_path_buf(),
            db: Db::Lite(conn),
            station: None,
            server: None,
        })
    }

    /// Opens the archive of `dir` only if its index exists (for the read-only verbs); a
    /// server's archive is opened as it is.
    pub fn open_existing(dir: &Path) -> Result<Archive> {
        Self::open_existing_with(dir, &process_store())
    }

    /// [`Archive::open_existing`] in `store`.
    pub fn open_existing_with(dir: &Path, store: &Store) -> Result<Archive> {
        let path = Self::index_path(dir);
        if *store == Store::Sqlite && !path.is_file() {
            bail!(
                "{}: no archive index (the daemon writes it beside its recordings; `imupose archive reindex {}` builds it from them)",
                path.display(),
                dir.display()
            );
        }
        Self::open_with(dir, store)
    }

    /// The schema version of the open index (server: of its schema).
    pub fn schema_version(&self) -> Result<i64> {
        match &self.db {
            Db::Lite(c) => Ok(c.query_row("PRAGMA user_version", [], |r| r.get(0))?),
            Db::Pg(c) => pg::schema_version(&mut c.borrow_mut()),
        }
    }

    /// SQLite's own check of the index file (`PRAGMA integrity_check`): `ok`, or what is
    /// wrong. A server checks its own files: an error here.
    pub fn integrity(&self) -> Result<String> {
        match &self.db {
            Db::Lite(c) => Ok(c.query_row("PRAGMA integrity_check", [], |r| r.get(0))?),
            Db::Pg(_) => bail!("the archive is on a PostgreSQL server: it checks its own files"),
        }
    }

    /// The recording directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// This station's name on a server archive (`None` on SQLite).
    pub fn station(&self) -> Option<&str> {
        self.station.as_deref()
    }

    /// Where the archive is, for messages: the index file, or the server (no password).
    pub fn place(&self) -> String {
        match (&self.server, &self.station) {
            (Some(url), Some(st)) => format!("the archive server {url} (station {st})"),
            _ => Self::index_path(&self.dir).display().to_string(),
        }
    }

    /// The archive's key of a recording of this station: its file stem, prefixed on a
    /// server by the station (`<station>.<stem>`: two stations may name a file alike).
    fn key(&self, recording: &Path) -> Result<String> {
        let stem = stem(recording)?;
        Ok(match &self.station {
            Some(st) => format!("{st}.{stem}"),
            None => stem,
        })
    }

    /// ` AND station = ?n` on a server (this station's rows only), with its parameter;
    /// nothing on SQLite.
    fn own(&self, n: usize, params: &mut Vec<Val>) -> String {
        match &self.station {
            Some(st) => {
                params.push(Val::from(st));
                format!(" AND station = ?{n}")
            }
            None => String::new(),
        }
    }

    fn mark_crashed(&self) -> Result<usize> {
        let mut p = Vec::new();
        let own = self.own(1, &mut p);
        let rows = self.db.query(
            &format!("SELECT id, pid FROM sessions WHERE state = 'live'{own}"),
            &p,
        )?;
        let mut dead = Vec::new();
        for r in rows {
            let (id, pid): (String, Option<i64>) = (r.get(0)?, r.get(1)?);
            if !pid.is_some_and(process_alive) {
                dead.push(id);
            }
        }
        for id in &dead {
            self.db.exec(
                "UPDATE sessions SET state = 'crashed', pid = NULL WHERE id = ?1",
                vals![id],
            )?;
        }
        Ok(dead.len())
    }

    /// Indexes a session whose recording was just created (the daemon's recorder calls
    /// this with the header it writes): state `live`, process `writer_pid` writing it
    /// (while that process runs, the session is not taken for crashed).
    pub fn recording_started(
        &self,
        recording: &Path,
        header: &str,
        writer_pid: u32,
    ) -> Result<String> {
        let id = self.key(recording)?;
        let h = header_info(recording, header);
        let s = h.session.as_ref();
        let (st_col, st_val, guard) = match self.db.is_pg() {
            // on a server the end of a session may be indexed before its start (the
            // start is indexed off the recorder's thread): an ended row stays ended
            true => (", station", ", ?11", " WHERE sessions.ended_utc IS NULL"),
            false => ("", "", ""),
        };
        let mut p: Vec<Val> = vals![
            &id,
            h.session_id,
            s.and_then(|s| s.patient.clone()),
            h.started_utc,
            i64::from(writer_pid),
            s.map(|s| s.side.name()),
            s.map(|s| s.height),
            s.map(|s| sex_name(s.sex)),
            file_name(recording),
            now_utc(),
        ]
        .to_vec();
        if let Some(st) = &self.station {
            p.push(Val::from(st));
        }
        self.db.exec(
            &format!(
                "INSERT INTO sessions (id, session_id, patient, started_utc, state, pid, leg, height_m, sex, recording, indexed_utc{st_col})
                 VALUES (?1, ?2, ?3, ?4, 'live', ?5, ?6, ?7, ?8, ?9, ?10{st_val})
                 ON CONFLICT (id) DO UPDATE SET session_id = ?2, patient = ?3, started_utc = ?4, state = 'live', pid = ?5,
                   leg = ?6, height_m = ?7, sex = ?8, recording = ?9, indexed_utc = ?10, ended_utc = NULL{guard}"
            ),
            &p,
        )?;
        Ok(id)
    }

    /// Indexes a session that ended (the daemon, after its end-of-session report): state
    /// `ended` (`crashed` when `crashed`), the repetitions and quality of `analysed`, the
    /// report directory when it exists. On a server, the recording, the report's files
    /// and the calibration recording go with it (each at most [`MAX_FILE_BYTES`]).
    pub fn recording_ended(
        &self,
        recording: &Path,
        analysed: &RecordedSession,
        report_dir: Option<&Path>,
        ended_utc: Option<&str>,
    ) -> Result<String> {
        let header = read_header(recording)?;
        let id = self.key(recording)?;
        let h = header_info(recording, &header);
        let state = if ended_utc.is_some() {
            "ended"
        } else {
            "crashed"
        };
        let s = &analysed.session;
        let r = &analysed.report;
        let q = &analysed.quality;
        let report_dir = report_dir.filter(|d| d.is_dir());
        // the files a server keeps, read before the transaction
        let files = if self.db.is_pg() {
            session_files(recording, report_dir, analysed.calibration.as_deref())?
        } else {
            Vec::new()
        };
        let (st_col, st_val, st_set) = match self.db.is_pg() {
            true => (", station", ", ?20", ", station = ?20"),
            false => ("", "", ""),
        };
        let mut p: Vec<Val> = vals![
            &id,
            h.session_id,
            s.patient.clone(),
            h.started_utc,
            ended_utc,
            state,
            s.side.name(),
            s.height,
            sex_name(s.sex),
            file_name(recording),
            report_dir.map(file_name),
            r.reps.len() as i64,
            SOFTWARE,
            now_utc(),
            RECIPE,
            analysed
                .calibration
                .as_deref()
                .map(|p| p.display().to_string()),
            finite(q.valid_share),
            finite(q.baseline_drift_deg),
            q.flag(),
        ]
        .to_vec();
        if let Some(st) = &self.station {
            p.push(Val::from(st));
        }
        self.db.transaction(|tx| {
            tx.exec("DELETE FROM reps WHERE session = ?1", vals![&id])?;
            tx.exec("DELETE FROM rep_curves WHERE session = ?1", vals![&id])?;
            tx.exec(
                &format!("INSERT INTO sessions (id, session_id, patient, started_utc, ended_utc, state, pid, leg, height_m, sex,
                    recording, report, reps, software, indexed_utc, recipe, calibration, valid_share, baseline_drift_deg, quality{st_col})
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, NULL, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15, ?16, ?17, ?18, ?19{st_val})
                 ON CONFLICT (id) DO UPDATE SET session_id = ?2, patient = ?3, started_utc = ?4, ended_utc = ?5, state = ?6,
                    pid = NULL, leg = ?7, height_m = ?8, sex = ?9, recording = ?10, report = ?11, reps = ?12, software = ?13,
                    indexed_utc = ?14, recipe = ?15, calibration = ?16, valid_share = ?17, baseline_drift_deg = ?18, quality = ?19{st_set}"),
                &p,
            )?;
            for m in &r.reps {
                tx.exec(
                    "INSERT INTO reps (session, rep, start_s, end_s, duration_s, peak_knee_flexion_deg, peak_hip_flexion_deg,
                        peak_hip_adduction_deg, peak_ankle_flexion_deg, peak_fppa_deg, knee_flexion_rom_deg, returned_to_standing)
                     VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12)",
                    vals![
                        &id,
                        m.rep as i64,
                        m.start_s,
                        m.end_s,
                        m.end_s - m.start_s,
                        finite(m.peak[3]),
                        finite(m.peak[4]),
                        finite(m.peak[5]),
                        finite(m.peak[2]),
                        finite(m.peak_fppa),
                        finite(m.knee_rom),
                        m.returned_to_standing,
                    ],
                )?;
                for (quantity, curve) in CURVE_QUANTITIES.iter().zip([
                    &m.curves[3],
                    &m.curves[4],
                    &m.curves[5],
                    &m.fppa_curve,
                ]) {
                    tx.exec(
                        "INSERT INTO rep_curves (session, rep, quantity, deg) VALUES (?1, ?2, ?3, ?4)",
                        vals![&id, m.rep as i64, *quantity, curve_text(curve)],
                    )?;
                }
            }
            if tx.is_pg() {
                replace_files(tx, &id, files)?;
            }
            Ok(())
        })?;
        Ok(id)
    }

    /// Marks a session `ended` without metrics (its report could not be made: too
    /// short, unreadable). On a server its recording goes with it.
    pub fn mark_ended(&self, recording: &Path, ended_utc: &str) -> Result<()> {
        let id = self.key(recording)?;
        let sql = "UPDATE sessions SET state = 'ended', pid = NULL, ended_utc = ?2 WHERE id = ?1";
        if self.db.exec(sql, vals![&id, ended_utc])? == 0 {
            self.recording_started(recording, &read_header(recording)?, 0)?;
            self.db.exec(sql, vals![&id, ended_utc])?;
        }
        if self.db.is_pg() {
            let files = session_files(recording, None, None)?;
            self.db.transaction(|tx| replace_files(tx, &id, files))?;
        }
        Ok(())
    }

    /// Analyses one recording of the directory and indexes it: `ended` when it ends with
    /// the [`ENDED_COMMENT`] trailer, else `crashed`; its report written beside it when
    /// missing. Returns the archive's id.
    pub fn index_recording(&self, recording: &Path) -> Result<String> {
        let analysed = analyse_recording(recording, None, None, None)?;
        let report_dir = report_dir_of(recording);
        if !report_dir.is_dir() {
            let mut meta = ReportMeta::from_recording(recording)?
                .unwrap_or_else(|| ReportMeta::from_session(&analysed.session));
            meta.height_m = Some(analysed.session.height);
            meta.sex = Some(analysed.session.sex);
            imupose_offline::report::write_report_with(&analysed.angles, &meta, &report_dir)?;
        }
        let ended = ended_normally(recording);
        self.recording_ended(recording, &analysed, Some(&report_dir), ended.as_deref())
    }

    /// Computes the metrics of this station's `crashed` sessions that have none yet
    /// (from their recordings as far as they were written). Returns how many; a
    /// recording that cannot be analysed (too short) keeps its row without metrics.
    pub fn recover(&self) -> Result<usize> {
        let names = self.crashed_without_metrics()?;
        let mut n = 0;
        for name in names {
            let rec = self.dir.join(&name);
            if rec.is_file() && self.index_recording(&rec).is_ok() {
                n += 1;
            }
        }
        Ok(n)
    }

    /// The recordings (file names) of this station's crashed sessions without metrics.
    fn crashed_without_metrics(&self) -> Result<Vec<String>> {
        let mut p = Vec::new();
        let own = self.own(1, &mut p);
        self.db
            .query(
                &format!(
                    "SELECT recording FROM sessions WHERE state = 'crashed' AND software IS NULL{own}"
                ),
                &p,
            )?
            .iter()
            .map(|r| r.get(0))
            .collect()
    }

    /// Rebuilds the index of `dir` from its recordings in the process's [`Store`]: see
    /// [`Archive::reindex_with`].
    pub fn reindex(dir: &Path) -> Result<(Archive, Reindexed)> {
        Self::reindex_with(dir, &process_store())
    }

    /// Rebuilds the index of `dir` from its recordings: every session recording (not
    /// `calibration-*.csv`) analysed again with this version, rows of vanished recordings
    /// dropped; a recording a running daemon is writing is left `live`. A damaged index
    /// file is moved aside first (`imupose-archive.sqlite.damaged-<UTC>`) and a new one
    /// built. On a server, this station's recordings are uploaded with their rows and
    /// only this station's rows are dropped.
    pub fn reindex_with(dir: &Path, store: &Store) -> Result<(Archive, Reindexed)> {
        let mut out = Reindexed::default();
        let a = match Self::open_with(dir, store) {
            Ok(a) => a,
            Err(e) if *store == Store::Sqlite && Self::index_path(dir).is_file() => {
                let aside = dir.join(format!(
                    "{INDEX_FILE}.damaged-{}",
                    now_utc().replace(':', "-")
                ));
                for ext in ["", "-wal", "-shm"] {
                    let p = PathBuf::from(format!("{}{ext}", Self::index_path(dir).display()));
                    if p.exists() {
                        let to = PathBuf::from(format!("{}{ext}", aside.display()));
                        std::fs::rename(&p, &to).with_context(|| {
                            format!("{e:#}; and it cannot be moved aside to {}", to.display())
                        })?;
                    }
                }
                out.moved_aside = Some(aside);
                Self::open_with(dir, store)?
            }
            Err(e) => return Err(e),
        };
        let mut recs: Vec<PathBuf> = std::fs::read_dir(dir)
            .with_context(|| format!("{}: cannot list", dir.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| is_session_recording(p))
            .collect();
        recs.sort();
        let mut p = Vec::new();
        let own = a.own(1, &mut p);
        let live: Vec<String> =
            a.db.query(
                &format!("SELECT recording FROM sessions WHERE state = 'live'{own}"),
                &p,
            )?
            .iter()
            .map(|r| r.get(0))
            .collect::<Result<_>>()?;
        let mut keep = Vec::new();
        for rec in &recs {
            let name = file_name(rec);
            if live.contains(&name) {
                out.live += 1;
                keep.push(a.key(rec)?);
                continue;
            }
            match a.index_recording(rec) {
                Ok(id) => {
                    out.indexed += 1;
                    keep.push(id);
                }
                Err(e) => {
                    // a recording without metrics (too short, not a daemon recording) is
                    // still a session of the archive when its header says whose it is
                    let header = read_header(rec).unwrap_or_default();
                    if embedded_session(&header).is_some() {
                        let id = a.recording_started(rec, &header, 0)?;
                        let state = if ended_normally(rec).is_some() {
                            "ended"
                        } else {
                            "crashed"
                        };
                        a.db.exec(
                            "UPDATE sessions SET state = ?2, pid = NULL, software = ?3 WHERE id = ?1",
                            vals![&id, state, SOFTWARE],
                        )?;
                        keep.push(id);
                    }
                    out.skipped.push((name, format!("{e:#}")));
                }
            }
        }
        let mut p = Vec::new();
        let own = a.own(1, &mut p);
        let all: Vec<String> =
            a.db.query(&format!("SELECT id FROM sessions WHERE TRUE{own}"), &p)?
                .iter()
                .map(|r| r.get(0))
                .collect::<Result<_>>()?;
        for id in all.iter().filter(|id| !keep.contains(id)) {
            a.db.exec("DELETE FROM sessions WHERE id = ?1", vals![id])?;
            out.dropped += 1;
        }
        Ok((a, out))
    }

    fn summaries(&self, filter: &PatientFilter, id: Option<&str>) -> Result<Vec<SessionSummary>> {
        let station = if self.db.is_pg() { "station" } else { "NULL" };
        let mut sql = format!(
            "SELECT id, session_id, patient, started_utc, ended_utc, state, leg, height_m, sex, recording, report, reps,
                    quality, valid_share, baseline_drift_deg, software, recipe, {station} FROM sessions",
        );
        let mut args: Vec<Val> = Vec::new();
        match (filter, id) {
            (_, Some(key)) => {
                sql.push_str(" WHERE id = ?1");
                args.push(key.into());
            }
            (PatientFilter::All, None) => {}
            (PatientFilter::Unassigned, None) => sql.push_str(" WHERE patient IS NULL"),
            (PatientFilter::Patient(p), None) => {
                sql.push_str(" WHERE patient = ?1");
                args.push(p.into());
            }
        }
        sql.push_str(" ORDER BY started_utc, id");
        let mut out = Vec::new();
        for r in self.db.query(&sql, &args)? {
            let station: Option<String> = r.get(17)?;
            // a file of this station is in its directory; another station's is named only
            let here = station.is_none() || station == self.station;
            let at = |name: String| {
                if here {
                    self.dir.join(name)
                } else {
                    PathBuf::from(name)
                }
            };
            out.push(SessionSummary {
                id: r.get(0)?,
                session_id: r.get(1)?,
                patient: r.get(2)?,
                started_utc: r.get(3)?,
                ended_utc: r.get(4)?,
                state: r.get(5)?,
                leg: r.get(6)?,
                height_m: r.get(7)?,
                sex: r.get(8)?,
                recording: at(r.get(9)?),
                report: r.get::<Option<String>>(10)?.map(at),
                reps: r.get::<Option<i64>>(11)?.map(|n| n as u64),
                peak_knee_flexion_deg: MeanSd::default(),
                peak_fppa_deg: MeanSd::default(),
                peak_hip_adduction_deg: MeanSd::default(),
                quality: r.get(12)?,
                valid_share: r.get(13)?,
                baseline_drift_deg: r.get(14)?,
                software: r.get(15)?,
                recipe: r.get(16)?,
                station,
            });
        }
        for s in &mut out {
            let reps = self.reps(&s.id)?;
            let col =
                |f: fn(&RepRow) -> Option<f64>| -> Vec<f64> { reps.iter().filter_map(f).collect() };
            s.peak_knee_flexion_deg = mean_sd(&col(|r| r.peak_knee_flexion_deg));
            s.peak_fppa_deg = mean_sd(&col(|r| r.peak_fppa_deg));
            s.peak_hip_adduction_deg = mean_sd(&col(|r| r.peak_hip_adduction_deg));
        }
        Ok(out)
    }

    fn reps(&self, id: &str) -> Result<Vec<RepRow>> {
        self.db
            .query(
                "SELECT rep, start_s, end_s, duration_s, peak_knee_flexion_deg, peak_hip_flexion_deg, peak_hip_adduction_deg,
                    peak_ankle_flexion_deg, peak_fppa_deg, knee_flexion_rom_deg, returned_to_standing
             FROM reps WHERE session = ?1 ORDER BY rep",
                vals![id],
            )?
            .iter()
            .map(|r| {
                Ok(RepRow {
                    rep: r.get::<i64>(0)? as u64,
                    start_s: r.get(1)?,
                    end_s: r.get(2)?,
                    duration_s: r.get(3)?,
                    peak_knee_flexion_deg: r.get(4)?,
                    peak_hip_flexion_deg: r.get(5)?,
                    peak_hip_adduction_deg: r.get(6)?,
                    peak_ankle_flexion_deg: r.get(7)?,
                    peak_fppa_deg: r.get(8)?,
                    knee_flexion_rom_deg: r.get(9)?,
                    returned_to_standing: r.get(10)?,
                })
            })
            .collect()
    }

    /// Every patient, by id (for `GET /api/patients`).
    pub fn patients(&self) -> Result<Vec<PatientSummary>> {
        let mut out = Vec::new();
        for r in self.db.query(
            "SELECT patient, COUNT(*), MIN(started_utc), MAX(started_utc) FROM sessions
             WHERE patient IS NOT NULL GROUP BY patient ORDER BY patient",
            &[],
        )? {
            out.push(PatientSummary {
                patient: r.get(0)?,
                sessions: r.get::<i64>(1)? as u64,
                first_utc: r.get(2)?,
                last_utc: r.get(3)?,
                last_height_m: None,
                last_sex: None,
                last_leg: None,
            });
        }
        for p in &mut out {
            if let Some(r) = self.db.query_opt(
                "SELECT height_m, sex, leg FROM sessions WHERE patient = ?1
                     ORDER BY started_utc DESC, id DESC LIMIT 1",
                vals![&p.patient],
            )? {
                p.last_height_m = r.get(0)?;
                p.last_sex = r.get(1)?;
                p.last_leg = r.get(2)?;
            }
        }
        Ok(out)
    }

    /// The sessions `filter` selects, oldest first (for `GET /api/patients/{id}/sessions`).
    pub fn sessions(&self, filter: &PatientFilter) -> Result<Vec<SessionSummary>> {
        self.summaries(filter, None)
    }

    /// One session by the archive's id or the daemon's session id, with its repetitions
    /// (for `GET /api/sessions/{id}`).
    pub fn session(&self, id: &str) -> Result<Option<SessionDetail>> {
        let Some(key) = self.key_of(id)? else {
            return Ok(None);
        };
        let Some(summary) = self
            .summaries(&PatientFilter::All, Some(&key))?
            .into_iter()
            .next()
        else {
            return Ok(None);
        };
        let repetitions = self.reps(&summary.id)?;
        Ok(Some(SessionDetail {
            summary,
            repetitions,
        }))
    }

    /// A session's time-normalised repetition curves (by the archive's id or the daemon's
    /// session id), with their mean ± SD per point; `None` for an unknown session.
    pub fn curves(&self, id: &str) -> Result<Option<SessionCurves>> {
        let Some(key) = self.key_of(id)? else {
            return Ok(None);
        };
        let rows: Vec<(i64, String, String)> = self
            .db
            .query(
                "SELECT rep, quantity, deg FROM rep_curves WHERE session = ?1 ORDER BY rep, quantity",
                vals![&key],
            )?
            .iter()
            .map(|r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)))
            .collect::<Result<_>>()?;
        let mut reps: Vec<u64> = rows.iter().map(|r| r.0 as u64).collect();
        reps.dedup();
        let mut curves = std::collections::BTreeMap::new();
        for q in CURVE_QUANTITIES {
            let per_rep: Vec<Vec<Option<f64>>> = reps
                .iter()
                .map(|&rep| {
                    rows.iter()
                        .find(|r| r.0 as u64 == rep && r.1 == q)
                        .map(|r| parse_curve(&r.2))
                        .unwrap_or_else(|| vec![None; CURVE_POINTS])
                })
                .collect();
            let (mut mean, mut sd) = (Vec::new(), Vec::new());
            for i in 0..CURVE_POINTS {
                let m = mean_sd(
                    &per_rep
                        .iter()
                        .filter_map(|c| c.get(i).copied().flatten())
                        .collect::<Vec<f64>>(),
                );
                mean.push(m.mean);
                sd.push(m.sd);
            }
            curves.insert(
                q.to_string(),
                CurveSet {
                    mean,
                    sd,
                    reps: per_rep,
                },
            );
        }
        Ok(Some(SessionCurves {
            id: key,
            points: CURVE_POINTS,
            reps,
            curves,
        }))
    }

    /// The archive's id of a session named by its id or the daemon's session id. On a
    /// server two stations' daemons may have given the same session id (`S2-<start>`):
    /// the archive's id wins, then this station's session.
    fn key_of(&self, id: &str) -> Result<Option<String>> {
        let row = match &self.station {
            Some(st) => self.db.query_opt(
                "SELECT id FROM sessions WHERE id = ?1 OR session_id = ?1
                 ORDER BY (id = ?1) DESC, (station = ?2) DESC, id LIMIT 1",
                vals![id, st],
            )?,
            None => self.db.query_opt(
                "SELECT id FROM sessions WHERE id = ?1 OR session_id = ?1 ORDER BY id LIMIT 1",
                vals![id],
            )?,
        };
        row.map(|r| r.get(0)).transpose()
    }

    /// A file of a session's report (`report.html`, `reps.csv`, `curves.csv`): its path
    /// when `name` is a plain file name (no separator, not hidden) of a regular file
    /// directly inside the report directory the index names for the session; `None`
    /// otherwise (unknown session, no report, no such file, a symlink or a directory, a
    /// server archive: see [`Archive::report_bytes`]). Nothing outside the report
    /// directory can be named.
    pub fn report_file(&self, id: &str, name: &str) -> Result<Option<PathBuf>> {
        if !plain_name(name) || self.db.is_pg() {
            return Ok(None);
        }
        let Some(key) = self.key_of(id)? else {
            return Ok(None);
        };
        let report: Option<String> = self
            .db
            .query_opt("SELECT report FROM sessions WHERE id = ?1", vals![&key])?
            .map(|r| r.get(0))
            .transpose()?
            .flatten();
        let Some(report) = report.filter(|r| plain_name(r)) else {
            return Ok(None);
        };
        let dir = self.dir.join(report);
        let Ok(entries) = std::fs::read_dir(&dir) else {
            return Ok(None);
        };
        for e in entries.flatten() {
            if e.file_name().to_str() == Some(name) && e.file_type().is_ok_and(|t| t.is_file()) {
                return Ok(Some(e.path()));
            }
        }
        Ok(None)
    }

    /// The bytes of a file of a session's report (as [`Archive::report_file`] names it):
    /// read from the report directory (SQLite), or from the server, whichever station
    /// made it. `None` for an unknown session or file.
    pub fn report_bytes(&self, id: &str, name: &str) -> Result<Option<Vec<u8>>> {
        if !plain_name(name) {
            return Ok(None);
        }
        if !self.db.is_pg() {
            return match self.report_file(id, name)? {
                Some(p) => {
                    Ok(Some(std::fs::read(&p).with_context(|| {
                        format!("{}: cannot read", p.display())
                    })?))
                }
                None => Ok(None),
            };
        }
        let Some(key) = self.key_of(id)? else {
            return Ok(None);
        };
        self.db
            .query_opt(
                "SELECT bytes FROM files WHERE session = ?1 AND kind = 'report' AND name = ?2",
                vals![&key, name],
            )?
            .map(|r| r.get(0))
            .transpose()
    }

    /// Copies a patient's recordings, reports and calibration recordings into `out`
    /// (created; one entry per session, named by the archive's id), with
    /// `sessions.csv` (one row per session) and `repetitions.csv` (one row per
    /// repetition of every session). On a server, the files are those it stores, from
    /// every station.
    pub fn export_patient(&self, patient: &str, out: &Path) -> Result<Exported> {
        check_patient_id(patient).map_err(|e| anyhow::anyhow!("--patient: {e}"))?;
        let sessions = self.sessions(&PatientFilter::Patient(patient.to_string()))?;
        if sessions.is_empty() {
            bail!("no session of this patient in {}", self.place());
        }
        std::fs::create_dir_all(out)
            .with_context(|| format!("{}: cannot create", out.display()))?;
        let mut sess_csv = String::from(
            "session,session_id,started_utc,ended_utc,state,leg,height_m,sex,reps,quality,valid_share,baseline_drift_deg,software,recipe\n",
        );
        let mut reps_csv = String::from(
            "session,started_utc,leg,rep,start_s,end_s,duration_s,peak_knee_flexion_deg,peak_hip_flexion_deg,peak_hip_adduction_deg,peak_ankle_flexion_deg,peak_fppa_deg,knee_flexion_rom_deg,returned_to_standing\n",
        );
        let o = |v: Option<f64>| v.map(|x| format!("{x:.3}")).unwrap_or_default();
        let t = |v: &Option<String>| v.clone().unwrap_or_default().replace(',', ";");
        let mut n_reps = 0;
        for s in &sessions {
            if self.db.is_pg() {
                self.export_files(&s.id, out)?;
            } else {
                copy_into(&s.recording, out)?;
                if let Some(r) = &s.report {
                    copy_into(r, out)?;
                }
                for cal in self.calibrations_of(&s.id)? {
                    copy_into(&cal, out)?;
                }
            }
            sess_csv.push_str(&format!(
                "{},{},{},{},{},{},{},{},{},{},{},{},{},{}\n",
                s.id,
                t(&s.session_id),
                t(&s.started_utc),
                t(&s.ended_utc),
                s.state,
                t(&s.leg),
                o(s.height_m),
                t(&s.sex),
                s.reps.map(|n| n.to_string()).unwrap_or_default(),
                t(&s.quality),
                o(s.valid_share),
                o(s.baseline_drift_deg),
                t(&s.software),
                t(&s.recipe),
            ));
            for r in self.reps(&s.id)? {
                n_reps += 1;
                reps_csv.push_str(&format!(
                    "{},{},{},{},{:.3},{:.3},{:.3},{},{},{},{},{},{},{}\n",
                    s.id,
                    t(&s.started_utc),
                    t(&s.leg),
                    r.rep,
                    r.start_s,
                    r.end_s,
                    r.duration_s,
                    o(r.peak_knee_flexion_deg),
                    o(r.peak_hip_flexion_deg),
                    o(r.peak_hip_adduction_deg),
                    o(r.peak_ankle_flexion_deg),
                    o(r.peak_fppa_deg),
                    o(r.knee_flexion_rom_deg),
                    r.returned_to_standing,
                ));
            }
        }
        for (name, text) in [("sessions.csv", sess_csv), ("repetitions.csv", reps_csv)] {
            let p = out.join(name);
            std::fs::write(&p, text).with_context(|| format!("{}: cannot write", p.display()))?;
        }
        Ok(Exported {
            sessions: sessions.len(),
            repetitions: n_reps,
        })
    }

    /// A server session's files written into `out`: the recording as `<id>.csv`, the
    /// report's files in `<id>-report/`, the calibration recording by its name.
    fn export_files(&self, id: &str, out: &Path) -> Result<()> {
        for r in self.db.query(
            "SELECT kind, name, bytes FROM files WHERE session = ?1 ORDER BY kind, name",
            vals![id],
        )? {
            let (kind, name, bytes): (String, String, Vec<u8>) = (r.get(0)?, r.get(1)?, r.get(2)?);
            if !plain_name(&name) {
                continue;
            }
            let to = match kind.as_str() {
                "recording" => out.join(format!("{id}.csv")),
                "report" => {
                    let d = out.join(format!("{id}-report"));
                    std::fs::create_dir_all(&d)
                        .with_context(|| format!("{}: cannot create", d.display()))?;
                    d.join(&name)
                }
                _ => out.join(&name),
            };
            std::fs::write(&to, bytes)
                .with_context(|| format!("{}: cannot write", to.display()))?;
        }
        Ok(())
    }

    /// The calibration recordings a session used that lie in the archive directory.
    fn calibrations_of(&self, id: &str) -> Result<Vec<PathBuf>> {
        let cal: Option<String> = self
            .db
            .query_opt("SELECT calibration FROM sessions WHERE id = ?1", vals![id])?
            .map(|r| r.get(0))
            .transpose()?
            .flatten();
        Ok(cal
            .map(PathBuf::from)
            .filter(|p| p.is_file() && p.parent() == Some(self.dir.as_path()))
            .into_iter()
            .collect())
    }

    /// Deletes everything of one patient: the recordings and reports of their sessions,
    /// the calibration recordings those used, any other recording of the directory whose
    /// header names them, and their rows; then VACUUM and a WAL checkpoint, so that with
    /// `secure_delete` no byte of theirs stays in the index's files. Refused while one of
    /// their sessions is live.
    ///
    /// On a server: every row of theirs from every station (sessions, repetitions,
    /// curves, stored files), then `VACUUM FULL` of those tables (their files rewritten
    /// without the rows) and, when the role may, a WAL switch and a `CHECKPOINT` (so the
    /// server's old WAL segments can go); this station's own files of theirs as above.
    /// The other stations that recorded them are named in [`Deleted::other_stations`]:
    /// their local recordings stay until `archive delete` runs there.
    pub fn delete_patient(&self, patient: &str) -> Result<Deleted> {
        check_patient_id(patient).map_err(|e| anyhow::anyhow!("--patient: {e}"))?;
        let sessions = self.sessions(&PatientFilter::Patient(patient.to_string()))?;
        if let Some(s) = sessions.iter().find(|s| s.state == "live") {
            bail!(
                "session {} of this patient is being recorded{}: end it (start another session, or stop the daemon) first",
                s.id,
                s.station
                    .as_ref()
                    .map(|st| format!(" on station {st}"))
                    .unwrap_or_default()
            );
        }
        let mut doomed: Vec<PathBuf> = Vec::new();
        let mut out = Deleted::default();
        for s in &sessions {
            if s.station.is_some() && s.station != self.station {
                out.other_stations.extend(s.station.clone());
                continue;
            }
            doomed.push(s.recording.clone());
            doomed.push(report_dir_of(&s.recording));
            doomed.extend(self.calibrations_of(&s.id)?);
        }
        out.other_stations.sort();
        out.other_stations.dedup();
        // recordings the index does not know (or files of the patient left by a crash)
        if let Ok(entries) = std::fs::read_dir(&self.dir) {
            for e in entries.flatten() {
                let p = e.path();
                if !p.is_file() || p.extension().is_none_or(|x| x != "csv") {
                    continue;
                }
                let header = read_header(&p).unwrap_or_default();
                let names = embedded_session(&header)
                    .and_then(|t| Session::parse(&t, &p).ok().and_then(|s| s.patient));
                if names.as_deref() == Some(patient) {
                    doomed.push(report_dir_of(&p));
                    doomed.push(p);
                }
            }
        } else if !self.db.is_pg() {
            bail!("{}: cannot list", self.dir.display());
        }
        doomed.sort();
        doomed.dedup();
        for p in doomed {
            let r = if p.is_dir() {
                std::fs::remove_dir_all(&p)
            } else if p.exists() {
                std::fs::remove_file(&p)
            } else {
                continue;
            };
            r.with_context(|| format!("{}: cannot delete", p.display()))?;
            out.files.push(p);
        }
        out.sessions = self
            .db
            .exec("DELETE FROM sessions WHERE patient = ?1", vals![patient])?
            as usize;
        match &self.db {
            Db::Lite(c) => {
                c.execute_batch("VACUUM;")?;
                let (busy, _, _): (i64, i64, i64) =
                    c.query_row("PRAGMA wal_checkpoint(TRUNCATE)", [], |r| {
                        Ok((r.get(0)?, r.get(1)?, r.get(2)?))
                    })?;
                if busy != 0 {
                    bail!(
                        "the patient's rows are deleted, but another process holds the index open: its write-ahead log still holds old pages until that process closes it (stop the daemon and run the delete again)"
                    );
                }
            }
            Db::Pg(_) => {
                self.db
                    .batch(&format!("VACUUM FULL {}", pg::PG_TABLES))
                    .context("the patient's rows are deleted, but VACUUM FULL failed (the role must own the archive's tables): their bytes stay in the server's files until it runs")?;
                if let Err(e) = self.db.batch("SELECT pg_switch_wal(); CHECKPOINT;") {
                    out.note = Some(format!(
                        "the server's write-ahead log holds the deleted rows until its next checkpoints recycle it (this role may not run pg_switch_wal() and CHECKPOINT: {e}); for them to go at once, its administrator runs `SELECT pg_switch_wal(); CHECKPOINT;` (with wal_recycle = off, docs/archive.md)"
                    ));
                }
            }
        }
        Ok(out)
    }
}

fn setup_sqlite(c: &Connection) -> Result<()> {
    c.busy_timeout(std::time::Duration::from_secs(5))?;
    // WAL: readers never block the writer, a killed writer leaves the last committed
    // state; NORMAL: commits are durable once the WAL is checkpointed or synced
    let mode: String = c.query_row("PRAGMA journal_mode = WAL", [], |r| r.get(0))?;
    if !mode.eq_ignore_ascii_case("wal") {
        bail!("cannot switch the index to WAL (journal mode {mode})");
    }
    c.execute_batch(
        "PRAGMA synchronous = NORMAL; PRAGMA secure_delete = ON; PRAGMA foreign_keys = ON;",
    )?;
    let version: i64 = c.query_row("PRAGMA user_version", [], |r| r.get(0))?;
    if version > SCHEMA_VERSION {
        bail!(
            "the index has schema version {version}, newer than this imupose's {SCHEMA_VERSION}: use a newer imupose, or move it aside and `imupose archive reindex`"
        );
    }
    // Each step under the write lock, the version read again inside it: another
    // process (the recorder and an HTTP route, two daemons) may be opening the same new
    // index at this moment and have migrated it already.
    while (version as usize) < MIGRATIONS.len() {
        c.execute_batch("BEGIN IMMEDIATE")?;
        let step = (|| -> Result<bool> {
            let v: i64 = c.query_row("PRAGMA user_version", [], |r| r.get(0))?;
            let Some(sql) = MIGRATIONS.get(v as usize) else {
                return Ok(false);
            };
            c.execute_batch(sql)
                .with_context(|| format!("migrating the index to schema {}", v + 1))?;
            c.pragma_update(None, "user_version", v + 1)?;
            Ok(true)
        })();
        match step {
            Ok(more) => {
                c.execute_batch("COMMIT")?;
                if !more {
                    break;
                }
            }
            Err(e) => {
                let _ = c.execute_batch("ROLLBACK");
                return Err(e);
            }
        }
    }
    Ok(())
}

/// A curve as stored: comma-separated values with 3 decimals, empty where undefined.
fn curve_text(c: &[f64]) -> String {
    c.iter()
        .map(|v| {
            if v.is_finite() {
                format!("{v:.3}")
            } else {
                String::new()
            }
        })
        .collect::<Vec<_>>()
        .join(",")
}

/// A stored curve read back ([`CURVE_POINTS`] values; a value that does not parse is
/// undefined).
fn parse_curve(t: &str) -> Vec<Option<f64>> {
    let mut v: Vec<Option<f64>> = t
        .split(',')
        .map(|x| x.trim().parse::<f64>().ok().filter(|y| y.is_finite()))
        .collect();
    v.resize(CURVE_POINTS, None);
    v
}

/// `female` or `male` (the model's `Sex`, named as the session file names it).
fn sex_name(s: impl std::fmt::Debug) -> String {
    format!("{s:?}").to_lowercase()
}

fn stem(p: &Path) -> Result<String> {
    p.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .with_context(|| format!("{}: no file name", p.display()))
}

fn file_name(p: &Path) -> String {
    p.file_name()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// The report directory of a recording: `<stem>-report` beside it.
pub fn report_dir_of(recording: &Path) -> PathBuf {
    let stem = recording
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    recording.with_file_name(format!("{stem}-report"))
}

fn copy_into(src: &Path, out: &Path) -> Result<()> {
    let to = out.join(src.file_name().context("no file name")?);
    if src.is_dir() {
        std::fs::create_dir_all(&to)?;
        for e in std::fs::read_dir(src)?.flatten() {
            copy_into(&e.path(), &to)?;
        }
    } else if src.is_file() {
        std::fs::copy(src, &to)
            .with_context(|| format!("{} → {}: cannot copy", src.display(), to.display()))?;
    }
    Ok(())
}

/// The daemon's hook when a recording opens: indexes it as `live` in the archive of its
/// directory, written by process `pid` (the daemon's). Returns whether crashed sessions
/// wait for their metrics ([`Archive::recover`], which the caller runs on a thread of its
/// own). Errors are returned for the caller to log (they never name the patient).
pub fn on_recording_started(recording: &Path, header: &str, pid: u32) -> Result<bool> {
    let dir = recording.parent().unwrap_or(Path::new("."));
    let a = Archive::open(dir)?;
    a.recording_started(recording, header, pid)?;
    Ok(!a.crashed_without_metrics()?.is_empty())
}

/// The daemon's hook when a session ended and its report was written: indexes it as
/// `ended` with the report's repetitions and quality.
pub fn on_recording_ended(
    recording: &Path,
    analysed: &RecordedSession,
    report_dir: Option<&Path>,
    ended_utc: &str,
) -> Result<()> {
    let dir = recording.parent().unwrap_or(Path::new("."));
    Archive::open(dir)?.recording_ended(recording, analysed, report_dir, Some(ended_utc))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn curves_round_trip_with_undefined_points() {
        let mut c = [0.0; CURVE_POINTS];
        for (i, v) in c.iter_mut().enumerate() {
            *v = i as f64 * 0.5 - 3.0;
        }
        c[7] = f64::NAN;
        let back = parse_curve(&curve_text(&c));
        assert_eq!(back.len(), CURVE_POINTS);
        assert_eq!(back[0], Some(-3.0));
        assert_eq!(back[7], None);
        assert_eq!(back[100], Some(47.0));
        // short or damaged text: padded, junk undefined
        let b = parse_curve("1.5,x,2");
        assert_eq!(b.len(), CURVE_POINTS);
        assert_eq!(&b[..4], &[Some(1.5), None, Some(2.0), None]);
    }

    #[test]
    fn utc_formats_unix_seconds() {
        assert_eq!(utc(0), "1970-01-01T00:00:00Z");
        assert_eq!(utc(1_797_242_400), "2026-12-14T10:00:00Z");
    }

    #[test]
    fn this_process_is_alive_and_pid_0_is_not() {
        let me: i64 = std::fs::read_link("/proc/self")
            .unwrap()
            .to_string_lossy()
            .parse()
            .unwrap();
        assert!(process_alive(me));
        assert!(!process_alive(0));
    }
}
