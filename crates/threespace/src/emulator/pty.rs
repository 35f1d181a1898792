//! Serves an [`Emulator`] behind a pseudo-terminal whose slave is reachable through a
//! symbolic link, with fault injection (corruption, frame drops, bursty delivery,
//! disconnect/reconnect) and a log of every streamed frame as sent.

use super::{Emulator, SentFrame};
use nix::fcntl::{FcntlArg, OFlag, fcntl};
use nix::poll::{PollFd, PollFlags, ppoll};
use nix::sys::termios::{SetArg, cfmakeraw, tcgetattr, tcsetattr};
use nix::sys::time::TimeSpec;
use std::collections::VecDeque;
use std::fs::File;
use std::io::{self, BufWriter, Read, Write};
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd, RawFd};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Fault injection and serving options.
#[derive(Clone, Debug, Default)]
pub struct ServeOptions {
    /// Probability per output byte (0..=1) that it is corrupted: half the time one bit is
    /// flipped, half the time a random garbage byte is inserted before it.
    pub corrupt_rate: f64,
    /// Probability per output **bit** (0..=1) that it is flipped, each bit independently
    /// of every other (a noisy line: two flips in one frame happen, and one 0→1 with one
    /// 1→0 at the same bit of two payload bytes passes the 8-bit checksum). 1e-4 per bit
    /// is about 8e-4 per byte.
    pub bit_flip_rate: f64,
    /// Probability per streamed frame (0..=1) that it is dropped (never sent).
    pub drop_rate: f64,
    /// Wireless-style delivery: streamed frames are held and written in bursts at
    /// irregular intervals of 1/(90 ± 10 Hz).
    pub jitter: bool,
    /// Arrival jitter, ms: each streamed frame (or burst) is written a uniformly random
    /// 0..=`jitter_ms` after it is due, never overtaking an earlier one.
    pub jitter_ms: f64,
    /// Wireless delivery in bursts: each sensor's frames are held until a burst of a
    /// random 1..=`burst` frames is complete, then written together (0 or 1: no bursts).
    pub burst: usize,
    /// Seconds connected before the link disappears (pty closed, symlink removed); the
    /// cycle repeats.
    pub disconnect_after_s: Option<f64>,
    /// Seconds disconnected before a new pty appears behind the same link (default 1 s).
    pub reconnect_after_s: Option<f64>,
    /// CSV file receiving every streamed frame as produced, before drops and corruption.
    pub sent_log: Option<PathBuf>,
    /// Seed of the fault-injection random numbers.
    pub seed: u64,
    /// Stop by itself after this many seconds (tests). The sent-log is flushed every 0.1 s
    /// and on return.
    pub run_for_s: Option<f64>,
}

/// Counters of a serving run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ServeStats {
    /// Streamed frames produced.
    pub frames_produced: u64,
    /// Streamed frames dropped by `drop_rate`.
    pub frames_dropped: u64,
    /// Streamed frames lost because their sensor was muted.
    pub frames_muted: u64,
    /// Bytes corrupted or inserted by `corrupt_rate`.
    pub bytes_corrupted: u64,
    /// Bits flipped by `bit_flip_rate`.
    pub bits_flipped: u64,
    /// Bytes discarded because the client did not read (output queue full).
    pub bytes_overflowed: u64,
    /// Times the link was taken down.
    pub disconnects: u64,
}

/// A small deterministic PRNG (SplitMix64) for fault injection and seeded defaults.
#[derive(Clone, Debug)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    /// Seeded generator.
    pub fn new(seed: u64) -> SplitMix64 {
        SplitMix64(seed)
    }
    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
}

static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_stop_signal(_: nix::libc::c_int) {
    STOP.store(true, Ordering::SeqCst);
}

