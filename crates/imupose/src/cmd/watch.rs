//! `imupose watch`: a terminal client of the live stream (docs/formats.md#live-stream).
//!
//! Shows the seven angles (deg) and their velocities (deg/s) as a table redrawn in place
//! with ANSI escapes, or with `--plain` one `key=value` line per received sample. Asks the
//! daemon for `--rate` Hz (default 10), shows stale sensors and joints, reconnects when
//! the daemon restarts, exits 0 on Ctrl-C. A daemon whose stream is off loopback is
//! reached with `--tls-ca FILE` (the certificate to trust) and `--token-file FILE` (the
//! token, sent as the first line `{"type":"auth","token":"…"}`, docs/stream.md).

use std::fmt::Write as _;
use std::io::Write as _;
use std::time::{Duration, Instant};

use imupose_pipeline::types::{ANGLE_NAMES, JOINT_NAMES, SensorId};

use std::path::PathBuf;

use anyhow::Context as _;
use imupose_daemon::net::stream::Message;
use tokio::io::{AsyncBufReadExt, AsyncRead, AsyncWrite, AsyncWriteExt, BufReader};
use tokio::net::TcpStream;

/// Arguments of `imupose watch`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Address of the daemon's live stream.
    #[arg(default_value = imupose_daemon::config::DEFAULT_TCP)]
    pub addr: String,
    /// One line per received sample (`seq=… time_s=… knee_flexion=…`) instead of a table.
    #[arg(long)]
    pub plain: bool,
    /// Samples per second to ask of the daemon, Hz (it picks the nearest divisor of 200).
    #[arg(long, default_value_t = 10.0)]
    pub rate: f64,
    /// Exit 0 after this many samples (0 = run until Ctrl-C).
    #[arg(long, default_value_t = 0)]
    pub count: u64,
    /// Connect with TLS, trusting the certificate(s) in FILE (PEM: the daemon's
    /// `cert.pem` from `imupose init --tls`); needed when the stream is off loopback.
    #[arg(long, value_name = "FILE")]
    pub tls_ca: Option<PathBuf>,
    /// File holding the access token, sent as the stream's first line (off loopback).
    #[arg(long, value_name = "FILE")]
    pub token_file: Option<PathBuf>,
}

/// How `watch` reaches the stream: TLS and the token when given.
struct Link {
    tls: Option<(
        tokio_rustls::TlsConnector,
        rustls_pki_types::ServerName<'static>,
    )>,
    token: Option<String>,
}

impl Link {
    fn new(args: &Args) -> anyhow::Result<Link> {
        let tls = match &args.tls_ca {
            Some(ca) => {
                let c = imupose_daemon::net::tls::client_config(ca, &[])?;
                Some((
                    tokio_rustls::TlsConnector::from(c),
                    imupose_daemon::net::tls::server_name(&args.addr)?,
                ))
            }
            None => None,
        };
        let token = match &args.token_file {
            Some(f) => Some(read_token(f)?),
            None => None,
        };
        Ok(Link { tls, token })
    }
}

/// The token in `f` (its content, trimmed).
pub fn read_token(f: &std::path::Path) -> anyhow::Result<String> {
    let t = std::fs::read_to_string(f)
        .with_context(|| format!("{}: cannot read the token", f.display()))?;
    let t = t.trim().to_string();
    anyhow::ensure!(!t.is_empty(), "{}: the token file is empty", f.display());
    Ok(t)
}

/// An error that retrying will not mend (the certificate is not trusted).
#[derive(Debug)]
struct Fatal(String);

impl std::fmt::Display for Fatal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for Fatal {}

type Halves = (
    Box<dyn AsyncRead + Send + Unpin>,
    Box<dyn AsyncWrite + Send + Unpin>,
);

