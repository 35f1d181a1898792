//! `imupose evaluate --activities`: the out-of-model detector and the consistency check on
//! simulated plan sessions (`imupose_sim::Plans::everything`: squats slow to fast,
//! double-leg squats, sit-to-stands, sitting, lunges, step-downs, then walking, stepping,
//! a jump, a drop landing, hops and a stumble), per activity: the share of frames in the
//! model and the share valid, the RMS error of the valid ones, and for each foot-off the
//! delay until the first frame out of the model (docs/estimator.md, "Real bodies").

use imupose_model::anthropometrics::nominal_model;
use imupose_pipeline::types::{JOINT_ANGLES, JointFrame};
use imupose_pipeline::{Placement, Recipe, RecipeOptions};
use imupose_sim::{Plans, SimConfig, SimSession};

/// One activity kind's figures, pooled over sessions.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct KindScore {
    /// The kind's name (`squat`, `sit_to_stand`, `walking`, ...).
    pub name: String,
    /// The fixed-foot chain holds in it.
    pub in_model_kind: bool,
    /// Frames (200 Hz) in phases of this kind.
    pub frames: usize,
    /// Of them, in the model.
    pub in_model: usize,
    /// Of them, with every joint valid.
    pub valid: usize,
    /// Sum of squared errors and count over valid frames, per angle (deg²).
    pub se: [f64; 7],
    /// See `se`.
    pub n: [usize; 7],
    /// Per foot-off: delay to the first frame out of the model, s (`None`: never flagged
    /// before the foot was back and 0.3 s more).
    pub delays: Vec<Option<f64>>,
    /// Knee flexion over the valid frames: the chain's and the one two per-segment
    /// orientations give (the sensors' own 6-axis orientations through the mounts in use,
    /// inverted to joint coordinates), sums of squared errors (deg²).
    pub knee_se: [f64; 2],
    /// The number of frames in `knee_se`.
    pub knee_n: usize,
}

impl KindScore {
    /// Knee flexion RMS over the valid frames, deg: (the chain's, the per-segment
    /// orientations').
    pub fn knee_rms(&self) -> Option<(f64, f64)> {
        (self.knee_n > 0).then(|| {
            let n = self.knee_n as f64;
            ((self.knee_se[0] / n).sqrt(), (self.knee_se[1] / n).sqrt())
        })
    }

    /// RMS error over the valid frames, per angle, deg.
    pub fn rms(&self) -> [Option<f64>; 7] {
        std::array::from_fn(|i| (self.n[i] > 0).then(|| (self.se[i] / self.n[i] as f64).sqrt()))
    }
}

/// How a session's sensors are placed for the estimator.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// The true mounts given.
    Known,
    /// The nominal table.
    Nominal,
}

/// Runs `Plans::everything()` on `seeds` (odd seeds left leg), realistic bodies or the
/// family, one placement mode, and pools the figures per activity kind.
pub fn evaluate(
    seeds: std::ops::Range<u64>,
    realistic: bool,
    mode: Mode,
    options: &RecipeOptions,
) -> Vec<KindScore> {
    let mut kinds: Vec<KindScore> = Vec::new();
    for seed in seeds {
        let sim = SimSession::generate_plan(&config_of(seed, realistic), &Plans::everything());
        let mut frames: Vec<JointFrame> = Vec::new();
        let mut seg_knee: Vec<f64> = Vec::new();
        let mut guess = imupose_model::kinematics::JointState::default();
        run(&sim, mode, options, |p, f| {
            frames.push(*f);
            seg_knee.push(per_segment_knee(p, &mut guess));
        });
        score_session(&sim, &frames, &seg_knee, &mut kinds);
    }
    kinds
}

/// The subject of `seed`: the realistic family's or the family's (odd seeds left leg).
pub fn config_of(seed: u64, realistic: bool) -> SimConfig {
    let side = if seed.is_multiple_of(2) {
        imupose_model::kinematics::Side::Right
    } else {
        imupose_model::kinematics::Side::Left
    };
    if realistic {
        SimConfig::realistic(seed, side)
    } else {
        SimConfig::family(seed, side)
    }
}

/// The placement the estimator is given for `sim`: its true mounts (`Known`) or the
/// nominal table for its measures.
pub fn placement_of(sim: &SimSession, mode: Mode) -> Placement {
    match mode {
        Mode::Known => Placement {
            model: sim.model,
            explicit: [true; 3],
            calibrated: false,
            knee_axis_given: false,
        },
        Mode::Nominal => Placement::nominal(nominal_model(&sim.measures, sim.config.side)),
    }
}

/// Runs the default pipeline recipe (`options`) over `sim`'s recording with the placement
/// of `mode`, handing every frame to `each` with the pipeline as it is right after it.
pub fn run(
    sim: &SimSession,
    mode: Mode,
    options: &RecipeOptions,
    mut each: impl FnMut(&imupose_pipeline::Pipeline, &JointFrame),
) {
    let recipe = Recipe::new(&placement_of(sim, mode), options);
    let mut p = imupose_pipeline::Pipeline::new(recipe.pipeline_config());
    let mut take = |p: &mut imupose_pipeline::Pipeline| {
        while let Some(f) = p.pop() {
            each(p, &f);
        }
    };
    for s in &sim.recording {
        p.push(*s);
        take(&mut p);
    }
    p.finish();
    take(&mut p);
}

