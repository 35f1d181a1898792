//! The files imupose reads and writes, one home each: the raw recording and the
//! joint-angle CSV ([`recording`]), the session file ([`session`]), the tuning file
//! ([`tuning`]), a real trial's phase windows ([`phases`]) and the TOML diagnostics the
//! config, session and tuning files share ([`tomlfile`]). The CSV files are read on the
//! `csv` crate. Pure formats: no thread, no network, no pipeline run.

mod csvlines;
pub mod phases;
pub mod recording;
pub mod session;
pub mod tomlfile;
pub mod tuning;
