//! The compass as an optional input (`PipelineConfig::compass`, docs/estimator.md, "The
//! compass"): without compass readings it changes nothing; in the Earth's field alone it
//! holds each sensor's own heading and every reading is trusted; near steel the readings
//! whose field's norm or dip moved are refused and counted.

use imupose_model::filters::Tuning;
use imupose_pipeline::runner::run_offline;
use imupose_pipeline::types::{ImuSample, JointFrame};
use imupose_pipeline::{Placement, Recipe, RecipeOptions};
use imupose_sim::magnetic::Room;
use imupose_sim::{Activity, MagField, SimConfig, SimSession};

fn plan() -> Vec<Activity> {
    vec![
        Activity::Standing { seconds: 6.0 },
        Activity::Turn {
            deg: 15.0,
            hold_s: 6.0,
            move_s: 1.2,
            hip_share: 0.8,
        },
        Activity::Standing { seconds: 3.0 },
        Activity::Squat {
            reps: 3,
            period_s: 3.0,
            knee_deg: 60.0,
            single_leg: true,
        },
        Activity::Standing { seconds: 4.0 },
    ]
}

fn session(mag: MagField) -> SimSession {
    let cfg = SimConfig {
        seed: 11,
        mag,
        ..SimConfig::default()
    };
    SimSession::generate_plan(&cfg, &plan())
}

fn run(
    sim: &SimSession,
    samples: &[ImuSample],
    compass: bool,
) -> (Vec<JointFrame>, imupose_pipeline::estimator::PipelineStats) {
    let recipe = Recipe::new(
        &Placement {
            model: sim.model,
            explicit: [true; 3],
            calibrated: false,
            knee_axis_given: false,
        },
        &RecipeOptions {
            compass,
            ..RecipeOptions::live(Tuning::default())
        },
    );
    let mut frames = Vec::new();
    let r = run_offline(&recipe, samples, |f| frames.push(*f));
    (frames, r.pipeline().stats)
}

fn same(a: &[JointFrame], b: &[JointFrame]) -> bool {
    a.len() == b.len()
        && a.iter().zip(b).all(|(x, y)| {
            x.angles_deg
                .iter()
                .zip(&y.angles_deg)
                .all(|(p, q)| p.to_bits() == q.to_bits())
        })
}

#[test]
fn without_readings_the_compass_changes_nothing_and_the_field_changes_no_other_signal() {
    let plain = session(MagField::OFF);
    let with = session(MagField::draw(Room::Homogeneous, 11));
    assert!(plain.recording.iter().all(|s| s.mag.is_none()));
    assert!(with.recording.iter().all(|s| s.mag.is_some()));
    // the field's draws are its own: every gyro and accelerometer value is the same
    assert_eq!(plain.recording.len(), with.recording.len());
    assert!(
        plain
            .recording
            .iter()
            .zip(&with.recording)
            .all(|(a, b)| a.gyro == b.gyro && a.accel == b.accel && a.time_s == b.time_s)
    );
    let (off, _) = run(&plain, &plain.recording, false);
    let (on, stats) = run(&plain, &plain.recording, true);
    assert!(same(&off, &on), "the compass flag alone changed the output");
    assert_eq!(stats.compass_used, [0; 3]);
    // readings present but not used: the same output again
    let (ignored, _) = run(&with, &with.recording, false);
    assert!(same(&off, &ignored));
}

#[test]
fn the_earths_field_is_trusted_and_steel_nearby_is_refused() {
    let exact = session(MagField::draw(Room::Exact, 11));
    let (frames, stats) = run(&exact, &exact.recording, true);
    assert!(!frames.is_empty());
    for k in 0..3 {
        assert!(stats.compass_used[k] > 1000, "{stats:?}");
        assert_eq!(stats.compass_refused[k], 0, "{stats:?}");
    }
    // A strong dipole at the tibia's height beside the patient: its field changes as
    // the shank moves through the squats; some readings are refused.
    let mut steel = MagField::draw(Room::Exact, 11);
    steel.dipoles[0] = imupose_sim::magnetic::Dipole {
        position: [0.35, 0.0, 0.3],
        moment: [0.0, 3.0, 3.0],
    };
    steel.n_dipoles = 1;
    let near = session(steel);
    let (_, stats) = run(&near, &near.recording, true);
    assert!(stats.compass_refused[0] > 0, "{stats:?}");
}
