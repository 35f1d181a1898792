//! The online fit of the knee's coupling gain (`Tuning::learn_knee_ir_gain`): on exact
//! signals it finds a screw-home knee's tibial rotation from a start of 0, and stays near
//! 0 on a hinge.

use imupose_model::filters::{FilterChain, Measurement, Tuning};
use imupose_model::kinematics::{Side, sensor_signals};
use imupose_sim::{KneeCoupling, Misplacement, SensorErrors, SimConfig, SimSession};

/// The learned gain (degrees) after a five-squat session on exact signals.
fn learned_gain(side: Side, knee: KneeCoupling) -> f64 {
    let cfg = SimConfig {
        side,
        errors: SensorErrors::IDEAL,
        misplacement: Misplacement::NONE,
        knee,
        ..SimConfig::default()
    };
    let s = SimSession::generate(&cfg);
    let tuning = Tuning::default();
    assert!(tuning.learn_knee_ir_gain && tuning.knee_ir_gain == 0.0);
    let mut f = FilterChain::new(s.model, tuning);
    f.reset(&s.joint_state_at(0.0).q);
    for (t, _) in &s.truth {
        let sig = sensor_signals(&s.model, &s.joint_state_at(*t));
        f.step(&Measurement {
            gyro: [sig[0].gyro, sig[1].gyro, sig[2].gyro],
            accel: [sig[0].accel, sig[1].accel, sig[2].accel],
            fresh: [true; 3],
        });
    }
    f.knee_ir_gain().to_degrees()
}

#[test]
fn coupling_gain_is_learned_from_the_squats() {
    for side in [Side::Right, Side::Left] {
        let walker = learned_gain(side, KneeCoupling::WALKER);
        let hinge = learned_gain(side, KneeCoupling::NONE);
        println!("{side:?}: learned k_IR {walker:.2}° (Walker 15°), {hinge:.2}° (hinge)");
        assert!((10.0..=20.0).contains(&walker), "{side:?}: {walker:.2}°");
        assert!(hinge.abs() < 3.0, "{side:?}: {hinge:.2}°");
    }
}
