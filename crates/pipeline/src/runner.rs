//! The one runner of a [`Recipe`]: samples in, 200 Hz frames out, with the recipe's knee
//! stage (the offline pre-pass before the run, or the online identification inside it).
//!
//! Every caller (`replay`, the daemon's estimator thread, `evaluate`, `sensitivity`,
//! `tune`, the knee pre-pass itself) goes through [`drive`] / [`drive_end`]: push each
//! sample, pop every frame it completes, and at the end flush what waits for lagging
//! sensors. Nothing here allocates per frame.

use std::ops::ControlFlow;

use imupose_model::kinematics::LegModel;
use nalgebra::Vector3;

use crate::estimator::Pipeline;
use crate::recipe::{KneeStage, Recipe};
use crate::resample::{GridFrame, Resampler};
use crate::types::{ImuSample, JointFrame};

/// An estimator: raw samples in, 200 Hz frames out (the [`Pipeline`], a [`Runner`], or a
/// test's wrapper around one).
pub trait Estimator {
    /// One raw sample (any sensor, irregular times, non-decreasing per sensor); false
    /// when the estimator refused it (time going backwards, non-finite values).
    fn push(&mut self, s: ImuSample) -> bool;
    /// The next finished 200 Hz frame, in order, if one is ready.
    fn pop(&mut self) -> Option<JointFrame>;
    /// End of input: emit what waits for lagging sensors.
    fn finish(&mut self) {}
    /// The accelerometer biases the filters estimate (m/s², per sensor tibia, thigh, back,
    /// sensor axes) and the bound they are held within (m/s²), if this estimator has them.
    fn accel_bias(&self) -> Option<([[f64; 3]; 3], f64)> {
        None
    }
    /// The largest mean squared innovation seen while the model held
    /// ([`Pipeline::model_nis_peak`], dimensionless; an episode out of the model starts
    /// above [`crate::estimator::MODEL_NIS_MAX`]), if this estimator watches for one.
    fn innovation_peak(&self) -> Option<f64> {
        None
    }
    /// What the mount check found so far ([`Pipeline::mount_moves`]: a sensor on the
    /// tibia or thigh that moved on its segment), if this estimator checks.
    fn mount_moves(&self) -> Option<crate::estimator::MountMoves> {
        None
    }
    /// Compass readings used and refused so far per sensor (tibia, thigh, back), if this
    /// estimator uses the compass ([`crate::estimator::PipelineConfig::compass`]).
    fn compass_counts(&self) -> Option<([u64; 3], [u64; 3])> {
        None
    }
}

/// [`Estimator::accel_bias`] of a pipeline.
fn pipeline_accel_bias(p: &Pipeline) -> Option<([[f64; 3]; 3], f64)> {
    p.tuning()
        .accel_bias_bound()
        .map(|bound| (p.accel_bias(), bound))
}

impl Estimator for Pipeline {
    fn push(&mut self, s: ImuSample) -> bool {
        Pipeline::push(self, s)
    }
    fn pop(&mut self) -> Option<JointFrame> {
        Pipeline::pop(self)
    }
    fn finish(&mut self) {
        Pipeline::finish(self)
    }
    fn accel_bias(&self) -> Option<([[f64; 3]; 3], f64)> {
        pipeline_accel_bias(self)
    }
    fn innovation_peak(&self) -> Option<f64> {
        Some(self.model_nis_peak())
    }
    fn mount_moves(&self) -> Option<crate::estimator::MountMoves> {
        Some(Pipeline::mount_moves(self))
    }
    fn compass_counts(&self) -> Option<([u64; 3], [u64; 3])> {
        Pipeline::compass_counts(self)
    }
}

impl<E: Estimator + ?Sized> Estimator for Box<E> {
    fn push(&mut self, s: ImuSample) -> bool {
        (**self).push(s)
    }
    fn pop(&mut self) -> Option<JointFrame> {
        (**self).pop()
    }
    fn finish(&mut self) {
        (**self).finish()
    }
    fn accel_bias(&self) -> Option<([[f64; 3]; 3], f64)> {
        (**self).accel_bias()
    }
    fn innovation_peak(&self) -> Option<f64> {
        (**self).innovation_peak()
    }
    fn mount_moves(&self) -> Option<crate::estimator::MountMoves> {
        (**self).mount_moves()
    }
    fn compass_counts(&self) -> Option<([u64; 3], [u64; 3])> {
        (**self).compass_counts()
    }
}

