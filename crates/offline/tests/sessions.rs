//! `imupose evaluate --whole-sessions` (issue 23): its tables have every phase, the squat
//! sets are compared with the first, the turned holds, the frames out of the model and each
//! slip and re-strap are scored. A short plan with every rest activity, so that the test
//! takes seconds; `Plans::session` itself is tested in crates/sim/tests/sessions.rs.

use imupose_model::kinematics::Side;
use imupose_offline::analysis::activities::Mode;
use imupose_offline::analysis::sessions::{GROUPS, render, score, to_json};
use imupose_pipeline::RecipeOptions;
use imupose_pipeline::types::SensorId;
use imupose_sim::{Activity, PhaseKind, SimConfig, SimSession};

/// The plans' squat set: three single-leg squats to 70° of knee flexion, 3 s each.
fn three_squats() -> Activity {
    Activity::Squat {
        reps: 3,
        period_s: 3.0,
        knee_deg: 70.0,
        single_leg: true,
    }
}

fn plan() -> Vec<Activity> {
    use Activity::*;
    let set = three_squats();
    vec![
        Standing { seconds: 8.0 },
        set,
        Standing { seconds: 3.0 },
        Turn {
            deg: 15.0,
            hold_s: 4.0,
            move_s: 1.0,
            hip_share: 0.8,
        },
        Standing { seconds: 2.0 },
        WeightShift {
            deg: 3.0,
            ap_deg: 0.5,
            seconds: 3.0,
        },
        RelaxedKnee {
            knee_deg: 10.0,
            seconds: 3.0,
        },
        Standing { seconds: 3.0 },
        set,
        Standing { seconds: 2.0 },
        Walk {
            cycles: 3,
            cycle_s: 1.1,
        },
        TurnOnSpot {
            deg: 180.0,
            steps: 4,
        },
        Walk {
            cycles: 3,
            cycle_s: 1.1,
        },
        Standing { seconds: 1.0 },
        Step {
            forward_m: 0.03,
            medial_m: 0.0,
            turn_out_deg: 5.0,
            seconds: 0.8,
        },
        Standing { seconds: 4.0 },
        Sitting { seconds: 5.0 },
        Standing { seconds: 3.0 },
        Slip {
            sensor: SensorId::Thigh,
            heading_deg: 5.0,
            tilt_deg: [12.0, 0.0],
            after_s: 1.0,
            over_s: 1.0,
        },
        set,
        Restrap {
            sensor: SensorId::Tibia,
            heading_deg: 10.0,
            tilt_deg: [0.0, 2.0],
            seconds: 6.0,
        },
        set,
        Standing { seconds: 4.0 },
    ]
}

