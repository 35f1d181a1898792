//! One task per connected client: its requests (`{"rate_hz": N}`), its decimation, its
//! `gap` accounting and its writes. The same loop serves the three transports: NDJSON
//! over TCP, Server-Sent Events and WebSocket (they differ only in how a message is
//! framed on the way out and how a request arrives: [`Framing`], `Transport`).

use std::io::Write as _;
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::Ordering::Relaxed;
use std::time::Duration;

use bytes::Bytes;
use futures_util::{SinkExt as _, StreamExt as _};
use tokio::io::{
    AsyncBufReadExt, AsyncRead, AsyncReadExt as _, AsyncWrite, AsyncWriteExt, BufReader,
};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{broadcast, mpsc, watch};
use tokio_tungstenite::tungstenite::protocol::CloseFrame;
use tokio_tungstenite::tungstenite::protocol::frame::coding::CloseCode;
use tokio_tungstenite::tungstenite::{self, Message, Utf8Bytes};

use super::hub::{Kind, Msg};
use super::wire::{BASE_RATE_HZ, decimation_for, error_line};
use super::{AUTH_WAIT, FIRST_LINE_WAIT, Shared};
use crate::net::auth::Auth;
use crate::net::ws::WsStream;

/// The read side of a TCP stream client: the socket, or TLS over it.
pub(crate) type ReadSide = Box<dyn AsyncRead + Send + Unpin>;
/// The write side of a TCP stream client.
pub(crate) type WriteSide = Box<dyn AsyncWrite + Send + Unpin>;

/// Longest request a client may send: one line (TCP) or one WebSocket message, bytes.
/// Clients send tiny ones (`{"rate_hz": 50}`).
pub const MAX_REQUEST_BYTES: usize = 4096;

/// How messages are framed on a client's connection.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Framing {
    /// NDJSON: the line as is.
    Lines,
    /// Server-Sent Events: `data: LINE\n\n` (in the chunks of hyper's response body).
    Sse,
    /// WebSocket: one text message per line, without the `\n` (framed by tungstenite).
    WebSocket,
}

/// Appends one message (`line` ends with `\n`) to `out`, framed as bytes: NDJSON or SSE
/// (a WebSocket message is framed by tungstenite).
pub fn emit(out: &mut Vec<u8>, framing: Framing, line: &[u8]) {
    match framing {
        Framing::Lines | Framing::WebSocket => out.extend_from_slice(line),
        Framing::Sse => {
            out.extend_from_slice(b"data: ");
            out.extend_from_slice(line.strip_suffix(b"\n").unwrap_or(line));
            out.extend_from_slice(b"\n\n");
        }
    }
}

/// What a client task writes next: bytes (TCP, SSE) or WebSocket messages. A shared
/// frame (`Bytes` from the hub, serialised once) becomes a WebSocket message without a
/// copy; TCP and SSE copy it into the client's reused buffer.
pub(crate) struct Outbox {
    framing: Framing,
    bytes: Vec<u8>,
    msgs: Vec<Message>,
    queued: usize,
    flush: bool,
}

impl Outbox {
    pub(crate) fn new(framing: Framing) -> Outbox {
        Outbox {
            framing,
            bytes: Vec::with_capacity(if framing == Framing::WebSocket {
                0
            } else {
                16 * 1024
            }),
            msgs: Vec::new(),
            queued: 0,
            flush: false,
        }
    }

    /// One message (`line` ends with `\n`), copied.
    pub(crate) fn line(&mut self, line: &[u8]) {
        if self.framing == Framing::WebSocket {
            let t = line.strip_suffix(b"\n").unwrap_or(line);
            self.queued += t.len();
            let text = String::from_utf8_lossy(t).into_owned();
            self.msgs.push(Message::Text(text.into()));
        } else {
            emit(&mut self.bytes, self.framing, line);
        }
    }

    /// One message shared by every client (`b` ends with `\n`).
    fn shared(&mut self, b: &Bytes) {
        if self.framing == Framing::WebSocket {
            let t = b.slice(..b.len() - usize::from(b.ends_with(b"\n")));
            self.queued += t.len();
            match Utf8Bytes::try_from(t) {
                Ok(u) => self.msgs.push(Message::Text(u)),
                Err(_) => self.line(b),
            }
        } else {
            emit(&mut self.bytes, self.framing, b);
        }
    }

