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

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU32, Ordering::Relaxed};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use imupose_pipeline::types::{ImuSample, SensorId};

use crate::Estimator;
use crate::config::Config;
use crate::publish::{FramePublisher, HelloInfo, Warner};
use crate::recorder::{Recorder, RecorderOptions, SampleTx, utc_string};
use crate::stats::Stats;
use imupose_formats::recording::Recording;
use imupose_formats::session::Session;

/// A message to the estimator thread, applied between two batches.
pub enum Control {
    /// Run a new session: this estimator from now on, this recording queue (the old one is
    /// sent back through `done` once no sample goes to it any more).
    Restart {
        /// The new session's estimator.
        estimator: Box<dyn Estimator + Send>,
        /// The new recording queue, `None` when not recording.
        recorder: Option<SampleTx>,
        /// Answered once swapped.
        done: tokio::sync::oneshot::Sender<()>,
    },
    /// Also copy every sample into this queue (the calibration recording), or stop.
    Tap(Option<SampleTx>),
}

/// Applies what the control channel holds (the estimator thread calls this once per
/// batch; `try_recv` neither blocks nor allocates when the channel is empty).
pub fn apply_controls(
    rx: &std::sync::mpsc::Receiver<Control>,
    est: &mut Box<dyn Estimator + Send>,
    rec: &mut Option<SampleTx>,
    tap: &mut Option<SampleTx>,
    publ: &mut FramePublisher,
) {
    while let Ok(c) = rx.try_recv() {
        match c {
            Control::Restart {
                estimator,
                recorder,
                done,
            } => {
                *est = estimator;
                *rec = recorder;
                publ.new_session();
                let _ = done.send(());
            }
            Control::Tap(t) => *tap = t,
        }
    }
}

/// What [`session_ended`] is told about a session that ended.
#[derive(Clone, Debug)]
pub struct EndedSession {
    /// Session id (`S2-2026-12-16T18-55-00Z`).
    pub id: String,
    /// The session file's text (TOML, contract §3).
    pub session_text: String,
    /// The raw recording of the session, when recording.
    pub recording: Option<PathBuf>,
    /// The calibration recording the session used, if any.
    pub calibration: Option<PathBuf>,
    /// Start and end, Unix seconds.
    pub started_unix_s: u64,
    /// End, Unix seconds.
    pub ended_unix_s: u64,
}

/// Called (on a blocking worker, never on the estimator thread) when a session ends:
/// replaced by a new one, or at daemon shutdown. With a recording, it writes the session's
/// squat report (`imupose report`, docs/report.md) beside it, in `<recording>-report/`:
/// the recording is estimated again offline with `imupose replay`'s default recipe (the
/// same angles a clinician gets from `replay` of that file). A session too short for a
/// repetition, or an unreadable file, gives a warning, never an error of the daemon.
pub fn session_ended(s: &EndedSession) {
    tracing::info!(
        "session {} ended after {} s{}",
        s.id,
        s.ended_unix_s.saturating_sub(s.started_unix_s),
        s.recording
            .as_ref()
            .map(|p| format!(" (recording {})", p.display()))
            .unwrap_or_default()
    );
    if let Some(rec) = &s.recording {
        match session_report(s, rec) {
            Ok(dir) => tracing::info!("session {}: report in {}", s.id, dir.display()),
            Err(e) => tracing::warn!("session {}: no report: {e:#}", s.id),
        }
    }
}

/// The end-of-session report of [`session_ended`]; returns its directory.
pub fn session_report(s: &EndedSession, recording: &Path) -> anyhow::Result<PathBuf> {
    use anyhow::Context as _;
    let session = Session::parse(&s.session_text, recording)?;
    let rec = Recording::read_csv(recording)?;
    let cal = match &s.calibration {
        Some(p) => Some(imupose_offline::replay::run_calibration(
            &session,
            &Recording::read_csv(p)?,
            p,
        )?),
        None => None,
    };
    let recipe = imupose_offline::replay::recipe(
        &session,
        cal.as_ref(),
        &imupose_pipeline::RecipeOptions::default(),
    );
    let angles = imupose_offline::replay::estimate_recipe(&recipe, &rec.samples);
    let stem = recording
        .file_stem()
        .map(|x| x.to_string_lossy().into_owned())
        .unwrap_or_else(|| s.id.clone());
    let dir = recording.with_file_name(format!("{stem}-report"));
    let mut meta = imupose_offline::report::ReportMeta::from_session(&session);
    meta.session_id = Some(s.id.clone());
    meta.date = Some(utc_string(s.started_unix_s, ':'));
    imupose_offline::report::write_report_with(&angles, &meta, &dir)
        .with_context(|| format!("{}", dir.display()))?;
    Ok(dir)
}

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

