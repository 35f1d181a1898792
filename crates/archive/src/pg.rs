//! The archive on a clinic's PostgreSQL server (`[archive] url = "postgres://…"`,
//! docs/archive.md, "Several stations"): the connection (TLS off loopback, the password
//! from the URL, a file or the PostgreSQL password file, never printed) and the schema's
//! migrations there.

use std::path::{Path, PathBuf};
use std::str::FromStr as _;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use postgres::config::{Host, SslMode};

/// How a station reaches the shared archive.
#[derive(Clone, PartialEq, Eq)]
pub struct PgSettings {
    /// `postgres://user@host[:port]/db` (a password in it is used, never printed; a
    /// unix socket is a percent-encoded path as host, or `?host=/dir`).
    pub url: String,
    /// This station's name, stored with each of its sessions (1–32 of
    /// `A-Z a-z 0-9 . _ -`).
    pub station: String,
    /// A file whose first line is the password (instead of one in the URL).
    pub password_file: Option<PathBuf>,
    /// PEM file of the certificate authorities that sign the server's certificate (else
    /// the public web roots).
    pub ca_file: Option<PathBuf>,
}

impl std::fmt::Debug for PgSettings {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PgSettings")
            .field("url", &redacted(&self.url))
            .field("station", &self.station)
            .field("password_file", &self.password_file)
            .field("ca_file", &self.ca_file)
            .finish()
    }
}

/// Checks a station name: 1–32 of `A-Z a-z 0-9 . _ -`, not starting with `.`.
pub fn check_station(s: &str) -> std::result::Result<(), String> {
    let ok = !s.is_empty()
        && s.len() <= 32
        && !s.starts_with('.')
        && s.bytes()
            .all(|b| b.is_ascii_alphanumeric() || b"._-".contains(&b));
    if ok {
        Ok(())
    } else {
        Err(format!(
            "station name {s:?}: expected 1 to 32 of A-Z a-z 0-9 . _ -, not starting with '.'"
        ))
    }
}

/// A host name made a station name: other characters become `-`, cut at 32.
pub fn station_from_hostname(h: &str) -> String {
    let s: String = h
        .trim()
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "._-".contains(c) {
                c
            } else {
                '-'
            }
        })
        .take(32)
        .collect();
    let s = s.trim_start_matches('.').to_string();
    if s.is_empty() { "station".into() } else { s }
}

/// The URL with any password replaced by `***` (for messages).
pub fn redacted(url: &str) -> String {
    let Some((scheme, rest)) = url.split_once("://") else {
        return "(not a postgres:// URL)".into();
    };
    // the authority ends at the path or the query; its credentials end at its last `@`
    // (an unencoded `@` in a password stays hidden)
    let end = rest.find(['/', '?']).unwrap_or(rest.len());
    let (auth, tail) = match rest[..end].rfind('@') {
        Some(at) => (&rest[..at], &rest[at..]),
        None => return url.split('?').next().unwrap_or(url).to_string(),
    };
    let user = auth.split(':').next().unwrap_or("");
    let shown = if auth.contains(':') {
        format!("{user}:***")
    } else {
        user.to_string()
    };
    // query parameters may carry a password too
    let tail = tail.split('?').next().unwrap_or(tail);
    format!("{scheme}://{shown}{tail}")
}

/// Whether every host of the URL is on this machine: a unix socket, `localhost` or a
/// loopback address (then TLS is not required).
pub fn is_local(cfg: &postgres::Config) -> bool {
    let hosts_local = cfg.get_hosts().iter().all(|h| match h {
        Host::Unix(_) => true,
        Host::Tcp(name) => {
            name.eq_ignore_ascii_case("localhost")
                || name
                    .trim_matches(['[', ']'])
                    // (an address value, core's: nothing here opens a socket)
                    .parse::<core::net::IpAddr>()
                    .is_ok_and(|ip| ip.is_loopback())
        }
    });
    hosts_local && cfg.get_hostaddrs().iter().all(|a| a.is_loopback())
}