    /// Bytes waiting.
    fn len(&self) -> usize {
        self.bytes.len() + self.queued
    }

    fn is_empty(&self) -> bool {
        self.len() == 0 && self.msgs.is_empty() && !self.flush
    }

    fn clear(&mut self) {
        self.bytes.clear();
        self.msgs.clear();
        self.queued = 0;
        self.flush = false;
        // A backlog (up to 64 KiB and a message) grew it: give that back, so that memory
        // does not keep each client's worst moment (the soak's RSS rose in steps as
        // long-lived clients met longer stalls).
        if self.bytes.capacity() > 32 * 1024 {
            self.bytes.shrink_to(16 * 1024);
        }
    }
}

/// A client's connection.
pub(crate) enum Transport {
    /// The TCP stream: NDJSON lines both ways (in TLS off loopback).
    Tcp {
        /// Requests.
        rd: BufReader<ReadSide>,
        /// Messages.
        wr: WriteSide,
    },
    /// Server-Sent Events: chunks of the HTTP response body (hyper writes them); nothing
    /// comes back. The channel closes when hyper drops the body (the client left).
    Sse(mpsc::Sender<Bytes>),
    /// WebSocket (tokio-tungstenite over the upgraded HTTP connection).
    Ws(Box<WsStream>),
}

impl Transport {
    fn framing(&self) -> Framing {
        match self {
            Transport::Tcp { .. } => Framing::Lines,
            Transport::Sse(_) => Framing::Sse,
            Transport::Ws(_) => Framing::WebSocket,
        }
    }

    /// Writes everything in `out` and empties it.
    async fn write(&mut self, out: &mut Outbox) -> std::io::Result<()> {
        match self {
            Transport::Tcp { wr, .. } => wr.write_all(&out.bytes).await?,
            Transport::Sse(tx) => {
                if !out.bytes.is_empty() {
                    tx.send(Bytes::copy_from_slice(&out.bytes))
                        .await
                        .map_err(|_| std::io::ErrorKind::BrokenPipe)?;
                }
            }
            Transport::Ws(ws) => {
                for m in out.msgs.drain(..) {
                    ws.feed(m).await.map_err(std::io::Error::other)?;
                }
                ws.flush().await.map_err(std::io::Error::other)?;
            }
        }
        out.clear();
        Ok(())
    }

    /// Waits for the next request. Cancel-safe: what was read before a cancellation stays
    /// in `line` (or tungstenite's buffer) and the next call goes on from there.
    async fn next(&mut self, line: &mut Vec<u8>) -> Request {
        match self {
            Transport::Tcp { rd, .. } => {
                match read_line_limited(rd, line, MAX_REQUEST_BYTES).await {
                    Ok(0) => Request::Closed,
                    Ok(_) => Request::Line,
                    Err(e) if e.kind() == std::io::ErrorKind::InvalidData => {
                        Request::Abuse(e.to_string())
                    }
                    Err(_) => Request::Closed,
                }
            }
            Transport::Sse(tx) => {
                tx.closed().await;
                Request::Closed
            }
            Transport::Ws(ws) => loop {
                match ws.next().await {
                    None => return Request::Closed,
                    Some(Ok(Message::Text(t))) => {
                        line.clear();
                        line.extend_from_slice(t.as_bytes());
                        return Request::Line;
                    }
                    Some(Ok(Message::Binary(b))) => {
                        line.clear();
                        line.extend_from_slice(&b);
                        return Request::Line;
                    }
                    // tungstenite has queued the pong: it goes out with the next flush.
                    Some(Ok(Message::Ping(_))) => return Request::Ping,
                    // tungstenite has queued the closing handshake's reply.
                    Some(Ok(Message::Close(_))) => return Request::Close,
                    Some(Ok(Message::Pong(_) | Message::Frame(_))) => {}
                    Some(Err(tungstenite::Error::Capacity(_))) => {
                        return Request::Abuse(format!(
                            "WebSocket message longer than {MAX_REQUEST_BYTES} bytes"
                        ));
                    }
                    Some(Err(tungstenite::Error::Protocol(p))) => {
                        return Request::Abuse(format!("WebSocket protocol error: {p}"));
                    }
                    Some(Err(_)) => return Request::Closed,
                }
            },
        }
    }
}

