//! Whole clinic sessions (issue 23, item 1): the activities of the rests between squat sets
//! (trunk turns, weight shifts, a relaxed knee, turning on the spot, sensor slips and
//! re-straps) have exact truth and signals, and `Plans::session` draws every kind.

use imupose_model::kinematics::{Side, chain, pelvis_heading};
use imupose_sim::{
    Activity, MountChangeKind, PhaseKind, Plans, SensorErrors, SimConfig, SimSession,
};
use imupose_types::SensorId;
use nalgebra::{Rotation3, Vector3};

fn ideal(seed: u64, side: Side) -> SimConfig {
    SimConfig {
        errors: SensorErrors::IDEAL,
        soft_tissue: [0.0; 3],
        ..SimConfig::family(seed, side)
    }
}

fn truth_at(s: &SimSession, t: f64) -> [f64; 7] {
    let i = (t / 0.005).round() as usize;
    s.truth[i].1.map(f64::to_degrees)
}

/// The pelvis' heading in the world, degrees.
fn world_pelvis_heading(s: &SimSession, t: f64) -> f64 {
    let c = chain(&s.body, &s.joint_state_at(t));
    let mut p = c.pelvis;
    p.rotation = s.root_at(t).r * p.rotation;
    pelvis_heading(&p).to_degrees()
}

fn wrap(d: f64) -> f64 {
    (d + 180.0).rem_euclid(360.0) - 180.0
}

/// Every sample of a session with ideal sensors and no artefact is the chain's own signal
/// (recursive Newton–Euler) through the mount the sensor has at that time; returns the
/// worst gyro (rad/s) and accelerometer (m/s²) gaps over the samples where `use_at` holds.
fn worst_signal_gap(
    s: &SimSession,
    mount_at: impl Fn(usize, f64) -> imupose_model::kinematics::Mount,
    use_at: impl Fn(f64) -> bool,
) -> (f64, f64) {
    let (mut g, mut a) = (0.0f64, 0.0f64);
    for r in s.recording.iter().filter(|r| use_at(r.time_s)) {
        let k = r.sensor.index();
        let c = chain(&s.model, &s.joint_state_at(r.time_s));
        let seg = [c.shank, c.thigh, c.pelvis][k];
        let want = seg.sensor_signals(&mount_at(k, r.time_s));
        g = g.max((Vector3::from(r.gyro) - want.gyro).norm());
        a = a.max((Vector3::from(r.accel) - want.accel).norm());
    }
    (g, a)
}

