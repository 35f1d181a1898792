//! A recorded session analysed as the daemon does when it ends (and as the archive does
//! when it indexes a recording): the recording's embedded session, the calibration its
//! header names, the joint angles estimated again with `imupose replay`'s default recipe,
//! the repetitions and their measures, and the session's quality (share of frames in the
//! model and valid, drift of the standing baseline).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use imupose_formats::recording::{AngleTable, Recording, embedded_session};
use imupose_formats::session::Session;

use super::{DetectParams, Report, ReportMeta, analyse, detect};

/// What the angles are estimated with, as stored beside the metrics (the archive's
/// `recipe` column): `imupose replay`'s default recipe, with or without a calibration.
pub const RECIPE: &str = "imupose replay default recipe (RecipeOptions::default())";

/// Quality of a session's metrics.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Quality {
    /// Share of the estimator's frames that were in the model with all three joints
    /// valid, 0–1.
    pub valid_share: f64,
    /// Standing knee flexion (10th percentile of the depth signal) over the last quarter
    /// of the session minus over the first quarter, degrees: how far the standing baseline
    /// drifted (NaN when the session is too short).
    pub baseline_drift_deg: f64,
}

/// Below this share of valid frames the metrics are flagged.
pub const MIN_VALID_SHARE: f64 = 0.95;
/// Above this drift of the standing baseline the metrics are flagged, degrees.
pub const MAX_BASELINE_DRIFT_DEG: f64 = 3.0;

impl Quality {
    /// `"ok"`, or `"check: …"` naming what is out of bounds ([`MIN_VALID_SHARE`],
    /// [`MAX_BASELINE_DRIFT_DEG`]).
    pub fn flag(&self) -> String {
        let mut why = Vec::new();
        if self.valid_share.is_nan() || self.valid_share < MIN_VALID_SHARE {
            why.push(format!(
                "{:.0} % of frames valid (under {:.0} %)",
                100.0 * self.valid_share,
                100.0 * MIN_VALID_SHARE
            ));
        }
        if self.baseline_drift_deg.abs() > MAX_BASELINE_DRIFT_DEG {
            why.push(format!(
                "standing baseline drifted {:+.1}° (over {MAX_BASELINE_DRIFT_DEG:.0}°)",
                self.baseline_drift_deg
            ));
        }
        if why.is_empty() {
            "ok".into()
        } else {
            format!("check: {}", why.join("; "))
        }
    }
}

/// A recorded session, analysed.
#[derive(Clone, Debug)]
pub struct RecordedSession {
    /// The session embedded in the recording's header.
    pub session: Session,
    /// The calibration recording used, if the header names one that exists.
    pub calibration: Option<PathBuf>,
    /// The estimated angles (time s, seven angles in degrees).
    pub angles: AngleTable,
    /// The repetitions and their measures.
    pub report: Report,
    /// The session's quality.
    pub quality: Quality,
    /// True when the recording's last line was cut (a crash in the middle of a write).
    pub truncated_tail: bool,
}

/// The calibration recording a daemon recording's header names (`# calibration: PATH`,
/// `none` for none); a relative path is taken from the recording's directory.
pub fn calibration_in_header(recording: &Path, comments: &[String]) -> Option<PathBuf> {
    for c in comments {
        if let Some(v) = c.trim().strip_prefix("calibration:") {
            let v = v.trim();
            if v.is_empty() || v == "none" {
                return None;
            }
            let p = PathBuf::from(v);
            return Some(if p.is_absolute() {
                p
            } else {
                recording.parent().unwrap_or(Path::new(".")).join(p)
            });
        }
    }
    None
}