/// How a client's task ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Ended {
    /// The client left, broke a limit, or the source ended.
    Left,
    /// Its connection accepted nothing for `client_timeout_s` (`clients_dropped_slow`).
    Slow,
    /// The daemon stops (`bye` was sent).
    Shutdown,
}

/// One thing a client sent.
enum Request {
    /// The connection's read side closed.
    Closed,
    /// One request line or text message, in the caller's buffer.
    Line,
    /// A WebSocket ping (answered by tungstenite).
    Ping,
    /// A WebSocket close.
    Close,
    /// A request over [`MAX_REQUEST_BYTES`] or a protocol violation: close the client.
    Abuse(String),
}

/// Accepts TCP stream clients until shutdown.
pub(crate) async fn accept_loop(shared: Arc<Shared>, listener: TcpListener) {
    let mut shutdown = shared.shutdown.clone();
    loop {
        tokio::select! {
            _ = shutdown.changed() => break,
            r = listener.accept() => match r {
                Ok((sock, peer)) => {
                    let Some(guard) = ClientSlot::take(&shared) else {
                        tokio::spawn(refuse(sock, shared.opts.max_clients));
                        continue;
                    };
                    let rx = shared.tx.subscribe();
                    let sh = shared.clone();
                    tokio::spawn(async move {
                        if let Err(e) = serve_tcp(sh.clone(), sock, rx, peer).await {
                            tracing::info!("client {peer}: {e}");
                        }
                        drop(guard);
                    });
                }
                Err(e) => {
                    // EMFILE and friends: back off instead of spinning.
                    tracing::warn!("accept: {e}");
                    tokio::time::sleep(Duration::from_millis(100)).await;
                }
            }
        }
    }
}

/// One of the `max_clients` places (counted in `Stats::clients`), released on drop.
pub struct ClientSlot(Arc<Shared>);

impl ClientSlot {
    /// A place, or `None` when `max_clients` are connected already.
    pub(crate) fn take(shared: &Arc<Shared>) -> Option<ClientSlot> {
        let st = &shared.stats;
        let max = shared.opts.max_clients;
        st.clients
            .fetch_update(Relaxed, Relaxed, |n| (n < max).then_some(n + 1))
            .ok()?;
        st.clients_total.fetch_add(1, Relaxed);
        Some(ClientSlot(shared.clone()))
    }
}

impl Drop for ClientSlot {
    fn drop(&mut self) {
        self.0.stats.clients.fetch_sub(1, Relaxed);
    }
}

async fn refuse(mut sock: TcpStream, max: usize) {
    let line = error_line(&format!("too many clients (max_clients = {max})"));
    let _ = tokio::time::timeout(Duration::from_millis(500), sock.write_all(line.as_bytes())).await;
    let _ = sock.shutdown().await;
}

/// Parses a client's control line: `{"rate_hz": N}`. Returns the decimation or an error.
/// Parses one client request line (`{"rate_hz": N}`, docs/stream.md; surrounding ASCII
/// whitespace and the `\n` are ignored): the decimation of the 200 Hz base rate (1 to 200),
/// or the message of the `error` reply. The name the fuzz target uses.
pub fn parse_request_line(line: &[u8]) -> Result<u32, String> {
    parse_control(line)
}

/// Parses a client's control line: `{"rate_hz": N}`. Returns the decimation or an error.
pub fn parse_control(line: &[u8]) -> Result<u32, String> {
    let v: serde_json::Value =
        serde_json::from_slice(line.trim_ascii()).map_err(|e| format!("not JSON: {e}"))?;
    let r = v
        .get("rate_hz")
        .and_then(serde_json::Value::as_f64)
        .ok_or("expected {\"rate_hz\": N}")?;
    decimation_for(r).ok_or_else(|| format!("rate_hz must be positive, got {r}"))
}

enum WriteEnd {
    Stop,
    TimedOut,
    Failed,
}

async fn write_or_stop(
    t: &mut Transport,
    out: &mut Outbox,
    timeout: Duration,
    shutdown: &mut watch::Receiver<bool>,
) -> Result<(), WriteEnd> {
    tokio::select! {
        r = tokio::time::timeout(timeout, t.write(out)) => match r {
            Ok(Ok(())) => Ok(()),
            Ok(Err(_)) => Err(WriteEnd::Failed),
            Err(_) => Err(WriteEnd::TimedOut),
        },
        _ = shutdown.wait_for(|s| *s) => Err(WriteEnd::Stop),
    }
}

