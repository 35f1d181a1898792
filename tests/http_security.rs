//! The HTTP surface's security (docs/dashboard.md): token on HTTP, SSE and WebSocket,
//! `Origin` and `Host` checks, a non-loopback address refused without a token, and the
//! bounds on request heads, header counts, bodies, connections, slow senders and slow
//! readers. Off loopback (docs/dashboard.md, "On a clinic network"; docs/stream.md, "Off
//! loopback"), each test inside a network namespace of its own (testkit `netns`): HTTPS
//! with a client that trusts the generated certificate and one that does not, the token
//! and the `auth` line on the TCP stream, the limit on failed tokens, and the reload of
//! the tokens and the certificate.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use imupose_e2e::browser::{Driver, browser_tools, spki_sha256_base64};
use imupose_testkit::daemon::write_replay_config;
use imupose_testkit::http::{Sse, WebDaemon, Ws, get, get_ok, https_request, raw, request};
use imupose_testkit::netns::{self, isolated};
use imupose_testkit::tls::StreamClient;
use imupose_testkit::{TestDir, temp_dir};

const TOKEN: &str = "s3cret-token-0123456789";

#[test]
fn token_is_required_on_every_route() {
    let dir = temp_dir("http-token");
    std::fs::write(dir.join("token"), format!("{TOKEN}\n")).unwrap();
    let d = WebDaemon::start(&dir, "token_file = \"token\"\n", "");
    for p in [
        "/",
        "/api/status",
        "/api/session",
        "/events",
        "/ws",
        "/app.js",
    ] {
        let r = get(d.http, p);
        assert_eq!(r.status, 401, "{p} without a token");
        assert!(r.json()["error"].as_str().unwrap().contains("token"));
        let r = get(d.http, &format!("{p}?token=wrong-token-000000000"));
        assert_eq!(r.status, 401, "{p} with a wrong token");
    }
    let auth = format!("Authorization: Bearer {TOKEN}");
    assert_eq!(request(d.http, "GET", "/", &[&auth], None).status, 200);
    assert_eq!(get(d.http, &format!("/?token={TOKEN}")).status, 200);
    // Opened with ?token= (as a browser does), the page links its own files with it: a
    // browser sends no header, and each of them needs the token too.
    let page = get(d.http, &format!("/?token={TOKEN}")).text();
    for f in ["app.js", "style.css", "uPlot.iife.min.js", "uPlot.min.css"] {
        let linked = format!("=\"{f}?token={TOKEN}\"");
        assert!(page.contains(&linked), "{linked} in {page}");
        assert_eq!(
            get(d.http, &format!("/{f}?token={TOKEN}")).status,
            200,
            "{f}"
        );
    }
    let page = request(d.http, "GET", "/index.html", &[&auth], None).text();
    assert!(
        page.contains("src=\"app.js\"") && !page.contains(TOKEN),
        "{page}"
    );
    let mut e = Sse::open(d.http, "/events", &[&auth]);
    assert_eq!(e.status, 200);
    assert_eq!(e.event().unwrap()["type"], "hello");
    let mut e = Sse::open(d.http, &format!("/events?token={TOKEN}"), &[]);
    assert_eq!(e.event().unwrap()["type"], "hello");
    assert_eq!(Ws::open(d.http, "/ws", &[]).unwrap_err().status, 401);
    let mut w = Ws::open(d.http, &format!("/ws?token={TOKEN}"), &[]).expect("upgrade");
    assert_eq!(w.msg().unwrap()["type"], "hello");
    let mut w = Ws::open(d.http, "/ws", &[&auth]).expect("upgrade");
    assert_eq!(w.msg().unwrap()["type"], "hello");
    // With a token the Host may be any name (a LAN address); without it the token is still
    // needed.
    let r = raw(
        d.http,
        b"GET /api/session HTTP/1.1\r\nHost: clinic-pc.local:7601\r\n\r\n",
    );
    assert_eq!(r.status, 401);
}

#[test]
fn non_loopback_needs_a_token_file() {
    let dir = temp_dir("http-nonloopback");
    let cfg = write_replay_config(&dir, true, true, "[serve]\nhttp = \"0.0.0.0:7601\"\n");
    let out = std::process::Command::new(imupose_testkit::imupose_bin())
        .arg("check-config")
        .arg(&cfg)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(e.contains("serve.http") && e.contains("token_file"), "{e}");
    // A token file too short to be a secret is refused at start.
    std::fs::write(dir.join("token"), "short").unwrap();
    let cfg = write_replay_config(
        &dir,
        true,
        true,
        "[serve]\ntcp = \"127.0.0.1:0\"\nhttp = \"127.0.0.1:0\"\ntoken_file = \"token\"\n",
    );
    let out = std::process::Command::new(imupose_testkit::imupose_bin())
        .args(["run", "--config"])
        .arg(&cfg)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(e.contains("at least 16"), "{e}");
}

