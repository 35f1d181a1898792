//! No invented motion: stale inputs stop a joint (rates to zero within 0.1 s, angles
//! held, not fresh; after 1 s not valid), the returning sensor is re-acquired by its
//! filter alone within 0.5 s, and no fresh angle lies outside the anatomical limits.
//! Synthetic gaps cut into a simulated squat session.

use imupose_model::anthropometrics::nominal_model;
use imupose_model::filters::{ANATOMICAL_LIMITS_DEG, Tuning};
use imupose_pipeline::estimator::{INVALID_AFTER_S, PipelineStats};
use imupose_pipeline::runner::run_offline;
use imupose_pipeline::types::{ImuSample, JOINT_ANGLES, JointFrame, SensorId};
use imupose_pipeline::{Placement, Recipe, RecipeOptions};
use imupose_sim::{SimConfig, SimSession};

fn session() -> (SimSession, Recipe) {
    let sim = SimSession::generate(&SimConfig {
        squats: 6,
        ..SimConfig::default()
    });
    let recipe = Recipe::new(
        &Placement::nominal(nominal_model(&sim.measures, sim.config.side)),
        &RecipeOptions::live(Tuning::default()),
    );
    (sim, recipe)
}

fn run(recipe: &Recipe, samples: &[ImuSample]) -> (Vec<JointFrame>, PipelineStats) {
    let mut out = Vec::new();
    let r = run_offline(recipe, samples, |f| out.push(*f));
    (out, r.pipeline().stats)
}

/// Removes `sensor`'s samples in `[t0, t1)`.
fn cut(samples: &[ImuSample], sensor: SensorId, t0: f64, t1: f64) -> Vec<ImuSample> {
    samples
        .iter()
        .filter(|s| s.sensor != sensor || s.time_s < t0 || s.time_s >= t1)
        .copied()
        .collect()
}

/// The time (after settling) where the reference knee flexes fastest.
fn fast_knee_time(reference: &[JointFrame]) -> f64 {
    reference
        .iter()
        .filter(|f| f.settled && f.time_s > 5.0 && f.time_s < 14.0)
        .max_by(|a, b| {
            a.velocities_deg_s[3]
                .abs()
                .total_cmp(&b.velocities_deg_s[3].abs())
        })
        .unwrap()
        .time_s
}

/// Fresh angles are never outside the anatomical limits.
fn assert_fresh_within_limits(frames: &[JointFrame]) {
    for f in frames {
        for (j, r) in JOINT_ANGLES.iter().enumerate() {
            if f.joint_fresh[j] {
                for i in r.clone() {
                    let (lo, hi) = ANATOMICAL_LIMITS_DEG[i];
                    assert!(
                        f.angles_deg[i] >= lo - 1e-9 && f.angles_deg[i] <= hi + 1e-9,
                        "fresh angle {i} = {} at {}",
                        f.angles_deg[i],
                        f.time_s
                    );
                }
            }
        }
    }
}

