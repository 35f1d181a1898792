//! The filters' closed-form measurement Jacobians against central differences of the
//! measurement functions written the direct way (forward kinematics, then the sensor).

use super::*;
use crate::anthropometrics::{BodyMeasures, Sex, nominal_model};
use crate::kinematics::{Mount, Side};

/// Central differences of `h` at `x` (per-column steps: angle, rate, acceleration).
fn central<const NX: usize, const NZ: usize>(
    x: &SVector<f64, NX>,
    h: impl Fn(&SVector<f64, NX>) -> SVector<f64, NZ>,
) -> SMatrix<f64, NZ, NX> {
    let mut jac = SMatrix::<f64, NZ, NX>::zeros();
    for m in 0..NX {
        let eps = [1e-6, 1e-5, 1e-4][m % 3];
        let (mut xp, mut xm) = (*x, *x);
        xp[m] += eps;
        xm[m] -= eps;
        jac.set_column(m, &((h(&xp) - h(&xm)) / (2.0 * eps)));
    }
    jac
}

/// `|a − b| ≤ tol·(1 + |b|)` entrywise.
fn assert_close<const R: usize, const C: usize>(
    what: &str,
    a: &SMatrix<f64, R, C>,
    b: &SMatrix<f64, R, C>,
    tol: f64,
) {
    for r in 0..R {
        for c in 0..C {
            let (x, y) = (a[(r, c)], b[(r, c)]);
            assert!(
                (x - y).abs() <= tol * (1.0 + y.abs()),
                "{what} ({r}, {c}): {x} vs {y}"
            );
        }
    }
}

/// Models with the sensors off their segments' axes, both legs, ideal and oblique knee
/// axes, knee and hip centre offsets.
fn models() -> Vec<LegModel> {
    let mut out = Vec::new();
    for side in [Side::Right, Side::Left] {
        let mut m = nominal_model(&BodyMeasures::from_height(1.8, Sex::Female), side);
        m.mounts = [0.2, -0.4, 0.7].map(|a| Mount {
            rotation: *nalgebra::Rotation3::from_euler_angles(a, 0.5 * a, -0.3 * a).matrix(),
            position: Vector3::new(0.05 * a, 0.07, 0.12 + 0.1 * a),
        });
        out.push(m);
        m.knee_offset = [0.01, -0.02];
        m.hip_offset = [0.03, 0.015];
        m.knee_axis = Vector3::new(0.12, 1.0, -0.08).normalize();
        out.push(m);
    }
    out
}

/// A state with every angle, rate and acceleration non-zero.
fn state(seed: f64) -> SVector<f64, 9> {
    SVector::<f64, 9>::from_fn(|i, _| {
        let v = ((i as f64 + 1.0) * 1.7 + seed).sin();
        [0.4, 2.0, 15.0][i % 3] * v
    })
}

fn parents(model: &LegModel, seed: f64) -> (FrameState, FrameState) {
    let (q, qd, qdd) = split3(&state(seed + 0.3));
    let shank = shank_frame(model.side, &q, &qd, &qdd);
    let thigh = thigh_frame_gs(
        model,
        &shank,
        [-0.6, -1.5, 4.0],
        [[0.1, 0.3, -2.0], [-0.05, 0.2, 1.0]],
    );
    (shank, thigh)
}

#[test]
fn ankle_jacobian_equals_finite_differences() {
    for model in models() {
        for seed in [0.0, 1.0, 2.5] {
            let x = state(seed);
            let h = |x: &SVector<f64, 9>| {
                let (q, qd, qdd) = split3(x);
                signals6(&shank_frame(model.side, &q, &qd, &qdd), &model.mounts[0])
            };
            let (hx, jac, frame) = ankle_measurement(&model, &model.mounts[0], &x);
            assert_close("ankle h", &hx, &h(&x), 1e-12);
            let (q, qd, qdd) = split3(&x);
            assert_eq!(frame, shank_frame(model.side, &q, &qd, &qdd));
            assert_close("ankle J", &jac, &central(&x, h), 1e-6);
        }
    }
}

#[test]
fn hinge_knee_jacobian_equals_finite_differences() {
    for model in models() {
        for seed in [0.0, 1.0, 2.5] {
            let (shank, _) = parents(&model, seed);
            let x = SVector::<f64, 3>::new(-0.7, 1.2, -6.0 + seed);
            let h = |x: &SVector<f64, 3>| {
                signals6(
                    &thigh_frame(&model, &shank, x[0], x[1], x[2]),
                    &model.mounts[1],
                )
            };
            let (hx, jac) = knee_measurement(&model, &model.mounts[1], &shank, &x);
            assert_close("knee h", &hx, &h(&x), 1e-12);
            assert_close("knee J", &jac, &central(&x, h), 1e-6);
        }
    }
}