#[test]
fn the_tables_have_every_phase_set_turn_and_mount_change() {
    let sim = SimSession::generate_plan(&SimConfig::family(7010, Side::Right), &plan());
    let sc = score(7010, &sim, Mode::Known, &RecipeOptions::default());
    let text = render(&sc);
    eprintln!("{text}");
    for kind in [
        PhaseKind::Standing,
        PhaseKind::Squat,
        PhaseKind::Turned,
        PhaseKind::WeightShift,
        PhaseKind::RelaxedKnee,
        PhaseKind::Walking,
        PhaseKind::Turning,
        PhaseKind::Stepping,
        PhaseKind::Sitting,
        PhaseKind::SitToStand,
        PhaseKind::Restrap,
    ] {
        let (_, p) = sc
            .kinds
            .iter()
            .find(|(n, _)| n == kind.name())
            .unwrap_or_else(|| panic!("{} missing", kind.name()));
        assert!(p.frames > 0, "{}", kind.name());
        assert!(text.contains(kind.name()), "{}", kind.name());
    }
    for (name, kinds) in GROUPS.iter().take(5) {
        assert!(sc.group(kinds).frames > 0, "{name}");
        assert!(text.contains(name), "{name}");
    }
    // the planted exercise is in the model and valid, the first two sets (before the
    // walk, the slip and the re-strap) accurate
    let squats = sc.group(&[PhaseKind::Squat]);
    assert!(squats.valid_share().unwrap() > 0.99, "{squats:?}");
    for set in &sc.sets[..2] {
        assert!(set.pool.worst_rms().unwrap() < 4.0, "{set:?}");
    }
    assert_eq!(
        sc.whole.frames,
        sc.kinds.iter().map(|(_, p)| p.frames).sum::<usize>()
    );
    // four sets, each after what the rest held
    let after: Vec<Vec<String>> = sc.sets.iter().map(|s| s.after.clone()).collect();
    assert_eq!(
        sc.sets.iter().map(|s| s.set).collect::<Vec<_>>(),
        [0, 1, 2, 3]
    );
    assert!(after[0].is_empty());
    assert_eq!(after[1], ["turned", "weight_shift", "relaxed_knee"]);
    assert_eq!(after[2], ["walking", "stepping", "sitting", "slip"]);
    assert_eq!(after[3], ["restrap"]);
    let first = sc.first_set(7010).unwrap();
    assert!(sc.sets[1].delta(first).iter().all(Option::is_some));
    // the turn held, and the frames out of the model flagged (today: in chain mode, no free
    // angles)
    assert!(
        sc.turned_hold.frames >= 4 * 200 - 2,
        "{}",
        sc.turned_hold.frames
    );
    assert!(sc.turned_hold.rms()[6].is_some());
    assert!(sc.free.frames > 1000, "{}", sc.free.frames);
    assert!(
        sc.free.flagged as f64 > 0.8 * sc.free.frames as f64,
        "{:?}",
        sc.free
    );
    assert!(sc.free.chain_knee_rms().is_some());
    // the slip and the re-strap, each scored (whether flagged or not: today neither is,
    // the chain takes the thigh's 12° of tilt into the hip's adduction)
    assert_eq!(sc.mount_events.len(), 2);
    let (slip, restrap) = (&sc.mount_events[0], &sc.mount_events[1]);
    assert_eq!(
        (slip.kind.as_str(), slip.sensor.as_str()),
        ("slip", "thigh")
    );
    assert_eq!(
        (restrap.kind.as_str(), restrap.sensor.as_str()),
        ("restrap", "tibia")
    );
    assert!((slip.tilt_deg - 12.0).abs() < 1e-9 && (restrap.heading_deg - 10.0).abs() < 1e-9);
    for e in [slip, restrap] {
        match e.flagged_after_s {
            Some(d) => assert!((0.0..30.0).contains(&d) && e.flagged_share > 0.0),
            None => assert!(text.contains("not flagged") && e.flagged_share == 0.0),
        }
    }
    // the mount check finds both at the standings after them (the slip in a set, at the
    // re-strap's first second of standing; the re-strap once its sensor is still again),
    // and finds nothing else
    let found: Vec<Option<f64>> = sc.mount_events.iter().map(|e| e.found_after_s).collect();
    assert!(
        found
            .iter()
            .all(|f| f.is_some_and(|d| (0.0..30.0).contains(&d))),
        "{found:?}"
    );
    assert_eq!(sc.mount_false, 0);
    assert!(text.contains("found after"));
    // the JSON has it all
    let j = to_json(&sc);
    for g in ["squats", "standing", "turned", "sitting", "whole_session"] {
        assert!(
            j["groups"][g]["rms_deg"]["hip_internal_rotation"].is_number(),
            "{g}"
        );
    }
    assert!(j["groups"]["stepping/walking"]["frames"].as_u64().unwrap() > 1000);
    assert_eq!(j["sets"].as_array().unwrap().len(), 4);
    assert_eq!(j["mount_events"].as_array().unwrap().len(), 2);
    assert!(j["free"]["frames"].as_u64().unwrap() > 1000);
}