/// Installs SIGINT and SIGTERM handlers that set the returned flag (pass it to [`serve`],
/// which then removes the link and returns).
pub fn stop_on_signals() -> io::Result<&'static AtomicBool> {
    use nix::sys::signal::{SaFlags, SigAction, SigHandler, SigSet, Signal, sigaction};
    let action = SigAction::new(
        SigHandler::Handler(on_stop_signal),
        SaFlags::empty(),
        SigSet::empty(),
    );
    for sig in [Signal::SIGINT, Signal::SIGTERM] {
        // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
        unsafe { sigaction(sig, &action) }.map_err(io::Error::from)?;
    }
    Ok(&STOP)
}

/// One open pseudo-terminal: the master we serve and the slave we keep open (so the
/// master does not see EIO while no client has the slave open).
struct Pty {
    master: File,
    _slave: OwnedFd,
    slave_path: PathBuf,
}

fn open_pty() -> io::Result<Pty> {
    let r = nix::pty::openpty(None, None).map_err(io::Error::from)?;
    // SAFETY: openpty returned two fresh descriptors that nothing else owns.
    let (master, slave) = unsafe {
        (
            OwnedFd::from_raw_fd(r.master),
            OwnedFd::from_raw_fd(r.slave),
        )
    };
    let mut t = tcgetattr(slave.as_raw_fd()).map_err(io::Error::from)?;
    cfmakeraw(&mut t);
    tcsetattr(slave.as_raw_fd(), SetArg::TCSANOW, &t).map_err(io::Error::from)?;
    let flags = fcntl(master.as_raw_fd(), FcntlArg::F_GETFL).map_err(io::Error::from)?;
    fcntl(
        master.as_raw_fd(),
        FcntlArg::F_SETFL(OFlag::from_bits_truncate(flags) | OFlag::O_NONBLOCK),
    )
    .map_err(io::Error::from)?;
    let slave_path = std::fs::read_link(format!("/proc/self/fd/{}", slave.as_raw_fd()))?;
    Ok(Pty {
        master: File::from(master),
        _slave: slave,
        slave_path,
    })
}

fn make_link(link: &Path, target: &Path) -> io::Result<()> {
    match std::fs::symlink_metadata(link) {
        Ok(m) if m.file_type().is_symlink() => std::fs::remove_file(link)?,
        Ok(_) => {
            return Err(io::Error::new(
                io::ErrorKind::AlreadyExists,
                format!("{} exists and is not a symbolic link", link.display()),
            ));
        }
        Err(_) => {}
    }
    std::os::unix::fs::symlink(target, link)
}

fn remove_link(link: &Path) {
    if std::fs::symlink_metadata(link).is_ok_and(|m| m.file_type().is_symlink()) {
        let _ = std::fs::remove_file(link);
    }
}

/// Output bytes queued for the client at most; beyond this, new frames are discarded.
const MAX_QUEUED: usize = 64 * 1024;

struct SentLog {
    w: BufWriter<File>,
    names: Vec<String>,
    /// CLOCK_MONOTONIC seconds at host time 0.
    epoch_s: f64,
}

/// CLOCK_MONOTONIC now, seconds.
fn monotonic_s() -> f64 {
    nix::time::clock_gettime(nix::time::ClockId::CLOCK_MONOTONIC)
        .map(|t| t.tv_sec() as f64 + t.tv_nsec() as f64 * 1e-9)
        .unwrap_or(0.0)
}

