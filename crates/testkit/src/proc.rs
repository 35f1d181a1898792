//! Process and filesystem fixtures for fault tests: polling with a deadline, a process's
//! RSS and CPU time from /proc, a small tmpfs (root only), and `imupose replay --serve`
//! spawned on an ephemeral port.

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use crate::stream::Client;

/// Polls `f` every 10 ms until it returns true; panics naming `what` after `timeout`.
pub fn wait_until(what: &str, timeout: Duration, mut f: impl FnMut() -> bool) {
    let t = Instant::now();
    while !f() {
        assert!(
            t.elapsed() < timeout,
            "timed out after {timeout:?} waiting for {what}"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// The next message of `c` for which `pred` holds, reading for at most `timeout`; None on
/// timeout or end of stream. Messages skipped are passed to `seen`.
pub fn next_matching(
    c: &mut Client,
    timeout: Duration,
    mut seen: impl FnMut(&serde_json::Value),
    mut pred: impl FnMut(&serde_json::Value) -> bool,
) -> Option<serde_json::Value> {
    let t = Instant::now();
    while t.elapsed() < timeout {
        let m = c.try_msg()?;
        if pred(&m) {
            return Some(m);
        }
        seen(&m);
    }
    None
}

/// Every line still to come from `rx` once its process has exited: waits (≤ 10 s) for the
/// reader thread to reach end of file, so that no line is lost to a race with the exit.
pub fn rest_of(rx: &mpsc::Receiver<String>) -> Vec<String> {
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut v = Vec::new();
    loop {
        match rx.recv_timeout(deadline.saturating_duration_since(Instant::now())) {
            Ok(l) => v.push(l),
            Err(_) => return v, // disconnected (EOF) or, at worst, the deadline
        }
    }
}

/// Resident set size (KiB) and CPU time (user + system, seconds) of process `pid`.
pub fn rss_cpu(pid: u32) -> Option<(u64, f64)> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let rss_kb = status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))?
        .split_whitespace()
        .next()?
        .parse()
        .ok()?;
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // Fields after the parenthesised command name; utime and stime are fields 14 and 15.
    let rest = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    Some((rss_kb, ticks / clock_ticks_per_s()))
}

fn clock_ticks_per_s() -> f64 {
    static T: std::sync::OnceLock<f64> = std::sync::OnceLock::new();
    *T.get_or_init(|| {
        Command::new("getconf")
            .arg("CLK_TCK")
            .output()
            .ok()
            .and_then(|o| String::from_utf8_lossy(&o.stdout).trim().parse().ok())
            .unwrap_or(100.0)
    })
}

/// A tmpfs mounted on a directory (needs CAP_SYS_ADMIN; unmounted on drop).
pub struct Tmpfs {
    dir: PathBuf,
}

impl Tmpfs {
    /// Mounts a tmpfs of `size` (e.g. "64k") on `dir` (created if needed). None when
    /// mounting is not permitted (not root, or no mount namespace rights).
    pub fn mount(dir: &Path, size: &str) -> Option<Tmpfs> {
        std::fs::create_dir_all(dir).ok()?;
        let ok = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(dir)
            .stderr(Stdio::null())
            .status()
            .is_ok_and(|s| s.success());
        ok.then(|| Tmpfs {
            dir: dir.to_path_buf(),
        })
    }

    /// Remounts read-only (`true`) or read-write.
    pub fn set_read_only(&self, ro: bool) {
        let st = Command::new("mount")
            .args(["-o", if ro { "remount,ro" } else { "remount,rw" }])
            .arg(&self.dir)
            .status()
            .expect("mount -o remount");
        assert!(st.success(), "remount {}", self.dir.display());
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount")
            .arg("-l")
            .arg(&self.dir)
            .stderr(Stdio::null())
            .status();
    }
}

/// A running `imupose replay ... --serve 127.0.0.1:0`, killed on drop.
pub struct ServeProc {
    /// The child.
    pub child: Child,
    /// Where it serves.
    pub addr: SocketAddr,
    /// Its stderr lines after the address line.
    pub log: mpsc::Receiver<String>,
    /// Its stdout lines.
    pub out: mpsc::Receiver<String>,
}

fn lines_of(r: impl std::io::Read + Send + 'static) -> mpsc::Receiver<String> {
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(r).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    rx
}

impl ServeProc {
    /// Spawns `imupose replay ARGS... --serve 127.0.0.1:0` and waits (≤ 60 s) for its
    /// `serving the live stream on ADDR` line.
    pub fn spawn(args: &[&std::ffi::OsStr]) -> ServeProc {
        let mut child = Command::new(crate::imupose_bin())
            .arg("replay")
            .args(args)
            .args(["--serve", "127.0.0.1:0"])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn imupose replay");
        let log = lines_of(child.stderr.take().expect("stderr"));
        let out = lines_of(child.stdout.take().expect("stdout"));
        let deadline = Instant::now() + Duration::from_secs(60);
        let mut seen = Vec::new();
        loop {
            match log.recv_timeout(deadline.saturating_duration_since(Instant::now())) {
                Ok(line) => {
                    if let Some(rest) = line.strip_prefix("imupose: serving the live stream on ") {
                        let addr = rest.trim().parse().expect("address");
                        return ServeProc {
                            child,
                            addr,
                            log,
                            out,
                        };
                    }
                    seen.push(line);
                }
                Err(_) => {
                    let _ = child.kill();
                    let status = child.wait();
                    panic!("replay --serve did not start ({status:?}): {seen:#?}");
                }
            }
        }
    }

    /// Sends `signal` ("INT", "TERM", ...) with kill(1).
    pub fn signal(&self, signal: &str) {
        signal_child(&self.child, signal);
    }

    /// Waits up to `limit` for the exit: the status code and the time taken.
    pub fn wait_exit(&mut self, limit: Duration) -> (Option<i32>, Duration) {
        wait_child_exit(&mut self.child, limit)
    }
}

impl Drop for ServeProc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Sends `signal` ("INT", "TERM", ...) to `child` with kill(1).
pub fn signal_child(child: &std::process::Child, signal: &str) {
    let st = Command::new("kill")
        .arg(format!("-{signal}"))
        .arg(child.id().to_string())
        .status()
        .expect("kill");
    assert!(st.success());
}

/// Waits up to `limit` for `child` to exit (killing it after that): the status code and
/// the time taken.
pub fn wait_child_exit(
    child: &mut std::process::Child,
    limit: Duration,
) -> (Option<i32>, Duration) {
    let t = Instant::now();
    while t.elapsed() < limit {
        if let Some(st) = child.try_wait().expect("try_wait") {
            return (st.code(), t.elapsed());
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let _ = child.kill();
    (None, t.elapsed())
}
