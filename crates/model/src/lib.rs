//! Pure math of imupose: no I/O, no threads, no allocation per estimator step.
//!
//! - [`kinematics`]: the 7-DoF leg chain and the sensor signals it predicts;
//! - [`ekf`], [`filters`]: the filter and the ankle → knee → hip chain;
//! - [`anthropometrics`]: body measures from height, nominal sensor placement;
//! - [`calibration`], [`hinge`]: the calibration protocol and the knee-axis identification;
//! - [`orientation`]: one sensor's own 6-axis orientation, beside the chain.
//!
//! The simulator lives in the `imupose-sim` crate.

pub mod anthropometrics;
pub mod calibration;
pub mod ekf;
pub mod filters;
pub mod hinge;
pub mod kinematics;
pub mod orientation;