#[test]
fn a_long_thigh_gap_holds_the_knee_and_hip_then_nulls_them_then_reacquires() {
    let (sim, recipe) = session();
    let (reference, _) = run(&recipe, &sim.recording);
    let t_fast = fast_knee_time(&reference);
    let v_fast = reference
        .iter()
        .find(|f| f.time_s >= t_fast)
        .unwrap()
        .velocities_deg_s[3];
    assert!(
        v_fast.abs() > 30.0,
        "the gap starts mid-squat: {v_fast} deg/s"
    );
    let (g0, g1) = (t_fast, t_fast + 2.0);
    let (frames, stats) = run(&recipe, &cut(&sim.recording, SensorId::Thigh, g0, g1));
    assert_eq!(frames.len(), reference.len());
    assert_eq!(
        stats.reacquired,
        [0, 1, 1],
        "the knee and hip filters restart, not the ankle"
    );
    assert_fresh_within_limits(&frames);

    // The ankle's inputs never went stale and its filter is upstream: untouched.
    for (f, r) in frames.iter().zip(&reference) {
        assert_eq!(f.angles_deg[0..3], r.angles_deg[0..3], "{}", f.time_s);
        assert!(f.joint_valid[0]);
    }

    let stale_start = frames
        .iter()
        .find(|f| f.time_s > g0 - 0.1 && !f.sensor_fresh[1])
        .unwrap()
        .time_s;
    let back = frames
        .iter()
        .find(|f| f.time_s > stale_start && f.sensor_fresh[1])
        .unwrap()
        .time_s;
    // Rates decay to exactly zero within 0.1 s; then the angles do not move.
    let stopped = frames
        .iter()
        .find(|f| f.time_s >= stale_start && f.velocities_deg_s[3..7].iter().all(|v| *v == 0.0))
        .unwrap();
    let decay_s = stopped.time_s - stale_start;
    let at_stale = frames.iter().find(|f| f.time_s == stale_start).unwrap();
    let drift = (stopped.angles_deg[3] - at_stale.angles_deg[3]).abs();
    eprintln!(
        "knee at {v_fast:.1} deg/s: rates zero {:.3} s after the thigh went stale, knee moved {drift:.2} deg meanwhile; sensor back after {:.3} s",
        decay_s,
        back - stale_start
    );
    assert!(decay_s <= 0.1 + 1e-9, "{decay_s}");
    assert!(drift < 3.0, "{drift}");
    for f in frames
        .iter()
        .filter(|f| f.time_s >= stale_start && f.time_s < back)
    {
        assert!(!f.joint_fresh[1] && !f.joint_fresh[2], "{}", f.time_s);
        if f.time_s >= stopped.time_s {
            assert_eq!(f.angles_deg[3..7], stopped.angles_deg[3..7], "held");
            assert!(f.velocities_deg_s[3..7].iter().all(|v| *v == 0.0));
        }
        // valid for 1 s after the last fresh frame, then not (angles sent as null)
        let since = f.time_s - stale_start;
        if since < INVALID_AFTER_S - 0.01 {
            assert!(f.joint_valid[1] && f.joint_valid[2], "{since}");
        } else if since > INVALID_AFTER_S + 0.01 {
            assert!(!f.joint_valid[1] && !f.joint_valid[2], "{since}");
        }
    }

    // Re-acquired within 0.5 s of the sensor's return, close to the reference.
    let fresh_again = frames
        .iter()
        .find(|f| f.time_s >= back && f.joint_fresh[1] && f.joint_fresh[2])
        .unwrap()
        .time_s;
    let reacquire_s = fresh_again - back;
    let mut worst = 0.0f64;
    for (f, r) in frames.iter().zip(&reference) {
        if f.time_s >= fresh_again && f.time_s < fresh_again + 2.0 {
            assert!(f.joint_fresh[1] && f.joint_valid[1], "{}", f.time_s);
            worst = worst.max((f.angles_deg[3] - r.angles_deg[3]).abs());
        }
    }
    eprintln!(
        "knee fresh again {reacquire_s:.3} s after the thigh's return; largest knee difference to the gap-free run over the next 2 s {worst:.2} deg"
    );
    assert!(reacquire_s <= 0.5, "{reacquire_s}");
    assert!(worst < 5.0, "{worst}");
}

