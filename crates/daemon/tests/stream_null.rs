//! The live stream's `sample` line sends the angles (and velocities) of a joint that is not
//! valid (`JointFrame::joint_valid`, stale for more than 1 s) as JSON `null`.

use imupose_daemon::net::stream::write_sample;
use imupose_pipeline::types::JointFrame;

fn frame(valid: [bool; 3]) -> JointFrame {
    JointFrame {
        seq: 3,
        time_s: 1.5,
        angles_deg: [1.0, 2.0, 3.0, 40.0, 20.0, 5.0, 6.0],
        velocities_deg_s: [0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.25],
        accelerations_deg_s2: [0.0; 7],
        sensor_fresh: [true, false, true],
        joint_fresh: [true, false, false],
        joint_valid: valid,
        settled: true,
        in_model: true,
        null_reason: Default::default(),
        mode: Default::default(),
        free_angles_deg: [f64::NAN; 7],
    }
}

fn line(f: &JointFrame) -> serde_json::Value {
    let mut buf = Vec::new();
    write_sample(&mut buf, f);
    assert!(buf.ends_with(b"\n"));
    serde_json::from_slice(&buf).unwrap()
}

#[test]
fn invalid_joints_have_null_angles_and_velocities() {
    let v = line(&frame([true, false, false]));
    let a = v["angles"].as_array().unwrap();
    assert_eq!(a.len(), 7);
    assert_eq!(a[0].as_f64(), Some(1.0));
    assert_eq!(a[2].as_f64(), Some(3.0));
    assert!(a[3..7].iter().all(serde_json::Value::is_null), "{v}");
    let w = v["velocities"].as_array().unwrap();
    assert_eq!(w[0].as_f64(), Some(0.5));
    assert!(w[3..7].iter().all(serde_json::Value::is_null), "{v}");
    assert_eq!(v["joint_fresh"], serde_json::json!([true, false, false]));

    // only the knee invalid: the hip's numbers stay
    let v = line(&frame([true, false, true]));
    assert!(v["angles"][3].is_null());
    assert_eq!(v["angles"][6].as_f64(), Some(6.0));

    // all valid: numbers throughout
    let v = line(&frame([true; 3]));
    assert!(
        v["angles"]
            .as_array()
            .unwrap()
            .iter()
            .all(serde_json::Value::is_number)
    );
}
