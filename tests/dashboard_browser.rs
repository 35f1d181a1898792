//! The dashboard in a real browser: headless Chromium driven through chromedriver (the
//! W3C WebDriver protocol, plain JSON over HTTP) against `imupose run` on a replay in
//! which the thigh sensor falls silent for 4 s of every loop. Checks: the seven angle
//! labels, the three plots changing over 2 s, the stale sensor's warning, a repetition
//! lighting up past a clinician's threshold, and the session form starting a session.
//!
//! Needs Debian's `chromium` and `chromium-driver` (`.ci/run` installs them). Without
//! them the test says so loudly and passes, except under CI=true, where it fails.

use std::net::{SocketAddr, TcpListener};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use imupose_testkit::daemon::{demo_files, write_replay_config_of};
use imupose_testkit::temp_dir;

/// The daemon's stream and dashboard on ephemeral loopback ports.
const SERVE: &str = "[serve]\ntcp = \"127.0.0.1:0\"\nhttp = \"127.0.0.1:0\"";
use imupose_testkit::http::{WebDaemon, get, request};
use serde_json::{Value, json};

/// Where the screenshots go: this test's own `CARGO_TARGET_TMPDIR` (under the target
/// directory cargo uses, wherever `CARGO_TARGET_DIR` points), kept for a look afterwards.
fn screenshot_dir() -> std::path::PathBuf {
    let d = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("dashboard_browser");
    std::fs::create_dir_all(&d).expect("create the screenshot directory");
    d
}

const ELEMENT: &str = "element-6066-11e4-a52e-4f735466cecf";

fn find_on_path(names: &[&str]) -> Option<String> {
    let path = std::env::var_os("PATH")?;
    for dir in std::env::split_paths(&path) {
        for n in names {
            let p = dir.join(n);
            if p.is_file() {
                return Some(p.display().to_string());
            }
        }
    }
    None
}

struct Driver {
    child: Child,
    addr: SocketAddr,
    session: String,
}

