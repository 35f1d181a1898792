//! A trunk turned over the stance foot and held at a quiet standing is kept: the sensors'
//! own gyros measured it, and the stance-gated heading aids no longer pull the pelvis and
//! the tibia back to the first standing's heading (`PipelineConfig::keep_turns`,
//! docs/estimator.md). Exact signals of the contract's own kinematics, both legs.

use imupose_model::anthropometrics::{BodyMeasures, Sex, nominal_model};
use imupose_model::filters::Tuning;
use imupose_model::kinematics::{JointState, N_JOINTS, SIGNS, Side, sensor_signals};
use imupose_pipeline::runner::run_offline;
use imupose_pipeline::types::{FrameMode, ImuSample, JointFrame, SensorId};
use imupose_pipeline::{Placement, Recipe, RecipeOptions};

/// Key poses in contract angles (deg) and the times (s) the body reaches them; between
/// two keys every angle moves on a half-cosine, held where two keys are equal.
struct Script(Vec<(f64, [f64; N_JOINTS])>);

impl Script {
    /// Joint state (coordinates, rates, accelerations) at `t`.
    fn at(&self, t: f64) -> JointState {
        let k = &self.0;
        let i = k.partition_point(|p| p.0 <= t).clamp(1, k.len() - 1);
        let (t0, a) = k[i - 1];
        let (t1, b) = k[i];
        let u = ((t - t0) / (t1 - t0)).clamp(0.0, 1.0);
        let inside = t > t0 && t < t1;
        let w = std::f64::consts::PI / (t1 - t0);
        let (s, sd, sdd) = (
            0.5 * (1.0 - (std::f64::consts::PI * u).cos()),
            if inside {
                0.5 * w * (std::f64::consts::PI * u).sin()
            } else {
                0.0
            },
            if inside {
                0.5 * w * w * (std::f64::consts::PI * u).cos()
            } else {
                0.0
            },
        );
        let mut js = JointState::default();
        for j in 0..N_JOINTS {
            let d = (b[j] - a[j]).to_radians() * SIGNS[j];
            js.q[j] = a[j].to_radians() * SIGNS[j] + d * s;
            js.qd[j] = d * sd;
            js.qdd[j] = d * sdd;
        }
        js
    }

    fn end(&self) -> f64 {
        self.0.last().unwrap().0
    }
}

fn pose(ankle_ir: f64, ankle_flex: f64, knee: f64, hip_flex: f64, hip_ir: f64) -> [f64; 7] {
    [ankle_ir, 0.0, ankle_flex, knee, hip_flex, 0.0, hip_ir]
}

/// Stand, squat, stand, turn the trunk by `turn` deg (hip IR, and a fifth of it at the
/// tibia over the foot) in 1.2 s (the session simulator's turns take 0.8–1.5 s), hold it
/// still 8.8 s, turn back, stand, squat, stand. Measured (2026-12-24): hip IR while turned
/// 1.18° / 0.65° (15° / −20°) kept, 8.52° / 10.85° with the aids of before; ankle IR 0.31°
/// / 0.39° against 2.66° / 3.54°; the squat after the turn 0.26° / 0.17° of hip IR against
/// 0.00° before it (the turn's ends pass the still thresholds and leak into a gyro-bias
/// window: docs/estimator.md).
fn turn_script(turn: f64) -> Script {
    let stand = pose(0.0, 0.0, 0.0, 0.0, 0.0);
    let deep = pose(0.0, 20.0, 60.0, 45.0, 0.0);
    let turned = pose(0.2 * turn, 0.0, 0.0, 0.0, 0.8 * turn);
    Script(vec![
        (0.0, stand),
        (3.0, stand),
        (4.5, deep),
        (6.0, stand),
        (8.0, stand),
        (9.2, turned),
        (18.0, turned),
        (19.2, stand),
        (23.0, stand),
        (24.5, deep),
        (26.0, stand),
        (28.0, stand),
    ])
}

/// Samples of the three sensors at 100 Hz (staggered), exact signals.
fn samples(script: &Script, side: Side) -> (Vec<ImuSample>, imupose_model::kinematics::LegModel) {
    let model = nominal_model(&BodyMeasures::from_height(1.72, Sex::Female), side);
    let mut out = Vec::new();
    let n = (script.end() * 100.0) as usize;
    for i in 0..n {
        for (k, sensor) in [SensorId::Tibia, SensorId::Thigh, SensorId::Back]
            .into_iter()
            .enumerate()
        {
            let t = i as f64 * 0.01 + 0.003 * k as f64;
            let sig = sensor_signals(&model, &script.at(t))[k];
            out.push(ImuSample {
                sensor,
                time_s: t,
                gyro: sig.gyro.into(),
                accel: sig.accel.into(),
                mag: None,
            });
        }
    }
    (out, model)
}

