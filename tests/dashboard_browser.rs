//! The dashboard in a real browser: headless Chromium driven through chromedriver (the
//! W3C WebDriver protocol, plain JSON over HTTP) against `imupose run` on a replay in
//! which the thigh sensor falls silent for 4 s of every loop. Checks: the seven angle
//! labels, the three plots changing over 2 s, the stale sensor's warning, a repetition
//! lighting up past a clinician's threshold, and the session form starting a session.
//! And the History view (`history_of_five_emulated_sessions`): five sessions of one
//! patient made by `imupose run` on `imupose emulate`, read back through the archive's
//! routes and shown at three screen sizes; and the same History on PostgreSQL
//! (`history_of_two_stations_on_postgresql`): two stations' sessions of one patient in
//! one station's History, with their station column. The WebDriver client is
//! `imupose_e2e::browser` (tests/support/browser.rs).
//!
//! Needs Debian's `chromium` and `chromium-driver` (`.ci/run` installs them). Without
//! them the test says so loudly and passes, except under CI=true, where it fails.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use imupose_e2e::browser::{Driver, browser_tools};
use imupose_testkit::daemon::{demo_files, write_replay_config_of};
use imupose_testkit::pg::PgServer;
use imupose_testkit::temp_dir;

/// The daemon's stream and dashboard on ephemeral loopback ports.
const SERVE: &str = "[serve]\ntcp = \"127.0.0.1:0\"\nhttp = \"127.0.0.1:0\"";
use imupose_testkit::http::{WebDaemon, get, request};
use serde_json::{Value, json};

/// Where the screenshots go: this test's own `CARGO_TARGET_TMPDIR` (under the target
/// directory cargo uses, wherever `CARGO_TARGET_DIR` points), kept for a look afterwards.
fn screenshot_dir() -> std::path::PathBuf {
    imupose_e2e::browser::screenshot_dir(env!("CARGO_TARGET_TMPDIR"), "dashboard_browser")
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

/// The dashboard of `d` in `b` at a `w`×`h` viewport.
fn open_dashboard(b: &Driver, d: &WebDaemon, w: i64, h: i64) {
    b.set_viewport(w, h);
    b.call(
        "POST",
        &b.s("/url"),
        Some(json!({"url": format!("http://{}/", d.http)})),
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
    // (the rows as one snapshot, taken in the same script that sees the four free ones:
    // read a moment later on a loaded machine, the walk was over and the rows back)
    let t = Instant::now();
    let rows = loop {
        let rows = b.js(
            "const rows = [...document.querySelectorAll('#angles tr')].map(r => [r.classList.contains('stale'), r.cells[1].textContent, r.cells[1].dataset.reason || '']);
             return rows.filter(r => r[2] === 'free (segments)').length === 4 ? rows : null;",
        );
        if !rows.is_null() {
            break rows;
        }
        assert!(
            t.elapsed() < Duration::from_secs(10),
            "the free angles while walking: not within 10 s; page state: {}",
            b.js("return document.body.innerText.slice(0, 1500)")
        );
        std::thread::sleep(Duration::from_millis(100));
    };
    b.screenshot(&shots.join("dashboard-free-mode.png"));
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
                 const idx = (ax._splits || []).map((v, i) => i).filter((i) => { const v = ax._splits[i]; return v >= lo && v <= hi && ax._values && ax._values[i] != null && String(ax._values[i]).trim() !== ''; });
                 // each label the tick's own value, not a rounding of it ("0.3" at 0.25)
                 const inexact = idx.filter((i) => Math.abs(parseFloat(ax._values[i]) - ax._splits[i]) > 1e-6).map((i) => `${ax._values[i]} at ${ax._splits[i]}`);
                 return {id: p.el.id, area: over.height, height: p.u.height, width: over.width, ticks: idx.length, labels: ax._values, inexact};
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
            assert_eq!(
                p["inexact"],
                json!([]),
                "{w}×{h}: {}'s y labels are not their ticks' values",
                p["id"]
            );
        }
        let overflow = b.js(OVERFLOW_JS);
        assert_eq!(overflow, json!([]), "{w}×{h}: overflow");
        // The side column's height may not depend on what its rows show: every angle a
        // number, every angle a dash with the longest reason, every sensor each badge (the
        // live page switches between them; a 4 px growth once overflowed 1024×768).
        let heights = b.js(
            r#"const aside = document.querySelector('aside');
               const cells = [...document.querySelectorAll('#angles td.val')];
               const states = [...document.querySelectorAll('#sensors td.state')];
               const saved = cells.map((c) => [c.textContent, c.dataset.reason, c.className]);
               const savedS = states.map((c) => c.innerHTML);
               const out = {};
               const kids = [...aside.children];
               const measure = (name) => { out[name] = [kids[kids.length - 1].getBoundingClientRect().bottom - kids[0].getBoundingClientRect().top, aside.clientHeight]; };
               measure('as shown');
               cells.forEach((c) => { c.textContent = '-123.4'; delete c.dataset.reason; });
               measure('numbers');
               cells.forEach((c) => { c.textContent = '–'; c.dataset.reason = 'out of the model'; });
               measure('reasons');
               for (const st of ['streaming', 'stale', 'absent']) {
                 states.forEach((c) => { c.innerHTML = `<span class="badge ${st}">${st}</span>`; });
                 measure(st);
               }
               cells.forEach((c, i) => { c.textContent = saved[i][0]; if (saved[i][1] == null) delete c.dataset.reason; else c.dataset.reason = saved[i][1]; c.className = saved[i][2]; });
               states.forEach((c, i) => { c.innerHTML = savedS[i]; });
               return out;"#,
        );
        eprintln!("{w}×{h}: side column [content, box] px: {heights}");
        let heights = heights.as_object().unwrap();
        let first = &heights["as shown"];
        for (state, hc) in heights {
            assert_eq!(
                hc, first,
                "{w}×{h}: the side column is {hc} px with {state}, {first} as shown"
            );
            assert!(
                hc[0].as_f64().unwrap() <= hc[1].as_f64().unwrap() + 1.0,
                "{w}×{h}: the side column clips its content with {state}: {hc}"
            );
        }
        b.screenshot(&shots.join(format!("dashboard-{w}x{h}.png")));
        // The worst banner the page can show (a stale sensor, out of the model and the
        // mount check's warning at once) takes rows from the page: everything must still
        // fit. Its renderer is held off meanwhile, so that a status message does not
        // replace it before the check.
        b.js(&format!(
            r#"window.renderBannerLive = renderBanner; renderBanner = () => {{}};
               const el = document.getElementById('banner');
               el.textContent = {};
               el.classList.remove('hidden');
               resizePlots();
               return true;"#,
            json!(worst_banner())
        ));
        std::thread::sleep(Duration::from_millis(400));
        let overflow = b.js(OVERFLOW_JS);
        let banner_h =
            b.js("return document.getElementById('banner').getBoundingClientRect().height");
        eprintln!("{w}×{h}: the worst banner is {banner_h} px high");
        assert_eq!(
            overflow,
            json!([]),
            "{w}×{h}: overflow under the worst banner"
        );
        b.screenshot(&shots.join(format!("dashboard-{w}x{h}-banner.png")));
        b.js("renderBanner = window.renderBannerLive; renderBanner(); return true;");
    }
}