async fn connect(args: &Args, link: &Link) -> anyhow::Result<Halves> {
    let sock = TcpStream::connect(&args.addr).await?;
    sock.set_nodelay(true)?;
    let (rd, mut wr): Halves = match &link.tls {
        None => {
            let (r, w) = sock.into_split();
            (Box::new(r), Box::new(w))
        }
        Some((c, name)) => {
            let s = c.connect(name.clone(), sock).await.map_err(|e| {
                anyhow::Error::new(Fatal(format!(
                    "{}: TLS handshake failed: {e} (is --tls-ca the daemon's certificate, and the address one of its names?)",
                    args.addr
                )))
            })?;
            let (r, w) = tokio::io::split(s);
            (Box::new(r), Box::new(w))
        }
    };
    if let Some(t) = &link.token {
        let line = serde_json::json!({"type": "auth", "token": t});
        wr.write_all(format!("{line}\n").as_bytes()).await?;
    }
    wr.write_all(format!("{{\"rate_hz\": {}}}\n", args.rate).as_bytes())
        .await?;
    wr.flush().await?;
    Ok((rd, wr))
}

#[derive(Default)]
struct View {
    leg: String,
    rate_hz: f64,
    angle_names: Vec<String>,
    seq: u64,
    time_s: f64,
    angles: Vec<Option<f64>>,
    velocities: Vec<Option<f64>>,
    sensor_fresh: [bool; 3],
    joint_fresh: [bool; 3],
    /// The latest sample was out of the model (`in_model` false).
    out_of_model: bool,
    sensor_state: [String; 3],
    clients: u64,
    latency: (f64, f64),
    gaps: u64,
    warning: Option<String>,
    note: Option<String>,
    session: Option<String>,
    samples: u64,
}

fn bools(v: &[bool]) -> [bool; 3] {
    let mut out = [true; 3];
    for (o, x) in out.iter_mut().zip(v) {
        *o = *x;
    }
    out
}

fn fmt_num(v: Option<f64>, w: usize, d: usize) -> String {
    match v {
        Some(x) => format!("{x:>w$.d$}"),
        None => format!("{:>w$}", "-"),
    }
}

impl View {
    /// Applies one message; returns true for a sample.
    fn apply(&mut self, m: &Message) -> bool {
        match m {
            Message::Hello(h) => {
                self.leg = h.leg.clone();
                self.rate_hz = h.rate_hz;
                self.angle_names = if h.angles.is_empty() {
                    ANGLE_NAMES.iter().map(|s| s.to_string()).collect()
                } else {
                    h.angles.clone()
                };
                self.session = h.session.clone();
                self.note = None;
                false
            }
            Message::Sample(s) => {
                self.seq = s.seq;
                self.time_s = s.time_s.unwrap_or(f64::NAN);
                self.angles = s.angles.clone();
                self.velocities = s.velocities.clone();
                self.sensor_fresh = bools(&s.sensor_fresh);
                self.joint_fresh = bools(&s.joint_fresh);
                self.out_of_model = !s.in_model;
                self.samples += 1;
                true
            }
            Message::Status(st) => {
                self.clients = st.clients;
                self.latency = (st.latency_ms.p50, st.latency_ms.p99);
                for id in SensorId::ALL {
                    self.sensor_state[id.index()] = st
                        .sensors
                        .get(id.name())
                        .map_or("?".to_string(), |s| s.state.clone());
                }
                false
            }
            Message::Gap(g) => {
                self.gaps += g.missed;
                false
            }
            Message::Warning(w) => {
                self.warning = Some(w.message.clone());
                false
            }
            Message::End => {
                self.note = Some("the daemon's source ended".into());
                false
            }
            Message::Bye(b) => {
                self.note = Some(format!("daemon closed the stream ({})", b.reason));
                false
            }
            Message::Error(e) => {
                self.note = Some(format!("daemon error: {}", e.message));
                false
            }
            Message::Rate(_) | Message::Unknown => false,
        }
    }

    fn stale_list(&self) -> String {
        let s: Vec<&str> = SensorId::ALL
            .iter()
            .filter(|id| !self.sensor_fresh[id.index()])
            .map(|id| id.name())
            .collect();
        if s.is_empty() {
            "none".into()
        } else {
            s.join(",")
        }
    }

    fn plain_line(&self) -> String {
        let mut l = format!("seq={} time_s={:.3}", self.seq, self.time_s);
        for (i, name) in self.angle_names.iter().enumerate() {
            let _ = write!(
                l,
                " {name}={}",
                fmt_num(self.angles.get(i).copied().flatten(), 0, 2)
            );
        }
        let _ = write!(l, " stale={}", self.stale_list());
        if self.out_of_model {
            l.push_str(" model=out");
        }
        l
    }

