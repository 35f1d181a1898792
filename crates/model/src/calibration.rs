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

/// Standard deviation of the standing posture away from neutral assumed by
/// [`tilt_alignment`], per joint coordinate, rad (1°: the simulator family's, docs/simulator.md;
/// a guess: no figure found for quiet standing between trials).
pub const STANDING_POSTURE_SD: f64 = 1.0 * std::f64::consts::PI / 180.0;

/// Standard deviation of the tilt an explicitly given mount shows against the
/// accelerometers, rad: the accelerometer bias as a tilt, 20 mg → 0.020 rad (the middle of
/// algorithm.md §9.3's range; the given orientation's own error is not added).
pub const EXPLICIT_MOUNT_TILT_SD: f64 = 0.020;

/// A mount whose tilt is free ([`tilt_alignment`]): nominal or calibrated.
pub const FREE_MOUNT_SD: f64 = 1.0;

/// Tilt alignment at quiet standing that estimates the mounts' tilt corrections together
/// with the standing posture. Inputs: the three sensors' still accelerometers (`accel`,
/// m/s², sensor frames; a non-finite or near-zero one is not used); each mount's prior
/// standard deviation `mount_sd`, rad: [`FREE_MOUNT_SD`] (or more) for a nominal or
/// calibrated mount (it then takes up its whole disagreement with gravity: the plain
/// alignment, exactly, at the posture the sensors upstream found),
/// [`EXPLICIT_MOUNT_TILT_SD`] for an orientation given explicitly, 0 for a mount not
/// to be touched; and the posture's `posture_sd`, rad per joint coordinate. Returns the
/// corrected mount rotations (`R_seg←S`).
///
/// Why: aligning every mount fully takes the standing as exactly neutral, so the
/// posture's deviation becomes a constant error of every angle; not aligning an explicit
/// mount leaves the accelerometer bias as one. The maximum a-posteriori split weighs
/// the two: minimise `|δᵢ|²/σᵢ² + Σ|qⱼ|²/σ_p²` subject to the sensor's predicted
/// gravity (mount turned by `δᵢ` in the segment frame, pose `q`) matching its
/// accelerometer, one sensor at a time down the chain with the joint just upstream of it
/// (tibia and ankle, thigh and knee, back and hip), solved by Gauss–Newton (three
/// linearisations each). The rotation about the vertical is unobservable and stays at its
/// prior (0). Runs once per alignment, off the per-step path.
pub fn tilt_alignment(
    model: &crate::kinematics::LegModel,
    accel: &[Vector3<f64>; 3],
    mount_sd: [f64; 3],
    posture_sd: f64,
) -> [Matrix3<f64>; 3] {
    use crate::kinematics::{N_JOINTS, sensor_poses};
    use nalgebra::SMatrix;
    // Gravity measurement noise, rad (an averaged still window; the model's own error).
    const MEAS_SD: f64 = 1e-3;
    let usable = accel.map(|a| a.iter().all(|v| v.is_finite()) && a.norm() > 1.0);
    let target = accel.map(|a| if a.norm() > 0.0 { a.normalize() } else { a });
    let mut mounts = model.mounts.map(|m| m.rotation);
    let turn = |d: &Vector3<f64>| Rotation3::from_scaled_axis(*d).into_inner();
    let predict = |mounts: &[Matrix3<f64>; 3], q: &[f64; N_JOINTS]| -> [Vector3<f64>; 3] {
        let mut m = *model;
        for (dst, r) in m.mounts.iter_mut().zip(mounts) {
            dst.rotation = *r;
        }
        sensor_poses(&m, q).map(|(r, _)| r.transpose() * Vector3::z())
    };
    let mut q = [0.0; N_JOINTS];
    // Accumulated turns of the mounts (small: summed as vectors for the prior).
    let mut turned = [Vector3::zeros(); 3];
    // Sensor by sensor down the chain, as the filters run: the tibia's mount with the
    // ankle's posture, then the thigh's with the knee's (the ankle's kept), then the
    // back's with the hip's. A sensor never moves what is upstream of it, so downstream
    // parameters still leave upstream angles exactly unchanged (algorithm.md §7).
    const STAGES: [(usize, usize); 3] = [(0, 3), (3, 4), (4, N_JOINTS)];
    for (i, &(j0, j1)) in STAGES.iter().enumerate() {
        if !usable[i] || mount_sd[i] <= 0.0 {
            continue;
        }
        if mount_sd[i] >= FREE_MOUNT_SD {
            // A free mount takes up its whole disagreement (the posture's share, about
            // (σ_p/σ_free)², is nil): the smallest turn that puts the measured gravity on
            // the segment's up axis at the posture so far (the segment's own joints at 0).
            let mut m = *model;
            for (dst, r) in m.mounts.iter_mut().zip(&mounts) {
                dst.rotation = *r;
            }
            let c = crate::kinematics::chain(
                &m,
                &crate::kinematics::JointState {
                    q,
                    ..Default::default()
                },
            );
            let seg = [c.shank, c.thigh, c.pelvis][i].rotation;
            let up = mounts[i] * target[i];
            mounts[i] = align(&up, &(seg.transpose() * Vector3::z())) * mounts[i];
            continue;
        }
        for _ in 0..3 {
            let u0 = predict(&mounts, &q)[i];
            let r = target[i] - u0;
            // Unknowns: δᵢ (3, the mount's turn in the segment frame:
            // R_seg←S ← exp([δ]×)·R_seg←S), then this stage's joint coordinates.
            let n = 3 + (j1 - j0);
            let mut h = SMatrix::<f64, 3, 6>::zeros();
            const EPS: f64 = 1e-6;
            for c in 0..3 {
                let mut mp = mounts;
                mp[i] = turn(&Vector3::ith(c, EPS)) * mounts[i];
                h.set_column(c, &((predict(&mp, &q)[i] - u0) / EPS));
            }
            for (c, j) in (j0..j1).enumerate() {
                let mut qp = q;
                qp[j] += EPS;
                h.set_column(3 + c, &((predict(&mounts, &qp)[i] - u0) / EPS));
            }
            let mut a = h.transpose() * h / (MEAS_SD * MEAS_SD);
            let mut b = h.transpose() * r / (MEAS_SD * MEAS_SD);
            let sd = mount_sd[i];
            for c in 0..3 {
                a[(c, c)] += 1.0 / (sd * sd);
                b[c] -= turned[i][c] / (sd * sd);
            }
            for c in 3..6 {
                if c < n {
                    let j = j0 + c - 3;
                    a[(c, c)] += 1.0 / (posture_sd * posture_sd);
                    b[c] -= q[j] / (posture_sd * posture_sd);
                } else {
                    // (unused slot)
                    a[(c, c)] = 1.0;
                    b[c] = 0.0;
                }
            }
            let Some(x) = a.cholesky().map(|c| c.solve(&b)) else {
                break;
            };
            let d = Vector3::new(x[0], x[1], x[2]);
            mounts[i] = turn(&d) * mounts[i];
            turned[i] += d;
            for (c, j) in (j0..j1).enumerate() {
                q[j] += x[3 + c];
            }
        }
    }
    mounts
}

