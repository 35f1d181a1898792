//! When a patient session ends: the log line and the session's squat report beside its
//! recording.

use std::path::{Path, PathBuf};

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
        let ended = utc_string(s.ended_unix_s, ':');
        // the archive beside the recordings (docs/archive.md): the session's row, `ended`,
        // with the report's repetitions and quality
        let indexed = match analysed_report(s, rec) {
            Ok((dir, analysed)) => {
                tracing::info!("session {}: report in {}", s.id, dir.display());
                imupose_archive::on_recording_ended(rec, &analysed, Some(&dir), &ended)
            }
            Err(e) => {
                tracing::warn!("session {}: no report: {e:#}", s.id);
                imupose_archive::Archive::open(rec.parent().unwrap_or(Path::new(".")))
                    .and_then(|a| a.mark_ended(rec, &ended))
            }
        };
        if let Err(e) = indexed {
            tracing::warn!("session {}: not in the archive: {e:#}", s.id);
        }
    }
}

/// The end-of-session report of [`session_ended`]; returns its directory.
pub fn session_report(s: &EndedSession, recording: &Path) -> anyhow::Result<PathBuf> {
    Ok(analysed_report(s, recording)?.0)
}

/// The session analysed (`offline::report::recorded`: the angles estimated again with
/// `imupose replay`'s default recipe, the repetitions, the quality) and its report
/// written; returns the report's directory and the analysis.
fn analysed_report(
    s: &EndedSession,
    recording: &Path,
) -> anyhow::Result<(PathBuf, imupose_offline::report::recorded::RecordedSession)> {
    use anyhow::Context as _;
    let session = Session::parse(&s.session_text, recording)?;
    let mut meta = imupose_offline::report::ReportMeta::from_session(&session);
    meta.session_id = Some(s.id.clone());
    meta.date = Some(utc_string(s.started_unix_s, ':'));
    let analysed = imupose_offline::report::recorded::analyse_recording(
        recording,
        Some(&session),
        s.calibration.as_deref(),
        Some(meta.clone()),
    )?;
    let stem = recording
        .file_stem()
        .map(|x| x.to_string_lossy().into_owned())
        .unwrap_or_else(|| s.id.clone());
    let dir = recording.with_file_name(format!("{stem}-report"));
    imupose_offline::report::write_report_with(&analysed.angles, &meta, &dir)
        .with_context(|| format!("{}", dir.display()))?;
    Ok((dir, analysed))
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
