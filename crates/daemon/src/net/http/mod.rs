//! The HTTP server beside the TCP stream (`[serve] http`, docs/dashboard.md): the
//! dashboard (every asset compiled in), the stream as Server-Sent Events (`/events`) and
//! WebSocket (`/ws`), and a small JSON API (`/api/status`, `/api/session`,
//! `/api/calibration`, and the archive's `/api/patients…` and `/api/sessions/…`:
//! the `archive` module).
//!
//! HTTP/1.1 with keep-alive on hyper (its connection builder bounds the request head's
//! size and header count and the time a client may take to send a head; the accept loop
//! here bounds the connections), routed by axum (a router, a body-size layer from
//! tower-http, and one middleware for the access checks), on the stream's tokio runtime.
//! WebSocket is tokio-tungstenite over hyper's upgrade ([`crate::net::ws`]).
//!
//! Security: loopback by default. With `[serve] tls_cert` and `tls_key` the server speaks
//! HTTPS only (rustls, [`crate::net::tls`]; a plain-text request gets a one-line 400 that
//! says so). A non-loopback address needs tokens (`[serve] token_file` or `tokens_file`)
//! and TLS, or `plaintext_lan = true` (warned about at every start); with tokens every
//! request must carry one (`Authorization: Bearer T` or `?token=T`), failed ones are
//! limited per address ([`crate::net::auth`]: 401, then 429 with `Retry-After`), and the
//! log names the token of each stream opened and each session change (with the client's
//! address and the session id, never the patient's).
//! A request whose `Origin` is not this server (`http://` or `https://` + its `Host`) is
//! refused, and without a token the `Host` must name a loopback address or the bound
//! address (a page on another site, even through DNS rebinding, cannot read the stream
//! from a clinician's browser). Request heads, header counts, bodies, connections and the
//! time a client may take to send its request are bounded; slow stream readers are
//! dropped as on TCP.

use std::convert::Infallible;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicUsize, Ordering::Relaxed};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::Context as _;
use axum::Router;
use axum::body::Body;
use axum::extract::{Request, State};
use axum::http::{HeaderMap, HeaderName, HeaderValue, StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::Response;
use axum::routing::get;
use bytes::Bytes;
use http_body_util::BodyExt as _;
use hyper_util::rt::{TokioIo, TokioTimer};
use tokio::io::AsyncWriteExt as _;
use tokio::net::TcpListener;
use tokio::sync::{Notify, mpsc};
use tower::ServiceExt as _;
use tower_http::limit::RequestBodyLimitLayer;

use crate::net::Security;
use crate::net::auth::Auth;
use crate::net::stream::Shared;
use crate::net::stream::client::{self, ClientSlot, Ended, Transport};
use crate::net::ws;
use crate::sessions::Sessions;

mod archive;

/// Bounds on what a client may send.
#[derive(Clone, Copy, Debug)]
pub struct Limits {
    /// Request line plus headers, bytes (hyper answers 431 beyond).
    pub max_head: usize,
    /// Header fields (hyper answers 431 beyond).
    pub max_headers: usize,
    /// Body (`Content-Length`), bytes (413 beyond, before the body is read).
    pub max_body: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_head: 8 * 1024,
            max_headers: 32,
            max_body: 64 * 1024,
        }
    }
}

/// Options of the HTTP server.
#[derive(Debug, Clone)]
pub struct HttpOptions {
    /// Listening address (`[serve] http`). Tokens and TLS are the stream's
    /// ([`crate::net::StreamOptions::security`]).
    pub addr: SocketAddr,
    /// Request bounds.
    pub limits: Limits,
    /// Most HTTP connections at once that are not streams (pages, API calls, idle
    /// keep-alive connections).
    pub max_connections: usize,
    /// Time a client has to send a request head (and, separately, its body), seconds; an
    /// idle keep-alive connection is closed after it too.
    pub request_timeout_s: f64,
}

impl HttpOptions {
    /// Defaults for `addr`.
    pub fn new(addr: SocketAddr) -> HttpOptions {
        HttpOptions {
            addr,
            limits: Limits::default(),
            max_connections: 64,
            request_timeout_s: 5.0,
        }
    }
}

