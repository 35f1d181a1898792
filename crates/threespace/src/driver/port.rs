//! The port layer: a real serial port (or pty) opened by path with `serialport`, read with a
//! short timeout so the reader thread can watch for silence and stop requests.
//!
//! Every failure mode of an unplugged USB CDC-ACM device is folded into
//! [`ReadOutcome::Disconnected`]: `Ok(0)` (end of file), `EIO`/`ENXIO`/`EPIPE`/hang-up, or any
//! other I/O error except a timeout or an interrupted call.

use std::io::{self, Read, Write};
use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use serialport::{ClearBuffer, SerialPort, TTYPort};

/// Baud rate the vendor library opens every 3-Space port with (meaningless for USB CDC,
/// used by the real UART variants).
pub const BAUD: u32 = 115_200;

/// Result of one read.
#[derive(Debug, PartialEq, Eq)]
pub enum ReadOutcome {
    /// `n` bytes (n ≥ 1) were read.
    Data(usize),
    /// Nothing arrived within the read timeout.
    Timeout,
    /// The device is gone (end of file, EIO, ENXIO, hang-up...). The text says which.
    Disconnected(String),
}

/// An open serial port.
pub struct Port {
    path: PathBuf,
    inner: TTYPort,
}

impl std::fmt::Debug for Port {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Port").field("path", &self.path).finish()
    }
}

impl Drop for Port {
    fn drop(&mut self) {
        // The port was opened exclusive (TIOCEXCL). The flag outlives our descriptor when
        // someone else keeps the tty open (a pty's owner, a modem manager), which would make
        // our own reopen fail with EBUSY for an unprivileged user: clear it first.
        let _ = self.inner.set_exclusive(false);
    }
}

/// True for errors that mean "no data yet" rather than "device gone".
fn is_transient(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::TimedOut | io::ErrorKind::WouldBlock | io::ErrorKind::Interrupted
    )
}

impl Port {
    /// Opens `path` at 115200 8N1 with `read_timeout` (the longest one read blocks).
    pub fn open(path: &Path, read_timeout: Duration) -> io::Result<Port> {
        let p = path
            .to_str()
            .ok_or_else(|| io::Error::new(io::ErrorKind::InvalidInput, "port path is not UTF-8"))?;
        let inner = serialport::new(p, BAUD)
            .timeout(read_timeout)
            .open_native()
            .map_err(io::Error::from)?;
        Ok(Port {
            path: path.to_path_buf(),
            inner,
        })
    }

    /// Wraps an already open port (e.g. one end of `TTYPort::pair()`).
    pub fn from_tty(path: PathBuf, inner: TTYPort) -> Port {
        Port { path, inner }
    }

    /// The path the port was opened by.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Reads what is available into `buf` (blocking at most the read timeout).
    ///
    /// Waiting is done here, with `poll(2)`, and `serialport`'s read is called only once
    /// the descriptor is ready: its own timeout path builds an `io::Error` from a string,
    /// an allocation on every silent read timeout, which the reader thread must not make
    /// while a sensor is quiet (found by `tests/driver_alloc.rs` when the emulator stalled).
    pub fn read(&mut self, buf: &mut [u8]) -> ReadOutcome {
        if !self.wait_readable() {
            return ReadOutcome::Timeout;
        }
        match self.inner.read(buf) {
            Ok(0) => ReadOutcome::Disconnected("end of file (device closed)".into()),
            Ok(n) => ReadOutcome::Data(n),
            Err(e) if is_transient(&e) => ReadOutcome::Timeout,
            Err(e) => ReadOutcome::Disconnected(e.to_string()),
        }
    }