/// The page's longest banner: every part of `renderBanner` at once, the mount check's
/// warning as the daemon words it.
fn worst_banner() -> String {
    let warning = imupose_daemon::mount_move_warning(&imupose_pipeline::estimator::MountMoves {
        count: 3,
        last_deg: 12.3,
        last_time_s: 1234.5,
        ..Default::default()
    });
    format!(
        "Sensor stale: tibia (no data for 12.3 s), thigh (no data for 12.3 s): angles downstream are predicted only.  ·  \
         Out of the model (the foot left the floor: walking, turning): angles are not valid until the patient stands still for a moment.  ·  \
         Warning: {warning}"
    )
}

/// Everything in the header and the live view that is outside the window or clips its
/// content (the repetitions' table and modals may scroll).
const OVERFLOW_JS: &str = r#"const bad = [];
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
               return bad;"#;

/// The History view's patient.
const PATIENT: &str = "P-0042";

/// `imupose run` on `imupose emulate` (a dongle with the three sensors, replaying two of
/// the demo's squats, looping), recording into `recs`, with `archive` appended to its
/// config (empty: the SQLite index beside the recordings; an `[archive]` table: a
/// server). Makes the sessions of `plan` (patient, height in m; all male, right leg): the
/// first is the config's session, started with the daemon, each next one started through
/// the API at the start of the next loop (its standing), ending the one before; the last
/// stays live. Returns the daemon and its emulator once the last is started.
fn emulated_sessions(
    dir: &std::path::Path,
    recs: &std::path::Path,
    archive: &str,
    plan: &[(&str, f64)],
) -> (WebDaemon, imupose_e2e::pty::EmulatorProcess) {
    // The demo from 1.0 s to 9.95 s: 2 s of quiet standing, two squats (3.3 s each),
    // back at standing, re-timed from 0; the emulator loops it (period: the last time plus
    // a step), and each session starts at a loop's beginning (a session recorded from a
    // standing start, as the estimator and the report expect).
    let (demo, _) = demo_files();
    let two_squats = dir.join("two-squats.csv");
    let text = std::fs::read_to_string(demo).unwrap();
    let mut kept = String::new();
    let mut last = 0.0f64;
    for l in text.lines() {
        match l.split_once(',') {
            Some((t, rest)) if t.parse::<f64>().is_ok() => {
                let t: f64 = t.parse().unwrap();
                if (1.0..9.95).contains(&t) {
                    last = last.max(t - 1.0);
                    kept.push_str(&format!("{:.6},{rest}\n", t - 1.0));
                }
            }
            _ => {
                kept.push_str(l);
                kept.push('\n');
            }
        }
    }
    std::fs::write(&two_squats, kept).unwrap();
    let loop_s = last + 0.005;
    let link = dir.join("dongle");
    let t_emu = Instant::now();
    let emu = imupose_e2e::pty::EmulatorProcess::spawn(
        &link,
        &[
            "--dongle",
            "--sensors",
            "tibia,thigh,back",
            "--recording",
            &two_squats.display().to_string(),
        ],
    )
    .expect("spawn the emulator");
    let (first, rest) = plan.split_first().expect("at least one session");
    let session = dir.join("session.toml");
    std::fs::write(
        &session,
        format!(
            "[subject]\nheight = {:.2}\nsex = \"male\"\nleg = \"right\"\npatient = \"{}\"\n",
            first.1, first.0
        ),
    )
    .unwrap();
    let cfg = dir.join("imupose.toml");
    std::fs::write(
        &cfg,
        format!(
            "session = {:?}\n{SERVE}\n[record]\nenabled = true\ndir = {:?}\n[sensors]\nstream_interval_us = 10000\n[[dongle]]\nport = {:?}\nsensors = {{ tibia = 0, thigh = 1, back = 2 }}\n{archive}",
            session.display().to_string(),
            recs.display().to_string(),
            link.display().to_string()
        ),
    )
    .unwrap();
    // the config's session starts with the daemon, in the first loop's standing
    let d = WebDaemon::spawn(&cfg);
    let up = t_emu.elapsed();
    eprintln!("emulator and daemon up in {:.2} s", up.as_secs_f64());
    assert!(
        up < Duration::from_secs_f64(1.6),
        "the daemon took {up:?} to start: its first session would miss the standing"
    );
    for (k, (patient, height)) in rest.iter().enumerate() {
        // at the start of loop k + 1 (its standing), the emulator's track time
        let at = Duration::from_secs_f64((k + 1) as f64 * loop_s + 0.3);
        std::thread::sleep(at.saturating_sub(t_emu.elapsed()));
        let body = format!(
            r#"{{"subject": {{"height": {height}, "sex": "male", "leg": "right", "patient": "{patient}"}}}}"#
        );
        let r = imupose_testkit::http::post_json(d.http, "/api/session", &body);
        assert_eq!(r.status, 200, "{}", r.text());
    }
    (d, emu)
}

