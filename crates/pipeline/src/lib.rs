//! The imupose pipeline: sample types, resampling onto the 200 Hz grid, the estimator
//! loop, the pipeline recipe and its runner.

pub mod estimator;
pub mod recipe;
pub mod resample;
pub mod runner;
pub mod types;

pub use estimator::{Pipeline, PipelineConfig};
pub use recipe::{KneeStage, Placement, Recipe, RecipeOptions};
pub use runner::{Estimator, KneeAxisReport, KneePrePass, Runner};
pub use types::{ImuSample, SensorId};
