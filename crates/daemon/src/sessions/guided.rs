//! The guided calibration protocol of a running daemon (`/api/calibration`): a
//! calibration recording taken step by step (table, body, standing), then the protocol
//! run on it.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::Ordering::Relaxed;

use imupose_formats::recording::Recording;
use imupose_formats::session::Session;
use imupose_pipeline::types::{ImuSample, SensorId};

use crate::recorder::{Recorder, utc_string};

use super::control::Control;
use super::{Sessions, now_unix};

/// State of the guided calibration run.
#[derive(Clone, Debug, Default)]
pub(super) struct CalRun {
    /// `idle`, `table`, `body`, `standing`, `done`, `failed`.
    phase: String,
    body_mark_s: Option<f64>,
    standing_mark_s: Option<f64>,
    file: Option<PathBuf>,
    message: String,
    pub(super) last: Option<PathBuf>,
}

impl CalRun {
    /// No run yet.
    pub(super) fn idle() -> CalRun {
        CalRun {
            phase: "idle".into(),
            ..Default::default()
        }
    }
}

/// Still time, s, wanted on the table and in quiet standing before a step is shown done.
pub const CAL_STILL_S: f64 = 2.0;

impl Sessions {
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
}
