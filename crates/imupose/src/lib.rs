//! The imupose application: command-line verbs, config and session files, recordings,
//! daemon wiring and network publishing.

pub mod cmd;
pub mod logging;
