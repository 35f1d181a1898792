//! Building the estimation pipeline from a session (and optional calibration recording and
//! tuning file), and running it over a recording.

use std::path::Path;

use anyhow::{Context, Result, anyhow};
use imupose_model::calibration::RawSample;
use imupose_model::calibration::{SensorCalibration, calibrate};
use imupose_model::filters::Tuning;
use imupose_pipeline::types::{ImuSample, JointFrame};
use imupose_pipeline::{Pipeline, PipelineConfig};
use serde::Deserialize;

use crate::recording::Recording;
use crate::session::{Session, toml_error};

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTuning {
    sigma_jerk: Option<[f64; 3]>,
    sigma_gyro: Option<[f64; 3]>,
    sigma_acc: Option<[f64; 3]>,
    sigma_yaw: Option<f64>,
    /// Free-form provenance written by `imupose tune`.
    #[allow(dead_code)]
    comment: Option<String>,
}

/// Reads a tuning file (TOML: `sigma_jerk`, `sigma_gyro`, `sigma_acc` as [ankle, knee,
/// hip] and `sigma_yaw`; units rad/s^2.5, rad/s, m/s², rad); absent keys keep defaults.
pub fn load_tuning(path: &Path) -> Result<Tuning> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("{}: cannot read tuning file", path.display()))?;
    parse_tuning(&text, path)
}

/// Parses tuning text; `path` names it in errors.
pub fn parse_tuning(text: &str, path: &Path) -> Result<Tuning> {
    let raw: RawTuning = toml::from_str(text).map_err(|e| toml_error(text, path, &e))?;
    let mut t = Tuning::default();
    let positive = |v: &[f64], key: &str| -> Result<()> {
        if v.iter().all(|x| x.is_finite() && *x > 0.0) {
            Ok(())
        } else {
            Err(anyhow!(
                "{}: {key} must be positive and finite",
                path.display()
            ))
        }
    };
    if let Some(v) = raw.sigma_jerk {
        positive(&v, "sigma_jerk")?;
        t.sigma_jerk = v;
    }
    if let Some(v) = raw.sigma_gyro {
        positive(&v, "sigma_gyro")?;
        t.sigma_gyro = v;
    }
    if let Some(v) = raw.sigma_acc {
        positive(&v, "sigma_acc")?;
        t.sigma_acc = v;
    }
    if let Some(v) = raw.sigma_yaw {
        positive(&[v], "sigma_yaw")?;
        t.sigma_yaw = v;
    }
    Ok(t)
}

/// Writes a tuning file that [`load_tuning`] reads.
pub fn tuning_toml(t: &Tuning, comment: &str) -> String {
    let a = |v: [f64; 3]| format!("[{:.6e}, {:.6e}, {:.6e}]", v[0], v[1], v[2]);
    format!(
        "# imupose filter noise parameters ([ankle, knee, hip]); units rad/s^2.5, rad/s, m/s^2, rad\ncomment = {comment:?}\nsigma_jerk = {}\nsigma_gyro = {}\nsigma_acc = {}\nsigma_yaw = {:.6e}\n",
        a(t.sigma_jerk),
        a(t.sigma_gyro),
        a(t.sigma_acc),
        t.sigma_yaw
    )
}

/// Converts contract samples into the model crate's raw samples.
pub fn to_raw(samples: &[ImuSample]) -> Vec<RawSample> {
    samples
        .iter()
        .map(|s| RawSample {
            sensor: s.sensor.index(),
            time_s: s.time_s,
            gyro: s.gyro,
            accel: s.accel,
        })
        .collect()
}

/// Runs the calibration protocol on a calibration recording.
pub fn run_calibration(
    session: &Session,
    calibration: &Recording,
    path: &Path,
) -> Result<[SensorCalibration; 3]> {
    calibrate(&to_raw(&calibration.samples), &session.table_rotation())
        .map_err(|e| anyhow!("{}: {e}", path.display()))
}

/// The pipeline configuration for a session, optional calibration result and tuning.
pub fn pipeline_config(
    session: &Session,
    calibration: Option<&[SensorCalibration; 3]>,
    tuning: Tuning,
) -> PipelineConfig {
    let (model, _explicit) = session.leg_model(calibration);
    // Tilt alignment for every sensor, explicit orientations included: it absorbs the
    // accelerometer's bias and cross-axis error at quiet standing, which a given
    // orientation cannot (docs/estimator.md, ablation).
    PipelineConfig {
        model,
        tuning,
        align_tilt: [true; 3],
        remove_bias: true,
    }
}

/// Builds the pipeline for a live session (the daemon): runs the calibration protocol on
/// `calibration` if given, reads the tuning file if given.
pub fn build_pipeline(
    session: &Session,
    calibration: Option<&Recording>,
    tuning: Option<&Path>,
) -> Result<Pipeline> {
    let tuning = match tuning {
        Some(p) => load_tuning(p)?,
        None => Tuning::default(),
    };
    let cal = match calibration {
        Some(c) => Some(run_calibration(
            session,
            c,
            Path::new("calibration recording"),
        )?),
        None => None,
    };
    // The online knee-axis stage is off by default (docs/estimator.md, ablation), as in
    // `imupose replay` without `--knee-axis`.
    Ok(Pipeline::new(pipeline_config(
        session,
        cal.as_ref(),
        tuning,
    )))
}

