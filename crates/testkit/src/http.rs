//! Helpers for the HTTP, SSE, WebSocket and browser tests: a daemon with `[serve] http`,
//! a raw HTTP/1.1 client, an SSE reader and a WebSocket client.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::Path;
use std::time::{Duration, Instant};

use crate::daemon::{DaemonProc, write_replay_config};

/// A daemon on the demo replay (real time, looping) with the HTTP server on an ephemeral
/// loopback port. `serve_extra`: more `[serve]` keys; `extra`: more top-level TOML.
pub struct WebDaemon {
    /// The process (its `addr` is the TCP stream's).
    pub proc: DaemonProc,
    /// The HTTP server's address.
    pub http: SocketAddr,
}

impl WebDaemon {
    /// Writes the config into `dir` and starts the daemon.
    pub fn start(dir: &Path, serve_extra: &str, extra: &str) -> WebDaemon {
        let cfg = write_replay_config(
            dir,
            true,
            true,
            &format!(
                "{extra}\n[serve]\ntcp = \"127.0.0.1:0\"\nhttp = \"127.0.0.1:0\"\n{serve_extra}\n"
            ),
        );
        Self::spawn(&cfg)
    }

    /// Starts `imupose run --config cfg` and reads the dashboard's address (`http://` or
    /// `https://`) from its log.
    pub fn spawn(cfg: &Path) -> WebDaemon {
        let proc = DaemonProc::spawn(cfg, &[]);
        let deadline = Instant::now() + Duration::from_secs(20);
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let line = proc
                .log
                .recv_timeout(left)
                .expect("the daemon logs `dashboard on http://ADDR/`");
            if let Some(rest) = line
                .strip_prefix("imupose: dashboard on http://")
                .or_else(|| line.strip_prefix("imupose: dashboard on https://"))
            {
                let http = rest.trim_end_matches('/').parse().expect("address");
                return WebDaemon { proc, http };
            }
        }
    }
}

/// An HTTP response.
#[derive(Debug)]
pub struct Response {
    /// Status code.
    pub status: u16,
    /// Header fields, names lower-cased.
    pub headers: Vec<(String, String)>,
    /// The body.
    pub body: Vec<u8>,
}

impl Response {
    /// The body as text.
    pub fn text(&self) -> String {
        String::from_utf8_lossy(&self.body).into_owned()
    }
    /// The body as JSON.
    pub fn json(&self) -> serde_json::Value {
        serde_json::from_slice(&self.body)
            .unwrap_or_else(|e| panic!("not JSON ({e}): {}", self.text()))
    }
    /// A header's value.
    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, v)| v.as_str())
    }
}

/// Sends `raw` bytes as they are and reads the response: up to its `Content-Length`, or
/// to the end of the connection.
pub fn raw(addr: SocketAddr, raw: &[u8]) -> Response {
    let s = TcpStream::connect(addr).expect("connect");
    // Long enough for chromedriver to start a browser on a loaded machine.
    s.set_read_timeout(Some(Duration::from_secs(90))).unwrap();
    raw_over(s, raw)
}

/// [`raw`] over an open connection (TLS: [`crate::tls::connect`]).
pub fn raw_over<S: Read + Write>(mut s: S, raw: &[u8]) -> Response {
    // A server may answer (and close) before all of a refused request is sent.
    let _ = s.write_all(raw);
    let mut buf = Vec::new();
    let mut chunk = [0u8; 8192];
    loop {
        if let Some(end) = buf.windows(4).position(|w| w == b"\r\n\r\n") {
            let head = String::from_utf8_lossy(&buf[..end]).to_ascii_lowercase();
            let len = head
                .lines()
                .find_map(|l| l.strip_prefix("content-length:"))
                .and_then(|v| v.trim().parse::<usize>().ok());
            if let Some(len) = len
                && buf.len() >= end + 4 + len
            {
                buf.truncate(end + 4 + len);
                break;
            }
        }
        match s.read(&mut chunk) {
            Ok(0) | Err(_) => break,
            Ok(n) => buf.extend_from_slice(&chunk[..n]),
        }
    }
    parse_response(&buf)
}