/// A trunk turn holds the drawn hip and ankle rotations exactly in the truth, turns the
/// pelvis by about their sum, keeps the foot where it is, and its signals are the chain's;
/// a weight shift keeps the pelvis level and a relaxed knee flexes the knee by its degrees.
#[test]
fn standing_activities_have_exact_truth_and_signals() {
    for (seed, side) in [(7000, Side::Right), (7001, Side::Left)] {
        let plan = [
            Activity::Standing { seconds: 3.0 },
            Activity::Turn {
                deg: 18.0,
                hold_s: 3.0,
                move_s: 1.0,
                hip_share: 0.8,
            },
            Activity::Standing { seconds: 2.0 },
            Activity::Turn {
                deg: -12.0,
                hold_s: 2.0,
                move_s: 1.2,
                hip_share: 0.7,
            },
            Activity::WeightShift {
                deg: 3.0,
                ap_deg: 0.8,
                seconds: 4.0,
            },
            Activity::RelaxedKnee {
                knee_deg: 12.0,
                seconds: 4.0,
            },
            Activity::Standing { seconds: 2.0 },
        ];
        let s = SimSession::generate_plan(&ideal(seed, side), &plan);
        let ann = &s.annotations;
        assert_eq!(ann.turns.len(), 2);
        let kinds: Vec<PhaseKind> = ann.phases.iter().map(|p| p.kind).collect();
        assert_eq!(
            kinds,
            [
                PhaseKind::Standing,
                PhaseKind::Turned,
                PhaseKind::Standing,
                PhaseKind::Turned,
                PhaseKind::WeightShift,
                PhaseKind::RelaxedKnee,
                PhaseKind::Standing
            ]
        );
        let before = truth_at(&s, 2.0);
        let h_before = world_pelvis_heading(&s, 2.0);
        for (turn, deg) in ann.turns.iter().zip([18.0f64, -12.0]) {
            assert!((turn.hip_ir_deg + turn.ankle_ir_deg.abs() * deg.signum() - deg).abs() < 1e-9);
            for i in 0..=10 {
                let t = turn.hold_from + (turn.hold_to - turn.hold_from) * i as f64 / 10.0;
                let a = truth_at(&s, t);
                // (the postural sway moves hip and ankle adduction and flexion, not the
                // rotations)
                let d_hip = a[6] - before[6];
                let d_ankle = a[0] - before[0];
                assert!(
                    (d_hip - turn.hip_ir_deg).abs() < 0.05,
                    "{seed}: hip IR {d_hip} against {}",
                    turn.hip_ir_deg
                );
                assert!(
                    (d_ankle - turn.ankle_ir_deg).abs() < 0.05,
                    "{seed}: ankle IR {d_ankle} against {}",
                    turn.ankle_ir_deg
                );
                let dh = wrap(world_pelvis_heading(&s, t) - h_before);
                assert!(
                    (dh - turn.pelvis_deg).abs() < 0.3,
                    "{seed}: pelvis {dh} against {}",
                    turn.pelvis_deg
                );
                assert!(
                    (dh.abs() - deg.abs()).abs() < 0.15 * deg.abs(),
                    "{seed}: pelvis turned {dh} for {deg}"
                );
            }
            // towards the instrumented side for an internal rotation: the same sign on both
            // legs in the contract's angles, opposite in the room
            let room = turn.pelvis_deg * deg.signum();
            match side {
                Side::Right => assert!(room < 0.0, "{room}"),
                Side::Left => assert!(room > 0.0, "{room}"),
            }
        }
        // the foot stays where it was, every phase planted
        for p in &ann.phases {
            assert!(p.foot_planted && p.kind.in_model(), "{p:?}");
        }
        let r0 = s.root_at(0.0);
        for i in 0..200 {
            let r = s.root_at(s.duration() * i as f64 / 200.0);
            assert!((r.p - r0.p).norm() < 1e-12 && (r.r - r0.r).norm() < 1e-12);
        }
        let (g, a) = worst_signal_gap(&s, |k, _| s.model.mounts[k], |_| true);
        assert!(g < 1e-4 && a < 1e-3, "{seed}: gyro {g}, accel {a}");
        // the weight shift: ankle adduction by its degrees, the pelvis level
        let ws = ann
            .phases
            .iter()
            .find(|p| p.kind == PhaseKind::WeightShift)
            .unwrap();
        let mid = 0.5 * (ws.t0 + ws.t1);
        let (a0, a1) = (truth_at(&s, ws.t0), truth_at(&s, mid));
        assert!(
            ((a1[1] - a0[1]) - 3.0).abs() < 0.5,
            "ankle adduction {}",
            a1[1] - a0[1]
        );
        assert!(
            (a1[5] - a0[5]).abs() > 1.5,
            "hip adduction {}",
            a1[5] - a0[5]
        );
        let roll = |t: f64| {
            let c = chain(&s.body, &s.joint_state_at(t));
            (c.pelvis.rotation * Vector3::y()).z.asin().to_degrees()
        };
        assert!(
            (roll(mid) - roll(ws.t0)).abs() < 0.5,
            "pelvis tilts {}",
            roll(mid) - roll(ws.t0)
        );
        // the relaxed knee
        let rk = ann
            .phases
            .iter()
            .find(|p| p.kind == PhaseKind::RelaxedKnee)
            .unwrap();
        let k = truth_at(&s, 0.5 * (rk.t0 + rk.t1))[3] - truth_at(&s, rk.t0)[3];
        assert!((k - 12.0).abs() < 0.5, "knee {k}");
    }
}

