//! Raw-sample recording: one interfaces.md §2 CSV file per session, written on its own
//! thread.
//!
//! The estimator thread hands each [`ImuSample`] to [`SampleTx::push`] (a wait-free
//! SPSC ring; a full ring counts the sample as dropped, never blocks). The writer thread
//! formats whole lines into a chunk and writes the chunk at least every
//! `flush_interval_s` (≤ 0.5 s), so after `kill -9` at most the last half second is lost
//! and the file ends on a line boundary. A write error (ENOSPC, EIO) truncates the file
//! back to its last whole line, counts the lost samples, warns (log + stream `warning`)
//! and keeps trying with later chunks: streaming goes on.
//!
//! File layout:
//!
//! ```text
//! # imupose recording (interfaces.md §2 CSV)
//! # started_utc: 2026-12-14T03:21:42Z
//! # config: /etc/imupose/imupose.toml
//! # session: /etc/imupose/session.toml
//! # --- session file begin ---
//! # [subject]
//! # height = 1.72
//! # --- session file end ---
//! time_s,sensor,gyro_x,gyro_y,gyro_z,accel_x,accel_y,accel_z
//! 12.003100,tibia,0.001200,-0.003100,0.000400,0.12000,9.79000,0.31000
//! ```

use std::fs::{File, OpenOptions};
use std::io::{self, Write as _};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering::Relaxed};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use imupose_pipeline::types::ImuSample;

use super::stats::Stats;

/// The CSV header row of interfaces.md §2.
pub const CSV_HEADER: &str = "time_s,sensor,gyro_x,gyro_y,gyro_z,accel_x,accel_y,accel_z";
/// Comment line opening the embedded session file.
pub const SESSION_BEGIN: &str = "# --- session file begin ---";
/// Comment line closing the embedded session file.
pub const SESSION_END: &str = "# --- session file end ---";

/// Where recorded bytes go. [`File`] in production; tests inject faults.
pub trait RecordSink: Send {
    /// Writes some of `buf`, like [`io::Write::write`].
    fn write(&mut self, buf: &[u8]) -> io::Result<usize>;
    /// Pushes written data to stable storage (fdatasync).
    fn sync(&mut self) -> io::Result<()>;
    /// Cuts the file back to `len` bytes (to drop a partly written chunk).
    fn truncate(&mut self, len: u64) -> io::Result<()>;
}

impl RecordSink for File {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        io::Write::write(self, buf)
    }
    fn sync(&mut self) -> io::Result<()> {
        self.sync_data()
    }
    fn truncate(&mut self, len: u64) -> io::Result<()> {
        self.set_len(len)?;
        io::Seek::seek(self, io::SeekFrom::Start(len)).map(|_| ())
    }
}

/// Options of the recorder.
#[derive(Debug, Clone)]
pub struct RecorderOptions {
    /// Lines reach the sink at least this often (clamped to ≤ 0.5 s), seconds.
    pub flush_interval_s: f64,
    /// fdatasync period, seconds.
    pub sync_interval_s: f64,
    /// Queue capacity, samples.
    pub queue_samples: usize,
    /// Comment lines for the top of the file (without the leading `# `).
    pub comments: Vec<String>,
    /// The session file's text, embedded as comments between [`SESSION_BEGIN`] and
    /// [`SESSION_END`].
    pub session_text: Option<String>,
    /// File name without `.csv` (a patient session's id); `None` = the UTC start time.
    pub file_stem: Option<String>,
}

impl Default for RecorderOptions {
    fn default() -> Self {
        RecorderOptions {
            flush_interval_s: 0.25,
            sync_interval_s: 5.0,
            queue_samples: 8192,
            comments: vec![],
            session_text: None,
            file_stem: None,
        }
    }
}

/// The producer end of the recorder's queue (owned by the estimator thread).
pub struct SampleTx {
    tx: rtrb::Producer<ImuSample>,
    stats: Arc<Stats>,
}

impl SampleTx {
    /// Queues one sample. Wait-free and allocation-free; false (counted in
    /// `Stats::record_dropped`) when the queue is full.
    pub fn push(&mut self, s: &ImuSample) -> bool {
        if self.tx.push(*s).is_ok() {
            true
        } else {
            self.stats.record_dropped.fetch_add(1, Relaxed);
            false
        }
    }
}

/// Callback for warnings (log line and stream `warning`), called on the writer thread.
pub type WarnFn = Box<dyn Fn(&str) + Send>;

/// The running recorder: its writer thread.
pub struct Recorder {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
    path: Option<PathBuf>,
}

/// `YYYY-MM-DDTHH:MM:SSZ` for a Unix time in seconds (proleptic Gregorian, UTC).
pub fn utc_string(unix_s: u64, sep: char) -> String {
    let days = (unix_s / 86_400) as i64;
    let secs = unix_s % 86_400;
    // Howard Hinnant's civil_from_days.
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}{sep}{:02}{sep}{:02}Z",
        secs / 3600,
        (secs / 60) % 60,
        secs % 60
    )
}

