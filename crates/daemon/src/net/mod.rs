//! The network: the live stream on TCP (interfaces.md §6, [`stream`]) and the HTTP server
//! beside it ([`http`]: dashboard, SSE, WebSocket, JSON API), started together on one thread
//! by [`StreamServer`]. What both publish comes from [`crate::publish`].
//!
//! Data path:
//!
//! ```text
//! estimator thread ──FramePublisher::publish (rtrb SPSC ring, wait-free, no allocation)──▶
//!   network thread (tokio current-thread runtime): the publisher wakes the hub task with
//!   one byte on a Unix datagram socket pair (a syscall, no lock, no allocation; dropped
//!   when the socket queue is full, the hub being awake then anyway); the hub drains the ring
//!   (and every HUB_PERIOD as a fallback),
//!   serialises each frame ONCE into a reused buffer, copies it into one `Bytes`
//!   ──tokio::sync::broadcast (≈ buffer_s of frames)──▶ one task per client
//! ```
//!
//! A client that does not keep up lags in the broadcast channel (its queue overflows); it
//! gets a `gap` line saying how many samples it missed, then resumes with the oldest frame
//! still buffered. A client whose socket accepts no bytes for `client_timeout_s` is
//! disconnected. Neither ever slows the estimator or the other clients. See docs/stream.md.
//!
//! Modules: [`stream`] (the TCP stream and the fan-out every client shares), [`http`]
//! (hyper and axum), [`ws`] (WebSocket on tokio-tungstenite: the upgrade's checks and the
//! server side the stream's WebSocket clients are written to), [`tls`] (rustls, the
//! certificate and its reload) and [`auth`] (named tokens, the limit on failed ones).
//!
//! Off loopback ([`Security`]): HTTP needs a token and TLS (or `plaintext_lan`); the TCP
//! stream needs both, and there a client's first line must be
//! `{"type":"auth","token":"…"}` before anything is sent to it. SIGHUP reloads the
//! certificate and the tokens; a changed certificate file is reloaded within
//! [`RELOAD_POLL`] too.

pub mod auth;
pub mod http;
pub mod stream;
pub mod tls;
pub mod ws;

use std::net::SocketAddr;
use std::sync::atomic::Ordering::Relaxed;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::Context as _;
use tokio::net::TcpListener;
use tokio::sync::{broadcast, mpsc, watch};

use crate::publish::{FramePublisher, HelloInfo, RING_FRAMES, Warner};
use crate::stats::Stats;
use stream::{BASE_RATE_HZ, Shared, client, hub};

/// How often the certificate files are looked at for a change, seconds (as a `Duration`).
pub const RELOAD_POLL: Duration = Duration::from_secs(2);

/// TLS and tokens, shared by the HTTP server and the TCP stream.
#[derive(Debug, Clone, Default)]
pub struct Security {
    /// The certificate (`[serve] tls_cert`, `tls_key`): HTTP is HTTPS with it, and the TCP
    /// stream off loopback is TLS.
    pub tls: Option<Arc<tls::Tls>>,
    /// The tokens (`[serve] token_file`, `tokens_file`): every HTTP request needs one,
    /// and a TCP stream client off loopback.
    pub tokens: Option<Arc<auth::TokenStore>>,
    /// A non-loopback HTTP address without TLS is allowed (`[serve] plaintext_lan`).
    pub plaintext_lan: bool,
    /// SIGHUP reloads (and never ends the process), even with nothing to reload: set for
    /// the daemon ([`Security::from_config`]), so that `systemctl reload` is always safe.
    pub sighup: bool,
}

impl Security {
    /// Reads the certificate and the tokens a config names.
    pub fn from_config(c: &crate::config::Config) -> anyhow::Result<Security> {
        let s = &c.serve;
        let tls = match (&s.tls_cert, &s.tls_key) {
            (Some(cert), Some(key)) => Some(tls::Tls::load(cert, key)?),
            _ => None,
        };
        let tokens = if s.token_file.is_some() || s.tokens_file.is_some() {
            Some(Arc::new(auth::TokenStore::load(
                s.token_file.as_deref(),
                s.tokens_file.as_deref(),
            )?))
        } else {
            None
        };
        Ok(Security {
            tls,
            tokens,
            plaintext_lan: s.plaintext_lan,
            sighup: true,
        })
    }

