//! Gyro biases of still windows are queued by time and applied when the grid reaches a
//! window's end (`Pipeline::apply_pending`); each sensor's queue holds two. When windows
//! complete faster than the grid advances (a consumer that does not pop, so the output
//! ring is full and the grid stops; or a sensor far ahead of the others), the oldest
//! waiting bias is applied at once, so that none is lost and they stay in order.

use imupose_model::anthropometrics::{BodyMeasures, Sex, nominal_model};
use imupose_model::kinematics::Side;
use imupose_pipeline::estimator::Pipeline;
use imupose_pipeline::types::{ImuSample, SensorId};
use imupose_pipeline::{Placement, Recipe, RecipeOptions};

/// Bias drift of the synthetic gyros, rad/s per s: slow enough that every window is still,
/// fast enough that windows 0.5 s apart differ by 1e-3 rad/s.
const DRIFT: f64 = 0.002;
/// Sample period, s.
const DT: f64 = 0.01;

/// Gyro bias of sensor `k` at `t` (s), rad/s: a distinct start per sensor and axis.
fn bias(k: usize, t: f64) -> [f64; 3] {
    std::array::from_fn(|j| 0.004 * (k as f64 + 1.0) - 0.002 * j as f64 + DRIFT * t)
}

/// Three still sensors for `seconds`, sorted by time.
fn still_samples(seconds: f64) -> Vec<ImuSample> {
    let n = (seconds / DT).round() as usize;
    let mut out = Vec::with_capacity(3 * n);
    for i in 0..n {
        let t = i as f64 * DT;
        for (k, sensor) in SensorId::ALL.into_iter().enumerate() {
            out.push(ImuSample {
                sensor,
                time_s: t,
                gyro: bias(k, t),
                accel: [0.0, 0.0, 9.81],
                mag: None,
            });
        }
    }
    out
}

fn pipeline() -> Pipeline {
    let measures = BodyMeasures::from_height(1.72, Sex::Female);
    // Each window's own mean, so that every queued bias names its window: the queue is
    // what is tested here (the default mean over the whole still run is tested in
    // `estimator::bias_run_tests`).
    let recipe = Recipe::new(
        &Placement::nominal(nominal_model(&measures, Side::Right)),
        &RecipeOptions {
            bias_over_run: false,
            ..RecipeOptions::default()
        },
    );
    Pipeline::new(recipe.pipeline_config())
}

/// The mean bias of a window of 1.5 s ending at `t_end`: the drift's value at its middle.
fn window_bias(k: usize, t_end: f64) -> [f64; 3] {
    bias(k, t_end - 0.75)
}

fn assert_bias(got: [[f64; 3]; 3], t_end: f64, what: &str) {
    for (k, g) in got.iter().enumerate() {
        let want = window_bias(k, t_end);
        for j in 0..3 {
            assert!(
                (g[j] - want[j]).abs() < 2.5e-4,
                "{what}: sensor {k} axis {j}: bias {:.5} rad/s, the window ending at {t_end} s has {:.5} (windows 0.5 s apart differ by {:.4})",
                g[j],
                want[j],
                DRIFT * 0.5
            );
        }
    }
}

#[test]
fn windows_ahead_of_a_stopped_grid_are_applied_oldest_first_and_none_is_lost() {
    let samples = still_samples(6.0);
    let mut p = pipeline();
    // Nobody pops: the output ring (256 frames, 1.28 s) fills and the grid stops, while
    // the still windows go on completing every 0.5 s from 1.5 s.
    let mut popped = 0;
    for s in &samples {
        assert!(p.push(*s), "sample refused: {s:?}");
    }
    let windows = p.stats.bias_updates;
    // One window per block from the third block on: 1.5, 2.0, …, 5.5 s (the block ending
    // at 6.0 s has no sample after it to close it), per sensor.
    assert_eq!(windows, 3 * 9, "{:?}", p.stats);
    // Two windows wait (5.0 and 5.5 s); every one before them was applied, in order: the
    // bias in use is the window ending at 4.5 s, although the grid is near 1.3 s.
    assert_bias(p.gyro_bias(), 4.5, "before popping");
    // Popping lets the grid reach the waiting windows: the last one is applied.
    while p.pop().is_some() {
        popped += 1;
    }
    p.finish();
    while p.pop().is_some() {
        popped += 1;
    }
    assert!(popped > 1000, "{popped} frames");
    assert_bias(p.gyro_bias(), 5.5, "after popping");
}

#[test]
fn a_consumer_that_keeps_up_gets_each_bias_at_its_window_end() {
    let samples = still_samples(6.0);
    let mut p = pipeline();
    // (time of the last frame popped before the change, of the last popped with it, bias)
    let mut seen: Vec<(f64, f64, [[f64; 3]; 3])> = Vec::new();
    let mut last_bias = p.gyro_bias();
    let mut last_t = f64::NEG_INFINITY;
    // After a drain the ring is empty: every grid frame processed has been popped, so a
    // change of bias seen now was applied by one of the frames just popped.
    let mut drain = |p: &mut Pipeline| {
        let before = last_t;
        while let Some(f) = p.pop() {
            last_t = f.time_s;
        }
        let b = p.gyro_bias();
        if b != last_bias {
            seen.push((before, last_t, b));
            last_bias = b;
        }
    };
    for s in &samples {
        assert!(p.push(*s));
        drain(&mut p);
    }
    p.finish();
    drain(&mut p);
    assert_eq!(p.stats.bias_updates, 3 * 9);
    // One change per window (1.5, 2.0, …, 5.5 s), made by the first grid frame at or
    // after the window's end: not before it, and not later than the frames that followed.
    assert_eq!(seen.len(), 9, "bias changes: {seen:?}");
    for (i, (before, upto, b)) in seen.iter().enumerate() {
        let t_end = 1.5 + 0.5 * i as f64;
        assert!(
            *before < t_end && *upto >= t_end - 1e-9,
            "window {i} (ends {t_end} s) applied by a frame in ({before}, {upto}] s"
        );
        assert_bias(*b, t_end, &format!("window ending at {t_end} s"));
    }
}
