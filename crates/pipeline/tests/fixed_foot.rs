//! The fixed-foot test and the consistency check (docs/estimator.md, "Real bodies").
//!
//! The out-of-model detector tests the chain's own assumption, a foot fixed to the floor,
//! through the tibia's accelerometer innovation, instead of every filter's innovations
//! against a threshold calibrated on simulations (which a real sit-to-stand crossed at 19°
//! of knee flexion: soft tissue and segment-model errors raise the thigh's and sacrum's
//! innovations, not the tibia's). Whatever it decides, a published frame whose chain
//! disagrees with its sensors' own 6-axis orientations is not valid, with its reason.

use imupose_model::anthropometrics::nominal_model;
use imupose_model::filters::Tuning;
use imupose_model::kinematics::Side;
use imupose_pipeline::estimator::{
    CONSISTENCY_TOL_DEG, Detector, FOOT_TEST_LEVEL, FOOT_TEST_RATIO, SETTLE_AFTER_RESTART_S,
};
use imupose_pipeline::types::{ImuSample, JointFrame, NullReason};
use imupose_pipeline::{Placement, Recipe, RecipeOptions, SensorId};
use imupose_sim::{SimConfig, SimSession};

fn recipe(sim: &SimSession, detector: Detector) -> Recipe {
    Recipe::new(
        &Placement::nominal(nominal_model(&sim.measures, sim.config.side)),
        &RecipeOptions {
            detector,
            ..RecipeOptions::live(Tuning::default())
        },
    )
}

struct Run {
    frames: Vec<JointFrame>,
    /// Per frame: the largest tilt gap of the three sensors, deg.
    gaps: Vec<f64>,
    /// Per frame: the fixed-foot test's RMS, m/s².
    foot: Vec<f64>,
    inconsistent: [u64; 3],
}

fn run(recipe: &Recipe, samples: &[ImuSample]) -> Run {
    let mut frames = Vec::new();
    let mut gaps = Vec::new();
    let mut foot = Vec::new();
    let mut p = imupose_pipeline::Pipeline::new(recipe.pipeline_config());
    let mut take = |p: &mut imupose_pipeline::Pipeline| {
        while let Some(f) = p.pop() {
            frames.push(f);
            gaps.push(p.tilt_gap_deg().iter().fold(0.0_f64, |a, &b| a.max(b)));
            foot.push(p.foot_test().0);
        }
    };
    for s in samples {
        p.push(*s);
        take(&mut p);
    }
    p.finish();
    take(&mut p);
    Run {
        frames,
        gaps,
        foot,
        inconsistent: p.stats.inconsistent_frames,
    }
}

/// Free fall from `t0` for `flight_s` seconds (every sensor reads a specific force of 0 and
/// keeps its orientation), inserted into the standing after a session: a jump's flight.
fn with_flight(sim: &SimSession, flight_s: f64) -> (Vec<ImuSample>, f64) {
    let (mut samples, t_walk, _) = sim.with_walk(0.0, 0.0, 6.0);
    let t0 = t_walk + 3.0;
    for s in samples
        .iter_mut()
        .filter(|s| s.time_s >= t0 && s.time_s < t0 + flight_s)
    {
        // (a little of the landing's and take-off's own motion: 0.3 m/s² of noise)
        let n = 0.3 * ((s.time_s * 977.0).sin());
        s.accel = [n, -n, 0.5 * n];
    }
    (samples, t0)
}

#[test]
fn squats_stay_in_the_model_and_consistent_on_both_legs() {
    for seed in [5200, 5201, 5202, 5203] {
        let side = if seed % 2 == 0 {
            Side::Right
        } else {
            Side::Left
        };
        let sim = SimSession::generate(&SimConfig::family(seed, side));
        let r = run(&recipe(&sim, Detector::FixedFoot), &sim.recording);
        assert!(r.frames.iter().all(|f| f.in_model), "seed {seed}");
        assert_eq!(r.inconsistent, [0; 3], "seed {seed}");
        let settled: Vec<_> = r
            .frames
            .iter()
            .zip(&r.gaps)
            .zip(&r.foot)
            .filter(|((f, _), _)| f.settled)
            .collect();
        let gap = settled.iter().map(|((_, g), _)| **g).fold(0.0, f64::max);
        let foot = settled.iter().map(|(_, x)| **x).fold(0.0, f64::max);
        eprintln!("seed {seed}: largest tilt gap {gap:.2}°, fixed-foot test {foot:.3} m/s²");
        // (margins: the gap under a third of the tolerance, the test under a fifth of its
        // lowest limit)
        assert!(gap < CONSISTENCY_TOL_DEG / 3.0, "seed {seed}: gap {gap}°");
        assert!(
            foot < FOOT_TEST_RATIO * FOOT_TEST_LEVEL.0 / 5.0,
            "seed {seed}: {foot} m/s²"
        );
        assert!(
            r.frames
                .iter()
                .filter(|f| f.settled)
                .all(|f| f.null_reason == [NullReason::None; 3] && f.joint_valid == [true; 3])
        );
    }
}

