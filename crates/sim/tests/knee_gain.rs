//! The online fit of the knee's coupling gain (`Tuning::learn_knee_ir_gain`): on exact
//! signals it finds a screw-home knee's tibial rotation from a start of 0, and stays near
//! 0 on a hinge; a thigh artefact about the flexion axis is read as flexion whatever the
//! gain.

use imupose_model::filters::{FilterChain, Measurement, Tuning};
use imupose_model::kinematics::{SIGNS, Side, contract_angles, sensor_signals};
use imupose_sim::{KneeCoupling, Misplacement, SensorErrors, SimConfig, SimSession};
use nalgebra::{Rotation3, Unit, Vector3};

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

/// Knee flexion error (estimate − truth, degrees) regressed on flexion, as its value at
/// 90°, on exact signals of a Walker knee whose thigh sensor turns on the skin about the
/// thigh's medio-lateral axis by `artefact` (rad) at 90° of flexion, in proportion to
/// flexion (the main component of the family's thigh artefact, docs/simulator.md), with
/// the coupling gain fixed at `gain` (rad) or learned (`None`).
fn flexion_error_at_90(side: Side, artefact: f64, gain: Option<f64>) -> f64 {
    let cfg = SimConfig {
        side,
        errors: SensorErrors::IDEAL,
        misplacement: Misplacement::NONE,
        standing_offset_sd: 0.0,
        knee: KneeCoupling::WALKER,
        ..SimConfig::default()
    };
    let s = SimSession::generate(&cfg);
    let tuning = Tuning {
        learn_knee_ir_gain: gain.is_none(),
        knee_ir_gain: gain.unwrap_or(0.0),
        ..Tuning::default()
    };
    let mut f = FilterChain::new(s.model, tuning);
    f.reset(&s.joint_state_at(0.0).q);
    // The artefact's axis in thigh-sensor coordinates, and its angle per radian of flexion.
    let u = s.model.mounts[1].rotation.transpose() * Vector3::y();
    let per_rad = artefact / std::f64::consts::FRAC_PI_2;
    let (mut sxx, mut sxy) = (0.0, 0.0);
    for (i, (t, truth)) in s.truth.iter().enumerate() {
        let js = s.joint_state_at(*t);
        let mut sig = sensor_signals(&s.model, &js);
        let (phi, phi_rate) = (per_rad * truth[3], per_rad * SIGNS[3] * js.qd[3]);
        let r = Rotation3::from_axis_angle(&Unit::new_normalize(u), phi).into_inner();
        sig[1].gyro = r.transpose() * sig[1].gyro + u * phi_rate;
        sig[1].accel = r.transpose() * sig[1].accel;
        f.step(&Measurement {
            gyro: [sig[0].gyro, sig[1].gyro, sig[2].gyro],
            accel: [sig[0].accel, sig[1].accel, sig[2].accel],
            fresh: [true; 3],
        });
        if i > 100 {
            let est = contract_angles(&s.model, &f.state()).0;
            sxx += truth[3] * truth[3];
            sxy += truth[3] * (est[3] - truth[3]);
        }
    }
    (sxy / sxx * std::f64::consts::FRAC_PI_2).to_degrees()
}

/// Why a non-zero coupling gain costs knee flexion when the thigh has soft-tissue artefact
/// (docs/estimator.md): a thigh sensor that turns on the skin about the flexion axis is
/// read as flexion one to one, whatever the gain (no thigh-only measurement can tell the
/// two apart), while a zero gain on a screw-home knee adds a flexion error of its own, of
/// the opposite sign, that happens to hide part of the artefact's. The artefact's effect
/// and the prior's add up; the gain does not amplify the artefact.
#[test]
fn thigh_artefact_about_the_flexion_axis_reads_as_flexion_whatever_the_gain() {
    let artefact = 4f64.to_radians();
    let walker = 15f64.to_radians();
    for side in [Side::Right, Side::Left] {
        let mut clean = Vec::new();
        for gain in [Some(0.0), Some(walker), None] {
            let without = flexion_error_at_90(side, 0.0, gain);
            let with = flexion_error_at_90(side, artefact, gain);
            println!(
                "{side:?} k_IR {gain:?}: flexion error at 90° {without:+.2}° without, \
                 {with:+.2}° with a 4° thigh artefact ({:+.2}°)",
                with - without
            );
            assert!(
                (with - without + 4.0).abs() < 0.2,
                "{side:?} {gain:?}: the artefact moved flexion by {:.2}°",
                with - without
            );
            clean.push(without);
        }
        // The wrong (zero) gain's own flexion error is positive and larger than with the
        // right or the learned gain: it offsets the artefact's negative one.
        assert!(
            clean[0] > 0.2 && clean[0] > clean[1].abs() + 0.1 && clean[0] > clean[2].abs() + 0.1,
            "{side:?}: {clean:?}"
        );
    }
}