/// The HTTP options of a daemon config (`None` when `[serve] http` is not set). A
/// non-loopback address without TLS (`plaintext_lan`) is warned about here, at every start.
pub fn options_from_config(c: &crate::config::Config) -> anyhow::Result<Option<HttpOptions>> {
    let Some(addr) = c.serve.http else {
        return Ok(None);
    };
    let mut o = HttpOptions::new(addr);
    o.max_connections = c.serve.max_clients.max(8) * 2;
    o.request_timeout_s = c.serve.client_timeout_s.min(5.0);
    if !addr.ip().is_loopback() && c.serve.tls_cert.is_none() {
        tracing::warn!(
            "[serve] http = {addr} without TLS (plaintext_lan = true): tokens and patient data cross the network in clear text; set [serve] tls_cert and tls_key (`imupose init --tls`)"
        );
    }
    Ok(Some(o))
}

/// Binds the listener; refuses a non-loopback address without a token, or without TLS
/// unless `plaintext_lan`.
pub fn bind(opts: &HttpOptions, sec: &Security) -> anyhow::Result<std::net::TcpListener> {
    if !opts.addr.ip().is_loopback() {
        anyhow::ensure!(
            sec.tokens.is_some(),
            "[serve] http = {} is not loopback: set [serve] token_file or tokens_file (see docs/dashboard.md)",
            opts.addr
        );
        anyhow::ensure!(
            sec.tls.is_some() || sec.plaintext_lan,
            "[serve] http = {} is not loopback: set [serve] tls_cert and tls_key, or plaintext_lan = true (see docs/dashboard.md)",
            opts.addr
        );
    }
    let l = std::net::TcpListener::bind(opts.addr)
        .with_context(|| format!("cannot listen on {} ([serve] http)", opts.addr))?;
    l.set_nonblocking(true)?;
    Ok(l)
}

/// What the handlers share.
pub(crate) struct Server {
    shared: Arc<Shared>,
    sessions: Option<Arc<Sessions>>,
    opts: HttpOptions,
    local: SocketAddr,
    /// Connections holding one of `max_connections`.
    connections: AtomicUsize,
    /// Connection tasks running (streams included), for the shutdown's wait.
    live: AtomicUsize,
}

/// A connection's place among `max_connections`.
struct Held(Arc<Server>);

impl Held {
    fn take(server: &Arc<Server>) -> Option<Held> {
        let max = server.opts.max_connections;
        server
            .connections
            .fetch_update(Relaxed, Relaxed, |n| (n < max).then_some(n + 1))
            .ok()?;
        Some(Held(server.clone()))
    }
}

impl Drop for Held {
    fn drop(&mut self) {
        self.0.connections.fetch_sub(1, Relaxed);
    }
}

/// Counts a running connection task in `Server::live`.
struct Live(Arc<Server>);

impl Drop for Live {
    fn drop(&mut self) {
        self.0.live.fetch_sub(1, Relaxed);
    }
}

/// One connection, in the extensions of each of its requests: the peer, its place among
/// `max_connections` (a stream gives it back as soon as it takes one of `max_clients`),
/// and the switch that closes it (a slow SSE reader, whose socket hyper waits on).
pub(crate) struct Conn {
    peer: SocketAddr,
    held: Mutex<Option<Held>>,
    abort: Notify,
}

impl Conn {
    fn release_place(&self) {
        if let Ok(mut h) = self.held.lock() {
            h.take();
        }
    }
}

