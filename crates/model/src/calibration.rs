//! The calibration protocol of algorithm.md §6: sensors lie still on a table in a known
//! pose, are carried onto the body, and the subject stands still. Each gyro is
//! bias-corrected from the table phase and integrated (Rodrigues, body-frame,
//! right-multiplied), the final on-body second is averaged on SO(3), its tilt is corrected
//! with the accelerometer (§0.6), and the result gives the sensor-to-segment rotation.
//!
//! Runs once per session, off the per-step path; it may allocate.

use nalgebra::{Matrix3, Rotation3, Vector3};

use imupose_types::ImuSample;

/// Why a calibration recording could not be used.
#[derive(Clone, Debug, PartialEq)]
pub enum CalibrationError {
    /// The sensor has too few samples.
    TooShort {
        /// Sensor index (0 tibia, 1 thigh, 2 back).
        sensor: usize,
    },
    /// No still phase of at least `min_table_s` at the start.
    NoStillTable {
        /// Sensor index.
        sensor: usize,
        /// Longest still start found, s.
        found_s: f64,
    },
}

impl std::fmt::Display for CalibrationError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let name = ["tibia", "thigh", "back"];
        match self {
            CalibrationError::TooShort { sensor } => write!(
                f,
                "sensor {} has too few samples for the calibration protocol",
                name[*sensor]
            ),
            CalibrationError::NoStillTable { sensor, found_s } => write!(
                f,
                "sensor {}: no still table phase at the start of the calibration recording (longest still start {found_s:.2} s, need 1.0 s)",
                name[*sensor]
            ),
        }
    }
}

impl std::error::Error for CalibrationError {}

/// What the protocol found for one sensor.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SensorCalibration {
    /// Orientation of the sensor in the world frame while the subject stands, `R_W←S`.
    pub world_from_sensor: Matrix3<f64>,
    /// Gyro bias measured on the table, rad/s, sensor frame.
    pub gyro_bias: Vector3<f64>,
    /// Length of the still table phase used, s.
    pub table_s: f64,
}

/// Gyro-norm standard deviation below which a window counts as still, rad/s.
pub const STILL_GYRO_SD: f64 = 0.02;

/// Rodrigues increment `exp([ω]× dt)` for a body-frame rate `w` (rad/s) over `dt` (s).
pub fn rodrigues(w: &Vector3<f64>, dt: f64) -> Matrix3<f64> {
    let theta = w.norm() * dt;
    let k = crate::kinematics::skew(w) * dt;
    if theta < 1e-9 {
        return Matrix3::identity() + k;
    }
    let kn = k / theta;
    Matrix3::identity() + kn * theta.sin() + kn * kn * (1.0 - theta.cos())
}

/// Nearest rotation to `m` (SVD projection onto SO(3)): the chordal L2 mean of a sum.
pub fn project_to_so3(m: &Matrix3<f64>) -> Matrix3<f64> {
    let svd = m.svd(true, true);
    let (u, vt) = (svd.u.unwrap(), svd.v_t.unwrap());
    let d = (u * vt).determinant().signum();
    u * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * vt
}

/// Smallest rotation taking unit direction `from` onto unit direction `to`.
pub fn align(from: &Vector3<f64>, to: &Vector3<f64>) -> Matrix3<f64> {
    Rotation3::rotation_between(from, to)
        .map(|r| r.into_inner())
        .unwrap_or_else(Matrix3::identity)
}

/// The still table phase at the start of `s` (one sensor's samples, time-ordered):
/// returns (number of samples, duration s). Motion onset is the first sample whose gyro
/// departs by more than 0.03 rad/s from the mean of the first 0.5 s (a bias-independent
/// test); the still phase ends 0.5 s before it, so that the slow start of a hand movement
/// is not taken for bias. The prefix must also keep its gyro-norm standard deviation below
/// [`STILL_GYRO_SD`].
pub fn still_prefix(s: &[&ImuSample]) -> (usize, f64) {
    if s.is_empty() {
        return (0, 0.0);
    }
    let t0 = s[0].time_s;
    let head: Vec<Vector3<f64>> = s
        .iter()
        .take_while(|x| x.time_s - t0 <= 0.5)
        .map(|x| Vector3::from(x.gyro))
        .collect();
    let ref_rate = head.iter().fold(Vector3::zeros(), |a, g| a + g) / head.len() as f64;
    let onset = s
        .iter()
        .position(|x| (Vector3::from(x.gyro) - ref_rate).norm() > 0.03)
        .unwrap_or(s.len());
    let t_onset = if onset < s.len() {
        s[onset].time_s
    } else {
        f64::INFINITY
    };
    let (mut sum, mut sum2) = (0.0, 0.0);
    let mut end = 0;
    for (i, x) in s.iter().enumerate() {
        if x.time_s > t_onset - 0.5 {
            break;
        }
        let n = Vector3::from(x.gyro).norm();
        sum += n;
        sum2 += n * n;
        let c = (i + 1) as f64;
        if (sum2 / c - (sum / c).powi(2)).max(0.0).sqrt() > STILL_GYRO_SD {
            break;
        }
        end = i + 1;
    }
    let dur = if end > 1 { s[end - 1].time_s - t0 } else { 0.0 };
    (end, dur)
}

