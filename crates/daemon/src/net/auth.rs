//! Access tokens and the limit on failed ones.
//!
//! Tokens come from `[serve] token_file` (one token, named `token_file` in the log) and
//! `[serve] tokens_file` (named tokens, one `NAME TOKEN` a line, `#` comments), reloaded
//! on SIGHUP ([`TokenStore::reload`]; a file that no longer parses keeps the tokens in
//! use). A token is at least [`MIN_TOKEN_LEN`] printable characters; logs say the name,
//! never the token.
//!
//! Failed tokens are limited per client address ([`FailLimiter`]): a bucket of
//! [`FAIL_BURST`] failures that refills by one every [`FAIL_REFILL`]; once empty, every
//! attempt from that address is refused (HTTP 429 with `Retry-After`, an `error` line on
//! the TCP stream) until it refills, the right token included. Written here rather than
//! taken from a crate (governor): a map of at most [`MAX_TRACKED`] addresses and two
//! numbers each is all it needs, with no clock or hashing crates of its own.

use std::collections::HashMap;
use std::fmt;
use std::net::IpAddr;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering::Relaxed};
use std::sync::{Arc, Mutex, RwLock};
use std::time::{Duration, Instant};

use anyhow::Context as _;

/// Shortest token accepted, characters.
pub const MIN_TOKEN_LEN: usize = 16;
/// Failed tokens an address may send before it is refused, failures.
pub const FAIL_BURST: u32 = 10;
/// Time after which an address may fail once more, seconds (as a `Duration`): ten a
/// minute once the burst is spent.
pub const FAIL_REFILL: Duration = Duration::from_secs(6);
/// Addresses tracked at once; beyond, the longest-recovered one is forgotten.
pub const MAX_TRACKED: usize = 4096;
/// Longest token name, characters.
pub const MAX_NAME_LEN: usize = 64;

/// One token and who it is.
#[derive(Clone, PartialEq, Eq)]
struct Named {
    name: String,
    token: String,
}

fn valid_token(t: &str) -> bool {
    t.len() >= MIN_TOKEN_LEN && t.bytes().all(|b| b.is_ascii_graphic())
}

fn valid_name(n: &str) -> bool {
    !n.is_empty()
        && n.len() <= MAX_NAME_LEN
        && n.bytes()
            .all(|b| b.is_ascii_alphanumeric() || b"._@-".contains(&b))
}

/// Parses a tokens file (`NAME TOKEN` a line, blank lines and `#` comments ignored).
/// Errors name the file and line, on one line.
pub fn parse_tokens_file(path: &Path, text: &str) -> anyhow::Result<Vec<(String, String)>> {
    let mut out: Vec<(String, String)> = Vec::new();
    for (i, l) in text.lines().enumerate() {
        let l = l.trim();
        if l.is_empty() || l.starts_with('#') {
            continue;
        }
        let at = format!("{}:{}", path.display(), i + 1);
        let f: Vec<&str> = l.split_whitespace().collect();
        anyhow::ensure!(
            f.len() == 2,
            "{at}: expected `NAME TOKEN` (two words), found {} words",
            f.len()
        );
        let (name, token) = (f[0], f[1]);
        anyhow::ensure!(
            valid_name(name),
            "{at}: the name `{name}` must be 1 to {MAX_NAME_LEN} letters, digits, `.`, `_`, `@` or `-`"
        );
        anyhow::ensure!(
            valid_token(token),
            "{at}: the token of `{name}` must be at least {MIN_TOKEN_LEN} printable characters"
        );
        anyhow::ensure!(
            !out.iter().any(|(n, _)| n == name),
            "{at}: the name `{name}` is given twice"
        );
        if let Some((other, _)) = out.iter().find(|(_, t)| t == token) {
            anyhow::bail!("{at}: `{name}` has the same token as `{other}`: give each its own");
        }
        out.push((name.to_string(), token.to_string()));
    }
    Ok(out)
}

/// The token files and the tokens read from them.
pub struct TokenStore {
    token_file: Option<PathBuf>,
    tokens_file: Option<PathBuf>,
    current: RwLock<Arc<Vec<Named>>>,
}

impl fmt::Debug for TokenStore {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        // Names only: never a token.
        f.debug_struct("TokenStore")
            .field("token_file", &self.token_file)
            .field("tokens_file", &self.tokens_file)
            .field("names", &self.names())
            .finish()
    }
}

