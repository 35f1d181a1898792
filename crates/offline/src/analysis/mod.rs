//! Offline analysis over session directories that carry reference angles: the parameter
//! sensitivity study of \[K\] §2.3 (`imupose sensitivity`) and the optimisation of the
//! filters' noise parameters of algorithm.md §4.7 (`imupose tune`); scores on recorded trials
//! (`real`), on activity plans (`activities`) and on whole simulated clinic sessions
//! (`sessions`).

pub mod activities;
pub mod data;
pub mod optimise;
pub mod progress;
pub mod real;
pub mod sensitivity;
pub mod sessions;
pub mod tune;