/// The session text embedded in a recording's comment header, if any.
pub fn embedded_session(recording_text: &str) -> Option<String> {
    let mut out = String::new();
    let mut inside = false;
    for line in recording_text.lines() {
        if !line.starts_with('#') {
            break;
        }
        if line == SESSION_BEGIN {
            inside = true;
        } else if line == SESSION_END {
            return inside.then_some(out);
        } else if inside {
            let l = line
                .strip_prefix("# ")
                .unwrap_or(line.strip_prefix('#').unwrap_or(line));
            out.push_str(l);
            out.push('\n');
        }
    }
    None
}

fn header(opts: &RecorderOptions, started_utc: &str) -> String {
    let mut h = String::from("# imupose recording (interfaces.md §2 CSV)\n");
    h.push_str(&format!("# started_utc: {started_utc}\n"));
    for c in &opts.comments {
        for l in c.lines() {
            h.push_str(&format!("# {l}\n"));
        }
    }
    if let Some(s) = &opts.session_text {
        h.push_str(SESSION_BEGIN);
        h.push('\n');
        for l in s.lines() {
            h.push_str(&format!("# {l}\n"));
        }
        h.push_str(SESSION_END);
        h.push('\n');
    }
    h.push_str(CSV_HEADER);
    h.push('\n');
    h
}

/// Appends one CSV row for `s` (with its `\n`).
pub fn write_row(buf: &mut Vec<u8>, s: &ImuSample) {
    let g = s.gyro;
    let a = s.accel;
    let _ = writeln!(
        buf,
        "{:.6},{},{:.6},{:.6},{:.6},{:.5},{:.5},{:.5}",
        s.time_s,
        s.sensor.name(),
        g[0],
        g[1],
        g[2],
        a[0],
        a[1],
        a[2]
    );
}

impl Recorder {
    /// Creates `dir` if needed and a new file named by the UTC start time
    /// (`2026-12-14T03-21-42Z.csv`, `-2`… appended if taken), writes the header and
    /// starts the writer thread.
    pub fn start(
        dir: &Path,
        opts: RecorderOptions,
        stats: Arc<Stats>,
        warn: WarnFn,
    ) -> anyhow::Result<(Recorder, SampleTx)> {
        use anyhow::Context as _;
        std::fs::create_dir_all(dir)
            .with_context(|| format!("cannot create recording directory {}", dir.display()))?;
        let now = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0);
        let base = opts
            .file_stem
            .clone()
            .unwrap_or_else(|| utc_string(now, '-'));
        let mut n = 1;
        let (file, path) = loop {
            let name = if n == 1 {
                format!("{base}.csv")
            } else {
                format!("{base}-{n}.csv")
            };
            let path = dir.join(name);
            match OpenOptions::new().write(true).create_new(true).open(&path) {
                Ok(f) => break (f, path),
                Err(e) if e.kind() == io::ErrorKind::AlreadyExists && n < 1000 => n += 1,
                Err(e) => {
                    return Err(e)
                        .with_context(|| format!("cannot create recording {}", path.display()));
                }
            }
        };
        let (mut r, tx) = Recorder::start_with_sink(
            Box::new(file),
            &utc_string(now, ':'),
            opts,
            stats.clone(),
            warn,
        )?;
        if let Ok(mut f) = stats.record_file.lock() {
            *f = Some(path.display().to_string());
        }
        r.path = Some(path);
        Ok((r, tx))
    }

    /// Starts the writer thread on any sink (tests inject faults this way). The header
    /// is the first chunk written.
    pub fn start_with_sink(
        sink: Box<dyn RecordSink>,
        started_utc: &str,
        opts: RecorderOptions,
        stats: Arc<Stats>,
        warn: WarnFn,
    ) -> anyhow::Result<(Recorder, SampleTx)> {
        let (tx, rx) = rtrb::RingBuffer::new(opts.queue_samples.max(16));
        let stop = Arc::new(AtomicBool::new(false));
        let mut w = Writer {
            sink,
            rx,
            stats: stats.clone(),
            warn,
            chunk: Vec::with_capacity(64 * 1024),
            chunk_rows: 0,
            committed: 0,
            failing: false,
            lost_since_warn: 0,
            last_warn: None,
            dirty: false,
        };
        w.chunk
            .extend_from_slice(header(&opts, started_utc).as_bytes());
        w.write_chunk();
        let flush = Duration::from_secs_f64(opts.flush_interval_s.clamp(0.01, 0.5));
        let sync = Duration::from_secs_f64(opts.sync_interval_s.max(0.1));
        let stop2 = stop.clone();
        let thread = std::thread::Builder::new()
            .name("imupose-rec".into())
            .spawn(move || w.run(&stop2, flush, sync))?;
        Ok((
            Recorder {
                stop,
                thread: Some(thread),
                path: None,
            },
            SampleTx { tx, stats },
        ))
    }

    /// The file being written, when recording to a file.
    pub fn path(&self) -> Option<&Path> {
        self.path.as_deref()
    }

    /// Writes what is queued, syncs and stops the writer thread. Returns the file path.
    pub fn finish(mut self) -> Option<PathBuf> {
        self.stop_and_join();
        self.path.take()
    }

    fn stop_and_join(&mut self) {
        self.stop.store(true, Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        self.stop_and_join();
    }
}

