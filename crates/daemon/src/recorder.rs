//! Raw-sample recording: one interfaces.md §2 CSV file per session, written on its own
//! thread.
//!
//! The estimator thread hands each [`ImuSample`] to [`SampleTx::push`] (a wait-free
//! SPSC ring; a full ring counts the sample as dropped, never blocks). The writer thread
//! formats whole lines into a chunk and writes the chunk at least every
//! `flush_interval_s` (≤ 0.5 s), so after `kill -9` at most the last half second is lost
//! and the file ends on a line boundary. A write error (ENOSPC, EIO) truncates the file
//! back to its last whole line, counts the lost samples, warns (log + stream `warning`,
//! the reason in `status`) and keeps trying with later chunks: streaming goes on. A
//! directory that cannot be written is retried every second; a deleted file or directory
//! is noticed within half a second and recording goes on in a new file.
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
use std::io;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering::Relaxed};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use imupose_pipeline::types::ImuSample;

use crate::stats::Stats;

// The file format (rows, header, embedded session) lives in `imupose_formats::recording`.
pub use imupose_formats::recording::{
    RAW_HEADER as CSV_HEADER, SESSION_BEGIN, SESSION_END, embedded_session,
    push_raw_row as write_row,
};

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
    /// Also write the compass: the optional `mag_x`, `mag_y`, `mag_z` columns (µT, empty
    /// cells for a sample without a reading; docs/formats.md), as real sensors stream it.
    pub compass: bool,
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
            compass: false,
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

/// How often the writer retries a recording directory it cannot write (missing and not
/// creatable, read-only), seconds.
pub const RETRY_INTERVAL_S: f64 = 1.0;
/// How often the writer checks that its file still exists under its name (it is started
/// anew when the file or its directory is deleted), seconds.
pub const CHECK_INTERVAL_S: f64 = 0.5;

/// The running recorder: its writer thread.
pub struct Recorder {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
    path: Arc<Mutex<Option<PathBuf>>>,
}

/// `YYYY-MM-DDTHH:MM:SSZ` for a Unix time in seconds (UTC; `sep` between hours, minutes
/// and seconds: `:` in headers, `-` in file names). Formatted by the `time` crate.
pub fn utc_string(unix_s: u64, sep: char) -> String {
    let t = i64::try_from(unix_s)
        .ok()
        .and_then(|s| time::OffsetDateTime::from_unix_timestamp(s).ok())
        .unwrap_or(time::OffsetDateTime::UNIX_EPOCH);
    let (h, m, s) = t.to_hms();
    format!(
        "{:04}-{:02}-{:02}T{h:02}{sep}{m:02}{sep}{s:02}Z",
        t.year(),
        u8::from(t.month()),
        t.day()
    )
}

fn header(opts: &RecorderOptions, started_utc: &str) -> String {
    let mut h = String::new();
    imupose_formats::recording::push_header(
        &mut h,
        started_utc,
        &opts.comments,
        opts.session_text.as_deref(),
    );
    if opts.compass && h.ends_with('\n') {
        h.pop();
        for c in imupose_formats::recording::MAG_COLUMNS {
            h.push(',');
            h.push_str(c);
        }
        h.push('\n');
    }
    h
}

fn unix_now_s() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0)
}

/// Creates `dir` if needed and a new file in it named `stem` (a patient session's id) or,
/// without one, by the UTC time now (`2026-12-14T03-21-42Z.csv`); `-2`… appended if
/// taken. Returns the file, its path and the `started_utc` of its header.
fn create_file(dir: &Path, stem: Option<&str>) -> anyhow::Result<(File, PathBuf, String)> {
    use anyhow::Context as _;
    std::fs::create_dir_all(dir)
        .with_context(|| format!("cannot create recording directory {}", dir.display()))?;
    let now = unix_now_s();
    let base = stem.map_or_else(|| utc_string(now, '-'), str::to_string);
    let mut n = 1;
    loop {
        let name = if n == 1 {
            format!("{base}.csv")
        } else {
            format!("{base}-{n}.csv")
        };
        let path = dir.join(name);
        match OpenOptions::new().write(true).create_new(true).open(&path) {
            Ok(f) => return Ok((f, path, utc_string(now, ':'))),
            Err(e) if e.kind() == io::ErrorKind::AlreadyExists && n < 1000 => n += 1,
            Err(e) => {
                return Err(e)
                    .with_context(|| format!("cannot create recording {}", path.display()));
            }
        }
    }
}

