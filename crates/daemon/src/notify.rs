//! sd_notify(3) over the Unix datagram socket named by `$NOTIFY_SOCKET`, hand-written
//! (a path, or `@name` for the abstract namespace). Without `$NOTIFY_SOCKET` every call
//! is a no-op, so the daemon runs the same outside systemd.

use std::os::unix::net::UnixDatagram;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering::Relaxed};
use std::time::{Duration, Instant};

/// A connection to the service manager's notification socket.
pub struct Notifier {
    sock: Option<(UnixDatagram, std::os::unix::net::SocketAddr)>,
    watchdog: Option<Duration>,
}

impl Notifier {
    /// Reads `$NOTIFY_SOCKET`, `$WATCHDOG_USEC` and `$WATCHDOG_PID` (the watchdog
    /// applies only when `WATCHDOG_PID` is absent or is this process).
    pub fn from_env() -> Notifier {
        let sock = std::env::var_os("NOTIFY_SOCKET").and_then(|p| {
            let p = p.to_string_lossy().to_string();
            let addr = if let Some(name) = p.strip_prefix('@') {
                use std::os::linux::net::SocketAddrExt as _;
                std::os::unix::net::SocketAddr::from_abstract_name(name.as_bytes()).ok()?
            } else {
                std::os::unix::net::SocketAddr::from_pathname(&p).ok()?
            };
            let s = UnixDatagram::unbound().ok()?;
            Some((s, addr))
        });
        let pid_ok = std::env::var("WATCHDOG_PID")
            .ok()
            .and_then(|p| p.trim().parse::<u32>().ok())
            .is_none_or(|p| p == std::process::id());
        let watchdog = std::env::var("WATCHDOG_USEC")
            .ok()
            .and_then(|v| v.trim().parse::<u64>().ok())
            .filter(|us| *us > 0 && pid_ok)
            .map(Duration::from_micros);
        Notifier { sock, watchdog }
    }

    /// True when a notification socket is configured.
    pub fn enabled(&self) -> bool {
        self.sock.is_some()
    }

    /// The watchdog timeout systemd asked for (`WatchdogSec=`), when enabled.
    pub fn watchdog(&self) -> Option<Duration> {
        self.watchdog
    }

    /// Sends one datagram of `KEY=VALUE` lines; errors are ignored (best effort, never
    /// blocks: datagram send on a local socket).
    pub fn send(&self, state: &str) {
        if let Some((s, addr)) = &self.sock {
            let _ = s.send_to_addr(state.as_bytes(), addr);
        }
    }

    /// `READY=1` plus a status line.
    pub fn ready(&self, status: &str) {
        self.send(&format!(
            "READY=1\nSTATUS={status}\nMAINPID={}",
            std::process::id()
        ));
    }

    /// `STATUS=...`.
    pub fn status(&self, status: &str) {
        self.send(&format!("STATUS={status}"));
    }

    /// `WATCHDOG=1`.
    pub fn watchdog_ping(&self) {
        self.send("WATCHDOG=1");
    }

    /// `STOPPING=1`.
    pub fn stopping(&self) {
        self.send("STOPPING=1\nSTATUS=stopping");
    }
}

/// Liveness of the daemon's own loops, for the watchdog: the estimator thread beats once
/// per batch and says when it is waiting inside its source (which may legitimately wait
/// for ever when every sensor is unplugged: that is reported in `STATUS=`, not by being
/// restarted). All stores are relaxed atomics: no lock, no allocation.
pub struct Liveness {
    epoch: Instant,
    beat_ns: AtomicU64,
    in_source: AtomicBool,
    exited: AtomicBool,
}

impl Default for Liveness {
    fn default() -> Self {
        Liveness {
            epoch: Instant::now(),
            beat_ns: AtomicU64::new(0),
            in_source: AtomicBool::new(false),
            exited: AtomicBool::new(false),
        }
    }
}

