//! Plan sessions (`SimSession::generate_plan`): exact physics, flight, annotations,
//! determinism.

use imupose_model::kinematics::{GRAVITY, Side, chain};
use imupose_sim::{
    Activity, Misplacement, PhaseKind, Plans, Realism, SensorErrors, SimConfig, SimSession,
};
use nalgebra::Vector3;

fn ideal(seed: u64, side: Side) -> SimConfig {
    SimConfig {
        errors: SensorErrors::IDEAL,
        soft_tissue: [0.0; 3],
        ..SimConfig::family(seed, side)
    }
}

/// With ideal sensors and no artefact, every sample of an in-model activity is the
/// chain's own sensor signal (recursive Newton–Euler on the joint state): the finite
/// differences of the world pose agree with the analytic signals.
#[test]
fn in_model_activities_give_the_chains_signals() {
    for (seed, side) in [(5000, Side::Right), (5001, Side::Left)] {
        let s = SimSession::generate_plan(&ideal(seed, side), &Plans::exercises());
        assert_eq!(s.body, s.model);
        let (mut worst_g, mut worst_a) = (0.0f64, 0.0f64);
        for r in &s.recording {
            let k = r.sensor.index();
            let c = chain(&s.model, &s.joint_state_at(r.time_s));
            let seg = [c.shank, c.thigh, c.pelvis][k];
            let want = seg.sensor_signals(&s.model.mounts[k]);
            worst_g = worst_g.max((Vector3::from(r.gyro) - want.gyro).norm());
            worst_a = worst_a.max((Vector3::from(r.accel) - want.accel).norm());
        }
        assert!(worst_g < 1e-4, "gyro off by {worst_g} rad/s");
        assert!(worst_a < 1e-3, "accel off by {worst_a} m/s²");
        // and the exercises move: knee to 60–100°, hip flexion beyond 100° at seat-off
        let max = |j: usize| {
            s.truth
                .iter()
                .map(|(_, a)| a[j])
                .fold(f64::MIN, f64::max)
                .to_degrees()
        };
        assert!((80.0..105.0).contains(&max(3)), "knee {}", max(3));
        assert!((100.0..130.0).contains(&max(4)), "hip {}", max(4));
    }
}

/// In flight every sensor is in free fall: the pelvis follows a ballistic path, so the back
/// sensor reads (almost) no specific force from take-off to touch-down, and while the legs
/// hold their pose in the air neither do the leg sensors. Standing, they read gravity.
#[test]
fn flight_is_free_fall_and_standing_reads_gravity() {
    let s = SimSession::generate_plan(&ideal(5002, Side::Right), &Plans::out_of_model());
    let mut flights = 0;
    for p in &s.annotations.phases {
        if !matches!(
            p.kind,
            PhaseKind::Jump | PhaseKind::DropLanding | PhaseKind::Hop
        ) {
            continue;
        }
        for (&(off, _), &td) in p.foot_off.iter().zip(&p.impacts) {
            flights += 1;
            assert!(td - off > 0.17, "a flight of {} s", td - off);
            let n = 50;
            for i in 1..n {
                let t = off + 2e-3 + (td - off - 4e-3) * i as f64 / n as f64;
                // the hip centre falls freely: its world acceleration is gravity's
                let hip = |t: f64| {
                    let c = chain(&s.body, &s.joint_state_at(t));
                    let r = s.root_at(t);
                    r.p + r.r * c.pelvis.position
                };
                let h = 1e-3;
                let acc = (hip(t + h) - 2.0 * hip(t) + hip(t - h)) / (h * h);
                let err = (acc + Vector3::new(0.0, 0.0, GRAVITY)).norm();
                assert!(
                    err < 0.05,
                    "hip centre off free fall by {err} m/s² at {t} s"
                );
                // the legs hold still from 0.15 s after take-off (a 30-ms glide, 0.12 s to
                // the landing pose) to touch-down
                if t > off + 0.155 && t < td - 0.005 {
                    for k in 0..2 {
                        let (_, a) = s.exact_signals(k, t);
                        assert!(a.norm() < 0.5, "sensor {k}: {} m/s² at {t} s", a.norm());
                    }
                }
            }
            // the landing stops the fall: a large specific force within 0.1 s
            let peak = (0..100)
                .map(|i| s.exact_signals(0, td + i as f64 * 1e-3).1.norm())
                .fold(0.0, f64::max);
            assert!(peak > 2.0 * GRAVITY, "tibia peak {peak} at landing");
        }
    }
    assert_eq!(flights, 5, "a jump, a drop and three hops");
    // quiet standing: every sensor reads gravity
    let p = &s.annotations.phases[0];
    assert_eq!(p.kind, PhaseKind::Standing);
    for r in s
        .recording
        .iter()
        .filter(|r| r.time_s > 1.0 && r.time_s < p.t1)
    {
        let n = Vector3::from(r.accel).norm();
        assert!((n - GRAVITY).abs() < 0.05, "{n}");
    }
}