/// Accepts HTTP connections until shutdown, then gives open ones up to 300 ms to finish
/// (streams send their `bye`).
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
        live: AtomicUsize::new(0),
    });
    let app = router(server.clone());
    let mut shutdown = shared.shutdown.clone();
    loop {
        tokio::select! {
            _ = shutdown.changed() => break,
            r = listener.accept() => match r {
                Ok((sock, peer)) => {
                    let _ = sock.set_nodelay(true);
                    if let Some(n) = shared.opts.send_buffer_bytes {
                        let _ = socket2::SockRef::from(&sock).set_send_buffer_size(n);
                    }
                    server.live.fetch_add(1, Relaxed);
                    let live = Live(server.clone());
                    let held = Held::take(&server);
                    match shared.opts.security.tls.clone() {
                        None => {
                            tokio::spawn(connection(live, app.clone(), sock, peer, held));
                        }
                        Some(tls) => {
                            let app = app.clone();
                            let timeout = Duration::from_secs_f64(server.opts.request_timeout_s);
                            tokio::spawn(async move {
                                if let Some(s) = tls_handshake(&tls, sock, peer, timeout).await {
                                    connection(live, app, s, peer, held).await;
                                }
                            });
                        }
                    }
                }
                Err(e) => {
                    tracing::info!("http accept: {e}");
                    tokio::time::sleep(Duration::from_millis(100)).await;
                }
            }
        }
    }
    let deadline = tokio::time::Instant::now() + Duration::from_millis(300);
    while server.live.load(Relaxed) > 0 && tokio::time::Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}

/// The TLS handshake of an HTTPS connection (within `timeout`); a client that speaks
/// plain HTTP gets a 400 saying to use `https://`.
async fn tls_handshake(
    tls: &crate::net::tls::Tls,
    mut sock: tokio::net::TcpStream,
    peer: SocketAddr,
    timeout: Duration,
) -> Option<tokio_rustls::server::TlsStream<tokio::net::TcpStream>> {
    if let Ok(true) = tokio::time::timeout(timeout, crate::net::tls::plain_text_client(&sock)).await
    {
        let body = err_body("this server speaks HTTPS only: use https://");
        let mut r = format!(
            "HTTP/1.1 400 Bad Request\r\ncontent-type: application/json\r\ncontent-length: {}\r\nconnection: close\r\n\r\n",
            body.len()
        )
        .into_bytes();
        r.extend_from_slice(&body);
        let _ = tokio::time::timeout(Duration::from_secs(1), async {
            sock.write_all(&r).await?;
            sock.shutdown().await
        })
        .await;
        return None;
    }
    match tokio::time::timeout(timeout, tls.http_acceptor().accept(sock)).await {
        Ok(Ok(s)) => Some(s),
        Ok(Err(e)) => {
            tracing::info!("http client {peer}: TLS handshake failed: {e}");
            None
        }
        Err(_) => {
            tracing::info!("http client {peer}: no TLS handshake in time");
            None
        }
    }
}

/// Serves one HTTP connection on `io` as the daemon serves each of its own, on a server
/// with no stream data yet and no patient sessions (loopback, default limits, no token,
/// `max_clients` 4), until the connection ends or `shutdown` turns true. What the fuzz
/// target `http_request` drives with arbitrary bytes (hyper's parser, the router, the
/// checks, the handlers, the WebSocket upgrade). Call it inside a tokio runtime.
pub async fn serve_io<I>(io: I, shutdown: tokio::sync::watch::Receiver<bool>)
where
    I: tokio::io::AsyncRead + tokio::io::AsyncWrite + Unpin + Send + 'static,
{
    let addr = SocketAddr::from(([127, 0, 0, 1], 7601));
    let mut opts =
        crate::net::StreamOptions::new(SocketAddr::from(([127, 0, 0, 1], 7600)), "right");
    opts.max_clients = 4;
    opts.http = Some(HttpOptions::new(addr));
    let shared = Arc::new(Shared {
        access: crate::net::auth::Access::new(None),
        opts,
        stats: Arc::new(crate::stats::Stats::new()),
        tx: tokio::sync::broadcast::channel(16).0,
        shutdown,
        last_status: Mutex::new(None),
        hello_info: Arc::new(Mutex::new(crate::publish::HelloInfo {
            leg: "right".into(),
            session: None,
        })),
    });
    let Some(opts) = shared.opts.http.clone() else {
        return;
    };
    let server = Arc::new(Server {
        shared,
        sessions: None,
        opts,
        local: addr,
        connections: AtomicUsize::new(0),
        live: AtomicUsize::new(1),
    });
    let held = Held::take(&server);
    connection(Live(server.clone()), router(server), io, addr, held).await;
}