/// Writes `out` within 200 ms, best effort (closing messages).
async fn write_briefly(t: &mut Transport, out: &mut Outbox) {
    let _ = tokio::time::timeout(Duration::from_millis(200), t.write(out)).await;
}

async fn serve_tcp(
    shared: Arc<Shared>,
    sock: TcpStream,
    rx: broadcast::Receiver<Msg>,
    peer: SocketAddr,
) -> std::io::Result<()> {
    sock.set_nodelay(true)?;
    if let Some(n) = shared.opts.send_buffer_bytes {
        socket2::SockRef::from(&sock).set_send_buffer_size(n)?;
    }
    let tls = match &shared.opts.security.tls {
        Some(t) if shared.opts.security.stream_locked(shared.opts.addr) => Some(t.clone()),
        _ => None,
    };
    let mut t = match tls {
        None => {
            let (rd, wr) = sock.into_split();
            Transport::Tcp {
                rd: BufReader::new(Box::new(rd)),
                wr: Box::new(wr),
            }
        }
        Some(tls) => {
            let first =
                tokio::time::timeout(AUTH_WAIT, crate::net::tls::plain_text_client(&sock)).await;
            if matches!(first, Ok(true)) {
                let mut sock = sock;
                refuse_line(
                    &mut sock,
                    "this stream is TLS: connect with TLS (imupose watch --tls-ca FILE --token-file FILE)",
                )
                .await;
                return Ok(());
            }
            let s = match tokio::time::timeout(AUTH_WAIT, tls.stream_acceptor().accept(sock)).await
            {
                Ok(Ok(s)) => s,
                Ok(Err(e)) => {
                    tracing::info!("client {peer}: TLS handshake failed: {e}");
                    return Ok(());
                }
                Err(_) => {
                    tracing::info!(
                        "client {peer}: no TLS handshake within {} s",
                        AUTH_WAIT.as_secs()
                    );
                    return Ok(());
                }
            };
            let (rd, wr) = tokio::io::split(s);
            let mut t = Transport::Tcp {
                rd: BufReader::new(Box::new(rd)),
                wr: Box::new(wr),
            };
            if !authenticate(&shared, &mut t, peer).await {
                return Ok(());
            }
            t
        }
    };
    let mut line: Vec<u8> = Vec::new();
    let mut decimation = 1u32;
    let mut pending: Vec<u8> = Vec::new();
    // Optional first line.
    if let Ok(r) = tokio::time::timeout(FIRST_LINE_WAIT, t.next(&mut line)).await {
        match r {
            Request::Closed => return Ok(()),
            Request::Line => match parse_control(&line) {
                Ok(d) => decimation = d,
                Err(e) => pending.extend_from_slice(error_line(&e).as_bytes()),
            },
            Request::Abuse(why) => {
                abusive(t, &why, peer).await;
                return Ok(());
            }
            Request::Ping | Request::Close => {}
        }
        line.clear();
    }
    run(shared, t, decimation, pending, rx, peer).await?;
    Ok(())
}

/// The parts of an `auth` line (`{"type":"auth","token":"…"}`, docs/stream.md): the token,
/// or the message of the `error` reply.
pub fn parse_auth_line(line: &[u8]) -> Result<String, String> {
    let v: serde_json::Value = serde_json::from_slice(line.trim_ascii())
        .map_err(|_| "the first line must be {\"type\":\"auth\",\"token\":\"…\"}".to_string())?;
    if v.get("type").and_then(serde_json::Value::as_str) != Some("auth") {
        return Err("the first line must be {\"type\":\"auth\",\"token\":\"…\"}".into());
    }
    v.get("token")
        .and_then(serde_json::Value::as_str)
        .map(str::to_string)
        .ok_or_else(|| "the auth line has no \"token\" text".into())
}

