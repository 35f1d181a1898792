//! Raising a thread's scheduling priority for the latency-critical threads (the driver's
//! reader threads, the daemon's estimator thread).
//!
//! `SCHED_FIFO` (a real-time policy: the thread runs whenever it is runnable, before every
//! normal thread) needs `CAP_SYS_NICE` or an `RLIMIT_RTPRIO` at least the priority asked
//! (systemd: `LimitRTPRIO=`, or `CPUSchedulingPolicy=fifo` for the whole unit). When it is
//! not permitted, the thread falls back to a negative nice value (also needing privilege or
//! `RLIMIT_NICE`), and when that fails too it keeps normal scheduling. The threads that get
//! it block on reads or sleep between samples, so they cannot starve the machine.

/// What a thread got.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Scheduling {
    /// `SCHED_FIFO` at this priority (1..=99).
    Fifo(i32),
    /// `SCHED_OTHER` at this nice value (FIFO was refused: the reason).
    Nice(i32, String),
    /// Unchanged (not asked, or both refused: the reason).
    Normal(String),
}

impl std::fmt::Display for Scheduling {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Scheduling::Fifo(p) => write!(f, "SCHED_FIFO priority {p}"),
            Scheduling::Nice(n, why) => write!(f, "nice {n} (SCHED_FIFO refused: {why})"),
            Scheduling::Normal(why) => write!(f, "normal scheduling ({why})"),
        }
    }
}

/// Nice value tried when `SCHED_FIFO` is refused.
pub const FALLBACK_NICE: i32 = -10;

/// Puts the calling thread under `SCHED_FIFO` at `priority` (1..=99; 0 = leave it
/// alone), falling back to nice [`FALLBACK_NICE`].
pub fn raise_current_thread(priority: u8) -> Scheduling {
    if priority == 0 {
        return Scheduling::Normal("not asked".into());
    }
    let p = i32::from(priority.min(99));
    let param = libc::sched_param { sched_priority: p };
    // SAFETY: plain syscalls on the calling thread (pid 0 = this thread under Linux).
    let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    if rc == 0 {
        return Scheduling::Fifo(p);
    }
    let fifo_err = std::io::Error::last_os_error().to_string();
    // SAFETY: gettid has no preconditions; setpriority on our own thread id.
    let rc = unsafe {
        let tid = libc::syscall(libc::SYS_gettid) as libc::id_t;
        libc::setpriority(libc::PRIO_PROCESS, tid, FALLBACK_NICE)
    };
    if rc == 0 {
        Scheduling::Nice(FALLBACK_NICE, fifo_err)
    } else {
        let nice_err = std::io::Error::last_os_error();
        Scheduling::Normal(format!("SCHED_FIFO: {fifo_err}; nice: {nice_err}"))
    }
}

/// Puts every thread of this process named `name` (its `comm`, at most 15 bytes, as set by
/// `std::thread::Builder::name`) under `SCHED_FIFO` at `priority`, with the same fallback
/// as [`raise_current_thread`]. For threads spawned by code that takes no priority itself
/// (the stream's network thread). A freshly spawned thread names itself when it first
/// runs, so this looks again for up to 0.5 s until it finds one. Returns what each got.
pub fn raise_threads_named(name: &str, priority: u8) -> Vec<Scheduling> {
    if priority == 0 {
        return Vec::new();
    }
    let t0 = std::time::Instant::now();
    loop {
        let out = raise_named_once(name, priority);
        if !out.is_empty() || t0.elapsed() > std::time::Duration::from_millis(500) {
            return out;
        }
        std::thread::sleep(std::time::Duration::from_millis(2));
    }
}

fn raise_named_once(name: &str, priority: u8) -> Vec<Scheduling> {
    let mut out = Vec::new();
    let Ok(dir) = std::fs::read_dir("/proc/self/task") else {
        return out;
    };
    let want = &name[..name.len().min(15)];
    for e in dir.flatten() {
        let Ok(tid) = e.file_name().to_string_lossy().parse::<libc::pid_t>() else {
            continue;
        };
        let comm = std::fs::read_to_string(e.path().join("comm")).unwrap_or_default();
        if comm.trim_end() != want {
            continue;
        }
        let p = i32::from(priority.min(99));
        let param = libc::sched_param { sched_priority: p };
        // SAFETY: syscalls on a thread id of this process.
        if unsafe { libc::sched_setscheduler(tid, libc::SCHED_FIFO, &param) } == 0 {
            out.push(Scheduling::Fifo(p));
            continue;
        }
        let fifo_err = std::io::Error::last_os_error().to_string();
        // SAFETY: as above.
        if unsafe { libc::setpriority(libc::PRIO_PROCESS, tid as libc::id_t, FALLBACK_NICE) } == 0 {
            out.push(Scheduling::Nice(FALLBACK_NICE, fifo_err));
        } else {
            let e = std::io::Error::last_os_error();
            out.push(Scheduling::Normal(format!(
                "SCHED_FIFO: {fifo_err}; nice: {e}"
            )));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zero_means_unchanged_and_any_outcome_is_reported() {
        assert!(matches!(raise_current_thread(0), Scheduling::Normal(_)));
        // Whatever the privileges, a thread gets an answer and keeps running.
        let got = std::thread::spawn(|| {
            let s = raise_current_thread(5);
            // SAFETY: reading our own policy.
            let pol = unsafe { libc::sched_getscheduler(0) };
            (s, pol)
        })
        .join()
        .unwrap();
        match got {
            (Scheduling::Fifo(5), pol) => assert_eq!(pol, libc::SCHED_FIFO),
            (other, pol) => {
                assert_ne!(pol, libc::SCHED_FIFO, "{other}");
                assert!(!other.to_string().is_empty());
            }
        }
    }
}