/// The archive's hook when a session recording opens (not a calibration recording,
/// `calibration-*.csv`): its row in the index beside it (docs/archive.md), and, on a thread
/// of its own, the metrics of sessions a crash left without them. A failure is a warning:
/// the recording goes on.
fn index_started(path: &Path, header: &str) {
    let calibration = path
        .file_name()
        .is_some_and(|n| n.to_string_lossy().starts_with("calibration-"));
    if calibration {
        return;
    }
    // On a server (`[archive] url`) the row is written off the recorder's thread: a slow
    // or unreachable server (5-s connect timeout) must not hold up the samples.
    if matches!(
        imupose_archive::process_store(),
        imupose_archive::Store::Postgres(_)
    ) {
        let (path, header) = (path.to_path_buf(), header.to_string());
        let _ = std::thread::Builder::new()
            .name("imupose-archive".into())
            .spawn(move || indexed_started(&path, &header));
    } else {
        indexed_started(path, header);
    }
}

/// [`index_started`]'s work: the row, then the crashed sessions' metrics on a thread.
fn indexed_started(path: &Path, header: &str) {
    match imupose_archive::on_recording_started(path, header, std::process::id()) {
        Ok(true) => {
            let dir = path.parent().unwrap_or(Path::new(".")).to_path_buf();
            let _ = std::thread::Builder::new()
                .name("imupose-archive".into())
                .spawn(move || match imupose_archive::Archive::open(&dir) {
                    Ok(a) => match a.recover() {
                        Ok(n) if n > 0 => {
                            tracing::info!("archive: metrics of {n} crashed session(s) computed")
                        }
                        Ok(_) => {}
                        Err(e) => tracing::warn!("archive: {e:#}"),
                    },
                    Err(e) => tracing::warn!("archive: {e:#}"),
                });
        }
        Ok(false) => {}
        Err(e) => tracing::warn!("archive: {}: not indexed: {e:#}", path.display()),
    }
}

/// (device, inode) of an open file or a path.
fn file_id(m: &std::fs::Metadata) -> (u64, u64) {
    use std::os::unix::fs::MetadataExt as _;
    (m.dev(), m.ino())
}

/// Recording into files of a directory: the writer (re)creates them.
struct DirTarget {
    dir: PathBuf,
    /// The open file's path and (device, inode), to notice its deletion.
    current: Option<(PathBuf, (u64, u64))>,
    next_try: Instant,
    next_check: Instant,
}

impl Recorder {
    /// Records into a new file in `dir` (created if needed; the file is named by the UTC
    /// start time, `2026-12-14T03-21-42Z.csv`, `-2`… appended if taken) and starts the
    /// writer thread. A directory that cannot be written (missing and not creatable,
    /// read-only, full) is not an error: the writer warns (`warn`, and the reason in
    /// `Stats::record_error`), counts the samples it cannot keep and retries every
    /// [`RETRY_INTERVAL_S`]; a file or directory deleted while recording is noticed within
    /// [`CHECK_INTERVAL_S`] and recording goes on in a new file.
    pub fn start(
        dir: &Path,
        opts: RecorderOptions,
        stats: Arc<Stats>,
        warn: WarnFn,
    ) -> anyhow::Result<(Recorder, SampleTx)> {
        let target = DirTarget {
            dir: dir.to_path_buf(),
            current: None,
            next_try: Instant::now(),
            next_check: Instant::now(),
        };
        Recorder::spawn(None, Some(target), String::new(), opts, stats, warn)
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
        Recorder::spawn(Some(sink), None, started_utc.to_string(), opts, stats, warn)
    }

