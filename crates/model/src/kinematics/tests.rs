use super::*;
use approx::assert_abs_diff_eq;
use rand::{RngExt, SeedableRng, rngs::StdRng};

fn golden() -> serde_json::Value {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/kinematics-golden.json"
    );
    let text = std::fs::read_to_string(path)
        .expect("crates/model/tests/data/kinematics-golden.json (vendored from shared/docs)");
    serde_json::from_str(&text).unwrap()
}

const ANGLES: [&str; 7] = [
    "ankle_internal_rotation",
    "ankle_adduction",
    "ankle_flexion",
    "knee_flexion",
    "hip_flexion",
    "hip_adduction",
    "hip_internal_rotation",
];

fn vec3(v: &serde_json::Value) -> Vector3<f64> {
    Vector3::new(
        v[0].as_f64().unwrap(),
        v[1].as_f64().unwrap(),
        v[2].as_f64().unwrap(),
    )
}

fn mount(v: &serde_json::Value) -> Mount {
    let o = &v["orientation"];
    let q = [0, 1, 2, 3].map(|i| o[i].as_f64().unwrap());
    Mount {
        rotation: quat_to_matrix(q),
        position: vec3(&v["position"]),
    }
}

#[test]
fn reproduces_the_golden_sensor_signals_for_both_legs() {
    let g = golden();
    let cases = g["cases"].as_array().unwrap();
    assert_eq!(cases.len(), 12);
    let mut legs = std::collections::HashSet::new();
    for (n, case) in cases.iter().enumerate() {
        let side = match case["leg"].as_str().unwrap() {
            "right" => Side::Right,
            _ => Side::Left,
        };
        legs.insert(side.name());
        let get = |key: &str| -> [f64; 7] {
            std::array::from_fn(|i| case[key][ANGLES[i]].as_f64().unwrap().to_radians())
        };
        let js = JointState::from_anatomical(
            &get("angles_deg"),
            &get("rates_deg_s"),
            &get("accelerations_deg_s2"),
        );
        let s = &case["sensors"];
        let model = LegModel {
            side,
            tibia_length: case["tibia_length"].as_f64().unwrap(),
            thigh_length: case["thigh_length"].as_f64().unwrap(),
            knee_offset: [0.0; 2],
            hip_offset: [0.0; 2],
            knee_axis: Vector3::y(),
            mounts: [mount(&s["tibia"]), mount(&s["thigh"]), mount(&s["back"])],
        };
        let out = sensor_signals(&model, &js);
        for (k, name) in ["tibia", "thigh", "back"].iter().enumerate() {
            let e = &case["expected"][name];
            let (gyro, acc) = (vec3(&e["gyro"]), vec3(&e["accel"]));
            let dg = (out[k].gyro - gyro).amax();
            let da = (out[k].accel - acc).amax();
            assert!(
                dg < 1e-4 && da < 1e-4,
                "case {n} {name}: gyro {} vs {gyro}, accel {} vs {acc}",
                out[k].gyro,
                out[k].accel
            );
        }
    }
    assert_eq!(legs.len(), 2);
}

fn random_model(rng: &mut StdRng, side: Side) -> LegModel {
    let mut m = || {
        let axis = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        );
        let angle = rng.random_range(-3.0..3.0);
        Mount {
            rotation: nalgebra::Rotation3::from_scaled_axis(axis.normalize() * angle).into_inner(),
            position: Vector3::new(
                rng.random_range(-0.15..0.15),
                rng.random_range(-0.15..0.15),
                rng.random_range(0.0..0.4),
            ),
        }
    };
    let mounts = [m(), m(), m()];
    LegModel {
        side,
        tibia_length: rng.random_range(0.35..0.5),
        thigh_length: rng.random_range(0.35..0.5),
        knee_offset: [rng.random_range(-0.02..0.02), rng.random_range(-0.02..0.02)],
        hip_offset: [rng.random_range(-0.02..0.02), rng.random_range(-0.02..0.02)],
        // half the random models get an oblique knee
        knee_axis: if rng.random_range(0.0..1.0) < 0.5 {
            Vector3::y()
        } else {
            Vector3::new(
                rng.random_range(-0.3..0.3),
                1.0,
                rng.random_range(-0.3..0.3),
            )
            .normalize()
        },
        mounts,
    }
}

fn vee_of_skew(m: &Matrix3<f64>) -> Vector3<f64> {
    Vector3::new(
        m[(2, 1)] - m[(1, 2)],
        m[(0, 2)] - m[(2, 0)],
        m[(1, 0)] - m[(0, 1)],
    ) * 0.5
}