    /// Waits up to the read timeout for the port to become readable (or to report a
    /// hang-up or error, which the following read turns into its outcome). False on a
    /// timeout or an interrupted wait. Allocates nothing.
    fn wait_readable(&self) -> bool {
        let timeout = self.inner.timeout();
        // Round up so that a sub-millisecond timeout still waits, and cap at i32::MAX ms.
        let ms = timeout.as_micros().div_ceil(1000).min(i32::MAX as u128) as libc::c_int;
        let mut fd = libc::pollfd {
            fd: self.inner.as_raw_fd(),
            events: libc::POLLIN,
            revents: 0,
        };
        // SAFETY: one valid pollfd, count 1; the descriptor is owned by `self.inner` and
        // open for the duration of the call.
        let rc = unsafe { libc::poll(&mut fd, 1, ms) };
        rc > 0
    }

    /// Writes all of `bytes`; an error means the device is gone.
    pub fn write_all(&mut self, bytes: &[u8]) -> io::Result<()> {
        self.inner.write_all(bytes)?;
        self.inner.flush()
    }

    /// Discards whatever is waiting in the input buffer (kernel and device side).
    pub fn clear_input(&mut self) -> io::Result<()> {
        self.inner
            .clear(ClearBuffer::Input)
            .map_err(io::Error::from)
    }

    /// Reads and throws away everything that arrives during `period` (after a stop
    /// streaming command, to drain a stale stream). Returns the bytes drained, or an
    /// error when the device disconnected meanwhile.
    pub fn drain_for(&mut self, period: Duration) -> io::Result<usize> {
        let end = Instant::now() + period;
        let mut buf = [0u8; 512];
        let mut total = 0;
        while Instant::now() < end {
            match self.read(&mut buf) {
                ReadOutcome::Data(n) => total += n,
                ReadOutcome::Timeout => {}
                ReadOutcome::Disconnected(why) => {
                    return Err(io::Error::new(io::ErrorKind::BrokenPipe, why));
                }
            }
        }
        self.clear_input()?;
        Ok(total)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pty_pair_reads_writes_and_times_out() {
        let (mut master, slave) = TTYPort::pair().expect("pty pair");
        let name = slave.name().unwrap_or_default();
        let mut slave = slave;
        slave.set_timeout(Duration::from_millis(20)).unwrap();
        let mut port = Port::from_tty(PathBuf::from(name), slave);
        let mut buf = [0u8; 16];
        assert_eq!(port.read(&mut buf), ReadOutcome::Timeout);
        master.write_all(&[1, 2, 3]).unwrap();
        master.flush().unwrap();
        let t0 = Instant::now();
        let mut got = Vec::new();
        while got.len() < 3 && t0.elapsed() < Duration::from_secs(2) {
            if let ReadOutcome::Data(n) = port.read(&mut buf) {
                got.extend_from_slice(&buf[..n]);
            }
        }
        assert_eq!(got, [1, 2, 3]);
        port.write_all(&[9, 8]).unwrap();
        master.set_timeout(Duration::from_millis(500)).unwrap();
        let mut two = [0u8; 2];
        master.read_exact(&mut two).unwrap();
        assert_eq!(two, [9, 8]);
    }

    #[test]
    fn closing_the_master_is_a_disconnect() {
        let (master, slave) = TTYPort::pair().expect("pty pair");
        let mut slave = slave;
        slave.set_timeout(Duration::from_millis(20)).unwrap();
        let mut port = Port::from_tty(PathBuf::from("pty"), slave);
        drop(master);
        let t0 = Instant::now();
        let mut buf = [0u8; 16];
        let mut outcome = ReadOutcome::Timeout;
        while t0.elapsed() < Duration::from_millis(500) {
            outcome = port.read(&mut buf);
            if outcome != ReadOutcome::Timeout {
                break;
            }
        }
        assert!(
            matches!(outcome, ReadOutcome::Disconnected(_)),
            "got {outcome:?}"
        );
        assert!(t0.elapsed() < Duration::from_millis(250));
    }

    #[test]
    fn opening_a_missing_path_is_an_error() {
        let e = Port::open(Path::new("/nonexistent/ttyACM9"), Duration::from_millis(10));
        assert!(e.is_err());
    }
}