    fn spawn(
        sink: Option<Box<dyn RecordSink>>,
        target: Option<DirTarget>,
        started_utc: String,
        opts: RecorderOptions,
        stats: Arc<Stats>,
        warn: WarnFn,
    ) -> anyhow::Result<(Recorder, SampleTx)> {
        let (tx, rx) = rtrb::RingBuffer::new(opts.queue_samples.max(16));
        let stop = Arc::new(AtomicBool::new(false));
        let path = Arc::new(Mutex::new(None));
        let header_bytes = header(&opts, &started_utc).into_bytes();
        let mut w = Writer {
            sink,
            target,
            opts,
            path: path.clone(),
            rx,
            stats: stats.clone(),
            warn,
            header: header_bytes,
            chunk: Vec::with_capacity(64 * 1024),
            chunk_rows: 0,
            committed: 0,
            failing: false,
            lost_since_warn: 0,
            last_warn: None,
            dirty: false,
        };
        // The first file is opened (or its failure reported) before `start` returns.
        w.ensure_open();
        w.write_chunk();
        let flush = Duration::from_secs_f64(w.opts.flush_interval_s.clamp(0.01, 0.5));
        let sync = Duration::from_secs_f64(w.opts.sync_interval_s.max(0.1));
        let stop2 = stop.clone();
        let thread = std::thread::Builder::new()
            .name("imupose-rec".into())
            .spawn(move || w.run(&stop2, flush, sync))?;
        Ok((
            Recorder {
                stop,
                thread: Some(thread),
                path,
            },
            SampleTx { tx, stats },
        ))
    }

    /// The file being written now, when recording to a file (it changes when the file had
    /// to be started anew).
    pub fn path(&self) -> Option<PathBuf> {
        self.path.lock().ok().and_then(|p| p.clone())
    }

