//! Sensor signals built directly from the contract (interfaces.md §1, §3), independently of
//! the model crate's kinematics, fed through `imupose replay` with explicit orientations
//! and positions: the angles must come back.
//!
//! Segment orientations from the contract's formulas (foot = world; foot → shank → thigh →
//! pelvis, each `R` taking the child frame's vectors into the parent's; left leg: rotations
//! about x and z negated), `R_W←S = R_W←seg · R_seg←S` with the session's `orientation`
//! quaternion, specific force `f = R_W←Sᵀ (p̈ + (0, 0, g))`, gyro `ω_S = R_W←Sᵀ ω_W` (both
//! by central differences of analytic poses).

use imupose_testkit::{bin, temp_dir};
use std::fmt::Write as _;
use std::path::Path;

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

const G: f64 = 9.80665;

fn rx(a: f64) -> Matrix3<f64> {
    Rotation3::from_axis_angle(&Vector3::x_axis(), a).into_inner()
}
fn ry(a: f64) -> Matrix3<f64> {
    Rotation3::from_axis_angle(&Vector3::y_axis(), a).into_inner()
}
fn rz(a: f64) -> Matrix3<f64> {
    Rotation3::from_axis_angle(&Vector3::z_axis(), a).into_inner()
}

/// The seven contract angles (rad) → world orientations of shank, thigh, pelvis. `knee2`
/// are the knee's second and third decomposition angles (Rx, Rz), rad.
fn segments(a: &[f64; 7], knee2: [f64; 2], left: bool) -> [Matrix3<f64>; 3] {
    let m = if left { -1.0 } else { 1.0 };
    let shank = rz(m * a[0]) * rx(-m * a[1]) * ry(a[2]);
    let thigh = shank * ry(-a[3]) * rx(knee2[0]) * rz(knee2[1]);
    let pelvis = thigh * ry(a[4]) * rx(-m * a[5]) * rz(-m * a[6]);
    [shank, thigh, pelvis]
}

struct Subject {
    left: bool,
    tibia: f64,
    thigh: f64,
    mounts: [Matrix3<f64>; 3],
    positions: [Vector3<f64>; 3],
}

/// World pose (R_W←S, position) of each sensor.
fn poses(s: &Subject, a: &[f64; 7], knee2: [f64; 2]) -> [(Matrix3<f64>, Vector3<f64>); 3] {
    let seg = segments(a, knee2, s.left);
    let knee = seg[0] * Vector3::new(0.0, 0.0, s.tibia);
    let hip = knee + seg[1] * Vector3::new(0.0, 0.0, s.thigh);
    let origins = [Vector3::zeros(), knee, hip];
    std::array::from_fn(|k| (seg[k] * s.mounts[k], origins[k] + seg[k] * s.positions[k]))
}

/// Gyro (rad/s) and specific force (m/s²) of every sensor at time t for a motion.
fn signals(
    s: &Subject,
    motion: &dyn Fn(f64) -> ([f64; 7], [f64; 2]),
    t: f64,
) -> [(Vector3<f64>, Vector3<f64>); 3] {
    let h = 1e-3;
    let at = |t: f64| {
        let (a, k) = motion(t);
        poses(s, &a, k)
    };
    let (p0, pp, pm) = (at(t), at(t + h), at(t - h));
    std::array::from_fn(|k| {
        let r = p0[k].0;
        let rdot = (pp[k].0 - pm[k].0) / (2.0 * h);
        let w = rdot * r.transpose();
        let omega = Vector3::new(
            w[(2, 1)] - w[(1, 2)],
            w[(0, 2)] - w[(2, 0)],
            w[(1, 0)] - w[(0, 1)],
        ) * 0.5;
        let acc = (pp[k].1 - 2.0 * p0[k].1 + pm[k].1) / (h * h);
        (
            r.transpose() * omega,
            r.transpose() * (acc + Vector3::new(0.0, 0.0, G)),
        )
    })
}

fn quat(r: &Matrix3<f64>) -> [f64; 4] {
    let q = UnitQuaternion::from_matrix(r);
    let s = if q.w < 0.0 { -1.0 } else { 1.0 };
    [s * q.w, s * q.i, s * q.j, s * q.k]
}