/// Reads and checks the `auth` line of a client off loopback (within [`AUTH_WAIT`], at most
/// [`MAX_REQUEST_BYTES`]); nothing is sent before it passes. A failure gets one `error`
/// line and the connection is closed. Returns true when the client may be served.
async fn authenticate(shared: &Arc<Shared>, t: &mut Transport, peer: SocketAddr) -> bool {
    let mut line = Vec::new();
    let why = match tokio::time::timeout(AUTH_WAIT, t.next(&mut line)).await {
        Err(_) => format!(
            "no auth line within {} s: send {{\"type\":\"auth\",\"token\":\"…\"}} first",
            AUTH_WAIT.as_secs()
        ),
        Ok(Request::Line) => {
            let given = parse_auth_line(&line);
            let token = given.as_ref().ok().map(String::as_str);
            match shared.access.authenticate(peer.ip(), token, "stream") {
                Auth::Ok(name) => {
                    tracing::info!("client {peer}: token `{name}`");
                    return true;
                }
                // Not an auth line: its reason (a malformed line is not a guess).
                Auth::Missing => given.err().unwrap_or_default(),
                Auth::Wrong => "wrong token".into(),
                Auth::Limited(w) => format!(
                    "too many wrong tokens from this address: retry in {:.0} s",
                    w.as_secs_f64().ceil()
                ),
            }
        }
        Ok(Request::Abuse(why)) => why,
        Ok(_) => return false,
    };
    tracing::info!("client {peer}: refused: {why}");
    let mut out = Outbox::new(Framing::Lines);
    out.line(error_line(&why).as_bytes());
    write_briefly(t, &mut out).await;
    if let Transport::Tcp { wr, .. } = t {
        let _ = tokio::time::timeout(Duration::from_millis(200), wr.shutdown()).await;
    }
    false
}

/// One `error` line on a plain socket, then close (best effort, ≤ 0.5 s).
async fn refuse_line(sock: &mut TcpStream, why: &str) {
    let line = error_line(why);
    let _ = tokio::time::timeout(Duration::from_millis(500), async {
        sock.write_all(line.as_bytes()).await?;
        sock.shutdown().await
    })
    .await;
}

/// Closes a client that broke the request limits: one `error` (and a WebSocket close,
/// 1009), a warning in the log. What it keeps sending is read and discarded for at most
/// 0.5 s or 1 MiB, so that the close does not turn into a reset that would destroy the
/// `error` in flight.
async fn abusive(mut t: Transport, why: &str, peer: SocketAddr) {
    tracing::warn!("client {peer}: {why}; closing it");
    let mut out = Outbox::new(t.framing());
    out.line(error_line(why).as_bytes());
    write_briefly(&mut t, &mut out).await;
    match t {
        Transport::Tcp { rd, mut wr } => {
            let _ = wr.shutdown().await;
            drain(&mut rd.into_inner()).await;
        }
        Transport::Sse(_) => {}
        Transport::Ws(mut ws) => {
            let close = CloseFrame {
                code: CloseCode::Size,
                reason: "".into(),
            };
            // tungstenite's own close (with the frame), named: with futures-sink's `alloc`
            // feature on (the archive's PostgreSQL client), `Box<WsStream>` is a `Sink` too
            // and `ws.close(…)` would pick `SinkExt::close`
            let _ = tokio::time::timeout(
                Duration::from_millis(200),
                WsStream::close(&mut ws, Some(close)),
            )
            .await;
            drain(ws.get_mut()).await;
        }
    }
}

/// Reads and discards what a closed client still sends, for at most 0.5 s or 1 MiB.
async fn drain<R: tokio::io::AsyncRead + Unpin>(rd: &mut R) {
    let _ = tokio::time::timeout(Duration::from_millis(500), async {
        let mut chunk = [0u8; 8192];
        let mut n = 0usize;
        while n < 1 << 20 {
            match rd.read(&mut chunk).await {
                Ok(0) | Err(_) => break,
                Ok(k) => n += k,
            }
        }
    })
    .await;
}