/// [`PATIENT`]'s sessions as `d`'s archive lists them (`GET
/// /api/patients/{id}/sessions`, oldest first), once there are `n`, all ended with their
/// metrics (the ended sessions' reports and metrics are made on a worker; ≤ 40 s).
fn indexed_sessions(d: &WebDaemon, n: usize) -> Vec<Value> {
    let t = Instant::now();
    let path = format!("/api/patients/{PATIENT}/sessions");
    loop {
        let r = get(d.http, &path);
        if r.status == 200 {
            let s = r.json()["sessions"].as_array().unwrap().clone();
            if s.len() == n
                && s.iter()
                    .all(|s| s["state"] == "ended" && s["software"].is_string())
            {
                return s;
            }
        }
        assert!(
            t.elapsed() < Duration::from_secs(40),
            "{n} indexed sessions: {} {}",
            r.status,
            r.text()
        );
        std::thread::sleep(Duration::from_millis(250));
    }
}

/// The sessions' archive ids.
fn ids_of(sessions: &[Value]) -> Vec<String> {
    sessions
        .iter()
        .map(|s| s["id"].as_str().unwrap().to_string())
        .collect()
}

/// The History view of `d` in `b`, on [`PATIENT`], whose `sessions` (as the API lists
/// them; each with repetitions) are shown: at 1920×1080, 1366×768 and 1024×768 the table
/// (a row per session with its repetitions, peak knee flexion as mean ± SD, quality,
/// report link, and its station when the sessions come from more than one, the column
/// hidden otherwise), the four progress plots with a value per session, the oldest and
/// the newest sessions' curves overlaid, nothing outside the window or clipping its
/// content, a screenshot each (`{tag}-WxH.png`); then the second and the fourth session
/// overlaid instead. Leaves the History open at 1024×768.
fn history_at_three_sizes(b: &Driver, d: &WebDaemon, sessions: &[Value], tag: &str) {
    let ids = ids_of(sessions);
    let n = ids.len();
    assert!(n >= 5, "{ids:?}");
    for s in sessions {
        eprintln!(
            "{} ({}): {} reps, knee {}, quality {}",
            s["id"], s["station"], s["reps"], s["peak_knee_flexion_deg"], s["quality"]
        );
        assert!(s["reps"].as_u64().unwrap() >= 1, "{s}");
        assert!(s["quality"].is_string(), "{s}");
        assert!(
            s["peak_knee_flexion_deg"]["mean"].as_f64().unwrap() > 30.0,
            "{s}"
        );
    }
    let stations: Vec<Option<&str>> = sessions.iter().map(|s| s["station"].as_str()).collect();
    let mut distinct = stations.clone();
    distinct.sort();
    distinct.dedup();
    let station_shown = distinct.len() > 1;
    let shots = screenshot_dir();
    // Opened at 1920×1080, then the window resized (the page follows its resize events).
    open_dashboard(b, d, 1920, 1080);
    b.wait_for(
        "the page",
        "return !!(window.imupose && window.imupose.history)",
        Duration::from_secs(10),
    );
    b.click("#open-history");
    // (it opens on the current session's patient, P-0099's: choose P-0042)
    b.wait_for(
        "the patients",
        "return document.querySelectorAll('#hist-patient option').length === 2",
        Duration::from_secs(10),
    );
    b.js(&format!("const s = document.getElementById('hist-patient'); s.value = {PATIENT:?}; s.dispatchEvent(new Event('change')); return true"));
    b.wait_for(
        "the History of the patient's sessions",
        &format!("const h = window.imupose.history; return h.ready && h.patient === {PATIENT:?} && document.querySelectorAll('#hist-sessions tbody tr').length === {n}"),
        Duration::from_secs(10),
    );
    for (w, h) in [(1920, 1080), (1366, 768), (1024, 768)] {
        b.set_viewport(w, h);
        // a redraw at this size
        std::thread::sleep(Duration::from_millis(300));
        assert_eq!(
            b.js("return [window.innerWidth, window.innerHeight]"),
            json!([w, h])
        );
        let v = b.js(
            r#"const h = window.imupose.history;
               const area = (p) => p.el.querySelector('.u-over').getBoundingClientRect().height;
               const txt = (r, c) => r.querySelector('td.' + c).textContent;
               const th = document.querySelector('#hist-sessions th.station');
               return {
                 rows: [...document.querySelectorAll('#hist-sessions tbody tr')].map(r => [txt(r, 'reps'), txt(r, 'knee'), txt(r, 'q'), r.querySelector('td.report a') ? r.querySelector('td.report a').getAttribute('href') : null]),
                 stations: [...document.querySelectorAll('#hist-sessions tbody td.station')].map(c => ({text: c.textContent, shown: getComputedStyle(c).display !== 'none' && c.getBoundingClientRect().width > 0, whole: c.scrollWidth <= c.clientWidth})),
                 station_header: th ? {text: th.textContent, shown: getComputedStyle(th).display !== 'none' && th.getBoundingClientRect().width > 0} : null,
                 progress: h.plots.progress.map(p => ({id: p.el.id, n: p.u.data[1].filter(v => v != null).length, area: area(p), drawn: p.el.querySelector('canvas').toDataURL().length})),
                 curves: h.plots.curves.map(p => ({id: p.el.id, a: p.u.data[1].filter(v => v != null).length, b: p.u.data[4].filter(v => v != null).length, area: area(p)})),
                 shown: h.shown, ids: h.sessions.map(s => s.id),
               };"#,
        );
        eprintln!("{w}×{h}: {v}");
        assert_eq!(
            v["ids"],
            json!(ids),
            "{w}×{h}: the API's sessions in its order"
        );
        let rows = v["rows"].as_array().unwrap();
        assert_eq!(rows.len(), n, "{w}×{h}: {v}");
        for (i, r) in rows.iter().enumerate() {
            assert!(r[0].as_str().unwrap().parse::<u64>().unwrap() >= 1, "{r}");
            // mean ± SD of the session's peak knee flexion, as the API's
            let s = &sessions[i]["peak_knee_flexion_deg"];
            let mean = format!("{:.1}", s["mean"].as_f64().unwrap());
            let shown = match s["sd"].as_f64() {
                Some(sd) => format!("{mean} ± {sd:.1}"),
                None => mean,
            };
            assert_eq!(r[1], json!(shown), "{r}");
            let q = r[2].as_str().unwrap();
            assert!(q == "ok" || q == "check", "quality shown: {r}");
            assert_eq!(
                r[3],
                json!(format!("/api/sessions/{}/report", ids[i])),
                "{r}"
            );
        }
        // the station: a column when the sessions come from several, else none
        let header = &v["station_header"];
        assert_eq!(header["shown"], json!(station_shown), "{w}×{h}: {header}");
        let cells = v["stations"].as_array().unwrap();
        assert_eq!(cells.len(), n, "{w}×{h}: {v}");
        for (c, st) in cells.iter().zip(&stations) {
            assert_eq!(c["shown"], json!(station_shown), "{w}×{h}: {c}");
            if station_shown {
                assert_eq!(c["text"], json!(st.unwrap()), "{w}×{h}: {c}");
                assert_eq!(c["whole"], json!(true), "{w}×{h}: the station cut: {c}");
            }
        }
        for p in v["progress"].as_array().unwrap() {
            assert_eq!(p["n"], n, "a value per session: {p}");
            assert!(p["drawn"].as_u64().unwrap() > 2000, "{p}");
            assert!(p["area"].as_f64().unwrap() >= 100.0, "{w}×{h}: {p}");
        }
        for c in v["curves"].as_array().unwrap() {
            assert_eq!(c["a"], 101, "{c}");
            assert_eq!(c["b"], 101, "{c}");
            assert!(c["area"].as_f64().unwrap() >= 120.0, "{w}×{h}: {c}");
        }
        assert_eq!(
            v["shown"],
            json!([ids[0], ids[n - 1]]),
            "oldest and newest overlaid"
        );
        let overflow = b.js(
            r#"const bad = [];
               const de = document.documentElement;
               if (de.scrollHeight > innerHeight || de.scrollWidth > innerWidth) bad.push(`page ${de.scrollWidth}×${de.scrollHeight}`);
               for (const el of document.querySelectorAll('header, header *, #history, #history *')) {
                 if (el.closest('.hist-table-wrap table')) continue;
                 const r = el.getBoundingClientRect();
                 if (r.width === 0 && r.height === 0) continue;
                 const name = el.tagName.toLowerCase() + (el.id ? '#' + el.id : '') + (el.className && typeof el.className === 'string' ? '.' + el.className.split(' ').join('.') : '');
                 if (r.right > innerWidth + 0.5 || r.bottom > innerHeight + 0.5 || r.left < -0.5 || r.top < -0.5) bad.push(`${name} outside the window`);
                 const cs = getComputedStyle(el);
                 if (el.scrollWidth > el.clientWidth + 1 && cs.overflowX !== 'visible' && el.clientWidth > 0) bad.push(`${name} clips its content's width (${el.scrollWidth} > ${el.clientWidth})`);
                 if (el.matches('.card, .plot, .hist-table-wrap') && el.scrollHeight > el.clientHeight + 1) bad.push(`${name} clips its content's height (${el.scrollHeight} > ${el.clientHeight})`);
               }
               return bad;"#,
        );
        assert_eq!(overflow, json!([]), "{w}×{h}: overflow");
        b.screenshot(&shots.join(format!("{tag}-{w}x{h}.png")));
    }

    // Another pair overlaid: the second and the fourth session.
    b.js(&format!(
        "document.getElementById('curve-a').value = {:?}; document.getElementById('curve-a').dispatchEvent(new Event('change')); document.getElementById('curve-b').value = {:?}; document.getElementById('curve-b').dispatchEvent(new Event('change')); return true",
        ids[1], ids[3]
    ));
    b.wait_for(
        "sessions 2 and 4 overlaid",
        &format!(
            "const h = window.imupose.history; return JSON.stringify(h.shown) === JSON.stringify([{:?}, {:?}]) && document.querySelector('#hist-sessions tbody tr:nth-child(2)').classList.contains('a')",
            ids[1], ids[3]
        ),
        Duration::from_secs(5),
    );
}