#[test]
fn signals_match_finite_differences_of_forward_kinematics() {
    let mut rng = StdRng::seed_from_u64(7);
    // Central differences with one Richardson step (error O(h⁴)), so that the comparison
    // tests the model and not the truncation error of the differences.
    let h = 1e-3;
    let mut worst: f64 = 0.0;
    for trial in 0..200 {
        let side = if trial % 2 == 0 {
            Side::Right
        } else {
            Side::Left
        };
        let model = random_model(&mut rng, side);
        let q0: [f64; 7] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
        let qd: [f64; 7] = std::array::from_fn(|_| rng.random_range(-2.0..2.0));
        let qdd: [f64; 7] = std::array::from_fn(|_| rng.random_range(-10.0..10.0));
        // half of the trials with the knee's secondary rotations (IR, Add) moving too
        let sec = if trial % 4 < 2 { 1.0 } else { 0.0 };
        let k0: [f64; 2] = std::array::from_fn(|_| sec * rng.random_range(-0.4..0.4));
        let kd: [f64; 2] = std::array::from_fn(|_| sec * rng.random_range(-1.0..1.0));
        let kdd: [f64; 2] = std::array::from_fn(|_| sec * rng.random_range(-5.0..5.0));
        let at = |t: f64| JointState {
            q: std::array::from_fn(|i| q0[i] + qd[i] * t + 0.5 * qdd[i] * t * t),
            knee2: std::array::from_fn(|i| k0[i] + kd[i] * t + 0.5 * kdd[i] * t * t),
            ..Default::default()
        };
        let poses = |t: f64| sensor_poses_of(&model, &at(t));
        let (p0, p1, m1, p2, m2) = (
            poses(0.0),
            poses(h),
            poses(-h),
            poses(2.0 * h),
            poses(-2.0 * h),
        );
        let sig = sensor_signals(
            &model,
            &JointState {
                q: q0,
                qd,
                qdd,
                knee2: k0,
                knee2d: kd,
                knee2dd: kdd,
            },
        );
        for k in 0..3 {
            let r = p0[k].0;
            let d1 = |a: &Matrix3<f64>, b: &Matrix3<f64>, step: f64| (a - b) / (2.0 * step);
            let rdot = (d1(&p1[k].0, &m1[k].0, h) * 4.0 - d1(&p2[k].0, &m2[k].0, 2.0 * h)) / 3.0;
            let omega_body = vee_of_skew(&(r.transpose() * rdot));
            let d2 = |a: &Vector3<f64>, b: &Vector3<f64>, step: f64| {
                (a - 2.0 * p0[k].1 + b) / (step * step)
            };
            let pddot = (d2(&p1[k].1, &m1[k].1, h) * 4.0 - d2(&p2[k].1, &m2[k].1, 2.0 * h)) / 3.0;
            let f_body = r.transpose() * (pddot + Vector3::new(0.0, 0.0, GRAVITY));
            let dg = (sig[k].gyro - omega_body).amax();
            let da = (sig[k].accel - f_body).amax();
            worst = worst.max(dg).max(da);
            assert!(
                dg < 1e-6,
                "trial {trial} sensor {k}: gyro {} vs fd {}",
                sig[k].gyro,
                omega_body
            );
            assert!(
                da < 1e-6,
                "trial {trial} sensor {k}: accel {} vs fd {}",
                sig[k].accel,
                f_body
            );
        }
    }
    assert!(worst > 0.0);
}

/// The DH table of algorithm.md §1.2, evaluated literally, for the right leg.
fn dh_frames(q: &[f64; 7], lt: f64, lh: f64) -> [(Matrix3<f64>, Vector3<f64>); 7] {
    use std::f64::consts::FRAC_PI_2 as H;
    let rows = [
        (q[0] + H, 0.0, -H),
        (q[1] + H, 0.0, H),
        (q[2], -lt, 0.0),
        (q[3], -lh, 0.0),
        (q[4], 0.0, -H),
        (q[5] + H, 0.0, H),
        (q[6], 0.0, 0.0),
    ];
    let mut r = Matrix3::identity();
    let mut p = Vector3::zeros();
    let mut out = [(r, p); 7];
    for (i, (theta, a, alpha)) in rows.iter().enumerate() {
        let rz = Axis::new(2, 1).rotation(*theta);
        let rx = Axis::new(0, 1).rotation(*alpha);
        p += r * rz * Vector3::new(*a, 0.0, 0.0);
        r = r * rz * rx;
        if i == 6 {
            // constant tool rotation C7 = Ry(−90°)
            r *= Axis::new(1, 1).rotation(-H);
        }
        out[i] = (r, p);
    }
    out
}

