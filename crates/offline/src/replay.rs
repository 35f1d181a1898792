//! Building the pipeline recipe from a session (and optional calibration recording and
//! tuning file), and running it over a recording (through `imupose_pipeline::runner`).

use std::ops::ControlFlow;
use std::path::Path;

use anyhow::{Result, anyhow};
use imupose_formats::recording::Recording;
use imupose_formats::session::Session;
use imupose_formats::tuning::load_tuning;
use imupose_model::calibration::{SensorCalibration, calibrate};
use imupose_model::filters::Tuning;
use imupose_pipeline::runner::{Estimator, Runner, drive, drive_end};
use imupose_pipeline::types::{ImuSample, JointFrame};
use imupose_pipeline::{KneeStage, PipelineConfig, Placement, Recipe, RecipeOptions};

/// Runs the calibration protocol on a calibration recording.
pub fn run_calibration(
    session: &Session,
    calibration: &Recording,
    path: &Path,
) -> Result<[SensorCalibration; 3]> {
    calibrate(&calibration.samples, &session.table_rotation())
        .map_err(|e| anyhow!("{}: {e}", path.display()))
}

/// What a session and an optional calibration result give the recipe.
pub fn placement(session: &Session, calibration: Option<&[SensorCalibration; 3]>) -> Placement {
    let (model, explicit) = session.leg_model(calibration);
    Placement {
        model,
        explicit,
        calibrated: calibration.is_some(),
        knee_axis_given: session.knee_axis.is_some(),
    }
}

/// The pipeline recipe for a session, optional calibration result and the user's options
/// (every decision is [`Recipe::new`]'s).
pub fn recipe(
    session: &Session,
    calibration: Option<&[SensorCalibration; 3]>,
    options: &RecipeOptions,
) -> Recipe {
    Recipe::new(&placement(session, calibration), options)
}

/// The estimator configuration for a session, optional calibration result and tuning:
/// the default recipe without its knee stage (kept for callers that add their own).
pub fn pipeline_config(
    session: &Session,
    calibration: Option<&[SensorCalibration; 3]>,
    tuning: Tuning,
) -> PipelineConfig {
    recipe(
        session,
        calibration,
        &RecipeOptions {
            tuning,
            ..RecipeOptions::default()
        },
    )
    .pipeline_config()
}

/// The daemon's recipe (`imupose run`): runs the calibration protocol on `calibration` if
/// given, reads the tuning file if given; the knee axis is identified online
/// ([`RecipeOptions::live`]); `compass`: the daemon config's `[estimator] compass`
/// ([`RecipeOptions::compass`]).
pub fn live_recipe(
    session: &Session,
    calibration: Option<&Recording>,
    tuning: Option<&Path>,
    compass: bool,
) -> Result<Recipe> {
    let tuning = match tuning {
        Some(p) => load_tuning(p)?,
        None => Tuning::default(),
    };
    let cal = match calibration {
        Some(c) => Some(run_calibration(
            session,
            c,
            Path::new("calibration recording"),
        )?),
        None => None,
    };
    let options = RecipeOptions {
        compass,
        ..RecipeOptions::live(tuning)
    };
    Ok(recipe(session, cal.as_ref(), &options))
}

/// The daemon's estimator: the runner of [`live_recipe`].
pub fn build_pipeline(
    session: &Session,
    calibration: Option<&Recording>,
    tuning: Option<&Path>,
    compass: bool,
) -> Result<Runner> {
    let r = live_recipe(session, calibration, tuning, compass)?;
    Ok(Runner::live(&r)?)
}

/// Runs an estimator over samples as fast as possible, handing every frame to `out`.
pub fn run_offline<E: Estimator + ?Sized>(
    estimator: &mut E,
    samples: &[ImuSample],
    mut out: impl FnMut(&JointFrame),
) {
    let mut go = |f: &JointFrame| {
        out(f);
        ControlFlow::Continue(())
    };
    let _ = drive(estimator, samples, |_| {}, &mut go);
    let _ = drive_end(estimator, &mut go);
}

/// Runs a pipeline configuration (no knee stage) over samples and returns the angle table
/// (degrees).
pub fn estimate(
    config: PipelineConfig,
    samples: &[ImuSample],
) -> imupose_formats::recording::AngleTable {
    estimate_recipe(&Recipe::from_config(config), samples)
}

/// Runs a recipe offline (its knee pre-pass included) over samples and returns the angle
/// table (degrees).
pub fn estimate_recipe(
    recipe: &Recipe,
    samples: &[ImuSample],
) -> imupose_formats::recording::AngleTable {
    let mut out = Vec::with_capacity(samples.len() * 3 / 4);
    imupose_pipeline::runner::run_offline(recipe, samples, |f| out.push((f.time_s, f.angles_deg)));
    out
}

pub use imupose_pipeline::runner::KneeAxisReport;

/// The offline knee pre-pass ([`imupose_pipeline::runner::knee_prepass`]) on a pipeline
/// configuration: with `headings` the nominal tibia/thigh headings are turned to the
/// identified axis, with `axis` it becomes the model's knee hinge. Changes `config.model`
/// and returns what it found, or `None` (nothing changed).
pub fn refine_knee(
    config: &mut PipelineConfig,
    samples: &[ImuSample],
    headings: bool,
    axis: bool,
) -> Option<KneeAxisReport> {
    let recipe = Recipe {
        knee_stage: KneeStage::PrePass,
        knee_headings: headings,
        knee_hinge: axis,
        ..Recipe::from_config(*config)
    };
    let (model, report) = imupose_pipeline::runner::knee_prepass(&recipe, samples)?;
    config.model = model;
    Some(report)
}