fn read(token_file: Option<&Path>, tokens_file: Option<&Path>) -> anyhow::Result<Vec<Named>> {
    let mut v = Vec::new();
    if let Some(f) = token_file {
        let t = std::fs::read_to_string(f)
            .with_context(|| format!("{}: cannot read [serve] token_file", f.display()))?;
        let t = t.trim();
        anyhow::ensure!(
            valid_token(t),
            "{}: [serve] token_file must hold one token of at least {MIN_TOKEN_LEN} printable characters",
            f.display()
        );
        v.push(Named {
            name: "token_file".into(),
            token: t.to_string(),
        });
    }
    if let Some(f) = tokens_file {
        let text = std::fs::read_to_string(f)
            .with_context(|| format!("{}: cannot read [serve] tokens_file", f.display()))?;
        for (name, token) in parse_tokens_file(f, &text)? {
            anyhow::ensure!(
                !v.iter().any(|n| n.token == token),
                "{}: the token of `{name}` is [serve] token_file's too: give each its own",
                f.display()
            );
            v.push(Named { name, token });
        }
    }
    anyhow::ensure!(
        !v.is_empty(),
        "{}: no token in [serve] tokens_file",
        tokens_file
            .map(|p| p.display().to_string())
            .unwrap_or_default()
    );
    Ok(v)
}

impl TokenStore {
    /// Reads the files given (at least one).
    pub fn load(token_file: Option<&Path>, tokens_file: Option<&Path>) -> anyhow::Result<Self> {
        let v = read(token_file, tokens_file)?;
        Ok(TokenStore {
            token_file: token_file.map(Path::to_path_buf),
            tokens_file: tokens_file.map(Path::to_path_buf),
            current: RwLock::new(Arc::new(v)),
        })
    }

    /// Reads the files again; returns the names now valid. On an error the tokens in use
    /// stay.
    pub fn reload(&self) -> anyhow::Result<Vec<String>> {
        let v = read(self.token_file.as_deref(), self.tokens_file.as_deref())?;
        if let Ok(mut c) = self.current.write() {
            *c = Arc::new(v);
        }
        Ok(self.names())
    }

    /// The names of the tokens in use.
    pub fn names(&self) -> Vec<String> {
        self.current
            .read()
            .map(|c| c.iter().map(|n| n.name.clone()).collect())
            .unwrap_or_default()
    }

    /// The name of `given`'s token, if it is one. Compares with every token, each in
    /// constant time, so that the time taken tells nothing of which came close.
    pub fn check(&self, given: &str) -> Option<String> {
        let c = self.current.read().ok()?.clone();
        let mut hit: Option<&Named> = None;
        for n in c.iter() {
            if same(given.as_bytes(), n.token.as_bytes()) {
                hit = Some(n);
            }
        }
        hit.map(|n| n.name.clone())
    }
}

/// Constant-time equality (for equal lengths; the length itself is not secret).
pub(crate) fn same(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

#[derive(Clone, Copy, Debug)]
struct Bucket {
    /// Failures still allowed at `at`, failures (fractional while refilling).
    left: f64,
    at: Instant,
}

/// Failed tokens per client address: a bucket of [`FAIL_BURST`] that refills by one every
/// [`FAIL_REFILL`], at most [`MAX_TRACKED`] addresses (module doc).
#[derive(Debug)]
pub struct FailLimiter {
    map: HashMap<IpAddr, Bucket>,
    burst: f64,
    refill: Duration,
    max: usize,
}

impl Default for FailLimiter {
    fn default() -> Self {
        FailLimiter::new(FAIL_BURST, FAIL_REFILL, MAX_TRACKED)
    }
}

impl FailLimiter {
    /// `burst` failures, one more each `refill`, `max` addresses tracked.
    pub fn new(burst: u32, refill: Duration, max: usize) -> FailLimiter {
        FailLimiter {
            map: HashMap::new(),
            burst: f64::from(burst.max(1)),
            refill: refill.max(Duration::from_millis(1)),
            max: max.max(1),
        }
    }

    fn level(&self, b: &Bucket, now: Instant) -> f64 {
        let dt = now.saturating_duration_since(b.at).as_secs_f64();
        (b.left + dt / self.refill.as_secs_f64()).min(self.burst)
    }

    fn wait(&self, level: f64) -> Duration {
        Duration::from_secs_f64(((1.0 - level) * self.refill.as_secs_f64()).max(0.0))
    }

    /// How long `ip` must still wait before it may try a token, if it is refused now.
    pub fn blocked(&self, ip: IpAddr, now: Instant) -> Option<Duration> {
        let b = self.map.get(&ip)?;
        let l = self.level(b, now);
        (l < 1.0).then(|| self.wait(l))
    }

    /// Counts one failed token of `ip`; returns how long it is refused from now on, if
    /// this failure emptied its bucket.
    pub fn failed(&mut self, ip: IpAddr, now: Instant) -> Option<Duration> {
        if !self.map.contains_key(&ip) && self.map.len() >= self.max {
            // Forget the address closest to a full bucket (a full one first).
            let victim = self
                .map
                .iter()
                .map(|(k, b)| (*k, self.level(b, now)))
                .max_by(|a, b| a.1.total_cmp(&b.1))
                .map(|(k, _)| k);
            if let Some(k) = victim {
                self.map.remove(&k);
            }
        }
        let level = match self.map.get(&ip) {
            Some(b) => self.level(b, now),
            None => self.burst,
        } - 1.0;
        self.map.insert(
            ip,
            Bucket {
                left: level,
                at: now,
            },
        );
        (level < 1.0).then(|| self.wait(level))
    }

    /// Addresses tracked.
    pub fn len(&self) -> usize {
        self.map.len()
    }

    /// True when no address is tracked.
    pub fn is_empty(&self) -> bool {
        self.map.is_empty()
    }
}

/// What an attempt with a token came to.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Auth {
    /// A valid token: its name.
    Ok(String),
    /// No token given.
    Missing,
    /// A wrong token.
    Wrong,
    /// Too many wrong tokens from this address: refused for this long more.
    Limited(Duration),
}

