//! The stance-gated heading aids (`Tuning::sigma_yaw` while standing still,
//! `Tuning::sigma_yaw_moving` during motion, `Tuning::sigma_ankle_yaw_still`): on exact
//! signals of a squat whose pelvis turns, the hip keeps its internal rotation (an always-on
//! yaw aid puts the pelvis' turn into it), and at rest the aids still hold the headings
//! against gyro bias.

use imupose_model::anthropometrics::{BodyMeasures, Sex, nominal_model};
use imupose_model::filters::{FilterChain, Measurement, Tuning};
use imupose_model::kinematics::{
    JointState, Side, chain, contract_angles, pelvis_heading, sensor_signals,
};
use imupose_sim::{Misplacement, SensorErrors, SimConfig, SimSession};
use nalgebra::Vector3;

/// Exact-signal run of a hinge-knee session: RMS hip internal rotation error (degrees),
/// the truth's pelvis heading range (degrees), and the fraction of steps with the stance
/// gate open while the knee is flexed beyond 20°.
fn run(side: Side, seed: u64, tuning: Tuning) -> (f64, f64, f64) {
    run_turning(side, seed, 0.0, tuning)
}

/// [`run`] with the pelvis turning by `pelvis_turn` (rad) more at each squat's depth.
fn run_turning(side: Side, seed: u64, pelvis_turn: f64, tuning: Tuning) -> (f64, f64, f64) {
    let cfg = SimConfig {
        seed,
        side,
        errors: SensorErrors::IDEAL,
        misplacement: Misplacement::NONE,
        standing_offset_sd: 0.0,
        pelvis_turn,
        ..SimConfig::default()
    };
    let s = SimSession::generate(&cfg);
    let mut f = FilterChain::new(s.model, tuning);
    f.reset(&s.joint_state_at(0.0).q);
    let (mut sum, mut n) = (0.0, 0.0);
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    let (mut open_flexed, mut flexed) = (0.0, 0.0f64);
    for (i, (t, truth)) in s.truth.iter().enumerate() {
        let js = s.joint_state_at(*t);
        let sig = sensor_signals(&s.model, &js);
        let m = Measurement {
            gyro: [sig[0].gyro, sig[1].gyro, sig[2].gyro],
            accel: [sig[0].accel, sig[1].accel, sig[2].accel],
            fresh: [true; 3],
        };
        f.step(&m);
        let h = pelvis_heading(&chain(&s.model, &js).pelvis).to_degrees();
        lo = lo.min(h);
        hi = hi.max(h);
        if truth[3].to_degrees() > 20.0 {
            flexed += 1.0;
            open_flexed += f64::from(u8::from(f.standing_still()));
        }
        if i > 100 {
            let est = contract_angles(&s.model, &f.state()).0;
            sum += (est[6] - truth[6]).powi(2);
            n += 1.0;
        }
    }
    (
        (sum / n).sqrt().to_degrees(),
        hi - lo,
        open_flexed / flexed.max(1.0),
    )
}

/// Twelve sessions, both legs: on each the gated aid's hip rotation error is below an
/// always-on aid's, and a firmer always-on aid is worse again; over all twelve an always-on
/// 0.75 rad costs at least twice the gated error (measured 5.4×: 7.01° against 1.30°
/// summed, per session 1.6–10×, with the moving aid at 10 rad and the upright one at
/// 1 rad; 2.3× with the 2 rad of the time before).
#[test]
fn gated_yaw_aid_leaves_a_turning_pelvis_to_the_hip() {
    let always = |sigma: f64| Tuning {
        sigma_yaw: sigma,
        sigma_yaw_moving: sigma,
        sigma_yaw_upright: sigma,
        ..Tuning::default()
    };
    let (mut sum_gated, mut sum_old) = (0.0, 0.0);
    for seed in 1..=12u64 {
        let side = if seed % 2 == 1 {
            Side::Right
        } else {
            Side::Left
        };
        let (gated, turn, open) = run(side, seed, Tuning::default());
        let (old, _, _) = run(side, seed, always(0.75));
        let (older, _, _) = run(side, seed, always(0.15));
        println!(
            "seed {seed} {side:?}: pelvis turns {turn:.2}°, hip IR RMS gated {gated:.3}°, \
             always 0.75 rad {old:.3}°, always 0.15 rad {older:.3}°, gate open while flexed \
             {open:.3}"
        );
        assert!(turn > 2.0, "the pelvis must turn for this test: {turn:.2}°");
        assert_eq!(open, 0.0, "the stance gate opened with the knee flexed");
        assert!(gated < 0.7, "{side:?}: gated hip IR {gated:.3}°");
        assert!(
            gated < old && old < older,
            "seed {seed}: {gated:.3}° {old:.3}° {older:.3}°"
        );
        sum_gated += gated;
        sum_old += old;
    }
    assert!(
        sum_old > 2.0 * sum_gated,
        "always-on {sum_old:.2}° against gated {sum_gated:.2}°"
    );
}