    /// Writes what is queued, syncs and stops the writer thread. Returns the path of the
    /// last file written.
    pub fn finish(mut self) -> Option<PathBuf> {
        self.stop_and_join();
        self.path()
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
    sink: Option<Box<dyn RecordSink>>,
    target: Option<DirTarget>,
    opts: RecorderOptions,
    path: Arc<Mutex<Option<PathBuf>>>,
    rx: rtrb::Consumer<ImuSample>,
    stats: Arc<Stats>,
    warn: WarnFn,
    /// The current file's header: written with the first chunk that reaches it, so a file
    /// never holds rows without a header.
    header: Vec<u8>,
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
            self.check_file();
            self.ensure_open();
            while let Ok(s) = self.rx.pop() {
                if self.opts.compass {
                    imupose_formats::recording::push_raw_row_mag(&mut self.chunk, &s);
                } else {
                    write_row(&mut self.chunk, &s);
                }
                self.chunk_rows += 1;
                if self.chunk.len() >= 60 * 1024 {
                    self.write_chunk();
                    last_flush = Instant::now();
                }
            }
            if self.chunk_rows > 0 && (stopping || last_flush.elapsed() >= flush) {
                self.write_chunk();
                last_flush = Instant::now();
            }
            if self.dirty && (stopping || last_sync.elapsed() >= sync) {
                if let Some(Err(e)) = self.sink.as_mut().map(|s| s.sync()) {
                    self.fault(&format!("recording: sync failed: {e}"), 0);
                }
                self.dirty = false;
                last_sync = Instant::now();
            }
            if stopping || self.rx.is_abandoned() && self.rx.is_empty() {
                if self.chunk_rows > 0 {
                    self.write_chunk();
                }
                self.write_trailer();
                if let Some(s) = self.sink.as_mut() {
                    let _ = s.sync();
                }
                break;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// With a directory target and no open file: (re)creates the directory and a file,
    /// at most every [`RETRY_INTERVAL_S`].
    fn ensure_open(&mut self) {
        let Some(t) = self.target.as_mut() else {
            return;
        };
        if self.sink.is_some() || Instant::now() < t.next_try {
            return;
        }
        t.next_try = Instant::now() + Duration::from_secs_f64(RETRY_INTERVAL_S);
        match create_file(&t.dir, self.opts.file_stem.as_deref()) {
            Ok((file, path, started)) => {
                let id = file.metadata().map(|m| file_id(&m)).unwrap_or_default();
                t.current = Some((path.clone(), id));
                t.next_check = Instant::now() + Duration::from_secs_f64(CHECK_INTERVAL_S);
                self.sink = Some(Box::new(file));
                self.committed = 0;
                let text = header(&self.opts, &started);
                index_started(&path, &text);
                self.header = text.into_bytes();
                if let Ok(mut f) = self.stats.record_file.lock() {
                    *f = Some(path.display().to_string());
                }
                if let Ok(mut p) = self.path.lock() {
                    *p = Some(path);
                }
            }
            Err(e) => {
                let msg = format!(
                    "recording: {e:#}; samples are being lost, streaming goes on (retrying every {RETRY_INTERVAL_S} s)"
                );
                self.fault(&msg, 0);
            }
        }
    }

    /// Every [`CHECK_INTERVAL_S`]: is the open file still there under its name? If it (or
    /// its directory) was deleted, what it held is gone: say so and start a new file.
    fn check_file(&mut self) {
        let Some(t) = self.target.as_mut() else {
            return;
        };
        let Some((path, id)) = &t.current else {
            return;
        };
        if Instant::now() < t.next_check {
            return;
        }
        t.next_check = Instant::now() + Duration::from_secs_f64(CHECK_INTERVAL_S);
        let same = std::fs::metadata(path).is_ok_and(|m| file_id(&m) == *id);
        if !same {
            let msg = format!(
                "recording: {} was deleted (with the samples it held); recording goes on in a new file",
                path.display()
            );
            t.current = None;
            t.next_try = Instant::now();
            self.sink = None;
            self.dirty = false;
            if let Ok(mut f) = self.stats.record_file.lock() {
                *f = None;
            }
            self.fault(&msg, 0);
            self.ensure_open();
        }
    }

    /// At the end of a recording that has rows: the line `# ended_utc: …` (what tells the
    /// archive that the session ended normally, not by a crash; docs/archive.md). Written
    /// whole or cut back.
    fn write_trailer(&mut self) {
        let Some(sink) = self.sink.as_mut() else {
            return;
        };
        if self.committed == 0 {
            return;
        }
        let line = format!(
            "# {} {}\n",
            imupose_archive::ENDED_COMMENT,
            utc_string(unix_now_s(), ':')
        );
        let mut off = 0;
        while off < line.len() {
            match sink.write(&line.as_bytes()[off..]) {
                Ok(0) => break,
                Ok(n) => off += n,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(_) => break,
            }
        }
        if off == line.len() {
            self.committed += off as u64;
            self.dirty = true;
        } else if off > 0 {
            let _ = sink.truncate(self.committed);
        }
    }

    /// Writes the chunk (behind the file's header if that is not written yet) whole, or
    /// on error cuts the sink back to the last whole line. Without a sink the rows are
    /// counted as lost.
    fn write_chunk(&mut self) {
        let rows = self.chunk_rows;
        let Some(sink) = self.sink.as_mut() else {
            if rows > 0 {
                self.stats.record_dropped.fetch_add(rows, Relaxed);
                self.lost_since_warn += rows;
            }
            self.chunk.clear();
            self.chunk_rows = 0;
            return;
        };
        let with_header = self.committed == 0;
        let parts: [&[u8]; 2] = if with_header {
            [&self.header, &self.chunk]
        } else {
            [&[], &self.chunk]
        };
        let mut written = 0u64;
        let mut result = Ok(());
        'parts: for part in parts {
            let mut off = 0;
            while off < part.len() {
                match sink.write(&part[off..]) {
                    Ok(0) => {
                        result = Err(io::Error::new(io::ErrorKind::WriteZero, "wrote 0 bytes"));
                        break 'parts;
                    }
                    Ok(n) => {
                        off += n;
                        written += n as u64;
                    }
                    Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                    Err(e) => {
                        result = Err(e);
                        break 'parts;
                    }
                }
            }
        }
        match result {
            Ok(()) => {
                self.committed += written;
                self.stats.record_written.fetch_add(rows, Relaxed);
                self.dirty = true;
                if self.failing {
                    self.failing = false;
                    let lost = self.lost_since_warn;
                    self.lost_since_warn = 0;
                    if let Ok(mut e) = self.stats.record_error.lock() {
                        *e = None;
                    }
                    let file = self
                        .path
                        .lock()
                        .ok()
                        .and_then(|p| p.clone())
                        .map(|p| format!(" in {}", p.display()))
                        .unwrap_or_default();
                    (self.warn)(&format!(
                        "recording resumed{file}; {lost} samples were lost"
                    ));
                }
            }
            Err(e) => {
                if written > 0
                    && let Err(e2) = sink.truncate(self.committed)
                {
                    tracing::error!("recording: cannot truncate after a failed write: {e2}");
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

    /// Counts a fault, records its reason for `status`, and warns on the first one of a
    /// run of faults, then at most every 10 s.
    fn fault(&mut self, msg: &str, lost: u64) {
        self.stats.record_errors.fetch_add(1, Relaxed);
        self.lost_since_warn += lost;
        if let Ok(mut e) = self.stats.record_error.lock() {
            *e = Some(msg.to_string());
        }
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
    fn a_compass_header_names_the_mag_columns_and_reads_back() {
        let opts = RecorderOptions {
            compass: true,
            ..Default::default()
        };
        let mut text = header(&opts, "x");
        assert!(
            text.ends_with(&format!("{CSV_HEADER},mag_x,mag_y,mag_z\n")),
            "{text}"
        );
        let mut buf = Vec::new();
        let with = ImuSample {
            sensor: SensorId::Tibia,
            time_s: 0.01,
            gyro: [0.1, 0.0, 0.0],
            accel: [0.0, 0.0, 9.8],
            mag: Some([20.5, -3.25, 41.0]),
        };
        imupose_formats::recording::push_raw_row_mag(&mut buf, &with);
        imupose_formats::recording::push_raw_row_mag(
            &mut buf,
            &ImuSample {
                time_s: 0.02,
                mag: None,
                ..with
            },
        );
        for sensor in [SensorId::Thigh, SensorId::Back] {
            imupose_formats::recording::push_raw_row_mag(&mut buf, &ImuSample { sensor, ..with });
        }
        text.push_str(std::str::from_utf8(&buf).unwrap());
        let dir = imupose_testkit::temp_dir("recorder-compass");
        let p = dir.path().join("r.csv");
        std::fs::write(&p, text).unwrap();
        let rec = imupose_formats::recording::Recording::read_csv(&p).unwrap();
        let tibia = |t: f64| {
            rec.samples
                .iter()
                .find(|s| s.sensor == SensorId::Tibia && (s.time_s - t).abs() < 1e-9)
                .unwrap()
                .mag
        };
        assert_eq!(tibia(0.01), Some([20.5, -3.25, 41.0]));
        assert_eq!(tibia(0.02), None);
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
            mag: None,
        }
    }

    /// A fresh directory path (not created) inside a temporary directory that lives as
    /// long as the first element.
    fn test_dir(name: &str) -> (imupose_testkit::TestDir, PathBuf) {
        let t = imupose_testkit::temp_dir("recorder");
        let d = t.join(name);
        (t, d)
    }

    /// Polls `f` every 5 ms until it holds or 10 s pass.
    fn wait_for(what: &str, mut f: impl FnMut() -> bool) {
        let t = Instant::now();
        while !f() {
            assert!(
                t.elapsed() < Duration::from_secs(10),
                "timed out waiting for {what}"
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    type Warnings = Arc<Mutex<Vec<String>>>;

    fn collector() -> (Warnings, WarnFn) {
        let w = Arc::new(Mutex::new(Vec::new()));
        let w2 = w.clone();
        (
            w,
            Box::new(move |m: &str| w2.lock().unwrap().push(m.to_string())),
        )
    }

    fn warned(w: &Warnings, needle: &str) -> bool {
        w.lock().unwrap().iter().any(|m| m.contains(needle))
    }

    fn csv_files(dir: &Path) -> Vec<PathBuf> {
        let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
            .map(|r| r.filter_map(|e| e.ok().map(|e| e.path())).collect())
            .unwrap_or_default();
        v.retain(|p| p.extension().is_some_and(|e| e == "csv"));
        v.sort();
        v
    }

    fn data_rows(text: &str) -> usize {
        text.lines()
            .filter(|l| !l.starts_with('#') && !l.starts_with("time_s"))
            .count()
    }

    #[test]
    fn unwritable_directory_is_retried_until_it_can_be_written() {
        // A directory under a regular file cannot be created (ENOTDIR), even by root.
        let (_t, base) = test_dir("unwritable");
        std::fs::create_dir_all(&base).unwrap();
        let blocker = base.join("blocker");
        std::fs::write(&blocker, "not a directory").unwrap();
        let dir = blocker.join("recordings");
        let (warnings, warn) = collector();
        let stats = Arc::new(Stats::new());
        let opts = RecorderOptions {
            flush_interval_s: 0.01,
            ..Default::default()
        };
        let (rec, mut tx) = Recorder::start(&dir, opts, stats.clone(), warn).unwrap();
        assert!(rec.path().is_none());
        assert!(warned(&warnings, "cannot create recording directory"));
        assert!(
            stats
                .record_error
                .lock()
                .unwrap()
                .as_deref()
                .is_some_and(|e| e.contains("cannot create recording directory")),
            "status says why"
        );
        for i in 0..30 {
            assert!(tx.push(&sample(i)));
        }
        wait_for("the samples to be counted as lost", || {
            stats.record_dropped.load(Relaxed) == 30
        });
        // The directory becomes possible: recording resumes by itself.
        std::fs::remove_file(&blocker).unwrap();
        wait_for("a recording file", || rec.path().is_some());
        for i in 30..60 {
            assert!(tx.push(&sample(i)));
        }
        wait_for("the resumed warning", || {
            warned(&warnings, "recording resumed")
        });
        let path = rec.finish().unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.starts_with("# imupose recording"), "{text}");
        assert_eq!(data_rows(&text), 30);
        assert!(stats.record_error.lock().unwrap().is_none());
        assert_eq!(stats.record_written.load(Relaxed), 30);
        let _ = std::fs::remove_dir_all(&base);
    }

    #[test]
    fn deleted_directory_starts_a_new_file() {
        let (_t, dir) = test_dir("deleted");
        let (warnings, warn) = collector();
        let stats = Arc::new(Stats::new());
        let opts = RecorderOptions {
            flush_interval_s: 0.01,
            ..Default::default()
        };
        let (rec, mut tx) = Recorder::start(&dir, opts, stats.clone(), warn).unwrap();
        let first = rec.path().unwrap();
        for i in 0..20 {
            tx.push(&sample(i));
        }
        wait_for("20 rows written", || {
            stats.record_written.load(Relaxed) == 20
        });
        std::fs::remove_dir_all(&dir).unwrap();
        wait_for("the deletion to be noticed", || {
            warned(&warnings, "was deleted")
        });
        wait_for("a new file", || !csv_files(&dir).is_empty());
        for i in 20..50 {
            tx.push(&sample(i));
        }
        let path = rec.finish().unwrap();
        assert_eq!(csv_files(&dir), vec![path.clone()]);
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.starts_with("# imupose recording"), "{text}");
        assert_eq!(data_rows(&text), 30, "the rows after the deletion are kept");
        // the last row, then the trailer that tells the archive the session ended normally
        let (rows, trailer) = text.rsplit_once("# ended_utc: ").expect("the trailer");
        assert!(
            rows.ends_with("0.147000,thigh,0.100000,0.200000,0.300000,0.00000,9.81000,0.00000\n")
        );
        assert!(
            trailer.len() == 21 && trailer.ends_with("Z\n"),
            "{trailer:?}"
        );
        assert!(warned(&warnings, &first.display().to_string()));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn header_is_written_before_rows_after_a_full_disk_at_start() {
        let data = Arc::new(Mutex::new(Vec::new()));
        let room = Arc::new(Mutex::new(0usize));
        let (warnings, warn) = collector();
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
            warn,
        )
        .unwrap();
        assert!(warned(&warnings, "disk full"));
        for i in 0..10 {
            tx.push(&sample(i));
        }
        wait_for("10 samples lost", || {
            stats.record_dropped.load(Relaxed) == 10
        });
        *room.lock().unwrap() = 1 << 20;
        for i in 10..20 {
            tx.push(&sample(i));
        }
        wait_for("resumed", || {
            warned(&warnings, "resumed; 10 samples were lost")
        });
        drop(rec);
        let text = String::from_utf8(data.lock().unwrap().clone()).unwrap();
        assert!(text.starts_with("# imupose recording"), "{text}");
        assert!(
            text.contains(&format!("\n{CSV_HEADER}\n0.030000,thigh,")),
            "{text}"
        );
        assert_eq!(data_rows(&text), 10);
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
            if i % 20 == 19 {
                // Chunks of 20 rows: wait until the writer has dealt with this one.
                wait_for("the chunk to be written or lost", || {
                    stats.record_written.load(Relaxed) + stats.record_dropped.load(Relaxed)
                        == i as u64 + 1
                });
            }
        }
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
        wait_for("the last rows", || {
            stats.record_written.load(Relaxed) + stats.record_dropped.load(Relaxed) == 260
        });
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
        let (_t, dir) = test_dir("parseable");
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