/// From the History table (open and loaded), the report of `session` (the API's; its
/// row `row`, from 0) one click away: the report page of that session, a screenshot at
/// `shot`.
fn report_from_the_history(b: &Driver, session: &Value, row: usize, shot: &std::path::Path) {
    let sel = format!("#hist-sessions tbody tr:nth-child({}) td.report a", row + 1);
    assert_eq!(
        b.js(&format!(
            "return document.querySelector('#hist-sessions tbody tr:nth-child({})').dataset.id",
            row + 1
        )),
        session["id"],
        "row {row}"
    );
    b.js(&format!(
        "document.querySelector({sel:?}).removeAttribute('target'); return true"
    ));
    b.click(&sel);
    b.wait_for(
        "the report page",
        "return document.title.startsWith('Single-leg squat report') && document.querySelectorAll('svg').length > 0",
        Duration::from_secs(10),
    );
    // (the report names the session's height, which differs between the test's sessions)
    let height = format!("{:.2} m", session["height_m"].as_f64().unwrap());
    let path = format!("/api/sessions/{}/report", session["id"].as_str().unwrap());
    assert_eq!(b.js("return location.pathname"), json!(path));
    let meta = b.js("return [...document.querySelectorAll('dl.meta dd')].map(d => d.textContent)");
    assert!(
        meta.as_array().unwrap().contains(&json!(height)),
        "the report of {}: {meta}",
        session["id"]
    );
    b.screenshot(shot);
}

