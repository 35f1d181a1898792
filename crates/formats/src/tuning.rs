//! The tuning file: the filters' noise parameters (TOML), read by `replay`, `evaluate`,
//! `sensitivity`, `tune` and the daemon's `tuning` key, written by `imupose tune`.

use std::path::Path;

use anyhow::{Context, Result, anyhow};
use imupose_model::filters::Tuning;
use serde::Deserialize;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTuning {
    sigma_jerk: Option<[f64; 3]>,
    sigma_gyro: Option<[f64; 3]>,
    sigma_acc: Option<[f64; 3]>,
    sigma_yaw: Option<f64>,
    sigma_yaw_moving: Option<f64>,
    sigma_yaw_upright: Option<f64>,
    accel_bias_mg: Option<f64>,
    accel_bias_walk_mg: Option<f64>,
    /// Free-form provenance written by `imupose tune`.
    #[allow(dead_code)]
    comment: Option<String>,
}

/// Reads a tuning file (TOML: `sigma_jerk`, `sigma_gyro`, `sigma_acc` as [ankle, knee,
/// hip], `sigma_yaw`, `sigma_yaw_upright` and `sigma_yaw_moving` (the virtual yaw sensor
/// standing still, upright between squats (`inf`: off) and moving, per 200 Hz step);
/// units rad/s^2.5, rad/s, m/s², rad; `accel_bias_mg`, the prior
/// standard deviation of the accelerometer biases the filters estimate, mg per axis, 0 to
/// switch the estimate off, and `accel_bias_walk_mg`, their random walk, mg/√s); absent
/// keys keep defaults.
pub fn load_tuning(path: &Path) -> Result<Tuning> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("{}: cannot read tuning file", path.display()))?;
    parse_tuning(&text, path)
}

/// Parses tuning text; `path` names it in errors.
pub fn parse_tuning(text: &str, path: &Path) -> Result<Tuning> {
    let raw: RawTuning = crate::tomlfile::from_str(path, text, &[])?;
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
    if let Some(v) = raw.sigma_yaw_moving {
        positive(&[v], "sigma_yaw_moving")?;
        t.sigma_yaw_moving = v;
    }
    if let Some(v) = raw.sigma_yaw_upright {
        // (inf: off, the moving value applies)
        if v.is_nan() || v <= 0.0 {
            return Err(anyhow!(
                "{}: sigma_yaw_upright must be positive (inf: off)",
                path.display()
            ));
        }
        t.sigma_yaw_upright = v;
    }
    let mg = imupose_model::filters::STANDARD_GRAVITY * 1e-3;
    for (v, key, dst) in [
        (raw.accel_bias_mg, "accel_bias_mg", &mut t.accel_bias_sd),
        (
            raw.accel_bias_walk_mg,
            "accel_bias_walk_mg",
            &mut t.accel_bias_walk,
        ),
    ] {
        if let Some(v) = v {
            if !(v.is_finite() && v >= 0.0) {
                return Err(anyhow!(
                    "{}: {key} must be finite and at least 0",
                    path.display()
                ));
            }
            *dst = v * mg;
        }
    }
    Ok(t)
}

/// Writes a tuning file that [`load_tuning`] reads.
pub fn tuning_toml(t: &Tuning, comment: &str) -> String {
    let a = |v: [f64; 3]| format!("[{:.6e}, {:.6e}, {:.6e}]", v[0], v[1], v[2]);
    let mg = imupose_model::filters::STANDARD_GRAVITY * 1e-3;
    format!(
        "# imupose filter noise parameters ([ankle, knee, hip]); units rad/s^2.5, rad/s, m/s^2, rad; accelerometer bias mg, mg/s^0.5\ncomment = {comment:?}\nsigma_jerk = {}\nsigma_gyro = {}\nsigma_acc = {}\nsigma_yaw = {:.6e}\nsigma_yaw_moving = {:.6e}\nsigma_yaw_upright = {:.6e}\naccel_bias_mg = {:.6e}\naccel_bias_walk_mg = {:.6e}\n",
        a(t.sigma_jerk),
        a(t.sigma_gyro),
        a(t.sigma_acc),
        t.sigma_yaw,
        t.sigma_yaw_moving,
        t.sigma_yaw_upright,
        t.accel_bias_sd / mg,
        t.accel_bias_walk / mg
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tuning_round_trip_and_errors() {
        let t = Tuning {
            sigma_yaw: 0.3,
            sigma_yaw_moving: 3.5,
            sigma_jerk: [10.0, 20.0, 40.0],
            ..Tuning::default()
        };
        let text = tuning_toml(&t, "test");
        let back = parse_tuning(&text, Path::new("t.toml")).unwrap();
        assert!((back.sigma_yaw - 0.3).abs() < 1e-9);
        assert!((back.sigma_yaw_moving - 3.5).abs() < 1e-9);
        assert_eq!(back.sigma_yaw_upright, Tuning::default().sigma_yaw_upright);
        let off = parse_tuning("sigma_yaw_upright = inf\n", Path::new("t.toml")).unwrap();
        assert!(off.sigma_yaw_upright.is_infinite());
        let e = format!(
            "{:#}",
            parse_tuning("sigma_yaw_upright = nan\n", Path::new("t.toml")).unwrap_err()
        );
        assert!(e.contains("sigma_yaw_upright"), "{e}");
        let e = format!(
            "{:#}",
            parse_tuning("sigma_yaw_moving = 0\n", Path::new("t.toml")).unwrap_err()
        );
        assert!(
            e.contains("t.toml") && e.contains("sigma_yaw_moving"),
            "{e}"
        );
        assert!((back.accel_bias_sd / t.accel_bias_sd - 1.0).abs() < 1e-6);
        assert!((back.accel_bias_walk / t.accel_bias_walk - 1.0).abs() < 1e-6);
        // the bias estimate switched off, and a bad value named
        let off = parse_tuning("accel_bias_mg = 0\n", Path::new("t.toml")).unwrap();
        assert_eq!(off.accel_bias_sd, 0.0);
        assert_eq!(off.sigma_yaw, Tuning::default().sigma_yaw);
        let e = format!(
            "{:#}",
            parse_tuning("accel_bias_walk_mg = -0.5\n", Path::new("t.toml")).unwrap_err()
        );
        assert!(
            e.contains("t.toml") && e.contains("accel_bias_walk_mg"),
            "{e}"
        );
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