/// The answer to a head not received within `request_timeout_s` (hyper closes such a
/// connection without one). Written as bytes: hyper has no response to give for a
/// request it never parsed.
fn request_timeout_response() -> Vec<u8> {
    let body = err_body("request not received in time");
    let mut r = format!(
        "HTTP/1.1 408 Request Timeout\r\ncontent-type: application/json\r\ncontent-length: {}\r\nconnection: close\r\n\r\n",
        body.len()
    )
    .into_bytes();
    r.extend_from_slice(&body);
    r
}

/// Serves one connection with hyper: keep-alive, the head's limits and timeout; beyond
/// `max_connections` every request is answered 503 and the connection closed.
async fn connection<I>(live: Live, app: Router, sock: I, peer: SocketAddr, held: Option<Held>)
where
    I: tokio::io::AsyncRead + tokio::io::AsyncWrite + Unpin + Send + 'static,
{
    let server = live.0.clone();
    let over = held.is_none();
    let conn = Arc::new(Conn {
        peer,
        held: Mutex::new(held),
        abort: Notify::new(),
    });
    let ctl = conn.clone();
    let service =
        hyper::service::service_fn(move |mut req: hyper::Request<hyper::body::Incoming>| {
            let app = app.clone();
            let ctl = ctl.clone();
            async move {
                if over {
                    return Ok::<_, Infallible>(error(
                        StatusCode::SERVICE_UNAVAILABLE,
                        "too many connections",
                    ));
                }
                req.extensions_mut().insert(ctl);
                app.oneshot(req.map(Body::new)).await
            }
        });
    let timeout = Duration::from_secs_f64(server.opts.request_timeout_s);
    let mut builder = hyper::server::conn::http1::Builder::new();
    builder
        .timer(TokioTimer::new())
        .header_read_timeout(timeout)
        .max_headers(server.opts.limits.max_headers)
        .max_header_size(server.opts.limits.max_head)
        .keep_alive(!over);
    let mut http = builder
        .serve_connection(TokioIo::new(sock), service)
        .with_upgrades();
    let mut shutdown = server.shared.shutdown.clone();
    let r = tokio::select! {
        r = &mut http => r,
        _ = conn.abort.notified() => return,
        _ = async { let _ = shutdown.wait_for(|s| *s).await; } => {
            // Finish the request in flight (a stream ends with its `bye`), then close.
            std::pin::Pin::new(&mut http).graceful_shutdown();
            match tokio::time::timeout(Duration::from_millis(300), &mut http).await {
                Ok(r) => r,
                Err(_) => return,
            }
        }
    };
    if let Err(e) = r
        && e.is_timeout()
        && let Some(parts) = http.into_parts()
        && !parts.read_buf.is_empty()
    {
        // Part of a head arrived, not all of it in time.
        let mut io = parts.io.into_inner();
        let _ = tokio::time::timeout(Duration::from_secs(1), async {
            io.write_all(&request_timeout_response()).await?;
            io.shutdown().await
        })
        .await;
    }
}

fn err_body(reason: &str) -> Vec<u8> {
    let mut v = serde_json::to_vec(&serde_json::json!({ "error": reason })).unwrap_or_default();
    v.push(b'\n');
    v
}

const JSON: &str = "application/json";

/// A response with `body`.
fn respond(code: StatusCode, ctype: &'static str, body: impl Into<Body>) -> Response {
    let mut r = Response::new(body.into());
    *r.status_mut() = code;
    r.headers_mut()
        .insert(header::CONTENT_TYPE, HeaderValue::from_static(ctype));
    secure(r.headers_mut());
    r
}

/// `{"error": reason}` with `code`.
fn error(code: StatusCode, reason: &str) -> Response {
    respond(code, JSON, err_body(reason))
}

/// The headers every response carries.
fn secure(h: &mut HeaderMap) {
    for (k, v) in [
        ("x-content-type-options", "nosniff"),
        ("referrer-policy", "no-referrer"),
        ("x-frame-options", "DENY"),
        ("cache-control", "no-store"),
    ] {
        h.insert(HeaderName::from_static(k), HeaderValue::from_static(v));
    }
}