/// How [`tilt_alignment`] turns each mount when a sensor's still accelerometer changes:
/// `d[i][j]` is the turn of mount `i` in its segment frame (rad,
/// `R_seg←S ← exp([δ]×)·R_seg←S`) per m/s² of change of sensor `j`'s accelerometer (sensor
/// frame), `δᵢ = Σⱼ d[i][j]·Δaⱼ`, by central differences (±0.01 m/s²) at `accel`; the other
/// arguments as for [`tilt_alignment`]. The alignment runs down the chain, so `d[i][j]` is 0
/// for `j > i` (a sensor moves only its own mount and, through the standing posture it
/// implies, those downstream of it); a mount not aligned gets 0; a change along the
/// measured gravity turns no mount (the alignment uses its direction). The filters use it
/// to predict with the mounts the alignment would have made from the accelerometers less
/// their estimated biases ([`crate::filters::FilterChain::set_bias_coupling`]). Runs 18
/// alignments, once per alignment, off the per-step path.
pub fn tilt_alignment_coupling(
    model: &crate::kinematics::LegModel,
    accel: &[Vector3<f64>; 3],
    mount_sd: [f64; 3],
    posture_sd: f64,
) -> [[Matrix3<f64>; 3]; 3] {
    const EPS: f64 = 0.01;
    let mut d = [[Matrix3::zeros(); 3]; 3];
    for j in 0..3 {
        let usable = accel[j].iter().all(|v| v.is_finite()) && accel[j].norm() > 1.0;
        if !usable {
            continue;
        }
        for c in 0..3 {
            let mut plus = *accel;
            let mut minus = *accel;
            plus[j][c] += EPS;
            minus[j][c] -= EPS;
            let mp = tilt_alignment(model, &plus, mount_sd, posture_sd);
            let mm = tilt_alignment(model, &minus, mount_sd, posture_sd);
            for i in j..3 {
                let turn = crate::orientation::rotation_vector(
                    Rotation3::from_matrix(&(mp[i] * mm[i].transpose())).matrix(),
                );
                d[i][j].set_column(c, &(turn / (2.0 * EPS)));
            }
        }
    }
    d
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

    use crate::anthropometrics::{BodyMeasures, Sex, nominal_model};
    use crate::kinematics::{LegModel, N_JOINTS, Side, sensor_poses};

    fn model(side: Side) -> LegModel {
        nominal_model(&BodyMeasures::from_height(1.72, Sex::Male), side)
    }

    /// What each sensor's accelerometer reads at rest in pose `q` with the true `mounts`,
    /// plus `bias` (m/s², sensor frames).
    fn still_accel(
        m: &LegModel,
        q: &[f64; N_JOINTS],
        bias: [Vector3<f64>; 3],
    ) -> [Vector3<f64>; 3] {
        let poses = sensor_poses(m, q);
        std::array::from_fn(|i| poses[i].0.transpose() * Vector3::z() * 9.81 + bias[i])
    }

    fn angle(a: &Matrix3<f64>, b: &Matrix3<f64>) -> f64 {
        // (clamped: rounding can put the cosine of a nil angle just above 1)
        (((a.transpose() * b).trace() - 1.0) / 2.0)
            .clamp(-1.0, 1.0)
            .acos()
    }

    fn deg(x: f64) -> f64 {
        x.to_radians()
    }

    #[test]
    fn free_mounts_are_aligned_fully_as_before() {
        for side in [Side::Right, Side::Left] {
            let m = model(side);
            // Mounts tilted by several degrees against a neutral standing.
            let mut tilted = m;
            for (i, mt) in tilted.mounts.iter_mut().enumerate() {
                let d = Vector3::new(deg(3.0 + i as f64), deg(-5.0), deg(2.0));
                mt.rotation = Rotation3::from_scaled_axis(d).into_inner() * mt.rotation;
            }
            let accel = still_accel(&m, &[0.0; N_JOINTS], [Vector3::zeros(); 3]);
            let got = tilt_alignment(&tilted, &accel, [FREE_MOUNT_SD; 3], STANDING_POSTURE_SD);
            for i in 0..3 {
                // bit for bit the plain alignment the pipeline used before
                let up = tilted.mounts[i].rotation * accel[i].normalize();
                let want = align(&up, &Vector3::z()) * tilted.mounts[i].rotation;
                assert_eq!(got[i], want, "{side:?} sensor {i}");
            }
        }
    }

    /// A system the solver cannot factor (here a NaN posture σ) leaves every mount exactly
    /// as given instead of turning it by NaN; an infinite σ (no posture prior) still
    /// gives finite mounts.
    #[test]
    fn an_unsolvable_alignment_leaves_the_mounts_as_given() {
        let m = model(Side::Left);
        // Mounts off by a couple of degrees, so that a solvable system would turn them.
        let accel = still_accel(
            &m,
            &[0.0, 0.02, -0.03, 0.0, 0.02, 0.01, 0.0],
            [Vector3::zeros(); 3],
        );
        for posture in [f64::NAN, f64::INFINITY] {
            let got = tilt_alignment(&m, &accel, [EXPLICIT_MOUNT_TILT_SD; 3], posture);
            for (i, (g, mt)) in got.iter().zip(&m.mounts).enumerate() {
                assert!(g.iter().all(|v| v.is_finite()), "{posture}: sensor {i}");
                if posture.is_nan() {
                    assert_eq!(*g, mt.rotation, "sensor {i}");
                }
            }
        }
        // (the same system with a finite σ does turn them)
        let got = tilt_alignment(&m, &accel, [EXPLICIT_MOUNT_TILT_SD; 3], STANDING_POSTURE_SD);
        assert!(angle(&got[0], &m.mounts[0].rotation) > 1e-3);
    }

    #[test]
    fn consistent_explicit_mounts_stay_and_untouched_ones_are_exact() {
        let m = model(Side::Right);
        let accel = still_accel(&m, &[0.0; N_JOINTS], [Vector3::zeros(); 3]);
        let got = tilt_alignment(&m, &accel, [EXPLICIT_MOUNT_TILT_SD; 3], STANDING_POSTURE_SD);
        for (i, (g, mt)) in got.iter().zip(&m.mounts).enumerate() {
            assert!(angle(g, &mt.rotation) < 1e-6, "sensor {i}");
        }
        // A mount with no freedom is returned as given, bit for bit, whatever the others do;
        // an unusable accelerometer leaves its mount alone and spoils nothing else.
        let mut bad = accel;
        bad[2] = Vector3::new(f64::NAN, 0.0, 0.0);
        // 0.2 m/s² across gravity: a tilt of 1.2°.
        let across = if accel[1].normalize().x.abs() < 0.9 {
            Vector3::x()
        } else {
            Vector3::y()
        };
        let bias = accel[1].cross(&across).normalize() * 0.2;
        bad[1] += bias;
        let got = tilt_alignment(
            &m,
            &bad,
            [0.0, FREE_MOUNT_SD, EXPLICIT_MOUNT_TILT_SD],
            STANDING_POSTURE_SD,
        );
        assert_eq!(got[0], m.mounts[0].rotation);
        assert!(got.iter().all(|r| r.iter().all(|v| v.is_finite())));
        assert!(angle(&got[2], &m.mounts[2].rotation) < 1e-6);
        let turned = angle(&got[1], &m.mounts[1].rotation);
        assert!(turned > 0.9 * (0.2 / 9.81), "thigh turned {turned}");
    }

    /// The coupling predicts the re-alignment: aligning with the accelerometers less a
    /// bias `b` (20 mg on a sensor) gives the mounts turned by `−Σⱼ D[i][j]·bⱼ`, to second
    /// order (within 3 % of the turn, and the turn is ≥ 0.3°), for free and explicit mounts,
    /// both legs, on a standing 1–2° off neutral. Down the chain only (`D[i][j] = 0` for
    /// `j > i`), a mount not aligned never turns, and a change along gravity turns nothing.
    #[test]
    fn the_coupling_predicts_the_realignment() {
        for side in [Side::Right, Side::Left] {
            let m = model(side);
            let mut q = [0.0; N_JOINTS];
            for (j, v) in [(1, 1.0), (2, -1.5), (3, 2.0), (4, 1.2), (5, -1.0)] {
                q[j] = deg(v);
            }
            let accel = still_accel(&m, &q, [Vector3::new(0.1, -0.15, 0.05); 3]);
            for sd in [
                [FREE_MOUNT_SD; 3],
                [EXPLICIT_MOUNT_TILT_SD; 3],
                [0.0, 1.0, 0.02],
            ] {
                let d = tilt_alignment_coupling(&m, &accel, sd, STANDING_POSTURE_SD);
                let base = tilt_alignment(&m, &accel, sd, STANDING_POSTURE_SD);
                for i in 0..3 {
                    for (j, dij) in d[i].iter().enumerate().skip(i + 1) {
                        assert_eq!(*dij, Matrix3::zeros(), "{side:?} {sd:?} {i} {j}");
                    }
                    // along the measured gravity: no turn (relative to the turn per m/s²
                    // across it, ≈ 1/g)
                    let along = d[i][i] * accel[i].normalize();
                    assert!(along.norm() < 1e-4, "{side:?} {sd:?} sensor {i}: {along}");
                }
                if sd[0] == 0.0 {
                    assert_eq!(d[0][0], Matrix3::zeros());
                }
                // an unusable accelerometer turns nothing and spoils no other block
                let mut bad = accel;
                bad[2] = Vector3::new(f64::NAN, 0.0, 9.8);
                let d_bad = tilt_alignment_coupling(&m, &bad, sd, STANDING_POSTURE_SD);
                assert_eq!(d_bad[2][2], Matrix3::zeros(), "{side:?} {sd:?}");
                assert!(
                    d_bad
                        .iter()
                        .flatten()
                        .all(|b| b.iter().all(|v| v.is_finite()))
                );
                assert_eq!(d_bad[1], d[1], "{side:?} {sd:?}");
                for k in 0..3 {
                    let mut b = [Vector3::zeros(); 3];
                    b[k] = accel[k].cross(&Vector3::new(0.3, 1.0, -0.2)).normalize() * 0.196;
                    let moved: [Vector3<f64>; 3] = std::array::from_fn(|i| accel[i] - b[i]);
                    let got = tilt_alignment(&m, &moved, sd, STANDING_POSTURE_SD);
                    for i in 0..3 {
                        let mut turn = Vector3::zeros();
                        for (j, bj) in b.iter().enumerate() {
                            turn -= d[i][j] * bj;
                        }
                        let want = Rotation3::from_scaled_axis(turn).into_inner() * base[i];
                        let actual = angle(&got[i], &base[i]);
                        let miss = angle(&got[i], &want);
                        if sd[i] == 0.0 {
                            assert_eq!(got[i], base[i], "{side:?} {sd:?}");
                            continue;
                        }
                        if i == k {
                            assert!(actual > deg(0.3), "{side:?} {sd:?} {i}: {actual}");
                        }
                        assert!(
                            miss <= 0.03 * actual + 1e-6,
                            "{side:?} {sd:?} bias on {k}, mount {i}: turned {:.4}°, predicted \
                             within {:.4}°",
                            actual.to_degrees(),
                            miss.to_degrees()
                        );
                    }
                }
            }
        }
    }

    /// Explicit (exact) mounts, the subject standing 1–2° off neutral, no bias: full
    /// alignment would turn every mount by the posture; the weighed alignment turns them by
    /// less. With a bias and a neutral posture it turns them part of the way towards
    /// gravity (the bias is partly taken for posture): between the two priors.
    #[test]
    fn explicit_mounts_weigh_their_tilt_against_the_posture() {
        for side in [Side::Right, Side::Left] {
            let m = model(side);
            let mut q = [0.0; N_JOINTS];
            // ankle adduction and flexion, knee flexion, hip flexion and adduction (joint
            // coordinates)
            for (j, v) in [(1, 1.0), (2, -1.5), (3, 2.0), (4, 1.2), (5, -1.0)] {
                q[j] = deg(v);
            }
            let accel = still_accel(&m, &q, [Vector3::zeros(); 3]);
            let got = tilt_alignment(&m, &accel, [EXPLICIT_MOUNT_TILT_SD; 3], STANDING_POSTURE_SD);
            let full = tilt_alignment(&m, &accel, [FREE_MOUNT_SD; 3], STANDING_POSTURE_SD);
            // The tibia's tilt is all ankle posture (two coordinates, two tilts): the
            // scalar split σ_b² / (σ_b² + σ_p²) of each. The thigh and the back also see
            // upstream posture their own joint cannot take up.
            let (sb, sp) = (EXPLICIT_MOUNT_TILT_SD, STANDING_POSTURE_SD);
            let w = sb * sb / (sb * sb + sp * sp);
            for i in 0..3 {
                let e = angle(&got[i], &m.mounts[i].rotation);
                let e_full = angle(&full[i], &m.mounts[i].rotation);
                if i == 0 {
                    assert!(
                        (e / e_full - w).abs() < 0.03,
                        "{side:?} tibia: turned {:.3}° of {:.3}°, expected a share {w:.3}",
                        e.to_degrees(),
                        e_full.to_degrees()
                    );
                }
                assert!(
                    e < 0.9 * e_full && e_full > deg(0.5),
                    "{side:?} sensor {i}: turned {:.2}° (full alignment {:.2}°)",
                    e.to_degrees(),
                    e_full.to_degrees()
                );
            }
            // Bias only: 20 mg on each sensor's x and y.
            let b = Vector3::new(0.196, -0.196, 0.0);
            let accel = still_accel(&m, &[0.0; N_JOINTS], [b; 3]);
            let got = tilt_alignment(&m, &accel, [EXPLICIT_MOUNT_TILT_SD; 3], STANDING_POSTURE_SD);
            let full = tilt_alignment(&m, &accel, [FREE_MOUNT_SD; 3], STANDING_POSTURE_SD);
            for i in 0..3 {
                let e = angle(&got[i], &m.mounts[i].rotation);
                let e_full = angle(&full[i], &m.mounts[i].rotation);
                assert!(
                    e > 0.2 * e_full && e < 0.9 * e_full,
                    "{side:?} sensor {i}: turned {:.2}° of {:.2}°",
                    e.to_degrees(),
                    e_full.to_degrees()
                );
            }
        }
    }

    #[test]
    fn moving_table_is_reported() {
        let samples: Vec<ImuSample> = (0..300)
            .map(|i| ImuSample {
                sensor: imupose_types::SensorId::Tibia,
                time_s: i as f64 * 0.01,
                gyro: [0.5 * (i as f64 * 0.3).sin(), 0.0, 0.0],
                accel: [0.0, 0.0, 9.8],
                mag: None,
            })
            .collect();
        let refs: Vec<&ImuSample> = samples.iter().collect();
        let e = calibrate_sensor(0, &refs, &Matrix3::identity()).unwrap_err();
        assert!(matches!(e, CalibrationError::NoStillTable { .. }));
    }
}