/// A slip and a re-strap turn a sensor on its segment and move nothing else: the truth is
/// that of the same plan without them, the samples before the slip are the same, and after
/// each change the signals are the chain's through the turned mount (the slip's added to
/// the first mount, the re-strap's new mount from the first, the slip undone).
#[test]
fn slips_and_restraps_turn_the_mount_not_the_body() {
    let cfg = ideal(7002, Side::Right);
    let squats = Activity::Squat {
        reps: 2,
        period_s: 3.0,
        knee_deg: 70.0,
        single_leg: true,
    };
    let plan = [
        Activity::Standing { seconds: 3.0 },
        Activity::Slip {
            sensor: SensorId::Thigh,
            heading_deg: 6.0,
            tilt_deg: [1.0, -1.5],
            after_s: 1.0,
            over_s: 1.0,
        },
        squats,
        Activity::Restrap {
            sensor: SensorId::Thigh,
            heading_deg: -12.0,
            tilt_deg: [3.0, 2.0],
            seconds: 8.0,
        },
        squats,
        Activity::Standing { seconds: 2.0 },
    ];
    let plain = [
        Activity::Standing { seconds: 3.0 },
        squats,
        Activity::Standing { seconds: 8.0 },
        squats,
        Activity::Standing { seconds: 2.0 },
    ];
    let (s, p) = (
        SimSession::generate_plan(&cfg, &plan),
        SimSession::generate_plan(&cfg, &plain),
    );
    assert_eq!(s.truth, p.truth);
    let ch = &s.annotations.mount_changes;
    assert_eq!(ch.len(), 2);
    assert_eq!(
        (ch[0].sensor, ch[0].kind, ch[1].sensor, ch[1].kind),
        (
            SensorId::Thigh,
            MountChangeKind::Slip,
            SensorId::Thigh,
            MountChangeKind::Restrap
        )
    );
    assert!((ch[0].t0 - 4.0).abs() < 1e-9 && (ch[0].t1 - 5.0).abs() < 1e-9);
    let restrap = s
        .annotations
        .phases
        .iter()
        .find(|p| p.kind == PhaseKind::Restrap)
        .unwrap();
    assert!(ch[1].t0 > restrap.t0 && ch[1].t1 < restrap.t1);
    // before the slip, the very same samples
    for (x, y) in s.recording.iter().zip(&p.recording) {
        if x.time_s < ch[0].t0 - 1e-3 {
            assert_eq!(x, y);
        }
    }
    // after each change, the chain's signals through the turned mount
    let mount_at = |k: usize, t: f64| {
        let mut m = s.model.mounts[k];
        let mut z = 0.0;
        let first = s.model.mounts[k].rotation;
        for c in ch.iter().filter(|c| c.sensor.index() == k && t >= c.t1) {
            let v = Vector3::from(c.rotation);
            let r = Rotation3::from_scaled_axis(v).into_inner();
            match c.kind {
                MountChangeKind::Slip => {
                    m.rotation = r * m.rotation;
                    z += v.z;
                }
                MountChangeKind::Restrap => {
                    m.rotation = r * first;
                    z = v.z;
                }
            }
        }
        if k < 2 {
            m.position = Rotation3::from_axis_angle(&Vector3::z_axis(), z) * m.position;
        }
        m
    };
    let settled = |t: f64| ch.iter().all(|c| t < c.t0 - 1e-3 || t > c.t1 + 1e-3);
    let (g, a) = worst_signal_gap(&s, mount_at, settled);
    assert!(g < 1e-4 && a < 1e-3, "gyro {g}, accel {a}");
    // and the thigh's gyro saw the slip: its integral over the slip is the turn
    let thigh: Vec<_> = s
        .recording
        .iter()
        .filter(|r| r.sensor == SensorId::Thigh)
        .collect();
    let seen = s.segments_seen_at(ch[0].t1 + 0.5)[1];
    let bone = chain(&s.model, &s.joint_state_at(ch[0].t1 + 0.5))
        .thigh
        .rotation;
    let off = Rotation3::from_matrix_unchecked(bone.transpose() * seen).scaled_axis();
    let want = Vector3::from(ch[0].rotation);
    assert!((off - want).norm() < 1e-9, "{off:?} against {want:?}");
    assert!(thigh.len() > 100);
}