#[test]
fn other_sites_cannot_read_the_stream() {
    let dir = temp_dir("http-origin");
    let d = WebDaemon::start(&dir, "", "");
    let evil = "Origin: http://evil.example";
    // WebSocket from a page on another site: refused before the upgrade.
    let r = Ws::open(d.http, "/ws", &[evil]).unwrap_err();
    assert_eq!(r.status, 403);
    assert!(r.json()["error"].as_str().unwrap().contains("cross-origin"));
    // The same page through its own origin works; no Origin (curl, scripts) works.
    let own = format!("Origin: http://{}", d.http);
    let mut w = Ws::open(d.http, "/ws", &[&own]).expect("same-origin upgrade");
    assert_eq!(w.msg().unwrap()["type"], "hello");
    // SSE and the API likewise; a cross-site POST cannot start a session.
    assert_eq!(Sse::open(d.http, "/events", &[evil]).status, 403);
    let r = request(
        d.http,
        "POST",
        "/api/session",
        &[evil, "Content-Type: application/json"],
        Some(r#"{"subject":{"height":1.6}}"#),
    );
    assert_eq!(r.status, 403);
    assert!(
        get(d.http, "/api/session").json()["id"]
            .as_str()
            .unwrap()
            .starts_with("S1-")
    );
    // DNS rebinding: another site's name resolving to 127.0.0.1 still sends its Host.
    let r = raw(
        d.http,
        b"GET /events HTTP/1.1\r\nHost: evil.example:7601\r\n\r\n",
    );
    assert_eq!(r.status, 403);
    let r = raw(d.http, b"GET / HTTP/1.1\r\nHost: localhost:7601\r\n\r\n");
    assert_eq!(r.status, 200);
}

#[test]
fn request_sizes_and_counts_are_bounded() {
    let dir = temp_dir("http-bounds");
    let d = WebDaemon::start(
        &dir,
        "max_clients = 4\nclient_timeout_s = 1.0\nsend_buffer_bytes = 4096\n",
        "",
    );
    let host = format!("Host: {}", d.http);
    // Too many header fields.
    let many: Vec<String> = (0..40).map(|i| format!("X-H{i}: v")).collect();
    let refs: Vec<&str> = many.iter().map(String::as_str).collect();
    assert_eq!(request(d.http, "GET", "/", &refs, None).status, 431);
    // A head over 8 KiB, sent without its end: refused as soon as 8 KiB arrived.
    let mut big = format!("GET / HTTP/1.1\r\n{host}\r\nX-Big: ").into_bytes();
    big.extend(std::iter::repeat_n(b'a', 9000));
    assert_eq!(raw(d.http, &big).status, 431);
    // A body over 64 KiB: refused from its Content-Length, before it is sent.
    let r = raw(
        d.http,
        format!(
            "POST /api/session HTTP/1.1\r\n{host}\r\nContent-Type: application/json\r\nContent-Length: 100000\r\n\r\n"
        )
        .as_bytes(),
    );
    assert_eq!(r.status, 413);
    // Chunked bodies are not taken.
    let r = raw(
        d.http,
        format!("POST /api/session HTTP/1.1\r\n{host}\r\nTransfer-Encoding: chunked\r\n\r\n")
            .as_bytes(),
    );
    assert_eq!(r.status, 501);
    // A client that sends half a request and waits gets 408 after request_timeout_s.
    let mut s = TcpStream::connect(d.http).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    s.write_all(b"GET / HTTP/1.1\r\nHost: x").unwrap();
    let t = Instant::now();
    let mut buf = Vec::new();
    let _ = s.read_to_end(&mut buf);
    assert!(
        String::from_utf8_lossy(&buf).starts_with("HTTP/1.1 408"),
        "{buf:?}"
    );
    assert!(t.elapsed() < Duration::from_secs(5), "{:?}", t.elapsed());

    // Stream clients share [serve] max_clients with TCP.
    let mut open: Vec<Sse> = (0..4)
        .map(|_| Sse::open(d.http, "/events?rate_hz=1", &[]))
        .collect();
    for e in &mut open {
        assert_eq!(e.status, 200);
        assert_eq!(e.event().unwrap()["type"], "hello");
    }
    let r = get(d.http, "/events");
    assert_eq!(r.status, 503);
    assert!(
        r.json()["error"]
            .as_str()
            .unwrap()
            .contains("max_clients = 4")
    );
    drop(open);

    // Idle connections that never send a request: at most max_connections (2 × max(4, 8))
    // at once; the next is answered 503 at once. Idle ones are closed after
    // client_timeout_s (1 s), so an attempt counts only when it took less than 0.8 s; a
    // loaded machine may need several, and at least one must count.
    let mut counted = 0;
    for _ in 0..20 {
        let t = Instant::now();
        let idle: Vec<TcpStream> = (0..16)
            .map(|_| TcpStream::connect(d.http).unwrap())
            .collect();
        std::thread::sleep(Duration::from_millis(100));
        let r = get(d.http, "/");
        if t.elapsed() < Duration::from_millis(800) {
            assert_eq!(r.status, 503, "{}", r.text());
            counted += 1;
        }
        drop(idle);
        if counted > 0 {
            break;
        }
        std::thread::sleep(Duration::from_millis(1100)); // the idle ones time out
    }
    assert!(counted > 0, "no attempt ran within 0.8 s");
    let r = get_ok(d.http, "/", Duration::from_secs(5));
    assert_eq!(r.status, 200);
}

#[test]
fn a_stream_client_that_stops_reading_is_dropped() {
    let dir = temp_dir("http-slow");
    let d = WebDaemon::start(
        &dir,
        "client_timeout_s = 1.0\nsend_buffer_bytes = 4096\n",
        "",
    );
    // Opens the event stream and never reads.
    let mut s = TcpStream::connect(d.http).unwrap();
    s.write_all(format!("GET /events HTTP/1.1\r\nHost: {}\r\n\r\n", d.http).as_bytes())
        .unwrap();
    let t = Instant::now();
    loop {
        let st = get_ok(d.http, "/api/status", Duration::from_secs(5)).json();
        if st["clients_dropped_slow"].as_u64().unwrap() >= 1 {
            break;
        }
        assert!(t.elapsed() < Duration::from_secs(30), "never dropped: {st}");
        std::thread::sleep(Duration::from_millis(200));
    }
    // Others are still served.
    let mut e = Sse::open(d.http, "/events", &[]);
    assert_eq!(e.event().unwrap()["type"], "hello");
}

/// The next line of the daemon's log that `pred` accepts, within `limit`.
fn log_line(
    rx: &std::sync::mpsc::Receiver<String>,
    limit: Duration,
    pred: impl Fn(&str) -> bool,
) -> Option<String> {
    let end = Instant::now() + limit;
    loop {
        let line = rx
            .recv_timeout(end.saturating_duration_since(Instant::now()))
            .ok()?;
        if pred(&line) {
            return Some(line);
        }
    }
}

const ALICE: &str = "alice-token-0123456789";
const BOB: &str = "bob-token-0123456789abc";

/// `imupose init --tls --out DIR` (inside the namespace: its addresses are 127.0.0.1 and
/// 10.213.7.2); returns `DIR/cert.pem`.
fn init_tls(dir: &Path, force: bool) -> PathBuf {
    let mut c = imupose_testkit::bin();
    c.args(["init", "--tls", "--out"]).arg(dir);
    if force {
        c.arg("--force");
    }
    let out = c.output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        text.contains(netns::ADDR),
        "a name of the certificate: {text}"
    );
    assert!(text.contains("--tls-ca"), "how to trust it: {text}");
    dir.join("cert.pem")
}