/// State of the guided calibration run.
#[derive(Clone, Debug, Default)]
struct CalRun {
    /// `idle`, `table`, `body`, `standing`, `done`, `failed`.
    phase: String,
    body_mark_s: Option<f64>,
    standing_mark_s: Option<f64>,
    file: Option<PathBuf>,
    message: String,
    last: Option<PathBuf>,
}

/// Still time, s, wanted on the table and in quiet standing before a step is shown done.
pub const CAL_STILL_S: f64 = 2.0;

/// The daemon's patient-session control, shared with the HTTP server.
pub struct Sessions {
    config: Config,
    stats: Arc<Stats>,
    warner: OnceLock<Warner>,
    control: Mutex<std::sync::mpsc::SyncSender<Control>>,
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

fn json_numbers_as_floats(v: serde_json::Value) -> serde_json::Value {
    use serde_json::Value;
    match v {
        Value::Number(n) => n
            .as_f64()
            .and_then(serde_json::Number::from_f64)
            .map_or(Value::Null, Value::Number),
        Value::Array(a) => Value::Array(a.into_iter().map(json_numbers_as_floats).collect()),
        Value::Object(o) => Value::Object(
            o.into_iter()
                .map(|(k, v)| (k, json_numbers_as_floats(v)))
                .collect(),
        ),
        other => other,
    }
}

/// A session request: the session file of contract §3 as JSON, plus an optional
/// `calibration.recording` (a path on the daemon's machine, relative to the config
/// file, or `"last"`: the last guided calibration run). Returns the session, its TOML
/// text and the calibration reference. Pure (no file is read).
pub fn parse_session_request(body: &[u8]) -> Result<(Session, String, Option<String>), String> {
    let mut v: serde_json::Value =
        serde_json::from_slice(body).map_err(|e| format!("body is not JSON: {e}"))?;
    let obj = v
        .as_object_mut()
        .ok_or("body must be a JSON object like {\"subject\":{\"height\":1.7}}")?;
    let mut calib = None;
    if let Some(c) = obj.get_mut("calibration").and_then(|c| c.as_object_mut())
        && let Some(r) = c.remove("recording")
    {
        calib = Some(
            r.as_str()
                .ok_or("calibration.recording must be a string (a path or \"last\")")?
                .to_string(),
        );
    }
    let v = json_numbers_as_floats(v);
    let t = toml::Value::try_from(&v).map_err(|e| format!("body cannot be a session file: {e}"))?;
    let text = toml::to_string(&t).map_err(|e| format!("body cannot be a session file: {e}"))?;
    let session = Session::parse(&text, Path::new("session"))
        .map_err(|e| format!("{e:#}").replace('\n', " "))?;
    Ok((session, text, calib))
}

fn toml_to_json(text: &str) -> serde_json::Value {
    toml::from_str::<toml::Value>(text)
        .ok()
        .and_then(|t| serde_json::to_value(t).ok())
        .unwrap_or(serde_json::Value::Null)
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
    ) -> (Arc<Sessions>, std::sync::mpsc::Receiver<Control>) {
        let (tx, rx) = std::sync::mpsc::sync_channel(1);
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
            cal: Mutex::new(CalRun {
                phase: "idle".into(),
                ..Default::default()
            }),
            cal_recorder: Mutex::new(None),
        };
        (Arc::new(s), rx)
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