#[test]
fn chain_equals_the_dh_table_up_to_the_constant_link_rotation() {
    let m = Matrix3::new(0.0, -1.0, 0.0, 0.0, 0.0, 1.0, -1.0, 0.0, 0.0);
    let mut rng = StdRng::seed_from_u64(3);
    for _ in 0..100 {
        let q: [f64; 7] = std::array::from_fn(|_| rng.random_range(-1.2..1.2));
        let model = random_model(&mut rng, Side::Right);
        let model = LegModel {
            knee_offset: [0.0; 2],
            hip_offset: [0.0; 2],
            knee_axis: Vector3::y(),
            ..model
        };
        let dh = dh_frames(&q, model.tibia_length, model.thigh_length);
        let c = chain(
            &model,
            &JointState {
                q,
                ..Default::default()
            },
        );
        // frames 3, 4, 7 carry the tibia, thigh, pelvis; origins: knee, hip, hip
        assert_abs_diff_eq!(dh[2].0, c.shank.rotation * m, epsilon = 1e-12);
        assert_abs_diff_eq!(dh[3].0, c.thigh.rotation * m, epsilon = 1e-12);
        assert_abs_diff_eq!(dh[6].0, c.pelvis.rotation * m, epsilon = 1e-12);
        assert_abs_diff_eq!(dh[2].1, c.thigh.position, epsilon = 1e-12);
        assert_abs_diff_eq!(dh[3].1, c.pelvis.position, epsilon = 1e-12);
    }
}

#[test]
fn sign_conventions_are_anatomical() {
    let model = LegModel {
        side: Side::Right,
        tibia_length: 0.4,
        thigh_length: 0.4,
        knee_offset: [0.0; 2],
        hip_offset: [0.0; 2],
        knee_axis: Vector3::y(),
        mounts: [Mount {
            rotation: Matrix3::identity(),
            position: Vector3::zeros(),
        }; 3],
    };
    let pose = |i: usize, deg: f64, side: Side| {
        let mut a = [0.0; 7];
        a[i] = deg.to_radians();
        let js = JointState::from_anatomical(&a, &[0.0; 7], &[0.0; 7]);
        chain(&LegModel { side, ..model }, &js)
    };
    for side in [Side::Right, Side::Left] {
        let med = side.medial_sign();
        // dorsiflexion: knee moves anterior
        assert!(pose(2, 10.0, side).thigh.position.x > 0.0);
        // ankle adduction: knee moves medially
        assert!(pose(1, 10.0, side).thigh.position.y * med > 0.0);
        // ankle IR: the shank's anterior face turns medially
        assert!(pose(0, 10.0, side).shank.rotation.column(0).y * med > 0.0);
        // knee flexion: hip moves posterior of the knee
        assert!(pose(3, 30.0, side).pelvis.position.x < 0.0);
        // hip flexion: pelvis tilts anteriorly (its up axis leans forward)
        assert!(pose(4, 10.0, side).pelvis.rotation.column(2).x > 0.0);
        // hip adduction, femur fixed: the contralateral side of the pelvis drops, i.e. the
        // pelvis's lateral-to-medial axis points down
        let pel = pose(5, 10.0, side).pelvis;
        assert!(pel.rotation.column(1).z * med < 0.0);
        // hip IR (femur relative to pelvis): the pelvis turns away, its anterior axis towards lateral
        assert!(pose(6, 10.0, side).pelvis.rotation.column(0).y * med < 0.0);
    }
}

#[test]
fn quaternion_round_trip() {
    let q = [0.2706, -0.6533, -0.2706, -0.6533];
    let r = quat_to_matrix(q);
    let back = matrix_to_quat(&r);
    for i in 0..4 {
        assert!((back[i] - q[i]).abs() < 1e-3);
    }
    assert_abs_diff_eq!(r * r.transpose(), Matrix3::identity(), epsilon = 1e-9);
}