struct Writer {
    sink: Box<dyn RecordSink>,
    rx: rtrb::Consumer<ImuSample>,
    stats: Arc<Stats>,
    warn: WarnFn,
    chunk: Vec<u8>,
    chunk_rows: u64,
    committed: u64,
    failing: bool,
    lost_since_warn: u64,
    last_warn: Option<Instant>,
    dirty: bool,
}

impl Writer {
    fn run(mut self, stop: &AtomicBool, flush: Duration, sync: Duration) {
        let mut last_flush = Instant::now();
        let mut last_sync = Instant::now();
        loop {
            let stopping = stop.load(Relaxed);
            while let Ok(s) = self.rx.pop() {
                write_row(&mut self.chunk, &s);
                self.chunk_rows += 1;
                if self.chunk.len() >= 60 * 1024 {
                    self.write_chunk();
                    last_flush = Instant::now();
                }
            }
            if !self.chunk.is_empty() && (stopping || last_flush.elapsed() >= flush) {
                self.write_chunk();
                last_flush = Instant::now();
            }
            if self.dirty && (stopping || last_sync.elapsed() >= sync) {
                if let Err(e) = self.sink.sync() {
                    self.fault(&format!("recording: sync failed: {e}"), 0);
                }
                self.dirty = false;
                last_sync = Instant::now();
            }
            if stopping || self.rx.is_abandoned() && self.rx.is_empty() {
                if !self.chunk.is_empty() {
                    self.write_chunk();
                    let _ = self.sink.sync();
                }
                break;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Writes the chunk whole, or on error cuts the sink back to the last whole line.
    fn write_chunk(&mut self) {
        let mut off = 0;
        let result = loop {
            if off == self.chunk.len() {
                break Ok(());
            }
            match self.sink.write(&self.chunk[off..]) {
                Ok(0) => break Err(io::Error::new(io::ErrorKind::WriteZero, "wrote 0 bytes")),
                Ok(n) => off += n,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => break Err(e),
            }
        };
        let rows = self.chunk_rows;
        match result {
            Ok(()) => {
                self.committed += self.chunk.len() as u64;
                self.stats.record_written.fetch_add(rows, Relaxed);
                self.dirty = true;
                if self.failing {
                    self.failing = false;
                    let lost = self.lost_since_warn;
                    self.lost_since_warn = 0;
                    (self.warn)(&format!("recording resumed; {lost} samples were lost"));
                }
            }
            Err(e) => {
                if off > 0
                    && let Err(e2) = self.sink.truncate(self.committed)
                {
                    eprintln!("imupose: recording: cannot truncate after a failed write: {e2}");
                }
                self.stats.record_dropped.fetch_add(rows, Relaxed);
                let what = if e.raw_os_error() == Some(28) {
                    "disk full".to_string()
                } else {
                    e.to_string()
                };
                self.fault(&format!("recording: write failed ({what}); samples are being lost, streaming goes on"), rows);
            }
        }
        self.chunk.clear();
        self.chunk_rows = 0;
    }

    fn fault(&mut self, msg: &str, lost: u64) {
        self.stats.record_errors.fetch_add(1, Relaxed);
        self.lost_since_warn += lost;
        let due = self
            .last_warn
            .is_none_or(|t| t.elapsed() >= Duration::from_secs(10));
        if !self.failing || due {
            self.failing = true;
            self.last_warn = Some(Instant::now());
            (self.warn)(msg);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use imupose_pipeline::types::SensorId;
    use std::sync::Mutex;

    #[test]
    fn utc_formatting() {
        assert_eq!(utc_string(0, ':'), "1970-01-01T00:00:00Z");
        assert_eq!(utc_string(951_782_400, '-'), "2000-02-29T00-00-00Z");
        assert_eq!(utc_string(1_797_218_502, ':'), "2026-12-14T03:21:42Z");
    }

    #[test]
    fn session_round_trips_through_the_header() {
        let opts = RecorderOptions {
            session_text: Some("[subject]\nheight = 1.7\n".into()),
            ..Default::default()
        };
        let h = header(&opts, "x");
        assert!(h.ends_with(&format!("{CSV_HEADER}\n")));
        assert_eq!(
            embedded_session(&h).as_deref(),
            Some("[subject]\nheight = 1.7\n")
        );
        assert_eq!(embedded_session("time_s,sensor\n"), None);
    }

    /// A sink that accepts `room` bytes, then writes partially and fails with ENOSPC.
    struct FullDisk {
        data: Arc<Mutex<Vec<u8>>>,
        room: Arc<Mutex<usize>>,
    }

    impl RecordSink for FullDisk {
        fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
            let mut room = self.room.lock().unwrap();
            if *room == 0 {
                return Err(io::Error::from_raw_os_error(28));
            }
            let n = buf.len().min(*room);
            *room -= n;
            self.data.lock().unwrap().extend_from_slice(&buf[..n]);
            Ok(n)
        }
        fn sync(&mut self) -> io::Result<()> {
            Ok(())
        }
        fn truncate(&mut self, len: u64) -> io::Result<()> {
            self.data.lock().unwrap().truncate(len as usize);
            Ok(())
        }
    }

    fn sample(i: usize) -> ImuSample {
        ImuSample {
            sensor: SensorId::ALL[i % 3],
            time_s: i as f64 * 0.003,
            gyro: [0.1, 0.2, 0.3],
            accel: [0.0, 9.81, 0.0],
        }
    }

    #[test]
    fn full_disk_warns_keeps_whole_lines_and_recovers() {
        let data = Arc::new(Mutex::new(Vec::new()));
        let room = Arc::new(Mutex::new(400usize));
        let warnings = Arc::new(Mutex::new(Vec::<String>::new()));
        let w2 = warnings.clone();
        let stats = Arc::new(Stats::new());
        let opts = RecorderOptions {
            flush_interval_s: 0.01,
            ..Default::default()
        };
        let (rec, mut tx) = Recorder::start_with_sink(
            Box::new(FullDisk {
                data: data.clone(),
                room: room.clone(),
            }),
            "t",
            opts,
            stats.clone(),
            Box::new(move |m| w2.lock().unwrap().push(m.to_string())),
        )
        .unwrap();
        for i in 0..200 {
            assert!(tx.push(&sample(i)));
            if i % 20 == 0 {
                std::thread::sleep(Duration::from_millis(15));
            }
        }
        std::thread::sleep(Duration::from_millis(100));
        assert!(
            warnings
                .lock()
                .unwrap()
                .iter()
                .any(|w| w.contains("disk full")),
            "{:?}",
            warnings.lock().unwrap()
        );
        // The file holds only whole lines.
        let text = String::from_utf8(data.lock().unwrap().clone()).unwrap();
        assert!(text.is_empty() || text.ends_with('\n'), "{text:?}");
        // Space comes back: writing resumes and says so.
        *room.lock().unwrap() = 1 << 20;
        for i in 200..260 {
            tx.push(&sample(i));
        }
        std::thread::sleep(Duration::from_millis(100));
        drop(rec);
        assert!(
            warnings
                .lock()
                .unwrap()
                .iter()
                .any(|w| w.contains("resumed"))
        );
        let text = String::from_utf8(data.lock().unwrap().clone()).unwrap();
        assert!(text.ends_with('\n'));
        for l in text
            .lines()
            .filter(|l| !l.starts_with('#') && !l.starts_with("time_s"))
        {
            assert_eq!(l.split(',').count(), 8, "{l}");
        }
        assert!(
            text.contains("\n0.777000,thigh,"),
            "the last sample, after recovery, is there"
        );
        assert!(stats.record_dropped.load(Relaxed) > 0);
        assert!(stats.record_errors.load(Relaxed) > 0);
        assert_eq!(
            stats.record_written.load(Relaxed) + stats.record_dropped.load(Relaxed),
            260
        );
    }

    #[test]
    fn file_recorder_writes_parseable_csv() {
        let dir = std::env::temp_dir().join(format!("imupose-rec-{}", std::process::id()));
        let stats = Arc::new(Stats::new());
        let opts = RecorderOptions {
            comments: vec!["config: x.toml".into()],
            ..Default::default()
        };
        let (rec, mut tx) = Recorder::start(&dir, opts, stats, Box::new(|_| {})).unwrap();
        for i in 0..30 {
            tx.push(&sample(i));
        }
        let path = rec.finish().unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(
            path.file_name()
                .unwrap()
                .to_string_lossy()
                .ends_with("Z.csv")
        );
        assert!(text.contains("# config: x.toml"));
        let rows: Vec<&str> = text.lines().filter(|l| !l.starts_with('#')).collect();
        assert_eq!(rows[0], CSV_HEADER);
        assert_eq!(rows.len(), 31);
        assert_eq!(
            rows[2],
            "0.003000,thigh,0.100000,0.200000,0.300000,0.00000,9.81000,0.00000"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
