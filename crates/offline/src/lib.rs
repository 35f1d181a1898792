//! Offline work on recordings and simulated sessions, no thread of its own beyond rayon
//! and no network: the replay engine (a recipe from a session, run over samples:
//! [`replay`]), the accuracy evaluation ([`evaluate`]), the sensitivity study and the
//! noise tuning ([`analysis`]), the squat report ([`report`]), the export for OpenSim
//! ([`export`]) and the simulator's front end ([`simulate`]).

pub mod analysis;
pub mod evaluate;
pub mod export;
pub mod replay;
pub mod report;
pub mod simulate;
