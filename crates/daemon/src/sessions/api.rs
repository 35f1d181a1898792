//! The JSON side of `/api/session`: a session request parsed and validated, a new
//! session started, the current one shown.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::Ordering::Relaxed;
use std::time::Duration;

use imupose_formats::recording::Recording;
use imupose_formats::session::Session;

use crate::publish::HelloInfo;
use crate::recorder::{Recorder, utc_string};

use super::control::Control;
use super::{Current, Sessions, end, now_unix};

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

pub(super) fn toml_to_json(text: &str) -> serde_json::Value {
    toml::from_str::<toml::Value>(text)
        .ok()
        .and_then(|t| serde_json::to_value(t).ok())
        .unwrap_or(serde_json::Value::Null)
}

impl Sessions {
    /// The recording directory (`[record] dir`), where the archive's index lies
    /// (`GET /api/patients` and the other archive routes read it).
    pub fn archive_dir(&self) -> &Path {
        &self.config.record.dir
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
        let compass = self.config.estimator.compass;
        let cp = calib_path.clone();
        let sess = session.clone();
        let built = tokio::task::spawn_blocking(move || {
            let cal = match &cp {
                Some(p) => Some(
                    Recording::read_csv(p).map_err(|e| format!("calibration.recording: {e:#}"))?,
                ),
                None => None,
            };
            imupose_offline::replay::build_pipeline(&sess, cal.as_ref(), tuning.as_deref(), compass)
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
}

#[cfg(test)]
mod tests {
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