/// A daemon on 10.213.7.2 (stream and HTTP, ephemeral ports) with TLS and the named
/// tokens `alice`; its directory, certificate and addresses (stream, HTTP).
struct Lan {
    dir: TestDir,
    cert: PathBuf,
    d: WebDaemon,
}

fn lan(tag: &str) -> Lan {
    let dir = temp_dir(tag);
    let cert = init_tls(&dir, false);
    std::fs::write(dir.join("tokens"), format!("# who\nalice {ALICE}\n")).unwrap();
    std::fs::write(dir.join("alice.token"), format!("{ALICE}\n")).unwrap();
    let a = netns::ADDR;
    let cfg = write_replay_config(
        &dir,
        true,
        true,
        &format!(
            "[serve]\ntcp = \"{a}:0\"\nhttp = \"{a}:0\"\ntls_cert = \"cert.pem\"\ntls_key = \"key.pem\"\ntokens_file = \"tokens\"\n"
        ),
    );
    let d = WebDaemon::spawn(&cfg);
    Lan { dir, cert, d }
}

fn bearer(t: &str) -> String {
    format!("Authorization: Bearer {t}")
}

#[test]
fn dashboard_off_loopback_only_over_tls_with_a_token() {
    isolated("dashboard_off_loopback_only_over_tls_with_a_token", || {
        let l = lan("lan-https");
        let h = l.d.http;
        assert_eq!(h.ip().to_string(), netns::ADDR);
        let ok = |p: &str, t: &str| https_request(h, &l.cert, "GET", p, &[&bearer(t)], None);
        // A client that trusts the generated certificate, with the token: the dashboard,
        // the API, the event stream.
        let r = ok("/", ALICE).unwrap();
        assert_eq!(r.status, 200, "{}", r.text());
        assert!(r.text().contains("<html"), "the dashboard");
        let st = get_ok_tls(h, &l.cert, "/api/status");
        assert!(st["tls"]["days_left"].as_f64().unwrap() > 800.0, "{st}");
        assert!(st["tls"]["warning"].is_null(), "{st}");
        assert_eq!(st["tokens"]["names"], serde_json::json!(["alice"]), "{st}");
        let mut e = Sse::open_tls(h, &l.cert, "/events", &[&bearer(ALICE)]).unwrap();
        assert_eq!(e.status, 200);
        assert_eq!(e.event().unwrap()["type"], "hello");
        let line = log_line(&l.d.proc.log, Duration::from_secs(10), |l| {
            l.contains("event stream opened by")
        })
        .expect("the stream's opening in the log");
        assert!(
            line.contains("token `alice`") && !line.contains(ALICE),
            "{line}"
        );
        // The page's own origin is https://HOST.
        let own = format!("Origin: https://{h}");
        let r = https_request(
            h,
            &l.cert,
            "GET",
            "/api/session",
            &[&bearer(ALICE), &own],
            None,
        );
        assert_eq!(r.unwrap().status, 200);
        // Over TLS but without the token, or with another: refused.
        let r = https_request(h, &l.cert, "GET", "/", &[], None).unwrap();
        assert_eq!(r.status, 401);
        assert_eq!(ok("/", BOB).unwrap().status, 401);
        // A client that does not trust it (another machine's certificate): no handshake.
        let other = temp_dir("lan-other");
        let other_cert = init_tls(&other, false);
        let e = https_request(h, &other_cert, "GET", "/", &[&bearer(ALICE)], None).unwrap_err();
        assert!(e.contains("certificate"), "{e}");
        // Plain HTTP on the TLS port: a readable refusal, no data.
        let r = request(h, "GET", &format!("/?token={ALICE}"), &[], None);
        assert_eq!(r.status, 400);
        assert!(
            r.json()["error"].as_str().unwrap().contains("HTTPS"),
            "{}",
            r.text()
        );
        // A session started through the API is logged with the client's address, the
        // token's name and the session id.
        let r = https_request(
            h,
            &l.cert,
            "POST",
            "/api/session",
            &[&bearer(ALICE), "Content-Type: application/json"],
            Some(r#"{"subject":{"height":1.62}}"#),
        )
        .unwrap();
        assert_eq!(r.status, 200, "{}", r.text());
        let id = r.json()["id"].as_str().unwrap().to_string();
        let line = log_line(&l.d.proc.log, Duration::from_secs(10), |l| {
            l.contains("started through the API")
        })
        .expect("the session change in the log");
        assert!(line.contains(&id), "{line}");
        assert!(line.contains(&format!("client {}:", netns::ADDR)), "{line}");
        assert!(line.contains("token `alice`"), "{line}");
        assert!(!line.contains(ALICE), "never the token: {line}");
        // `imupose session` takes --tls-ca and --token-file.
        let out = imupose_testkit::bin()
            .args(["session", "show", "--server", &h.to_string(), "--tls-ca"])
            .arg(&l.cert)
            .arg("--token-file")
            .arg(l.dir.join("alice.token"))
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(String::from_utf8_lossy(&out.stdout).contains(&id));
        let out = imupose_testkit::bin()
            .args(["session", "show", "--server", &h.to_string(), "--tls-ca"])
            .arg(&other_cert)
            .arg("--token-file")
            .arg(l.dir.join("alice.token"))
            .output()
            .unwrap();
        assert!(!out.status.success());
        let e = String::from_utf8_lossy(&out.stderr);
        assert!(e.contains("certificate"), "{e}");
    });
}

/// `GET path` over HTTPS with alice's token until it answers 200 (≤ 10 s): its JSON.
fn get_ok_tls(h: SocketAddr, ca: &Path, path: &str) -> serde_json::Value {
    let t = Instant::now();
    loop {
        let r = https_request(h, ca, "GET", path, &[&bearer(ALICE)], None).unwrap();
        if r.status == 200 {
            return r.json();
        }
        assert!(
            t.elapsed() < Duration::from_secs(10),
            "{path}: {}",
            r.text()
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// What a browser shows: its address, the HTTP status of the page (0 for a page the
/// browser made itself, e.g. a certificate warning), its text, and whether the dashboard's
/// script runs.
fn page_shown(b: &Driver) -> serde_json::Value {
    b.js(
        "const n = performance.getEntriesByType('navigation')[0];
         return {url: location.href, status: n ? n.responseStatus : null, title: document.title,
                 text: document.body ? document.body.innerText.slice(0, 400) : '', app: !!window.imupose};",
    )
}

/// Issue 26 in a browser: Chromium (and chromedriver) inside the namespace with the
/// daemon, on 10.213.7.2 with TLS and named tokens. Trusting the certificate from `imupose
/// init --tls` (`--ignore-certificate-errors-spki-list` with its key's SHA-256: that key
/// only), with the token in the address as the dashboard takes it (`?token=`, app.js
/// `withToken`), the live page streams over HTTPS: samples arrive and the three plots
/// draw. Without the token, or with a wrong one, the daemon's 401 is all the page shows;
/// `http://` on the port gets the 400 saying to use `https://`, no page; a Chromium
/// trusting another certificate's key gets its certificate warning, no page.
#[test]
fn a_browser_reaches_the_dashboard_off_loopback_only_over_tls_with_the_token() {
    isolated(
        "a_browser_reaches_the_dashboard_off_loopback_only_over_tls_with_the_token",
        || {
            let Some((chromedriver, chromium)) = browser_tools(
                "a_browser_reaches_the_dashboard_off_loopback_only_over_tls_with_the_token",
            ) else {
                return;
            };
            let t0 = Instant::now();
            let l = lan("lan-browser");
            let h = l.d.http;
            assert_eq!(h.ip().to_string(), netns::ADDR);
            let trust = |cert: &Path| {
                vec![format!(
                    "--ignore-certificate-errors-spki-list={}",
                    spki_sha256_base64(cert)
                )]
            };
            let b = Driver::start_with(&chromedriver, &chromium, &trust(&l.cert));
            // With the token: the live page, streaming.
            b.goto(&format!("https://{h}/?token={ALICE}")).unwrap();
            b.wait_for(
                "live samples over HTTPS",
                "return !!window.imupose && window.imupose.samples > 100 && document.getElementById('conn').textContent === 'live'",
                Duration::from_secs(20),
            );
            let p = page_shown(&b);
            assert_eq!(p["status"], 200, "{p}");
            assert!(
                p["url"]
                    .as_str()
                    .unwrap()
                    .starts_with(&format!("https://{h}/")),
                "{p}"
            );
            let grab = "return ['plot-ankle','plot-knee','plot-hip'].map(id => document.querySelector('#' + id + ' canvas').toDataURL())";
            let before = b.js(grab);
            let t = Instant::now();
            let after = loop {
                std::thread::sleep(Duration::from_millis(250));
                let now = b.js(grab);
                if (0..3).all(|i| now[i] != before[i]) || t.elapsed() > Duration::from_secs(30) {
                    break now;
                }
            };
            for i in 0..3 {
                assert_ne!(before[i], after[i], "plot {i} did not change over 30 s");
                assert!(after[i].as_str().unwrap().len() > 2000, "plot {i} is drawn");
            }
            let line = log_line(&l.d.proc.log, Duration::from_secs(10), |l| {
                l.contains("event stream opened by")
            })
            .expect("the page's event stream in the log");
            assert!(line.contains("token `alice`"), "{line}");
            b.screenshot(
                &imupose_e2e::browser::screenshot_dir(env!("CARGO_TARGET_TMPDIR"), "http_security")
                    .join("dashboard-over-tls.png"),
            );
            // Without the token, with a wrong one: the daemon's refusal, no dashboard.
            for (url, error) in [
                (format!("https://{h}/"), "token required"),
                (format!("https://{h}/?token={BOB}"), "wrong token"),
            ] {
                b.goto(&url).unwrap();
                let p = page_shown(&b);
                assert_eq!(p["status"], 401, "{url}: {p}");
                assert!(p["text"].as_str().unwrap().contains(error), "{url}: {p}");
                assert_eq!(p["app"], false, "{url}: {p}");
            }
            // Plain HTTP on the port, with the token: a 400 saying to use https://.
            let url = format!("http://{h}/?token={ALICE}");
            b.goto(&url).unwrap();
            let p = page_shown(&b);
            assert_eq!(p["status"], 400, "{url}: {p}");
            assert!(
                p["text"].as_str().unwrap().contains("https://"),
                "{url}: {p}"
            );
            assert_eq!(p["app"], false, "{url}: {p}");
            drop(b);
            // A browser trusting another certificate's key: the certificate warning.
            let other = temp_dir("lan-browser-other");
            let b = Driver::start_with(&chromedriver, &chromium, &trust(&init_tls(&other, false)));
            let url = format!("https://{h}/?token={ALICE}");
            // (chromedriver may report the failed load or the warning page it shows)
            let nav = b.goto(&url);
            let p = page_shown(&b);
            assert!(
                p["url"].as_str().unwrap().starts_with("chrome-error://"),
                "{url}: {nav:?} {p}"
            );
            assert!(
                p["text"]
                    .as_str()
                    .unwrap()
                    .contains("NET::ERR_CERT_AUTHORITY_INVALID"),
                "{url}: {p}"
            );
            assert_eq!(p["app"], false, "{url}: {p}");
            eprintln!(
                "the browser off loopback: {:.1} s",
                t0.elapsed().as_secs_f64()
            );
        },
    );
}

#[test]
fn tcp_stream_off_loopback_needs_tls_and_the_auth_line() {
    isolated(
        "tcp_stream_off_loopback_needs_tls_and_the_auth_line",
        || {
            let l = lan("lan-tcp");
            let s = l.d.proc.addr;
            assert_eq!(s.ip().to_string(), netns::ADDR);
            let auth = |t: &str| format!(r#"{{"type":"auth","token":"{t}"}}"#);
            // With TLS and the token: hello, then samples; the log names the token.
            let mut c =
                StreamClient::connect(s, &l.cert, &[&auth(ALICE), r#"{"rate_hz": 50}"#]).unwrap();
            let h = c.msg();
            assert_eq!(h["type"], "hello", "{h}");
            assert_eq!(h["rate_hz"], 50.0);
            let t = Instant::now();
            while c.msg()["type"] != "sample" {
                assert!(t.elapsed() < Duration::from_secs(10));
            }
            log_line(&l.d.proc.log, Duration::from_secs(10), |l| {
                l.contains("token `alice`") && !l.contains(ALICE)
            })
            .expect("the token's name in the log");
            // With TLS, before the auth line: nothing at all, not even hello.
            let mut quiet = StreamClient::connect(s, &l.cert, &[]).unwrap();
            assert!(quiet.silent_for(Duration::from_millis(800)));
            // A first line that is not auth: an error, then the end.
            let mut c = StreamClient::connect(s, &l.cert, &[r#"{"rate_hz": 10}"#]).unwrap();
            let m = c.msg();
            assert_eq!(m["type"], "error", "{m}");
            assert!(m["message"].as_str().unwrap().contains("auth"), "{m}");
            assert!(c.try_msg().is_none(), "closed");
            // A wrong token likewise.
            let mut c =
                StreamClient::connect(s, &l.cert, &[&auth("wrong-token-0123456789")]).unwrap();
            let m = c.msg();
            assert_eq!(m["message"], "wrong token", "{m}");
            assert!(c.try_msg().is_none(), "closed");
            // A plain-text client: one error line saying it is TLS.
            let mut p = TcpStream::connect(s).unwrap();
            p.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
            p.write_all(format!("{}\n", auth(ALICE)).as_bytes())
                .unwrap();
            let mut got = String::new();
            let _ = p.read_to_string(&mut got);
            assert!(
                got.contains("\"type\":\"error\"") && got.contains("TLS"),
                "{got}"
            );
            assert!(!got.contains("hello"), "{got}");
            // A client that does not trust the certificate: no handshake.
            let other = temp_dir("lan-tcp-other");
            let other_cert = init_tls(&other, false);
            let e = StreamClient::connect(s, &other_cert, &[&auth(ALICE)])
                .err()
                .unwrap();
            assert!(e.contains("certificate"), "{e}");
            // `imupose watch` with --tls-ca and --token-file; without them it is refused.
            let watch = |extra: &[&std::ffi::OsStr]| {
                imupose_testkit::bin()
                    .args([
                        "watch",
                        &s.to_string(),
                        "--plain",
                        "--count",
                        "3",
                        "--rate",
                        "50",
                    ])
                    .args(extra)
                    .output()
                    .unwrap()
            };
            let tok = l.dir.join("alice.token");
            let out = watch(&[
                "--tls-ca".as_ref(),
                l.cert.as_os_str(),
                "--token-file".as_ref(),
                tok.as_os_str(),
            ]);
            let text = String::from_utf8_lossy(&out.stdout);
            assert!(
                out.status.success(),
                "{text}{}",
                String::from_utf8_lossy(&out.stderr)
            );
            assert_eq!(
                text.lines().filter(|l| l.starts_with("seq=")).count(),
                3,
                "{text}"
            );
            let out = watch(&[]);
            assert!(!out.status.success());
            let e = String::from_utf8_lossy(&out.stderr);
            assert!(e.contains("refused") && e.contains("TLS"), "{e}");
            let out = watch(&[
                "--tls-ca".as_ref(),
                other_cert.as_os_str(),
                "--token-file".as_ref(),
                tok.as_os_str(),
            ]);
            assert!(!out.status.success());
            assert!(String::from_utf8_lossy(&out.stderr).contains("certificate"));
        },
    );
}

#[test]
fn failed_tokens_are_limited_and_tokens_and_certificate_reload() {
    isolated(
        "failed_tokens_are_limited_and_tokens_and_certificate_reload",
        || {
            let l = lan("lan-limit");
            let h = l.d.http;
            let s = l.d.proc.addr;
            let get_with = |ca: &Path, t: &str| {
                https_request(h, ca, "GET", "/api/session", &[&bearer(t)], None)
            };
            // A stream open before the reloads lives through them.
            let mut live =
                Sse::open_tls(h, &l.cert, "/events?rate_hz=10", &[&bearer(ALICE)]).unwrap();
            assert_eq!(live.event().unwrap()["type"], "hello");
            // Tokens reload on SIGHUP: bob added, alice kept.
            assert_eq!(get_with(&l.cert, BOB).unwrap().status, 401);
            std::fs::write(l.dir.join("tokens"), format!("alice {ALICE}\nbob {BOB}\n")).unwrap();
            l.d.proc.signal("HUP");
            log_line(&l.d.proc.log, Duration::from_secs(10), |l| {
                l.contains("tokens reloaded (SIGHUP): alice, bob")
            })
            .expect("the reload in the log");
            assert_eq!(get_with(&l.cert, BOB).unwrap().status, 200);
            // A new certificate in place of the old: reloaded on the file change; new
            // handshakes get it, the open stream goes on.
            let old = l.dir.join("old-cert.pem");
            std::fs::copy(&l.cert, &old).unwrap();
            init_tls(&l.dir, true);
            log_line(&l.d.proc.log, Duration::from_secs(10), |l| {
                l.contains("TLS certificate reloaded (file changed)")
            })
            .expect("the certificate reload in the log");
            let e = get_with(&old, ALICE).unwrap_err();
            assert!(
                e.contains("certificate"),
                "the old certificate is gone: {e}"
            );
            assert_eq!(get_with(&l.cert, ALICE).unwrap().status, 200);
            for _ in 0..3 {
                assert!(
                    live.event().is_some(),
                    "the stream lives through the reload"
                );
            }
            // FAIL_BURST wrong tokens from this address (bob's before the reload was
            // the first): 401 each, then 429 for any token (the right one too) on HTTP
            // and on the TCP stream, and the log says so.
            for i in 1..imupose_daemon::net::auth::FAIL_BURST {
                let r = get_with(&l.cert, "wrong-token-0123456789").unwrap();
                assert_eq!(r.status, 401, "attempt {i}: {}", r.text());
            }
            let r = get_with(&l.cert, ALICE).unwrap();
            assert_eq!(r.status, 429, "{}", r.text());
            let wait: u64 = r.header("retry-after").unwrap().parse().unwrap();
            let refill = imupose_daemon::net::auth::FAIL_REFILL.as_secs();
            assert!((1..=refill).contains(&wait), "{wait}");
            assert!(
                r.json()["error"]
                    .as_str()
                    .unwrap()
                    .contains("too many wrong tokens")
            );
            let mut c = StreamClient::connect(
                s,
                &l.cert,
                &[&format!(r#"{{"type":"auth","token":"{ALICE}"}}"#)],
            )
            .unwrap();
            let m = c.msg();
            assert!(
                m["message"]
                    .as_str()
                    .unwrap()
                    .contains("too many wrong tokens"),
                "{m}"
            );
            log_line(&l.d.proc.log, Duration::from_secs(10), |l| {
                l.contains("this address is refused for")
            })
            .expect("the limit in the log");
            // The open stream is not cut by the limit.
            assert!(live.event().is_some());
        },
    );
}

#[test]
fn stream_off_loopback_without_tls_or_token_is_refused_at_start() {
    let dir = temp_dir("tcp-nonloopback");
    std::fs::write(dir.join("token"), format!("{TOKEN}\n")).unwrap();
    let cfg = write_replay_config(
        &dir,
        true,
        true,
        &format!(
            "[serve]\ntcp = \"{}:7600\"\ntoken_file = \"token\"\n",
            netns::ADDR
        ),
    );
    let check = imupose_testkit::bin()
        .arg("check-config")
        .arg(&cfg)
        .output()
        .unwrap();
    let run = imupose_testkit::bin()
        .args(["run", "--config"])
        .arg(&cfg)
        .output()
        .unwrap();
    for out in [&check, &run] {
        assert!(!out.status.success());
        let e = String::from_utf8_lossy(&out.stderr);
        assert!(
            e.contains("serve.tcp") && e.contains("needs TLS and a token"),
            "{e}"
        );
        assert_eq!(e.trim().lines().count(), 1, "one line: {e}");
    }
}

#[test]
fn check_config_reads_the_certificate_and_warns_before_it_expires() {
    // (No address is bound: outside a namespace. The certificate names this machine.)
    let dir = temp_dir("tls-check");
    let other = temp_dir("tls-check-other");
    for (d, days) in [(&dir, "20"), (&other, "30")] {
        let out = imupose_testkit::bin()
            .args(["init", "--tls", "--days", days, "--out"])
            .arg(d.path())
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    std::fs::write(dir.join("token"), format!("{TOKEN}\n")).unwrap();
    let serve = "[serve]\nhttp = \"127.0.0.1:7601\"\ntls_cert = \"cert.pem\"\ntls_key = \"key.pem\"\ntoken_file = \"token\"\n";
    let cfg = write_replay_config(&dir, true, true, serve);
    let out = imupose_testkit::bin()
        .arg("check-config")
        .arg(&cfg)
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{e}");
    assert!(
        e.contains("the TLS certificate") && e.contains("expires in") && e.contains("days"),
        "30 days before: {e}"
    );
    // Another machine's key with this certificate: refused, one line, at check and start.
    std::fs::copy(other.join("key.pem"), dir.join("key.pem")).unwrap();
    for args in [&["check-config"][..], &["run", "--config"][..]] {
        let out = imupose_testkit::bin()
            .args(args)
            .arg(&cfg)
            .output()
            .unwrap();
        assert!(!out.status.success());
        let e = String::from_utf8_lossy(&out.stderr);
        assert!(
            e.contains("the key is not the certificate's"),
            "{args:?}: {e}"
        );
        assert!(!e.contains("panicked"), "{e}");
    }
}

#[test]
fn sighup_never_ends_the_daemon() {
    // Nothing to reload (no certificate, no tokens): `systemctl reload` must still be safe.
    let dir = temp_dir("sighup-plain");
    let mut d = WebDaemon::start(&dir, "", "");
    d.proc.signal("HUP");
    log_line(&d.proc.log, Duration::from_secs(10), |l| {
        l.contains("SIGHUP: no certificate or tokens to reload")
    })
    .expect("the SIGHUP in the log");
    assert!(d.proc.child.try_wait().unwrap().is_none(), "still running");
    assert_eq!(
        get_ok(d.http, "/api/status", Duration::from_secs(5)).status,
        200
    );
}
