use super::*;
use crate::anthropometrics::{BodyMeasures, Sex, nominal_model};
use crate::kinematics::{Side, sensor_signals};

#[test]
fn static_pose_recovers_tilts() {
    let m = nominal_model(&BodyMeasures::from_height(1.7, Sex::Male), Side::Right);
    let chainf = FilterChain::new(m, Tuning::default());
    let angles = [0.0, 0.05, 0.1, 0.2, 0.15, -0.05, 0.0];
    let js = JointState::from_anatomical(&angles, &[0.0; 7], &[0.0; 7]);
    let sig = sensor_signals(&m, &js);
    let q = chainf.static_pose(&[sig[0].accel, sig[1].accel, sig[2].accel]);
    for i in [1, 2, 3, 4, 5] {
        assert!(
            (q[i] - js.q[i]).abs() < 1e-6,
            "joint {i}: {} vs {}",
            q[i],
            js.q[i]
        );
    }
}

#[test]
fn stale_sensor_only_predicts() {
    let m = nominal_model(&BodyMeasures::from_height(1.7, Sex::Male), Side::Right);
    let mut f = FilterChain::new(m, Tuning::default());
    let meas = Measurement {
        gyro: [Vector3::zeros(); 3],
        accel: [Vector3::new(9.8, 0.0, 0.0); 3],
        fresh: [true, false, true],
    };
    let rep = f.step(&meas);
    assert!(rep.updated[0] && !rep.updated[1] && rep.updated[2]);
}

#[test]
fn joint_limits_clamp_and_zero_rates() {
    let m = nominal_model(&BodyMeasures::from_height(1.7, Sex::Male), Side::Right);
    let mut f = FilterChain::new(m, Tuning::default());
    let mut q = [0.0; 7];
    q[3] = -3.0; // knee flexion 172°, beyond 140°
    f.reset(&q);
    let meas = Measurement {
        gyro: [Vector3::zeros(); 3],
        accel: [Vector3::zeros(); 3],
        fresh: [false; 3],
    };
    let rep = f.step(&meas);
    assert!(rep.clamped[1]);
    let s = f.state();
    assert!((s.q[3] + 140f64.to_radians()).abs() < 1e-12);
    assert_eq!(s.qd[3], 0.0);
}