/// Issue 25's History: five sessions made by `imupose run` on the emulator, read back
/// through the archive's routes (JSON as `imupose archive show --json` prints it, curves,
/// report files; 400 for malformed ids, 404 for unknown ones, the Origin rule), then the
/// History view in Chromium at 1920×1080, 1366×768 and 1024×768
/// ([`history_at_three_sizes`]: one station, no station column), the session form filling
/// in the patient's last height, sex and leg, and a report opened from the table.
#[test]
fn history_of_five_emulated_sessions() {
    let t0 = Instant::now();
    // (the browser first: it starts while nothing else runs, then waits idle)
    let browser = browser_tools("history_of_five_emulated_sessions")
        .map(|(chromedriver, chromium)| Driver::start(&chromedriver, &chromium));
    let dir = temp_dir("dashboard-history");
    let recs = dir.join("recs");
    let (d, _emu) = emulated_sessions(
        &dir,
        &recs,
        "",
        &[
            (PATIENT, 1.60),
            (PATIENT, 1.61),
            (PATIENT, 1.62),
            (PATIENT, 1.63),
            (PATIENT, 1.64),
            ("P-0099", 1.80),
        ],
    );
    let sessions = indexed_sessions(&d, 5);
    let ids = ids_of(&sessions);
    eprintln!(
        "five sessions in {:.1} s: {ids:?}",
        t0.elapsed().as_secs_f64()
    );
    assert!(sessions.iter().all(|s| s["station"].is_null()), "SQLite");

    // The routes.
    let pats = get(d.http, "/api/patients").json();
    let p: Vec<&Value> = pats["patients"].as_array().unwrap().iter().collect();
    assert_eq!(p.len(), 2, "{pats}");
    assert_eq!(p[0]["patient"], PATIENT);
    assert_eq!(p[0]["sessions"], 5);
    assert_eq!(p[0]["last_height_m"], 1.64);
    assert_eq!(p[0]["last_sex"], "male");
    assert_eq!(p[0]["last_leg"], "right");
    assert_eq!(p[1]["patient"], "P-0099");
    for id in [&ids[0], &ids[4]] {
        let r = get(d.http, &format!("/api/sessions/{id}"));
        assert_eq!(r.status, 200);
        assert_eq!(r.header("content-type"), Some("application/json"));
        let cli: Value = serde_json::from_str(&imupose_testkit::ok_stdout(
            &imupose_testkit::bin()
                .args(["archive", "show", id, "--json", "--dir"])
                .arg(&recs)
                .output()
                .unwrap(),
        ))
        .unwrap();
        assert_eq!(
            r.json(),
            cli,
            "GET /api/sessions/{id} is `archive show --json`"
        );
        let c = get(d.http, &format!("/api/sessions/{id}/curves")).json();
        assert_eq!(c["points"], 101);
        let n = cli["repetitions"].as_array().unwrap().len();
        assert_eq!(c["reps"].as_array().unwrap().len(), n, "{c}");
        let knee = &c["curves"]["knee_flexion"];
        assert_eq!(knee["reps"].as_array().unwrap().len(), n);
        assert!(knee["mean"].as_array().unwrap().iter().all(Value::is_f64));
        let r = get(d.http, &format!("/api/sessions/{id}/report"));
        assert_eq!(r.status, 200);
        assert_eq!(r.header("content-type"), Some("text/html; charset=utf-8"));
        assert!(r.text().contains("Single-leg squat report"));
        assert!(
            r.header("content-security-policy")
                .unwrap()
                .contains("default-src 'none'")
        );
        let r = get(d.http, &format!("/api/sessions/{id}/report/reps.csv"));
        assert_eq!(r.status, 200);
        assert!(r.text().starts_with("rep,"), "{}", r.text());
    }
    let id = &ids[0];
    for (path, code) in [
        (format!("/api/patients/{}/sessions", "x".repeat(65)), 400),
        ("/api/patients/%2E%2E/sessions".to_string(), 400),
        ("/api/patients/a%20b/sessions".to_string(), 400),
        ("/api/patients/P%2F0042/sessions".to_string(), 400),
        ("/api/patients/P-7777/sessions".to_string(), 404),
        ("/api/sessions/S9-2026-01-01T00-00-00Z".to_string(), 404),
        (
            "/api/sessions/S9-2026-01-01T00-00-00Z/curves".to_string(),
            404,
        ),
        (
            "/api/sessions/S9-2026-01-01T00-00-00Z/report".to_string(),
            404,
        ),
        ("/api/sessions/%2E%2E/report".to_string(), 400),
        (
            format!("/api/sessions/{id}/report/..%2F..%2Fimupose.toml"),
            400,
        ),
        (format!("/api/sessions/{id}/report/.hidden"), 400),
        (format!("/api/sessions/{id}/report/%2Fetc%2Fpasswd"), 400),
        (format!("/api/sessions/{id}/report/nothing.html"), 404),
        (format!("/api/sessions/{id}/report/../../imupose.toml"), 404),
    ] {
        let r = get(d.http, &path);
        assert_eq!(r.status, code, "{path}: {}", r.text());
        assert!(r.json()["error"].is_string(), "{path}");
        assert!(!r.text().contains("[subject]"), "{path}");
    }
    let evil = request(
        d.http,
        "GET",
        &format!("/api/patients/{PATIENT}/sessions"),
        &["Origin: http://evil.example"],
        None,
    );
    assert_eq!(evil.status, 403);
    // the daemon's log names session ids, never the patients'
    let log = d.proc.drain_log().join("\n");
    assert!(log.contains(&ids[1]), "{log}");
    assert!(!log.contains(PATIENT) && !log.contains("P-0099"), "{log}");

    let Some(b) = browser else {
        return;
    };
    history_at_three_sizes(&b, &d, &sessions, "history");
    let shots = screenshot_dir();

    // The session form: the patient's last height, sex and leg filled in.
    b.click("#hist-back");
    b.click("#open-session");
    b.wait_for(
        "the patients loaded",
        "return document.querySelectorAll('#patient-ids option').length === 2",
        Duration::from_secs(5),
    );
    b.type_into("#session-form input[name=patient]", PATIENT);
    b.wait_for(
        "the last body filled in",
        "const f = document.getElementById('session-form').elements; return f.height.value === '1.64' && f.sex.value === 'male' && f.leg.value === 'right' && document.getElementById('patient-prefill').textContent.includes('1.64 m')",
        Duration::from_secs(5),
    );
    b.screenshot(&shots.join("history-session-form.png"));
    b.type_into("#session-form input[name=patient]", "P-0100");
    b.wait_for(
        "a new patient said so",
        "return document.getElementById('patient-prefill').textContent.startsWith('new patient')",
        Duration::from_secs(5),
    );
    b.click("#session-cancel");

    // A report one click away: the first session's, from the History table.
    b.click("#open-history");
    b.wait_for(
        "the History again",
        "return window.imupose.history.ready && document.querySelectorAll('#hist-sessions tbody tr a').length === 5",
        Duration::from_secs(10),
    );
    report_from_the_history(&b, &sessions[0], 0, &shots.join("history-report.png"));
    eprintln!("the whole test: {:.1} s", t0.elapsed().as_secs_f64());
}

