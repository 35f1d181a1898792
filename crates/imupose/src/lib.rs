//! The imupose application: command-line verbs, config and session files, recordings,
//! daemon wiring and network publishing.

pub mod analysis;
pub mod cmd;
pub mod daemon;
pub mod export;
pub mod heap;
pub mod live;
pub mod logging;
pub mod replay;
pub mod report;
pub mod simulate;
