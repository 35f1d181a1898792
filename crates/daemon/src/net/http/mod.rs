//! The HTTP server beside the TCP stream (`[serve] http`, docs/dashboard.md): the
//! dashboard (every asset compiled in), the stream as Server-Sent Events (`/events`) and
//! WebSocket (`/ws`), and a small JSON API (`/api/status`, `/api/session`,
//! `/api/calibration`).
//!
//! Hand-rolled HTTP/1.1 (one request per connection, `Connection: close`) on the stream's
//! tokio runtime: the request parser is a pure function ([`request::parse_request`]),
//! WebSocket is the server side of RFC 6455 ([`ws`]). No new crate.
//!
//! Security: loopback by default; a non-loopback address needs `[serve] token_file`, and
//! then every request must carry the token (`Authorization: Bearer T` or `?token=T`).
//! A request whose `Origin` is not this server (`http://` + its `Host`) is refused, and
//! without a token the `Host` must name a loopback address or the bound address (a page
//! on another site, even through DNS rebinding, cannot read the stream from a
//! clinician's browser). Request heads, header counts, bodies, connections and the time
//! a client may take to send its request are bounded; slow stream readers are dropped as
//! on TCP.

pub mod request;

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering::Relaxed};
use std::time::Duration;

use anyhow::Context as _;
use tokio::io::{AsyncReadExt as _, AsyncWriteExt as _};
use tokio::net::{TcpListener, TcpStream};

use crate::net::stream::Shared;
use crate::net::stream::client::{self, ClientSlot, Framing, Inbound};
use crate::net::ws;
use crate::sessions::Sessions;
use request::{HttpError, Limits, Request, parse_request};

/// Options of the HTTP server.
#[derive(Debug, Clone)]
pub struct HttpOptions {
    /// Listening address (`[serve] http`).
    pub addr: SocketAddr,
    /// The access token (`[serve] token_file`'s content, trimmed); required off loopback.
    pub token: Option<String>,
    /// Request bounds.
    pub limits: Limits,
    /// Most HTTP connections at once that are not streams (pages, API calls).
    pub max_connections: usize,
    /// Time a client has to send its whole request head and body, seconds.
    pub request_timeout_s: f64,
}

impl HttpOptions {
    /// Defaults for `addr`, no token.
    pub fn new(addr: SocketAddr) -> HttpOptions {
        HttpOptions {
            addr,
            token: None,
            limits: Limits::default(),
            max_connections: 64,
            request_timeout_s: 5.0,
        }
    }
}

/// The HTTP options of a daemon config (`None` when `[serve] http` is not set); reads the
/// token file.
pub fn options_from_config(c: &crate::config::Config) -> anyhow::Result<Option<HttpOptions>> {
    let Some(addr) = c.serve.http else {
        return Ok(None);
    };
    let mut o = HttpOptions::new(addr);
    o.max_connections = c.serve.max_clients.max(8) * 2;
    o.request_timeout_s = c.serve.client_timeout_s.min(5.0);
    if let Some(f) = &c.serve.token_file {
        let t = std::fs::read_to_string(f)
            .with_context(|| format!("{}: cannot read [serve] token_file", f.display()))?;
        let t = t.trim().to_string();
        anyhow::ensure!(
            t.len() >= 16 && t.bytes().all(|b| b.is_ascii_graphic()),
            "{}: [serve] token_file must hold one token of at least 16 printable characters",
            f.display()
        );
        o.token = Some(t);
    }
    Ok(Some(o))
}

/// Binds the listener; refuses a non-loopback address without a token.
pub fn bind(opts: &HttpOptions) -> anyhow::Result<std::net::TcpListener> {
    anyhow::ensure!(
        opts.addr.ip().is_loopback() || opts.token.is_some(),
        "[serve] http = {} is not loopback: set [serve] token_file (see docs/dashboard.md)",
        opts.addr
    );
    let l = std::net::TcpListener::bind(opts.addr)
        .with_context(|| format!("cannot listen on {} ([serve] http)", opts.addr))?;
    l.set_nonblocking(true)?;
    Ok(l)
}

struct Server {
    shared: Arc<Shared>,
    sessions: Option<Arc<Sessions>>,
    opts: HttpOptions,
    local: SocketAddr,
    connections: AtomicUsize,
}