    /// `GET /api/session`: the current session.
    pub fn current_json(&self) -> Vec<u8> {
        let c = self.current.lock().expect("session lock");
        let mut v = serde_json::to_vec(&serde_json::json!({
            "id": c.id,
            "started_utc": utc_string(c.started_unix_s, ':'),
            "source": c.source,
            "leg": c.leg,
            "session": c.body,
            "recording": c.recording.as_ref().map(|p| p.display().to_string()),
            "calibration": c.calibration.as_ref().map(|p| p.display().to_string()),
        }))
        .unwrap_or_default();
        v.push(b'\n');
        v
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
        }
    }

    fn warn(&self, m: &str) {
        tracing::warn!("{m}");
        if let Some(w) = self.warner.get() {
            w.warn(m);
        }
    }

    /// `POST /api/session`: starts a new session. `Err((status, one-line reason))` for a
    /// bad request (nothing changed).
    pub async fn start_session(self: &Arc<Self>, body: &[u8]) -> Result<Vec<u8>, (u16, String)> {
        let Ok(_guard) = self.starting.try_lock() else {
            return Err((409, "another session is being started".into()));
        };
        let (session, text, calib) = parse_session_request(body).map_err(|e| (400, e))?;
        let calib_path = match calib.as_deref() {
            None => None,
            Some("last") => Some(
                self.cal
                    .lock()
                    .ok()
                    .and_then(|c| c.last.clone())
                    .ok_or((409, "no guided calibration has succeeded yet".to_string()))?,
            ),
            Some(p) => Some(self.resolve(p)),
        };
        let tuning = self.config.tuning.clone();
        let cp = calib_path.clone();
        let sess = session.clone();
        let built = tokio::task::spawn_blocking(move || {
            let cal = match &cp {
                Some(p) => Some(
                    Recording::read_csv(p).map_err(|e| format!("calibration.recording: {e:#}"))?,
                ),
                None => None,
            };
            imupose_offline::replay::build_pipeline(&sess, cal.as_ref(), tuning.as_deref())
                .map_err(|e| format!("cannot build the estimator: {e:#}"))
        })
        .await
        .map_err(|e| (500, format!("estimator build failed: {e}")))?
        .map_err(|e| (422, e.replace('\n', " ")))?;

        // Valid: from here on the session changes.
        let n = self.counter.fetch_add(1, Relaxed) + 1;
        let now = now_unix();
        let id = format!("S{n}-{}", utc_string(now, '-'));
        let leg = session.side.name().to_string();
        let (recorder, tx) = if self.config.record.enabled {
            let opts = self.recorder_options(
                id.clone(),
                vec![
                    format!("session id: {id} (POST /api/session)"),
                    format!(
                        "calibration: {}",
                        calib_path
                            .as_ref()
                            .map_or("none".to_string(), |p| p.display().to_string())
                    ),
                    "clock: time_s is the session clock (host monotonic seconds for live sensors)"
                        .into(),
                ],
                &text,
            );
            let w = self.warner.get().cloned();
            let warn = Box::new(move |m: &str| {
                tracing::warn!("{m}");
                if let Some(w) = &w {
                    w.warn(m);
                }
            });
            match Recorder::start(&self.config.record.dir, opts, self.stats.clone(), warn) {
                Ok((r, tx)) => (Some(r), Some(tx)),
                Err(e) => {
                    self.warn(&format!("session {id}: recording disabled: {e:#}"));
                    (None, None)
                }
            }
        } else {
            (None, None)
        };
        let recording = recorder.as_ref().and_then(|r| r.path());
        if let Ok(mut h) = self.hello.lock() {
            *h = HelloInfo {
                leg: leg.clone(),
                session: Some(id.clone()),
            };
        }
        let (done_tx, done_rx) = tokio::sync::oneshot::channel();
        self.send_control(Control::Restart {
            estimator: Box::new(built),
            recorder: tx,
            done: done_tx,
        })
        .await?;
        // The estimator thread swaps between two batches (≤ ~20 ms); a stalled source can
        // delay it: the old recording then stays open until it does.
        let swapped = tokio::time::timeout(Duration::from_secs(5), done_rx)
            .await
            .is_ok();
        let old = {
            let mut c = self.current.lock().expect("session lock");
            std::mem::replace(
                &mut *c,
                Current {
                    id: id.clone(),
                    started_unix_s: now,
                    session_text: text.clone(),
                    body: toml_to_json(&text),
                    leg,
                    recorder,
                    recording,
                    calibration: calib_path,
                    source: "api",
                },
            )
        };
        if !swapped {
            self.warn(&format!(
                "session {id}: the estimator has not switched yet (no samples?)"
            ));
        }
        tracing::info!("session {id} started");
        let _ = tokio::task::spawn_blocking(move || end(old)).await;
        Ok(self.current_json())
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

    // -----------------------------------------------------------------------------------
    // Guided calibration.

    /// `GET /api/calibration`: the run's state, with each step's.
    pub fn calibration_json(&self) -> Vec<u8> {
        let c = self.cal.lock().map(|c| c.clone()).unwrap_or_default();
        let samples = c
            .file
            .as_ref()
            .and_then(|f| Recording::read_csv(f).ok())
            .map(|r| r.samples)
            .unwrap_or_default();
        let still = |from: Option<f64>| -> Vec<serde_json::Value> {
            SensorId::ALL
                .iter()
                .map(|id| {
                    let t0 = from.unwrap_or(f64::NEG_INFINITY);
                    let s: Vec<ImuSample> = samples
                        .iter()
                        .filter(|s| s.sensor == *id && s.time_s >= t0)
                        .copied()
                        .collect();
                    let refs: Vec<&ImuSample> = s.iter().collect();
                    let (_, secs) = imupose_model::calibration::still_prefix(&refs);
                    serde_json::json!({"sensor": id.name(), "samples": s.len(), "still_s": (secs * 100.0).round() / 100.0})
                })
                .collect()
        };
        let t_first = samples.first().map(|s| s.time_s);
        let duration_s = match (t_first, samples.last()) {
            (Some(a), Some(b)) => ((b.time_s - a) * 100.0).round() / 100.0,
            _ => 0.0,
        };
        let ok = |v: &[serde_json::Value]| {
            v.iter()
                .all(|x| x["still_s"].as_f64().unwrap_or(0.0) >= CAL_STILL_S)
        };
        let table = if c.phase == "idle" {
            vec![]
        } else {
            still(t_first)
        };
        let standing = c
            .standing_mark_s
            .map(|m| still(Some(m)))
            .unwrap_or_default();
        let step = |name: &str, order: usize, done: bool| {
            let phases = ["table", "body", "standing"];
            let cur = phases.iter().position(|p| *p == c.phase);
            let state = match (c.phase.as_str(), cur) {
                ("done", _) => "done",
                ("failed", _) => "failed",
                (_, Some(i)) if i > order => "done",
                (_, Some(i)) if i == order => {
                    if done {
                        "ready"
                    } else {
                        "in progress"
                    }
                }
                _ => "pending",
            };
            serde_json::json!({"step": name, "state": state})
        };
        let mut v = serde_json::to_vec(&serde_json::json!({
            "phase": c.phase,
            "message": c.message,
            "file": c.file.as_ref().map(|p| p.display().to_string()),
            "last": c.last.as_ref().map(|p| p.display().to_string()),
            "need_still_s": CAL_STILL_S,
            "duration_s": duration_s,
            "steps": [
                step("table", 0, ok(&table)),
                step("body", 1, true),
                step("standing", 2, ok(&standing)),
            ],
            "table": table,
            "standing": standing,
        }))
        .unwrap_or_default();
        v.push(b'\n');
        v
    }

    /// `POST /api/calibration` with `{"action": A}`: `begin` (sensors lie still on the
    /// table; a calibration recording starts), `body` (they are being put on the body),
    /// `standing` (the subject stands still), `finish` (the protocol runs on the
    /// recording; on success `calibration.recording = "last"` uses it), `cancel`.
    pub async fn calibration_action(
        self: &Arc<Self>,
        body: &[u8],
    ) -> Result<Vec<u8>, (u16, String)> {
        let v: serde_json::Value =
            serde_json::from_slice(body).map_err(|e| (400, format!("body is not JSON: {e}")))?;
        let action = v["action"]
            .as_str()
            .ok_or((
                400,
                "expected {\"action\": \"begin|body|standing|finish|cancel\"}".to_string(),
            ))?
            .to_string();
        let phase = self.cal.lock().map(|c| c.phase.clone()).unwrap_or_default();
        let me = self.clone();
        let t_session = tokio::task::spawn_blocking(move || me.latest_sample_time())
            .await
            .ok()
            .flatten();
        match (action.as_str(), phase.as_str()) {
            ("begin", "idle" | "done" | "failed") => {
                let n = self.counter.load(Relaxed);
                let stem = format!("calibration-S{}-{}", n + 1, utc_string(now_unix(), '-'));
                let text = self
                    .current
                    .lock()
                    .map(|c| c.session_text.clone())
                    .unwrap_or_default();
                let opts = self.recorder_options(
                    stem,
                    vec!["guided calibration protocol run (POST /api/calibration)".into()],
                    &text,
                );
                let mut dir = self.config.record.dir.clone();
                if std::fs::create_dir_all(&dir).is_err() {
                    dir = std::env::temp_dir().join("imupose-calibration");
                }
                let w = self.warner.get().cloned();
                let warn = Box::new(move |m: &str| {
                    tracing::warn!("{m}");
                    if let Some(w) = &w {
                        w.warn(m);
                    }
                });
                let (r, tx) =
                    Recorder::start(&dir, opts, self.stats.clone(), warn).map_err(|e| {
                        (
                            500,
                            format!("cannot start the calibration recording: {e:#}"),
                        )
                    })?;
                let file = r.path();
                self.send_control(Control::Tap(Some(tx))).await?;
                if let Ok(mut old) = self.cal_recorder.lock()
                    && let Some(o) = old.replace(r)
                {
                    o.finish();
                }
                let mut c = self.cal.lock().expect("cal lock");
                let last = c.last.clone();
                *c = CalRun {
                    phase: "table".into(),
                    file,
                    message: "keep the three sensors still on the table".into(),
                    last,
                    ..Default::default()
                };
            }
            ("body", "table") => {
                let mut c = self.cal.lock().expect("cal lock");
                c.phase = "body".into();
                c.body_mark_s = t_session;
                c.message = "put the sensors on the body (tibia, thigh, sacrum)".into();
            }
            ("standing", "body") => {
                let mut c = self.cal.lock().expect("cal lock");
                c.phase = "standing".into();
                c.standing_mark_s = t_session;
                c.message = "the subject stands still".into();
            }
            ("finish", "standing") => {
                self.send_control(Control::Tap(None)).await?;
                let rec = self.cal_recorder.lock().ok().and_then(|mut r| r.take());
                let file = tokio::task::spawn_blocking(move || rec.and_then(Recorder::finish))
                    .await
                    .ok()
                    .flatten();
                let text = self
                    .current
                    .lock()
                    .map(|c| c.session_text.clone())
                    .unwrap_or_default();
                let f2 = file.clone();
                let result = tokio::task::spawn_blocking(move || -> Result<String, String> {
                    let f = f2.ok_or("no calibration recording was written")?;
                    let rec = Recording::read_csv(&f).map_err(|e| format!("{e:#}"))?;
                    let session = Session::parse(&text, Path::new("session"))
                        .map_err(|e| format!("{e:#}"))?;
                    let cal = imupose_offline::replay::run_calibration(&session, &rec, &f)
                        .map_err(|e| format!("{e:#}"))?;
                    Ok(format!(
                        "calibrated: table phases {:.1} / {:.1} / {:.1} s (tibia / thigh / back)",
                        cal[0].table_s, cal[1].table_s, cal[2].table_s
                    ))
                })
                .await
                .map_err(|e| (500, e.to_string()))?;
                let mut c = self.cal.lock().expect("cal lock");
                match result {
                    Ok(m) => {
                        c.phase = "done".into();
                        c.message = m;
                        c.last = file;
                    }
                    Err(e) => {
                        c.phase = "failed".into();
                        c.message = e.replace('\n', " ");
                    }
                }
            }
            ("cancel", _) => {
                self.send_control(Control::Tap(None)).await?;
                if let Some(r) = self.cal_recorder.lock().ok().and_then(|mut r| r.take()) {
                    let _ = tokio::task::spawn_blocking(move || r.finish()).await;
                }
                let mut c = self.cal.lock().expect("cal lock");
                c.phase = "idle".into();
                c.message = "cancelled".into();
            }
            (a, p) => {
                return Err((
                    409,
                    format!("calibration: `{a}` is not possible now (step `{p}`)"),
                ));
            }
        }
        let me = self.clone();
        tokio::task::spawn_blocking(move || me.calibration_json())
            .await
            .map_err(|e| (500, e.to_string()))
    }

    fn latest_sample_time(&self) -> Option<f64> {
        // Samples carry the session clock; the calibration steps are marked on it by
        // reading the calibration recording's newest time.
        let f = self.cal.lock().ok()?.file.clone()?;
        let r = Recording::read_csv(&f).ok()?;
        r.samples.last().map(|s| s.time_s)
    }

    async fn send_control(&self, c: Control) -> Result<(), (u16, String)> {
        let mut c = c;
        let deadline = tokio::time::Instant::now() + Duration::from_secs(2);
        loop {
            let r = self
                .control
                .lock()
                .map_err(|_| (500, "control channel poisoned".to_string()))?
                .try_send(c);
            match r {
                Ok(()) => return Ok(()),
                Err(std::sync::mpsc::TrySendError::Full(back)) => {
                    if tokio::time::Instant::now() > deadline {
                        return Err((503, "the estimator thread is busy".into()));
                    }
                    c = back;
                    tokio::time::sleep(Duration::from_millis(5)).await;
                }
                Err(std::sync::mpsc::TrySendError::Disconnected(_)) => {
                    return Err((503, "the estimator thread has stopped".into()));
                }
            }
        }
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

#[cfg(test)]
mod tests {

    #[test]
    fn an_ended_session_leaves_its_squat_report_beside_its_recording() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/demo");
        let dir = std::env::temp_dir().join(format!(
            "imupose-session-report-{}-{}",
            std::process::id(),
            line!()
        ));
        std::fs::create_dir_all(&dir).unwrap();
        let rec = dir.join("S7-2026-12-16T10-00-00Z.csv");
        std::fs::copy(root.join("recording.csv"), &rec).unwrap();
        let ended = EndedSession {
            id: "S7-2026-12-16T10-00-00Z".into(),
            session_text: std::fs::read_to_string(root.join("session.toml")).unwrap(),
            recording: Some(rec.clone()),
            calibration: Some(root.join("calibration.csv")),
            started_unix_s: 1_797_242_400,
            ended_unix_s: 1_797_242_423,
        };
        let out = session_report(&ended, &rec).unwrap();
        assert_eq!(out, dir.join("S7-2026-12-16T10-00-00Z-report"));
        let reps = std::fs::read_to_string(out.join("reps.csv")).unwrap();
        assert!(reps.starts_with("rep,start_s,end_s,peak_knee_flexion_deg"));
        assert!(
            reps.lines().count() >= 2,
            "the demo's squats are found: {reps}"
        );
        let html = std::fs::read_to_string(out.join("report.html")).unwrap();
        assert!(html.contains("S7-2026-12-16T10-00-00Z"));
        // a recording too short for a squat: a clear error, no report, no panic
        let short = dir.join("short.csv");
        let text = std::fs::read_to_string(&rec).unwrap();
        std::fs::write(
            &short,
            text.lines().take(40).collect::<Vec<_>>().join("\n") + "\n",
        )
        .unwrap();
        assert!(session_report(&ended, &short).is_err());
        session_ended(&EndedSession {
            recording: Some(short),
            ..ended
        });
        let _ = std::fs::remove_dir_all(&dir);
    }
    use super::*;

    #[test]
    fn session_requests() {
        let (s, text, cal) =
            parse_session_request(br#"{"subject":{"height":1.6,"sex":"female","leg":"left"}}"#)
                .unwrap();
        assert_eq!(s.height, 1.6);
        assert_eq!(s.side.name(), "left");
        assert!(text.contains("[subject]"), "{text}");
        assert!(cal.is_none());
        // Integers are metres too; a calibration recording reference is taken out.
        let (s, _, cal) = parse_session_request(
            br#"{"subject":{"height":2},"calibration":{"recording":"last","table_orientation":[1,0,0,0]}}"#,
        )
        .unwrap();
        assert_eq!(s.height, 2.0);
        assert_eq!(cal.as_deref(), Some("last"));
        for bad in [
            &br#"{"subject":{"height":9}}"#[..],
            br#"{"subject":{}}"#,
            br#"{"subject":{"height":1.7,"colour":"red"}}"#,
            br#"{"subject":{"height":1.7,"leg":"middle"}}"#,
            br#"[1,2]"#,
            b"not json",
            br#"{"subject":{"height":null}}"#,
            br#"{"sensors":{"tibia":{"orientation":[2,0,0,0]}},"subject":{"height":1.7}}"#,
        ] {
            let e = parse_session_request(bad).unwrap_err();
            assert!(!e.contains('\n'), "one line: {e}");
        }
    }
}