/// `--no-slips`: the same session without its slips and re-straps, every other draw kept:
/// the same truth, phases but the re-strap's, and samples.
#[test]
fn without_slips_the_session_is_the_same_but_for_the_mounts() {
    use imupose_offline::analysis::sessions::without_mount_changes;
    let cfg = SimConfig::family(7011, Side::Left);
    let (a, b) = (
        SimSession::generate_plan(&cfg, &plan()),
        SimSession::generate_plan(&cfg, &without_mount_changes(&plan())),
    );
    assert_eq!(a.truth, b.truth);
    assert!(b.annotations.mount_changes.is_empty());
    assert_eq!(a.annotations.mount_changes.len(), 2);
    let t0 = a.annotations.mount_changes[0].t0;
    let mut after = 0;
    for (x, y) in a.recording.iter().zip(&b.recording) {
        assert_eq!((x.time_s, x.sensor), (y.time_s, y.sensor));
        if x.time_s < t0 {
            assert_eq!(x, y);
        } else if x != y {
            after += 1;
        }
    }
    assert!(after > 1000, "{after}");
    // with the mounts left alone the mount check finds no move; with them, it finds both
    let (with, without) = (
        score(7011, &a, Mode::Known, &RecipeOptions::default()),
        score(7011, &b, Mode::Known, &RecipeOptions::default()),
    );
    assert_eq!(without.mount_false, 0);
    assert_eq!(with.mount_false, 0);
    assert!(
        with.mount_events.iter().all(|e| e.found_after_s.is_some()),
        "{:?}",
        with.mount_events
    );
}

/// After a step the chain restarts at the next standing with the hip's rotation the
/// sensors measured through the step, added to the chain's before it, weighed against the
/// rotation between the two sensors' own orientations since their last alignment: those
/// drift (their gyro biases, with no heading aid) through the minutes of squats in
/// between, and the restart, which took that rotation alone, took all of that drift into
/// hip IR (issue 23: 2.9° at a 1.2-s step on seed 7012; here the error moved from 1.99°
/// before the step to 0.50° after it, and moves by 0.03° now).
#[test]
fn a_step_after_minutes_of_squats_keeps_the_hips_rotation() {
    use Activity::*;
    let set = Squat {
        reps: 8,
        period_s: 3.0,
        knee_deg: 70.0,
        single_leg: true,
    };
    let mut plan = vec![Standing { seconds: 8.0 }];
    for _ in 0..6 {
        plan.extend([set, Standing { seconds: 4.0 }]);
    }
    plan.extend([
        Step {
            forward_m: 0.04,
            medial_m: 0.0,
            turn_out_deg: 0.0,
            seconds: 0.9,
        },
        Standing { seconds: 6.0 },
    ]);
    let mut cfg = SimConfig::family(7012, Side::Right);
    // a gyro bias that wanders (0.02 °/s/√s, four times the family's): the own
    // orientations' headings drift apart by degrees over the 2.5 minutes in the model
    cfg.errors.gyro_bias_walk = 0.02_f64.to_radians();
    let sim = SimSession::generate_plan(&cfg, &plan);
    let ann = &sim.annotations;
    let stands: Vec<_> = ann
        .phases
        .iter()
        .filter(|p| p.kind == PhaseKind::Standing)
        .collect();
    let (before, after) = (stands[stands.len() - 2], stands[stands.len() - 1]);
    assert!(
        before.t1 < after.t0,
        "the step lies between the two standings"
    );
    let t_first = sim.truth.first().unwrap().0;
    // (sum of estimate − truth of hip IR, frames) over the last 2 s of each standing
    let mut acc = [(0.0, 0usize); 2];
    let mut recoveries = 0;
    imupose_offline::analysis::activities::run(
        &sim,
        Mode::Known,
        &RecipeOptions::default(),
        |p, f| {
            recoveries = p.stats.model_recoveries;
            let t = f.time_s;
            let Some(slot) = [before, after]
                .iter()
                .position(|ph| t >= ph.t1 - 2.0 && t < ph.t1)
            else {
                return;
            };
            if !(f.settled && f.joint_valid == [true; 3]) {
                return;
            }
            let i = ((t - t_first) * 200.0).round() as usize;
            let truth = sim.truth[i.min(sim.truth.len() - 1)].1[6].to_degrees();
            acc[slot].0 += f.angles_deg[6] - truth;
            acc[slot].1 += 1;
        },
    );
    assert!(
        recoveries >= 1,
        "the step was out of the model and the chain restarted"
    );
    assert!(acc.iter().all(|a| a.1 > 300), "frames scored: {acc:?}");
    let err = acc.map(|(s, n)| s / n as f64);
    assert!(
        (err[1] - err[0]).abs() < 0.5,
        "hip IR error before the step {:.2}°, after it {:.2}°",
        err[0],
        err[1]
    );
}