impl SentLog {
    fn create(path: &Path, names: Vec<String>, epoch_s: f64) -> io::Result<SentLog> {
        let mut w = BufWriter::new(File::create(path)?);
        writeln!(
            w,
            "# imupose emulate sent-log: one line per streamed frame produced (dropped ones too)."
        )?;
        writeln!(
            w,
            "# wall_s: CLOCK_MONOTONIC s when the frame was due; timestamp_us: the u32 header timestamp;"
        )?;
        writeln!(
            w,
            "# gyro rad/s and accel g as the f32 values encoded (empty when not in the slots);"
        )?;
        writeln!(
            w,
            "# dropped: never on the wire (--drop-rate, muted by --mute, unplugged, or no room in the"
        )?;
        writeln!(w, "# device's queue); corrupted: >= 1 byte of")?;
        writeln!(
            w,
            "# it corrupted (--corrupt-rate). Flushed every 0.1 s and on exit."
        )?;
        writeln!(
            w,
            "# values: the whole payload as big-endian f32 in slot order, ';'-separated."
        )?;
        writeln!(
            w,
            "wall_s,sensor,lid,timestamp_us,gyro_x,gyro_y,gyro_z,accel_x,accel_y,accel_z,dropped,corrupted,values"
        )?;
        Ok(SentLog { w, names, epoch_s })
    }
    fn log(&mut self, f: &SentFrame, dropped: bool, corrupted: bool) -> io::Result<()> {
        let lid = f.logical_id.map(|l| l.to_string()).unwrap_or_default();
        let v3 = |v: Option<[f32; 3]>| match v {
            Some([x, y, z]) => format!("{x:?},{y:?},{z:?}"),
            None => ",,".to_string(),
        };
        let vals: Vec<String> = f.values.iter().map(|v| format!("{v:?}")).collect();
        writeln!(
            self.w,
            "{:.6},{},{},{},{},{},{},{},{}",
            self.epoch_s + f.host_time_s,
            self.names.get(f.sensor).map_or("?", String::as_str),
            lid,
            f.timestamp_us,
            v3(f.gyro_rad_s),
            v3(f.accel_g),
            u8::from(dropped),
            u8::from(corrupted),
            vals.join(";")
        )
    }
}

/// Serves `emu` behind a pty reachable at `link` until `stop` is set (or
/// `opts.run_for_s` elapses). Calls `on_ready(link)` once, after the first link exists.
/// Removes the link before returning.
pub fn serve(
    mut emu: Emulator,
    link: &Path,
    opts: &ServeOptions,
    stop: &AtomicBool,
    on_ready: impl FnOnce(&Path),
) -> io::Result<ServeStats> {
    let mut stats = ServeStats::default();
    let mut rng = SplitMix64::new(opts.seed ^ 0x5EED_F417);
    let t0 = Instant::now();
    let epoch_s = monotonic_s();
    let mut log = match &opts.sent_log {
        Some(p) => Some(
            SentLog::create(p, emu.sensor_names(), epoch_s)
                .map_err(|e| io::Error::new(e.kind(), format!("{}: {e}", p.display())))?,
        ),
        None => None,
    };
    let now = || t0.elapsed().as_secs_f64();
    let mut pty = Some(open_pty()?);
    make_link(link, &pty.as_ref().expect("just opened").slave_path)?;
    on_ready(link);
    let result = serve_loop(
        &mut emu, link, opts, stop, &mut pty, &mut stats, &mut rng, &mut log, &now,
    );
    remove_link(link);
    if let Some(l) = log.as_mut() {
        l.w.flush()?;
    }
    result.map(|()| stats)
}

