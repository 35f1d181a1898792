//! One module per command-line verb; each has `Args` (clap) and `run`.

pub mod check_config;
pub mod compare;
pub mod emulate;
pub mod evaluate;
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
