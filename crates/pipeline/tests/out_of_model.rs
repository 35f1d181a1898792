//! Motion the model does not describe. The chain is rooted at a foot fixed to the floor; a
//! patient who walks to the next station, turns or stumbles breaks that. A real trial
//! (walking and a 180° turn after quiet standing) drove the filters to their joint limits
//! and the accelerometer-bias estimates to 90 mg, and the final standing still read 5–7° off
//! (docs/estimator.md, "Motion the model does not describe"). Here the pipeline must notice
//! such motion, mark its frames, keep the sensor biases it had learned, and start again at
//! the next quiet standing, while never flagging a squat session.
//!
//! The out-of-model segment (`SimSession::with_walk`): the body turning about the vertical at
//! up to 90 °/s, swaying and bouncing (±3 m/s² horizontally at 1 Hz, ±2 m/s² vertically at
//! 2 Hz) with the legs swinging at 1 Hz: the foot moves.

use imupose_model::anthropometrics::nominal_model;
use imupose_model::filters::Tuning;
use imupose_model::kinematics::Side;
use imupose_pipeline::estimator::{MODEL_CALM_S, MODEL_NIS_MAX, PipelineStats};
use imupose_pipeline::runner::run_offline;
use imupose_pipeline::types::{ImuSample, JointFrame};
use imupose_pipeline::{Placement, Recipe, RecipeOptions};
use imupose_sim::{SimConfig, SimSession};
use nalgebra::Vector3;

fn recipe(sim: &SimSession) -> Recipe {
    Recipe::new(
        &Placement::nominal(nominal_model(&sim.measures, sim.config.side)),
        &RecipeOptions::live(Tuning::default()),
    )
}

/// The default simulated subject doing `squats` squats.
fn squat_session(squats: usize) -> SimSession {
    SimSession::generate(&SimConfig {
        squats,
        ..SimConfig::default()
    })
}

struct Run {
    frames: Vec<JointFrame>,
    stats: PipelineStats,
    accel_bias: [[f64; 3]; 3],
    /// `Pipeline::model_nis_peak`.
    peak: f64,
}

fn run(recipe: &Recipe, samples: &[ImuSample]) -> Run {
    let mut frames = Vec::new();
    let r = run_offline(recipe, samples, |f| frames.push(*f));
    Run {
        frames,
        stats: r.pipeline().stats,
        accel_bias: r.pipeline().accel_bias(),
        peak: r.pipeline().model_nis_peak(),
    }
}

/// The first frame out of the model and the first one back in after it (grid times, s).
fn episode(frames: &[JointFrame]) -> (f64, f64) {
    let first_out = frames
        .iter()
        .find(|f| !f.in_model)
        .expect("an episode")
        .time_s;
    let back_in = frames
        .iter()
        .find(|f| f.time_s > first_out && f.in_model)
        .expect("the episode ends")
        .time_s;
    (first_out, back_in)
}

fn frame_at(frames: &[JointFrame], t: f64) -> &JointFrame {
    frames
        .iter()
        .min_by(|a, b| (a.time_s - t).abs().total_cmp(&(b.time_s - t).abs()))
        .unwrap()
}

#[test]
fn squat_sessions_are_never_out_of_the_model() {
    // Both legs, the family's bodies, soft tissue and sensor errors.
    for seed in [5100, 5101, 5102, 5103] {
        let side = if seed % 2 == 0 {
            Side::Right
        } else {
            Side::Left
        };
        let sim = SimSession::generate(&SimConfig::family(seed, side));
        let r = run(&recipe(&sim), &sim.recording);
        assert_eq!(r.stats.model_episodes, 0, "seed {seed}: {:?}", r.stats);
        assert!(r.frames.iter().all(|f| f.in_model), "seed {seed}");
    }
}

/// Family seed 5001 (left leg) with the nominal placement, as `imupose evaluate` runs it:
/// misplacement and soft tissue push the knee's adduction against its 8° bound at the
/// descents (724 clamped steps). A hard stop there (angle held, rates zeroed, as before
/// 2026-12-21) made the gyros disagree with the zeroed rates at every step: 4 episodes,
/// 11.4 s of squatting flagged out of the model (seed 5019 before the knee axis was
/// mirrored: the knee filter's mean from 0.004 to 0.1 within 0.05 s). The secondary
/// rotations are now projected onto their bounds (`FilterChain` clamp).
#[test]
fn a_knee_rotation_at_its_bound_is_not_taken_for_a_walk() {
    let sim = SimSession::generate(&SimConfig::family(5001, Side::Left));
    let recipe = Recipe::new(
        &Placement::nominal(nominal_model(&sim.measures, sim.config.side)),
        &RecipeOptions::default(),
    );
    let r = run(&recipe, &sim.recording);
    assert!(r.stats.clamped[1] > 0, "the bound is met: {:?}", r.stats);
    assert_eq!(r.stats.model_episodes, 0, "{:?}", r.stats);
    assert!(r.frames.iter().all(|f| f.in_model));
}