/// The tokens and the failure limit the HTTP server and the TCP stream share.
#[derive(Debug, Default)]
pub struct Access {
    /// The tokens; `None`: none configured.
    pub tokens: Option<Arc<TokenStore>>,
    limiter: Mutex<FailLimiter>,
    /// Wrong tokens received, attempts.
    pub refused: AtomicU64,
    /// Attempts refused by the limit, attempts.
    pub limited: AtomicU64,
}

impl Access {
    /// Tokens (or none) with the default limit.
    pub fn new(tokens: Option<Arc<TokenStore>>) -> Access {
        Access {
            tokens,
            ..Default::default()
        }
    }

    /// Checks `given` (from `peer`, for `what`: "http", "stream"), counting and logging
    /// failures. Without configured tokens every attempt is [`Auth::Ok`] (`""`).
    pub fn authenticate(&self, peer: IpAddr, given: Option<&str>, what: &str) -> Auth {
        let Some(tokens) = &self.tokens else {
            return Auth::Ok(String::new());
        };
        let now = Instant::now();
        if let Some(w) = self.limiter.lock().ok().and_then(|l| l.blocked(peer, now)) {
            self.limited.fetch_add(1, Relaxed);
            return Auth::Limited(w);
        }
        let Some(given) = given else {
            return Auth::Missing;
        };
        if let Some(name) = tokens.check(given) {
            return Auth::Ok(name);
        }
        self.refused.fetch_add(1, Relaxed);
        let blocked = self
            .limiter
            .lock()
            .ok()
            .and_then(|mut l| l.failed(peer, now));
        match blocked {
            Some(w) => tracing::warn!(
                "{what} client {peer}: wrong token; {FAIL_BURST} wrong tokens: this address is refused for {:.0} s",
                w.as_secs_f64().ceil()
            ),
            None => tracing::warn!("{what} client {peer}: wrong token"),
        }
        Auth::Wrong
    }

