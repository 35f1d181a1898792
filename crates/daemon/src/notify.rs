//! sd_notify(3) through the `sd-notify` crate (`$NOTIFY_SOCKET`: a path, or `@name` for
//! the abstract namespace). Without `$NOTIFY_SOCKET` every call is a no-op, so the daemon
//! runs the same outside systemd.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering::Relaxed};
use std::time::{Duration, Instant};

use sd_notify::NotifyState;

/// The service manager's notification socket, as the environment names it.
pub struct Notifier {
    enabled: bool,
    watchdog: Option<Duration>,
}

impl Notifier {
    /// Reads `$NOTIFY_SOCKET`, `$WATCHDOG_USEC` and `$WATCHDOG_PID` (the watchdog
    /// applies only when `WATCHDOG_PID` is absent or is this process).
    pub fn from_env() -> Notifier {
        Notifier {
            enabled: std::env::var_os("NOTIFY_SOCKET").is_some(),
            watchdog: sd_notify::watchdog_enabled().filter(|d| !d.is_zero()),
        }
    }

    /// True when a notification socket is configured.
    pub fn enabled(&self) -> bool {
        self.enabled
    }

    /// The watchdog timeout systemd asked for (`WatchdogSec=`), when enabled.
    pub fn watchdog(&self) -> Option<Duration> {
        self.watchdog
    }

    /// Sends one datagram of `KEY=VALUE` lines; errors are ignored (best effort, never
    /// blocks: datagram send on a local socket).
    fn send(&self, states: &[NotifyState]) {
        if self.enabled {
            let _ = sd_notify::notify(states);
        }
    }

    /// `READY=1` plus a status line.
    pub fn ready(&self, status: &str) {
        self.send(&[
            NotifyState::Ready,
            NotifyState::Status(status),
            NotifyState::MainPid(std::process::id()),
        ]);
    }

    /// `STATUS=...`.
    pub fn status(&self, status: &str) {
        self.send(&[NotifyState::Status(status)]);
    }

    /// `WATCHDOG=1`.
    pub fn watchdog_ping(&self) {
        self.send(&[NotifyState::Watchdog]);
    }

    /// `STOPPING=1`.
    pub fn stopping(&self) {
        self.send(&[NotifyState::Stopping, NotifyState::Status("stopping")]);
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
}
