//! A real PostgreSQL server for a test, in a temporary directory: Debian's `postgresql`
//! package (`/usr/lib/postgresql/<version>/bin`), `initdb` and `pg_ctl` run as the
//! package's `postgres` user when the test runs as root (they refuse root), listening on
//! a unix socket in the directory only (no TCP port), stopped when the [`PgServer`] is
//! dropped.
//!
//! [`PgServer::start`] returns `None`, after printing how to install the package, when
//! it is not installed, except under `CI=true`, where a test that cannot run fails.
//!
//! The server is made for tests of erasure: `wal_recycle = off` (old WAL segments are
//! removed, not renamed and kept), `fsync = off` (speed; its data is thrown away).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// A running test server; stopped (and its directory removed) on drop.
pub struct PgServer {
    dir: crate::TestDir,
    bin: PathBuf,
    /// Run the server's tools as `postgres` (the test runs as root).
    as_postgres: bool,
}

/// The newest `/usr/lib/postgresql/<version>/bin` holding `initdb`.
fn bin_dir() -> Option<PathBuf> {
    let mut found: Vec<(u32, PathBuf)> = std::fs::read_dir("/usr/lib/postgresql")
        .ok()?
        .flatten()
        .filter_map(|e| {
            let v: u32 = e.file_name().to_str()?.parse().ok()?;
            let bin = e.path().join("bin");
            bin.join("initdb").is_file().then_some((v, bin))
        })
        .collect();
    found.sort();
    found.pop().map(|(_, b)| b)
}

fn is_root() -> bool {
    // the real uid in /proc/self/status: "Uid:\t0\t0\t0\t0"
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("Uid:"))
                .and_then(|l| l.split_whitespace().nth(1).map(|u| u == "0"))
        })
        .unwrap_or(false)
}

fn ok(out: Output, what: &str) -> String {
    assert!(
        out.status.success(),
        "{what}: {}\nstdout: {}\nstderr: {}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

impl PgServer {
    /// Starts a server, or returns `None` (with how to install it on stderr) when
    /// PostgreSQL is not installed; under `CI=true` that is a failure instead.
    pub fn start() -> Option<PgServer> {
        let Some(bin) = bin_dir() else {
            let how = "PostgreSQL is not installed (no /usr/lib/postgresql/*/bin/initdb): `apt-get install postgresql` (Debian; .ci/run installs it)";
            if std::env::var("CI").as_deref() == Ok("true") {
                panic!("{how}");
            }
            eprintln!("skipped: {how}");
            return None;
        };
        let as_postgres = is_root();
        let dir = crate::temp_dir("pg");
        std::fs::create_dir_all(dir.join("sock")).unwrap();
        let s = PgServer {
            dir,
            bin,
            as_postgres,
        };
        if as_postgres {
            // the package's user owns the cluster
            let out = Command::new("chown")
                .args(["-R", "postgres:postgres"])
                .arg(s.dir.path())
                .output()
                .expect("chown");
            ok(out, "chown the server's directory to postgres");
        }
        let out = s
            .tool("initdb")
            .arg("-D")
            .arg(s.data_dir())
            .args([
                "-U",
                "postgres",
                "--auth=trust",
                "-E",
                "UTF8",
                "--no-sync",
                "--no-instructions",
            ])
            .output()
            .expect("initdb");
        ok(out, "initdb");
        let conf = format!(
            "\nlisten_addresses = ''\nunix_socket_directories = '{}'\nfsync = off\nsynchronous_commit = off\nfull_page_writes = off\nwal_recycle = off\nwal_level = minimal\nmax_wal_senders = 0\nmax_connections = 50\n",
            s.socket_dir().display()
        );
        let pc = s.data_dir().join("postgresql.conf");
        let mut text = std::fs::read_to_string(&pc).unwrap();
        text.push_str(&conf);
        std::fs::write(&pc, text).unwrap();
        let out = s
            .tool("pg_ctl")
            .arg("-D")
            .arg(s.data_dir())
            .arg("-l")
            .arg(s.dir.join("server.log"))
            .args(["-w", "-t", "30", "start"])
            .output()
            .expect("pg_ctl start");
        if !out.status.success() {
            let log = std::fs::read_to_string(s.dir.join("server.log")).unwrap_or_default();
            panic!(
                "pg_ctl start: {}\n{}\nlog:\n{log}",
                String::from_utf8_lossy(&out.stdout),
                String::from_utf8_lossy(&out.stderr)
            );
        }
        Some(s)
    }

    /// One of the server's programs, run as `postgres` when the test is root.
    fn tool(&self, name: &str) -> Command {
        let path = self.bin.join(name);
        if self.as_postgres {
            let mut c = Command::new("runuser");
            c.args(["-u", "postgres", "--"]).arg(path);
            c
        } else {
            Command::new(path)
        }
    }

    /// The cluster's data directory (every file the server writes, its log aside).
    pub fn data_dir(&self) -> PathBuf {
        self.dir.join("data")
    }

    /// The directory of the server's unix socket.
    pub fn socket_dir(&self) -> PathBuf {
        self.dir.join("sock")
    }

    /// The URL of database `db` as the superuser `postgres` over the socket
    /// (`postgres://postgres@%2Ftmp%2F…%2Fsock/db`).
    pub fn url(&self, db: &str) -> String {
        let host: String = self
            .socket_dir()
            .display()
            .to_string()
            .bytes()
            .map(|b| match b {
                b'a'..=b'z' | b'A'..=b'Z' | b'0'..=b'9' | b'-' | b'.' | b'_' => {
                    (b as char).to_string()
                }
                b => format!("%{b:02X}"),
            })
            .collect();
        format!("postgres://postgres@{host}/{db}")
    }

    /// Creates database `db`; returns its URL.
    pub fn create_db(&self, db: &str) -> String {
        self.psql("postgres", &format!("CREATE DATABASE \"{db}\""));
        self.url(db)
    }

    /// Runs `sql` in database `db` with `psql` (stops at the first error); returns its
    /// unaligned, tuples-only output.
    pub fn psql(&self, db: &str, sql: &str) -> String {
        let out = Command::new(self.bin.join("psql"))
            .arg("-h")
            .arg(self.socket_dir())
            .args(["-U", "postgres", "-d", db, "-X", "-q", "-A", "-t"])
            .args(["-v", "ON_ERROR_STOP=1", "-c", sql])
            .output()
            .expect("psql");
        ok(out, &format!("psql {sql}"))
    }

    /// The files under the data directory whose bytes hold `needle`.
    pub fn files_holding(&self, needle: &[u8]) -> Vec<PathBuf> {
        let mut out = Vec::new();
        let mut stack = vec![self.data_dir()];
        while let Some(d) = stack.pop() {
            let Ok(entries) = std::fs::read_dir(&d) else {
                continue;
            };
            for e in entries.flatten() {
                let p = e.path();
                if p.is_dir() {
                    stack.push(p);
                } else if std::fs::read(&p)
                    .is_ok_and(|b| b.windows(needle.len()).any(|w| w == needle))
                {
                    out.push(p);
                }
            }
        }
        out.sort();
        out
    }

    /// The server's log (outside the data directory).
    pub fn log(&self) -> String {
        std::fs::read_to_string(self.dir.join("server.log")).unwrap_or_default()
    }

    /// The test directory the server lives in.
    pub fn dir(&self) -> &Path {
        self.dir.path()
    }
}

impl Drop for PgServer {
    fn drop(&mut self) {
        let _ = self
            .tool("pg_ctl")
            .arg("-D")
            .arg(self.data_dir())
            .args(["-m", "immediate", "-w", "stop"])
            .output();
    }
}
