//! The TCP stream (interfaces.md §6): newline-delimited JSON, many clients; and the
//! fan-out its frames take to every client, TCP, SSE or WebSocket alike (the data path is
//! drawn in [`crate::net`]).
//!
//! Modules: [`wire`] (message shapes and their serialisation), `hub` (fan-out, status,
//! lag accounting), [`client`] (one task per connection: requests, decimation, writes;
//! TCP here, SSE and WebSocket through `net::http`).

pub mod client;
pub(crate) mod hub;
pub mod wire;

pub use client::parse_request_line;
pub use wire::{BASE_RATE_HZ, Message, SCHEMA, decimation_for, hello_line, write_sample};

use std::sync::{Arc, Mutex};
use std::time::Duration;

use bytes::Bytes;
use tokio::sync::{broadcast, watch};

use hub::Msg;

use crate::net::StreamOptions;
use crate::publish::HelloInfo;
use crate::stats::Stats;

/// Fallback period at which the network thread drains the estimator's ring when no wake-up
/// arrives (the publisher wakes it on every frame).
pub const HUB_PERIOD: Duration = Duration::from_millis(20);
/// How long a new client may take to send its optional `{"rate_hz": N}` line before
/// `hello` goes out.
pub const FIRST_LINE_WAIT: Duration = Duration::from_millis(150);

/// How long a client off loopback has for its TLS handshake and, separately, its `auth`
/// line, seconds (as a `Duration`).
pub const AUTH_WAIT: Duration = Duration::from_secs(5);

/// State shared by the network thread's tasks.
pub struct Shared {
    /// Tokens and the limit on failed ones (HTTP and the TCP stream alike).
    pub(crate) access: crate::net::auth::Access,
    pub(crate) opts: StreamOptions,
    pub(crate) stats: Arc<Stats>,
    pub(crate) tx: broadcast::Sender<Msg>,
    pub(crate) shutdown: watch::Receiver<bool>,
    /// The latest `status` line (for `GET /api/status`).
    pub(crate) last_status: Mutex<Option<Bytes>>,
    /// Leg and session id of `hello`.
    pub(crate) hello_info: Arc<Mutex<HelloInfo>>,
}

impl Shared {
    /// The `hello` line of the current session at `decimation`.
    pub(crate) fn hello(&self, decimation: u32) -> String {
        let h = self
            .hello_info
            .lock()
            .map(|h| h.clone())
            .unwrap_or_default();
        hello_line(&h.leg, decimation, h.session.as_deref())
    }
}
