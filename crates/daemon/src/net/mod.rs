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
//! server side the stream's WebSocket clients are written to).

pub mod http;
pub mod stream;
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
        }
    }

    /// From the daemon config.
    pub fn from_config(c: &crate::config::Config, leg: &str) -> StreamOptions {
        StreamOptions {
            addr: c.serve.tcp,
            leg: leg.to_string(),
            max_clients: c.serve.max_clients,
            buffer_s: c.serve.buffer_s,
            client_timeout_s: c.serve.client_timeout_s,
            status_interval_s: c.serve.status_interval_s,
            send_buffer_bytes: c.serve.send_buffer_bytes,
            stale_after_s: c.sensors.stale_after_s,
            http: None,
        }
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
        let std_listener = std::net::TcpListener::bind(opts.addr)
            .with_context(|| format!("cannot listen on {}", opts.addr))?;
        std_listener.set_nonblocking(true)?;
        let local_addr = std_listener.local_addr()?;
        if !local_addr.ip().is_loopback() {
            tracing::warn!("live stream on {local_addr} is reachable from the network");
        }
        let http_listener = match &opts.http {
            Some(h) => Some(http::bind(h)?),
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
        let hello_info = match &sessions {
            Some(s) => s.hello_info(),
            None => Arc::new(Mutex::new(HelloInfo {
                leg: opts.leg.clone(),
                session: None,
            })),
        };
        let shared = Arc::new(Shared {
            opts,
            stats: stats.clone(),
            tx: btx,
            shutdown: srx,
            last_status: Mutex::new(None),
            hello_info,
        });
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
                    // Give client tasks a moment to send their `bye` and close.
                    let deadline = tokio::time::Instant::now() + Duration::from_millis(300);
                    while shared.stats.clients.load(Relaxed) > 0
                        && tokio::time::Instant::now() < deadline
                    {
                        tokio::time::sleep(Duration::from_millis(5)).await;
                    }
                });
            })?;
        Ok((
            StreamServer {
                local_addr,
                shutdown: stx,
                warner: Warner { tx: wtx },
                thread: Some(thread),
                ended,
                http_addr,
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