    /// Why `addr` (the TCP stream's) cannot be served, if it cannot: off loopback it
    /// needs TLS and a token.
    pub fn refuse_stream(&self, addr: SocketAddr) -> Option<String> {
        (!addr.ip().is_loopback() && (self.tls.is_none() || self.tokens.is_none())).then(|| {
            format!(
                "[serve] tcp = {addr} is not loopback: the stream off loopback needs TLS and a token (set [serve] tls_cert, tls_key and token_file or tokens_file; docs/stream.md)"
            )
        })
    }

    /// True when the TCP stream on `addr` is TLS with an `auth` line first (off loopback).
    pub fn stream_locked(&self, addr: SocketAddr) -> bool {
        !addr.ip().is_loopback() && self.tls.is_some() && self.tokens.is_some()
    }
}

/// Options of the stream server.
#[derive(Debug, Clone)]
pub struct StreamOptions {
    /// Listening address (loopback 127.0.0.1:7600 by default).
    pub addr: SocketAddr,
    /// `leg` field of `hello`: `right` or `left`.
    pub leg: String,
    /// Most clients served at once.
    pub max_clients: usize,
    /// Per-client backlog before lagging, seconds of frames.
    pub buffer_s: f64,
    /// A client whose socket accepts nothing this long is closed, seconds.
    pub client_timeout_s: f64,
    /// Period of `status` messages, seconds.
    pub status_interval_s: f64,
    /// SO_SNDBUF of client sockets, bytes; `None` = kernel default.
    pub send_buffer_bytes: Option<usize>,
    /// Seconds a sensor may be silent before `status` calls it stale.
    pub stale_after_s: f64,
    /// The HTTP server (dashboard, SSE, WebSocket, API); `None` = off.
    pub http: Option<http::HttpOptions>,
    /// TLS and tokens (none by default).
    pub security: Security,
}

impl StreamOptions {
    /// Defaults of interfaces.md §7 for `addr`.
    pub fn new(addr: SocketAddr, leg: &str) -> StreamOptions {
        StreamOptions {
            addr,
            leg: leg.to_string(),
            max_clients: 32,
            buffer_s: 2.0,
            client_timeout_s: 10.0,
            status_interval_s: 1.0,
            send_buffer_bytes: None,
            stale_after_s: 0.25,
            http: None,
            security: Security::default(),
        }
    }

    /// From the daemon config; reads its certificate and tokens ([`Security`]).
    pub fn from_config(c: &crate::config::Config, leg: &str) -> anyhow::Result<StreamOptions> {
        Ok(StreamOptions {
            addr: c.serve.tcp,
            leg: leg.to_string(),
            max_clients: c.serve.max_clients,
            buffer_s: c.serve.buffer_s,
            client_timeout_s: c.serve.client_timeout_s,
            status_interval_s: c.serve.status_interval_s,
            send_buffer_bytes: c.serve.send_buffer_bytes,
            stale_after_s: c.sensors.stale_after_s,
            http: None,
            security: Security::from_config(c)?,
        })
    }
}

/// The running stream server (its own thread with a tokio current-thread runtime).
pub struct StreamServer {
    local_addr: SocketAddr,
    shutdown: watch::Sender<bool>,
    warner: Warner,
    thread: Option<std::thread::JoinHandle<()>>,
    ended: Arc<tokio::sync::Notify>,
    http_addr: Option<SocketAddr>,
    https: bool,
}

impl StreamServer {
    /// Binds the listener (the error names the address) and starts serving. Returns the
    /// server and the estimator's publisher.
    pub fn start(
        opts: StreamOptions,
        stats: Arc<Stats>,
    ) -> anyhow::Result<(StreamServer, FramePublisher)> {
        Self::start_with(opts, stats, None)
    }