/// Every route, the access checks and the body limit.
fn router(server: Arc<Server>) -> Router {
    let max_body = server.opts.limits.max_body;
    let mut r = Router::new()
        .route("/events", get(events))
        .route("/ws", get(websocket))
        .route("/api/status", get(status))
        .route("/api/session", get(session_get).post(session_post))
        .route(
            "/api/calibration",
            get(calibration_get).post(calibration_post),
        );
    r = archive::routes(r);
    for p in ASSETS {
        r = match p {
            "/" | "/index.html" => r.route(p, get(page)),
            _ => r.route(p, get(move || async move { asset_response(p) })),
        };
    }
    r.fallback(not_found)
        .method_not_allowed_fallback(not_allowed)
        .layer(middleware::from_fn_with_state(server.clone(), access))
        .layer(RequestBodyLimitLayer::new(max_body))
        .layer(middleware::map_response(move |r: Response| async move {
            json_errors(r, max_body)
        }))
        .with_state(server)
}

/// The body-limit layer's 413 as this server's other errors: JSON, one line.
fn json_errors(r: Response, max_body: usize) -> Response {
    if r.status() == StatusCode::PAYLOAD_TOO_LARGE
        && r.headers().get(header::CONTENT_TYPE).map(|v| v.as_bytes()) != Some(JSON.as_bytes())
    {
        return error(
            StatusCode::PAYLOAD_TOO_LARGE,
            &format!("body over {max_body} bytes"),
        );
    }
    r
}

async fn not_found(req: Request) -> Response {
    error(
        StatusCode::NOT_FOUND,
        &format!("no such page: {}", req.uri().path()),
    )
}

async fn not_allowed(req: Request) -> Response {
    error(
        StatusCode::METHOD_NOT_ALLOWED,
        &format!(
            "method {} not allowed on {}",
            req.method(),
            req.uri().path()
        ),
    )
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

/// The first value of query parameter `name`, percent-decoded (`+` is a space).
fn query_param(req: &Request, name: &str) -> Option<String> {
    let q = req.uri().query()?;
    form_urlencoded::parse(q.as_bytes())
        .find(|(k, _)| k == name)
        .map(|(_, v)| v.into_owned())
}

fn header_str<'a>(req: &'a Request, name: &str) -> Option<&'a str> {
    req.headers().get(name).and_then(|v| v.to_str().ok())
}

/// The middleware before every route: no chunked bodies, an origin-form target, then the
/// token, `Host` and `Origin` checks (module doc).
async fn access(State(server): State<Arc<Server>>, mut req: Request, next: Next) -> Response {
    if req.headers().contains_key(header::TRANSFER_ENCODING) {
        return error(
            StatusCode::NOT_IMPLEMENTED,
            "Transfer-Encoding is not supported; send Content-Length",
        );
    }
    if req.uri().authority().is_some() || !req.uri().path().starts_with('/') {
        return error(
            StatusCode::BAD_REQUEST,
            "request target must be an absolute path",
        );
    }
    let host = header_str(&req, "host").unwrap_or("").to_string();
    if server.shared.access.tokens.is_some() {
        let given = header_str(&req, "authorization")
            .and_then(|v| v.strip_prefix("Bearer "))
            .map(|s| s.trim().to_string())
            .or_else(|| query_param(&req, "token"));
        let peer = req
            .extensions()
            .get::<Arc<Conn>>()
            .map_or(server.local, |c| c.peer);
        match server
            .shared
            .access
            .authenticate(peer.ip(), given.as_deref(), "http")
        {
            Auth::Ok(name) => {
                req.extensions_mut().insert(Who(name));
            }
            Auth::Wrong => return error(StatusCode::UNAUTHORIZED, "wrong token"),
            Auth::Missing => {
                return error(
                    StatusCode::UNAUTHORIZED,
                    "token required: Authorization: Bearer TOKEN or ?token=TOKEN",
                );
            }
            Auth::Limited(w) => {
                let secs = w.as_secs_f64().ceil().max(1.0) as u64;
                let mut r = error(
                    StatusCode::TOO_MANY_REQUESTS,
                    &format!("too many wrong tokens from this address: retry in {secs} s"),
                );
                r.headers_mut()
                    .insert(header::RETRY_AFTER, HeaderValue::from(secs));
                return r;
            }
        }
    } else if !host_is_local(&host, &server.local) {
        return error(StatusCode::FORBIDDEN, "Host is not this machine's address");
    }
    if let Some(origin) = header_str(&req, "origin") {
        let scheme = if server.shared.opts.security.tls.is_some() {
            "https"
        } else {
            "http"
        };
        let own = format!("{scheme}://{host}");
        if !origin.eq_ignore_ascii_case(&own) {
            return error(StatusCode::FORBIDDEN, "cross-origin request refused");
        }
    }
    next.run(req).await
}

