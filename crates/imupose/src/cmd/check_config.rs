//! `imupose check-config`: validates a daemon config (and the session file it names), or a
//! session file on its own.

use std::path::PathBuf;

use anyhow::Context as _;

use imupose_daemon::config::Config;
use imupose_formats::session::{Session, looks_like_session};

/// Arguments of `imupose check-config`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Daemon config file (TOML, docs/formats.md#daemon-config), or a session file
    /// (docs/formats.md#session-file).
    #[arg(value_name = "FILE")]
    pub file: PathBuf,
}

/// Runs the verb: one `ok` line on stdout (preceded by one `warning` line on stderr per
/// port or directory that does not exist yet, a certificate that expires within 30 days,
/// HTTP off loopback in plain text) and exit 0, or one error line naming the file, line,
/// key and what is expected (or the certificate or token file and what is wrong with it),
/// and a non-zero exit.
pub fn run(args: Args) -> anyhow::Result<()> {
    let text = std::fs::read_to_string(&args.file)
        .with_context(|| format!("{}: cannot read", args.file.display()))?;
    if looks_like_session(&text) {
        let s = Session::parse(&text, &args.file)?;
        println!("{}", session_summary(&s));
        return Ok(());
    }
    let config = Config::parse(&args.file, &text)?;
    Session::load(&config.session).with_context(|| {
        format!(
            "{}: key `session`: the session file it names is not valid",
            config.path.display()
        )
    })?;
    // The certificate and the tokens as the daemon reads them at start.
    let sec = imupose_daemon::net::Security::from_config(&config)?;
    for w in &config.warnings {
        eprintln!("imupose: warning: {w}");
    }
    if let Some(w) = sec
        .tls
        .as_ref()
        .and_then(|t| t.info().warning(imupose_daemon::net::tls::now_unix_s()))
    {
        eprintln!("imupose: warning: {w}");
    }
    if let Some(h) = config.serve.http
        && !h.ip().is_loopback()
        && sec.tls.is_none()
    {
        eprintln!(
            "imupose: warning: [serve] http = {h} without TLS (plaintext_lan = true): tokens and patient data cross the network in clear text"
        );
    }
    println!("{}", config.summary());
    Ok(())
}

/// One line describing a valid session file.
pub fn session_summary(s: &Session) -> String {
    let placed: Vec<&str> = ["tibia", "thigh", "back"]
        .iter()
        .zip(&s.placements)
        .filter(|(_, p)| p.orientation.is_some())
        .map(|(n, _)| *n)
        .collect();
    format!(
        "{}: ok: session file (not a daemon config): subject {:.2} m, {}, {} leg; sensor orientations {}; a daemon config names it with session = \"{}\"",
        s.path.display(),
        s.height,
        format!("{:?}", s.sex).to_lowercase(),
        s.side.name(),
        if placed.is_empty() {
            "from the calibration recording or the nominal placement".to_string()
        } else {
            format!("given for {}", placed.join(", "))
        },
        s.path
            .file_name()
            .map(|n| n.to_string_lossy())
            .unwrap_or_default()
    )
}
