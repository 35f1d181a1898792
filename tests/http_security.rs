//! The HTTP surface's security (docs/dashboard.md): token on HTTP, SSE and WebSocket,
//! `Origin` and `Host` checks, a non-loopback address refused without a token, and the
//! bounds on request heads, header counts, bodies, connections, slow senders and slow
//! readers.

use std::io::{Read, Write};
use std::net::TcpStream;
use std::time::{Duration, Instant};

use imupose_testkit::daemon::write_replay_config;
use imupose_testkit::http::{Sse, WebDaemon, Ws, get, get_ok, raw, request};
use imupose_testkit::temp_dir;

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