/// Parses a complete response.
pub fn parse_response(buf: &[u8]) -> Response {
    let end = buf
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .unwrap_or_else(|| panic!("no response head in {:?}", String::from_utf8_lossy(buf)));
    let head = String::from_utf8_lossy(&buf[..end]).into_owned();
    let mut lines = head.split("\r\n");
    let status = lines
        .next()
        .and_then(|l| l.split(' ').nth(1))
        .and_then(|c| c.parse().ok())
        .expect("status line");
    let headers = lines
        .filter_map(|l| l.split_once(':'))
        .map(|(k, v)| (k.trim().to_ascii_lowercase(), v.trim().to_string()))
        .collect();
    let mut r = Response {
        status,
        headers,
        body: buf[end + 4..].to_vec(),
    };
    if r.header("transfer-encoding")
        .is_some_and(|t| t.eq_ignore_ascii_case("chunked"))
    {
        r.body = dechunk(&r.body);
    }
    r
}

/// Decodes a chunked body (RFC 9112 §7.1).
fn dechunk(mut b: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    while let Some(i) = b.windows(2).position(|w| w == b"\r\n") {
        let size = std::str::from_utf8(&b[..i])
            .ok()
            .and_then(|s| usize::from_str_radix(s.split(';').next().unwrap_or("").trim(), 16).ok())
            .unwrap_or(0);
        if size == 0 || b.len() < i + 2 + size {
            break;
        }
        out.extend_from_slice(&b[i + 2..i + 2 + size]);
        b = &b[(i + 4 + size).min(b.len())..];
    }
    out
}

/// The bytes of a request with the usual headers (`Host` = addr, `Connection: close`),
/// `extra` header lines and `body` with its `Content-Length`.
fn request_text(
    addr: SocketAddr,
    method: &str,
    path: &str,
    extra: &[&str],
    body: Option<&str>,
) -> String {
    let mut r = format!("{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n");
    for h in extra {
        r.push_str(h);
        r.push_str("\r\n");
    }
    if let Some(b) = body {
        r.push_str(&format!("Content-Length: {}\r\n", b.len()));
    }
    r.push_str("\r\n");
    if let Some(b) = body {
        r.push_str(b);
    }
    r
}

/// A request with the usual headers (`Host` = addr) plus `extra` header lines.
pub fn request(
    addr: SocketAddr,
    method: &str,
    path: &str,
    extra: &[&str],
    body: Option<&str>,
) -> Response {
    raw(
        addr,
        request_text(addr, method, path, extra, body).as_bytes(),
    )
}

/// [`request`] over HTTPS, trusting only the certificates in `ca` (PEM); `Err` with the
/// handshake's error when the server's certificate is not trusted.
pub fn https_request(
    addr: SocketAddr,
    ca: &Path,
    method: &str,
    path: &str,
    extra: &[&str],
    body: Option<&str>,
) -> Result<Response, String> {
    let s = crate::tls::connect(addr, ca, &[b"http/1.1"])?;
    Ok(raw_over(
        s,
        request_text(addr, method, path, extra, body).as_bytes(),
    ))
}

/// `GET path`.
pub fn get(addr: SocketAddr, path: &str) -> Response {
    request(addr, "GET", path, &[], None)
}

/// `POST path` with a JSON body.
pub fn post_json(addr: SocketAddr, path: &str, body: &str) -> Response {
    request(
        addr,
        "POST",
        path,
        &["Content-Type: application/json"],
        Some(body),
    )
}

