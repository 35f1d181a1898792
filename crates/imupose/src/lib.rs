//! The imupose application: command-line verbs, config and session files, recordings,
//! daemon wiring and network publishing.

pub mod cmd;
pub mod daemon;
pub mod heap;
pub mod live;
pub mod logging;