/// Walking away and back: two walks and a turn on the spot of 180° in five steps, each a
/// foot-off; the body ends turned round near where it started, in a new standing.
#[test]
fn walking_away_and_back_turns_round() {
    let plan = [
        Activity::Standing { seconds: 3.0 },
        Activity::Walk {
            cycles: 4,
            cycle_s: 1.1,
        },
        Activity::TurnOnSpot {
            deg: 180.0,
            steps: 5,
        },
        Activity::Walk {
            cycles: 4,
            cycle_s: 1.1,
        },
        Activity::Step {
            forward_m: 0.03,
            medial_m: 0.02,
            turn_out_deg: 6.0,
            seconds: 0.8,
        },
        Activity::Standing { seconds: 3.0 },
    ];
    for (seed, side) in [(7004, Side::Right), (7005, Side::Left)] {
        let s = SimSession::generate_plan(&ideal(seed, side), &plan);
        let ph = &s.annotations.phases;
        let turning = ph.iter().find(|p| p.kind == PhaseKind::Turning).unwrap();
        assert_eq!(turning.foot_off.len(), 5);
        assert!(!turning.kind.in_model() && !turning.foot_planted);
        let end = s.duration() - 0.5;
        let dh = wrap(world_pelvis_heading(&s, end) - world_pelvis_heading(&s, 1.0));
        assert!((dh.abs() - 180.0).abs() < 10.0, "{seed}: turned {dh}°");
        let away = (s.root_at(turning.t0).p - s.root_at(0.0).p).norm();
        let back = (s.root_at(end).p - s.root_at(0.0).p).norm();
        assert!(away > 1.5, "{seed}: walked {away} m away");
        assert!(back < 0.5 * away, "{seed}: {back} m from the start");
        // a new standing: the foot turned out by the last step
        let (a0, a1) = (truth_at(&s, 1.0), truth_at(&s, end));
        assert!(
            (a1[0] - a0[0] - 6.0).abs() < 1.0,
            "ankle IR {}",
            a1[0] - a0[0]
        );
    }
}

/// `Plans::session` draws every rest activity within a few sessions of 10 minutes, keeps
/// to its length, and a generated session annotates its sets 0, 1, 2, ... in order.
#[test]
fn a_session_plan_covers_every_kind() {
    let mut seen = std::collections::BTreeSet::new();
    for seed in 0..4 {
        let plan = Plans::session(seed, 10.0);
        let t: f64 = plan.iter().map(Activity::nominal_seconds).sum();
        assert!((540.0..660.0).contains(&t), "{seed}: {t} s");
        for a in &plan {
            seen.insert(
                format!("{a:?}")
                    .split([' ', '{'])
                    .next()
                    .unwrap()
                    .to_string(),
            );
        }
        assert!(matches!(plan[0], Activity::Standing { seconds } if seconds >= 8.0));
        // the steps keep the foot near its first place: the standing posture does not
        // wander off step by step
        let (mut fwd, mut med, mut toe) = (0.0, 0.0, 0.0);
        for a in &plan {
            if let Activity::Step {
                forward_m,
                medial_m,
                turn_out_deg,
                ..
            } = *a
            {
                fwd += forward_m;
                med += medial_m;
                toe += turn_out_deg;
                assert!((-0.0601..=0.0801).contains(&fwd), "{seed}: {fwd} m forward");
                assert!(
                    med.abs() <= 0.0401 && toe.abs() <= 10.001,
                    "{seed}: {med} m, {toe}°"
                );
            }
        }
    }
    for kind in [
        "Standing",
        "Squat",
        "Turn",
        "WeightShift",
        "RelaxedKnee",
        "Step",
        "Walk",
        "TurnOnSpot",
        "Sitting",
        "Slip",
        "Restrap",
    ] {
        assert!(seen.contains(kind), "{kind} never drawn: {seen:?}");
    }
    for minutes in [3.0, 30.0] {
        let t: f64 = Plans::session(7, minutes)
            .iter()
            .map(Activity::nominal_seconds)
            .sum();
        assert!((t - 60.0 * minutes).abs() < 45.0, "{minutes} min: {t} s");
    }
    let s = SimSession::generate_plan(
        &SimConfig::family(7003, Side::Left),
        &Plans::session(7003, 3.0),
    );
    let sets: Vec<usize> = s.annotations.phases.iter().filter_map(|p| p.set).collect();
    assert!(sets.len() >= 2);
    assert_eq!(sets, (0..sets.len()).collect::<Vec<_>>());
    for p in &s.annotations.phases {
        assert_eq!(p.set.is_some(), p.kind == PhaseKind::Squat);
        assert_eq!(p.foot_planted, p.kind.in_model(), "{p:?}");
    }
    assert!((150.0..230.0).contains(&s.duration()), "{}", s.duration());
}