#[test]
fn a_flight_is_flagged_within_a_few_frames_of_leaving_the_floor() {
    let sim = SimSession::generate(&SimConfig::family(5204, Side::Right));
    let (samples, t0) = with_flight(&sim, 0.3);
    for detector in [Detector::FixedFoot, Detector::Innovation] {
        let r = run(&recipe(&sim, detector), &samples);
        let first_out = r
            .frames
            .iter()
            .find(|f| !f.in_model)
            .map(|f| f.time_s)
            .expect("the flight is flagged");
        eprintln!(
            "{detector:?}: flagged {:.3} s after take-off",
            first_out - t0
        );
        // (the grid frame just before take-off interpolates towards the first sample in
        // flight: at most one sample interval early)
        assert!(
            first_out >= t0 - 0.012,
            "{detector:?}: flagged before the flight"
        );
        if detector == Detector::FixedFoot {
            // (the test's 50-ms average, then its 30-ms hold)
            assert!(
                first_out < t0 + 0.06,
                "flagged {:.3} s late",
                first_out - t0
            );
        }
        // every frame from there is null with its reason until the restart's settling
        for f in r.frames.iter().filter(|f| f.time_s >= first_out) {
            if f.in_model {
                break;
            }
            assert_eq!(f.null_reason, [NullReason::OutOfModel; 3], "{}", f.time_s);
            assert_eq!(f.joint_valid, [false; 3]);
        }
    }
}

/// After the restart at the standing that ends an episode, the joints settle for
/// [`SETTLE_AFTER_RESTART_S`] (null, `settling`), then are valid.
#[test]
fn the_restart_after_an_episode_settles_then_publishes() {
    let sim = SimSession::generate(&SimConfig::family(5205, Side::Left));
    let (samples, _) = with_flight(&sim, 0.3);
    let r = run(&recipe(&sim, Detector::FixedFoot), &samples);
    let back = r
        .frames
        .iter()
        .position(|f| f.settled && !f.in_model)
        .and_then(|i| r.frames[i..].iter().position(|f| f.in_model).map(|j| i + j))
        .expect("the episode ends");
    let n = (SETTLE_AFTER_RESTART_S * 200.0).round() as usize;
    for f in &r.frames[back..back + n] {
        assert_eq!(f.null_reason, [NullReason::Settling; 3], "{}", f.time_s);
        assert_eq!(f.joint_valid, [false; 3]);
    }
    let after = &r.frames[back + n];
    assert_eq!(after.null_reason, [NullReason::None; 3], "{}", after.time_s);
    assert_eq!(after.joint_valid, [true; 3]);
}

/// With the detector off, a walk (the foot leaves the floor, the body turns) still never
/// publishes a valid frame whose chain disagrees with the sensors: the consistency check
/// marks them `inconsistent` and counts them; with the detector on, the walk is out of the
/// model instead.
#[test]
fn without_a_detector_the_consistency_check_catches_a_walk() {
    let sim = SimSession::generate(&SimConfig {
        squats: 2,
        ..SimConfig::family(5206, Side::Right)
    });
    let (samples, t_walk, t_stand) = sim.with_walk(6.0, 1.57, 3.0);
    let off = run(&recipe(&sim, Detector::Off), &samples);
    assert!(off.frames.iter().all(|f| f.in_model));
    let walk: Vec<_> = off
        .frames
        .iter()
        .zip(&off.gaps)
        .filter(|(f, _)| f.time_s > t_walk && f.time_s < t_stand)
        .collect();
    let flagged = walk
        .iter()
        .filter(|(f, _)| f.null_reason.contains(&NullReason::Inconsistent))
        .count();
    // Every valid frame of the walk is within the tolerance.
    for (f, g) in &walk {
        if f.joint_valid == [true; 3] {
            assert!(**g <= CONSISTENCY_TOL_DEG + 1e-9, "{} s: {g}°", f.time_s);
        }
    }
    eprintln!(
        "detector off: {flagged} of {} walk frames inconsistent",
        walk.len()
    );
    assert!(flagged * 2 > walk.len(), "{flagged} of {}", walk.len());
    assert!(off.inconsistent.iter().sum::<u64>() >= flagged as u64);
    // Before the walk nothing is.
    assert!(
        off.frames
            .iter()
            .filter(|f| f.time_s < t_walk)
            .all(|f| !f.null_reason.contains(&NullReason::Inconsistent))
    );
    let on = run(&recipe(&sim, Detector::FixedFoot), &samples);
    let out = on
        .frames
        .iter()
        .filter(|f| f.time_s > t_walk && f.time_s < t_stand && !f.in_model)
        .count();
    assert!(out * 10 > walk.len() * 9, "{out} of {}", walk.len());
}