fn session_text(s: &Subject) -> String {
    let mut t = format!(
        "[subject]\nheight = 1.75\nsex = \"male\"\nleg = \"{}\"\ntibia_length = {}\nthigh_length = {}\n",
        if s.left { "left" } else { "right" },
        s.tibia,
        s.thigh
    );
    for (k, name) in ["tibia", "thigh", "back"].iter().enumerate() {
        let q = quat(&s.mounts[k]);
        let p = s.positions[k];
        writeln!(
            t,
            "[sensors.{name}]\norientation = [{:.12}, {:.12}, {:.12}, {:.12}]\nposition = [{:.9}, {:.9}, {:.9}]",
            q[0], q[1], q[2], q[3], p.x, p.y, p.z
        )
        .unwrap();
    }
    t
}

/// Writes the recording (3 sensors at 100 Hz, staggered), runs replay, returns the output
/// angle rows (time, 7 angles in degrees).
fn replay(
    name: &str,
    s: &Subject,
    motion: &dyn Fn(f64) -> ([f64; 7], [f64; 2]),
    duration: f64,
    extra: &[&str],
) -> Vec<(f64, [f64; 7])> {
    let dir = temp_dir(name);
    let mut csv = String::from("time_s,sensor,gyro_x,gyro_y,gyro_z,accel_x,accel_y,accel_z\n");
    let n = (duration * 100.0) as usize;
    for i in 0..n {
        for k in 0..3 {
            let t = i as f64 * 0.01 + k as f64 * 0.0033;
            let sig = signals(s, motion, t);
            let (g, a) = sig[k];
            writeln!(
                csv,
                "{t:.6},{},{:.9},{:.9},{:.9},{:.9},{:.9},{:.9}",
                ["tibia", "thigh", "back"][k],
                g.x,
                g.y,
                g.z,
                a.x,
                a.y,
                a.z
            )
            .unwrap();
        }
    }
    let rec = dir.join("recording.csv");
    std::fs::write(&rec, csv).unwrap();
    let ses = dir.join("session.toml");
    std::fs::write(&ses, session_text(s)).unwrap();
    let out = dir.join("angles.csv");
    let o = bin()
        .arg("replay")
        .arg(&rec)
        .arg("--session")
        .arg(&ses)
        .arg("--out")
        .arg(&out)
        .args(extra)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    read(&out)
}

fn read(p: &Path) -> Vec<(f64, [f64; 7])> {
    std::fs::read_to_string(p)
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| {
            // (the contract's eight columns; replay adds a `mode` column after them)
            let v: Vec<f64> = l.split(',').take(8).map(|x| x.parse().unwrap()).collect();
            (v[0], std::array::from_fn(|i| v[i + 1]))
        })
        .collect()
}

/// A subject with arbitrary (far from nominal) mounts and positions.
fn subject(left: bool, seed: u64) -> Subject {
    let m = if left { -1.0 } else { 1.0 };
    let r = |a: f64, b: f64, c: f64| {
        Rotation3::from_euler_angles(a + seed as f64 * 0.1, b, c - seed as f64 * 0.05).into_inner()
    };
    Subject {
        left,
        tibia: 0.43,
        thigh: 0.44,
        mounts: [r(0.4, -1.2, 2.0), r(-0.7, 0.3, -1.9), r(2.5, 0.2, 0.6)],
        positions: [
            Vector3::new(0.03, m * 0.035, 0.3),
            Vector3::new(0.07, -m * 0.01, 0.2),
            Vector3::new(-0.11, m * 0.09, 0.08),
        ],
    }
}

fn max_error(
    rows: &[(f64, [f64; 7])],
    from: f64,
    to: f64,
    want: &dyn Fn(f64) -> [f64; 7],
) -> [f64; 7] {
    let mut e = [0.0f64; 7];
    for (t, a) in rows.iter().filter(|r| r.0 >= from && r.0 <= to) {
        let w = want(*t);
        for i in 0..7 {
            e[i] = e[i].max((a[i] - w[i]).abs());
        }
    }
    e
}

