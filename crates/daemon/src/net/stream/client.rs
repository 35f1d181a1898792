//! One task per connected client: its requests (`{"rate_hz": N}`), its decimation, its
//! `gap` accounting and its writes. The same loop serves the three transports: NDJSON
//! over TCP, Server-Sent Events and WebSocket (they differ only in how a message is
//! framed on the way out and how a request arrives, [`Framing`] and [`Inbound`]).

use std::io::Write as _;
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::Ordering::Relaxed;
use std::time::Duration;

use tokio::io::{AsyncBufReadExt, AsyncReadExt as _, AsyncWriteExt, BufReader};
use tokio::net::tcp::{OwnedReadHalf, OwnedWriteHalf};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{broadcast, watch};

use super::hub::{Kind, Msg};
use super::wire::{BASE_RATE_HZ, decimation_for, error_line};
use super::{FIRST_LINE_WAIT, Shared};
use crate::net::ws;

/// Longest request a client may send: one line (TCP) or one text frame's payload
/// (WebSocket), bytes. Clients send tiny ones (`{"rate_hz": 50}`).
pub const MAX_REQUEST_BYTES: usize = 4096;

/// How messages are framed on a client's connection.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Framing {
    /// NDJSON: the line as is.
    Lines,
    /// Server-Sent Events: `data: LINE\n\n`.
    Sse,
    /// WebSocket: one unmasked text frame per message, without the `\n`.
    WebSocket,
}

/// Appends one message (`line` ends with `\n`) to `out`, framed.
pub fn emit(out: &mut Vec<u8>, framing: Framing, line: &[u8]) {
    match framing {
        Framing::Lines => out.extend_from_slice(line),
        Framing::Sse => {
            out.extend_from_slice(b"data: ");
            out.extend_from_slice(line.strip_suffix(b"\n").unwrap_or(line));
            out.extend_from_slice(b"\n\n");
        }
        Framing::WebSocket => {
            ws::write_frame(out, ws::OP_TEXT, line.strip_suffix(b"\n").unwrap_or(line))
        }
    }
}

/// Where a client's requests come from.
pub enum Inbound {
    /// NDJSON lines (TCP stream).
    Lines(BufReader<OwnedReadHalf>),
    /// WebSocket frames (bytes already read after the handshake go first).
    WebSocket(OwnedReadHalf, ws::Reader),
    /// Nothing is expected (SSE): bytes are discarded, end of file ends the client.
    Ignore(OwnedReadHalf),
}

/// One thing a client sent.
enum Request {
    /// The connection's read side closed.
    Closed,
    /// One request line or text message, in the caller's buffer.
    Line,
    /// A WebSocket ping: answer with this pong payload.
    Ping(Vec<u8>),
    /// A WebSocket close.
    Close,
    /// A request over [`MAX_REQUEST_BYTES`] or a protocol violation: close the client.
    Abuse(String),
}