/// Accepts HTTP connections until shutdown.
pub(crate) async fn serve(
    shared: Arc<Shared>,
    listener: TcpListener,
    sessions: Option<Arc<Sessions>>,
) {
    let Some(opts) = shared.opts.http.clone() else {
        return;
    };
    let local = listener.local_addr().unwrap_or(opts.addr);
    let server = Arc::new(Server {
        shared: shared.clone(),
        sessions,
        opts,
        local,
        connections: AtomicUsize::new(0),
    });
    let mut shutdown = shared.shutdown.clone();
    loop {
        tokio::select! {
            _ = shutdown.changed() => break,
            r = listener.accept() => match r {
                Ok((sock, peer)) => {
                    let n = server.connections.fetch_add(1, Relaxed);
                    if n >= server.opts.max_connections {
                        server.connections.fetch_sub(1, Relaxed);
                        tokio::spawn(async move {
                            let mut sock = sock;
                            let _ = send(&mut sock, 503, "application/json", &err_body("too many connections"), &[]).await;
                        });
                        continue;
                    }
                    let s = server.clone();
                    tokio::spawn(async move {
                        connection(&s, sock, peer).await;
                    });
                }
                Err(e) => {
                    tracing::info!("http accept: {e}");
                    tokio::time::sleep(Duration::from_millis(100)).await;
                }
            }
        }
    }
}

fn err_body(reason: &str) -> Vec<u8> {
    let mut v = serde_json::to_vec(&serde_json::json!({ "error": reason })).unwrap_or_default();
    v.push(b'\n');
    v
}

fn status_text(code: u16) -> &'static str {
    match code {
        101 => "Switching Protocols",
        200 => "OK",
        400 => "Bad Request",
        401 => "Unauthorized",
        403 => "Forbidden",
        404 => "Not Found",
        405 => "Method Not Allowed",
        408 => "Request Timeout",
        409 => "Conflict",
        413 => "Content Too Large",
        415 => "Unsupported Media Type",
        422 => "Unprocessable Content",
        426 => "Upgrade Required",
        431 => "Request Header Fields Too Large",
        500 => "Internal Server Error",
        501 => "Not Implemented",
        503 => "Service Unavailable",
        505 => "HTTP Version Not Supported",
        _ => "Status",
    }
}

const SECURITY_HEADERS: &str = "X-Content-Type-Options: nosniff\r\nReferrer-Policy: no-referrer\r\nX-Frame-Options: DENY\r\nCache-Control: no-store\r\n";

async fn send(
    sock: &mut TcpStream,
    code: u16,
    ctype: &str,
    body: &[u8],
    extra: &[(&str, &str)],
) -> std::io::Result<()> {
    let mut head = format!(
        "HTTP/1.1 {code} {}\r\nContent-Type: {ctype}\r\nContent-Length: {}\r\nConnection: close\r\n{SECURITY_HEADERS}",
        status_text(code),
        body.len()
    );
    for (k, v) in extra {
        head.push_str(&format!("{k}: {v}\r\n"));
    }
    head.push_str("\r\n");
    let mut out = head.into_bytes();
    out.extend_from_slice(body);
    tokio::time::timeout(Duration::from_secs(5), async {
        sock.write_all(&out).await?;
        sock.shutdown().await
    })
    .await
    .unwrap_or(Ok(()))
}

async fn connection(server: &Arc<Server>, mut sock: TcpStream, peer: SocketAddr) {
    // Released when a page or API call ends; a stream gives its place back as soon as it
    // takes one of `max_clients`.
    let held = Held(server.clone());
    let timeout = Duration::from_secs_f64(server.opts.request_timeout_s);
    let read = tokio::time::timeout(timeout, read_request(&mut sock, &server.opts.limits)).await;
    let (req, rest) = match read {
        Err(_) => {
            let _ = send(
                &mut sock,
                408,
                "application/json",
                &err_body("request not received in time"),
                &[],
            )
            .await;
            return;
        }
        Ok(Err(e)) => {
            if e.status != 0 {
                let _ = send(
                    &mut sock,
                    e.status,
                    "application/json",
                    &err_body(&e.reason),
                    &[],
                )
                .await;
            }
            return;
        }
        Ok(Ok(r)) => r,
    };
    if let Err(e) = check_access(server, &req) {
        let _ = send(
            &mut sock,
            e.status,
            "application/json",
            &err_body(&e.reason),
            &[],
        )
        .await;
        return;
    }
    route(server, sock, peer, req, rest, held).await;
}