/// Runs the protocol for one sensor's samples (time-ordered) given the table pose
/// `R_W←S` on the table.
pub fn calibrate_sensor(
    sensor: usize,
    s: &[&ImuSample],
    table: &Matrix3<f64>,
) -> Result<SensorCalibration, CalibrationError> {
    if s.len() < 50 {
        return Err(CalibrationError::TooShort { sensor });
    }
    let (n_still, table_s) = still_prefix(s);
    if table_s < 1.0 {
        return Err(CalibrationError::NoStillTable {
            sensor,
            found_s: table_s,
        });
    }
    let bias = s[..n_still]
        .iter()
        .fold(Vector3::zeros(), |a, x| a + Vector3::from(x.gyro))
        / n_still as f64;
    let t_end = s[s.len() - 1].time_s;
    let mut r = *table;
    let mut sum = Matrix3::zeros();
    let mut acc = Vector3::zeros();
    let mut n_avg = 0usize;
    for w in s.windows(2) {
        let dt = w[1].time_s - w[0].time_s;
        // trapezoidal rate over the interval
        let omega = (Vector3::from(w[0].gyro) + Vector3::from(w[1].gyro)) * 0.5 - bias;
        r *= rodrigues(&omega, dt);
        if t_end - w[1].time_s <= 1.0 {
            sum += r;
            acc += r * Vector3::from(w[1].accel);
            n_avg += 1;
        }
    }
    // Re-orthonormalise once (the increments are exact rotations, rounding only).
    let mut mean = if n_avg > 0 {
        project_to_so3(&sum)
    } else {
        project_to_so3(&r)
    };
    // §0.6: remove the tilt error of the integration with gravity.
    if acc.norm() > 1.0 {
        mean = align(&acc.normalize(), &Vector3::z()) * mean;
    }
    Ok(SensorCalibration {
        world_from_sensor: mean,
        gyro_bias: bias,
        table_s,
    })
}

/// Runs the protocol for all three sensors of a recording.
pub fn calibrate(
    samples: &[ImuSample],
    table: &Matrix3<f64>,
) -> Result<[SensorCalibration; 3], CalibrationError> {
    let mut out = [SensorCalibration {
        world_from_sensor: Matrix3::identity(),
        gyro_bias: Vector3::zeros(),
        table_s: 0.0,
    }; 3];
    for (k, slot) in out.iter_mut().enumerate() {
        let s: Vec<&ImuSample> = samples.iter().filter(|x| x.sensor.index() == k).collect();
        *slot = calibrate_sensor(k, &s, table)?;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rodrigues_is_a_rotation_and_exact_for_constant_rate() {
        let w = Vector3::new(0.3, -1.2, 2.0);
        let mut r = Matrix3::identity();
        for _ in 0..1000 {
            r *= rodrigues(&w, 0.001);
        }
        let exact = Rotation3::from_scaled_axis(w).into_inner();
        assert!((r - exact).amax() < 1e-9);
    }

    #[test]
    fn moving_table_is_reported() {
        let samples: Vec<ImuSample> = (0..300)
            .map(|i| ImuSample {
                sensor: imupose_types::SensorId::Tibia,
                time_s: i as f64 * 0.01,
                gyro: [0.5 * (i as f64 * 0.3).sin(), 0.0, 0.0],
                accel: [0.0, 0.0, 9.8],
            })
            .collect();
        let refs: Vec<&ImuSample> = samples.iter().collect();
        let e = calibrate_sensor(0, &refs, &Matrix3::identity()).unwrap_err();
        assert!(matches!(e, CalibrationError::NoStillTable { .. }));
    }
}