/// A wireless link drops all three sensors for half a second in the standing before a
/// walk, and again in the walk (issue 23 with drop-outs: the standing's drop-out restarted
/// the sensors' own orientations from gravity with their headings lost, so the walk after
/// it published no free angles at all, 15 % of the frames out of the model over held-out
/// sessions with 2 drop-outs a minute, and the mount check read the lost headings as moved
/// mounts, 71 false finds in 80 minutes). A restart after a gap keeps the heading: the walk
/// carries free angles except while a sensor is silent, and no mount is found moved.
#[test]
fn a_drop_out_before_a_walk_keeps_its_free_angles() {
    use Activity::*;
    let set = Squat {
        reps: 3,
        period_s: 3.0,
        knee_deg: 70.0,
        single_leg: true,
    };
    let plan = [
        Standing { seconds: 8.0 },
        set,
        Standing { seconds: 6.0 },
        set,
        Standing { seconds: 6.0 },
        Walk {
            cycles: 4,
            cycle_s: 1.1,
        },
        TurnOnSpot {
            deg: 180.0,
            steps: 4,
        },
        Walk {
            cycles: 4,
            cycle_s: 1.1,
        },
        Standing { seconds: 6.0 },
    ];
    let mut sim = SimSession::generate_plan(&SimConfig::family(7031, Side::Right), &plan);
    let ann = &sim.annotations;
    let stand = ann
        .phases
        .iter()
        .filter(|p| p.kind == PhaseKind::Standing)
        .nth(2)
        .unwrap()
        .clone();
    let walk = ann
        .phases
        .iter()
        .find(|p| p.kind == PhaseKind::Walking)
        .unwrap()
        .clone();
    // in the standing, between its two mount checks; in the first walk's second cycle
    let gaps = [
        (stand.t0 + 2.5, stand.t0 + 3.0),
        (walk.t0 + 1.5, walk.t0 + 1.9),
    ];
    sim.recording
        .retain(|s| !gaps.iter().any(|&(a, b)| (a..b).contains(&s.time_s)));
    let t_first = sim.truth.first().unwrap().0;
    let (mut out, mut with_free, mut stale_free) = (0usize, 0usize, 0usize);
    let mut err2 = (0.0, 0usize);
    let mut moves = 0;
    imupose_offline::analysis::activities::run(
        &sim,
        Mode::Known,
        &RecipeOptions::default(),
        |p, f| {
            moves = p.mount_moves().count;
            if !f.settled || f.in_model {
                return;
            }
            out += 1;
            let knee = f.free_angles_deg[3];
            if !knee.is_finite() {
                return;
            }
            with_free += 1;
            if !(f.sensor_fresh[0] && f.sensor_fresh[1]) {
                stale_free += 1;
            }
            let i = ((f.time_s - t_first) * 200.0).round() as usize;
            let truth = sim.truth[i.min(sim.truth.len() - 1)].1[3].to_degrees();
            err2.0 += (knee - truth).powi(2);
            err2.1 += 1;
        },
    );
    assert!(out > 1000, "frames out of the model: {out}");
    let share = with_free as f64 / out as f64;
    let rms = (err2.0 / err2.1.max(1) as f64).sqrt();
    eprintln!(
        "free angles on {:.1} % of {out} frames out of the model, free knee flexion RMS {rms:.2}°",
        100.0 * share
    );
    assert!(share > 0.85, "free angles on {:.1} %", 100.0 * share);
    assert_eq!(stale_free, 0, "free angles from a silent sensor");
    assert!(rms < 6.0, "free knee flexion RMS {rms:.2}°");
    assert_eq!(moves, 0, "mount moves found");
}

