//! The estimate depends on the samples and their times only, not on the order in which
//! the three sensors' samples reach the pipeline. Live, ports and the host interleave
//! them (one sensor's batch of frames, then another's, a port lagging by tens of
//! milliseconds); a replay of the recording pushes them sorted by time. Both must give the
//! same frames, or the daemon's stream could not be reproduced from its own recording.
//! (Before the quiet-standing alignment and the gyro biases were applied by grid time,
//! they took effect at whichever grid frame happened to be processed when a still window
//! completed: up to 7° apart in hip flexion in `tests/daemon_hardware.rs`'s matrix under
//! load.)

use imupose_model::anthropometrics::nominal_model;
use imupose_model::filters::Tuning;
use imupose_pipeline::runner::run_offline;
use imupose_pipeline::types::{ImuSample, JointFrame};
use imupose_pipeline::{Placement, Recipe, RecipeOptions};
use imupose_sim::{SimConfig, SimSession};

fn run(recipe: &Recipe, samples: &[ImuSample]) -> Vec<JointFrame> {
    let mut out = Vec::new();
    run_offline(recipe, samples, |f| out.push(*f));
    out
}

/// `samples` in a live-like arrival order: sensor k's samples are delivered in batches
/// of `batch[k]` frames, each batch `lag_s[k]` after its last sample's time (at ~90 Hz
/// the first frame of a batch comes at most 70 ms after its own time, within the
/// resampler's 100 ms wait, so no sensor is ever stale).
fn as_delivered(samples: &[ImuSample], batch: [usize; 3], lag_s: [f64; 3]) -> Vec<ImuSample> {
    let mut per: [Vec<ImuSample>; 3] = Default::default();
    for s in samples {
        per[s.sensor.index()].push(*s);
    }
    let mut arrivals: Vec<(f64, usize, ImuSample)> = Vec::new();
    let mut n = 0;
    for k in 0..3 {
        for chunk in per[k].chunks(batch[k]) {
            let at = chunk.last().unwrap().time_s + lag_s[k];
            for s in chunk {
                arrivals.push((at, n, *s));
                n += 1;
            }
        }
    }
    arrivals.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    arrivals.into_iter().map(|a| a.2).collect()
}

#[test]
fn interleaving_of_the_sensors_does_not_change_the_estimate() {
    let sim = SimSession::generate(&SimConfig {
        squats: 3,
        ..SimConfig::default()
    });
    let mut sorted = sim.recording.clone();
    sorted.sort_by(|a, b| a.time_s.total_cmp(&b.time_s));
    for explicit in [false, true] {
        let recipe = Recipe::new(
            &Placement {
                explicit: [explicit; 3],
                ..Placement::nominal(nominal_model(&sim.measures, sim.config.side))
            },
            &RecipeOptions::live(Tuning::default()),
        );
        let reference = run(&recipe, &sorted);
        assert!(reference.len() > 2000, "{} frames", reference.len());
        assert!(reference.iter().any(|f| f.settled), "quiet standing found");
        for (batch, lag) in [
            ([1, 4, 2], [0.0, 0.03, 0.02]),
            ([3, 1, 5], [0.03, 0.0, 0.02]),
            ([5, 5, 1], [0.02, 0.025, 0.0]),
        ] {
            let live = run(&recipe, &as_delivered(&sorted, batch, lag));
            assert_eq!(live.len(), reference.len(), "batches {batch:?}");
            for (a, b) in live.iter().zip(&reference) {
                assert_eq!(a.time_s, b.time_s);
                assert_eq!(a.sensor_fresh, b.sensor_fresh, "t = {}", a.time_s);
                assert_eq!(a.settled, b.settled, "settled at t = {}", a.time_s);
                for i in 0..7 {
                    assert!(
                        (a.angles_deg[i] - b.angles_deg[i]).abs() < 1e-9,
                        "explicit {explicit}, batches {batch:?}, lags {lag:?}: angle {i} at t = {:.3} s: {} against {}",
                        a.time_s,
                        a.angles_deg[i],
                        b.angles_deg[i]
                    );
                }
            }
        }
    }
}

#[test]
fn interleaving_does_not_change_an_episode_out_of_the_model() {
    // Its start (from the innovations, by grid time) and its end (a quiet standing's
    // still blocks, checked by grid time) are the same however the samples arrive.
    let sim = SimSession::generate(&SimConfig {
        squats: 2,
        ..SimConfig::default()
    });
    let (sorted, _, _) = sim.with_walk(4.0, 1.57, 3.0);
    let recipe = Recipe::new(
        &Placement::nominal(nominal_model(&sim.measures, sim.config.side)),
        &RecipeOptions::live(Tuning::default()),
    );
    let reference = run(&recipe, &sorted);
    assert!(reference.iter().any(|f| !f.in_model), "an episode");
    assert!(reference.last().unwrap().in_model, "ended");
    for (batch, lag) in [
        ([1, 4, 2], [0.0, 0.03, 0.02]),
        ([5, 5, 1], [0.02, 0.025, 0.0]),
    ] {
        let live = run(&recipe, &as_delivered(&sorted, batch, lag));
        assert_eq!(live.len(), reference.len(), "batches {batch:?}");
        for (a, b) in live.iter().zip(&reference) {
            assert_eq!(a.in_model, b.in_model, "in_model at t = {}", a.time_s);
            for i in 0..7 {
                assert!(
                    (a.angles_deg[i] - b.angles_deg[i]).abs() < 1e-9,
                    "batches {batch:?}: angle {i} at t = {:.3} s",
                    a.time_s
                );
            }
        }
    }
}
