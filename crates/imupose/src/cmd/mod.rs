//! One module per command-line verb; each has `Args` (clap) and `run`.

pub mod archive;
pub mod check_config;
pub mod compare;
pub mod docs;
pub mod emulate;
// `evaluate` (arguments and engine in one file) lives in the offline crate: see
// docs/architecture.md, "Where each concern lives".
pub use imupose_offline::evaluate;
pub mod export;
pub mod init;
pub mod replay;
pub mod report;
pub mod run;
pub mod sensitivity;
pub mod session;
pub mod simulate;
pub mod tune;
pub mod watch;
