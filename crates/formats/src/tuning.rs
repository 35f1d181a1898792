//! The tuning file: the filters' noise parameters (TOML), read by `replay`, `evaluate`,
//! `sensitivity`, `tune` and the daemon's `tuning` key, written by `imupose tune`.

use std::path::Path;

use anyhow::{Context, Result};
use imupose_model::filters::Tuning;

use crate::tomlfile::{Absent, Optional, Real, real, text};

crate::toml_table! {
    /// The tuning file as declared (keys are top-level); an absent key keeps the default.
    struct TuningFile / RawTuning () {
        sigma_jerk: Option<[f64; 3]> = positive(), "three numbers above 0 [ankle, knee, hip], rad/s^2.5 (e.g. [10.0, 20.0, 40.0])";
        sigma_gyro: Option<[f64; 3]> = positive(), "three numbers above 0 [ankle, knee, hip], rad/s";
        sigma_acc: Option<[f64; 3]> = positive(), "three numbers above 0 [ankle, knee, hip], m/s²";
        sigma_yaw: Option<f64> = positive(), "a number above 0, rad per 200 Hz step (the virtual yaw sensor standing still)";
        sigma_yaw_moving: Option<f64> = positive(), "a number above 0, rad per 200 Hz step (the virtual yaw sensor while moving)";
        sigma_yaw_upright: Option<f64> = real().above(0.0).or_infinite().optional(), "a number above 0, rad per 200 Hz step, or inf (off: the moving value applies)";
        accel_bias_mg: Option<f64> = real().at_least(0.0).optional(), "a number of mg, at least 0 (0 switches the accelerometer-bias estimate off)";
        accel_bias_walk_mg: Option<f64> = real().at_least(0.0).optional(), "a number of mg/√s, at least 0 (the biases' random walk)";
        #[allow(dead_code)]
        comment: Option<String> = text().optional(), "free text in double quotes (provenance, written by imupose tune)";
    }
}

/// A noise parameter: finite and above 0, optional.
fn positive() -> Optional<Real> {
    real().above(0.0).optional()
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
    let (raw, _) = crate::tomlfile::read::<TuningFile>(path, text, ())?;
    let mut t = Tuning::default();
    let mg = imupose_model::filters::STANDARD_GRAVITY * 1e-3;
    for (v, slot) in [
        (raw.sigma_jerk, &mut t.sigma_jerk),
        (raw.sigma_gyro, &mut t.sigma_gyro),
        (raw.sigma_acc, &mut t.sigma_acc),
    ] {
        *slot = v.unwrap_or(*slot);
    }
    for (v, slot) in [
        (raw.sigma_yaw, &mut t.sigma_yaw),
        (raw.sigma_yaw_moving, &mut t.sigma_yaw_moving),
        (raw.sigma_yaw_upright, &mut t.sigma_yaw_upright),
        (raw.accel_bias_mg.map(|v| v * mg), &mut t.accel_bias_sd),
        (
            raw.accel_bias_walk_mg.map(|v| v * mg),
            &mut t.accel_bias_walk,
        ),
    ] {
        *slot = v.unwrap_or(*slot);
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
    fn the_key_table_and_the_shape_agree() {
        crate::tomlfile::keys_agree::<TuningFile>().unwrap();
        // What `tuning_toml` writes sets every declared key.
        let written: toml::Table = tuning_toml(&Tuning::default(), "x").parse().unwrap();
        for k in <TuningFile as crate::tomlfile::TomlTable>::KEYS {
            assert!(written.contains_key(k.key), "`{}` not written", k.key);
        }
        let e = format!(
            "{:#}",
            parse_tuning("\nsigma_gyro = [1.0, 0.0, 1.0]\n", Path::new("t.toml")).unwrap_err()
        );
        assert_eq!(
            e,
            "t.toml:2:14: key `sigma_gyro`: expected three numbers above 0 [ankle, knee, hip], rad/s, found [1.0, 0.0, 1.0] (out of range)"
        );
    }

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