impl Driver {
    fn start(chromedriver: &str, chromium: &str) -> Driver {
        let port = TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        let child = Command::new(chromedriver)
            .arg(format!("--port={port}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("spawn chromedriver");
        let addr: SocketAddr = format!("127.0.0.1:{port}").parse().unwrap();
        let t = Instant::now();
        loop {
            if std::net::TcpStream::connect(addr).is_ok()
                && get(addr, "/status").json()["value"]["ready"] == true
            {
                break;
            }
            assert!(
                t.elapsed() < Duration::from_secs(20),
                "chromedriver not ready"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
        let mut d = Driver {
            child,
            addr,
            session: String::new(),
        };
        let caps = json!({"capabilities": {"alwaysMatch": {"goog:chromeOptions": {
            "binary": chromium,
            "args": ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                     "--window-size=1366,768", "--hide-scrollbars"]}}}});
        let v = d.call("POST", "/session", Some(caps));
        d.session = v["sessionId"].as_str().expect("session id").to_string();
        d
    }

    fn call(&self, method: &str, path: &str, body: Option<Value>) -> Value {
        let b = body.map(|b| b.to_string());
        let r = request(
            self.addr,
            method,
            path,
            &["Content-Type: application/json"],
            b.as_deref(),
        );
        let v = r.json();
        assert!(
            r.status == 200,
            "WebDriver {method} {path}: {} {}",
            r.status,
            v
        );
        v["value"].clone()
    }

    fn s(&self, path: &str) -> String {
        format!("/session/{}{path}", self.session)
    }

    fn js(&self, script: &str) -> Value {
        self.call(
            "POST",
            &self.s("/execute/sync"),
            Some(json!({"script": script, "args": []})),
        )
    }

    fn element(&self, css: &str) -> String {
        let v = self.call(
            "POST",
            &self.s("/element"),
            Some(json!({"using": "css selector", "value": css})),
        );
        v[ELEMENT].as_str().expect("element id").to_string()
    }

    fn click(&self, css: &str) {
        let e = self.element(css);
        self.call(
            "POST",
            &self.s(&format!("/element/{e}/click")),
            Some(json!({})),
        );
    }

    fn type_into(&self, css: &str, text: &str) {
        let e = self.element(css);
        self.call(
            "POST",
            &self.s(&format!("/element/{e}/clear")),
            Some(json!({})),
        );
        self.call(
            "POST",
            &self.s(&format!("/element/{e}/value")),
            Some(json!({"text": text})),
        );
    }

    /// Polls `script` (returns true when done) for up to `limit`.
    fn wait_for(&self, what: &str, script: &str, limit: Duration) {
        let t = Instant::now();
        loop {
            if self.js(script) == Value::Bool(true) {
                return;
            }
            assert!(
                t.elapsed() < limit,
                "{what}: not within {limit:?}; page state: {}",
                self.js("return document.body.innerText.slice(0, 1500)")
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    fn screenshot(&self, path: &std::path::Path) {
        let v = self.call("GET", &self.s("/screenshot"), None);
        let b64 = v.as_str().unwrap();
        std::fs::write(path, base64_decode(b64)).unwrap();
    }
}

impl Drop for Driver {
    fn drop(&mut self) {
        if !self.session.is_empty() {
            let _ = request(
                self.addr,
                "DELETE",
                &format!("/session/{}", self.session),
                &[],
                None,
            );
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn base64_decode(s: &str) -> Vec<u8> {
    let val = |c: u8| match c {
        b'A'..=b'Z' => c - b'A',
        b'a'..=b'z' => c - b'a' + 26,
        b'0'..=b'9' => c - b'0' + 52,
        b'+' => 62,
        _ => 63,
    };
    let bytes: Vec<u8> = s
        .bytes()
        .filter(|c| *c != b'=' && !c.is_ascii_whitespace())
        .collect();
    let mut out = Vec::with_capacity(bytes.len() * 3 / 4);
    for c in bytes.chunks(4) {
        let n = c.iter().enumerate().fold(0u32, |acc, (i, b)| {
            acc | (u32::from(val(*b)) << (18 - 6 * i))
        });
        out.push((n >> 16) as u8);
        if c.len() > 2 {
            out.push((n >> 8) as u8);
        }
        if c.len() > 3 {
            out.push(n as u8);
        }
    }
    out
}

/// The demo recording without thigh samples for 6 s ≤ t < 10 s.
fn recording_with_a_silent_thigh(dir: &std::path::Path) -> std::path::PathBuf {
    let (rec, _) = demo_files();
    let text = std::fs::read_to_string(rec).unwrap();
    let out: Vec<&str> = text
        .lines()
        .filter(|l| {
            let mut f = l.split(',');
            match (f.next().and_then(|t| t.parse::<f64>().ok()), f.next()) {
                (Some(t), Some("thigh")) => !(6.0..10.0).contains(&t),
                _ => true,
            }
        })
        .collect();
    let p = dir.join("silent-thigh.csv");
    std::fs::write(&p, out.join("\n") + "\n").unwrap();
    p
}

/// chromedriver and chromium, or `None` (said loudly; a failure under CI=true).
fn browser_tools(test: &str) -> Option<(String, String)> {
    let (Some(chromedriver), Some(chromium)) = (
        find_on_path(&["chromedriver"]),
        find_on_path(&["chromium", "chromium-browser", "google-chrome"]),
    ) else {
        let msg = format!(
            "\n\n==================== BROWSER TEST NOT RUN ====================\n\
             {test} needs `chromium` and `chromedriver` on PATH.\n\
             Install them with:  apt-get update && apt-get install -y chromium chromium-driver\n\
             (.ci/run does this.)\n\
             ==============================================================\n"
        );
        eprintln!("{msg}");
        assert!(
            std::env::var("CI").as_deref() != Ok("true"),
            "no browser under CI=true: {msg}"
        );
        return None;
    };
    Some((chromedriver, chromium))
}

/// The dashboard of `d` in `b` at a `w`×`h` viewport.
fn open_dashboard(b: &Driver, d: &WebDaemon, w: i64, h: i64) {
    set_viewport(b, w, h);
    b.call(
        "POST",
        &b.s("/url"),
        Some(json!({"url": format!("http://{}/", d.http)})),
    );
}

/// Sets the page's viewport (the window less the browser's own frame) to `w`×`h`.
fn set_viewport(b: &Driver, w: i64, h: i64) {
    let chrome = b.js(
        "return [window.outerWidth - window.innerWidth, window.outerHeight - window.innerHeight]",
    );
    b.call(
        "POST",
        &b.s("/window/rect"),
        Some(json!({"width": w + chrome[0].as_i64().unwrap(), "height": h + chrome[1].as_i64().unwrap()})),
    );
}

#[test]
fn dashboard_in_headless_chromium() {
    let Some((chromedriver, chromium)) = browser_tools("dashboard_in_headless_chromium") else {
        return;
    };
    let dir = temp_dir("dashboard-browser");
    let rec = recording_with_a_silent_thigh(&dir);
    let (_, session) = demo_files();
    let cfg = write_replay_config_of(&dir, &rec, &session, true, true, SERVE);
    let d = WebDaemon::spawn(&cfg);
    let b = Driver::start(&chromedriver, &chromium);
    open_dashboard(&b, &d, 1366, 768);

    // The seven angle labels.
    b.wait_for(
        "seven angle labels",
        r#"const l = [...document.querySelectorAll('#angles td:first-child')].map(td => td.textContent.trim());
           return JSON.stringify(l) === JSON.stringify(["ankle internal rotation","ankle adduction","ankle flexion","knee flexion","hip flexion","hip adduction","hip internal rotation"]);"#,
        Duration::from_secs(10),
    );
    b.wait_for(
        "live samples",
        "return window.imupose.samples > 100 && document.getElementById('conn').textContent === 'live'",
        Duration::from_secs(15),
    );
    assert_eq!(
        b.js("return [window.innerWidth, window.innerHeight]"),
        json!([1366, 768])
    );
    // Readable on 1366×768: nothing spills out of the page.
    assert_eq!(
        b.js("return document.documentElement.scrollHeight <= window.innerHeight && document.documentElement.scrollWidth <= window.innerWidth"),
        json!(true),
        "the dashboard fits 1366×768 without scrolling"
    );

    // The three plots change as samples arrive.
    let grab = "return ['plot-ankle','plot-knee','plot-hip'].map(id => document.querySelector('#' + id + ' canvas').toDataURL())";
    let before = b.js(grab);
    // Until all three have redrawn with new data (2 s on a quiet machine; at most 30 s).
    let t_grab = std::time::Instant::now();
    let after = loop {
        std::thread::sleep(Duration::from_millis(250));
        let now = b.js(grab);
        if (0..3).all(|i| now[i] != before[i]) || t_grab.elapsed() > Duration::from_secs(30) {
            break now;
        }
    };
    for i in 0..3 {
        assert_ne!(before[i], after[i], "plot {i} did not change over 30 s");
        assert!(
            before[i].as_str().unwrap().len() > 2000,
            "plot {i} is drawn"
        );
    }

    // The stale thigh sensor shows its warning.
    b.wait_for(
        "stale thigh warning",
        r#"const b = document.getElementById('banner');
           const row = document.querySelector('#sensors tr[data-sensor=thigh] .badge');
           return !b.classList.contains('hidden') && b.textContent.includes('thigh') && row.textContent === 'stale';"#,
        Duration::from_secs(30),
    );
    let shots = screenshot_dir();
    b.screenshot(&shots.join("dashboard-stale.png"));
    b.wait_for(
        "thigh back to streaming",
        "return document.querySelector('#sensors tr[data-sensor=thigh] .badge').textContent === 'streaming'",
        Duration::from_secs(30),
    );

    // A finished repetition crosses a clinician's threshold and lights up.
    b.wait_for(
        "a finished repetition",
        "return window.imupose.reps.length >= 1",
        Duration::from_secs(30),
    );
    assert_eq!(
        b.js("return document.querySelectorAll('#reps tr.over').length"),
        json!(0)
    );
    b.type_into("#thresholds input[name=knee_min]", "170");
    b.wait_for(
        "threshold highlight",
        "return document.querySelectorAll('#reps tr.over td.over').length >= 1",
        Duration::from_secs(5),
    );
    b.screenshot(&shots.join("dashboard-reps.png"));

    // The session form starts a session; the page gets the new hello.
    b.click("#open-session");
    b.type_into("#session-form input[name=height]", "1.62");
    b.type_into("#session-form input[name=patient]", "P-0042");
    b.click("#session-form select[name=leg] option:nth-child(2)");
    b.screenshot(&shots.join("dashboard-session-form.png"));
    b.click("#session-start");
    b.wait_for(
        "session started",
        "return document.getElementById('session-result').textContent.startsWith('session S2-') && document.getElementById('session-id').textContent.startsWith('S2-') && document.getElementById('leg').textContent === 'left'",
        Duration::from_secs(15),
    );
    let s = get(d.http, "/api/session").json();
    assert_eq!(s["session"]["subject"]["height"], 1.62);
    assert_eq!(s["session"]["subject"]["patient"], "P-0042");
    assert_eq!(s["leg"], "left");
    b.click("#session-cancel");
    b.wait_for(
        "samples of the new session",
        "return window.imupose.t.length > 50",
        Duration::from_secs(10),
    );
    b.screenshot(&shots.join("dashboard-new-session.png"));
}

#[test]
fn dashboard_marks_walking_out_of_the_model() {
    let Some((chromedriver, chromium)) = browser_tools("dashboard_marks_walking_out_of_the_model")
    else {
        return;
    };
    // One squat, 3 s of walking and turning, 3 s of quiet standing, looped.
    let dir = temp_dir("dashboard-walk");
    let status = Command::new(imupose_testkit::imupose_bin())
        .args(["simulate", "--squats", "1", "--walk-s", "3", "--out"])
        .arg(&dir)
        .stdout(Stdio::null())
        .status()
        .unwrap();
    assert!(status.success());
    let cfg = write_replay_config_of(
        &dir,
        &dir.join("recording.csv"),
        &dir.join("session.toml"),
        true,
        true,
        SERVE,
    );
    let d = WebDaemon::spawn(&cfg);
    let b = Driver::start(&chromedriver, &chromium);
    open_dashboard(&b, &d, 1366, 768);
    b.wait_for(
        "the out-of-model banner while walking",
        r#"const b = document.getElementById('banner');
           return !b.classList.contains('hidden') && b.textContent.includes('Out of the model');"#,
        Duration::from_secs(30),
    );
    let shots = screenshot_dir();
    b.screenshot(&shots.join("dashboard-out-of-model.png"));
    // The angle rows are greyed (no joint fresh): the chain's angles are not shown. The
    // ankle's three show no number and say why (the stream's null_reason, beside the
    // dash); knee and hip show the free angles (stream `mode` "free", `free_angles`),
    // marked as such.
    b.wait_for(
        "the free angles while walking",
        "return [...document.querySelectorAll('#angles tr')].filter(r => r.cells[1].dataset.reason === 'free (segments)').length === 4",
        Duration::from_secs(10),
    );
    b.screenshot(&shots.join("dashboard-free-mode.png"));
    let rows = b.js(
        "return [...document.querySelectorAll('#angles tr')].map(r => [r.classList.contains('stale'), r.cells[1].textContent, r.cells[1].dataset.reason || ''])",
    );
    let rows = rows.as_array().unwrap();
    assert_eq!(rows.len(), 7, "{rows:?}");
    for (i, r) in rows.iter().enumerate() {
        assert_eq!(r[0], json!(true), "row {i} greyed: {rows:?}");
        if i < 3 {
            assert_eq!(r[1], json!("–"), "{rows:?}");
            assert_eq!(r[2], json!("outside model"), "{rows:?}");
        } else {
            assert!(r[1].as_str().unwrap().ends_with('°'), "{rows:?}");
            assert_eq!(r[2], json!("free (segments)"), "{rows:?}");
        }
    }
    b.wait_for(
        "the banner gone after the quiet standing",
        "return document.getElementById('banner').classList.contains('hidden')",
        Duration::from_secs(15),
    );
    // The daemon's status counts the episode.
    let mut c = imupose_testkit::daemon::Client::connect(d.proc.addr, None);
    let status = imupose_testkit::proc::next_matching(
        &mut c,
        Duration::from_secs(10),
        |_| {},
        |m| m["type"] == "status",
    )
    .expect("a status");
    assert!(
        status["estimator"]["episodes_out_of_model"].as_u64() >= Some(1),
        "{status}"
    );
    assert!(status["estimator"]["frames_out_of_model"].as_u64() > Some(100));
}

/// One definition of a repetition: the live table, computed in the page from the stream,
/// against the session's own report (`<recording>-report/reps.csv`, written by the daemon
/// when the session ends) on the same recorded session. Every repetition the page had
/// finished is in the report with the same start, end and peaks; the report has none
/// the page had finished and missed.
#[test]
fn live_repetitions_are_the_reports() {
    let Some((chromedriver, chromium)) = browser_tools("live_repetitions_are_the_reports") else {
        return;
    };
    let dir = temp_dir("dashboard-reps");
    let recs = dir.join("recordings");
    let (rec, session) = demo_files();
    let cfg = write_replay_config_of(
        &dir,
        &rec,
        &session,
        true,
        true,
        &format!(
            "{SERVE}\n[record]\nenabled = true\ndir = {:?}\n",
            recs.display().to_string()
        ),
    );
    let d = WebDaemon::spawn(&cfg);
    let b = Driver::start(&chromedriver, &chromium);
    open_dashboard(&b, &d, 1366, 768);
    b.wait_for(
        "live samples",
        "return window.imupose.samples > 50",
        Duration::from_secs(15),
    );
    // A new session, recorded from its first sample; the page starts its table afresh.
    let body = r#"{"subject": {"height": 1.72, "sex": "female", "leg": "right"}}"#;
    let r = imupose_testkit::http::post_json(d.http, "/api/session", body);
    assert_eq!(r.status, 200, "{}", r.text());
    let id = r.json()["id"].as_str().unwrap().to_string();
    b.wait_for(
        "the page on the new session",
        &format!("return window.imupose.session === {id:?}"),
        Duration::from_secs(10),
    );
    // Six finished repetitions (about 30 s of the demo's squats), none in progress.
    b.wait_for(
        "six finished repetitions",
        "const s = window.imupose; return s.reps.length >= 6 && s.rep === null",
        Duration::from_secs(90),
    );
    let live =
        b.js("const s = window.imupose; return {t: s.hist.t[s.hist.t.length - 1], reps: s.reps}");
    b.screenshot(&screenshot_dir().join("dashboard-reps-vs-report.png"));
    // The next session ends this one: its report is written beside its recording.
    let r = imupose_testkit::http::post_json(d.http, "/api/session", body);
    assert_eq!(r.status, 200, "{}", r.text());
    let report = recs.join(format!("{id}-report")).join("reps.csv");
    let t = Instant::now();
    while !report.exists() {
        assert!(
            t.elapsed() < Duration::from_secs(60),
            "no report {}",
            report.display()
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    std::thread::sleep(Duration::from_millis(300));
    let text = std::fs::read_to_string(&report).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |n: &str| header.iter().position(|h| *h == n).unwrap();
    let rows: Vec<Vec<f64>> = lines
        .map(|l| {
            l.split(',')
                .map(|v| v.parse::<f64>().unwrap_or(f64::NAN))
                .collect()
        })
        .collect();
    let seen_until = live["t"].as_f64().unwrap();
    let page = live["reps"].as_array().unwrap();
    let finished: Vec<&Vec<f64>> = rows
        .iter()
        .filter(|r| r[col("end_s")] < seen_until - 1.0)
        .collect();
    eprintln!(
        "page: {} repetitions up to t = {seen_until:.2} s; report: {} ({} finished by then)",
        page.len(),
        rows.len(),
        finished.len()
    );
    assert!(
        page.len() == finished.len() || page.len() == finished.len() + 1,
        "the page's count {} vs the report's {} finished by t = {seen_until}: {page:?}\n{text}",
        page.len(),
        finished.len()
    );
    // (a repetition the report has not finished by then, a second before the page's last
    // sample, is provisional on the page: its end may still move; the issue allows that)
    for (i, p) in page.iter().take(finished.len()).enumerate() {
        let r = &rows[i];
        let f = |k: &str| p[k].as_f64().unwrap();
        let close = [
            ("start", f("start"), r[col("start_s")], 0.05),
            ("end", f("end"), r[col("end_s")], 0.05),
            ("peak knee", f("knee"), r[col("peak_knee_flexion_deg")], 0.5),
            (
                "peak hip flexion",
                f("hipFlex"),
                r[col("peak_hip_flexion_deg")],
                0.5,
            ),
            (
                "peak hip adduction",
                f("hipAdd"),
                r[col("peak_hip_adduction_deg")],
                0.5,
            ),
            ("peak FPPA", f("fppa"), r[col("peak_fppa_deg")], 0.5),
        ];
        for (what, live, rep, tol) in close {
            eprintln!("rep {}: {what}: page {live:.3}, report {rep:.3}", i + 1);
            assert!(
                (live - rep).abs() <= tol,
                "rep {}: {what}: page {live} vs report {rep}",
                i + 1
            );
        }
    }
}

/// The page at a wide screen, a clinic laptop and a tablet: every plot at least 150 px high
/// (its plotting area, axes not counted) with at least three labelled y-ticks, nothing
/// wider or taller than its box, no page scrolling; a screenshot of each size.
#[test]
fn dashboard_reads_at_1920_1366_and_1024() {
    let Some((chromedriver, chromium)) = browser_tools("dashboard_reads_at_1920_1366_and_1024")
    else {
        return;
    };
    let dir = temp_dir("dashboard-sizes");
    let rec = recording_with_a_silent_thigh(&dir);
    let (_, session) = demo_files();
    let cfg = write_replay_config_of(&dir, &rec, &session, true, true, SERVE);
    let d = WebDaemon::spawn(&cfg);
    let b = Driver::start(&chromedriver, &chromium);
    let shots = screenshot_dir();
    for (w, h) in [(1920, 1080), (1366, 768), (1024, 768)] {
        open_dashboard(&b, &d, w, h);
        b.wait_for(
            "live samples over 6 s",
            "const s = window.imupose; return s.samples > 300 && s.t.length > 2 && s.t[s.t.length - 1] - s.t[0] > 6",
            Duration::from_secs(20),
        );
        // a redraw at this size with data (≈ 15 frames per second)
        std::thread::sleep(Duration::from_millis(400));
        assert_eq!(
            b.js("return [window.innerWidth, window.innerHeight]"),
            json!([w, h])
        );
        let plots = b.js(
            r#"return window.imupose.plots.map(p => {
                 const over = p.el.querySelector('.u-over').getBoundingClientRect();
                 const ax = p.u.axes[1];
                 const [lo, hi] = [p.u.scales.y.min, p.u.scales.y.max];
                 const labelled = (ax._splits || []).filter((v, i) => v >= lo && v <= hi && ax._values && ax._values[i] != null && String(ax._values[i]).trim() !== '');
                 return {id: p.el.id, area: over.height, height: p.u.height, width: over.width, ticks: labelled.length, labels: ax._values};
               })"#,
        );
        eprintln!("{w}×{h}: {plots}");
        for p in plots.as_array().unwrap() {
            assert!(
                p["area"].as_f64().unwrap() >= 150.0,
                "{w}×{h}: {} plotting area {} px high",
                p["id"],
                p["area"]
            );
            assert!(
                p["ticks"].as_u64().unwrap() >= 3,
                "{w}×{h}: {} has {} labelled y-ticks: {}",
                p["id"],
                p["ticks"],
                p["labels"]
            );
        }
        let overflow = b.js(
            r#"const bad = [];
               const de = document.documentElement;
               if (de.scrollHeight > innerHeight || de.scrollWidth > innerWidth) bad.push(`page ${de.scrollWidth}×${de.scrollHeight}`);
               for (const el of document.querySelectorAll('header, header *, main, main *')) {
                 if (el.closest('.modal') || el.closest('.reps-wrap')) continue;
                 const r = el.getBoundingClientRect();
                 if (r.width === 0 && r.height === 0) continue;
                 const name = el.tagName.toLowerCase() + (el.id ? '#' + el.id : '') + (el.className && typeof el.className === 'string' ? '.' + el.className.split(' ').join('.') : '');
                 if (r.right > innerWidth + 0.5 || r.bottom > innerHeight + 0.5 || r.left < -0.5 || r.top < -0.5) bad.push(`${name} outside the window`);
                 const cs = getComputedStyle(el);
                 if (el.scrollWidth > el.clientWidth + 1 && cs.overflowX !== 'visible' && el.clientWidth > 0) bad.push(`${name} clips its content's width (${el.scrollWidth} > ${el.clientWidth})`);
                 if (el.matches('.card, aside, .plot') && el.scrollHeight > el.clientHeight + 1) bad.push(`${name} clips its content's height (${el.scrollHeight} > ${el.clientHeight})`);
               }
               return bad;"#,
        );
        assert_eq!(overflow, json!([]), "{w}×{h}: overflow");
        b.screenshot(&shots.join(format!("dashboard-{w}x{h}.png")));
    }
}
