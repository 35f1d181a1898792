//! `imupose init --out DIR [--wired|--dongle]`: writes a commented daemon config
//! (`imupose.toml`) and session file (`session.toml`) to start from; `check-config`
//! accepts both as written (it only warns about the ports until the sensors are plugged
//! in).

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

/// Runs the verb: writes both files, prints their paths and what to do next.
pub fn run(args: Args) -> anyhow::Result<()> {
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("{}: cannot create the directory", args.out.display()))?;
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
}