    fn table(&self, addr: &str) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "imupose watch {addr}   leg {}   {} Hz   seq {}   time {:.3} s{}\x1b[K",
            self.leg,
            self.rate_hz,
            self.seq,
            self.time_s,
            self.session
                .as_ref()
                .map(|s| format!("   session {s}"))
                .unwrap_or_default()
        );
        let _ = writeln!(s, "\x1b[K");
        let _ = writeln!(s, "{:<26}{:>10}{:>12}  \x1b[K", "angle", "deg", "deg/s");
        for (i, name) in self.angle_names.iter().enumerate() {
            let joint = if name.starts_with("ankle") {
                0
            } else if name.starts_with("knee") {
                1
            } else {
                2
            };
            let stale = if self.joint_fresh[joint] {
                ""
            } else {
                "  STALE"
            };
            let _ = writeln!(
                s,
                "{name:<26}{}{}{stale}\x1b[K",
                fmt_num(self.angles.get(i).copied().flatten(), 10, 2),
                fmt_num(self.velocities.get(i).copied().flatten(), 12, 1)
            );
        }
        let _ = writeln!(s, "\x1b[K");
        let mut sensors = String::new();
        for id in SensorId::ALL {
            let st = if !self.sensor_fresh[id.index()] {
                "STALE".to_string()
            } else if self.sensor_state[id.index()].is_empty() {
                "ok".to_string()
            } else {
                self.sensor_state[id.index()].clone()
            };
            let _ = write!(sensors, "{id} {st}   ");
        }
        let _ = writeln!(s, "sensors: {sensors}\x1b[K");
        let joints: Vec<String> = JOINT_NAMES
            .iter()
            .enumerate()
            .map(|(i, j)| format!("{j} {}", if self.joint_fresh[i] { "ok" } else { "STALE" }))
            .collect();
        let _ = writeln!(s, "joints:  {}\x1b[K", joints.join("   "));
        if self.out_of_model {
            let _ = writeln!(
                s,
                "OUT OF THE MODEL (the foot left the floor: walking, turning): angles not valid until the patient stands still\x1b[K"
            );
        }
        let _ = writeln!(
            s,
            "clients {}   latency p50 {:.1} ms  p99 {:.1} ms   missed {}\x1b[K",
            self.clients, self.latency.0, self.latency.1, self.gaps
        );
        if let Some(w) = &self.warning {
            let _ = writeln!(s, "warning: {w}\x1b[K");
        }
        if let Some(n) = &self.note {
            let _ = writeln!(s, "{n}\x1b[K");
        }
        let _ = write!(s, "(Ctrl-C quits)\x1b[K\x1b[J");
        s
    }
}

enum Outcome {
    Quit,
    Reconnect(String),
    /// Refused before `hello` (a wrong or missing token, TLS needed): no retry.
    Refused(String),
}

async fn session(
    args: &Args,
    link: &Link,
    view: &mut View,
    out: &mut std::io::Stdout,
) -> anyhow::Result<Outcome> {
    let (rd, _wr) = connect(args, link).await?;
    let mut lines = BufReader::new(rd).lines();
    let mut greeted = false;
    if args.plain {
        writeln!(out, "# connected to {}", args.addr)?;
    }
    let mut last_draw = Instant::now() - Duration::from_secs(1);
    if !args.plain {
        let _ = write!(out, "\x1b[2J\x1b[H\x1b[?25l");
    }
    loop {
        let line = match lines.next_line().await {
            Ok(Some(l)) => l,
            Ok(None) => return Ok(Outcome::Reconnect("daemon closed the connection".into())),
            Err(e) => return Ok(Outcome::Reconnect(e.to_string())),
        };
        let Ok(m) = Message::parse(line.as_bytes()) else {
            continue;
        };
        match &m {
            Message::Hello(_) => greeted = true,
            Message::Error(e) if !greeted => return Ok(Outcome::Refused(e.message.clone())),
            _ => {}
        }
        let is_sample = view.apply(&m);
        if args.plain {
            if is_sample {
                writeln!(out, "{}", view.plain_line())?;
            } else if matches!(
                m,
                Message::Warning(_) | Message::Gap(_) | Message::Error(_) | Message::Bye(_)
            ) || matches!(m, Message::Hello(_)) && view.samples > 0
            {
                writeln!(out, "# {line}")?;
            }
            out.flush()?;
        } else if last_draw.elapsed() >= Duration::from_millis(100) || !is_sample {
            last_draw = Instant::now();
            write!(out, "\x1b[H{}", view.table(&args.addr))?;
            out.flush()?;
        }
        if args.count > 0 && view.samples >= args.count {
            return Ok(Outcome::Quit);
        }
    }
}