#[test]
fn secondary_knee_jacobian_equals_finite_differences() {
    for model in models() {
        for (seed, gain) in [(0.0, 0.0), (1.0, 0.26), (2.5, -0.1)] {
            let (shank, _) = parents(&model, seed);
            let mut x = state(seed);
            x[0] = -0.5 - 0.2 * seed; // flexed (the coupling's slope is not 0)
            let h = |x: &SVector<f64, 9>| {
                let (q, qd, qdd) = split3(x);
                let f = thigh_frame_gs(
                    &model,
                    &shank,
                    [q[0], qd[0], qdd[0]],
                    [[q[1], qd[1], qdd[1]], [q[2], qd[2], qdd[2]]],
                );
                let s = signals6(&f, &model.mounts[1]);
                SVector::<f64, 8>::from_column_slice(&[
                    s[0],
                    s[1],
                    s[2],
                    s[3],
                    s[4],
                    s[5],
                    q[1] - gain * coupling(-q[0]),
                    q[2],
                ])
            };
            let (hx, jac) = knee3_measurement(&model, &model.mounts[1], &shank, gain, &x);
            assert_close("knee3 h", &hx, &h(&x), 1e-12);
            assert_close("knee3 J", &jac, &central(&x, h), 1e-6);
            if gain != 0.0 {
                assert!(jac[(6, 0)] != 0.0);
            }
        }
    }
}

#[test]
fn hip_jacobian_equals_finite_differences() {
    for model in models() {
        for seed in [0.0, 1.0, 2.5] {
            let (_, thigh) = parents(&model, seed);
            let x = state(seed + 0.7);
            let h = |x: &SVector<f64, 9>| {
                let (q, qd, qdd) = split3(x);
                let pelvis = pelvis_frame(&model, &thigh, &q, &qd, &qdd);
                let s = signals6(&pelvis, &model.mounts[2]);
                SVector::<f64, 7>::from_column_slice(&[
                    s[0],
                    s[1],
                    s[2],
                    s[3],
                    s[4],
                    s[5],
                    pelvis_heading(&pelvis),
                ])
            };
            let (hx, jac) = hip_measurement(&model, &model.mounts[2], &thigh, &x);
            assert_close("hip h", &hx, &h(&x), 1e-12);
            assert_close("hip J", &jac, &central(&x, h), 1e-6);
        }
    }
}

/// The accelerometer-bias columns: the bias itself plus the mount turned by `−D·b` (and by
/// an upstream sensor's share), against central differences of the direct way (turn the
/// mount, predict, add the bias), at a bias and turn away from 0.
#[test]
fn accel_bias_jacobian_equals_finite_differences() {
    for model in models() {
        for seed in [0.0, 1.0, 2.5] {
            let d = Matrix3::from_fn(|r, c| 0.04 * ((r * 3 + c) as f64 + seed).sin());
            let upstream = Vector3::new(0.03, -0.02, 0.05);
            let x = SVector::<f64, 12>::from_fn(|i, _| {
                if i < 9 {
                    state(seed)[i]
                } else {
                    [0.15, -0.2, 0.1][i - 9] * (1.0 + seed)
                }
            });
            let turn_of = |x: &SVector<f64, 12>| -(d * Vector3::new(x[9], x[10], x[11])) + upstream;
            let h = |x: &SVector<f64, 12>| {
                let m = biased_mount(&model.mounts[0], &turn_of(x));
                let (q, qd, qdd) = split3(x);
                let mut s = signals6(&shank_frame(model.side, &q, &qd, &qdd), &m);
                for r in 0..3 {
                    s[3 + r] += x[9 + r];
                }
                s
            };
            let turn = turn_of(&x);
            let mount = biased_mount(&model.mounts[0], &turn);
            let (mut hx, mut jac, _) = ankle_measurement(&model, &mount, &x);
            let b = Vector3::new(x[9], x[10], x[11]);
            add_bias(&mut hx, &mut jac, 9, &b, &mount, &turn, &d);
            assert_close("bias h", &hx, &h(&x), 1e-12);
            let fd = central(&x, h);
            assert_close("bias J", &jac, &fd, 1e-6);
            // the bias columns are not trivially the identity
            assert!((jac[(0, 9)]).abs() > 1e-3, "{}", jac[(0, 9)]);
        }
    }
}