fn run(
    samples: &[ImuSample],
    model: imupose_model::kinematics::LegModel,
    keep: bool,
) -> Vec<JointFrame> {
    let placement = Placement {
        model,
        explicit: [true; 3],
        calibrated: false,
        knee_axis_given: true,
    };
    let recipe = Recipe::new(
        &placement,
        &RecipeOptions {
            keep_turns: keep,
            ..RecipeOptions::live(Tuning::default())
        },
    );
    let mut frames = Vec::new();
    run_offline(&recipe, samples, |f| frames.push(*f));
    frames
}

/// RMS error (deg) of angle `i` over the frames in `[lo, hi]` s, and its largest error.
fn rms(frames: &[JointFrame], script: &Script, i: usize, lo: f64, hi: f64) -> (f64, f64) {
    let (mut se, mut n, mut worst) = (0.0, 0.0, 0.0f64);
    for f in frames.iter().filter(|f| f.time_s >= lo && f.time_s <= hi) {
        let truth = SIGNS[i] * script.at(f.time_s).q[i].to_degrees();
        let truth = if i == 3 {
            // (the nominal knee is the ideal hinge: contract flexion = −q₄)
            -script.at(f.time_s).q[3].to_degrees()
        } else {
            truth
        };
        let e = f.angles_deg[i] - truth;
        se += e * e;
        n += 1.0;
        worst = worst.max(e.abs());
        assert_eq!(
            f.mode,
            FrameMode::Chain,
            "a turn over a planted foot stays in the chain"
        );
    }
    ((se / n).sqrt(), worst)
}

#[test]
fn a_held_trunk_turn_is_kept_and_the_next_squat_is_as_good() {
    for side in [Side::Right, Side::Left] {
        for turn in [15.0, -20.0] {
            let script = turn_script(turn);
            let (s, model) = samples(&script, side);
            let kept = run(&s, model, true);
            let erased = run(&s, model, false);
            let held = |f: &[JointFrame], i| rms(f, &script, i, 11.0, 18.0);
            let (hip_kept, hip_kept_max) = held(&kept, 6);
            let (hip_erased, _) = held(&erased, 6);
            let (ankle_kept, _) = held(&kept, 0);
            let (ankle_erased, _) = held(&erased, 0);
            let squat =
                |f: &[JointFrame], at: f64| [3, 4, 6].map(|i| rms(f, &script, i, at, at + 3.0).0);
            let (first, second) = (squat(&kept, 3.0), squat(&kept, 23.0));
            println!(
                "{side:?} turn {turn}: hip IR while turned {hip_kept:.2} (max {hip_kept_max:.2}) kept, {hip_erased:.2} erased; ankle IR {ankle_kept:.2} / {ankle_erased:.2}; squat knee/hip flex/hip IR before {first:.2?} after {second:.2?}"
            );
            assert!(hip_kept < 1.5, "hip IR while turned {hip_kept:.2}°");
            assert!(
                hip_erased > 4.0 * hip_kept.max(0.5),
                "the old aid erased it: {hip_erased:.2}°"
            );
            assert!(ankle_kept < 0.5, "ankle IR while turned {ankle_kept:.2}°");
            assert!(
                ankle_erased > ankle_kept,
                "{ankle_erased:.2} vs {ankle_kept:.2}"
            );
            for k in 0..3 {
                // (what of the turn's slow ends the chain took in before the turn was
                // kept, and a bias window at its tail: docs/estimator.md)
                assert!(
                    second[k] < first[k] + 0.3,
                    "the squat after the turn: {second:.2?} vs {first:.2?}"
                );
            }
        }
    }
}

/// A drop-out of all three sensors while the trunk is turned (a wireless link's), or
/// while it turns: the sensors' own orientations restart their tilt after the gap and keep
/// their headings, turned by the rotation the gap missed as the rates at its ends say, so
/// the kept turn goes on. Before (2026-12-25), a restarted orientation measured no turn
/// for 3 s and then took the turned pose as facing: the aids pulled the pelvis back, and
/// hip IR while turned was off by most of the turn.
#[test]
fn a_turn_survives_a_drop_out() {
    let script = turn_script(15.0);
    let (s, model) = samples(&script, Side::Right);
    for (a, b) in [(12.0, 12.5), (8.7, 9.0)] {
        let gapped: Vec<ImuSample> = s
            .iter()
            .filter(|x| !(a..b).contains(&x.time_s))
            .copied()
            .collect();
        let frames = run(&gapped, model, true);
        assert!(
            frames
                .iter()
                .any(|f| f.time_s > a && f.time_s < b && !f.sensor_fresh[2]),
            "the gap is seen"
        );
        let (hip, worst) = rms(&frames, &script, 6, 13.0, 18.0);
        println!("gap {a}-{b} s: hip IR while turned {hip:.2} (max {worst:.2})");
        assert!(hip < 2.0, "gap {a}-{b} s: hip IR while turned {hip:.2}°");
    }
}