#[test]
fn knee_flexion_of_an_oblique_axis_is_the_first_decomposition_angle() {
    let mut rng = StdRng::seed_from_u64(11);
    let mut model = random_model(&mut rng, Side::Right);
    model.knee_axis = Vector3::new(0.1, 1.0, 0.15).normalize();
    for q4 in [-1.5, -0.8, -0.2, 0.1] {
        let k = knee_flexion(&model, q4);
        // rebuild R = Ry(−k) · Rx(b) · Rz(c) and compare its third column
        let r = nalgebra::Rotation3::from_axis_angle(
            &nalgebra::Unit::new_normalize(model.knee_axis),
            q4,
        )
        .into_inner();
        let b = -r[(1, 2)].asin();
        let ry = Axis::new(1, 1).rotation(-k);
        let rx = Axis::new(0, 1).rotation(b);
        let col = ry * rx * Vector3::z();
        assert!((col - r.column(2)).amax() < 1e-12, "{q4}");
        // close to −q4 for a mildly oblique axis
        assert!((k + q4).abs() < 0.05 * q4.abs() + 1e-12);
    }
    // with secondary rotations: knee_flexion is the first angle of Ry(−k)·Rx(a)·Rz(b) of
    // R_shank←thigh, whatever the other two; rates by differences of the angle along time
    let mut rng = StdRng::seed_from_u64(11);
    for side in [Side::Right, Side::Left] {
        let m = LegModel {
            knee_axis: Vector3::new(0.05, 1.0, -0.03).normalize(),
            side,
            ..model
        };
        for _ in 0..50 {
            let s = JointState {
                q: std::array::from_fn(|_| rng.random_range(-1.0..0.2)),
                qd: std::array::from_fn(|_| rng.random_range(-2.0..2.0)),
                qdd: std::array::from_fn(|_| rng.random_range(-5.0..5.0)),
                knee2: std::array::from_fn(|_| rng.random_range(-0.3..0.3)),
                knee2d: std::array::from_fn(|_| rng.random_range(-1.0..1.0)),
                knee2dd: std::array::from_fn(|_| rng.random_range(-3.0..3.0)),
            };
            let (a, v, acc) = contract_angles(&m, &s);
            let r = knee_rotation(&m, s.q[3], s.knee2);
            let (k, x) = (a[3], -r[(1, 2)].asin());
            let back = Axis::new(1, 1).rotation(-k)
                * Axis::new(0, 1).rotation(x)
                * Axis::new(2, 1).rotation((r[(1, 0)]).atan2(r[(1, 1)]));
            assert_abs_diff_eq!(back, r, epsilon = 1e-9);
            let at = |t: f64| {
                let mut st = s;
                st.q[3] += s.qd[3] * t + 0.5 * s.qdd[3] * t * t;
                for i in 0..2 {
                    st.knee2[i] += s.knee2d[i] * t + 0.5 * s.knee2dd[i] * t * t;
                }
                contract_angles(&m, &st).0[3]
            };
            let h = 1e-4;
            assert!(((at(h) - at(-h)) / (2.0 * h) - v[3]).abs() < 1e-5);
            assert!(((at(h) - 2.0 * at(0.0) + at(-h)) / (h * h) - acc[3]).abs() < 1e-2);
        }
    }
    // the ideal axis is exactly −q4, with rates and accelerations by the signs
    model.knee_axis = Vector3::y();
    let s = JointState {
        q: [0.1; 7],
        qd: [0.2; 7],
        qdd: [0.3; 7],
        ..Default::default()
    };
    let (a, v, acc) = contract_angles(&model, &s);
    assert_eq!((a[3], v[3], acc[3]), (-0.1, -0.2, -0.3));
}

#[test]
fn joint_state_of_segments_inverts_the_chain() {
    let mut rng = StdRng::seed_from_u64(77);
    for side in [Side::Right, Side::Left] {
        for _ in 0..20 {
            let model = random_model(&mut rng, side);
            let mut s = JointState::default();
            for q in &mut s.q {
                *q = rng.random_range(-0.4..0.4);
            }
            s.q[3] = rng.random_range(-1.6..0.0);
            s.knee2 = [rng.random_range(-0.2..0.2), rng.random_range(-0.1..0.1)];
            let c = chain(&model, &s);
            let target = [c.shank.rotation, c.thigh.rotation, c.pelvis.rotation];
            // from a guess a few degrees off every coordinate
            let mut guess = s;
            for q in &mut guess.q {
                *q += rng.random_range(-0.05..0.05);
            }
            guess.knee2 = [0.0; 2];
            let got = joint_state_of_segments(&model, &target, &guess).expect("converges");
            for i in 0..N_JOINTS {
                assert_abs_diff_eq!(got.q[i], s.q[i], epsilon = 1e-8);
            }
            for i in 0..2 {
                assert_abs_diff_eq!(got.knee2[i], s.knee2[i], epsilon = 1e-8);
            }
        }
    }
}

#[test]
fn segment_angles_are_the_chains_contract_angles() {
    // Random models (oblique knee axes), both legs, secondary knee rotations, hip angles
    // up to ±0.8 rad: the closed form of the knee and hip from the three segment
    // orientations alone.
    let mut rng = StdRng::seed_from_u64(78);
    for side in [Side::Right, Side::Left] {
        for trial in 0..200 {
            let model = random_model(&mut rng, side);
            let mut s = JointState::default();
            for q in &mut s.q {
                *q = rng.random_range(-0.8..0.8);
            }
            s.q[3] = rng.random_range(-2.0..0.0);
            s.knee2 = [rng.random_range(-0.3..0.3), rng.random_range(-0.2..0.2)];
            let c = chain(&model, &s);
            let got = segment_angles(
                side,
                &[c.shank.rotation, c.thigh.rotation, c.pelvis.rotation],
            );
            let (want, _, _) = contract_angles(&model, &s);
            for i in 3..N_JOINTS {
                assert_abs_diff_eq!(got[i], want[i], epsilon = 1e-9);
            }
            assert!(
                got[..3].iter().all(|a| a.is_nan()),
                "{trial}: no ankle without a foot"
            );
        }
    }
}