#[allow(clippy::too_many_arguments)]
fn serve_loop(
    emu: &mut Emulator,
    link: &Path,
    opts: &ServeOptions,
    stop: &AtomicBool,
    pty: &mut Option<Pty>,
    stats: &mut ServeStats,
    rng: &mut SplitMix64,
    log: &mut Option<SentLog>,
    now: &dyn Fn() -> f64,
) -> io::Result<()> {
    let mut out_queue: Vec<u8> = Vec::new();
    let mut burst: Vec<u8> = Vec::new();
    // --burst: per sensor, frames held and the size of the burst being filled.
    let n_sensors = emu.sensor_names().len();
    let mut held: Vec<(Vec<u8>, usize, usize)> = vec![(Vec::new(), 0, 0); n_sensors];
    // When each sensor's current burst began: a burst not complete after 0.1 s goes out
    // as it is (a sensor that stopped streaming, or fell silent).
    let mut held_since = vec![f64::INFINITY; n_sensors];
    // --jitter-ms / --burst: bytes waiting for their release time, in order.
    let mut delivery: VecDeque<(f64, Vec<u8>)> = VecDeque::new();
    let mut last_release = 0.0f64;
    let mut staging: Vec<u8> = Vec::new();
    let mut next_burst = 0.0;
    let mut next_log_flush = 0.1;
    let mut link_change = opts.disconnect_after_s;
    let mut in_buf = [0u8; 4096];
    let mut replies = Vec::new();
    loop {
        let t = now();
        if stop.load(Ordering::Relaxed) || opts.run_for_s.is_some_and(|d| t >= d) {
            return Ok(());
        }
        // Disconnect / reconnect schedule.
        if let Some(at) = link_change
            && t >= at
        {
            if pty.is_some() {
                // The link goes first, so a client that sees the hangup finds no link.
                remove_link(link);
                *pty = None; // closes master and slave: the client sees a hangup
                out_queue.clear();
                burst.clear();
                delivery.clear();
                for h in &mut held {
                    h.0.clear();
                    h.1 = 0;
                }
                stats.disconnects += 1;
                link_change = Some(t + opts.reconnect_after_s.unwrap_or(1.0));
            } else {
                emu.power_cycle(t);
                let p = open_pty()?;
                make_link(link, &p.slave_path)?;
                *pty = Some(p);
                link_change = opts.disconnect_after_s.map(|d| t + d);
            }
        }
        // Streamed frames due now.
        emu.skip_stale(t);
        let frames = emu.poll_stream(t);
        for f in frames {
            stats.frames_produced += 1;
            let dropped = f.muted || (opts.drop_rate > 0.0 && rng.next_f64() < opts.drop_rate);
            let mut corrupted = false;
            if f.muted {
                stats.frames_muted += 1;
            } else if dropped {
                stats.frames_dropped += 1;
            }
            // Never on the wire: dropped, unplugged, or no room in the device's queue.
            let mut unsent = dropped || pty.is_none();
            if !unsent {
                let timed = opts.jitter_ms > 0.0 || opts.burst > 1;
                let dst = if opts.jitter {
                    &mut burst
                } else if opts.burst > 1 {
                    &mut held[f.sensor].0
                } else if timed {
                    &mut staging
                } else {
                    &mut out_queue
                };
                if dst.len() + f.bytes.len() > MAX_QUEUED {
                    stats.bytes_overflowed += f.bytes.len() as u64;
                    unsent = true;
                } else {
                    corrupted = corrupt_into(&f.bytes, opts, rng, dst, stats);
                }
                if !unsent && timed && !opts.jitter {
                    let ready = if opts.burst > 1 {
                        let h = &mut held[f.sensor];
                        if h.2 == 0 {
                            h.2 = 1 + (rng.next_u64() % opts.burst as u64) as usize;
                        }
                        h.1 += 1;
                        if h.1 == 1 {
                            held_since[f.sensor] = t;
                        }
                        if h.1 >= h.2 {
                            h.1 = 0;
                            h.2 = 0;
                            Some(std::mem::take(&mut h.0))
                        } else {
                            None
                        }
                    } else {
                        Some(std::mem::take(&mut staging))
                    };
                    if let Some(bytes) = ready {
                        let release =
                            (t + opts.jitter_ms.max(0.0) * 1e-3 * rng.next_f64()).max(last_release);
                        last_release = release;
                        delivery.push_back((release, bytes));
                    }
                }
            }
            if let Some(l) = log.as_mut() {
                l.log(&f, unsent, corrupted)?;
            }
        }
        if t >= next_log_flush {
            if let Some(l) = log.as_mut() {
                l.w.flush()?;
            }
            next_log_flush = t + 0.1;
        }
        if opts.jitter && t >= next_burst {
            out_queue.append(&mut burst);
            next_burst = t + 1.0 / (80.0 + 20.0 * rng.next_f64());
        }
        for (k, h) in held.iter_mut().enumerate() {
            if h.1 > 0 && t - held_since[k] > 0.1 {
                h.1 = 0;
                h.2 = 0;
                let release = t.max(last_release);
                last_release = release;
                delivery.push_back((release, std::mem::take(&mut h.0)));
            }
        }
        while delivery.front().is_some_and(|(r, _)| *r <= t) {
            if let Some((_, b)) = delivery.pop_front() {
                out_queue.extend_from_slice(&b);
            }
        }
        let release = delivery.front().map(|(r, _)| *r);
        let Some(p) = pty.as_mut() else {
            sleep_until(
                now,
                next_deadline(emu, opts, link_change, next_burst, release, t),
            );
            continue;
        };
        // Write what the client will take.
        if !out_queue.is_empty() {
            match p.master.write(&out_queue) {
                Ok(n) => {
                    out_queue.drain(..n);
                }
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => {
                    // Nobody reads: keep the queue bounded, as a device's FIFO is.
                    if out_queue.len() > MAX_QUEUED {
                        let excess = out_queue.len() - MAX_QUEUED;
                        stats.bytes_overflowed += excess as u64;
                        out_queue.drain(..excess);
                    }
                }
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => return Err(e),
            }
        }
        let deadline = next_deadline(emu, opts, link_change, next_burst, release, t);
        let wait = (deadline - now()).clamp(0.0, 0.05);
        let fd: RawFd = p.master.as_raw_fd();
        let mut flags = PollFlags::POLLIN;
        if !out_queue.is_empty() {
            flags |= PollFlags::POLLOUT;
        }
        let mut fds = [PollFd::new(fd, flags)];
        let ts = TimeSpec::from_duration(Duration::from_secs_f64(wait));
        match ppoll(&mut fds, Some(ts), None) {
            Ok(_) | Err(nix::errno::Errno::EINTR) => {}
            Err(e) => return Err(e.into()),
        }
        let revents = fds[0].revents().unwrap_or(PollFlags::empty());
        if revents.contains(PollFlags::POLLIN) {
            match p.master.read(&mut in_buf) {
                Ok(n) if n > 0 => {
                    replies.clear();
                    emu.handle_input(&in_buf[..n], now(), &mut replies);
                    let _ = corrupt_into(&replies, opts, rng, &mut out_queue, stats);
                }
                Ok(_) => {}
                Err(e)
                    if matches!(
                        e.kind(),
                        io::ErrorKind::WouldBlock | io::ErrorKind::Interrupted
                    ) => {}
                // EIO: no slave open at the moment; we keep ours, so this is transient.
                Err(e) if e.raw_os_error() == Some(libc_eio()) => {
                    std::thread::sleep(Duration::from_millis(1))
                }
                Err(e) => return Err(e),
            }
        }
    }
}