/// Serves one client until it leaves, lags past `client_timeout_s`, or the daemon stops.
/// `decimation`: its rate (200 / Hz); `pending`: NDJSON lines to send after `hello`.
pub(crate) async fn run(
    shared: Arc<Shared>,
    mut t: Transport,
    mut decimation: u32,
    pending: Vec<u8>,
    mut rx: broadcast::Receiver<Msg>,
    peer: SocketAddr,
) -> std::io::Result<Ended> {
    let framing = t.framing();
    let mut line: Vec<u8> = Vec::new();
    let mut out = Outbox::new(framing);
    let mut scratch: Vec<u8> = Vec::with_capacity(256);
    let timeout = Duration::from_secs_f64(shared.opts.client_timeout_s);
    let mut shutdown = shared.shutdown.clone();
    out.line(shared.hello(decimation).as_bytes());
    for l in pending.split_inclusive(|b| *b == b'\n') {
        out.line(l);
    }
    let mut last_seq: Option<u64> = None;
    let mut lagged: Option<u64> = None;
    let mut closed = false;
    loop {
        if closed {
            write_briefly(&mut t, &mut out).await;
            return Ok(Ended::Left);
        }
        if !out.is_empty() {
            match write_or_stop(&mut t, &mut out, timeout, &mut shutdown).await {
                Ok(()) => {}
                Err(WriteEnd::Stop) => break,
                Err(WriteEnd::TimedOut) => {
                    shared.stats.clients_dropped_slow.fetch_add(1, Relaxed);
                    return Ok(Ended::Slow);
                }
                Err(WriteEnd::Failed) => return Ok(Ended::Left),
            }
        }
        tokio::select! {
            biased;
            // (The watch `Ref` must not live across the awaits below: not `Send`.)
            _ = async { let _ = shutdown.wait_for(|s| *s).await; } => break,
            r = rx.recv() => {
                let mut next = Some(r);
                while let Some(r) = next.take() {
                    match r {
                        Ok(m) => match m.kind {
                            Kind::Sample(seq) => {
                                if !seq.is_multiple_of(u64::from(decimation)) {
                                    // decimated away
                                } else {
                                    // Missed: this client lagged behind the broadcast, or frames
                                    // never reached the hub (the estimator's ring was full).
                                    let dec = u64::from(decimation);
                                    let jumped = last_seq.is_some_and(|l| seq > l + dec);
                                    let lag = lagged.take();
                                    if lag.is_some() || jumped {
                                        let missed = match last_seq {
                                            Some(l) if seq > l => (seq - l) / dec - 1,
                                            _ => lag.unwrap_or(0),
                                        };
                                        scratch.clear();
                                        let _ = writeln!(
                                            scratch,
                                            "{{\"type\":\"gap\",\"missed\":{missed},\"last_seq\":{},\"next_seq\":{seq}}}",
                                            last_seq.map_or("null".to_string(), |l| l.to_string())
                                        );
                                        out.line(&scratch);
                                    }
                                    last_seq = Some(seq);
                                    out.shared(&m.bytes);
                                }
                            }
                            Kind::Hello => {
                                // A new session: its own seq numbering starts.
                                last_seq = None;
                                lagged = None;
                                out.line(shared.hello(decimation).as_bytes());
                            }
                            Kind::Other => out.shared(&m.bytes),
                        },
                        Err(broadcast::error::RecvError::Lagged(n)) => {
                            shared.stats.client_missed.fetch_add(n, Relaxed);
                            *lagged.get_or_insert(0) += n;
                        }
                        Err(broadcast::error::RecvError::Closed) => closed = true,
                    }
                    if out.len() < 64 * 1024 && !closed {
                        next = match rx.try_recv() {
                            Ok(m) => Some(Ok(m)),
                            Err(broadcast::error::TryRecvError::Lagged(n)) => Some(Err(broadcast::error::RecvError::Lagged(n))),
                            Err(_) => None,
                        };
                    }
                }
            }
            r = t.next(&mut line) => {
                match r {
                    // The client closed (for SSE and WebSocket too: a half-closed socket
                    // is a gone client).
                    Request::Closed => return Ok(Ended::Left),
                    Request::Line => {
                        match parse_control(&line) {
                            Ok(d) => {
                                decimation = d;
                                scratch.clear();
                                let _ = writeln!(
                                    scratch,
                                    "{{\"type\":\"rate\",\"rate_hz\":{},\"decimation\":{d}}}",
                                    f64::from(BASE_RATE_HZ) / f64::from(d)
                                );
                                out.line(&scratch);
                            }
                            Err(e) => out.line(error_line(&e).as_bytes()),
                        }
                        line.clear();
                    }
                    Request::Ping => out.flush = true,
                    Request::Close => {
                        out.flush = true;
                        write_briefly(&mut t, &mut out).await;
                        return Ok(Ended::Left);
                    }
                    Request::Abuse(why) => {
                        // Send what is queued first, then the error.
                        write_briefly(&mut t, &mut out).await;
                        abusive(t, &why, peer).await;
                        return Ok(Ended::Left);
                    }
                }
            }
        }
    }
    // Shutdown: a last `bye`, best effort.
    out.line(b"{\"type\":\"bye\",\"reason\":\"shutdown\"}\n");
    write_briefly(&mut t, &mut out).await;
    match &mut t {
        Transport::Tcp { wr, .. } => {
            let _ = wr.shutdown().await;
        }
        Transport::Sse(_) => {}
        Transport::Ws(ws) => {
            let close = CloseFrame {
                code: CloseCode::Away,
                reason: "".into(),
            };
            let _ =
                tokio::time::timeout(Duration::from_millis(200), WsStream::close(ws, Some(close)))
                    .await;
        }
    }
    Ok(Ended::Shutdown)
}