/// The annotations: consecutive phases covering the session, foot-off intervals only in
/// out-of-model phases (and at least one in each), the foot at rest outside them and moving
/// inside them.
#[test]
fn annotations_mark_every_foot_off() {
    let s = SimSession::generate_plan(&ideal(5003, Side::Left), &Plans::everything());
    let ph = &s.annotations.phases;
    assert_eq!(ph[0].t0, 0.0);
    assert!((ph.last().unwrap().t1 - s.duration()).abs() < 1e-9);
    for w in ph.windows(2) {
        assert!((w[0].t1 - w[1].t0).abs() < 1e-9, "{w:?}");
    }
    for p in ph {
        assert_eq!(p.foot_planted, p.kind.in_model(), "{p:?}");
        assert_eq!(p.foot_planted, p.foot_off.is_empty(), "{p:?}");
        for &(a, b) in &p.foot_off {
            assert!(p.t0 <= a && a < b && b <= p.t1, "{p:?}");
            // the foot moves inside: it is not where it was
            let (r0, r1) = (s.root_at(a), s.root_at(0.5 * (a + b)));
            assert!((r1.p - r0.p).norm() > 0.01, "{:?} at {a}", p.kind);
            assert!(!s.annotations.foot_planted_at(0.5 * (a + b)));
        }
    }
    // outside the intervals the foot is at rest
    let offs = s.annotations.foot_off();
    assert!(offs.len() >= 12, "{} foot-offs", offs.len());
    let mut t = 0.0;
    while t < s.duration() {
        let near = offs.iter().any(|&(a, b)| t > a - 0.02 && t < b + 0.02);
        if !near {
            let (p, q) = (s.root_at(t), s.root_at(t + 0.01));
            assert!(
                (p.p - q.p).norm() < 1e-12 && (p.r - q.r).norm() < 1e-12,
                "{t}"
            );
            assert!(s.annotations.foot_planted_at(t));
        }
        t += 0.013;
    }
    // walking covers a few metres
    let walk = ph.iter().find(|p| p.kind == PhaseKind::Walking).unwrap();
    let d = (s.root_at(walk.t1).p - s.root_at(walk.t0).p).norm();
    assert!((2.0..6.0).contains(&d), "walked {d} m");
    // the sit-to-stand turns the sacral sensor by tens of degrees
    let sts = ph.iter().find(|p| p.kind == PhaseKind::SitToStand).unwrap();
    let tilt = |t: f64| {
        let c = chain(&s.model, &s.joint_state_at(t));
        (c.pelvis.rotation * Vector3::z()).z.acos().to_degrees()
    };
    let peak = (0..200)
        .map(|i| tilt(sts.t0 + (sts.t1 - sts.t0) * i as f64 / 200.0))
        .fold(0.0, f64::max);
    assert!((30.0..70.0).contains(&peak), "pelvis tilts {peak}°");
}

#[test]
fn plans_are_deterministic_and_the_body_is_the_squat_sessions() {
    let cfg = SimConfig::realistic(5004, Side::Right);
    let plan = [
        Activity::Standing { seconds: 2.0 },
        Activity::Hop { hops: 1 },
        Activity::Standing { seconds: 1.0 },
    ];
    let (a, b) = (
        SimSession::generate_plan(&cfg, &plan),
        SimSession::generate_plan(&cfg, &plan),
    );
    assert_eq!(a.recording, b.recording);
    assert_eq!(a.truth, b.truth);
    assert_eq!(a.annotations, b.annotations);
    let squats = SimSession::generate(&cfg);
    assert_eq!(a.model, squats.model);
    assert_eq!(a.body, squats.body);
    assert_ne!(a.body, a.model, "the realistic body has a hip-centre error");
    // the truth covers every frame on the 200 Hz grid
    assert_eq!(a.truth.len(), (a.duration() / 0.005).floor() as usize + 1);
}

/// The realism moves the sensors against the bones, and only them: switched off, the
/// truth and sample times stay, and the signals change.
#[test]
fn realism_moves_only_the_signals() {
    let on = SimConfig {
        errors: SensorErrors::IDEAL,
        misplacement: Misplacement::NONE,
        ..SimConfig::realistic(5005, Side::Left)
    };
    let off = SimConfig {
        realism: Realism::NONE,
        ..on
    };
    let plan = Plans::exercises();
    let (a, b) = (
        SimSession::generate_plan(&on, &plan),
        SimSession::generate_plan(&off, &plan),
    );
    assert_eq!(a.truth, b.truth);
    assert_eq!(a.annotations, b.annotations);
    let mut diff = 0.0f64;
    for (x, y) in a.recording.iter().zip(&b.recording) {
        assert_eq!((x.time_s, x.sensor), (y.time_s, y.sensor));
        diff = diff.max((Vector3::from(x.accel) - Vector3::from(y.accel)).norm());
    }
    assert!(diff > 0.3, "{diff}");
}