impl Inbound {
    /// Waits for the next request. Cancel-safe: what was read before a cancellation stays
    /// in `line` (or the WebSocket reader) and the next call goes on from there.
    async fn next(&mut self, line: &mut Vec<u8>) -> Request {
        match self {
            Inbound::Lines(rd) => match read_line_limited(rd, line, MAX_REQUEST_BYTES).await {
                Ok(0) => Request::Closed,
                Ok(_) => Request::Line,
                Err(e) if e.kind() == std::io::ErrorKind::InvalidData => {
                    Request::Abuse(e.to_string())
                }
                Err(_) => Request::Closed,
            },
            Inbound::WebSocket(rd, r) => loop {
                match r.next_frame(MAX_REQUEST_BYTES) {
                    Err(e) => return Request::Abuse(e),
                    Ok(Some(f)) => match f.opcode {
                        ws::OP_TEXT | ws::OP_BINARY => {
                            line.clear();
                            line.extend_from_slice(&f.payload);
                            return Request::Line;
                        }
                        ws::OP_PING => return Request::Ping(f.payload),
                        ws::OP_CLOSE => return Request::Close,
                        _ => {} // pong: ignored
                    },
                    Ok(None) => {
                        let mut chunk = [0u8; 1024];
                        match rd.read(&mut chunk).await {
                            Ok(0) | Err(_) => return Request::Closed,
                            Ok(n) => r.feed(&chunk[..n]),
                        }
                    }
                }
            },
            Inbound::Ignore(rd) => loop {
                let mut chunk = [0u8; 512];
                match rd.read(&mut chunk).await {
                    Ok(0) | Err(_) => return Request::Closed,
                    Ok(_) => {}
                }
            },
        }
    }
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

async fn write_all_or_stop(
    wr: &mut OwnedWriteHalf,
    buf: &[u8],
    timeout: Duration,
    shutdown: &mut watch::Receiver<bool>,
) -> Result<(), WriteEnd> {
    tokio::select! {
        r = tokio::time::timeout(timeout, wr.write_all(buf)) => match r {
            Ok(Ok(())) => Ok(()),
            Ok(Err(_)) => Err(WriteEnd::Failed),
            Err(_) => Err(WriteEnd::TimedOut),
        },
        _ = shutdown.wait_for(|s| *s) => Err(WriteEnd::Stop),
    }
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
    let (rd, wr) = sock.into_split();
    let mut inbound = Inbound::Lines(BufReader::new(rd));
    let mut line: Vec<u8> = Vec::new();
    let mut decimation = 1u32;
    let mut pending: Vec<u8> = Vec::new();
    // Optional first line.
    if let Ok(r) = tokio::time::timeout(FIRST_LINE_WAIT, inbound.next(&mut line)).await {
        match r {
            Request::Closed => return Ok(()),
            Request::Line => match parse_control(&line) {
                Ok(d) => decimation = d,
                Err(e) => pending.extend_from_slice(error_line(&e).as_bytes()),
            },
            Request::Abuse(why) => {
                return abusive(wr, inbound, Framing::Lines, &why, peer).await;
            }
            Request::Ping(_) | Request::Close => {}
        }
        line.clear();
    }
    run(
        shared,
        wr,
        inbound,
        Framing::Lines,
        decimation,
        pending,
        rx,
        peer,
    )
    .await
}

/// Closes a client that broke the request limits: one `error`, a warning in the log.
/// What it keeps sending is read and discarded for at most 0.5 s or 1 MiB, so that the
/// close does not turn into a reset that would destroy the `error` line in flight.
async fn abusive(
    mut wr: OwnedWriteHalf,
    inbound: Inbound,
    framing: Framing,
    why: &str,
    peer: SocketAddr,
) -> std::io::Result<()> {
    tracing::warn!("client {peer}: {why}; closing it");
    let mut out = Vec::new();
    emit(&mut out, framing, error_line(why).as_bytes());
    if framing == Framing::WebSocket {
        ws::write_frame(&mut out, ws::OP_CLOSE, &1009u16.to_be_bytes());
    }
    let _ = tokio::time::timeout(Duration::from_millis(200), wr.write_all(&out)).await;
    let _ = wr.shutdown().await;
    let mut rd = match inbound {
        Inbound::Lines(b) => b.into_inner(),
        Inbound::WebSocket(r, _) | Inbound::Ignore(r) => r,
    };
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
    Ok(())
}

/// Serves one client until it leaves, lags past `client_timeout_s`, or the daemon stops.
/// `decimation`: its rate (200 / Hz); `pending`: NDJSON lines to send after `hello`.
#[allow(clippy::too_many_arguments)]
pub(crate) async fn run(
    shared: Arc<Shared>,
    mut wr: OwnedWriteHalf,
    mut inbound: Inbound,
    framing: Framing,
    mut decimation: u32,
    pending: Vec<u8>,
    mut rx: broadcast::Receiver<Msg>,
    peer: SocketAddr,
) -> std::io::Result<()> {
    let mut line: Vec<u8> = Vec::new();
    let mut out: Vec<u8> = Vec::with_capacity(16 * 1024);
    let mut scratch: Vec<u8> = Vec::with_capacity(256);
    let timeout = Duration::from_secs_f64(shared.opts.client_timeout_s);
    let mut shutdown = shared.shutdown.clone();
    emit(&mut out, framing, shared.hello(decimation).as_bytes());
    for l in pending.split_inclusive(|b| *b == b'\n') {
        emit(&mut out, framing, l);
    }
    let mut last_seq: Option<u64> = None;
    let mut lagged: Option<u64> = None;
    let mut closed = false;
    loop {
        if closed {
            let _ = tokio::time::timeout(Duration::from_millis(200), wr.write_all(&out)).await;
            return Ok(());
        }
        if !out.is_empty() {
            match write_all_or_stop(&mut wr, &out, timeout, &mut shutdown).await {
                Ok(()) => {
                    out.clear();
                    // A backlog (up to 64 KiB and a message) grew it: give that back, so
                    // that memory does not keep each client's worst moment (the soak's RSS
                    // rose in steps as long-lived clients met longer stalls).
                    if out.capacity() > 32 * 1024 {
                        out.shrink_to(16 * 1024);
                    }
                }
                Err(WriteEnd::Stop) => break,
                Err(WriteEnd::TimedOut) => {
                    shared.stats.clients_dropped_slow.fetch_add(1, Relaxed);
                    return Ok(());
                }
                Err(WriteEnd::Failed) => return Ok(()),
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
                                        emit(&mut out, framing, &scratch);
                                    }
                                    last_seq = Some(seq);
                                    emit(&mut out, framing, &m.bytes);
                                }
                            }
                            Kind::Hello => {
                                // A new session: its own seq numbering starts.
                                last_seq = None;
                                lagged = None;
                                emit(&mut out, framing, shared.hello(decimation).as_bytes());
                            }
                            Kind::Other => emit(&mut out, framing, &m.bytes),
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
            r = inbound.next(&mut line) => {
                match r {
                    // The client closed (for SSE and WebSocket too: a half-closed socket
                    // is a gone client).
                    Request::Closed => return Ok(()),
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
                                emit(&mut out, framing, &scratch);
                            }
                            Err(e) => emit(&mut out, framing, error_line(&e).as_bytes()),
                        }
                        line.clear();
                    }
                    Request::Ping(p) => ws::write_frame(&mut out, ws::OP_PONG, &p),
                    Request::Close => {
                        ws::write_frame(&mut out, ws::OP_CLOSE, &1000u16.to_be_bytes());
                        let _ = tokio::time::timeout(Duration::from_millis(200), wr.write_all(&out)).await;
                        return Ok(());
                    }
                    Request::Abuse(why) => {
                        // Send what is queued first, then the error.
                        let _ = tokio::time::timeout(Duration::from_millis(200), wr.write_all(&out)).await;
                        return abusive(wr, inbound, framing, &why, peer).await;
                    }
                }
            }
        }
    }
    // Shutdown: a last `bye`, best effort.
    emit(
        &mut out,
        framing,
        b"{\"type\":\"bye\",\"reason\":\"shutdown\"}\n",
    );
    if framing == Framing::WebSocket {
        ws::write_frame(&mut out, ws::OP_CLOSE, &1001u16.to_be_bytes());
    }
    let _ = tokio::time::timeout(Duration::from_millis(200), wr.write_all(&out)).await;
    let _ = wr.shutdown().await;
    Ok(())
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
        assert_eq!(parse_control(b"{\"rate_hz\": 10}"), Ok(20));
        assert!(parse_control(b"hello").is_err());
        assert!(parse_control(b"{\"rate_hz\": -1}").is_err());
    }

    #[test]
    fn framing() {
        let mut out = Vec::new();
        emit(&mut out, Framing::Sse, b"{\"a\":1}\n");
        assert_eq!(out, b"data: {\"a\":1}\n\n");
        out.clear();
        emit(&mut out, Framing::WebSocket, b"{\"a\":1}\n");
        assert_eq!(out[0], 0x81);
        assert_eq!(out[1], 7);
        assert_eq!(&out[2..], b"{\"a\":1}");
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
