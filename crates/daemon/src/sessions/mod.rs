//! Patient sessions in a running daemon (`POST /api/session`, docs/dashboard.md) and the
//! guided calibration protocol (`POST /api/calibration`).
//!
//! A new session is validated completely first (a bad request changes nothing); then a
//! new recording file begins (named by the session id, which holds the UTC start time),
//! and the estimator thread is sent a [`Control::Restart`] carrying the new estimator
//! and the new recording queue. It swaps them between two batches and marks the frames
//! that follow as a new session, so that every client gets a new `hello` (with the
//! session id) right before the first of them. The old recording is then closed and
//! [`session_ended`] is called: the place where the end-of-session report plugs in.
//!
//! Modules: [`control`] (the estimator thread's side: [`Control`] over a wait-free ring,
//! applied between two batches), [`api`] (the JSON of `/api/session`: parsing a request,
//! starting a session, showing the current one), [`guided`] (the guided calibration,
//! `/api/calibration`) and [`ended`] (what happens when a session ends: its squat report).

pub mod api;
pub mod control;
pub mod ended;
pub mod guided;

pub use api::parse_session_request;
pub use control::{Control, ControlRx, apply_controls};
pub use ended::{EndedSession, session_ended, session_report};
pub use guided::CAL_STILL_S;

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicU32;
use std::sync::{Arc, Mutex, OnceLock};
use std::time::{SystemTime, UNIX_EPOCH};

use crate::config::Config;
use crate::publish::{HelloInfo, Warner};
use crate::recorder::{Recorder, RecorderOptions, utc_string};
use crate::stats::Stats;
use api::toml_to_json;
use guided::CalRun;

struct Current {
    id: String,
    started_unix_s: u64,
    session_text: String,
    body: serde_json::Value,
    leg: String,
    recorder: Option<Recorder>,
    recording: Option<PathBuf>,
    calibration: Option<PathBuf>,
    source: &'static str,
}

/// The daemon's patient-session control, shared with the HTTP server.
pub struct Sessions {
    config: Config,
    stats: Arc<Stats>,
    warner: OnceLock<Warner>,
    control: Mutex<rtrb::Producer<Control>>,
    hello: Arc<Mutex<HelloInfo>>,
    current: Mutex<Current>,
    counter: AtomicU32,
    starting: tokio::sync::Mutex<()>,
    cal: Mutex<CalRun>,
    cal_recorder: Mutex<Option<Recorder>>,
}

fn now_unix() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0)
}

impl Sessions {
    /// The control of a daemon whose first session comes from its config (`leg`, the
    /// session file's text, the recorder already started). Returns it and the receiving
    /// end of the estimator thread's control channel.
    pub fn new(
        config: &Config,
        stats: Arc<Stats>,
        leg: &str,
        session_text: &str,
        recorder: Option<Recorder>,
    ) -> (Arc<Sessions>, ControlRx) {
        let (tx, rx) = rtrb::RingBuffer::new(1);
        let now = now_unix();
        let id = format!("S1-{}", utc_string(now, '-'));
        let recording = recorder.as_ref().and_then(|r| r.path());
        let s = Sessions {
            config: config.clone(),
            stats,
            warner: OnceLock::new(),
            control: Mutex::new(tx),
            hello: Arc::new(Mutex::new(HelloInfo {
                leg: leg.to_string(),
                session: Some(id.clone()),
            })),
            current: Mutex::new(Current {
                id,
                started_unix_s: now,
                session_text: session_text.to_string(),
                body: toml_to_json(session_text),
                leg: leg.to_string(),
                recorder,
                recording,
                calibration: config.calibration.clone(),
                source: "config",
            }),
            counter: AtomicU32::new(1),
            starting: tokio::sync::Mutex::new(()),
            cal: Mutex::new(CalRun::idle()),
            cal_recorder: Mutex::new(None),
        };
        (Arc::new(s), rx)
    }

    /// The current session's id (`S<n>-<UTC>`), `None` if its lock is poisoned.
    pub fn current_id(&self) -> Option<String> {
        self.current.lock().ok().map(|c| c.id.clone())
    }

    /// Takes over the first session's recorder (started by the daemon).
    pub fn adopt_recorder(&self, r: Recorder) {
        if let Ok(mut c) = self.current.lock() {
            c.recording = r.path();
            c.recorder = Some(r);
        }
    }

    /// The current session's recording file.
    pub fn recording_path(&self) -> Option<PathBuf> {
        self.current.lock().ok()?.recording.clone()
    }

    /// Sets the stream's warning handle (known once the stream is up).
    pub fn set_warner(&self, w: Warner) {
        let _ = self.warner.set(w);
    }

    /// The `hello` contents, shared with the stream.
    pub fn hello_info(&self) -> Arc<Mutex<HelloInfo>> {
        self.hello.clone()
    }

    fn resolve(&self, p: &str) -> PathBuf {
        let p = Path::new(p);
        if p.is_absolute() {
            p.to_path_buf()
        } else {
            self.config.path.parent().unwrap_or(Path::new(".")).join(p)
        }
    }

    fn recorder_options(&self, stem: String, comments: Vec<String>, text: &str) -> RecorderOptions {
        RecorderOptions {
            flush_interval_s: self.config.record.flush_interval_s,
            sync_interval_s: self.config.record.sync_interval_s,
            queue_samples: self.config.record.queue_samples,
            comments,
            session_text: Some(text.to_string()),
            file_stem: Some(stem),
            compass: self.config.source.is_hardware(),
        }
    }

    fn warn(&self, m: &str) {
        tracing::warn!("{m}");
        if let Some(w) = self.warner.get() {
            w.warn(m);
        }
    }

    /// Ends the current session (daemon shutdown): closes its recording, calls
    /// [`session_ended`].
    pub fn end_current(&self) -> Option<PathBuf> {
        let old = {
            let mut c = self.current.lock().ok()?;
            let r = c.recorder.take();
            Current {
                recorder: r,
                id: c.id.clone(),
                started_unix_s: c.started_unix_s,
                session_text: c.session_text.clone(),
                body: serde_json::Value::Null,
                leg: c.leg.clone(),
                recording: c.recording.clone(),
                calibration: c.calibration.clone(),
                source: c.source,
            }
        };
        if let Ok(mut r) = self.cal_recorder.lock()
            && let Some(r) = r.take()
        {
            r.finish();
        }
        end(old)
    }
}

fn end(mut old: Current) -> Option<PathBuf> {
    let path = old
        .recorder
        .take()
        .and_then(Recorder::finish)
        .or(old.recording.clone());
    session_ended(&EndedSession {
        id: old.id,
        session_text: old.session_text,
        recording: path.clone(),
        calibration: old.calibration,
        started_unix_s: old.started_unix_s,
        ended_unix_s: now_unix(),
    });
    path
}
