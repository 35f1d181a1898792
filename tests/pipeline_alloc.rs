//! The estimator's per-frame path allocates nothing: a counting global allocator over a
//! few thousand frames of a simulated session (samples in, frames out). The allocator is
//! the shared one of `tests/support/alloc.rs` (per-thread counts; this test is one thread).

use std::ops::ControlFlow;

use imupose_model::anthropometrics::nominal_model;
use imupose_model::filters::Tuning;
use imupose_pipeline::runner::{drive, drive_end};
use imupose_pipeline::types::{ImuSample, JointFrame, SensorId};
use imupose_pipeline::{KneeStage, Placement, Recipe, RecipeOptions, Runner};
use imupose_sim::{SimConfig, SimSession};
use imupose_testkit::alloc::allocations_on_this_thread;

#[global_allocator]
static GLOBAL: imupose_testkit::alloc::Counting = imupose_testkit::alloc::Counting;

#[test]
fn pipeline_steps_do_not_allocate() {
    let sim = SimSession::generate(&SimConfig::default());
    // the simulator emits the pipeline's own sample type
    let samples: Vec<ImuSample> = sim.recording.clone();
    let model = nominal_model(&sim.measures, sim.config.side);
    // the daemon's recipe with the (opt-in) online knee-axis identification, which runs
    // inside the measured span too
    let recipe = Recipe::new(
        &Placement::nominal(model),
        &RecipeOptions {
            knee_axis: true,
            ..RecipeOptions::live(Tuning::default())
        },
    );
    assert_eq!(recipe.knee_stage, KneeStage::Online);
    let mut p = Runner::live(&recipe).unwrap();
    let mut frames = 0u64;
    let mut knee_max: f64 = 0.0;
    let mut settled_at = None;
    let start = allocations_on_this_thread();
    let mut take = |f: &JointFrame| {
        frames += 1;
        knee_max = knee_max.max(f.angles_deg[3]);
        if f.settled && settled_at.is_none() {
            settled_at = Some(f.time_s);
        }
        ControlFlow::Continue(())
    };
    let _ = drive(&mut p, &samples, |_| {}, &mut take);
    let first = allocations_on_this_thread() - start;
    // a 3 s gap of the thigh (stale handling: rate decay, null angles, re-acquisition)
    let t_end = samples.last().unwrap().time_s;
    let gap: Vec<ImuSample> = samples
        .iter()
        .filter(|s| s.sensor != SensorId::Thigh || s.time_s < 5.0 || s.time_s > 8.0)
        .map(|s| ImuSample {
            time_s: s.time_s + t_end + 1.0,
            ..*s
        })
        .collect();
    let before = p.pipeline().stats.frames;
    let resumed = allocations_on_this_thread();
    let _ = drive(&mut p, &gap, |_| {}, &mut take);
    let _ = drive_end(&mut p, &mut take);
    let second = allocations_on_this_thread() - resumed;
    assert!(
        before > 4000 && frames > 2 * before - 400,
        "{before} {frames}"
    );
    assert!(knee_max > 40.0, "the squats were estimated: {knee_max}");
    assert!(
        allocations_on_this_thread() > 0,
        "the counting allocator saw nothing at all (not installed?)"
    );
    assert_eq!(
        first + second,
        0,
        "allocations on the estimator path over {frames} frames"
    );
}
