//! The pipeline recipe: the one place that decides which pipeline runs.
//!
//! A [`Recipe`] is plain data: the leg model (body measures and sensor placement, from
//! the session and, when it was run, the calibration protocol), the filter noise, the
//! online self-calibration steps (gyro bias, tilt alignment) and the knee stage (knee-axis
//! identification offline over the whole recording, online as the daemon does it, or
//! not at all; what it may change: the nominal tibia/thigh headings, the model's knee
//! hinge). [`Recipe::new`] makes every decision from what the session gives
//! ([`Placement`]) and what the user asked for ([`RecipeOptions`]: command-line flags of
//! `replay`, `sensitivity`, `tune`, `evaluate`; the daemon config of `run`). The
//! [`crate::runner::Runner`] drives it.

use imupose_model::filters::Tuning;
use imupose_model::kinematics::LegModel;

use crate::estimator::{Detector, PipelineConfig};

/// When the knee's functional flexion axis is identified from the squats
/// ([`imupose_model::hinge`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum KneeStage {
    /// Not at all: the model's knee and headings stay as placed.
    Off,
    /// Offline, once, over the whole recording before the estimate (`replay`'s default;
    /// needs the whole recording, so only for offline runs).
    PrePass,
    /// Online, after about two and seven squats ([`crate::estimator::ONLINE_KNEE_STAGES`]),
    /// as the daemon does it.
    Online,
}

/// What the user asks for. `Default` is what `imupose replay` runs without flags.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RecipeOptions {
    /// Filter noise parameters.
    pub tuning: Tuning,
    /// Identify the knee's axis from the squats (`replay --knee-axis`; off by default: on
    /// knees that are not hinges it costs accuracy, docs/estimator.md, ablation).
    pub knee_axis: bool,
    /// Keep the ideal medio-lateral knee hinge even when the session gives no knee axis
    /// (`replay --ideal-knee`): the identified axis then only sets headings.
    pub ideal_knee: bool,
    /// Identify the knee axis online instead of by the offline pre-pass
    /// (`replay --online-knee`; always for the daemon).
    pub online_knee: bool,
    /// Remove the gyro biases measured in still windows.
    pub remove_bias: bool,
    /// Take each gyro bias as the mean over the whole run of still windows
    /// ([`PipelineConfig::bias_over_run`]; `--bias-window-only` turns it off: the previous
    /// default).
    pub bias_over_run: bool,
    /// Align every mount's tilt with gravity at the first quiet standing, explicit
    /// orientations included: it absorbs the accelerometer's bias and cross-axis error,
    /// which a given orientation cannot (docs/estimator.md, ablation); an explicit one is
    /// weighed against the standing posture ([`RecipeOptions::weigh_explicit_tilt`]).
    pub align_tilt: bool,
    /// Weigh an explicit orientation's tilt against the standing posture when aligning
    /// (`tilt_alignment`) instead of aligning it fully (`--full-tilt-explicit` turns it
    /// off: the previous default).
    pub weigh_explicit_tilt: bool,
    /// Align the tilt provisionally after half a second of stillness, before the first
    /// quiet standing (1.5 s) aligns it for good (`--no-early-tilt` turns it off).
    pub early_tilt: bool,
    /// Estimate the heading of a nominal thigh mount about the thigh's long axis online
    /// (`--thigh-heading`; off by default, docs/estimator.md).
    pub thigh_heading: bool,
    /// What decides that the motion left the model ([`Detector`]; `evaluate --detector
    /// innovation` for the previous one).
    pub detector: Detector,
    /// Check the published angles against each sensor's own orientation
    /// ([`PipelineConfig::consistency`]; `evaluate --no-consistency` turns it off).
    pub consistency: bool,
    /// Keep turns the sensors measured at a standing ([`PipelineConfig::keep_turns`];
    /// `evaluate --no-keep-turns` turns it off).
    pub keep_turns: bool,
    /// Use the sensors' compass where they stream it ([`PipelineConfig::compass`];
    /// `evaluate --compass` turns it on).
    pub compass: bool,
    /// The mount check's threshold, degrees ([`PipelineConfig::mount_move_deg`];
    /// `evaluate --mount-move-deg`).
    pub mount_move_deg: f64,
    /// Refit a mount the check found moved ([`PipelineConfig::refit_mounts`];
    /// `evaluate --no-refit-mounts` turns it off).
    pub refit_mounts: bool,
}