/// A tuning file of the kind `imupose tune` writes (measurement noise 5× below the
/// default's): the filters' NIS grows with it for the same motion, and with the NIS as the
/// statistic family seed 5108 spent 7.3 s of squatting out of the model. The detector
/// measures innovations against the default noise instead (`StepReport::residual`): no
/// episode in the squats, and a walk is still caught within 0.5 s.
#[test]
fn a_tuned_file_neither_flags_squats_nor_misses_a_walk() {
    let tuning = Tuning {
        sigma_jerk: [80.0, 120.0, 60.0],
        sigma_gyro: [0.02, 0.03, 0.02],
        sigma_acc: [0.5, 0.6, 0.5],
        sigma_yaw: 0.05,
        ..Tuning::default()
    };
    let tuned = |sim: &SimSession| {
        Recipe::new(
            &Placement::nominal(nominal_model(&sim.measures, sim.config.side)),
            &RecipeOptions {
                tuning,
                ..RecipeOptions::default()
            },
        )
    };
    let sim = SimSession::generate(&SimConfig::family(5108, Side::Right));
    let r = run(&tuned(&sim), &sim.recording);
    assert_eq!(r.stats.model_episodes, 0, "{:?}", r.stats);

    let sim = squat_session(2);
    let (samples, t_walk, _) = sim.with_walk(4.0, 1.57, 3.0);
    let r = run(&tuned(&sim), &samples);
    assert_eq!(r.stats.model_episodes, 1, "{:?}", r.stats);
    let (first_out, _) = episode(&r.frames);
    assert!(
        first_out > t_walk && first_out < t_walk + 0.5,
        "detected at {first_out:.3} s, the walk began at {t_walk:.3} s"
    );
}

#[test]
fn walking_is_flagged_the_biases_kept_and_the_next_standing_restarts() {
    let sim = squat_session(3);
    let recipe = recipe(&sim);
    let before = run(&recipe, &sim.recording);
    let (samples, t_walk, t_stand) = sim.with_walk(6.0, 1.57, 3.0);
    let r = run(&recipe, &samples);
    assert_eq!(r.stats.model_episodes, 1, "{:?}", r.stats);
    assert_eq!(r.stats.model_recoveries, 1, "{:?}", r.stats);
    // The margin the squats kept is reported, not the walk's rise before its detection
    // (committed once the chain copies age: 0.109 here if counted at once).
    assert!(
        r.peak > 0.0 && r.peak < 0.5 * MODEL_NIS_MAX && (r.peak - before.peak).abs() < 1e-3,
        "peak {} with the walk, {} without",
        r.peak,
        before.peak
    );

    // Detected within 0.5 s of the walk's start; every frame from there to the restart
    // is out of the model, and none of its joints is fresh or valid.
    let (first_out, back_in) = episode(&r.frames);
    assert!(
        first_out > t_walk && first_out < t_walk + 0.5,
        "detected at {first_out:.3} s, the walk began at {t_walk:.3} s"
    );
    assert!(
        back_in > t_stand + 0.4 && back_in < t_stand + 1.5,
        "restarted at {back_in:.3} s, standing from {t_stand:.3} s"
    );
    for f in r
        .frames
        .iter()
        .filter(|f| f.time_s >= first_out && f.time_s < back_in)
    {
        assert!(
            !f.in_model && f.joint_fresh == [false; 3] && f.joint_valid == [false; 3],
            "t = {}",
            f.time_s
        );
    }
    assert_eq!(
        r.stats.out_of_model_frames,
        r.frames.iter().filter(|f| !f.in_model).count() as u64
    );

    // The biases are those learned before the walk (to 1 mg), not the walk's.
    for k in 0..3 {
        for i in 0..3 {
            let d = (r.accel_bias[k][i] - before.accel_bias[k][i]).abs();
            assert!(d < 0.01, "sensor {k} axis {i}: bias moved by {d} m/s²");
        }
    }
    // The standing after it reads as the standing before it (the same pose).
    // (0.1 s before the end: the very last grid points lack a sensor's next sample)
    let end = frame_at(&r.frames, r.frames.last().unwrap().time_s - 0.1);
    let start = frame_at(&r.frames, 1.9);
    assert!(start.settled && end.in_model);
    for i in 0..7 {
        let d = (end.angles_deg[i] - start.angles_deg[i]).abs();
        assert!(
            d < 0.5,
            "angle {i}: {:.2}° at the end against {:.2}° at the first standing",
            end.angles_deg[i],
            start.angles_deg[i]
        );
    }
    assert_eq!(end.joint_fresh, [true; 3]);
    assert_eq!(end.joint_valid, [true; 3]);
}

