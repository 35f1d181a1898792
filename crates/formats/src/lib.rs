//! The files imupose reads and writes, one home each: the raw recording and the
//! joint-angle CSV ([`recording`]), the session file ([`session`]), the tuning file
//! ([`tuning`]) and the TOML diagnostics the config, session and tuning files share
//! ([`tomlfile`]). Pure formats: no thread, no network, no pipeline run.

pub mod recording;
pub mod session;
pub mod tomlfile;
pub mod tuning;
