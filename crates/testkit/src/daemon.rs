//! The daemon launcher: config files for a replay, a spawned `imupose run` whose stream
//! address is read from its log, and (re-exported) the stream's line client.

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

pub use crate::stream::Client;

/// The bundled demo recording and session (absolute paths).
pub fn demo_files() -> (PathBuf, PathBuf) {
    let root = crate::repo_root();
    (
        root.join("config/demo/recording.csv"),
        root.join("config/demo/session.toml"),
    )
}

/// Writes `imupose.toml` in `dir`: a replay of the demo recording served on an
/// ephemeral loopback port, plus `extra` TOML appended (extra tables/keys).
pub fn write_replay_config(dir: &Path, realtime: bool, looping: bool, extra: &str) -> PathBuf {
    let (rec, session) = demo_files();
    write_replay_config_of(dir, &rec, &session, realtime, looping, extra)
}

/// As [`write_replay_config`], replaying `rec` with `session` instead of the demo.
pub fn write_replay_config_of(
    dir: &Path,
    rec: &Path,
    session: &Path,
    realtime: bool,
    looping: bool,
    extra: &str,
) -> PathBuf {
    let text = format!(
        "session = {session:?}\n{extra}\n[replay]\nrecording = {rec:?}\nrealtime = {realtime}\nloop = {looping}\n",
        session = session.display().to_string(),
        rec = rec.display().to_string(),
    );
    let p = dir.join("imupose.toml");
    std::fs::write(&p, text).expect("write config");
    p
}

/// A running `imupose run` child process, killed on drop.
pub struct DaemonProc {
    /// The child.
    pub child: Child,
    /// Where its stream listens.
    pub addr: SocketAddr,
    /// Its stderr lines (after the address line), as they come.
    pub log: mpsc::Receiver<String>,
}

impl DaemonProc {
    /// Spawns `imupose run --config CONFIG` with extra environment, and waits (≤ 30 s)
    /// for the `live stream on ADDR` log line.
    pub fn spawn(config: &Path, env: &[(&str, &str)]) -> DaemonProc {
        let mut cmd = Command::new(crate::imupose_bin());
        cmd.args(["run", "--config"])
            .arg(config)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            // The address comes from the info-level log line; a developer's RUST_LOG must
            // not hide it (tests may still pass their own RUST_LOG in `env`).
            .env("RUST_LOG", "info");
        for (k, v) in env {
            cmd.env(k, v);
        }
        let mut child = cmd.spawn().expect("spawn imupose run");
        let stderr = child.stderr.take().expect("stderr");
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        let deadline = Instant::now() + Duration::from_secs(30);
        let mut seen = Vec::new();
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match rx.recv_timeout(left) {
                Ok(line) => {
                    if let Some(rest) = line.strip_prefix("imupose: live stream on ") {
                        let addr = rest
                            .split_whitespace()
                            .next()
                            .unwrap()
                            .parse()
                            .expect("address");
                        return DaemonProc {
                            child,
                            addr,
                            log: rx,
                        };
                    }
                    seen.push(line);
                }
                Err(_) => {
                    let _ = child.kill();
                    panic!(
                        "daemon did not start; its log: {seen:#?}; exit: {:?}",
                        child.try_wait()
                    );
                }
            }
        }
    }

    /// Sends `signal` (e.g. "TERM", "INT") with kill(1).
    pub fn signal(&self, signal: &str) {
        crate::proc::signal_child(&self.child, signal);
    }

    /// Waits up to `limit` for the exit; returns the status code and the time taken.
    pub fn wait_exit(&mut self, limit: Duration) -> (Option<i32>, Duration) {
        crate::proc::wait_child_exit(&mut self.child, limit)
    }

    /// All log lines received so far.
    pub fn drain_log(&self) -> Vec<String> {
        self.log.try_iter().collect()
    }
}

impl Drop for DaemonProc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