/// Polls `GET path` until it answers 200 (≤ `limit`).
pub fn get_ok(addr: SocketAddr, path: &str, limit: Duration) -> Response {
    let t = Instant::now();
    loop {
        let r = get(addr, path);
        if r.status == 200 || t.elapsed() > limit {
            return r;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// A Server-Sent Events reader.
pub struct Sse {
    /// The stream after the response head (its body, de-chunked).
    pub rd: BufReader<Body>,
    /// The response status.
    pub status: u16,
}

/// A response body as it arrives: as sent, or de-chunked (RFC 9112 §7.1) when the
/// response is `Transfer-Encoding: chunked`, as a keep-alive server sends a stream.
pub struct Body {
    rd: BufReader<Box<dyn Read + Send>>,
    chunked: bool,
    /// Bytes left in the current chunk.
    left: usize,
    done: bool,
}

impl Read for Body {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        if !self.chunked {
            return self.rd.read(buf);
        }
        if self.done {
            return Ok(0);
        }
        if self.left == 0 {
            let mut line = String::new();
            if self.rd.read_line(&mut line)? == 0 {
                return Ok(0);
            }
            let size = line.split(';').next().unwrap_or("").trim();
            self.left = usize::from_str_radix(size, 16)
                .map_err(|_| std::io::Error::other(format!("bad chunk size {line:?}")))?;
            if self.left == 0 {
                self.done = true;
                return Ok(0);
            }
        }
        let k = buf.len().min(self.left);
        let n = self.rd.read(&mut buf[..k])?;
        self.left -= n;
        if self.left == 0 && n > 0 {
            let mut crlf = String::new();
            self.rd.read_line(&mut crlf)?;
        }
        Ok(n)
    }
}

impl Sse {
    /// `GET path` with `extra` headers; reads the head.
    pub fn open(addr: SocketAddr, path: &str, extra: &[&str]) -> Sse {
        let s = TcpStream::connect(addr).expect("connect");
        s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
        Self::open_over(s, addr, path, extra)
    }

    /// [`Sse::open`] over HTTPS, trusting only the certificates in `ca` (PEM).
    pub fn open_tls(
        addr: SocketAddr,
        ca: &Path,
        path: &str,
        extra: &[&str],
    ) -> Result<Sse, String> {
        Ok(Self::open_over(
            crate::tls::connect(addr, ca, &[b"http/1.1"])?,
            addr,
            path,
            extra,
        ))
    }

    fn open_over<S: Read + Write + Send + 'static>(
        mut s: S,
        addr: SocketAddr,
        path: &str,
        extra: &[&str],
    ) -> Sse {
        let mut r = format!("GET {path} HTTP/1.1\r\nHost: {addr}\r\nAccept: text/event-stream\r\n");
        for h in extra {
            r.push_str(h);
            r.push_str("\r\n");
        }
        r.push_str("\r\n");
        s.write_all(r.as_bytes()).unwrap();
        s.flush().unwrap();
        let mut rd = BufReader::new(Box::new(s) as Box<dyn Read + Send>);
        let mut line = String::new();
        rd.read_line(&mut line).unwrap();
        let status = line
            .split(' ')
            .nth(1)
            .and_then(|c| c.parse().ok())
            .unwrap_or(0);
        let mut chunked = false;
        loop {
            line.clear();
            if rd.read_line(&mut line).unwrap_or(0) == 0 || line == "\r\n" {
                break;
            }
            if let Some((k, v)) = line.split_once(':') {
                chunked |= k.trim().eq_ignore_ascii_case("transfer-encoding")
                    && v.trim().eq_ignore_ascii_case("chunked");
            }
        }
        let body = Body {
            rd,
            chunked,
            left: 0,
            done: false,
        };
        Sse {
            rd: BufReader::new(body),
            status,
        }
    }

    /// The next event's data as JSON; `None` at end of stream or timeout.
    pub fn event(&mut self) -> Option<serde_json::Value> {
        let mut data = String::new();
        let mut line = String::new();
        loop {
            line.clear();
            match self.rd.read_line(&mut line) {
                Ok(0) | Err(_) => return None,
                Ok(_) => {}
            }
            if line == "\n" {
                if data.is_empty() {
                    continue;
                }
                return Some(serde_json::from_str(&data).expect("event data is JSON"));
            }
            let d = line
                .strip_prefix("data: ")
                .unwrap_or_else(|| panic!("only data lines, got {line:?}"));
            data.push_str(d.trim_end_matches('\n'));
        }
    }
}

/// A WebSocket client (RFC 6455, masked frames).
#[derive(Debug)]
pub struct Ws {
    /// The socket.
    pub s: TcpStream,
    /// The handshake's response head.
    pub head: String,
    buf: Vec<u8>,
}

impl Ws {
    /// Opens `path` with `extra` headers. `Err(response)` when the server refuses.
    pub fn open(addr: SocketAddr, path: &str, extra: &[&str]) -> Result<Ws, Response> {
        let mut s = TcpStream::connect(addr).expect("connect");
        s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
        let mut r = format!(
            "GET {path} HTTP/1.1\r\nHost: {addr}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n"
        );
        for h in extra {
            r.push_str(h);
            r.push_str("\r\n");
        }
        r.push_str("\r\n");
        s.write_all(r.as_bytes()).unwrap();
        let mut buf = Vec::new();
        let mut chunk = [0u8; 4096];
        let end = loop {
            if let Some(i) = buf.windows(4).position(|w| w == b"\r\n\r\n") {
                break i + 4;
            }
            let n = s.read(&mut chunk).unwrap_or(0);
            if n == 0 {
                return Err(parse_response(&buf));
            }
            buf.extend_from_slice(&chunk[..n]);
        };
        let head = String::from_utf8_lossy(&buf[..end]).into_owned();
        if !head.starts_with("HTTP/1.1 101") {
            // The body, by its Content-Length (a keep-alive server leaves the connection
            // open), or to the end of the connection.
            let len = parse_response(&buf[..end])
                .header("content-length")
                .and_then(|v| v.parse::<usize>().ok());
            while len.is_none_or(|l| buf.len() < end + l) {
                match s.read(&mut chunk) {
                    Ok(0) | Err(_) => break,
                    Ok(n) => buf.extend_from_slice(&chunk[..n]),
                }
            }
            return Err(parse_response(&buf));
        }
        Ok(Ws {
            s,
            head,
            buf: buf[end..].to_vec(),
        })
    }

    /// A header of the handshake's response (the name in any case).
    pub fn header(&self, name: &str) -> Option<&str> {
        self.head.split("\r\n").find_map(|l| {
            let (k, v) = l.split_once(':')?;
            k.trim().eq_ignore_ascii_case(name).then(|| v.trim())
        })
    }

    /// Sends one masked frame.
    pub fn send(&mut self, opcode: u8, payload: &[u8]) {
        let f = client_frame(opcode, true, payload, [7, 1, 9, 3]);
        self.s.write_all(&f).unwrap();
    }

    /// The next frame (opcode, payload); `None` at EOF / timeout.
    pub fn frame(&mut self) -> Option<(u8, Vec<u8>)> {
        let mut chunk = [0u8; 8192];
        loop {
            if self.buf.len() >= 2 {
                assert_eq!(self.buf[1] & 0x80, 0, "server frames are unmasked");
                let (len, at) = match self.buf[1] & 0x7F {
                    126 if self.buf.len() >= 4 => (
                        usize::from(u16::from_be_bytes([self.buf[2], self.buf[3]])),
                        4,
                    ),
                    127 if self.buf.len() >= 10 => {
                        let mut x = [0u8; 8];
                        x.copy_from_slice(&self.buf[2..10]);
                        (u64::from_be_bytes(x) as usize, 10)
                    }
                    126 | 127 => (usize::MAX, 0),
                    n => (usize::from(n), 2),
                };
                if len != usize::MAX && self.buf.len() >= at + len {
                    let op = self.buf[0] & 0x0F;
                    let p = self.buf[at..at + len].to_vec();
                    self.buf.drain(..at + len);
                    return Some((op, p));
                }
            }
            match self.s.read(&mut chunk) {
                Ok(0) | Err(_) => return None,
                Ok(n) => self.buf.extend_from_slice(&chunk[..n]),
            }
        }
    }

    /// The next text message as JSON (skipping other frames); `None` at EOF or close.
    pub fn msg(&mut self) -> Option<serde_json::Value> {
        loop {
            let (op, p) = self.frame()?;
            match op {
                1 => return Some(serde_json::from_slice(&p).expect("text frames are JSON")),
                8 => return None,
                _ => {}
            }
        }
    }
}

/// A client's frame (RFC 6455 §5.2: masked with `mask`), written here from the RFC rather
/// than taken from the server's code, so that the test checks the server against the RFC.
pub fn client_frame(opcode: u8, fin: bool, payload: &[u8], mask: [u8; 4]) -> Vec<u8> {
    let mut out = vec![if fin { 0x80 } else { 0 } | opcode];
    let n = payload.len();
    if n < 126 {
        out.push(0x80 | n as u8);
    } else if n <= 0xFFFF {
        out.push(0x80 | 126);
        out.extend_from_slice(&(n as u16).to_be_bytes());
    } else {
        out.push(0x80 | 127);
        out.extend_from_slice(&(n as u64).to_be_bytes());
    }
    out.extend_from_slice(&mask);
    out.extend(payload.iter().enumerate().map(|(i, b)| b ^ mask[i % 4]));
    out
}