/// Reads one line of at most `max` bytes into `line`. A longer line is an
/// `InvalidData` error as soon as `max` bytes without a newline have arrived: memory
/// stays bounded whatever the client sends. Returns the bytes added, 0 at end of file.
/// Cancel-safe: bytes read before a cancellation stay in `line` and the next call goes on.
pub async fn read_line_limited<R: tokio::io::AsyncBufRead + Unpin>(
    rd: &mut R,
    line: &mut Vec<u8>,
    max: usize,
) -> std::io::Result<usize> {
    let start = line.len();
    loop {
        let buf = rd.fill_buf().await?;
        if buf.is_empty() {
            return Ok(line.len() - start);
        }
        let (take, done) = match buf.iter().position(|b| *b == b'\n') {
            Some(i) => (i + 1, true),
            None => (buf.len(), false),
        };
        if line.len() + take > max {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                format!("request line longer than {max} bytes"),
            ));
        }
        line.extend_from_slice(&buf[..take]);
        rd.consume(take);
        if done {
            return Ok(line.len() - start);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn control_lines() {
        assert_eq!(
            parse_auth_line(b"{\"type\":\"auth\",\"token\":\"abc\"}\n"),
            Ok("abc".into())
        );
        assert!(parse_auth_line(b"{\"rate_hz\": 10}").is_err());
        assert!(
            parse_auth_line(b"{\"type\":\"auth\"}")
                .unwrap_err()
                .contains("no \"token\"")
        );
        assert!(parse_auth_line(b"not json").is_err());
        assert_eq!(parse_control(b"{\"rate_hz\": 10}"), Ok(20));
        assert!(parse_control(b"hello").is_err());
        assert!(parse_control(b"{\"rate_hz\": -1}").is_err());
    }

    #[test]
    fn framing() {
        let mut out = Vec::new();
        emit(&mut out, Framing::Sse, b"{\"a\":1}\n");
        assert_eq!(out, b"data: {\"a\":1}\n\n");
        // A shared frame becomes one WebSocket text message, without its newline.
        let mut o = Outbox::new(Framing::WebSocket);
        o.shared(&Bytes::from_static(b"{\"a\":1}\n"));
        o.line(b"{\"b\":2}\n");
        assert_eq!(o.len(), 14);
        assert_eq!(o.msgs[0], Message::Text("{\"a\":1}".into()));
        assert_eq!(o.msgs[1], Message::Text("{\"b\":2}".into()));
    }

    #[test]
    fn long_lines_are_cut_while_reading() {
        let rt = tokio::runtime::Builder::new_current_thread()
            .build()
            .unwrap();
        rt.block_on(async {
            // A line of exactly the limit (newline included) passes.
            let mut ok = vec![b'x'; 15];
            ok.push(b'\n');
            ok.extend_from_slice(b"next\n");
            let mut rd = BufReader::with_capacity(4, &ok[..]);
            let mut line = Vec::new();
            assert_eq!(read_line_limited(&mut rd, &mut line, 16).await.unwrap(), 16);
            line.clear();
            assert_eq!(read_line_limited(&mut rd, &mut line, 16).await.unwrap(), 5);
            assert_eq!(line, b"next\n");
            // No newline: an error once the limit is passed, with at most `max` kept.
            let endless = vec![b'y'; 1 << 20];
            let mut rd = BufReader::with_capacity(64, &endless[..]);
            let mut line = Vec::new();
            let e = read_line_limited(&mut rd, &mut line, 100)
                .await
                .unwrap_err();
            assert_eq!(e.kind(), std::io::ErrorKind::InvalidData);
            assert!(line.len() <= 100, "kept {} bytes", line.len());
        });
    }
}