/// The push/pop loop: pushes each sample into `est` (`refused` is told of each one it
/// refuses) and hands every frame it completes to `out`, in order, as soon as it is done.
/// `out` may stop the loop (`ControlFlow::Break`), which is returned.
#[inline]
pub fn drive<E: Estimator + ?Sized>(
    est: &mut E,
    samples: &[ImuSample],
    mut refused: impl FnMut(&ImuSample),
    mut out: impl FnMut(&JointFrame) -> ControlFlow<()>,
) -> ControlFlow<()> {
    for s in samples {
        if !est.push(*s) {
            refused(s);
        }
        while let Some(f) = est.pop() {
            out(&f)?;
        }
    }
    ControlFlow::Continue(())
}

/// End of input: [`Estimator::finish`], then every remaining frame to `out`.
#[inline]
pub fn drive_end<E: Estimator + ?Sized>(
    est: &mut E,
    mut out: impl FnMut(&JointFrame) -> ControlFlow<()>,
) -> ControlFlow<()> {
    est.finish();
    while let Some(f) = est.pop() {
        out(&f)?;
    }
    ControlFlow::Continue(())
}

/// What the offline knee pre-pass found.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct KneeAxisReport {
    /// Heading corrections applied to the tibia and thigh mounts, degrees (0 if not applied).
    pub heading_deg: [f64; 2],
    /// Knee axis set in the model (shank frame), if any.
    pub knee_axis: Option<[f64; 3]>,
    /// RMS residual of the hinge fit, rad/s.
    pub rms_residual: f64,
    /// Gyro pairs used.
    pub samples: usize,
}

/// The outcome of a recipe's knee stage before the run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum KneePrePass {
    /// The recipe has no pre-pass (knee stage off or online).
    NotRun,
    /// The axis was identified and the model corrected.
    Identified(KneeAxisReport),
    /// No quiet standing, too little knee motion or an implausible fit: model kept.
    NotIdentifiable,
}

/// Offline knee pre-pass: identifies the knee's functional flexion axis in the tibia and
/// thigh sensor frames from the squats themselves ([`imupose_model::hinge`],
/// bias-corrected gyros), after the pipeline's own tilt alignment at the first quiet
/// standing. Then:
/// - with `recipe.knee_headings`, turns each tibia/thigh mount whose tilt is aligned (its
///   orientation was not given explicitly) about the segment's vertical so that the axis
///   is medio-lateral: the heading that gravity cannot give (the tibia's roll, \[K\]'s most
///   sensitive parameter);
/// - with `recipe.knee_hinge`, makes the model's knee a hinge about the identified
///   (possibly oblique) axis, so that the thigh's real motion, valgus tilt of the axis
///   included, is not forced into the hip.
///
/// Returns the corrected model, or `None` (nothing changed) when there is too little knee
/// motion, no quiet standing, or the fit is implausible (axis more than 35° from
/// medio-lateral).
pub fn knee_prepass(recipe: &Recipe, samples: &[ImuSample]) -> Option<(LegModel, KneeAxisReport)> {
    let config = recipe.pipeline_config();
    // The model as the pipeline has it after its tilt alignment, and the gyro biases.
    let mut p = Pipeline::new(config);
    let mut settled = false;
    let _ = drive(
        &mut p,
        samples,
        |_| {},
        |f| {
            settled |= f.settled;
            // Stop at the first settled frame: the state after the sample that made it.
            if settled {
                ControlFlow::Break(())
            } else {
                ControlFlow::Continue(())
            }
        },
    );
    if !settled {
        return None;
    }
    let aligned = *p.model();
    let bias = p.gyro_bias();
    let mut rs = Resampler::new();
    let (mut g1, mut g2) = (Vec::new(), Vec::new());
    let mut take = |f: GridFrame| {
        if f.fresh[0] && f.fresh[1] && f.index % 2 == 0 {
            let a = Vector3::from(f.gyro[0]) - Vector3::from(bias[0]);
            let b = Vector3::from(f.gyro[1]) - Vector3::from(bias[1]);
            if a.norm() + b.norm() > 0.4 {
                g1.push(a);
                g2.push(b);
            }
        }
    };
    for s in samples {
        rs.push(*s);
        while let Some(f) = rs.pop(false) {
            take(f);
        }
    }
    while let Some(f) = rs.pop(true) {
        take(f);
    }
    let stride = (g1.len() / 4000).max(1);
    let g1: Vec<_> = g1.into_iter().step_by(stride).collect();
    let g2: Vec<_> = g2.into_iter().step_by(stride).collect();
    let init = |k: usize| aligned.mounts[k].rotation.transpose() * Vector3::y();
    let h = imupose_model::hinge::identify(&g1, &g2, &init(0), &init(1))?;
    let turnable = [config.align_tilt[0], config.align_tilt[1]];
    let c = imupose_model::hinge::correct_model(
        &aligned,
        &h,
        turnable,
        recipe.knee_headings,
        recipe.knee_hinge,
    )?;
    Some((
        c.model,
        KneeAxisReport {
            heading_deg: c.heading.map(f64::to_degrees),
            knee_axis: c.knee_axis.map(Into::into),
            rms_residual: h.rms_residual,
            samples: h.samples,
        },
    ))
}

