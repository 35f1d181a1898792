//! A real PostgreSQL server for a test, in a temporary directory: Debian's `postgresql`
//! package (`/usr/lib/postgresql/<version>/bin`), `initdb` and `pg_ctl` run as the
//! package's `postgres` user when the test runs as root (they refuse root), listening on
//! a unix socket in the directory only (no TCP port), stopped when the [`PgServer`] is
//! dropped.
//!
//! [`PgServer::start`] returns `None`, after printing how to install the package, when
//! it is not installed, except under `CI=true`, where a test that cannot run fails.
//!
//! It also listens on 127.0.0.1 at a free port ([`PgServer::tcp_url`]), TLS only there
//! (`hostssl` in `pg_hba.conf`, a plain TCP connection is refused), with a certificate for
//! `localhost` and `127.0.0.1` signed by a test CA ([`PgServer::ca_file`]) that `openssl`
//! (a dependency of the package, through `ssl-cert`) makes at start.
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
    /// Its TCP port on 127.0.0.1 (and its socket's name, `.s.PGSQL.<port>`).
    port: u16,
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
        // a free port: bound, read, released (the server binds it a moment later)
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .expect("a free port")
            .port();
        let s = PgServer {
            dir,
            bin,
            as_postgres,
            port,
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
        s.make_certificates();
        // the socket without a password; TCP with TLS only
        std::fs::write(
            s.data_dir().join("pg_hba.conf"),
            "local all all trust\nhostssl all all 127.0.0.1/32 trust\n",
        )
        .unwrap();
        let tls = s.dir.join("tls");
        let conf = format!(
            "\nlisten_addresses = '127.0.0.1'\nport = {port}\nunix_socket_directories = '{}'\nssl = on\nssl_cert_file = '{}'\nssl_key_file = '{}'\nfsync = off\nsynchronous_commit = off\nfull_page_writes = off\nwal_recycle = off\nwal_level = minimal\nmax_wal_senders = 0\nmax_connections = 50\n",
            s.socket_dir().display(),
            tls.join("server.pem").display(),
            tls.join("server.key").display(),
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

    /// A test CA and the server's certificate (EC P-256) for `localhost` and `127.0.0.1`,
    /// in `tls/`, the key readable by the server only.
    fn make_certificates(&self) {
        let tls = self.dir.join("tls");
        std::fs::create_dir_all(&tls).unwrap();
        let openssl = |args: &[&str]| {
            let out = Command::new("openssl")
                .current_dir(&tls)
                .args(args)
                .output()
                .expect("openssl (installed with postgresql, through ssl-cert)");
            ok(out, &format!("openssl {}", args.join(" ")));
        };
        let ec = [
            "-newkey",
            "ec",
            "-pkeyopt",
            "ec_paramgen_curve:prime256v1",
            "-nodes",
        ];
        let mut ca = vec!["req", "-x509"];
        ca.extend(ec);
        ca.extend([
            "-keyout",
            "ca.key",
            "-out",
            "ca.pem",
            "-days",
            "2",
            "-subj",
            "/CN=imupose test CA",
            "-addext",
            "basicConstraints=critical,CA:TRUE",
            "-addext",
            "keyUsage=critical,keyCertSign,cRLSign",
        ]);
        openssl(&ca);
        let mut req = vec!["req"];
        req.extend(ec);
        req.extend([
            "-keyout",
            "server.key",
            "-out",
            "server.csr",
            "-subj",
            "/CN=localhost",
        ]);
        openssl(&req);
        std::fs::write(
            tls.join("server.ext"),
            "subjectAltName=DNS:localhost,IP:127.0.0.1\nbasicConstraints=CA:FALSE\nkeyUsage=critical,digitalSignature\nextendedKeyUsage=serverAuth\n",
        )
        .unwrap();
        openssl(&[
            "x509",
            "-req",
            "-in",
            "server.csr",
            "-CA",
            "ca.pem",
            "-CAkey",
            "ca.key",
            "-CAcreateserial",
            "-out",
            "server.pem",
            "-days",
            "2",
            "-extfile",
            "server.ext",
        ]);
        use std::os::unix::fs::PermissionsExt as _;
        std::fs::set_permissions(
            tls.join("server.key"),
            std::fs::Permissions::from_mode(0o600),
        )
        .unwrap();
        if self.as_postgres {
            let out = Command::new("chown")
                .args(["-R", "postgres:postgres"])
                .arg(&tls)
                .output()
                .expect("chown");
            ok(out, "chown the certificates to postgres");
        }
    }

    /// The test CA's certificate (PEM), which signs the server's.
    pub fn ca_file(&self) -> PathBuf {
        self.dir.join("tls/ca.pem")
    }

    /// The URL of database `db` over TCP to `localhost` at the server's port, TLS
    /// required (`sslmode=require`).
    pub fn tcp_url(&self, db: &str) -> String {
        format!(
            "postgres://postgres@localhost:{}/{db}?sslmode=require",
            self.port
        )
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
        format!("postgres://postgres@{host}:{}/{db}", self.port)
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
            .args(["-p", &self.port.to_string()])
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