/// Issue 25's History on PostgreSQL: two stations (`imupose run` on an emulator each,
/// `[archive] url` naming one test server, `station-a` and `station-b`) record at the
/// same time, A three sessions of [`PATIENT`] and B two, each then one of `P-0099`; both
/// daemons list the same five; Chromium opens station B's History view
/// ([`history_at_three_sizes`]: the five rows with their stations, progress, curves, the
/// layout at three sizes) and a report of station A's from its row (served by B from the
/// server). Skipped without PostgreSQL (saying how to install it), failed under `CI=true`.
#[test]
fn history_of_two_stations_on_postgresql() {
    let t0 = Instant::now();
    let Some(server) = PgServer::start() else {
        return;
    };
    let browser = browser_tools("history_of_two_stations_on_postgresql")
        .map(|(chromedriver, chromium)| Driver::start(&chromedriver, &chromium));
    let url = server.create_db("clinic");
    let root = temp_dir("dashboard-history-pg");
    let station = |name: &str, plan: &[(&str, f64)]| {
        let dir = root.join(name);
        std::fs::create_dir_all(&dir).unwrap();
        let archive = format!("[archive]\nurl = {url:?}\nstation = {name:?}\n");
        emulated_sessions(&dir, &dir.join("recs"), &archive, plan)
    };
    // both at once (B two seconds after A: the two daemons do not start together)
    let ((da, _emu_a), (db, _emu_b)) = std::thread::scope(|s| {
        let a = s.spawn(|| {
            station(
                "station-a",
                &[
                    (PATIENT, 1.60),
                    (PATIENT, 1.62),
                    (PATIENT, 1.64),
                    ("P-0099", 1.80),
                ],
            )
        });
        std::thread::sleep(Duration::from_secs(2));
        let b = s.spawn(|| {
            station(
                "station-b",
                &[(PATIENT, 1.61), (PATIENT, 1.63), ("P-0099", 1.81)],
            )
        });
        (a.join().unwrap(), b.join().unwrap())
    });
    let sessions = indexed_sessions(&db, 5);
    let ids = ids_of(&sessions);
    eprintln!(
        "five sessions on two stations in {:.1} s: {ids:?}",
        t0.elapsed().as_secs_f64()
    );
    let on = |st: &str| {
        sessions
            .iter()
            .filter(|s| s["station"] == st)
            .map(|s| s["id"].as_str().unwrap())
            .collect::<Vec<_>>()
    };
    assert_eq!(on("station-a").len(), 3, "{ids:?}");
    assert_eq!(on("station-b").len(), 2, "{ids:?}");
    for st in ["station-a", "station-b"] {
        assert!(
            on(st).iter().all(|id| id.starts_with(&format!("{st}."))),
            "{ids:?}"
        );
    }
    // A's daemon lists the same sessions
    assert_eq!(ids_of(&indexed_sessions(&da, 5)), ids);

    let Some(b) = browser else {
        return;
    };
    history_at_three_sizes(&b, &db, &sessions, "history-pg");
    // a report of station A's, from its row in B's History
    let row = sessions
        .iter()
        .position(|s| s["station"] == "station-a")
        .unwrap();
    report_from_the_history(
        &b,
        &sessions[row],
        row,
        &screenshot_dir().join("history-pg-report.png"),
    );
    eprintln!("the whole test: {:.1} s", t0.elapsed().as_secs_f64());
}