/// A pelvis that turns by 12° more at the depth of each squat (real pelvises turn by 4–8°
/// each way, docs/simulator.md): the default aids (10 rad per step while moving, 1 rad
/// at the top of each squat) leave the turn to the hip, the previous 2 rad throughout put
/// part of it into the hip's rotation (docs/estimator.md, "The pelvis turns"): exact
/// signals, hip IR RMS 0.12–0.22° against 1.13–1.72°.
#[test]
fn a_pelvis_turning_in_the_squat_stays_out_of_the_hip() {
    let previous = Tuning {
        sigma_yaw_moving: 2.0,
        sigma_yaw_upright: f64::INFINITY,
        ..Tuning::default()
    };
    let (mut sum_default, mut sum_previous) = (0.0, 0.0);
    for seed in 1..=6u64 {
        let side = if seed % 2 == 1 {
            Side::Right
        } else {
            Side::Left
        };
        let turn: f64 = if seed % 3 == 0 { -12.0 } else { 12.0 };
        let (now, range, _) = run_turning(side, seed, turn.to_radians(), Tuning::default());
        let (before, _, _) = run_turning(side, seed, turn.to_radians(), previous);
        println!(
            "seed {seed} {side:?}: pelvis turns {range:.1}°, hip IR RMS {now:.3}° (default), \
             {before:.3}° (2 rad)"
        );
        assert!(
            range > 10.0,
            "the pelvis must turn for this test: {range:.1}°"
        );
        assert!(now < 0.5, "seed {seed}: hip IR {now:.3}°");
        sum_default += now;
        sum_previous += before;
    }
    assert!(
        sum_previous > 2.0 * sum_default,
        "2 rad {sum_previous:.2}° against 10 rad {sum_default:.2}°"
    );
}

/// Quiet standing with biased gyros (0.5 °/s on every axis of the tibia and back sensors,
/// 30 s):
/// the stance-gated aids hold the ankle's and the hip's internal rotation; without them
/// both drift.
#[test]
fn stance_gate_holds_headings_against_gyro_bias_at_rest() {
    let model = nominal_model(&BodyMeasures::from_height(1.75, Sex::Female), Side::Right);
    let sig = sensor_signals(&model, &JointState::default());
    let bias = Vector3::repeat(0.5f64.to_radians());
    let m = Measurement {
        gyro: [sig[0].gyro + bias, sig[1].gyro, sig[2].gyro + bias],
        accel: [sig[0].accel, sig[1].accel, sig[2].accel],
        fresh: [true; 3],
    };
    let drift = |tuning: Tuning| {
        let mut f = FilterChain::new(model, tuning);
        for _ in 0..(30 * 200) {
            f.step(&m);
        }
        let a = contract_angles(&model, &f.state()).0;
        (a[0].to_degrees().abs(), a[6].to_degrees().abs(), f)
    };
    let (ankle, hip, f) = drift(Tuning::default());
    assert!(f.standing_still(), "the stance gate is open at rest");
    let off = Tuning {
        sigma_yaw: 10.0,
        sigma_yaw_moving: 10.0,
        sigma_yaw_upright: f64::INFINITY,
        sigma_ankle_yaw_still: f64::INFINITY,
        ..Tuning::default()
    };
    let (ankle_off, hip_off, _) = drift(off);
    println!(
        "after 30 s: ankle IR {ankle:.2}° hip IR {hip:.2}° (aids off: {ankle_off:.2}° {hip_off:.2}°)"
    );
    assert!(ankle < 2.5 && hip < 2.5, "ankle {ankle:.2}° hip {hip:.2}°");
    assert!(
        ankle_off > 5.0 && hip_off > 5.0,
        "{ankle_off:.2}° {hip_off:.2}°"
    );
}