/// A plan in which `sensor` is re-strapped (turned 10° about the long axis, tilted 3°)
/// after two sets; two sets follow.
fn restrap_plan(sensor: SensorId) -> Vec<Activity> {
    use Activity::*;
    let set = three_squats();
    vec![
        Standing { seconds: 8.0 },
        set,
        Standing { seconds: 4.0 },
        set,
        Standing { seconds: 3.0 },
        Restrap {
            sensor,
            heading_deg: 10.0,
            tilt_deg: [3.0, 0.0],
            seconds: 6.0,
        },
        Standing { seconds: 3.0 },
        set,
        Standing { seconds: 4.0 },
        set,
        Standing { seconds: 4.0 },
    ]
}

/// A mount the check found moved is refitted: the knee over the next squats, seen through
/// the two sensors' own orientations, keeps the shape it had before the move only through
/// the moved sensor's mount turned back, which names the sensor; the chain takes the new
/// mount at the standing after (issue 23; here the last set's worst angle RMS 2.31° for
/// the thigh and 2.89° for the tibia against 4.50° and 5.96° with the old mount, the
/// first set's 1.98° and 3.29°).
#[test]
fn a_restrapped_sensor_is_named_and_refitted() {
    for (seed, sensor, k) in [(7041, SensorId::Thigh, 1usize), (7042, SensorId::Tibia, 0)] {
        let sim =
            SimSession::generate_plan(&SimConfig::family(seed, Side::Right), &restrap_plan(sensor));
        let with = score(seed, &sim, Mode::Known, &RecipeOptions::default());
        let without = score(
            seed,
            &sim,
            Mode::Known,
            &RecipeOptions {
                refit_mounts: false,
                ..RecipeOptions::default()
            },
        );
        let e = &with.mount_events[0];
        assert!(e.found_after_s.is_some(), "{e:?}");
        let name = ["tibia", "thigh"][k];
        assert_eq!(e.refit.as_deref(), Some(name), "{e:?}");
        assert_eq!(without.mount_events[0].refit, None);
        let last = |s: &imupose_offline::analysis::sessions::SessionScores| {
            s.sets.last().unwrap().pool.worst_rms().unwrap()
        };
        let (a, b) = (last(&with), last(&without));
        eprintln!(
            "{name}: last set's worst angle RMS {a:.2}° refitted, {b:.2}° not (first set \
             {:.2}°); per angle refitted {:?}, not {:?}",
            with.sets[0].pool.worst_rms().unwrap(),
            with.sets.last().unwrap().pool.rms(),
            without.sets.last().unwrap().pool.rms()
        );
        assert!(a < 0.7 * b, "{name}: {a:.2} against {b:.2}");
        // the sets before the move are the same either way
        assert_eq!(with.sets[0].pool.rms(), without.sets[0].pool.rms());
    }
}

/// A re-strap before any squat is found, but there is no knee of before to weigh the
/// readings against: the refit is declined and the mounts are left as they were.
#[test]
fn a_move_before_any_squat_is_declined() {
    use Activity::*;
    let plan = vec![
        Standing { seconds: 8.0 },
        Restrap {
            sensor: SensorId::Thigh,
            heading_deg: 10.0,
            tilt_deg: [3.0, 0.0],
            seconds: 6.0,
        },
        Standing { seconds: 3.0 },
        three_squats(),
        Standing { seconds: 4.0 },
    ];
    let sim = SimSession::generate_plan(&SimConfig::family(7043, Side::Right), &plan);
    let sc = score(7043, &sim, Mode::Known, &RecipeOptions::default());
    let e = &sc.mount_events[0];
    assert!(e.found_after_s.is_some(), "{e:?}");
    assert_eq!(e.refit.as_deref(), Some("declined"), "{e:?}");
}