/// The password for `cfg` in a PostgreSQL password file (`host:port:db:user:password`
/// lines, `*` matching anything, `\:` and `\\` escaped).
pub fn pgpass_lookup(text: &str, host: &str, port: u16, db: &str, user: &str) -> Option<String> {
    for line in text.lines() {
        if line.trim_start().starts_with('#') || line.trim().is_empty() {
            continue;
        }
        let mut fields = Vec::new();
        let mut cur = String::new();
        let mut chars = line.chars();
        while let Some(c) = chars.next() {
            match c {
                '\\' => {
                    if let Some(n) = chars.next() {
                        cur.push(n);
                    }
                }
                ':' if fields.len() < 4 => fields.push(std::mem::take(&mut cur)),
                c => cur.push(c),
            }
        }
        fields.push(cur);
        if fields.len() != 5 {
            continue;
        }
        let port = port.to_string();
        let m = |f: &str, v: &str| f == "*" || f == v;
        if m(&fields[0], host) && m(&fields[1], &port) && m(&fields[2], db) && m(&fields[3], user) {
            return Some(fields[4].clone());
        }
    }
    None
}

/// Checks an `[archive] url` without connecting: a `postgres://` URL that parses, names
/// a database, and does not turn TLS off for a server off loopback. The message never
/// holds the password.
pub fn check_url(url: &str) -> std::result::Result<(), String> {
    parse_url(url).map(|_| ()).map_err(|e| format!("{e:#}"))
}

fn parse_url(url: &str) -> Result<postgres::Config> {
    if !(url.starts_with("postgres://") || url.starts_with("postgresql://")) {
        bail!(
            "url {}: expected postgres://user@host[:port]/database",
            redacted(url)
        );
    }
    let cfg = postgres::Config::from_str(url)
        .map_err(|e| anyhow::anyhow!("url {}: {e}", redacted(url)))?;
    if cfg.get_dbname().is_none() {
        bail!(
            "url {}: names no database (postgres://user@host/DATABASE)",
            redacted(url)
        );
    }
    if cfg.get_ssl_mode() == SslMode::Disable && !is_local(&cfg) {
        bail!(
            "url {}: sslmode=disable off loopback: the server is reached over the network, TLS is required",
            redacted(url)
        );
    }
    Ok(cfg)
}

/// The URL parsed, with the password filled in from `password_file` or the password
/// file (`$PGPASSFILE`, else `~/.pgpass`) when the URL has none; TLS required off
/// loopback.
pub fn config(s: &PgSettings) -> Result<postgres::Config> {
    check_station(&s.station).map_err(|e| anyhow::anyhow!("[archive] station: {e}"))?;
    let mut cfg = parse_url(&s.url).context("[archive]")?;
    cfg.connect_timeout(Duration::from_secs(5));
    cfg.application_name(&format!("imupose {}", s.station));
    if cfg.get_password().is_none() {
        if let Some(f) = &s.password_file {
            let text = std::fs::read_to_string(f)
                .with_context(|| format!("[archive] password_file {}: cannot read", f.display()))?;
            let pw = text.lines().next().unwrap_or("").trim_end();
            if pw.is_empty() {
                bail!("[archive] password_file {}: empty", f.display());
            }
            cfg.password(pw);
        } else if let Some(pw) = pgpass(&cfg) {
            cfg.password(pw);
        }
    }
    if !is_local(&cfg) {
        cfg.ssl_mode(SslMode::Require);
    }
    Ok(cfg)
}

/// The password file's entry for `cfg`'s first host, if any.
fn pgpass(cfg: &postgres::Config) -> Option<String> {
    let file = match std::env::var_os("PGPASSFILE") {
        Some(f) => PathBuf::from(f),
        None => PathBuf::from(std::env::var_os("HOME")?).join(".pgpass"),
    };
    let text = std::fs::read_to_string(file).ok()?;
    let host = match cfg.get_hosts().first()? {
        Host::Tcp(h) => h.clone(),
        // libpq names a socket's directory `localhost` in the file
        Host::Unix(_) => "localhost".into(),
    };
    let port = cfg.get_ports().first().copied().unwrap_or(5432);
    pgpass_lookup(
        &text,
        &host,
        port,
        cfg.get_dbname().unwrap_or(""),
        cfg.get_user().unwrap_or(""),
    )
}