/// Hip internal rotation (rad) that makes the pelvis face +x for the other six angles.
fn facing_forward(pose: &[f64; 7], knee2: [f64; 2], left: bool) -> f64 {
    let deg = std::f64::consts::PI / 180.0;
    let heading = |h: f64| {
        let mut p = *pose;
        p[6] = h;
        let f = segments(&p, knee2, left)[2].column(0).into_owned();
        f.y.atan2(f.x)
    };
    let (mut lo, mut hi) = (-30.0 * deg, 30.0 * deg);
    for _ in 0..80 {
        let mid = 0.5 * (lo + hi);
        if heading(mid).signum() == heading(lo).signum() {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

#[test]
fn quiet_standing_reads_zero_with_explicit_placement_both_legs() {
    for left in [false, true] {
        for seed in 0..2 {
            let s = subject(left, seed);
            let motion = |_t: f64| ([0.0; 7], [0.0; 2]);
            let rows = replay("zero", &s, &motion, 8.0, &[]);
            let e = max_error(&rows, 3.0, 7.5, &|_| [0.0; 7]);
            println!("left {left} seed {seed}: max |angle| at standing {e:.3?}");
            assert!(e.iter().all(|x| *x < 0.05), "left {left}: {e:?}");
        }
    }
}

#[test]
fn static_pose_reads_the_pose_with_explicit_placement_both_legs() {
    // Quiet standing (the neutral pose, as the protocol starts), then a smooth move to a
    // non-zero pose that is held; the pelvis heading (which gravity cannot see and the
    // virtual yaw aid assumes 0) is kept at 0 by the choice of hip rotation.
    let deg = std::f64::consts::PI / 180.0;
    for left in [false, true] {
        let s = subject(left, 3);
        let mut pose = [
            0.0,
            3.0 * deg,
            12.0 * deg,
            35.0 * deg,
            30.0 * deg,
            4.0 * deg,
            0.0,
        ];
        pose[6] = facing_forward(&pose, [0.0; 2], left);
        let want: [f64; 7] = pose.map(|x| x / deg);
        let motion = move |t: f64| {
            let x = ((t - 4.0) / 2.0).clamp(0.0, 1.0);
            let b = x * x * x * (10.0 - 15.0 * x + 6.0 * x * x);
            let mut p = pose.map(|a| a * b);
            p[6] = facing_forward(&p, [0.0; 2], left);
            (p, [0.0; 2])
        };
        let rows = replay("pose", &s, &motion, 14.0, &[]);
        let zero = max_error(&rows, 2.5, 3.9, &|_| [0.0; 7]);
        assert!(zero.iter().all(|x| *x < 0.05), "left {left}: {zero:?}");
        let e = max_error(&rows, 9.0, 13.5, &|_| want);
        println!("left {left}: pose {want:.2?}, max error {e:.3?}");
        assert!(e.iter().all(|x| *x < 0.1), "left {left}: {e:?}");
    }
}

#[test]
fn squats_with_explicit_placement_track_the_contract_angles() {
    let deg = std::f64::consts::PI / 180.0;
    for left in [false, true] {
        let s = subject(left, 1);
        let amp = [3.0, 4.0, 20.0, 70.0, 50.0, 6.0, 0.0].map(|x| x * deg);
        let motion = move |t: f64| {
            let tau = t - 4.0;
            let b = if (0.0..12.0).contains(&tau) {
                let x = 0.5 * (1.0 - (std::f64::consts::TAU * tau / 3.0).cos());
                x * x
            } else {
                0.0
            };
            let mut a = amp.map(|a| a * b);
            a[6] = facing_forward(&a, [0.0; 2], left);
            (a, [0.0; 2])
        };
        let want = move |t: f64| motion(t).0.map(|x| x / deg);
        let rows = replay("squat", &s, &motion, 18.0, &[]);
        let e = max_error(&rows, 3.0, 17.5, &want);
        println!("left {left}: squats, max error {e:.3?}");
        assert!(e.iter().all(|x| *x < 1.0), "left {left}: {e:?}");
    }
}