impl Default for RecipeOptions {
    fn default() -> Self {
        RecipeOptions {
            tuning: Tuning::default(),
            knee_axis: false,
            ideal_knee: false,
            online_knee: false,
            remove_bias: true,
            bias_over_run: true,
            align_tilt: true,
            weigh_explicit_tilt: true,
            early_tilt: true,
            thigh_heading: false,
            detector: Detector::FixedFoot,
            consistency: true,
            keep_turns: true,
            compass: false,
            mount_move_deg: crate::estimator::MOUNT_MOVE_DEG,
            refit_mounts: true,
        }
    }
}

impl RecipeOptions {
    /// The daemon's options (`imupose run`): the defaults with the knee stage online, since
    /// a live session has no whole recording to pre-pass.
    pub fn live(tuning: Tuning) -> RecipeOptions {
        RecipeOptions {
            tuning,
            online_knee: true,
            ..RecipeOptions::default()
        }
    }
}

/// What the session (and the calibration protocol, when run) gives.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Placement {
    /// Body measures and sensor placement.
    pub model: LegModel,
    /// Per sensor (tibia, thigh, back): its orientation was given explicitly (the session's
    /// `orientation`), so it is neither tilt-aligned nor turned by the knee stage.
    pub explicit: [bool; 3],
    /// The orientations that are not explicit came from the calibration protocol (not the
    /// nominal table).
    pub calibrated: bool,
    /// The session gives the knee axis (`subject.knee_axis`).
    pub knee_axis_given: bool,
}

impl Placement {
    /// `model` as the nominal table places it: no orientation given explicitly, none
    /// from the calibration protocol, no knee axis given.
    pub fn nominal(model: LegModel) -> Placement {
        Placement {
            model,
            explicit: [false; 3],
            calibrated: false,
            knee_axis_given: false,
        }
    }
}

/// The pipeline to run: plain data, every decision made (see the module doc).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Recipe {
    /// Body measures and sensor placement the pipeline starts from.
    pub model: LegModel,
    /// Filter noise parameters.
    pub tuning: Tuning,
    /// Per sensor: align the mount's tilt with gravity at the first quiet standing.
    pub align_tilt: [bool; 3],
    /// Per sensor: prior standard deviation of the mount's tilt, rad (see
    /// [`PipelineConfig::tilt_sd`]).
    pub tilt_sd: [f64; 3],
    /// Remove gyro biases measured during still windows.
    pub remove_bias: bool,
    /// Gyro biases over the whole run of still windows (see
    /// [`PipelineConfig::bias_over_run`]).
    pub bias_over_run: bool,
    /// Align the tilt provisionally on the first still half second (see
    /// [`PipelineConfig::early_tilt`]).
    pub early_tilt: bool,
    /// Estimate the thigh mount's heading online (see [`PipelineConfig::thigh_heading`]):
    /// only for a thigh orientation from the nominal table.
    pub thigh_heading: bool,
    /// When the knee axis is identified.
    pub knee_stage: KneeStage,
    /// The identified axis turns the tilt-aligned tibia and thigh mounts about the
    /// vertical so that it is medio-lateral (the heading gravity cannot give).
    pub knee_headings: bool,
    /// The identified (possibly oblique) axis becomes the model's knee hinge.
    pub knee_hinge: bool,
    /// What decides that the motion left the model (see [`PipelineConfig::detector`]).
    pub detector: Detector,
    /// The consistency check of the published angles (see [`PipelineConfig::consistency`]).
    pub consistency: bool,
    /// Turns kept at a standing (see [`PipelineConfig::keep_turns`]).
    pub keep_turns: bool,
    /// The compass holds the sensors' own headings (see [`PipelineConfig::compass`]).
    pub compass: bool,
    /// The mount check's threshold, degrees (see [`PipelineConfig::mount_move_deg`]).
    pub mount_move_deg: f64,
    /// A moved mount refitted (see [`PipelineConfig::refit_mounts`]).
    pub refit_mounts: bool,
}