/// Runs the verb.
pub fn run(args: Args) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.rate.is_finite() && args.rate > 0.0,
        "--rate must be a positive number of Hz"
    );
    let link = Link::new(&args)?;
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let mut out = std::io::stdout();
    let mut view = View {
        rate_hz: args.rate,
        ..Default::default()
    };
    let result = rt.block_on(async {
        let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
        let mut waiting_said = false;
        loop {
            let outcome = tokio::select! {
                _ = tokio::signal::ctrl_c() => Ok(Outcome::Quit),
                _ = term.recv() => Ok(Outcome::Quit),
                r = session(&args, &link, &mut view, &mut out) => r,
            };
            match outcome {
                Ok(Outcome::Quit) => return anyhow::Ok(()),
                Ok(Outcome::Refused(why)) => {
                    anyhow::bail!("{}: the daemon refused the connection: {why}", args.addr)
                }
                Ok(Outcome::Reconnect(why)) => {
                    if !args.plain {
                        // The table ends mid-line ("(Ctrl-C quits)"): end it first, so
                        // that the message starts a line of its own.
                        let _ = writeln!(out);
                        let _ = out.flush();
                    }
                    eprintln!("imupose watch: {}: {why}; reconnecting", args.addr);
                    waiting_said = false;
                }
                Err(e) if e.downcast_ref::<Fatal>().is_some() => return Err(e),
                Err(e) => {
                    if !waiting_said {
                        eprintln!(
                            "imupose watch: waiting for the daemon at {} ({e})",
                            args.addr
                        );
                        waiting_said = true;
                    }
                }
            }
            tokio::select! {
                _ = tokio::signal::ctrl_c() => return Ok(()),
                _ = term.recv() => return Ok(()),
                _ = tokio::time::sleep(Duration::from_millis(500)) => {}
            }
        }
    });
    if !args.plain {
        let _ = writeln!(out, "\x1b[?25h");
    }
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn view_renders_plain_and_table() {
        let mut v = View::default();
        v.apply(
            &Message::parse(
                imupose_daemon::net::stream::hello_line("right", 20, Some("S2")).as_bytes(),
            )
            .unwrap(),
        );
        assert_eq!(v.rate_hz, 10.0);
        assert_eq!(v.session.as_deref(), Some("S2"));
        let s = Message::parse(
            br#"{"type":"sample","seq":40,"time_s":0.2,"angles":[1,2,3,45.5,5,6,null],"velocities":[0,0,0,0,0,0,0],"sensor_fresh":[true,false,true],"joint_fresh":[true,false,false]}"#,
        )
        .unwrap();
        assert!(v.apply(&s));
        let p = v.plain_line();
        assert!(
            p.starts_with("seq=40 time_s=0.200 ankle_internal_rotation=1.00"),
            "{p}"
        );
        assert!(p.contains("knee_flexion=45.50"), "{p}");
        assert!(p.contains("hip_internal_rotation=-"), "{p}");
        assert!(p.ends_with("stale=thigh"), "{p}");
        let t = v.table("x");
        assert!(t.contains("thigh STALE"), "{t}");
        assert!(t.contains("knee STALE"), "{t}");
        assert!(!t.contains("OUT OF THE MODEL"), "{t}");
        let s = Message::parse(
            br#"{"type":"sample","seq":41,"time_s":0.205,"angles":[1,2,3,45.5,5,6,7],"velocities":[0,0,0,0,0,0,0],"sensor_fresh":[true,true,true],"joint_fresh":[false,false,false],"settled":true,"in_model":false}"#,
        )
        .unwrap();
        assert!(v.apply(&s));
        assert!(
            v.plain_line().ends_with("stale=none model=out"),
            "{}",
            v.plain_line()
        );
        assert!(v.table("x").contains("OUT OF THE MODEL"));
    }
}
