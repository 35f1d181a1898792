//! The HTTP server of `imupose run` on the demo replay: dashboard assets, Server-Sent
//! Events, WebSocket, the JSON API and patient sessions (a new estimator, a new recording
//! and a new `hello` on every open connection), and the bad requests that change nothing.

use std::time::{Duration, Instant};

use imupose_testkit::daemon::Client;
use imupose_testkit::http::{Sse, WebDaemon, Ws, get, get_ok, post_json, request};
use imupose_testkit::temp_dir;

#[test]
fn dashboard_assets_status_and_errors() {
    let dir = temp_dir("http-assets");
    let d = WebDaemon::start(&dir, "", "");
    let r = get(d.http, "/");
    assert_eq!(r.status, 200);
    assert!(r.header("content-type").unwrap().starts_with("text/html"));
    assert!(r.text().contains("<title>imupose"), "{}", r.text());
    assert!(r.header("content-security-policy").is_some());
    for (p, ty) in [
        ("/app.js", "text/javascript"),
        ("/style.css", "text/css"),
        ("/uPlot.iife.min.js", "text/javascript"),
        ("/uPlot.min.css", "text/css"),
    ] {
        let r = get(d.http, p);
        assert_eq!(r.status, 200, "{p}");
        assert!(r.header("content-type").unwrap().starts_with(ty), "{p}");
        assert!(r.body.len() > 1000, "{p}");
    }
    let s = get_ok(d.http, "/api/status", Duration::from_secs(5));
    assert_eq!(s.status, 200, "{}", s.text());
    assert_eq!(s.json()["type"], "status");
    assert_eq!(s.json()["sensors"]["tibia"]["state"], "streaming");
    let j = get(d.http, "/api/session").json();
    assert!(j["id"].as_str().unwrap().starts_with("S1-"), "{j}");
    assert_eq!(j["session"]["subject"]["height"], 1.72);
    let r = get(d.http, "/nope");
    assert_eq!(r.status, 404);
    assert!(r.json()["error"].as_str().unwrap().contains("/nope"));
    assert_eq!(
        request(d.http, "DELETE", "/api/session", &[], None).status,
        405
    );
    assert_eq!(get(d.http, "/../../etc/passwd").status, 404);
}

#[test]
fn the_formats_reference_is_served_as_the_file_in_the_repository() {
    let dir = temp_dir("http-docs");
    let d = WebDaemon::start(&dir, "", "");
    let r = get(d.http, "/docs/formats.md");
    assert_eq!(r.status, 200);
    assert!(
        r.header("content-type")
            .unwrap()
            .starts_with("text/markdown"),
        "{:?}",
        r.header("content-type")
    );
    let file = std::fs::read(imupose_testkit::repo_root().join("docs/formats.md")).unwrap();
    assert!(
        r.body == file,
        "GET /docs/formats.md differs from docs/formats.md (rebuild the binary)"
    );
    assert_eq!(get(d.http, "/docs/nope.md").status, 404);
    assert_eq!(
        request(d.http, "POST", "/docs/formats.md", &[], None).status,
        405
    );
}

#[test]
fn server_sent_events_carry_the_stream() {
    let dir = temp_dir("http-sse");
    let d = WebDaemon::start(&dir, "", "");
    let mut e = Sse::open(d.http, "/events?rate_hz=10", &[]);
    assert_eq!(e.status, 200);
    let h = e.event().unwrap();
    assert_eq!(h["type"], "hello");
    assert_eq!(h["rate_hz"], 10.0);
    assert_eq!(h["angles"].as_array().unwrap().len(), 7);
    let (mut samples, mut status) = (0, 0);
    let t = Instant::now();
    while (samples < 15 || status < 1) && t.elapsed() < Duration::from_secs(10) {
        let m = e.event().unwrap();
        match m["type"].as_str().unwrap() {
            "sample" => {
                assert_eq!(
                    m["seq"].as_u64().unwrap() % 20,
                    0,
                    "10 Hz = every 20th step"
                );
                samples += 1;
            }
            "status" => status += 1,
            _ => {}
        }
    }
    assert!(
        samples >= 15 && status >= 1,
        "{samples} samples, {status} status"
    );
    assert_eq!(get(d.http, "/events?rate_hz=-3").status, 400);
}