/// A connection's place among `max_connections`.
struct Held(Arc<Server>);

impl Drop for Held {
    fn drop(&mut self) {
        self.0.connections.fetch_sub(1, Relaxed);
    }
}

/// Reads a request head (and its body, when it has one); returns the request and the
/// bytes after the head (the body, or a WebSocket client's first frames).
async fn read_request(
    sock: &mut TcpStream,
    limits: &Limits,
) -> Result<(Request, Vec<u8>), HttpError> {
    let mut buf = Vec::with_capacity(1024);
    let mut chunk = [0u8; 2048];
    let req = loop {
        match parse_request(&buf, limits)? {
            Some(r) => break r,
            None => {
                let n = sock.read(&mut chunk).await.map_err(|_| HttpError {
                    status: 0,
                    reason: String::new(),
                })?;
                if n == 0 {
                    return Err(HttpError {
                        status: 0,
                        reason: String::new(),
                    });
                }
                // Never hold more than the head limit plus one chunk.
                buf.extend_from_slice(&chunk[..n]);
            }
        }
    };
    let mut rest = buf.split_off(req.head_len);
    while rest.len() < req.content_length {
        let n = sock.read(&mut chunk).await.map_err(|_| HttpError {
            status: 0,
            reason: String::new(),
        })?;
        if n == 0 {
            return Err(HttpError {
                status: 400,
                reason: "body shorter than Content-Length".into(),
            });
        }
        rest.extend_from_slice(&chunk[..n]);
    }
    if req.method != "GET" {
        rest.truncate(req.content_length);
    }
    Ok((req, rest))
}

