//! `imupose init --out DIR [--wired|--dongle]`: writes a commented daemon config
//! (`imupose.toml`) and session file (`session.toml`) to start from; `check-config`
//! accepts both as written (it only warns about the ports until the sensors are plugged
//! in).
//!
//! `imupose init --tls --out DIR`: writes only a self-signed TLS certificate
//! (`DIR/cert.pem`) and its key (`DIR/key.pem`, mode 0600) for this machine's hostname,
//! `localhost`, the loopback addresses and every interface address (rcgen), and prints
//! the `[serve]` lines that use them and how to trust the certificate.

use std::path::{Path, PathBuf};

use anyhow::{Context as _, bail};

/// Arguments of `imupose init`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Directory to write `imupose.toml` and `session.toml` into (created if missing).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Three wired sensors, one USB port each (the default).
    #[arg(long, conflicts_with = "dongle")]
    pub wired: bool,
    /// Three wireless sensors behind one dongle.
    #[arg(long)]
    pub dongle: bool,
    /// Replace files that exist already.
    #[arg(long)]
    pub force: bool,
    /// Write only a self-signed TLS certificate and key (`cert.pem`, `key.pem`) for this
    /// machine, for `[serve] tls_cert` and `tls_key`.
    #[arg(long, conflicts_with_all = ["wired", "dongle"])]
    pub tls: bool,
    /// With `--tls`: another name or address the certificate is for (repeatable; the
    /// hostname, localhost, loopback and interface addresses are always in).
    #[arg(long, value_name = "NAME", requires = "tls")]
    pub san: Vec<String>,
    /// With `--tls`: days the certificate is valid, 1 to 3650.
    #[arg(long, default_value_t = 825, requires = "tls")]
    pub days: u32,
}

/// The daemon config's common part (`{SOURCE}` is replaced by the sensor section).
const CONFIG: &str = r#"# imupose daemon config (docs/formats.md#daemon-config), written by `imupose init`.
# Check it with `imupose check-config imupose.toml`; run it with
# `imupose run --config imupose.toml`; as a service, install it as
# /etc/imupose/imupose.toml (docs/install.md). Every key: docs/install.md, "Keys", and
# docs/formats.md#daemon-config (`imupose docs formats` prints it).
# Relative paths are relative to this file.

session = "session.toml"          # the subject and sensor placement: edit session.toml
# calibration = "calibration.csv" # optional: a calibration recording (docs/formats.md#session-calibration)
# tuning = "tuning.toml"          # optional: filter noise parameters from `imupose tune`

[serve]
tcp = "127.0.0.1:7600"            # the live stream (NDJSON over TCP); loopback: this machine only
# max_clients = 32                # further clients get an `error` line and are closed
# buffer_s = 2.0                  # per-client backlog (seconds) before a slow client misses frames
# client_timeout_s = 10.0         # a client that reads nothing this long (seconds) is dropped
# status_interval_s = 1.0         # period of `status` messages (seconds)

[record]
# enabled = true                  # every raw sample goes to one CSV per session
# dir = "recordings"              # default: $STATE_DIRECTORY (systemd: /var/lib/imupose),
                                  # else /var/lib/imupose; relative to this file
# flush_interval_s = 0.25         # lines reach the file at least this often (seconds, ≤ 0.5)
# sync_interval_s = 5.0           # fdatasync period (seconds)

{SOURCE}"#;

const WIRED: &str = r#"[sensors]
stream_interval_us = 5000         # 200 Hz per sensor (microseconds between samples)
# stale_after_s = 0.25            # a sensor silent this long (seconds) shows as stale

# One [[sensor]] per wired sensor, each of tibia, thigh and back once. Use stable port
# names: /dev/serial/by-id/usb-YEI_TECHNOLOGY_...-if00, or the udev rule's /dev/imu/<name>
# (systemd/99-imupose.rules, docs/install.md §3).
[[sensor]]
name = "tibia"
port = "/dev/imu/tibia"
# serial = "0001A2B3"             # optional: refuse a sensor with another serial number (hex)

[[sensor]]
name = "thigh"
port = "/dev/imu/thigh"

[[sensor]]
name = "back"
port = "/dev/imu/back"
"#;

const DONGLE: &str = r#"[sensors]
stream_interval_us = 10000        # 100 Hz per sensor over the wireless link (microseconds)
# stale_after_s = 0.25            # a sensor silent this long (seconds) shows as stale