fn libc_eio() -> i32 {
    nix::errno::Errno::EIO as i32
}

fn next_deadline(
    emu: &Emulator,
    opts: &ServeOptions,
    link_change: Option<f64>,
    next_burst: f64,
    release: Option<f64>,
    t: f64,
) -> f64 {
    let mut d = t + 0.05;
    if let Some(r) = release {
        d = d.min(r);
    }
    if let Some(s) = emu.next_stream_time() {
        d = d.min(s);
    }
    if let Some(l) = link_change {
        d = d.min(l);
    }
    if opts.jitter {
        d = d.min(next_burst);
    }
    d
}

fn sleep_until(now: &dyn Fn() -> f64, deadline: f64) {
    let wait = (deadline - now()).clamp(0.0, 0.05);
    std::thread::sleep(Duration::from_secs_f64(wait));
}

/// Appends `bytes` to `out`, corrupting each byte with probability `opts.corrupt_rate`
/// and flipping each bit with probability `opts.bit_flip_rate`; true if any was.
fn corrupt_into(
    bytes: &[u8],
    opts: &ServeOptions,
    rng: &mut SplitMix64,
    out: &mut Vec<u8>,
    stats: &mut ServeStats,
) -> bool {
    let (rate, flip) = (opts.corrupt_rate, opts.bit_flip_rate);
    if rate <= 0.0 && flip <= 0.0 {
        out.extend_from_slice(bytes);
        return false;
    }
    let mut any = false;
    for &b in bytes {
        let mut b = b;
        if flip > 0.0 {
            for bit in 0..8 {
                if rng.next_f64() < flip {
                    b ^= 1 << bit;
                    stats.bits_flipped += 1;
                    any = true;
                }
            }
        }
        if rng.next_f64() < rate {
            any = true;
            stats.bytes_corrupted += 1;
            if rng.next_u64() & 1 == 0 {
                out.push(b ^ (1 << (rng.next_u64() % 8)));
            } else {
                out.push(rng.next_u64() as u8);
                out.push(b);
            }
        } else {
            out.push(b);
        }
    }
    any
}