/// Resolves the recipe's offline stage over the whole recording: with
/// [`KneeStage::PrePass`] runs [`knee_prepass`] and returns the recipe to run (the
/// corrected model, knee stage off) and what it found; other recipes come back unchanged.
/// The result depends on the samples and the model, not on the tuning, so a caller that
/// varies only the tuning (`tune`) prepares once.
pub fn prepare(recipe: &Recipe, samples: &[ImuSample]) -> (Recipe, KneePrePass) {
    if recipe.knee_stage != KneeStage::PrePass {
        return (*recipe, KneePrePass::NotRun);
    }
    let mut r = *recipe;
    r.knee_stage = KneeStage::Off;
    match knee_prepass(recipe, samples) {
        Some((model, report)) => {
            r.model = model;
            (r, KneePrePass::Identified(report))
        }
        None => (r, KneePrePass::NotIdentifiable),
    }
}

/// The recipe's knee pre-pass needs the whole recording: use [`Runner::offline`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct NeedsRecording;

impl std::fmt::Display for NeedsRecording {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("the knee pre-pass needs the whole recording; a live run identifies the knee axis online")
    }
}

impl std::error::Error for NeedsRecording {}

/// A recipe being run.
pub struct Runner {
    pipeline: Pipeline,
    prepass: KneePrePass,
}

impl Runner {
    /// A runner for a live (streaming) run: the knee stage off or online. A recipe with a
    /// pre-pass is refused ([`NeedsRecording`]).
    pub fn live(recipe: &Recipe) -> Result<Runner, NeedsRecording> {
        if recipe.knee_stage == KneeStage::PrePass {
            return Err(NeedsRecording);
        }
        Ok(Runner::start(recipe, KneePrePass::NotRun))
    }

    /// A runner for an offline run over `samples`: runs the pre-pass first when the
    /// recipe has one ([`prepare`]). Feed it the same samples.
    pub fn offline(recipe: &Recipe, samples: &[ImuSample]) -> Runner {
        let (r, prepass) = prepare(recipe, samples);
        Runner::start(&r, prepass)
    }

    fn start(recipe: &Recipe, prepass: KneePrePass) -> Runner {
        let mut pipeline = Pipeline::new(recipe.pipeline_config());
        if recipe.knee_stage == KneeStage::Online {
            pipeline.enable_online_knee(recipe.knee_headings, recipe.knee_hinge);
        }
        Runner { pipeline, prepass }
    }

    /// What the pre-pass found.
    pub fn prepass(&self) -> KneePrePass {
        self.prepass
    }

    /// The estimator being run (model in use, biases, counters).
    pub fn pipeline(&self) -> &Pipeline {
        &self.pipeline
    }

    /// Runs every sample through and ends the input: each frame goes to `out`, which may
    /// stop the run (then returns false).
    pub fn run(
        &mut self,
        samples: &[ImuSample],
        mut out: impl FnMut(&JointFrame) -> ControlFlow<()>,
    ) -> bool {
        drive(self, samples, |_| {}, &mut out).is_continue()
            && drive_end(self, &mut out).is_continue()
    }
}

impl Estimator for Runner {
    #[inline]
    fn push(&mut self, s: ImuSample) -> bool {
        self.pipeline.push(s)
    }
    #[inline]
    fn pop(&mut self) -> Option<JointFrame> {
        self.pipeline.pop()
    }
    fn finish(&mut self) {
        self.pipeline.finish()
    }
    fn accel_bias(&self) -> Option<([[f64; 3]; 3], f64)> {
        pipeline_accel_bias(&self.pipeline)
    }
    fn innovation_peak(&self) -> Option<f64> {
        self.pipeline.innovation_peak()
    }
    fn mount_moves(&self) -> Option<crate::estimator::MountMoves> {
        Some(self.pipeline.mount_moves())
    }
    fn compass_counts(&self) -> Option<([u64; 3], [u64; 3])> {
        self.pipeline.compass_counts()
    }
}

/// Runs `recipe` offline over `samples` (pre-pass included) and hands every frame to
/// `out`; returns the runner (for its counters and pre-pass outcome).
pub fn run_offline(
    recipe: &Recipe,
    samples: &[ImuSample],
    mut out: impl FnMut(&JointFrame),
) -> Runner {
    let mut r = Runner::offline(recipe, samples);
    r.run(samples, |f| {
        out(f);
        ControlFlow::Continue(())
    });
    r
}
