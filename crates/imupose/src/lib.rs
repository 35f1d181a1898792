//! The `imupose` binary's own code: one module per verb in [`cmd`] (its arguments, and
//! calls into `imupose-formats`, `imupose-offline`, `imupose-daemon` and the crates below
//! them) and the log's set-up ([`logging`]). `main.rs` lists the verbs and installs the
//! daemon's heap gauge (`imupose_daemon::heap`) as the global allocator.

pub mod cmd;
pub mod logging;
