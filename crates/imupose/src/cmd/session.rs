//! `imupose session start|show --server ADDR`: patient sessions of a running daemon over
//! its HTTP API (`[serve] http`, docs/dashboard.md); HTTPS with `--tls-ca FILE` (the
//! daemon's certificate to trust), the token with `--token-file FILE`.

use std::io::{Read, Write};
use std::net::TcpStream;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context as _, bail};

/// Arguments of `imupose session`.
#[derive(clap::Args, Debug)]
pub struct Args {
    #[command(subcommand)]
    pub action: Action,
}

/// What to do.
#[derive(clap::Subcommand, Debug)]
pub enum Action {
    /// Start a new patient session: the estimator restarts for this body, a new recording
    /// begins, stream clients get a new `hello`.
    Start(StartArgs),
    /// Print the current session (JSON).
    Show(Conn),
}

/// Where the daemon's HTTP API is.
#[derive(clap::Args, Debug)]
pub struct Conn {
    /// The daemon's `[serve] http` address.
    #[arg(long, default_value = "127.0.0.1:7601")]
    pub server: String,
    /// File holding the access token (needed when the daemon has `[serve] token_file`
    /// or `tokens_file`).
    #[arg(long, value_name = "FILE")]
    pub token_file: Option<PathBuf>,
    /// HTTPS, trusting the certificate(s) in FILE (PEM: the daemon's `cert.pem` from
    /// `imupose init --tls`); needed when the daemon has `[serve] tls_cert`.
    #[arg(long, value_name = "FILE")]
    pub tls_ca: Option<PathBuf>,
}

/// Arguments of `imupose session start`.
#[derive(clap::Args, Debug)]
pub struct StartArgs {
    #[command(flatten)]
    pub conn: Conn,
    /// Subject height, m.
    #[arg(long)]
    pub height: f64,
    /// `female` or `male` (selects the anthropometric table means).
    #[arg(long, default_value = "female")]
    pub sex: String,
    /// The squatting leg: `right` or `left`.
    #[arg(long, default_value = "right")]
    pub leg: String,
    /// Measured tibia length, m.
    #[arg(long)]
    pub tibia_length: Option<f64>,
    /// Measured thigh length, m.
    #[arg(long)]
    pub thigh_length: Option<f64>,
    /// Measured pelvic width, m.
    #[arg(long)]
    pub pelvic_width: Option<f64>,
    /// Measured leg length, m.
    #[arg(long)]
    pub leg_length: Option<f64>,
    /// A calibration recording on the daemon's machine (path), or `last` (the last guided
    /// calibration run of the dashboard).
    #[arg(long)]
    pub calibration: Option<String>,
    /// The whole session file (TOML, docs/formats.md#session-file) instead of the flags above.
    #[arg(long, conflicts_with_all = ["tibia_length", "thigh_length", "pelvic_width", "leg_length"])]
    pub session: Option<PathBuf>,
}

/// One HTTP/1.1 request, over TLS trusting `tls_ca` when given; returns (status, body).
pub fn http_request(
    server: &str,
    method: &str,
    path: &str,
    token: Option<&str>,
    body: Option<&[u8]>,
    tls_ca: Option<&std::path::Path>,
) -> anyhow::Result<(u16, String)> {
    let s = TcpStream::connect(server)
        .with_context(|| format!("cannot connect to the daemon's HTTP API at {server}"))?;
    s.set_read_timeout(Some(Duration::from_secs(30)))?;
    let mut req = format!("{method} {path} HTTP/1.1\r\nHost: {server}\r\nConnection: close\r\n");
    if let Some(t) = token {
        req.push_str(&format!("Authorization: Bearer {t}\r\n"));
    }
    if let Some(b) = body {
        req.push_str(&format!(
            "Content-Type: application/json\r\nContent-Length: {}\r\n",
            b.len()
        ));
    }
    req.push_str("\r\n");
    let mut out = req.into_bytes();
    out.extend_from_slice(body.unwrap_or_default());
    let resp = match tls_ca {
        None => exchange(s, &out)?,
        Some(ca) => {
            let cfg = imupose_daemon::net::tls::client_config(ca, &[b"http/1.1"])?;
            let name = imupose_daemon::net::tls::server_name(server)?;
            let conn = rustls::ClientConnection::new(cfg, name)?;
            exchange(rustls::StreamOwned::new(conn, s), &out).map_err(|e| {
                anyhow::anyhow!(
                    "{server}: {e:#} (is --tls-ca the daemon's certificate, and the address one of its names?)"
                )
            })?
        }
    };
    let text = String::from_utf8_lossy(&resp).into_owned();
    let (head, body) = text.split_once("\r\n\r\n").unwrap_or((&text, ""));
    let status: u16 = head
        .split(' ')
        .nth(1)
        .and_then(|c| c.parse().ok())
        .with_context(|| {
            format!("{server}: not an HTTP response (an HTTPS server without --tls-ca?)")
        })?;
    Ok((status, body.to_string()))
}

