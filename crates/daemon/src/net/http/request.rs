//! HTTP/1.1 request heads (RFC 9112 §2–§6), parsed by a pure function of the bytes
//! received so far: no I/O, bounded, fuzzed (`fuzz/fuzz_targets/http_request.rs`).
//!
//! Accepted: `METHOD SP request-target SP HTTP/1.x CRLF`, header fields `name: value CRLF`
//! (token names, no obsolete line folding), an empty line. A body is only taken with
//! `Content-Length`; `Transfer-Encoding` is refused (501), as is anything over the limits.

/// Bounds on what a client may send.
#[derive(Clone, Copy, Debug)]
pub struct Limits {
    /// Request line plus headers, bytes.
    pub max_head: usize,
    /// Header fields.
    pub max_headers: usize,
    /// Body (`Content-Length`), bytes.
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

/// A parsed request head.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Request {
    /// `GET`, `POST`, …
    pub method: String,
    /// The path, percent-decoded, without the query (`/api/session`).
    pub path: String,
    /// The raw query string, without `?` (may be empty).
    pub query: String,
    /// Header fields in order; names lower-cased, values trimmed.
    pub headers: Vec<(String, String)>,
    /// Bytes of the head (request line, headers and the empty line).
    pub head_len: usize,
    /// `Content-Length`, 0 when absent.
    pub content_length: usize,
}

/// Why a request head was refused: the status to answer and a one-line reason.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct HttpError {
    /// HTTP status code (400, 413, 431, 501, 505).
    pub status: u16,
    /// One line for the client.
    pub reason: String,
}

fn err(status: u16, reason: impl Into<String>) -> HttpError {
    HttpError {
        status,
        reason: reason.into(),
    }
}

fn is_tchar(b: u8) -> bool {
    b.is_ascii_alphanumeric() || b"!#$%&'*+-.^_`|~".contains(&b)
}

/// Parses the head at the start of `buf`. `Ok(None)`: incomplete, read more (the caller
/// stops at `limits.max_head`, this function then answers 431).
pub fn parse_request(buf: &[u8], limits: &Limits) -> Result<Option<Request>, HttpError> {
    let end = match buf.windows(4).position(|w| w == b"\r\n\r\n") {
        Some(i) => i + 4,
        None => {
            if buf.len() >= limits.max_head {
                return Err(err(431, "request head too large"));
            }
            // A bare-LF head is not HTTP/1.1 as sent by browsers or curl: refuse it early.
            if buf.windows(2).any(|w| w == b"\n\n") {
                return Err(err(400, "lines must end with CRLF"));
            }
            return Ok(None);
        }
    };
    if end > limits.max_head {
        return Err(err(431, "request head too large"));
    }
    // Every line of the head, the last header's included, ends with CRLF.
    let head = &buf[..end - 2];
    let mut lines = head
        .split_inclusive(|b| *b == b'\n')
        .map(|l| l.strip_suffix(b"\r\n"));
    let first = lines
        .next()
        .flatten()
        .ok_or_else(|| err(400, "bad request line"))?;
    let mut parts = first.split(|b| *b == b' ');
    let (Some(method), Some(target), Some(version), None) =
        (parts.next(), parts.next(), parts.next(), parts.next())
    else {
        return Err(err(400, "bad request line"));
    };
    if method.is_empty() || !method.iter().all(|b| is_tchar(*b)) {
        return Err(err(400, "bad method"));
    }
    match version {
        b"HTTP/1.1" | b"HTTP/1.0" => {}
        v if v.starts_with(b"HTTP/") => return Err(err(505, "HTTP version not supported")),
        _ => return Err(err(400, "bad request line")),
    }
    if target.first() != Some(&b'/') || !target.iter().all(|b| (0x21..0x7F).contains(b)) {
        return Err(err(400, "request target must be an absolute path"));
    }
    let (raw_path, query) = match target.iter().position(|b| *b == b'?') {
        Some(i) => (&target[..i], &target[i + 1..]),
        None => (target, &b""[..]),
    };
    let path = percent_decode(raw_path).ok_or_else(|| err(400, "bad percent-encoding"))?;
    let mut headers = Vec::new();
    let mut content_length: Option<usize> = None;
    for line in lines {
        let line = line.ok_or_else(|| err(400, "lines must end with CRLF"))?;
        if headers.len() >= limits.max_headers {
            return Err(err(
                431,
                format!("more than {} header fields", limits.max_headers),
            ));
        }
        let colon = line
            .iter()
            .position(|b| *b == b':')
            .ok_or_else(|| err(400, "header field without a colon"))?;
        let name = &line[..colon];
        if name.is_empty() || !name.iter().all(|b| is_tchar(*b)) {
            return Err(err(400, "bad header field name"));
        }
        let value = line[colon + 1..].trim_ascii();
        if value.iter().any(|b| *b < 0x20 && *b != b'\t' || *b == 0x7F) {
            return Err(err(400, "control character in a header field"));
        }
        let name = String::from_utf8_lossy(name).to_ascii_lowercase();
        let value = String::from_utf8_lossy(value).into_owned();
        if name == "transfer-encoding" {
            return Err(err(
                501,
                "Transfer-Encoding is not supported; send Content-Length",
            ));
        }
        if name == "content-length" {
            if value.is_empty() || value.len() > 12 || !value.bytes().all(|b| b.is_ascii_digit()) {
                return Err(err(400, "bad Content-Length"));
            }
            let n: usize = value.parse().map_err(|_| err(400, "bad Content-Length"))?;
            if content_length.is_some_and(|c| c != n) {
                return Err(err(400, "conflicting Content-Length"));
            }
            if n > limits.max_body {
                return Err(err(413, format!("body over {} bytes", limits.max_body)));
            }
            content_length = Some(n);
        }
        headers.push((name, value));
    }
    Ok(Some(Request {
        method: String::from_utf8_lossy(method).into_owned(),
        path,
        query: String::from_utf8_lossy(query).into_owned(),
        headers,
        head_len: end,
        content_length: content_length.unwrap_or(0),
    }))
}