# The dongle's port: /dev/serial/by-id/usb-YEI_TECHNOLOGY_...-if00, or the udev rule's
# /dev/imu/dongle (systemd/99-imupose.rules, docs/install.md §3).
[[dongle]]
port = "/dev/imu/dongle"
sensors = { tibia = 0, thigh = 1, back = 2 }   # logical ids (0..=14) paired in the dongle
"#;

/// The session file template.
pub const SESSION: &str = r#"# imupose session file (docs/formats.md#session-file), written by `imupose init`: the
# subject and where the sensors sit. Check it with `imupose check-config session.toml`.

[subject]
height = 1.70                     # metres: the one required key; measure the subject
sex = "female"                    # "female" or "male": picks the anthropometric table
leg = "right"                     # "right" or "left": the leg that wears the sensors
# Measured segment values (metres) override the tables' estimates from height and sex:
# tibia_length = 0.42
# thigh_length = 0.42
# pelvic_width = 0.25
# tibia_sensor_to_knee = 0.10
# thigh_sensor_to_knee = 0.15

# Sensor placements, when known (otherwise a calibration recording or the nominal
# placement is used; docs/estimator.md). Orientation: unit quaternion [w, x, y, z] taking
# sensor-frame vectors into the segment frame; position: metres in the segment frame.
# [sensors.tibia]
# orientation = [1.0, 0.0, 0.0, 0.0]
# position = [0.04, 0.04, 0.30]

# The calibration table's pose, for the calibration protocol
# (docs/formats.md#session-calibration):
# [calibration]
# table_orientation = [1.0, 0.0, 0.0, 0.0]
"#;

/// The daemon config template for wired (`dongle` false) or dongle sensors.
pub fn config_text(dongle: bool) -> String {
    CONFIG.replace("{SOURCE}", if dongle { DONGLE } else { WIRED })
}

fn write_new(path: &Path, text: &str, force: bool) -> anyhow::Result<()> {
    if path.exists() && !force {
        bail!(
            "{} exists already: not replaced (give --force to replace it)",
            path.display()
        );
    }
    std::fs::write(path, text).with_context(|| format!("{}: cannot write", path.display()))
}

/// Runs the verb: writes both files (or, with `--tls`, the certificate and key), prints
/// their paths and what to do next.
pub fn run(args: Args) -> anyhow::Result<()> {
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("{}: cannot create the directory", args.out.display()))?;
    if args.tls {
        return run_tls(&args);
    }
    let config = args.out.join("imupose.toml");
    let session = args.out.join("session.toml");
    // Check both before writing either, so that a refusal leaves nothing half done.
    for p in [&config, &session] {
        if p.exists() && !args.force {
            bail!(
                "{} exists already: not replaced (give --force to replace it)",
                p.display()
            );
        }
    }
    write_new(&config, &config_text(args.dongle), args.force)?;
    write_new(&session, SESSION, args.force)?;
    println!("wrote {}", config.display());
    println!("wrote {}", session.display());
    println!(
        "next: set the subject's height in {}, the {} in {}, then `imupose check-config {}`",
        session.display(),
        if args.dongle {
            "dongle's port"
        } else {
            "three ports"
        },
        config.display(),
        config.display()
    );
    Ok(())
}

/// The names a certificate for this machine is for: the hostname, `localhost`, the
/// loopback addresses, every interface address (link-local IPv6 left out), then `extra`;
/// each once.
pub fn machine_names(extra: &[String]) -> Vec<String> {
    let mut v: Vec<String> = Vec::new();
    if let Ok(h) = nix::unistd::gethostname()
        && let Some(h) = h.to_str()
        && !h.is_empty()
    {
        v.push(h.to_string());
    }
    v.extend(["localhost", "127.0.0.1", "::1"].map(String::from));
    if let Ok(addrs) = nix::ifaddrs::getifaddrs() {
        for a in addrs {
            let Some(sa) = a.address else { continue };
            // `1.2.3.4:0` or `[fe80::1%2]:0`: the address is the part before the port.
            let Ok(sock) = sa.to_string().parse::<std::net::SocketAddr>() else {
                continue;
            };
            let ip = sock.ip();
            if let std::net::IpAddr::V6(v6) = ip
                && (v6.segments()[0] & 0xffc0) == 0xfe80
            {
                continue;
            }
            v.push(ip.to_string());
        }
    }
    v.extend(extra.iter().cloned());
    let mut seen = std::collections::HashSet::new();
    v.retain(|n| seen.insert(n.to_ascii_lowercase()));
    v
}