/// Constant-time equality (the token).
fn same(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

fn host_is_local(host: &str, local: &SocketAddr) -> bool {
    let name = match host.rsplit_once(':') {
        Some((h, p)) if p.bytes().all(|b| b.is_ascii_digit()) && !h.ends_with(':') => h,
        _ => host,
    };
    let name = name.trim_start_matches('[').trim_end_matches(']');
    if name.eq_ignore_ascii_case("localhost") {
        return true;
    }
    match name.parse::<std::net::IpAddr>() {
        Ok(ip) => ip.is_loopback() || ip == local.ip(),
        Err(_) => false,
    }
}

/// Token, `Host` and `Origin` checks (module doc).
fn check_access(server: &Server, req: &Request) -> Result<(), HttpError> {
    let deny = |status: u16, reason: &str| HttpError {
        status,
        reason: reason.into(),
    };
    let host = req.header("host").unwrap_or("");
    if let Some(token) = &server.opts.token {
        let given = req
            .header("authorization")
            .and_then(|v| v.strip_prefix("Bearer "))
            .map(|s| s.trim().to_string())
            .or_else(|| req.query_param("token"));
        match given {
            Some(g) if same(g.as_bytes(), token.as_bytes()) => {}
            Some(_) => return Err(deny(401, "wrong token")),
            None => {
                return Err(deny(
                    401,
                    "token required: Authorization: Bearer TOKEN or ?token=TOKEN",
                ));
            }
        }
    } else if !host_is_local(host, &server.local) {
        return Err(deny(403, "Host is not this machine's address"));
    }
    if let Some(origin) = req.header("origin") {
        let own = format!("http://{host}");
        if !origin.eq_ignore_ascii_case(&own) {
            return Err(deny(403, "cross-origin request refused"));
        }
    }
    Ok(())
}

/// The dashboard's files and the formats reference (`/docs/formats.md`), compiled into the
/// binary.
pub fn asset(path: &str) -> Option<(&'static str, &'static [u8])> {
    Some(match path {
        "/" | "/index.html" => (
            "text/html; charset=utf-8",
            include_bytes!("../../../web/index.html"),
        ),
        "/app.js" => (
            "text/javascript; charset=utf-8",
            include_bytes!("../../../web/app.js"),
        ),
        "/style.css" => (
            "text/css; charset=utf-8",
            include_bytes!("../../../web/style.css"),
        ),
        "/uPlot.iife.min.js" => (
            "text/javascript; charset=utf-8",
            include_bytes!("../../../web/uPlot.iife.min.js"),
        ),
        "/uPlot.min.css" => (
            "text/css; charset=utf-8",
            include_bytes!("../../../web/uPlot.min.css"),
        ),
        // The reference of the formats and the stream (also `imupose docs formats`).
        "/docs/formats.md" => (
            "text/markdown; charset=utf-8",
            include_bytes!("../../../../../docs/formats.md"),
        ),
        _ => return None,
    })
}

const CSP: &str = "default-src 'self'; connect-src 'self'; img-src 'self' data:; style-src 'self' 'unsafe-inline'; frame-ancestors 'none'";

async fn route(
    server: &Arc<Server>,
    mut sock: TcpStream,
    peer: SocketAddr,
    req: Request,
    rest: Vec<u8>,
    held: Held,
) {
    let json = "application/json";
    let method = req.method.as_str();
    match (method, req.path.as_str()) {
        ("GET", "/events") => {
            drop(held);
            stream(server, sock, peer, &req, rest, Framing::Sse).await
        }
        ("GET", "/ws") => {
            drop(held);
            stream(server, sock, peer, &req, rest, Framing::WebSocket).await
        }
        ("GET", "/api/status") => {
            let s = server
                .shared
                .last_status
                .lock()
                .ok()
                .and_then(|s| s.clone());
            match s {
                Some(b) => {
                    let _ = send(&mut sock, 200, json, &b, &[]).await;
                }
                None => {
                    let _ = send(
                        &mut sock,
                        503,
                        json,
                        &err_body("no status yet (first one after status_interval_s)"),
                        &[],
                    )
                    .await;
                }
            }
        }
        ("GET", "/api/session") => match &server.sessions {
            Some(s) => {
                let _ = send(&mut sock, 200, json, &s.current_json(), &[]).await;
            }
            None => {
                let _ = send(
                    &mut sock,
                    404,
                    json,
                    &err_body("no patient sessions on this server"),
                    &[],
                )
                .await;
            }
        },
        ("GET", "/api/calibration") => match &server.sessions {
            Some(s) => {
                // Reads the calibration recording: off the network thread.
                let s = s.clone();
                let body = tokio::task::spawn_blocking(move || s.calibration_json())
                    .await
                    .unwrap_or_default();
                let _ = send(&mut sock, 200, json, &body, &[]).await;
            }
            None => {
                let _ = send(
                    &mut sock,
                    404,
                    json,
                    &err_body("no patient sessions on this server"),
                    &[],
                )
                .await;
            }
        },
        ("POST", "/api/session") | ("POST", "/api/calibration") => {
            let Some(s) = server.sessions.clone() else {
                let _ = send(
                    &mut sock,
                    404,
                    json,
                    &err_body("no patient sessions on this server"),
                    &[],
                )
                .await;
                return;
            };
            let ctype = req.header("content-type").unwrap_or("");
            if !ctype
                .trim()
                .to_ascii_lowercase()
                .starts_with("application/json")
            {
                let _ = send(
                    &mut sock,
                    415,
                    json,
                    &err_body("Content-Type must be application/json"),
                    &[],
                )
                .await;
                return;
            }
            let r = if req.path == "/api/session" {
                s.start_session(&rest).await
            } else {
                s.calibration_action(&rest).await
            };
            match r {
                Ok(body) => {
                    let _ = send(&mut sock, 200, json, &body, &[]).await;
                }
                Err((code, reason)) => {
                    let _ = send(&mut sock, code, json, &err_body(&reason), &[]).await;
                }
            }
        }
        ("GET", p) => match asset(p) {
            Some((ctype, body)) => {
                let _ = send(
                    &mut sock,
                    200,
                    ctype,
                    body,
                    &[("Content-Security-Policy", CSP)],
                )
                .await;
            }
            None => {
                let _ = send(
                    &mut sock,
                    404,
                    json,
                    &err_body(&format!("no such page: {p}")),
                    &[],
                )
                .await;
            }
        },
        (_, p) => {
            let known = matches!(
                p,
                "/events" | "/ws" | "/api/status" | "/api/session" | "/api/calibration"
            ) || asset(p).is_some();
            if known {
                let _ = send(
                    &mut sock,
                    405,
                    json,
                    &err_body(&format!("method {method} not allowed on {p}")),
                    &[],
                )
                .await;
            } else {
                let _ = send(
                    &mut sock,
                    404,
                    json,
                    &err_body(&format!("no such page: {p}")),
                    &[],
                )
                .await;
            }
        }
    }
}

async fn stream(
    server: &Arc<Server>,
    mut sock: TcpStream,
    peer: SocketAddr,
    req: &Request,
    rest: Vec<u8>,
    framing: Framing,
) {
    let json = "application/json";
    let shared = &server.shared;
    let mut decimation = 1;
    if let Some(r) = req.query_param("rate_hz") {
        match r
            .trim()
            .parse::<f64>()
            .ok()
            .and_then(crate::net::stream::decimation_for)
        {
            Some(d) => decimation = d,
            None => {
                let _ = send(
                    &mut sock,
                    400,
                    json,
                    &err_body(&format!("rate_hz must be a positive number, got `{r}`")),
                    &[],
                )
                .await;
                return;
            }
        }
    }
    let mut head = String::new();
    if framing == Framing::WebSocket {
        let upgrade = req
            .header("upgrade")
            .is_some_and(|u| u.eq_ignore_ascii_case("websocket"));
        let conn_upgrade = req.header("connection").is_some_and(|c| {
            c.split(',')
                .any(|t| t.trim().eq_ignore_ascii_case("upgrade"))
        });
        let Some(key) = req.header("sec-websocket-key") else {
            let _ = send(
                &mut sock,
                426,
                json,
                &err_body("WebSocket upgrade required (Upgrade: websocket, Sec-WebSocket-Key)"),
                &[("Upgrade", "websocket")],
            )
            .await;
            return;
        };
        if !upgrade || !conn_upgrade {
            let _ = send(
                &mut sock,
                426,
                json,
                &err_body("WebSocket upgrade required (Upgrade: websocket)"),
                &[("Upgrade", "websocket")],
            )
            .await;
            return;
        }
        if req.header("sec-websocket-version") != Some("13") {
            let _ = send(
                &mut sock,
                426,
                json,
                &err_body("Sec-WebSocket-Version must be 13"),
                &[("Sec-WebSocket-Version", "13")],
            )
            .await;
            return;
        }
        head = format!(
            "HTTP/1.1 101 Switching Protocols\r\nUpgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Accept: {}\r\n\r\n",
            ws::accept_key(key)
        );
    }
    let Some(slot) = ClientSlot::take(shared) else {
        let m = format!(
            "too many clients (max_clients = {})",
            shared.opts.max_clients
        );
        let _ = send(&mut sock, 503, json, &err_body(&m), &[]).await;
        return;
    };
    if framing == Framing::Sse {
        head = format!(
            "HTTP/1.1 200 OK\r\nContent-Type: text/event-stream\r\nConnection: close\r\n{SECURITY_HEADERS}\r\n"
        );
    }
    let _ = sock.set_nodelay(true);
    if let Some(n) = shared.opts.send_buffer_bytes {
        let _ = socket2::SockRef::from(&sock).set_send_buffer_size(n);
    }
    let rx = shared.tx.subscribe();
    let (rd, mut wr) = sock.into_split();
    if !matches!(
        tokio::time::timeout(Duration::from_secs(5), wr.write_all(head.as_bytes())).await,
        Ok(Ok(()))
    ) {
        return;
    }
    let inbound = match framing {
        Framing::WebSocket => Inbound::WebSocket(rd, ws::Reader::new(&rest)),
        _ => Inbound::Ignore(rd),
    };
    if let Err(e) = client::run(
        shared.clone(),
        wr,
        inbound,
        framing,
        decimation,
        Vec::new(),
        rx,
        peer,
    )
    .await
    {
        tracing::info!("http client {peer}: {e}");
    }
    drop(slot);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hosts() {
        let l: SocketAddr = "127.0.0.1:7601".parse().unwrap();
        assert!(host_is_local("127.0.0.1:7601", &l));
        assert!(host_is_local("localhost:7601", &l));
        assert!(host_is_local("[::1]:7601", &l));
        assert!(!host_is_local("evil.example:7601", &l));
        assert!(!host_is_local("", &l));
        let l: SocketAddr = "192.0.2.5:80".parse().unwrap();
        assert!(host_is_local("192.0.2.5", &l));
        assert!(same(b"abc", b"abc"));
        assert!(!same(b"abc", b"abd"));
        assert!(!same(b"abc", b"ab"));
    }

    #[test]
    fn every_asset_is_compiled_in() {
        for p in [
            "/",
            "/app.js",
            "/style.css",
            "/uPlot.iife.min.js",
            "/uPlot.min.css",
            "/docs/formats.md",
        ] {
            let (_, b) = asset(p).unwrap();
            assert!(b.len() > 100, "{p}");
        }
        assert!(asset("/../Cargo.toml").is_none());
    }
}