impl Liveness {
    fn now_ns(&self) -> u64 {
        self.epoch.elapsed().as_nanos().min(u128::from(u64::MAX)) as u64
    }
    /// The loop made progress (called by the estimator thread after each batch).
    pub fn beat(&self) {
        self.beat_ns.store(self.now_ns(), Relaxed);
    }
    /// The loop enters (`true`) or leaves (`false`) its source's wait for samples.
    pub fn in_source(&self, waiting: bool) {
        if !waiting {
            self.beat();
        }
        self.in_source.store(waiting, Relaxed);
    }
    /// The loop ended (normally or by a panic: call from a drop guard).
    pub fn exited(&self) {
        self.exited.store(true, Relaxed);
    }
    /// True while the loop runs and either waits in its source or beat less than `limit`
    /// ago (a loop stuck outside its source, e.g. in the estimator, is not alive).
    pub fn alive(&self, limit: Duration) -> bool {
        if self.exited.load(Relaxed) {
            return false;
        }
        if self.in_source.load(Relaxed) {
            return true;
        }
        let age_ns = self.now_ns().saturating_sub(self.beat_ns.load(Relaxed));
        Duration::from_nanos(age_ns) < limit
    }
}

/// Sets [`Liveness::exited`] when dropped (so also when the owning thread panics).
pub struct ExitGuard(pub std::sync::Arc<Liveness>);

impl Drop for ExitGuard {
    fn drop(&mut self) {
        self.0.exited();
    }
}

/// Whether to ping the watchdog now: while the estimator loop is alive (see
/// [`Liveness::alive`], within half the watchdog timeout) and the stream's network task
/// runs (`stream_alive`), whatever the sensors do. A daemon with every sensor unplugged
/// keeps pinging and says so in `STATUS=`; a wedged or dead loop stops the pings, so that
/// systemd restarts it.
pub fn should_ping(estimator: &Liveness, stream_alive: bool, watchdog: Duration) -> bool {
    stream_alive && estimator.alive(watchdog / 2)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pings_follow_the_loops_not_the_sensors() {
        let w = Duration::from_millis(400);
        let l = Liveness::default();
        // Before the first beat (epoch just now) the loop counts as alive.
        assert!(should_ping(&l, true, w));
        // Waiting in the source (all sensors unplugged): alive however long it waits.
        l.in_source(true);
        let t = Instant::now();
        while t.elapsed() < w {
            std::thread::sleep(Duration::from_millis(20));
        }
        assert!(should_ping(&l, true, w), "waiting for sensors is alive");
        // Out of the source and not beating (wedged in the estimator): no ping.
        l.in_source(false);
        assert!(should_ping(&l, true, w));
        let t = Instant::now();
        while t.elapsed() <= w / 2 {
            std::thread::sleep(Duration::from_millis(20));
        }
        assert!(!should_ping(&l, true, w), "a wedged loop stops the pings");
        l.beat();
        assert!(should_ping(&l, true, w));
        // A dead network task, or a loop that exited (panicked), stops them too.
        assert!(!should_ping(&l, false, w));
        let l = std::sync::Arc::new(Liveness::default());
        drop(ExitGuard(l.clone()));
        assert!(!should_ping(&l, true, w));
    }

    #[test]
    fn datagrams_reach_a_socket() {
        let dir = imupose_testkit::temp_dir("notify");
        let path = dir.join("n.sock");
        let _ = std::fs::remove_file(&path);
        let rx = UnixDatagram::bind(&path).unwrap();
        let n = Notifier {
            sock: Some((
                UnixDatagram::unbound().unwrap(),
                std::os::unix::net::SocketAddr::from_pathname(&path).unwrap(),
            )),
            watchdog: None,
        };
        n.ready("1/3 sensors streaming");
        let mut buf = [0u8; 256];
        let k = rx.recv(&mut buf).unwrap();
        let msg = std::str::from_utf8(&buf[..k]).unwrap();
        assert!(
            msg.starts_with("READY=1\nSTATUS=1/3 sensors streaming"),
            "{msg}"
        );
    }
}