/// The name of the token a request carried (in its extensions, after [`access`]).
#[derive(Clone, Debug)]
struct Who(String);

/// `client ADDR (token `NAME`)` for the log: who sent `req`.
fn who(req: &Request) -> String {
    let peer = req
        .extensions()
        .get::<Arc<Conn>>()
        .map(|c| c.peer.to_string())
        .unwrap_or_default();
    match req.extensions().get::<Who>() {
        Some(Who(n)) if !n.is_empty() => format!("client {peer} (token `{n}`)"),
        _ => format!("client {peer}"),
    }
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

/// The paths of [`asset`].
const ASSETS: [&str; 7] = [
    "/",
    "/index.html",
    "/app.js",
    "/style.css",
    "/uPlot.iife.min.js",
    "/uPlot.min.css",
    "/docs/formats.md",
];

fn asset_response(path: &str) -> Response {
    match asset(path) {
        Some((ctype, body)) => {
            let mut r = respond(StatusCode::OK, ctype, Bytes::from_static(body));
            r.headers_mut().insert(
                header::CONTENT_SECURITY_POLICY,
                HeaderValue::from_static(CSP),
            );
            r
        }
        None => error(StatusCode::NOT_FOUND, &format!("no such page: {path}")),
    }
}

/// The dashboard's page. Opened with `?token=T` (the way a browser gives the token: it
/// cannot send a header), the page's own files are linked with the same `?token=T`, or
/// the browser could not load them (with tokens every route needs one). The token,
/// percent-encoded, is no more exposed than in the page's address (responses carry
/// `Cache-Control: no-store`).
async fn page(State(server): State<Arc<Server>>, req: Request) -> Response {
    let path = req.uri().path();
    let token = match server.shared.access.tokens {
        Some(_) => query_param(&req, "token"),
        None => None,
    };
    let (Some(token), Some((ctype, body))) = (token, asset(path)) else {
        return asset_response(path);
    };
    let q: String = form_urlencoded::byte_serialize(token.as_bytes()).collect();
    let mut html = String::from_utf8_lossy(body).into_owned();
    for a in ASSETS.iter().filter_map(|a| a.strip_prefix('/')) {
        if !a.is_empty() && a != "index.html" {
            html = html.replace(&format!("=\"{a}\""), &format!("=\"{a}?token={q}\""));
        }
    }
    let mut r = respond(StatusCode::OK, ctype, html);
    r.headers_mut().insert(
        header::CONTENT_SECURITY_POLICY,
        HeaderValue::from_static(CSP),
    );
    r
}

async fn status(State(server): State<Arc<Server>>) -> Response {
    let s = server
        .shared
        .last_status
        .lock()
        .ok()
        .and_then(|s| s.clone());
    match s {
        Some(b) => respond(StatusCode::OK, JSON, b),
        None => error(
            StatusCode::SERVICE_UNAVAILABLE,
            "no status yet (first one after status_interval_s)",
        ),
    }
}

fn no_sessions() -> Response {
    error(StatusCode::NOT_FOUND, "no patient sessions on this server")
}

async fn session_get(State(server): State<Arc<Server>>) -> Response {
    match &server.sessions {
        Some(s) => respond(StatusCode::OK, JSON, s.current_json()),
        None => no_sessions(),
    }
}

async fn calibration_get(State(server): State<Arc<Server>>) -> Response {
    match &server.sessions {
        Some(s) => {
            // Reads the calibration recording: off the network thread.
            let s = s.clone();
            let body = tokio::task::spawn_blocking(move || s.calibration_json())
                .await
                .unwrap_or_default();
            respond(StatusCode::OK, JSON, body)
        }
        None => no_sessions(),
    }
}

/// A POST's JSON body: 415 for another type, 413 over the limit (the body-limit layer
/// refused a larger `Content-Length` already), 408 when it does not arrive within
/// `request_timeout_s`.
async fn json_body(server: &Server, req: Request) -> Result<Bytes, Response> {
    let ctype = header_str(&req, "content-type").unwrap_or("");
    if !ctype
        .trim()
        .to_ascii_lowercase()
        .starts_with("application/json")
    {
        return Err(error(
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            "Content-Type must be application/json",
        ));
    }
    let timeout = Duration::from_secs_f64(server.opts.request_timeout_s);
    match tokio::time::timeout(timeout, req.into_body().collect()).await {
        Err(_) => Err(error(
            StatusCode::REQUEST_TIMEOUT,
            "request not received in time",
        )),
        Ok(Err(_)) => Err(error(
            StatusCode::PAYLOAD_TOO_LARGE,
            &format!("body over {} bytes", server.opts.limits.max_body),
        )),
        Ok(Ok(b)) => Ok(b.to_bytes()),
    }
}

fn answer(r: Result<Vec<u8>, (u16, String)>) -> Response {
    match r {
        Ok(body) => respond(StatusCode::OK, JSON, body),
        Err((code, reason)) => error(
            StatusCode::from_u16(code).unwrap_or(StatusCode::INTERNAL_SERVER_ERROR),
            &reason,
        ),
    }
}

async fn session_post(State(server): State<Arc<Server>>, req: Request) -> Response {
    let Some(s) = server.sessions.clone() else {
        return no_sessions();
    };
    let by = who(&req);
    match json_body(&server, req).await {
        Ok(body) => {
            let r = s.start_session(&body).await;
            match &r {
                Ok(b) => {
                    let id = serde_json::from_slice::<serde_json::Value>(b)
                        .ok()
                        .and_then(|v| v["id"].as_str().map(String::from))
                        .unwrap_or_default();
                    tracing::info!("session {id} started through the API by {by}");
                }
                Err((code, why)) => {
                    tracing::info!("session start by {by} refused ({code}): {why}")
                }
            }
            answer(r)
        }
        Err(r) => r,
    }
}

async fn calibration_post(State(server): State<Arc<Server>>, req: Request) -> Response {
    let Some(s) = server.sessions.clone() else {
        return no_sessions();
    };
    let by = who(&req);
    match json_body(&server, req).await {
        Ok(body) => {
            let action = serde_json::from_slice::<serde_json::Value>(&body)
                .ok()
                .and_then(|v| v["action"].as_str().map(String::from))
                .unwrap_or_default();
            let r = s.calibration_action(&body).await;
            let session = serde_json::from_slice::<serde_json::Value>(&s.current_json())
                .ok()
                .and_then(|v| v["id"].as_str().map(String::from))
                .unwrap_or_default();
            match &r {
                Ok(_) => tracing::info!(
                    "calibration `{action}` in session {session} through the API by {by}"
                ),
                Err((code, why)) => tracing::info!(
                    "calibration `{action}` in session {session} by {by} refused ({code}): {why}"
                ),
            }
            answer(r)
        }
        Err(r) => r,
    }
}

/// `?rate_hz=` of a stream request: its decimation (1 without one), or the 400.
fn stream_decimation(req: &Request) -> Result<u32, Response> {
    let Some(r) = query_param(req, "rate_hz") else {
        return Ok(1);
    };
    r.trim()
        .parse::<f64>()
        .ok()
        .and_then(crate::net::stream::decimation_for)
        .ok_or_else(|| {
            error(
                StatusCode::BAD_REQUEST,
                &format!("rate_hz must be a positive number, got `{r}`"),
            )
        })
}

fn too_many_clients(server: &Server) -> Response {
    error(
        StatusCode::SERVICE_UNAVAILABLE,
        &format!(
            "too many clients (max_clients = {})",
            server.shared.opts.max_clients
        ),
    )
}

/// `GET /events`: the stream as Server-Sent Events, in the chunks of a response body
/// that never ends (until the daemon stops or the client leaves).
async fn events(State(server): State<Arc<Server>>, req: Request) -> Response {
    let decimation = match stream_decimation(&req) {
        Ok(d) => d,
        Err(r) => return r,
    };
    let Some(conn) = req.extensions().get::<Arc<Conn>>().cloned() else {
        return error(StatusCode::INTERNAL_SERVER_ERROR, "no connection");
    };
    let Some(slot) = ClientSlot::take(&server.shared) else {
        return too_many_clients(&server);
    };
    if server.shared.access.tokens.is_some() {
        tracing::info!("event stream opened by {}", who(&req));
    }
    conn.release_place();
    let (tx, rx) = mpsc::channel::<Bytes>(2);
    let shared = server.shared.clone();
    let sub = shared.tx.subscribe();
    tokio::spawn(async move {
        let peer = conn.peer;
        match client::run(
            shared,
            Transport::Sse(tx),
            decimation,
            Vec::new(),
            sub,
            peer,
        )
        .await
        {
            // hyper waits for the socket to accept bytes: close the connection instead.
            Ok(Ended::Slow) => conn.abort.notify_one(),
            Ok(_) => {}
            Err(e) => tracing::info!("http client {peer}: {e}"),
        }
        drop(slot);
    });
    let body = futures_util::stream::unfold(rx, |mut rx| async move {
        rx.recv().await.map(|b| (Ok::<_, Infallible>(b), rx))
    });
    respond(StatusCode::OK, "text/event-stream", Body::from_stream(body))
}

/// `GET /ws`: the stream on a WebSocket (426 unless the request is a valid upgrade).
async fn websocket(State(server): State<Arc<Server>>, mut req: Request) -> Response {
    let decimation = match stream_decimation(&req) {
        Ok(d) => d,
        Err(r) => return r,
    };
    let accept = match ws::check_upgrade(req.headers()) {
        Ok(a) => a,
        Err(no) => {
            let mut r = error(StatusCode::UPGRADE_REQUIRED, no.reason);
            r.headers_mut().insert(
                HeaderName::from_static(if no.header.0 == "Upgrade" {
                    "upgrade"
                } else {
                    "sec-websocket-version"
                }),
                HeaderValue::from_static(no.header.1),
            );
            return r;
        }
    };
    let Some(conn) = req.extensions().get::<Arc<Conn>>().cloned() else {
        return error(StatusCode::INTERNAL_SERVER_ERROR, "no connection");
    };
    let Some(slot) = ClientSlot::take(&server.shared) else {
        return too_many_clients(&server);
    };
    if server.shared.access.tokens.is_some() {
        tracing::info!("WebSocket stream opened by {}", who(&req));
    }
    conn.release_place();
    let upgrade = hyper::upgrade::on(&mut req);
    let shared = server.shared.clone();
    let sub = shared.tx.subscribe();
    tokio::spawn(async move {
        let peer = conn.peer;
        drop(conn);
        let io = match upgrade.await {
            Ok(io) => io,
            Err(e) => {
                tracing::info!("http client {peer}: upgrade: {e}");
                return;
            }
        };
        let ws = ws::server(io, client::MAX_REQUEST_BYTES).await;
        if let Err(e) = client::run(
            shared,
            Transport::Ws(Box::new(ws)),
            decimation,
            Vec::new(),
            sub,
            peer,
        )
        .await
        {
            tracing::info!("http client {peer}: {e}");
        }
        drop(slot);
    });
    let mut r = Response::new(Body::empty());
    *r.status_mut() = StatusCode::SWITCHING_PROTOCOLS;
    let h = r.headers_mut();
    h.insert(header::UPGRADE, HeaderValue::from_static("websocket"));
    h.insert(header::CONNECTION, HeaderValue::from_static("Upgrade"));
    if let Ok(v) = HeaderValue::from_str(&accept) {
        h.insert(header::SEC_WEBSOCKET_ACCEPT, v);
    }
    r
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
        use crate::net::auth::same;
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