/// A stale sensor's joints are null as `stale`, not as out of the model or inconsistent
/// (its own orientation stops while the tibia moves on), and valid again soon after it
/// returns (its own orientation restarts from gravity).
#[test]
fn a_silent_thigh_makes_knee_and_hip_stale() {
    let sim = SimSession::generate(&SimConfig::family(5207, Side::Right));
    let t_off = 8.0;
    let samples: Vec<_> = sim
        .recording
        .iter()
        .filter(|s| !(s.sensor == SensorId::Thigh && s.time_s > t_off && s.time_s < t_off + 3.0))
        .copied()
        .collect();
    let r = run(&recipe(&sim, Detector::FixedFoot), &samples);
    let f = r
        .frames
        .iter()
        .find(|f| f.time_s > t_off + 2.0)
        .expect("frames");
    assert_eq!(
        f.null_reason,
        [NullReason::None, NullReason::Stale, NullReason::Stale]
    );
    assert_eq!(f.joint_valid, [true, false, false]);
    assert!(
        r.frames
            .iter()
            .all(|f| !f.null_reason.contains(&NullReason::Inconsistent)),
        "{:?}",
        r.inconsistent
    );
    // back within 0.2 s of the thigh's return (1 s re-acquisition, 0.1 s hold)
    let back = r
        .frames
        .iter()
        .find(|f| f.time_s > t_off + 3.0 && f.joint_valid == [true; 3])
        .expect("valid again");
    assert!(
        back.time_s < t_off + 3.2,
        "valid again at {:.3} s",
        back.time_s
    );
}

/// The fixed-foot test's standing level: a tibia whose accelerometer disagrees with the
/// chain all along (a loose strap: ±1 m/s² at 1.5 Hz along the shank, which no tilt explains, the gyro
/// still) raises the limit up to its ceiling, not beyond, so a fidgety standing cannot
/// switch the test off; a flight is still caught. (White sensor noise does not raise it:
/// the test averages the innovation vector before its norm.)
#[test]
fn a_fidgety_standing_raises_the_limit_only_to_its_ceiling() {
    let sim = SimSession::generate(&SimConfig::family(5208, Side::Right));
    let (mut samples, t0) = with_flight(&sim, 0.2);
    for s in samples
        .iter_mut()
        .filter(|s| s.sensor == SensorId::Tibia && s.time_s < t0)
    {
        s.accel[0] += 1.0 * (std::f64::consts::TAU * 1.5 * s.time_s).sin();
    }
    let recipe = recipe(&sim, Detector::FixedFoot);
    let mut p = imupose_pipeline::Pipeline::new(recipe.pipeline_config());
    let mut limit = 0.0_f64;
    let mut first_out = None;
    for s in &samples {
        p.push(*s);
        while let Some(f) = p.pop() {
            if f.time_s < t0 {
                limit = p.foot_test().1;
            } else if !f.in_model && first_out.is_none() {
                first_out = Some(f.time_s);
            }
        }
    }
    eprintln!("limit {limit:.3} m/s² with the loose strap");
    assert!(
        (limit - FOOT_TEST_RATIO * FOOT_TEST_LEVEL.1).abs() < 1e-9,
        "limit {limit}"
    );
    let t = first_out.expect("flagged");
    assert!(t - t0 < 0.06, "{:.3} s", t - t0);
}