/// A self-signed certificate (ECDSA P-256, server authentication) for `names`, valid for
/// `days` days from a day ago (clocks differ): `(cert PEM, key PEM, cert DER)`.
pub fn self_signed(names: &[String], days: u32) -> anyhow::Result<(String, String, Vec<u8>)> {
    let mut p = rcgen::CertificateParams::new(names.to_vec()).context("the certificate's names")?;
    let mut dn = rcgen::DistinguishedName::new();
    dn.push(
        rcgen::DnType::CommonName,
        names.first().map_or("imupose", String::as_str),
    );
    dn.push(rcgen::DnType::OrganizationName, "imupose (self-signed)");
    p.distinguished_name = dn;
    let now = time::OffsetDateTime::now_utc();
    p.not_before = now - time::Duration::days(1);
    p.not_after = now + time::Duration::days(i64::from(days));
    p.extended_key_usages = vec![rcgen::ExtendedKeyUsagePurpose::ServerAuth];
    p.key_usages = vec![rcgen::KeyUsagePurpose::DigitalSignature];
    let key = rcgen::KeyPair::generate().context("cannot make a key")?;
    let cert = p.self_signed(&key).context("cannot sign the certificate")?;
    Ok((cert.pem(), key.serialize_pem(), cert.der().to_vec()))
}

/// Writes `text` to a new file of mode `mode` (replacing one only with `force`).
fn write_mode(path: &Path, text: &str, mode: u32, force: bool) -> anyhow::Result<()> {
    use std::io::Write as _;
    use std::os::unix::fs::{OpenOptionsExt as _, PermissionsExt as _};
    let mut o = std::fs::OpenOptions::new();
    o.write(true).mode(mode);
    if force {
        o.create(true).truncate(true);
    } else {
        o.create_new(true);
    }
    let mut f = o
        .open(path)
        .with_context(|| format!("{}: cannot write", path.display()))?;
    // An existing file kept its mode: set it.
    f.set_permissions(std::fs::Permissions::from_mode(mode))
        .with_context(|| format!("{}: cannot set its mode", path.display()))?;
    f.write_all(text.as_bytes())
        .with_context(|| format!("{}: cannot write", path.display()))
}