#[test]
fn websocket_carries_the_stream_and_takes_rate_requests() {
    let dir = temp_dir("http-ws");
    let d = WebDaemon::start(&dir, "", "");
    let mut w = Ws::open(d.http, "/ws", &[]).expect("upgrade");
    // RFC 6455 §1.3's key and accept value (header names are case-insensitive).
    assert_eq!(
        w.header("sec-websocket-accept"),
        Some("s3pPLMBiTxaQ9kYGzzhZRbK+xOo="),
        "{}",
        w.head
    );
    assert_eq!(w.msg().unwrap()["type"], "hello");
    w.send(1, br#"{"rate_hz": 50}"#);
    let t = Instant::now();
    let mut after_rate = 0;
    let mut rate_seen = false;
    while after_rate < 20 && t.elapsed() < Duration::from_secs(10) {
        let m = w.msg().unwrap();
        if m["type"] == "rate" {
            assert_eq!(m["rate_hz"], 50.0);
            rate_seen = true;
        } else if m["type"] == "sample" && rate_seen {
            assert_eq!(m["seq"].as_u64().unwrap() % 4, 0);
            after_rate += 1;
        }
    }
    assert_eq!(after_rate, 20);
    w.send(1, b"not json");
    loop {
        let m = w.msg().unwrap();
        if m["type"] == "error" {
            break;
        }
    }
    w.send(9, b"hi");
    loop {
        let (op, p) = w.frame().unwrap();
        if op == 0xA {
            assert_eq!(p, b"hi");
            break;
        }
    }
    // A message over 4 KiB closes the connection with an error first.
    w.send(1, &[b' '; 5000]);
    let mut saw_error = false;
    while let Some((op, p)) = w.frame() {
        if op == 1 && String::from_utf8_lossy(&p).contains("longer than 4096") {
            saw_error = true;
        }
        if op == 8 {
            break;
        }
    }
    assert!(saw_error);
}

#[test]
fn a_new_session_restarts_the_estimator_and_says_hello_again() {
    let dir = temp_dir("http-session");
    let rec = dir.join("rec");
    let d = WebDaemon::start(
        &dir,
        "",
        &format!(
            "[record]\nenabled = true\ndir = {:?}\n",
            rec.display().to_string()
        ),
    );
    let mut tcp = Client::connect(d.proc.addr, Some(r#"{"rate_hz": 20}"#));
    assert_eq!(tcp.msg()["session"].as_str().unwrap()[..3], *"S1-");
    let mut sse = Sse::open(d.http, "/events?rate_hz=20", &[]);
    assert_eq!(sse.event().unwrap()["type"], "hello");
    let mut ws = Ws::open(d.http, "/ws?rate_hz=20", &[]).unwrap();
    assert_eq!(ws.msg().unwrap()["type"], "hello");
    tcp.next_sample();
    let before = get(d.http, "/api/session").json();

    // Bad requests: a 4xx with a one-line reason, and nothing changes.
    for (body, code, needle) in [
        (r#"{"subject":{"height":9}}"#, 400, "out of range"),
        (r#"{"subject":{"sex":"female"}}"#, 400, "subject.height"),
        (r#"{"subject":{"height":1.7,"leg":"middle"}}"#, 400, "leg"),
        (r#"{"subject":{"height":1.7},"colour":1}"#, 400, "colour"),
        ("{not json", 400, "not JSON"),
        (
            r#"{"subject":{"height":1.7},"calibration":{"recording":"/nonexistent.csv"}}"#,
            422,
            "nonexistent",
        ),
        (
            r#"{"subject":{"height":1.7},"calibration":{"recording":"last"}}"#,
            409,
            "calibration",
        ),
    ] {
        let r = post_json(d.http, "/api/session", body);
        assert_eq!(r.status, code, "{body}: {}", r.text());
        let e = r.json()["error"].as_str().unwrap().to_string();
        assert!(e.contains(needle), "{body}: {e}");
        assert!(!e.contains('\n'));
    }
    let r = request(
        d.http,
        "POST",
        "/api/session",
        &["Content-Type: text/plain"],
        Some(r#"{"subject":{"height":1.6}}"#),
    );
    assert_eq!(r.status, 415);
    assert_eq!(
        get(d.http, "/api/session").json(),
        before,
        "nothing changed"
    );

    // A good one.
    let r = post_json(
        d.http,
        "/api/session",
        r#"{"subject":{"height":1.6,"sex":"female","leg":"left"}}"#,
    );
    assert_eq!(r.status, 200, "{}", r.text());
    let j = r.json();
    let id = j["id"].as_str().unwrap().to_string();
    assert!(id.starts_with("S2-"), "{j}");
    assert_eq!(j["leg"], "left");
    assert_eq!(j["session"]["subject"]["height"], 1.6);
    let file = j["recording"].as_str().expect("a recording").to_string();
    assert!(
        file.contains(&id),
        "recording named by the session id: {file}"
    );
    assert!(std::path::Path::new(&file).exists());

    // Every open connection gets the new hello, then samples of the new session.
    let hello_then_sample = |next: &mut dyn FnMut() -> serde_json::Value| {
        let t = Instant::now();
        loop {
            assert!(t.elapsed() < Duration::from_secs(10), "no new hello");
            let m = next();
            if m["type"] == "hello" {
                assert_eq!(m["session"], id.as_str());
                assert_eq!(m["leg"], "left");
                assert_eq!(m["rate_hz"], 20.0, "each client keeps its rate");
                break;
            }
        }
        loop {
            let m = next();
            if m["type"] == "sample" {
                break;
            }
        }
    };
    hello_then_sample(&mut || tcp.msg());
    hello_then_sample(&mut || sse.event().unwrap());
    hello_then_sample(&mut || ws.msg().unwrap());
    // The new recording fills.
    let t = Instant::now();
    while std::fs::metadata(&file).unwrap().len() < 10_000 {
        assert!(
            t.elapsed() < Duration::from_secs(10),
            "recording does not grow"
        );
        std::thread::sleep(Duration::from_millis(50));
    }

    // The CLI does the same.
    let out = std::process::Command::new(imupose_testkit::imupose_bin())
        .args(["session", "start", "--server"])
        .arg(d.http.to_string())
        .args(["--height", "1.70", "--sex", "male", "--leg", "right"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let j: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(j["id"].as_str().unwrap().starts_with("S3-"), "{j}");
    let out = std::process::Command::new(imupose_testkit::imupose_bin())
        .args(["session", "start", "--server"])
        .arg(d.http.to_string())
        .args(["--height", "7"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("400") && err.contains("out of range"), "{err}");
    // Two recordings of the API sessions besides the first one (the end-of-session
    // reports, `<recording>-report/`, are written beside them in the background).
    let n = std::fs::read_dir(&rec)
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .is_ok_and(|e| e.path().extension().is_some_and(|x| x == "csv"))
        })
        .count();
    assert_eq!(n, 3, "first session + S2 + S3");
}

#[test]
fn guided_calibration_steps() {
    // The daemon replays the demo's calibration recording (table 0–4 s, carried to the
    // body 4–14 s, quiet standing from 14 s): the dashboard's three steps, in real time.
    let dir = temp_dir("http-calibration");
    let root = imupose_testkit::repo_root();
    let cfg = dir.join("imupose.toml");
    std::fs::write(
        &cfg,
        format!(
            "session = {:?}\n[serve]\ntcp = \"127.0.0.1:0\"\nhttp = \"127.0.0.1:0\"\n[record]\nenabled = true\ndir = {:?}\n[replay]\nrecording = {:?}\nrealtime = true\nloop = true\n",
            root.join("config/demo/session.toml").display().to_string(),
            dir.join("rec").display().to_string(),
            root.join("config/demo/calibration.csv").display().to_string(),
        ),
    )
    .unwrap();
    let d = WebDaemon::spawn(&cfg);
    let cal = |body: &str| {
        let r = post_json(d.http, "/api/calibration", body);
        assert_eq!(r.status, 200, "{body}: {}", r.text());
        r.json()
    };
    let wait = |what: &str, ok: &dyn Fn(&serde_json::Value) -> bool| {
        let t = Instant::now();
        loop {
            let c = get(d.http, "/api/calibration").json();
            if ok(&c) {
                return c;
            }
            assert!(t.elapsed() < Duration::from_secs(25), "{what}: {c}");
            std::thread::sleep(Duration::from_millis(100));
        }
    };
    assert_eq!(get(d.http, "/api/calibration").json()["phase"], "idle");
    assert_eq!(
        post_json(d.http, "/api/calibration", r#"{"action":"finish"}"#).status,
        409
    );
    assert_eq!(
        post_json(d.http, "/api/calibration", r#"{"nope":1}"#).status,
        400
    );
    let c = cal(r#"{"action":"begin"}"#);
    assert_eq!(c["phase"], "table");
    assert_eq!(c["steps"][0]["state"], "in progress", "{c}");
    assert_eq!(c["steps"][1]["state"], "pending");
    wait("table still", &|c| c["steps"][0]["state"] == "ready");
    let c = cal(r#"{"action":"body"}"#);
    assert_eq!(c["steps"][0]["state"], "done");
    assert_eq!(c["steps"][1]["state"], "ready");
    wait("carried onto the body", &|c| {
        c["duration_s"].as_f64().unwrap() > 14.3
    });
    let c = cal(r#"{"action":"standing"}"#);
    assert_eq!(c["steps"][2]["state"], "in progress", "{c}");
    wait("standing still", &|c| c["steps"][2]["state"] == "ready");
    let c = cal(r#"{"action":"finish"}"#);
    assert_eq!(c["phase"], "done", "{c}");
    assert!(
        c["message"].as_str().unwrap().starts_with("calibrated"),
        "{c}"
    );
    let file = c["last"].as_str().unwrap().to_string();
    assert!(std::path::Path::new(&file).exists());
    // A session that uses it.
    let r = post_json(
        d.http,
        "/api/session",
        r#"{"subject":{"height":1.72},"calibration":{"recording":"last"}}"#,
    );
    assert_eq!(r.status, 200, "{}", r.text());
    assert_eq!(r.json()["calibration"], file.as_str());
}