/// Writes `req` and reads the answer to the end of the connection (a TLS peer that closes
/// without `close_notify` after its answer ends it too).
fn exchange<S: Read + Write>(mut s: S, req: &[u8]) -> anyhow::Result<Vec<u8>> {
    s.write_all(req)?;
    s.flush()?;
    let mut resp = Vec::new();
    let mut chunk = [0u8; 8192];
    loop {
        match s.read(&mut chunk) {
            Ok(0) => break,
            Ok(n) => resp.extend_from_slice(&chunk[..n]),
            Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof && !resp.is_empty() => break,
            Err(e) => return Err(e.into()),
        }
    }
    Ok(resp)
}

fn token(c: &Conn) -> anyhow::Result<Option<String>> {
    c.token_file
        .as_ref()
        .map(|f| {
            std::fs::read_to_string(f)
                .map(|t| t.trim().to_string())
                .with_context(|| format!("{}: cannot read the token", f.display()))
        })
        .transpose()
}

/// The request body of `session start` (the session file of docs/formats.md#session-file
/// as JSON).
pub fn start_body(a: &StartArgs) -> anyhow::Result<serde_json::Value> {
    let mut v = match &a.session {
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .with_context(|| format!("{}: cannot read session file", p.display()))?;
            let t: toml::Value = toml::from_str(&text)
                .map_err(|e| imupose_formats::session::toml_error(&text, p, &e))?;
            serde_json::to_value(t)?
        }
        None => {
            let mut subject = serde_json::json!({"height": a.height, "sex": a.sex, "leg": a.leg});
            for (k, v) in [
                ("tibia_length", a.tibia_length),
                ("thigh_length", a.thigh_length),
                ("pelvic_width", a.pelvic_width),
                ("leg_length", a.leg_length),
            ] {
                if let Some(v) = v {
                    subject[k] = v.into();
                }
            }
            serde_json::json!({ "subject": subject })
        }
    };
    if let Some(c) = &a.calibration {
        v["calibration"]["recording"] = c.clone().into();
    }
    Ok(v)
}

/// Runs the verb: prints the daemon's answer (JSON); a refusal is an error with its reason.
pub fn run(args: Args) -> anyhow::Result<()> {
    let (conn, method, path, body) = match &args.action {
        Action::Start(a) => (
            &a.conn,
            "POST",
            "/api/session",
            Some(serde_json::to_vec(&start_body(a)?)?),
        ),
        Action::Show(c) => (c, "GET", "/api/session", None),
    };
    let token = token(conn)?;
    let (status, text) = http_request(
        &conn.server,
        method,
        path,
        token.as_deref(),
        body.as_deref(),
        conn.tls_ca.as_deref(),
    )?;
    if status != 200 {
        let reason = serde_json::from_str::<serde_json::Value>(&text)
            .ok()
            .and_then(|v| v["error"].as_str().map(String::from))
            .unwrap_or_else(|| text.trim().to_string());
        bail!("{}: {status}: {reason}", conn.server);
    }
    println!("{}", text.trim());
    Ok(())
}