/// `init --tls`: the certificate, the key, and how to use and trust them.
fn run_tls(args: &Args) -> anyhow::Result<()> {
    anyhow::ensure!(
        (1..=3650).contains(&args.days),
        "--days must be 1 to 3650, got {}",
        args.days
    );
    let cert = args.out.join("cert.pem");
    let key = args.out.join("key.pem");
    for p in [&cert, &key] {
        if p.exists() && !args.force {
            bail!(
                "{} exists already: not replaced (give --force to replace it)",
                p.display()
            );
        }
    }
    let names = machine_names(&args.san);
    let (cert_pem, key_pem, der) = self_signed(&names, args.days)?;
    write_mode(&key, &key_pem, 0o600, args.force)?;
    write_mode(&cert, &cert_pem, 0o644, args.force)?;
    let info = imupose_daemon::net::tls::cert_info(&der)?;
    let fingerprint: Vec<String> = ring::digest::digest(&ring::digest::SHA256, &der)
        .as_ref()
        .iter()
        .map(|b| format!("{b:02X}"))
        .collect();
    let (c, k) = (cert.display(), key.display());
    println!(
        "wrote {c} (self-signed, valid until {}; for {})",
        info.not_after(),
        names.join(", ")
    );
    println!("wrote {k} (mode 0600: the daemon's user must be able to read it; never copy it)");
    println!("SHA-256 fingerprint: {}", fingerprint.join(":"));
    println!(
        r#"
In the daemon config's [serve] table (relative paths are relative to the config file):
  tls_cert = "{c}"
  tls_key = "{k}"
  tokens_file = "tokens"        # one `NAME TOKEN` a line (docs/dashboard.md, "Tokens")
A new certificate later: replace both files (reloaded within 2 s) or send SIGHUP.

Trust the certificate on each device that connects (copy cert.pem, never key.pem), or
compare the fingerprint above when the browser shows it:
  imupose watch / session:  --tls-ca {c} --token-file FILE
  Firefox:    Settings > Privacy & Security > Certificates > View Certificates >
              Servers > Add Exception (https://ADDRESS:7601/), or Authorities > Import
  Chromium:   certutil -d sql:$HOME/.pki/nssdb -A -t "P,," -n imupose -i {c}
              (package libnss3-tools); Windows: certutil -addstore Root cert.pem
  The OS store (Debian/Ubuntu: curl, Python, most programs):
              cp {c} /usr/local/share/ca-certificates/imupose.crt && update-ca-certificates
  Android:    Settings > Security > Encryption & credentials > Install a certificate > CA
  iPad/iPhone: open cert.pem, install the profile, then Settings > General > About >
              Certificate Trust Settings: turn it on"#
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use imupose_daemon::config::{Config, Source};
    use imupose_formats::session::Session;

    /// A directory path (not created) inside a temporary directory that lives as long as
    /// the first element.
    fn dir(name: &str) -> (imupose_testkit::TestDir, PathBuf) {
        let t = imupose_testkit::temp_dir("init");
        let d = t.join(name);
        (t, d)
    }

    #[test]
    fn templates_parse_as_what_they_claim() {
        for dongle in [false, true] {
            let (_t, d) = dir(if dongle { "dongle" } else { "wired" });
            run(Args {
                out: d.clone(),
                wired: !dongle,
                dongle,
                force: false,
                tls: false,
                san: Vec::new(),
                days: 825,
            })
            .unwrap();
            let c = Config::load(&d.join("imupose.toml")).unwrap();
            match (&c.source, dongle) {
                (Source::Wired(s), false) => assert_eq!(s.len(), 3),
                (Source::Dongle(s), true) => assert_eq!(s[0].sensors.len(), 3),
                (s, _) => panic!("{s:?}"),
            }
            assert_eq!(c.serve.tcp.to_string(), "127.0.0.1:7600");
            assert_eq!(c.session, d.join("session.toml"));
            let s = Session::load(&c.session).unwrap();
            assert_eq!(s.height, 1.70);
            // Ports of the template do not exist here: warnings, one per port.
            let ports = c
                .warnings
                .iter()
                .filter(|w| w.key.as_deref().is_some_and(|k| k.ends_with(".port")))
                .count();
            assert_eq!(ports, if dongle { 1 } else { 3 }, "{:?}", c.warnings);
            // A second run refuses to replace them, and leaves them as they were.
            std::fs::write(d.join("session.toml"), "[subject]\nheight = 1.8\n").unwrap();
            let e = run(Args {
                out: d.clone(),
                wired: false,
                dongle,
                force: false,
                tls: false,
                san: Vec::new(),
                days: 825,
            })
            .unwrap_err()
            .to_string();
            assert!(e.contains("exists already"), "{e}");
            assert_eq!(
                std::fs::read_to_string(d.join("session.toml")).unwrap(),
                "[subject]\nheight = 1.8\n"
            );
            std::fs::remove_dir_all(&d).ok();
        }
    }

    #[test]
    fn tls_writes_a_certificate_for_this_machine_and_a_private_key() {
        use std::os::unix::fs::PermissionsExt as _;
        let (_t, d) = dir("tls");
        let args = |force| Args {
            out: d.clone(),
            wired: false,
            dongle: false,
            force,
            tls: true,
            san: vec!["clinic-pc.local".into(), "10.213.7.2".into()],
            days: 40,
        };
        run(args(false)).unwrap();
        let mode = |f: &str| std::fs::metadata(d.join(f)).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode("key.pem"), 0o600);
        assert_eq!(mode("cert.pem"), 0o644);
        assert!(
            !d.join("imupose.toml").exists(),
            "--tls writes only the pair"
        );
        // The daemon loads the pair; the names and expiry are as asked.
        let (_, info) =
            imupose_daemon::net::tls::load_pair(&d.join("cert.pem"), &d.join("key.pem")).unwrap();
        let days = info.days_left(imupose_daemon::net::tls::now_unix_s());
        assert!((39.9..40.1).contains(&days), "{days}");
        let names = machine_names(&["clinic-pc.local".into()]);
        assert!(names.iter().any(|n| n == "localhost"));
        assert!(names.iter().any(|n| n == "127.0.0.1"));
        assert_eq!(names.iter().filter(|n| *n == "clinic-pc.local").count(), 1);
        let pem = std::fs::read_to_string(d.join("cert.pem")).unwrap();
        assert!(pem.starts_with("-----BEGIN CERTIFICATE-----"));
        // A second run refuses to replace them; --force does, keeping the key private.
        let e = run(args(false)).unwrap_err().to_string();
        assert!(e.contains("exists already"), "{e}");
        std::fs::set_permissions(d.join("key.pem"), std::fs::Permissions::from_mode(0o644))
            .unwrap();
        run(args(true)).unwrap();
        assert_eq!(mode("key.pem"), 0o600);
        assert_ne!(std::fs::read_to_string(d.join("cert.pem")).unwrap(), pem);
        let mut bad = args(true);
        bad.days = 0;
        assert!(run(bad).unwrap_err().to_string().contains("--days"));
    }
}
