//! When a patient session ends: the log line and the session's squat report beside its
//! recording.

use std::path::{Path, PathBuf};

use imupose_formats::recording::Recording;
use imupose_formats::session::Session;

use crate::recorder::utc_string;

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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_ended_session_leaves_its_squat_report_beside_its_recording() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/demo");
        let dir = imupose_testkit::temp_dir("session-report");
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
    }
}
