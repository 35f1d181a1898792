//! Bodies are mirror images of each other; so must the simulator's legs be, or a systematic
//! error of the estimator on one leg hides behind the opposite error on the other. The
//! soft-tissue artefact turns the thigh and shank sensors about axes with axial parts: on
//! the left leg those axes must be mirrored ((x, y, z) → (−x, y, −z) in the shared segment
//! frame, a rotation axis being a pseudovector), so the artefact turns both legs the same
//! way anatomically. Until 2026-12-21 it did not, and the hip's internal-rotation error in
//! deep flexion came out positive on right legs and negative on left ones.

use imupose_model::filters::Tuning;
use imupose_model::kinematics::Side;
use imupose_pipeline::runner::run_offline;
use imupose_pipeline::types::JointFrame;
use imupose_pipeline::{Placement, Recipe, RecipeOptions};
use imupose_sim::{Misplacement, SensorErrors, SimConfig, SimSession};

/// Runs the estimator with the true placement over `sim` and hands each settled frame to
/// `f` with the true angles at its time (degrees).
fn run_true(sim: &SimSession, mut f: impl FnMut(&JointFrame, [f64; 7])) {
    let placement = Placement {
        model: sim.model,
        explicit: [true; 3],
        calibrated: false,
        knee_axis_given: true,
    };
    let recipe = Recipe::new(&placement, &RecipeOptions::live(Tuning::default()));
    let t0 = sim.truth[0].0;
    run_offline(&recipe, &sim.recording, |frame| {
        let i = (((frame.time_s - t0) * 200.0).round() as usize).min(sim.truth.len() - 1);
        if frame.settled {
            f(frame, sim.truth[i].1.map(f64::to_degrees));
        }
    });
}

/// Mean signed error (estimate − truth, degrees) of hip and ankle internal rotation over
/// the frames with the knee flexed beyond 45°, with the true placement, exact signals and
/// only the soft-tissue artefact (thigh 5°, shank 3° at 90° flexion).
fn deep_rotation_errors(side: Side) -> (f64, f64) {
    let sim = SimSession::generate(&SimConfig {
        seed: 7,
        side,
        errors: SensorErrors::IDEAL,
        misplacement: Misplacement::NONE,
        standing_offset_sd: 0.0,
        soft_tissue: [3f64.to_radians(), 5f64.to_radians(), 0.0],
        ..SimConfig::default()
    });
    let (mut hip, mut ankle, mut n) = (0.0, 0.0, 0.0);
    run_true(&sim, |f, truth| {
        if truth[3] > 45.0 {
            hip += f.angles_deg[6] - truth[6];
            ankle += f.angles_deg[0] - truth[0];
            n += 1.0;
        }
    });
    assert!(n > 200.0, "{side:?}: {n} deep frames");
    (hip / n, ankle / n)
}

#[test]
fn soft_tissue_turns_both_legs_alike() {
    let (hip_r, ankle_r) = deep_rotation_errors(Side::Right);
    let (hip_l, ankle_l) = deep_rotation_errors(Side::Left);
    eprintln!(
        "deep-flexion error, right / left: hip IR {hip_r:+.2} / {hip_l:+.2}, ankle IR {ankle_r:+.2} / {ankle_l:+.2} deg"
    );
    for (what, r, l) in [("hip", hip_r, hip_l), ("ankle", ankle_r, ankle_l)] {
        // The artefact is large enough to show, and the same on both legs.
        assert!(r.abs() > 0.5, "{what}: right {r:.2} deg");
        assert!(
            r * l > 0.0 && (r - l).abs() < 0.3 * r.abs().max(l.abs()),
            "{what} IR: right {r:+.2} deg, left {l:+.2} deg"
        );
    }
}

/// Per-angle mean signed error and RMS error (degrees) of one family subject with exact
/// signals and sensors where the nominal table puts them, true placement.
fn family_errors(side: Side) -> [(f64, f64); 7] {
    let sim = SimSession::generate(&SimConfig {
        errors: SensorErrors::IDEAL,
        misplacement: Misplacement::NONE,
        ..SimConfig::family(5000, side)
    });
    let mut sums = [(0.0, 0.0); 7];
    let mut n = 0.0;
    run_true(&sim, |f, truth| {
        for (s, (e, t)) in sums.iter_mut().zip(f.angles_deg.iter().zip(truth)) {
            s.0 += e - t;
            s.1 += (e - t).powi(2);
        }
        n += 1.0;
    });
    sums.map(|(s, s2)| (s / n, (s2 / n).sqrt()))
}

/// The whole family subject (coupled knee, oblique axis, standing posture, sway, soft
/// tissue) on either leg: the same errors, angle by angle, since every draw is the same
/// and the contract's angles keep their clinical meaning on both sides. (With the knee
/// axis's obliquity unmirrored, as until 2026-12-21, hip flexion differed by 0.07° and
/// hip rotation by 0.09°.)
#[test]
fn a_family_subject_scores_the_same_on_either_leg() {
    let (r, l) = (family_errors(Side::Right), family_errors(Side::Left));
    for i in 0..7 {
        eprintln!(
            "angle {i}: mean {:+.3} / {:+.3}, RMS {:.3} / {:.3} deg (right / left)",
            r[i].0, l[i].0, r[i].1, l[i].1
        );
    }
    for i in 0..7 {
        assert!(
            (r[i].0 - l[i].0).abs() < 0.01 && (r[i].1 - l[i].1).abs() < 0.01,
            "angle {i}: right {:?}, left {:?}",
            r[i],
            l[i]
        );
    }
}