/// The TLS client: rustls with the ring provider (as the daemon's TLS), the server's
/// certificate checked against `ca_file` or the public web roots.
fn tls(ca_file: Option<&Path>) -> Result<pg_rustls::MakeRustlsConnect> {
    use rustls::pki_types::CertificateDer;
    use rustls::pki_types::pem::PemObject as _;
    let mut roots = rustls::RootCertStore::empty();
    match ca_file {
        Some(f) => {
            let certs: Vec<CertificateDer<'static>> = CertificateDer::pem_file_iter(f)
                .with_context(|| format!("[archive] ca_file {}: cannot read", f.display()))?
                .collect::<std::result::Result<_, _>>()
                .with_context(|| {
                    format!("[archive] ca_file {}: not PEM certificates", f.display())
                })?;
            let (added, _) = roots.add_parsable_certificates(certs);
            if added == 0 {
                bail!("[archive] ca_file {}: no certificate in it", f.display());
            }
        }
        None => roots.extend(webpki_roots::TLS_SERVER_ROOTS.iter().cloned()),
    }
    // ring, as the daemon's TLS (one crypto stack; rustls marks its ring provider
    // deprecated for lacking post-quantum key exchange, which ring does not offer)
    #[allow(deprecated)]
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    let config = rustls::ClientConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .context("TLS setup")?
        .with_root_certificates(roots)
        .with_no_client_auth();
    Ok(pg_rustls::MakeRustlsConnect::new(config))
}

/// Connects to the server.
pub fn connect(s: &PgSettings) -> Result<postgres::Client> {
    let cfg = config(s)?;
    let tls = tls(s.ca_file.as_deref())?;
    cfg.connect(tls)
        .with_context(|| format!("archive server {}: cannot connect", redacted(&s.url)))
}

/// Schema migrations on PostgreSQL, as [`crate::MIGRATIONS`] on SQLite (entry `i` takes
/// the schema from version `i` to `i + 1`, kept in `imupose_schema`), with the station of
/// each session and the files themselves (`files`). Never edit one that has shipped.
pub const PG_MIGRATIONS: &[&str] = &[
    // 1: sessions (with the station that recorded them) and their repetitions
    "CREATE TABLE sessions (
        id TEXT PRIMARY KEY,            -- <station>.<the recording's file stem>
        station TEXT NOT NULL,
        session_id TEXT,
        patient TEXT,
        started_utc TEXT,
        ended_utc TEXT,
        state TEXT NOT NULL,
        pid BIGINT,
        leg TEXT,
        height_m DOUBLE PRECISION,
        sex TEXT,
        recording TEXT NOT NULL,        -- file name on its station
        report TEXT,
        reps BIGINT,
        software TEXT,
        indexed_utc TEXT
    );
    -- no statistics of patient ids: pg_statistic would keep copies after a delete
    ALTER TABLE sessions ALTER COLUMN patient SET STATISTICS 0;
    CREATE INDEX sessions_by_patient ON sessions (patient, started_utc);
    CREATE INDEX sessions_by_station ON sessions (station, state);
    CREATE TABLE reps (
        session TEXT NOT NULL REFERENCES sessions (id) ON DELETE CASCADE,
        rep BIGINT NOT NULL,
        start_s DOUBLE PRECISION, end_s DOUBLE PRECISION, duration_s DOUBLE PRECISION,
        peak_knee_flexion_deg DOUBLE PRECISION, peak_hip_flexion_deg DOUBLE PRECISION,
        peak_hip_adduction_deg DOUBLE PRECISION, peak_ankle_flexion_deg DOUBLE PRECISION,
        peak_fppa_deg DOUBLE PRECISION, knee_flexion_rom_deg DOUBLE PRECISION,
        returned_to_standing BIGINT,
        PRIMARY KEY (session, rep)
    );",
    // 2: the recipe and calibration behind the metrics, and their quality
    "ALTER TABLE sessions ADD COLUMN recipe TEXT;
    ALTER TABLE sessions ADD COLUMN calibration TEXT;
    ALTER TABLE sessions ADD COLUMN valid_share DOUBLE PRECISION;
    ALTER TABLE sessions ADD COLUMN baseline_drift_deg DOUBLE PRECISION;
    ALTER TABLE sessions ADD COLUMN quality TEXT;",
    // 3: each repetition's time-normalised curves
    "CREATE TABLE rep_curves (
        session TEXT NOT NULL REFERENCES sessions (id) ON DELETE CASCADE,
        rep BIGINT NOT NULL,
        quantity TEXT NOT NULL,
        deg TEXT NOT NULL,
        PRIMARY KEY (session, rep, quantity)
    );",
    // 4: the files of each session: its recording, its report's files, its calibration
    // recording (bytea: deleted with the session's row, gone after VACUUM FULL)
    "CREATE TABLE files (
        session TEXT NOT NULL REFERENCES sessions (id) ON DELETE CASCADE,
        kind TEXT NOT NULL,             -- recording, report, calibration
        name TEXT NOT NULL,             -- plain file name
        bytes BYTEA NOT NULL,
        PRIMARY KEY (session, kind, name)
    );
    ALTER TABLE files ALTER COLUMN bytes SET STATISTICS 0;",
];

