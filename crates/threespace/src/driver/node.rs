//! Waiting for an unplugged device's node to reappear.
//!
//! When a port's path is gone (the USB device was unplugged: `/dev/ttyACM0` and its
//! `/dev/serial/by-id/...` link are removed), retrying the open on a growing back-off
//! reopens it up to one back-off step late (issue 26: a dongle unplugged for 2 s came back
//! after 3.1 s, the port having reappeared just after a retry). Instead the reader thread
//! waits for the path to exist again, woken by inotify on the path's directory (a link or
//! node created or moved in, attributes changed) and checking at least every
//! [`NODE_POLL`] (the directory itself may be gone: `/dev/serial/by-id` disappears with
//! the last USB serial device), then reopens at once. The back-off is kept for a port that
//! is there but fails (busy, no answer).

use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::path::Path;
use std::time::Duration;

/// Longest wait between two checks of the path while its directory cannot be watched, and
/// between checks of the stop flag (50 ms: a reappearing node is reopened within that
/// even without inotify).
pub const NODE_POLL: Duration = Duration::from_millis(50);

/// True when `path` (following links) does not exist: a removed node, or a link whose
/// target is gone.
pub fn node_absent(path: &Path) -> bool {
    matches!(std::fs::metadata(path), Err(e) if e.kind() == std::io::ErrorKind::NotFound)
}

/// An inotify watch on a directory (closed on drop).
struct DirWatch {
    fd: OwnedFd,
}

impl DirWatch {
    fn new(dir: &Path) -> Option<DirWatch> {
        use std::os::unix::ffi::OsStrExt;
        let c = std::ffi::CString::new(dir.as_os_str().as_bytes()).ok()?;
        // SAFETY: plain syscalls; the descriptor is owned right away.
        let fd = unsafe { libc::inotify_init1(libc::IN_NONBLOCK | libc::IN_CLOEXEC) };
        if fd < 0 {
            return None;
        }
        // SAFETY: `fd` is a fresh descriptor we own.
        let fd = unsafe { OwnedFd::from_raw_fd(fd) };
        let mask = libc::IN_CREATE
            | libc::IN_MOVED_TO
            | libc::IN_ATTRIB
            | libc::IN_DELETE_SELF
            | libc::IN_MOVE_SELF;
        // SAFETY: valid descriptor and NUL-terminated path.
        let wd = unsafe { libc::inotify_add_watch(fd.as_raw_fd(), c.as_ptr(), mask) };
        (wd >= 0).then_some(DirWatch { fd })
    }

    /// Waits up to `timeout` for an event, then drains the queue. False when the watched
    /// directory itself went away (watch again from scratch).
    fn wait(&self, timeout: Duration) -> bool {
        let mut p = libc::pollfd {
            fd: self.fd.as_raw_fd(),
            events: libc::POLLIN,
            revents: 0,
        };
        // SAFETY: one valid pollfd.
        let r = unsafe { libc::poll(&mut p, 1, timeout.as_millis() as libc::c_int) };
        if r <= 0 {
            return true;
        }
        let mut buf = [0u8; 4096];
        let mut alive = true;
        loop {
            // SAFETY: reading into a local buffer of the given size.
            let n = unsafe {
                libc::read(
                    self.fd.as_raw_fd(),
                    buf.as_mut_ptr().cast::<libc::c_void>(),
                    buf.len(),
                )
            };
            if n <= 0 {
                break;
            }
            let mut at = 0usize;
            let head = std::mem::size_of::<libc::inotify_event>();
            while at + head <= n as usize {
                // SAFETY: the kernel writes whole events; read_unaligned copes with the
                // buffer's alignment.
                let ev: libc::inotify_event =
                    unsafe { std::ptr::read_unaligned(buf.as_ptr().add(at).cast()) };
                if ev.mask & (libc::IN_DELETE_SELF | libc::IN_MOVE_SELF | libc::IN_IGNORED) != 0 {
                    alive = false;
                }
                at += head + ev.len as usize;
            }
        }
        alive
    }
}

/// Waits until `path` exists, or `stop()` says to give up (checked every [`NODE_POLL`] at
/// least). True when the path exists.
pub fn wait_for_node(path: &Path, stop: &dyn Fn() -> bool) -> bool {
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty());
    let mut watch = None;
    loop {
        if stop() {
            return false;
        }
        // Watch first, then check: a node created in between is seen by the check.
        if watch.is_none() {
            watch = dir.and_then(DirWatch::new);
        }
        if !node_absent(path) {
            return true;
        }
        match &watch {
            Some(w) => {
                if !w.wait(NODE_POLL) {
                    watch = None;
                }
            }
            None => std::thread::sleep(NODE_POLL),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Instant;

    #[test]
    fn a_reappearing_link_is_seen_within_milliseconds() {
        let dir = std::env::temp_dir().join(format!("imupose-node-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let link = dir.join("port");
        let target = dir.join("target");
        std::fs::write(&target, b"").unwrap();
        assert!(node_absent(&link));
        let mut delays = Vec::new();
        for _ in 0..10 {
            let (l, t) = (link.clone(), target.clone());
            let maker = std::thread::spawn(move || {
                std::thread::sleep(Duration::from_millis(30));
                std::os::unix::fs::symlink(&t, &l).unwrap();
                Instant::now()
            });
            assert!(wait_for_node(&link, &|| false));
            let seen = Instant::now();
            let made = maker.join().unwrap();
            delays.push(seen.saturating_duration_since(made));
            std::fs::remove_file(&link).unwrap();
        }
        delays.sort();
        eprintln!("link seen after (sorted): {delays:?}");
        assert!(delays[5] < Duration::from_millis(20), "{delays:?}");
        assert!(
            delays[9] <= NODE_POLL + Duration::from_millis(20),
            "{delays:?}"
        );
        // A dangling link is absent; a stop request ends the wait.
        std::os::unix::fs::symlink(dir.join("nothing"), &link).unwrap();
        assert!(node_absent(&link));
        assert!(!wait_for_node(&link, &|| true));
        // A directory that does not exist yet is polled.
        let deep = dir.join("by-id/port");
        let d2 = dir.join("by-id");
        let t2 = target.clone();
        let maker = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(30));
            std::fs::create_dir(&d2).unwrap();
            std::os::unix::fs::symlink(&t2, d2.join("port")).unwrap();
        });
        let t0 = Instant::now();
        assert!(wait_for_node(&deep, &|| t0.elapsed() > Duration::from_secs(5)));
        maker.join().unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