/// A minimal client end for tests: opens a pty slave (or any tty) by path, read/write with
/// poll-based timeouts. The emulator already put the pty in raw mode.
pub struct PtyClient {
    file: File,
}

impl PtyClient {
    /// Opens `path` read-write, non-blocking, without becoming its controlling terminal.
    pub fn open(path: &Path) -> io::Result<PtyClient> {
        use std::os::unix::fs::OpenOptionsExt;
        let file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .custom_flags((OFlag::O_NOCTTY | OFlag::O_NONBLOCK).bits())
            .open(path)?;
        Ok(PtyClient { file })
    }

    /// Writes all of `bytes` (waiting up to 1 s for room).
    pub fn send(&mut self, mut bytes: &[u8]) -> io::Result<()> {
        let deadline = Instant::now() + Duration::from_secs(1);
        while !bytes.is_empty() {
            match self.file.write(bytes) {
                Ok(n) => bytes = &bytes[n..],
                Err(e) if e.kind() == io::ErrorKind::WouldBlock && Instant::now() < deadline => {
                    std::thread::sleep(Duration::from_millis(1))
                }
                Err(e) => return Err(e),
            }
        }
        Ok(())
    }

    /// Reads whatever arrives within `dur` and returns it. EIO/hangup (the device went away)
    /// is an error of kind `BrokenPipe`.
    pub fn read_for(&mut self, dur: Duration) -> io::Result<Vec<u8>> {
        let deadline = Instant::now() + dur;
        let mut out = Vec::new();
        let mut buf = [0u8; 4096];
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(out);
            }
            let mut fds = [PollFd::new(self.file.as_raw_fd(), PollFlags::POLLIN)];
            match ppoll(&mut fds, Some(TimeSpec::from_duration(left)), None) {
                Ok(_) | Err(nix::errno::Errno::EINTR) => {}
                Err(e) => return Err(e.into()),
            }
            let rev = fds[0].revents().unwrap_or(PollFlags::empty());
            if rev.intersects(PollFlags::POLLHUP | PollFlags::POLLERR)
                && !rev.contains(PollFlags::POLLIN)
            {
                return Err(io::Error::new(io::ErrorKind::BrokenPipe, "device hung up"));
            }
            if rev.contains(PollFlags::POLLIN) {
                match self.file.read(&mut buf) {
                    Ok(0) => {
                        return Err(io::Error::new(io::ErrorKind::BrokenPipe, "device hung up"));
                    }
                    Ok(n) => out.extend_from_slice(&buf[..n]),
                    Err(e) if e.kind() == io::ErrorKind::WouldBlock => {}
                    Err(e) if e.raw_os_error() == Some(libc_eio()) => {
                        return Err(io::Error::new(
                            io::ErrorKind::BrokenPipe,
                            "device hung up (EIO)",
                        ));
                    }
                    Err(e) => return Err(e),
                }
            }
        }
    }

    /// Reads until at least `n` bytes arrived or `timeout` passed.
    pub fn read_at_least(&mut self, n: usize, timeout: Duration) -> io::Result<Vec<u8>> {
        let deadline = Instant::now() + timeout;
        let mut out = Vec::new();
        while out.len() < n {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                break;
            }
            out.extend(self.read_for(left.min(Duration::from_millis(5)))?);
        }
        Ok(out)
    }
}