impl Recipe {
    /// Decides the pipeline:
    /// - tilt alignment on every sensor, explicit ones included (unless turned off), first
    ///   provisionally on the first still half second (unless `early_tilt` is off);
    /// - gyro-bias removal (unless turned off);
    /// - the knee stage, only when `knee_axis` asks for it: headings only for tibia and
    ///   thigh mounts from the nominal table (after the calibration protocol they did not
    ///   help; explicit orientations are never turned), the identified axis as the hinge wherever the session
    ///   gives none (unless `ideal_knee`); offline pre-pass unless `online_knee`; off when
    ///   `knee_axis` is false or when it would change nothing.
    pub fn new(placement: &Placement, options: &RecipeOptions) -> Recipe {
        // Headings never turn orientations the session gives.
        let knee_headings =
            !placement.calibrated && !placement.explicit[0] && !placement.explicit[1];
        let knee_hinge = !options.ideal_knee && !placement.knee_axis_given;
        let knee_stage = if !options.knee_axis || !(knee_headings || knee_hinge) {
            KneeStage::Off
        } else if options.online_knee {
            KneeStage::Online
        } else {
            KneeStage::PrePass
        };
        Recipe {
            model: placement.model,
            tuning: options.tuning,
            align_tilt: [options.align_tilt; 3],
            tilt_sd: std::array::from_fn(|i| {
                if placement.explicit[i] && options.weigh_explicit_tilt {
                    imupose_model::calibration::EXPLICIT_MOUNT_TILT_SD
                } else {
                    imupose_model::calibration::FREE_MOUNT_SD
                }
            }),
            remove_bias: options.remove_bias,
            bias_over_run: options.bias_over_run,
            early_tilt: options.early_tilt && options.align_tilt,
            thigh_heading: options.thigh_heading
                && !placement.calibrated
                && !placement.explicit[1]
                && options.tuning.knee_model == imupose_model::filters::KneeModel::Secondary,
            knee_stage,
            knee_headings,
            knee_hinge,
            detector: options.detector,
            consistency: options.consistency,
            keep_turns: options.keep_turns,
            compass: options.compass,
            mount_move_deg: options.mount_move_deg,
            refit_mounts: options.refit_mounts,
        }
    }

    /// A recipe without a knee stage that runs `config` as it is.
    pub fn from_config(config: PipelineConfig) -> Recipe {
        Recipe {
            model: config.model,
            tuning: config.tuning,
            align_tilt: config.align_tilt,
            tilt_sd: config.tilt_sd,
            remove_bias: config.remove_bias,
            bias_over_run: config.bias_over_run,
            early_tilt: config.early_tilt,
            thigh_heading: config.thigh_heading,
            knee_stage: KneeStage::Off,
            knee_headings: false,
            knee_hinge: false,
            detector: config.detector,
            consistency: config.consistency,
            keep_turns: config.keep_turns,
            compass: config.compass,
            mount_move_deg: config.mount_move_deg,
            refit_mounts: config.refit_mounts,
        }
    }

