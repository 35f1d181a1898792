//! The calibration protocol (imupose_model::calibration) on the simulated protocol.

use imupose_model::calibration::calibrate;
use imupose_model::kinematics::sensor_poses_of;
use imupose_sim::{SimConfig, SimSession};
use nalgebra::{Matrix3, Rotation3};

fn angle_between(a: &Matrix3<f64>, b: &Matrix3<f64>) -> f64 {
    Rotation3::from_matrix_unchecked(a.transpose() * b)
        .angle()
        .to_degrees()
}

#[test]
fn recovers_on_body_orientation_from_the_simulated_protocol() {
    for (seed, cfg) in [
        (3, SimConfig::default()),
        (4, SimConfig::default()),
        (
            5,
            SimConfig::family(5, imupose_model::kinematics::Side::Left),
        ),
    ] {
        let s = SimSession::generate(&SimConfig { seed, ..cfg });
        let cal = calibrate(&s.calibration, &s.table_rotation).unwrap();
        let mut js = s.joint_state_at(0.0);
        js.qd = [0.0; 7];
        js.qdd = [0.0; 7];
        let truth = sensor_poses_of(&s.model, &js);
        for k in 0..3 {
            let err = angle_between(&cal[k].world_from_sensor, &truth[k].0);
            // 1% scale and cross-axis errors over ~2–3 rad of hand motion: ~1–2° heading.
            assert!(err < 3.0, "seed {seed} sensor {k}: {err:.2}°");
            assert!(cal[k].table_s > 1.5, "{}", cal[k].table_s);
        }
    }
}
