//! Headless Chromium for the end-to-end tests, driven through chromedriver (the W3C
//! WebDriver protocol, plain JSON over HTTP on loopback): [`browser_tools`] finds both
//! (or says how to install them), [`Driver`] runs one browser session.
//!
//! Used by `tests/dashboard_browser.rs` (the live page and the History view) and
//! `tests/http_security.rs` (the dashboard from another address, over TLS, inside a
//! network namespace: chromedriver listens on the namespace's own loopback).

use std::net::{SocketAddr, TcpListener};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use base64::Engine as _;
use imupose_testkit::http::{get, request};
use serde_json::{Value, json};

/// The W3C key of an element reference.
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

/// chromedriver and chromium (their paths), or `None`, said loudly with how to install
/// them; under `CI=true` that is a failure instead.
pub fn browser_tools(test: &str) -> Option<(String, String)> {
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

/// Where a test's screenshots go: `<CARGO_TARGET_TMPDIR of the test>/<name>` (pass
/// `env!("CARGO_TARGET_TMPDIR")`), created, kept for a look afterwards.
pub fn screenshot_dir(target_tmpdir: &str, name: &str) -> PathBuf {
    let d = Path::new(target_tmpdir).join(name);
    std::fs::create_dir_all(&d).expect("create the screenshot directory");
    d
}

/// A WebDriver answer that was not a success: its HTTP status and the `value` (with the
/// W3C `error` and `message`, e.g. `unknown error: net::ERR_CONNECTION_REFUSED`).
#[derive(Debug)]
pub struct WebDriverError {
    /// The HTTP status chromedriver answered with.
    pub status: u16,
    /// The answer's `value`.
    pub value: Value,
}

/// One chromedriver (a child process, killed on drop) with one headless Chromium
/// session (ended on drop).
pub struct Driver {
    child: Child,
    addr: SocketAddr,
    session: String,
}

impl Driver {
    /// chromedriver on a free loopback port and a session of `chromium`, headless, its
    /// window 1366×768.
    pub fn start(chromedriver: &str, chromium: &str) -> Driver {
        Driver::start_with(chromedriver, chromium, &[])
    }

    /// As [`Driver::start`], with more command-line switches for Chromium (e.g.
    /// `--ignore-certificate-errors-spki-list=…`).
    pub fn start_with(chromedriver: &str, chromium: &str, extra_args: &[String]) -> Driver {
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
        let mut args: Vec<String> = [
            "--headless=new",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-dev-shm-usage",
            "--window-size=1366,768",
            "--hide-scrollbars",
        ]
        .map(String::from)
        .to_vec();
        args.extend(extra_args.iter().cloned());
        let caps = json!({"capabilities": {"alwaysMatch": {"goog:chromeOptions": {
            "binary": chromium, "args": args}}}});
        let v = d.call("POST", "/session", Some(caps));
        d.session = v["sessionId"].as_str().expect("session id").to_string();
        d
    }

    /// One WebDriver command: its `value`, or the error chromedriver answered.
    pub fn try_call(
        &self,
        method: &str,
        path: &str,
        body: Option<Value>,
    ) -> Result<Value, WebDriverError> {
        let b = body.map(|b| b.to_string());
        let r = request(
            self.addr,
            method,
            path,
            &["Content-Type: application/json"],
            b.as_deref(),
        );
        let v = r.json();
        if r.status == 200 {
            Ok(v["value"].clone())
        } else {
            Err(WebDriverError {
                status: r.status,
                value: v["value"].clone(),
            })
        }
    }

    /// One WebDriver command, which must succeed: its `value`.
    pub fn call(&self, method: &str, path: &str, body: Option<Value>) -> Value {
        self.try_call(method, path, body)
            .unwrap_or_else(|e| panic!("WebDriver {method} {path}: {} {}", e.status, e.value))
    }

    /// The path of a command of this session: `/session/ID{path}`.
    pub fn s(&self, path: &str) -> String {
        format!("/session/{}{path}", self.session)
    }

    /// Navigates to `url` (returns when the page loaded, or with the navigation's error).
    pub fn goto(&self, url: &str) -> Result<Value, WebDriverError> {
        self.try_call("POST", &self.s("/url"), Some(json!({"url": url})))
    }

    /// Runs `script` (a function body: `return …`) in the page; its result.
    pub fn js(&self, script: &str) -> Value {
        self.call(
            "POST",
            &self.s("/execute/sync"),
            Some(json!({"script": script, "args": []})),
        )
    }

    /// The first element matching the CSS selector (its WebDriver reference).
    pub fn element(&self, css: &str) -> String {
        let v = self.call(
            "POST",
            &self.s("/element"),
            Some(json!({"using": "css selector", "value": css})),
        );
        v[ELEMENT].as_str().expect("element id").to_string()
    }

    /// Clicks the first element matching `css`.
    pub fn click(&self, css: &str) {
        let e = self.element(css);
        self.call(
            "POST",
            &self.s(&format!("/element/{e}/click")),
            Some(json!({})),
        );
    }

    /// Clears the first element matching `css` and types `text` into it.
    pub fn type_into(&self, css: &str, text: &str) {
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

    /// Polls `script` (returns true when done) every 100 ms for up to `limit`; fails with
    /// the start of the page's text otherwise.
    pub fn wait_for(&self, what: &str, script: &str, limit: Duration) {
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

    /// Saves a PNG of the viewport at `path`.
    pub fn screenshot(&self, path: &Path) {
        let v = self.call("GET", &self.s("/screenshot"), None);
        let png = base64::engine::general_purpose::STANDARD
            .decode(v.as_str().expect("a base64 screenshot"))
            .expect("the screenshot's base64");
        std::fs::write(path, png).unwrap();
    }

    /// Sets the page's viewport (the window less the browser's own frame) to `w`×`h` px.
    pub fn set_viewport(&self, w: i64, h: i64) {
        let chrome = self.js(
            "return [window.outerWidth - window.innerWidth, window.outerHeight - window.innerHeight]",
        );
        self.call(
            "POST",
            &self.s("/window/rect"),
            Some(json!({"width": w + chrome[0].as_i64().unwrap(), "height": h + chrome[1].as_i64().unwrap()})),
        );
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

/// The base64 of the SHA-256 of the certificate's SubjectPublicKeyInfo (the first
/// certificate in the PEM file `cert`): what Chromium's
/// `--ignore-certificate-errors-spki-list` takes, trusting that key only.
pub fn spki_sha256_base64(cert: &Path) -> String {
    let pem = std::fs::read(cert).unwrap_or_else(|e| panic!("{}: {e}", cert.display()));
    let (_, pem) = x509_parser::pem::parse_x509_pem(&pem)
        .unwrap_or_else(|e| panic!("{}: not PEM: {e}", cert.display()));
    let (_, c) = x509_parser::parse_x509_certificate(&pem.contents)
        .unwrap_or_else(|e| panic!("{}: not a certificate: {e}", cert.display()));
    let spki = c.tbs_certificate.subject_pki.raw;
    base64::engine::general_purpose::STANDARD
        .encode(ring::digest::digest(&ring::digest::SHA256, spki).as_ref())
}