    /// The estimator's part of the recipe (the knee stage aside).
    pub fn pipeline_config(&self) -> PipelineConfig {
        PipelineConfig {
            model: self.model,
            tuning: self.tuning,
            align_tilt: self.align_tilt,
            tilt_sd: self.tilt_sd,
            remove_bias: self.remove_bias,
            bias_over_run: self.bias_over_run,
            early_tilt: self.early_tilt,
            thigh_heading: self.thigh_heading,
            detector: self.detector,
            consistency: self.consistency,
            keep_turns: self.keep_turns,
            compass: self.compass,
            mount_move_deg: self.mount_move_deg,
            refit_mounts: self.refit_mounts,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use imupose_model::anthropometrics::{BodyMeasures, Sex, nominal_model};
    use imupose_model::kinematics::Side;

    fn placement(calibrated: bool, knee_axis_given: bool) -> Placement {
        Placement {
            model: nominal_model(&BodyMeasures::from_height(1.7, Sex::Male), Side::Right),
            explicit: [false, false, true],
            calibrated,
            knee_axis_given,
        }
    }

    #[test]
    fn decisions() {
        // by default: no knee stage, tilt alignment everywhere
        let d = Recipe::new(&placement(false, false), &RecipeOptions::default());
        assert_eq!(d.knee_stage, KneeStage::Off);
        assert_eq!(d.align_tilt, [true; 3]);
        let o = RecipeOptions {
            knee_axis: true,
            ..RecipeOptions::default()
        };
        // nominal placement: headings and hinge, pre-pass
        let r = Recipe::new(&placement(false, false), &o);
        assert_eq!(r.knee_stage, KneeStage::PrePass);
        assert!(r.knee_headings && r.knee_hinge && r.remove_bias);
        assert_eq!(r.align_tilt, [true; 3]);
        // an explicit thigh orientation is never turned by the headings
        let mut p = placement(false, false);
        p.explicit[1] = true;
        assert!(!Recipe::new(&p, &o).knee_headings);
        // calibration protocol: the hinge only; with the session's axis: nothing to do
        let r = Recipe::new(&placement(true, false), &o);
        assert!(!r.knee_headings && r.knee_hinge);
        assert_eq!(
            Recipe::new(&placement(true, true), &o).knee_stage,
            KneeStage::Off
        );
        // flags
        let ideal = RecipeOptions {
            ideal_knee: true,
            ..o
        };
        let r = Recipe::new(&placement(false, false), &ideal);
        assert!(r.knee_headings && !r.knee_hinge);
        assert_eq!(r.knee_stage, KneeStage::PrePass);
        assert_eq!(
            Recipe::new(&placement(true, false), &ideal).knee_stage,
            KneeStage::Off
        );
        let off = RecipeOptions {
            knee_axis: false,
            ..o
        };
        assert_eq!(
            Recipe::new(&placement(false, false), &off).knee_stage,
            KneeStage::Off
        );
        let live = RecipeOptions {
            knee_axis: true,
            ..RecipeOptions::live(Tuning::default())
        };
        assert_eq!(
            Recipe::new(&placement(false, false), &live).knee_stage,
            KneeStage::Online
        );
        let raw = RecipeOptions {
            remove_bias: false,
            align_tilt: false,
            ..o
        };
        let r = Recipe::new(&placement(false, false), &raw);
        assert!(!r.remove_bias && r.align_tilt == [false; 3] && !r.early_tilt);
        assert!(Recipe::new(&placement(false, false), &o).early_tilt);
        let late = RecipeOptions {
            early_tilt: false,
            ..o
        };
        assert!(!Recipe::new(&placement(false, false), &late).early_tilt);
        // the thigh heading: asked for, and only for a nominal thigh orientation
        assert!(!Recipe::new(&placement(false, false), &o).thigh_heading);
        let th = RecipeOptions {
            thigh_heading: true,
            ..o
        };
        assert!(Recipe::new(&placement(false, false), &th).thigh_heading);
        assert!(!Recipe::new(&placement(true, false), &th).thigh_heading);
        let mut p = placement(false, false);
        p.explicit[1] = true;
        assert!(!Recipe::new(&p, &th).thigh_heading);
        let hinge = RecipeOptions {
            tuning: Tuning {
                knee_model: imupose_model::filters::KneeModel::Hinge,
                ..Tuning::default()
            },
            ..th
        };
        assert!(!Recipe::new(&placement(false, false), &hinge).thigh_heading);
        // round trip through the estimator's config
        let r = Recipe::new(&placement(false, false), &o);
        let back = Recipe::from_config(r.pipeline_config());
        assert_eq!(back.pipeline_config(), r.pipeline_config());
        assert_eq!(back.knee_stage, KneeStage::Off);
    }
}