/// The tables a patient's rows live in (what a delete vacuums).
pub const PG_TABLES: &str = "sessions, reps, rep_curves, files";

/// The schema version a PostgreSQL archive has (0 for an empty database).
pub fn schema_version(c: &mut postgres::Client) -> Result<i64> {
    let exists: bool = c
        .query_one("SELECT to_regclass('imupose_schema') IS NOT NULL", &[])?
        .get(0);
    if !exists {
        return Ok(0);
    }
    Ok(
        c.query_one("SELECT COALESCE(MAX(version), 0) FROM imupose_schema", &[])?
            .get(0),
    )
}

/// Migrates the server's schema to [`PG_MIGRATIONS`]'s last version, each step in a
/// transaction under an advisory lock (two stations opening a new database at once).
pub fn migrate(c: &mut postgres::Client) -> Result<()> {
    // the lock's key: any constant of this program ("imupose" in ASCII, as a number)
    const LOCK: i64 = 0x0069_6d75_706f_7365;
    let target = PG_MIGRATIONS.len() as i64;
    if schema_version(c)? == target {
        return Ok(());
    }
    let mut tx = c.transaction()?;
    tx.execute("SELECT pg_advisory_xact_lock($1)", &[&LOCK])?;
    tx.batch_execute("CREATE TABLE IF NOT EXISTS imupose_schema (version BIGINT NOT NULL)")?;
    let v: i64 = tx
        .query_one("SELECT COALESCE(MAX(version), 0) FROM imupose_schema", &[])?
        .get(0);
    if v > target {
        bail!(
            "the archive server has schema version {v}, newer than this imupose's {target}: use a newer imupose on this station"
        );
    }
    for (i, sql) in PG_MIGRATIONS.iter().enumerate().skip(v as usize) {
        tx.batch_execute(sql)
            .with_context(|| format!("migrating the archive server to schema {}", i + 1))?;
    }
    tx.execute("DELETE FROM imupose_schema", &[])?;
    tx.execute(
        "INSERT INTO imupose_schema (version) VALUES ($1)",
        &[&target],
    )?;
    tx.commit()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settings(url: &str) -> PgSettings {
        PgSettings {
            url: url.into(),
            station: "st-1".into(),
            password_file: None,
            ca_file: None,
        }
    }

    #[test]
    fn passwords_are_never_shown() {
        assert_eq!(
            redacted("postgres://imu:s3cret@db.clinic:5432/imupose"),
            "postgres://imu:***@db.clinic:5432/imupose"
        );
        assert_eq!(
            redacted("postgres://imu@db/imupose?password=s3cret"),
            "postgres://imu@db/imupose"
        );
        assert_eq!(redacted("mysql:x"), "(not a postgres:// URL)");
        assert_eq!(
            redacted("postgres://imu:p@ss@db/imupose"),
            "postgres://imu:***@db/imupose"
        );
        assert_eq!(
            redacted("postgres://db/imupose?user=imu&password=s3cret"),
            "postgres://db/imupose"
        );
        let s = settings("postgres://imu:s3cret@db.clinic/imupose");
        assert!(!format!("{s:?}").contains("s3cret"));
        let e = config(&settings("postgres://imu:s3cret@db.clinic/")).unwrap_err();
        assert!(!format!("{e:#}").contains("s3cret"), "{e:#}");
    }

    #[test]
    fn tls_is_required_off_loopback_only() {
        let c = config(&settings("postgres://imu@db.clinic/imupose")).unwrap();
        assert!(!is_local(&c));
        assert_eq!(c.get_ssl_mode(), SslMode::Require);
        let e = config(&settings("postgres://imu@10.0.0.5/imupose?sslmode=disable")).unwrap_err();
        assert!(format!("{e:#}").contains("TLS is required"), "{e:#}");
        for local in [
            "postgres://imu@localhost/imupose",
            "postgres://imu@127.0.0.1:5433/imupose?sslmode=disable",
            "postgres://imu@[::1]/imupose",
            "postgres://imu@%2Ftmp%2Fpg/imupose",
        ] {
            let c = config(&settings(local)).unwrap();
            assert!(is_local(&c), "{local}");
            assert_ne!(c.get_ssl_mode(), SslMode::Require, "{local}");
        }
    }

    #[test]
    fn bad_settings_are_clear_errors() {
        for (url, want) in [
            ("mysql://x/y", "expected postgres://"),
            ("postgres://imu@host", "names no database"),
        ] {
            let e = config(&settings(url)).unwrap_err();
            assert!(format!("{e:#}").contains(want), "{url}: {e:#}");
        }
        let mut s = settings("postgres://imu@localhost/db");
        s.station = "a b".into();
        assert!(format!("{:#}", config(&s).unwrap_err()).contains("station"));
        s.station = "st".into();
        s.password_file = Some("/nonexistent/pw".into());
        assert!(format!("{:#}", config(&s).unwrap_err()).contains("password_file"));
        let mut s = settings("postgres://imu@db.clinic/db");
        s.ca_file = Some("/nonexistent/ca.pem".into());
        assert!(format!("{:#}", connect(&s).err().unwrap()).contains("ca_file"));
    }

    #[test]
    fn the_password_file_key_fills_a_missing_password() {
        let dir = std::env::temp_dir().join(format!("imupose-pgpw-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("pw");
        std::fs::write(&f, "hunter2\n").unwrap();
        let mut s = settings("postgres://imu@localhost/db");
        s.password_file = Some(f.clone());
        assert_eq!(config(&s).unwrap().get_password(), Some(&b"hunter2"[..]));
        // the URL's own password wins
        s.url = "postgres://imu:other@localhost/db".into();
        assert_eq!(config(&s).unwrap().get_password(), Some(&b"other"[..]));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn password_file_lines_match_like_libpq() {
        let text = "# comment\nother:5432:*:*:no\ndb\\:x:*:imupose:imu:pa\\:ss\n*:*:*:*:fallback\n";
        assert_eq!(
            pgpass_lookup(text, "db:x", 5432, "imupose", "imu").as_deref(),
            Some("pa:ss")
        );
        assert_eq!(
            pgpass_lookup(text, "elsewhere", 1, "d", "u").as_deref(),
            Some("fallback")
        );
        assert_eq!(pgpass_lookup("a:b:c", "a", 1, "c", "u"), None);
    }

    #[test]
    fn station_names() {
        assert!(check_station("clinic-2.room_a").is_ok());
        for bad in ["", ".x", "a/b", &"x".repeat(33)] {
            assert!(check_station(bad).is_err(), "{bad}");
        }
        assert_eq!(station_from_hostname("lab pc#1\n"), "lab-pc-1");
        assert_eq!(station_from_hostname(""), "station");
        assert!(check_station(&station_from_hostname(&"é".repeat(40))).is_ok());
    }
}