/// Runs a pipeline over samples as fast as possible, handing every frame to `out`.
pub fn run_offline(
    pipeline: &mut Pipeline,
    samples: &[ImuSample],
    mut out: impl FnMut(&JointFrame),
) {
    for s in samples {
        pipeline.push(*s);
        while let Some(f) = pipeline.pop() {
            out(&f);
        }
    }
    pipeline.finish();
    while let Some(f) = pipeline.pop() {
        out(&f);
    }
}

/// Runs a pipeline configuration over samples and returns the angle table (degrees).
pub fn estimate(config: PipelineConfig, samples: &[ImuSample]) -> crate::recording::AngleTable {
    let mut p = Pipeline::new(config);
    let mut out = Vec::with_capacity(samples.len() * 3 / 4);
    run_offline(&mut p, samples, |f| out.push((f.time_s, f.angles_deg)));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tuning_round_trip_and_errors() {
        let t = Tuning {
            sigma_yaw: 0.3,
            sigma_jerk: [10.0, 20.0, 40.0],
            ..Tuning::default()
        };
        let text = tuning_toml(&t, "test");
        let back = parse_tuning(&text, Path::new("t.toml")).unwrap();
        assert!((back.sigma_yaw - 0.3).abs() < 1e-9);
        assert!((back.sigma_jerk[2] - 40.0).abs() < 1e-9);
        let e = format!(
            "{:#}",
            parse_tuning("sigma_yaw = -1.0\n", Path::new("t.toml")).unwrap_err()
        );
        assert!(e.contains("t.toml") && e.contains("sigma_yaw"), "{e}");
        let e = format!(
            "{:#}",
            parse_tuning("sigma = 1.0\n", Path::new("t.toml")).unwrap_err()
        );
        assert!(e.contains("t.toml:1") && e.contains("sigma"), "{e}");
    }
}

/// What [`refine_knee`] found.
#[derive(Clone, Copy, Debug)]
pub struct KneeAxisReport {
    /// Heading corrections applied to the tibia and thigh mounts, degrees (0 if not applied).
    pub heading_deg: [f64; 2],
    /// Knee axis set in the model (shank frame), if any.
    pub knee_axis: Option<[f64; 3]>,
    /// RMS residual of the hinge fit, rad/s.
    pub rms_residual: f64,
    /// Gyro pairs used.
    pub samples: usize,
}

/// Offline pre-pass (replay): identifies the knee's functional flexion axis in the tibia and
/// thigh sensor frames from the squats themselves ([`imupose_model::hinge`], bias-corrected
/// gyros), after the pipeline's own tilt alignment at the first quiet standing. Then:
/// - with `headings`, turns each tibia/thigh mount whose orientation was not given
///   explicitly about the segment's vertical so that the axis is medio-lateral: the heading
///   that gravity cannot give (the tibia's roll, [K]'s most sensitive parameter);
/// - with `axis`, makes the model's knee a hinge about the identified (possibly oblique)
///   axis, so that the thigh's real motion, valgus tilt of the axis included, is not forced
///   into the hip.
///
/// Returns `None` (and changes nothing) when there is too little knee motion, no quiet
/// standing, or the fit is implausible (axis more than 35° from medio-lateral).
pub fn refine_knee(
    config: &mut PipelineConfig,
    samples: &[ImuSample],
    headings: bool,
    axis: bool,
) -> Option<KneeAxisReport> {
    use nalgebra::Vector3;
    // The model as the pipeline has it after its tilt alignment, and the gyro biases.
    let mut p = Pipeline::new(*config);
    let mut settled = false;
    for s in samples {
        p.push(*s);
        while let Some(f) = p.pop() {
            settled |= f.settled;
        }
        if settled {
            break;
        }
    }
    if !settled {
        return None;
    }
    let aligned = *p.model();
    let bias = p.gyro_bias();
    let mut rs = imupose_pipeline::resample::Resampler::new();
    let (mut g1, mut g2) = (Vec::new(), Vec::new());
    let mut take = |f: imupose_pipeline::resample::GridFrame| {
        if f.fresh[0] && f.fresh[1] && f.index % 2 == 0 {
            let a = Vector3::from(f.gyro[0]) - Vector3::from(bias[0]);
            let b = Vector3::from(f.gyro[1]) - Vector3::from(bias[1]);
            if a.norm() + b.norm() > 0.4 {
                g1.push(a);
                g2.push(b);
            }
        }
    };
    for s in samples {
        rs.push(*s);
        while let Some(f) = rs.pop(false) {
            take(f);
        }
    }
    while let Some(f) = rs.pop(true) {
        take(f);
    }
    let stride = (g1.len() / 4000).max(1);
    let g1: Vec<_> = g1.into_iter().step_by(stride).collect();
    let g2: Vec<_> = g2.into_iter().step_by(stride).collect();
    let init = |k: usize| aligned.mounts[k].rotation.transpose() * Vector3::y();
    let h = imupose_model::hinge::identify(&g1, &g2, &init(0), &init(1))?;
    let turnable = [config.align_tilt[0], config.align_tilt[1]];
    let c = imupose_model::hinge::correct_model(&aligned, &h, turnable, headings, axis)?;
    config.model = c.model;
    Some(KneeAxisReport {
        heading_deg: c.heading.map(f64::to_degrees),
        knee_axis: c.knee_axis.map(Into::into),
        rms_residual: h.rms_residual,
        samples: h.samples,
    })
}