/// The archive's routes behind the token like every other route.
#[test]
fn archive_routes_need_the_token() {
    let dir = temp_dir("history-token");
    let token = "s3cret-token-0123456789";
    std::fs::write(dir.join("token"), format!("{token}\n")).unwrap();
    let recs = dir.join("recs");
    let d = WebDaemon::start(
        &dir,
        "token_file = \"token\"\n",
        &format!(
            "[record]\nenabled = true\ndir = {:?}\n",
            recs.display().to_string()
        ),
    );
    for p in [
        "/api/patients",
        "/api/patients/P-0042/sessions",
        "/api/sessions/S1-x",
        "/api/sessions/S1-x/curves",
        "/api/sessions/S1-x/report",
        "/api/sessions/S1-x/report/report.html",
    ] {
        let r = get(d.http, p);
        assert_eq!(r.status, 401, "{p} without a token");
        let r = get(d.http, &format!("{p}?token=wrong-token-000000000"));
        assert_eq!(r.status, 401, "{p} with a wrong token");
    }
    let r = get(d.http, &format!("/api/patients?token={token}"));
    assert_eq!(r.status, 200, "{}", r.text());
    assert_eq!(
        r.json()["patients"],
        json!([]),
        "the demo's session has no patient"
    );
    let auth = format!("Authorization: Bearer {token}");
    let r = request(d.http, "GET", "/api/sessions/S1-x", &[&auth], None);
    assert_eq!(r.status, 404, "{}", r.text());
}