/// Analyses a daemon recording: `session` (else the one its header embeds), the
/// calibration `calibration` (else the one its header names, if that file exists), the
/// angles re-estimated with [`RECIPE`], the report with `meta` (else filled from the
/// header), and the quality.
pub fn analyse_recording(
    recording: &Path,
    session: Option<&Session>,
    calibration: Option<&Path>,
    meta: Option<ReportMeta>,
) -> Result<RecordedSession> {
    let rec = Recording::read_csv(recording)?;
    let session = match session {
        Some(s) => s.clone(),
        None => {
            let header: String = rec.comments.iter().map(|c| format!("#{c}\n")).collect();
            let text = embedded_session(&header).with_context(|| {
                format!(
                    "{}: the header embeds no session file (not a daemon recording)",
                    recording.display()
                )
            })?;
            Session::parse(&text, &recording.with_extension("csv (embedded session)"))?
        }
    };
    let calibration = match calibration {
        Some(p) => Some(p.to_path_buf()),
        None => calibration_in_header(recording, &rec.comments).filter(|p| p.is_file()),
    };
    let cal = match &calibration {
        Some(p) => Some(crate::replay::run_calibration(
            &session,
            &Recording::read_csv(p)?,
            p,
        )?),
        None => None,
    };
    let recipe = crate::replay::recipe(
        &session,
        cal.as_ref(),
        &imupose_pipeline::RecipeOptions::default(),
    );
    let mut angles = Vec::with_capacity(rec.samples.len() / 2);
    let (mut frames, mut valid) = (0usize, 0usize);
    imupose_pipeline::runner::run_offline(&recipe, &rec.samples, |f| {
        frames += 1;
        if f.in_model && f.joint_valid.iter().all(|v| *v) {
            valid += 1;
        }
        angles.push((f.time_s, f.angles_deg));
    });
    let meta = match meta {
        Some(m) => m,
        None => {
            let mut m = ReportMeta::from_recording(recording)?
                .unwrap_or_else(|| ReportMeta::from_session(&session));
            m.height_m = Some(session.height);
            m.sex = Some(session.sex);
            m
        }
    };
    let report = analyse(&angles, &meta, &DetectParams::default())?;
    let quality = Quality {
        valid_share: if frames > 0 {
            valid as f64 / frames as f64
        } else {
            0.0
        },
        baseline_drift_deg: baseline_drift(&report.detection.depth),
    };
    Ok(RecordedSession {
        session,
        calibration,
        angles,
        report,
        quality,
        truncated_tail: rec.truncated_tail,
    })
}

/// The standing baseline (10th percentile) of the last quarter of the depth signal minus
/// that of the first quarter, degrees; NaN with fewer than 8 samples.
pub fn baseline_drift(depth: &[f64]) -> f64 {
    let n = depth.len();
    if n < 8 {
        return f64::NAN;
    }
    let q = n / 4;
    match (
        detect::percentile(&depth[..q], 0.10),
        detect::percentile(&depth[n - q..], 0.10),
    ) {
        (Some(a), Some(b)) => b - a,
        _ => f64::NAN,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quality_flag_names_what_is_out_of_bounds() {
        let q = Quality {
            valid_share: 0.99,
            baseline_drift_deg: 1.0,
        };
        assert_eq!(q.flag(), "ok");
        let q = Quality {
            valid_share: 0.80,
            baseline_drift_deg: -4.2,
        };
        let f = q.flag();
        assert!(
            f.starts_with("check: 80 % of frames valid") && f.contains("-4.2°"),
            "{f}"
        );
        assert!(baseline_drift(&[1.0; 4]).is_nan());
        let d: Vec<f64> = (0..100).map(|i| i as f64 / 10.0).collect();
        assert!((baseline_drift(&d) - 7.5).abs() < 0.2);
    }

    #[test]
    fn the_header_names_the_calibration() {
        let r = Path::new("/data/S2.csv");
        assert_eq!(
            calibration_in_header(r, &[" calibration: cal.csv".into()]),
            Some(PathBuf::from("/data/cal.csv"))
        );
        assert_eq!(
            calibration_in_header(r, &[" calibration: none".into()]),
            None
        );
        assert_eq!(calibration_in_header(r, &[]), None);
    }
}