/// Knee flexion (deg) that the sensors' own orientations say, through the mounts in use:
/// the segments' orientations inverted to joint coordinates
/// (`kinematics::joint_state_of_segments`, from the previous solution); NaN when it does
/// not converge.
fn per_segment_knee(
    p: &imupose_pipeline::Pipeline,
    guess: &mut imupose_model::kinematics::JointState,
) -> f64 {
    use imupose_model::kinematics::{contract_angles, joint_state_of_segments};
    let model = p.model();
    let r = p.sensor_orientations();
    let segs: [nalgebra::Matrix3<f64>; 3] =
        std::array::from_fn(|k| r[k] * model.mounts[k].rotation.transpose());
    match joint_state_of_segments(model, &segs, guess) {
        Some(js) => {
            *guess = js;
            contract_angles(model, &js).0[3].to_degrees()
        }
        None => {
            *guess = imupose_model::kinematics::JointState::default();
            f64::NAN
        }
    }
}

fn score_session(
    sim: &SimSession,
    frames: &[JointFrame],
    seg_knee: &[f64],
    kinds: &mut Vec<KindScore>,
) {
    let t0 = sim.truth.first().map_or(0.0, |r| r.0);
    for p in &sim.annotations.phases {
        let name = p.kind.name();
        let idx = match kinds.iter().position(|k| k.name == name) {
            Some(i) => i,
            None => {
                kinds.push(KindScore {
                    name: name.to_string(),
                    in_model_kind: p.kind.in_model(),
                    ..KindScore::default()
                });
                kinds.len() - 1
            }
        };
        let k = &mut kinds[idx];
        for (f, &sk) in frames
            .iter()
            .zip(seg_knee)
            .filter(|(f, _)| f.time_s >= p.t0 && f.time_s < p.t1)
        {
            // (not before the first quiet standing: the detector waits for it)
            if !f.settled {
                continue;
            }
            k.frames += 1;
            k.in_model += usize::from(f.in_model);
            k.valid += usize::from(f.joint_valid == [true; 3]);
            let i = ((f.time_s - t0) * 200.0).round() as usize;
            let Some((_, truth)) = sim.truth.get(i.min(sim.truth.len().saturating_sub(1))) else {
                continue;
            };
            if f.joint_valid[1] && sk.is_finite() {
                let t = truth[3].to_degrees();
                k.knee_se[0] += (f.angles_deg[3] - t).powi(2);
                k.knee_se[1] += (sk - t).powi(2);
                k.knee_n += 1;
            }
            for (j, range) in JOINT_ANGLES.iter().enumerate() {
                if !f.joint_valid[j] {
                    continue;
                }
                for a in range.clone() {
                    k.se[a] += (f.angles_deg[a] - truth[a].to_degrees()).powi(2);
                    k.n[a] += 1;
                }
            }
        }
        for &(off, on) in &p.foot_off {
            // The first frame out of the model from 0.3 s before the foot-off (a frame
            // flagged earlier in the same phase counts as 0) to 0.3 s after the foot-on.
            let flagged = frames
                .iter()
                .filter(|f| f.time_s >= p.t0.max(off - 0.3) && f.time_s <= on + 0.3)
                .find(|f| !f.in_model)
                .map(|f| (f.time_s - off).max(0.0));
            k.delays.push(flagged);
        }
    }
}

/// The table: per kind, the share in the model and valid (%), the largest RMS of the
/// valid frames over the seven angles, the knee's RMS against the per-segment
/// orientations', and the detection delays (median, worst, missed).
pub fn render(kinds: &[KindScore]) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:<14} {:>6} {:>9} {:>9} {:>11} {:>15} {:>22}",
        "activity",
        "model?",
        "in model",
        "valid",
        "worst RMS",
        "knee chain/seg",
        "foot-off -> flagged"
    );
    for k in kinds {
        let pct = |x: usize| {
            if k.frames > 0 {
                format!("{:.1}%", 100.0 * x as f64 / k.frames as f64)
            } else {
                "-".into()
            }
        };
        let worst = k
            .rms()
            .iter()
            .flatten()
            .fold(None, |a: Option<f64>, &b| Some(a.map_or(b, |a| a.max(b))));
        let mut d: Vec<f64> = k.delays.iter().flatten().copied().collect();
        d.sort_by(f64::total_cmp);
        let missed = k.delays.iter().filter(|x| x.is_none()).count();
        let delays = if k.delays.is_empty() {
            "-".to_string()
        } else if d.is_empty() {
            format!("missed {missed}/{}", k.delays.len())
        } else {
            format!(
                "{:.3} / {:.3} s, missed {missed}/{}",
                d[d.len() / 2],
                d[d.len() - 1],
                k.delays.len()
            )
        };
        let _ = writeln!(
            s,
            "{:<14} {:>6} {:>9} {:>9} {:>11} {:>15} {:>22}",
            k.name,
            if k.in_model_kind { "in" } else { "out" },
            pct(k.in_model),
            pct(k.valid),
            worst.map_or_else(|| "-".into(), |w| format!("{w:.2}")),
            k.knee_rms()
                .map_or_else(|| "-".into(), |(a, b)| format!("{a:.2} / {b:.2}")),
            delays
        );
    }
    let _ = writeln!(
        s,
        "(shares of the frames after the first quiet standing; RMS of the valid frames, deg; knee flexion RMS of the chain / of two per-segment orientations, deg; delays median / worst)"
    );
    s
}