#[test]
fn a_short_burst_without_standing_ends_when_the_innovations_calm_down() {
    // A stumble: one second of the sway and leg swing without a turn, then standing
    // again but never still long enough for a quiet standing (a slow rock of 0.1 rad/s,
    // above the still threshold, which the model describes).
    let sim = squat_session(3);
    let recipe = recipe(&sim);
    let (mut samples, t_walk, _) = sim.with_walk(1.0, 0.0, 4.0);
    for s in samples.iter_mut().filter(|s| s.time_s > t_walk + 1.0) {
        let k = s.sensor.index();
        let r = sim.model.mounts[k].rotation.transpose();
        // all three sway together about the ankle's flexion axis: a slow rock the
        // fixed-foot model describes (small, ±0.5°), not still
        let w = r * Vector3::y() * 0.1 * (2.0 * std::f64::consts::PI * s.time_s).sin();
        for i in 0..3 {
            s.gyro[i] += w[i];
        }
    }
    let r = run(&recipe, &samples);
    assert_eq!(r.stats.model_episodes, 1, "{:?}", r.stats);
    assert_eq!(r.stats.model_recoveries, 0, "{:?}", r.stats);
    let (first_out, back_in) = episode(&r.frames);
    assert!(
        back_in - first_out >= MODEL_CALM_S,
        "ended {:.2} s after it began",
        back_in - first_out
    );
    assert!(r.frames.last().unwrap().in_model);
}

#[test]
fn a_still_seated_pose_after_the_walk_is_not_taken_for_the_standing() {
    // After the walk, 2 s still with the thigh horizontal (seated: knee and hip at 80°),
    // then the standing: the restart waits for the standing.
    let sim = squat_session(2);
    let recipe = recipe(&sim);
    let (mut samples, _, t_stand) = sim.with_walk(4.0, 1.57, 4.0);
    let thigh = sim.model.mounts[1].rotation;
    let seat = nalgebra::Rotation3::from_axis_angle(&Vector3::y_axis(), 80f64.to_radians());
    for s in samples
        .iter_mut()
        .filter(|s| s.sensor.index() == 1 && s.time_s >= t_stand && s.time_s < t_stand + 2.0)
    {
        let a = thigh.transpose() * (seat.inverse() * (thigh * Vector3::from(s.accel)));
        s.accel = [a.x, a.y, a.z];
    }
    let r = run(&recipe, &samples);
    assert_eq!(r.stats.model_recoveries, 1, "{:?}", r.stats);
    let (_, back_in) = episode(&r.frames);
    assert!(
        back_in > t_stand + 2.4 && back_in < t_stand + 3.5,
        "restarted at {back_in:.3} s; seated from {t_stand:.3} s, standing from {:.3} s",
        t_stand + 2.0
    );
}

#[test]
fn a_walk_does_not_feed_the_online_knee_axis() {
    // The daemon's recipe with the online knee-axis headings: the gyro pairs of a walk
    // are not knee flexion about a fixed foot and must not enter the fit.
    let sim = squat_session(2);
    let recipe = Recipe::new(
        &Placement::nominal(nominal_model(&sim.measures, sim.config.side)),
        &RecipeOptions {
            knee_axis: true,
            ..RecipeOptions::live(Tuning::default())
        },
    );
    let headings = |samples: &[ImuSample]| {
        let r = run_offline(&recipe, samples, |_| {});
        (r.pipeline().online_knee_headings(), *r.pipeline().model())
    };
    let (before, model) = headings(&sim.recording);
    // (20 s of walking: more gyro pairs than the fit's second stage waits for; when they
    // entered it, the headings moved by 0.7°)
    let (samples, _, _) = sim.with_walk(20.0, 1.57, 3.0);
    let (after, model_after) = headings(&samples);
    assert_eq!(
        before, after,
        "the headings identified before the walk stay"
    );
    assert_eq!(model, model_after);
}