    /// `status.tokens`: `{"names", "refused", "rate_limited"}` (counts of attempts), or
    /// null without tokens.
    pub fn status_json(&self) -> serde_json::Value {
        match &self.tokens {
            None => serde_json::Value::Null,
            Some(t) => serde_json::json!({
                "names": t.names(),
                "refused": self.refused.load(Relaxed),
                "rate_limited": self.limited.load(Relaxed),
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens_file_lines() {
        let p = Path::new("tokens");
        let v = parse_tokens_file(
            p,
            "# clinic tokens\n\nalice 0123456789abcdef\n  tablet-2   fedcba9876543210xyz  \n",
        )
        .unwrap();
        assert_eq!(
            v,
            [
                ("alice".to_string(), "0123456789abcdef".to_string()),
                ("tablet-2".to_string(), "fedcba9876543210xyz".to_string())
            ]
        );
        for (text, words) in [
            ("alice\n", "tokens:1: expected `NAME TOKEN`"),
            ("alice short\n", "at least 16"),
            ("al/ice 0123456789abcdef\n", "the name `al/ice`"),
            (
                "a 0123456789abcdef\na 0123456789abcdeg\n",
                "tokens:2: the name `a` is given twice",
            ),
            (
                "a 0123456789abcdef\nb 0123456789abcdef\n",
                "same token as `a`",
            ),
            ("a 0123456789abcdef extra\n", "found 3 words"),
        ] {
            let e = parse_tokens_file(p, text).unwrap_err().to_string();
            assert!(e.contains(words), "{text:?}: {e}");
            assert!(!e.contains("0123456789abcde"), "no token in errors: {e}");
        }
    }

    #[test]
    fn store_checks_and_reloads_keeping_the_old_on_error() {
        let d = imupose_testkit::temp_dir("tokens");
        let one = d.join("token");
        let many = d.join("tokens");
        std::fs::write(&one, "single-token-0123456789\n").unwrap();
        std::fs::write(&many, "alice alice-token-0123456789\n").unwrap();
        let s = TokenStore::load(Some(&one), Some(&many)).unwrap();
        assert_eq!(s.names(), ["token_file", "alice"]);
        assert_eq!(s.check("alice-token-0123456789").as_deref(), Some("alice"));
        assert_eq!(
            s.check("single-token-0123456789").as_deref(),
            Some("token_file")
        );
        assert_eq!(s.check("alice-token-012345678"), None);
        assert!(!format!("{s:?}").contains("alice-token"), "{s:?}");
        std::fs::write(&many, "bob bob-token-0123456789abc\n").unwrap();
        assert_eq!(s.reload().unwrap(), ["token_file", "bob"]);
        assert_eq!(s.check("alice-token-0123456789"), None, "alice revoked");
        assert_eq!(s.check("bob-token-0123456789abc").as_deref(), Some("bob"));
        std::fs::write(&many, "bob\n").unwrap();
        assert!(s.reload().is_err());
        assert_eq!(s.check("bob-token-0123456789abc").as_deref(), Some("bob"));
        std::fs::write(&many, "bob single-token-0123456789\n").unwrap();
        let e = s.reload().unwrap_err().to_string();
        assert!(e.contains("token_file's too"), "{e}");
        std::fs::write(&many, "# nobody\n").unwrap();
        let e = TokenStore::load(None, Some(&many)).unwrap_err().to_string();
        assert!(e.contains("no token"), "{e}");
    }

    #[test]
    fn limiter_blocks_after_the_burst_and_refills() {
        let mut l = FailLimiter::new(3, Duration::from_secs(10), 2);
        let a: IpAddr = "10.0.0.1".parse().unwrap();
        let b: IpAddr = "10.0.0.2".parse().unwrap();
        let t = Instant::now();
        assert_eq!(l.failed(a, t), None);
        assert_eq!(l.failed(a, t), None);
        assert_eq!(l.blocked(a, t), None);
        let w = l.failed(a, t).expect("third failure blocks");
        assert_eq!(w, Duration::from_secs(10));
        assert!(l.blocked(a, t + Duration::from_secs(9)).is_some());
        assert_eq!(l.blocked(b, t), None, "per address");
        // One more failure allowed after one refill period, then blocked again.
        let t2 = t + Duration::from_secs(10);
        assert_eq!(l.blocked(a, t2), None);
        assert!(l.failed(a, t2).is_some());
        // Bounded: a third address evicts the one closest to a full bucket.
        l.failed(b, t2);
        let c: IpAddr = "10.0.0.3".parse().unwrap();
        l.failed(c, t2);
        assert_eq!(l.len(), 2);
        assert!(l.blocked(a, t2).is_some(), "the blocked one is kept");
    }

    #[test]
    fn access_counts_and_limits() {
        let d = imupose_testkit::temp_dir("access");
        std::fs::write(d.join("t"), "good-token-0123456789\n").unwrap();
        let acc = Access::new(Some(Arc::new(
            TokenStore::load(Some(&d.join("t")), None).unwrap(),
        )));
        let ip: IpAddr = "10.0.0.9".parse().unwrap();
        assert_eq!(acc.authenticate(ip, None, "test"), Auth::Missing);
        assert_eq!(
            acc.authenticate(ip, Some("good-token-0123456789"), "test"),
            Auth::Ok("token_file".into())
        );
        for _ in 0..FAIL_BURST {
            assert_eq!(acc.authenticate(ip, Some("bad"), "test"), Auth::Wrong);
        }
        assert!(matches!(
            acc.authenticate(ip, Some("good-token-0123456789"), "test"),
            Auth::Limited(_)
        ));
        let j = acc.status_json();
        assert_eq!(j["refused"], u64::from(FAIL_BURST));
        assert_eq!(j["rate_limited"], 1);
        assert_eq!(
            Access::new(None).authenticate(ip, None, "t"),
            Auth::Ok(String::new())
        );
    }
}