    /// [`StreamServer::start`] with the daemon's patient-session control (the HTTP API's
    /// `POST /api/session`), when it has one.
    pub fn start_with(
        opts: StreamOptions,
        stats: Arc<Stats>,
        sessions: Option<Arc<crate::sessions::Sessions>>,
    ) -> anyhow::Result<(StreamServer, FramePublisher)> {
        if let Some(why) = opts.security.refuse_stream(opts.addr) {
            anyhow::bail!("{why}");
        }
        let std_listener = std::net::TcpListener::bind(opts.addr)
            .with_context(|| format!("cannot listen on {}", opts.addr))?;
        std_listener.set_nonblocking(true)?;
        let local_addr = std_listener.local_addr()?;
        if opts.security.stream_locked(local_addr) {
            tracing::info!(
                "the stream on {local_addr} is TLS, and a client's first line must be {{\"type\":\"auth\",\"token\":…}}"
            );
        }
        let http_listener = match &opts.http {
            Some(h) => Some(http::bind(h, &opts.security)?),
            None => None,
        };
        let http_addr = http_listener
            .as_ref()
            .and_then(|l: &std::net::TcpListener| l.local_addr().ok());
        let (ptx, prx) = rtrb::RingBuffer::new(RING_FRAMES);
        let (wake_tx, wake_rx) = std::os::unix::net::UnixDatagram::pair()
            .context("cannot create the estimator wake-up socket")?;
        wake_tx.set_nonblocking(true)?;
        wake_rx.set_nonblocking(true)?;
        let (stx, srx) = watch::channel(false);
        let (wtx, wrx) = mpsc::unbounded_channel();
        let ended = Arc::new(tokio::sync::Notify::new());
        let ended2 = ended.clone();
        let cap = ((opts.buffer_s * f64::from(BASE_RATE_HZ)).ceil() as usize).max(16);
        let (btx, _) = broadcast::channel(cap);
        let https = opts.security.tls.is_some();
        let hello_info = match &sessions {
            Some(s) => s.hello_info(),
            None => Arc::new(Mutex::new(HelloInfo {
                leg: opts.leg.clone(),
                session: None,
            })),
        };
        let access = auth::Access::new(opts.security.tokens.clone());
        let shared = Arc::new(Shared {
            access,
            opts,
            stats: stats.clone(),
            tx: btx,
            shutdown: srx,
            last_status: Mutex::new(None),
            hello_info,
        });
        let (ready_tx, ready_rx) = std::sync::mpsc::channel::<()>();
        let thread = std::thread::Builder::new()
            .name("imupose-net".into())
            .spawn(move || {
                let rt = match tokio::runtime::Builder::new_current_thread()
                    .enable_all()
                    .build()
                {
                    Ok(rt) => rt,
                    Err(e) => {
                        tracing::error!("cannot start the network runtime: {e}");
                        return;
                    }
                };
                rt.block_on(async move {
                    // SIGHUP's handler is in place before `start` returns.
                    let hup = reload_signal(&shared.opts.security);
                    let _ = ready_tx.send(());
                    let listener = match TcpListener::from_std(std_listener) {
                        Ok(l) => l,
                        Err(e) => {
                            tracing::error!("listener: {e}");
                            return;
                        }
                    };
                    let wake = match tokio::net::UnixDatagram::from_std(wake_rx) {
                        Ok(w) => w,
                        Err(e) => {
                            tracing::error!("wake-up socket: {e}");
                            return;
                        }
                    };
                    let hub = tokio::spawn(hub::hub(shared.clone(), prx, wake, wrx, ended2));
                    let reloads = tokio::spawn(reloader(shared.clone(), hup));
                    let http = match http_listener {
                        Some(l) => match TcpListener::from_std(l) {
                            Ok(l) => Some(tokio::spawn(http::serve(shared.clone(), l, sessions))),
                            Err(e) => {
                                tracing::error!("http listener: {e}");
                                None
                            }
                        },
                        None => None,
                    };
                    client::accept_loop(shared.clone(), listener).await;
                    if let Some(h) = http {
                        let _ = h.await;
                    }
                    let _ = hub.await;
                    let _ = reloads.await;
                    // Give client tasks a moment to send their `bye` and close.
                    let deadline = tokio::time::Instant::now() + Duration::from_millis(300);
                    while shared.stats.clients.load(Relaxed) > 0
                        && tokio::time::Instant::now() < deadline
                    {
                        tokio::time::sleep(Duration::from_millis(5)).await;
                    }
                });
            })?;
        // (An error there ends the thread, and the sender with it.)
        let _ = ready_rx.recv_timeout(Duration::from_secs(5));
        Ok((
            StreamServer {
                local_addr,
                shutdown: stx,
                warner: Warner { tx: wtx },
                thread: Some(thread),
                ended,
                http_addr,
                https,
            },
            FramePublisher {
                tx: ptx,
                stats,
                wake: wake_tx,
                generation: 0,
            },
        ))
    }

    /// The bound address (useful with port 0).
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// The HTTP server's bound address, when `[serve] http` is set.
    pub fn http_addr(&self) -> Option<SocketAddr> {
        self.http_addr
    }