#[test]
fn a_short_tibia_gap_stops_every_joint_and_keeps_them_valid() {
    let (sim, recipe) = session();
    let (reference, _) = run(&recipe, &sim.recording);
    let g0 = fast_knee_time(&reference);
    let (frames, stats) = run(&recipe, &cut(&sim.recording, SensorId::Tibia, g0, g0 + 0.4));
    assert_eq!(stats.reacquired, [0; 3], "no restart after a short gap");
    assert_fresh_within_limits(&frames);
    let stale: Vec<&JointFrame> = frames
        .iter()
        .filter(|f| f.time_s > g0 - 0.1 && f.time_s < g0 + 0.6 && !f.sensor_fresh[0])
        .collect();
    assert!(stale.len() > 60, "{}", stale.len());
    let t_s = stale[0].time_s;
    for f in &stale {
        assert_eq!(f.joint_fresh, [false; 3]);
        assert_eq!(f.joint_valid, [true; 3], "valid within 1 s");
        if f.time_s >= t_s + 0.1 - 1e-9 {
            assert!(f.velocities_deg_s.iter().all(|v| *v == 0.0), "{}", f.time_s);
        }
    }
    let back = frames
        .iter()
        .find(|f| f.time_s > t_s && f.sensor_fresh[0])
        .unwrap()
        .time_s;
    let fresh = frames
        .iter()
        .find(|f| f.time_s >= back && f.joint_fresh == [true; 3])
        .unwrap()
        .time_s;
    eprintln!(
        "short gap: all joints fresh {:.3} s after the tibia's return",
        fresh - back
    );
    assert!(fresh - back <= 0.5);
    // and the estimate is back on the reference
    let later = frames
        .iter()
        .zip(&reference)
        .find(|(f, _)| f.time_s >= fresh + 0.5);
    let (f, r) = later.unwrap();
    let d = (0..7)
        .map(|i| (f.angles_deg[i] - r.angles_deg[i]).abs())
        .fold(0.0, f64::max);
    assert!(d < 3.0, "{d}");
}

#[test]
fn an_impossible_thigh_signal_is_never_fresh_outside_the_limits() {
    let (sim, recipe) = session();
    // The thigh sensor mounted upside down (rotated 180° about its x axis) without the
    // session saying so: the knee the filters would need is far outside the limits.
    let flipped: Vec<ImuSample> = sim
        .recording
        .iter()
        .map(|s| {
            if s.sensor == SensorId::Thigh && s.time_s > 8.0 {
                ImuSample {
                    gyro: [s.gyro[0], -s.gyro[1], -s.gyro[2]],
                    accel: [s.accel[0], -s.accel[1], -s.accel[2]],
                    ..*s
                }
            } else {
                *s
            }
        })
        .collect();
    let (frames, stats) = run(&recipe, &flipped);
    assert!(stats.clamped[1] > 0, "the knee hit a limit: {stats:?}");
    assert_fresh_within_limits(&frames);
    assert!(
        frames
            .iter()
            .filter(|f| f.time_s > 8.0)
            .any(|f| !f.joint_fresh[1] && f.sensor_fresh[1]),
        "fresh inputs yet a knee that is not fresh"
    );
    let n = frames
        .iter()
        .filter(|f| f.time_s > 8.0 && !f.joint_fresh[1] && f.sensor_fresh[1])
        .count();
    eprintln!(
        "upside-down thigh: {} knee clamps, {n} frames with fresh inputs but a knee not fresh",
        stats.clamped[1]
    );
}

/// All three sensors silent for 3 s (a dongle unplugged): the first sample after it
/// completes the 600 grid points of the outage at once, more than the output ring holds.
/// Every one of them still comes out, in order, with no `seq` or time hole, and none is
/// fresh while nothing arrived.
#[test]
fn a_total_outage_loses_no_frame_and_keeps_seq_and_time_continuous() {
    let (sim, recipe) = session();
    let mut gap = sim.recording.clone();
    for sensor in SensorId::ALL {
        gap = cut(&gap, sensor, 8.0, 11.0);
    }
    let (frames, stats) = run(&recipe, &gap);
    assert_eq!(stats.output_overflow, 0);
    for w in frames.windows(2) {
        assert_eq!(w[1].seq, w[0].seq + 1, "seq hole at {}", w[0].time_s);
        assert!(
            (w[1].time_s - w[0].time_s - 0.005).abs() < 1e-9,
            "time hole {} → {}",
            w[0].time_s,
            w[1].time_s
        );
    }
    let t_end = gap.iter().map(|s| s.time_s).fold(0.0, f64::max);
    assert!(frames.last().unwrap().time_s > t_end - 0.2);
    let inside: Vec<&JointFrame> = frames
        .iter()
        .filter(|f| f.time_s > 8.1 && f.time_s < 10.9)
        .collect();
    assert!(inside.len() > 550, "{} frames in the outage", inside.len());
    assert!(inside.iter().all(|f| f.joint_fresh == [false; 3]));
}