/// Every sample a session streams is finite: walking away and back (a settle after each
/// touch-down whose foot was already flat took the rotation vector of a rotation that
/// rounds to a trace above 3, NaN through nalgebra's `Rotation3::scaled_axis`: 50 samples
/// of this plan, 102 and 31 of these two 3-minute sessions', 0–102 in each of seeds
/// 7000–7007) and whole sessions, both legs.
#[test]
fn every_sample_of_a_session_is_finite() {
    use Activity::*;
    let set = Squat {
        reps: 5,
        period_s: 3.5,
        knee_deg: 70.0,
        single_leg: true,
    };
    let walk = vec![
        Standing { seconds: 10.0 },
        set,
        Standing { seconds: 5.0 },
        Walk {
            cycles: 4,
            cycle_s: 1.1,
        },
        TurnOnSpot {
            deg: 180.0,
            steps: 5,
        },
        Walk {
            cycles: 4,
            cycle_s: 1.1,
        },
        Standing { seconds: 5.0 },
        set,
        Standing { seconds: 5.0 },
    ];
    let mut runs = vec![(7010, Side::Right, walk)];
    for seed in [7000u64, 7001] {
        let side = if seed % 2 == 0 {
            Side::Right
        } else {
            Side::Left
        };
        runs.push((seed, side, Plans::session(seed, 3.0)));
    }
    for (seed, side, plan) in runs {
        let s = SimSession::generate_plan(&SimConfig::family(seed, side), &plan);
        let bad: Vec<f64> = s
            .recording
            .iter()
            .filter(|r| !r.gyro.iter().chain(r.accel.iter()).all(|x| x.is_finite()))
            .map(|r| r.time_s)
            .collect();
        assert!(
            bad.is_empty(),
            "seed {seed}: {} samples not finite, the first at {:.3} s",
            bad.len(),
            bad[0]
        );
        assert!(!s.recording.is_empty());
    }
}

/// Drop-outs remove the samples of their windows, shared by the three sensors, and change
/// no other sample (their draws are their own).
#[test]
fn dropouts_remove_their_windows_and_nothing_else() {
    use Activity::*;
    let plan = [
        Standing { seconds: 10.0 },
        Squat {
            reps: 3,
            period_s: 3.0,
            knee_deg: 60.0,
            single_leg: true,
        },
        Standing { seconds: 10.0 },
    ];
    let base = SimConfig::family(7100, Side::Right);
    let drops = imupose_sim::Dropouts {
        per_min: 12.0,
        min_s: 0.1,
        max_s: 0.8,
        shared: true,
    };
    let with = SimSession::generate_plan(
        &SimConfig {
            dropouts: drops,
            ..base
        },
        &plan,
    );
    let without = SimSession::generate_plan(&base, &plan);
    let duration = without.recording.last().unwrap().time_s;
    let windows = drops.windows(base.seed, 0, duration + 1.0);
    assert!(windows.len() >= 2, "{windows:?}");
    for k in 1..3 {
        assert_eq!(drops.windows(base.seed, k, duration + 1.0), windows);
    }
    let lost = |t: f64| windows.iter().any(|&(a, b)| (a..b).contains(&t));
    let kept: Vec<_> = without
        .recording
        .iter()
        .filter(|s| !lost(s.time_s))
        .collect();
    assert!(kept.len() < without.recording.len());
    assert_eq!(kept.len(), with.recording.len());
    for (a, b) in kept.iter().zip(&with.recording) {
        assert_eq!(**a, *b);
    }
    assert_eq!(with.truth, without.truth);
}