    /// The HTTP server's URL scheme: `https` with a certificate, else `http`.
    pub fn http_scheme(&self) -> &'static str {
        if self.https { "https" } else { "http" }
    }

    /// A handle that sends `warning` messages to all clients.
    pub fn warner(&self) -> Warner {
        self.warner.clone()
    }

    /// Resolves when the publisher was dropped and every frame it sent went out (the
    /// source ended); clients got an `end` message.
    pub async fn source_ended(&self) {
        self.ended.notified().await
    }

    /// Sends `bye` to every client, closes them and stops the network thread (≤ ~0.3 s).
    pub fn shutdown(mut self) {
        self.stop();
    }

    fn stop(&mut self) {
        let _ = self.shutdown.send(true);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for StreamServer {
    fn drop(&mut self) {
        self.stop();
    }
}

/// SIGHUP's handler when [`reloader`] runs (inside the network thread's runtime).
fn reload_signal(sec: &Security) -> Option<tokio::signal::unix::Signal> {
    if !sec.sighup && sec.tls.is_none() && sec.tokens.is_none() {
        return None;
    }
    use tokio::signal::unix::{SignalKind, signal};
    match signal(SignalKind::hangup()) {
        Ok(s) => Some(s),
        Err(e) => {
            tracing::warn!("no reload on SIGHUP: {e}");
            None
        }
    }
}

/// Reloads the certificate and the tokens on SIGHUP, and the certificate when one of its
/// files changed ([`RELOAD_POLL`]); warns (log and `warning` message) when the certificate
/// expires within [`tls::EXPIRY_WARNING_DAYS`], at start, after a reload and daily. Runs
/// for the daemon ([`Security::sighup`]) or when there is a certificate or tokens
/// (otherwise SIGHUP keeps its default).
async fn reloader(shared: Arc<Shared>, mut hup: Option<tokio::signal::unix::Signal>) {
    let sec = shared.opts.security.clone();
    if !sec.sighup && sec.tls.is_none() && sec.tokens.is_none() {
        return;
    }
    let mut shutdown = shared.shutdown.clone();
    let mut poll = tokio::time::interval(RELOAD_POLL);
    poll.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let warn_expiry = |tls: &tls::Tls| {
        if let Some(w) = tls.info().warning(tls::now_unix_s()) {
            tracing::warn!("{w}");
            let line = format!("{}\n", serde_json::json!({"type": "warning", "message": w}));
            let _ = shared.tx.send(hub::Msg {
                kind: hub::Kind::Other,
                bytes: bytes::Bytes::from(line),
            });
        }
    };
    if let Some(t) = &sec.tls {
        warn_expiry(t);
    }
    let mut last_expiry_check = tokio::time::Instant::now();
    loop {
        let hangup = async {
            match &mut hup {
                Some(h) => {
                    h.recv().await;
                }
                None => std::future::pending::<()>().await,
            }
        };
        let (sighup, changed) = tokio::select! {
            _ = shutdown.changed() => return,
            _ = hangup => (true, false),
            _ = poll.tick() => (false, sec.tls.as_ref().is_some_and(|t| t.files_changed())),
        };
        if let Some(t) = &sec.tls
            && (sighup || changed)
        {
            let why = if sighup { "SIGHUP" } else { "file changed" };
            match t.reload() {
                Ok(i) => {
                    tracing::info!(
                        "TLS certificate reloaded ({why}): {}, valid until {}",
                        i.subject,
                        i.not_after()
                    );
                    warn_expiry(t);
                }
                Err(e) => tracing::error!(
                    "TLS certificate not reloaded ({why}); the previous one stays in use: {e:#}"
                ),
            }
        }
        if sighup && sec.tls.is_none() && sec.tokens.is_none() {
            tracing::info!("SIGHUP: no certificate or tokens to reload");
        }
        if let Some(tok) = &sec.tokens
            && sighup
        {
            match tok.reload() {
                Ok(names) => {
                    tracing::info!("tokens reloaded (SIGHUP): {}", names.join(", "))
                }
                Err(e) => tracing::error!(
                    "tokens not reloaded (SIGHUP); the previous ones stay in use: {e:#}"
                ),
            }
        }
        if let Some(t) = &sec.tls
            && last_expiry_check.elapsed() >= Duration::from_secs(86_400)
        {
            last_expiry_check = tokio::time::Instant::now();
            warn_expiry(t);
        }
    }
}