/// `%XX` decoding (and `+` kept as is); `None` for a bad escape or non-UTF-8 result.
pub fn percent_decode(s: &[u8]) -> Option<String> {
    let mut out = Vec::with_capacity(s.len());
    let mut i = 0;
    while i < s.len() {
        if s[i] == b'%' {
            let h = s.get(i + 1..i + 3)?;
            let v = u8::from_str_radix(std::str::from_utf8(h).ok()?, 16).ok()?;
            out.push(v);
            i += 3;
        } else {
            out.push(s[i]);
            i += 1;
        }
    }
    String::from_utf8(out).ok()
}

impl Request {
    /// The first value of header `name` (lower-case).
    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, v)| v.as_str())
    }

    /// The first value of query parameter `name`, percent-decoded (`+` is a space).
    pub fn query_param(&self, name: &str) -> Option<String> {
        self.query.split('&').find_map(|kv| {
            let (k, v) = kv.split_once('=').unwrap_or((kv, ""));
            (k == name).then(|| percent_decode(v.replace('+', " ").as_bytes()))?
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(s: &str) -> Result<Option<Request>, HttpError> {
        parse_request(s.as_bytes(), &Limits::default())
    }

    #[test]
    fn parses_a_browser_request() {
        let text = "GET /events?rate_hz=50&token=a%2Bb HTTP/1.1\r\nHost: 127.0.0.1:7601\r\nAccept: text/event-stream\r\n\r\nrest";
        let r = parse(text).unwrap().unwrap();
        assert_eq!(r.method, "GET");
        assert_eq!(r.path, "/events");
        assert_eq!(r.query_param("rate_hz").as_deref(), Some("50"));
        assert_eq!(r.query_param("token").as_deref(), Some("a+b"));
        assert_eq!(r.header("host"), Some("127.0.0.1:7601"));
        assert_eq!(r.head_len, text.find("rest").unwrap());
        assert_eq!(r.content_length, 0);
    }

    #[test]
    fn incomplete_then_complete() {
        assert_eq!(parse("GET / HTTP/1.1\r\nHost: x\r\n"), Ok(None));
        assert!(parse("GET / HTTP/1.1\r\n\r\n").unwrap().is_some());
    }

    #[test]
    fn refuses_what_it_should() {
        let code = |s: &str| parse(s).unwrap_err().status;
        assert_eq!(code("GET / HTTP/2\r\n\r\n"), 505);
        assert_eq!(code("GET http://x/ HTTP/1.1\r\n\r\n"), 400);
        assert_eq!(code("GET / HTTP/1.1\r\n folded\r\n\r\n"), 400);
        assert_eq!(
            code("POST / HTTP/1.1\r\nContent-Length: 99999999\r\n\r\n"),
            413
        );
        assert_eq!(code("POST / HTTP/1.1\r\nContent-Length: -1\r\n\r\n"), 400);
        assert_eq!(
            code("POST / HTTP/1.1\r\nContent-Length: 1\r\nContent-Length: 2\r\n\r\n"),
            400
        );
        assert_eq!(
            code("POST / HTTP/1.1\r\nTransfer-Encoding: chunked\r\n\r\n"),
            501
        );
        assert_eq!(code("GET /%zz HTTP/1.1\r\n\r\n"), 400);
        let many: String = (0..40).map(|i| format!("X-{i}: y\r\n")).collect();
        assert_eq!(code(&format!("GET / HTTP/1.1\r\n{many}\r\n")), 431);
        let big = "a".repeat(9000);
        assert_eq!(code(&format!("GET /{big}")), 431);
        assert_eq!(code("GET / HTTP/1.1\n\n"), 400);
    }
}
