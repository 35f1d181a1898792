//! The daemon config file (interfaces.md §7), parsed strictly.
//!
//! ```toml
//! session = "session.toml"        # required; relative paths are relative to this file
//! calibration = "calib.csv"       # optional calibration recording (interfaces.md §5)
//! tuning = "tuning.toml"          # optional filter noise parameters
//!
//! [serve]
//! tcp = "127.0.0.1:7600"          # live stream (interfaces.md §6); loopback by default
//! max_clients = 32                # further clients get an error line and are closed
//! buffer_s = 2.0                  # per-client backlog before frames are dropped, seconds
//! client_timeout_s = 10.0         # a client that accepts no bytes this long is closed, s
//! status_interval_s = 1.0         # period of `status` messages, seconds
//! # send_buffer_bytes = 65536     # kernel send buffer per client (SO_SNDBUF), bytes
//! # http = "127.0.0.1:7601"       # dashboard, SSE, WebSocket, JSON API (docs/dashboard.md)
//! # token_file = "token"          # required when `http` is not loopback
//!
//! [record]
//! enabled = true                  # default: true for sensors, false for [replay]
//! dir = "recordings"              # default: $STATE_DIRECTORY, else /var/lib/imupose
//! flush_interval_s = 0.25         # written to the file at least this often, seconds
//! sync_interval_s = 5.0           # fdatasync period, seconds
//! queue_samples = 8192            # estimator → writer queue; overflow is counted, samples
//!
//! [sensors]
//! stream_interval_us = 5000       # period asked of each sensor, µs (default 5000 wired, 10000 dongle)
//! stale_after_s = 0.25            # a sensor silent this long is reported stale, seconds
//!
//! [realtime]
//! priority = 10                   # SCHED_FIFO priority of the reader and estimator threads
//!                                 # (1..=99; 0 = normal scheduling); nice -10 if refused
//!
//! [[sensor]]                      # wired sensors, one per port ...
//! name = "tibia"                  # tibia | thigh | back
//! port = "/dev/serial/by-id/usb-YEI_TECHNOLOGY_USB_Unit_0001A2B3-if00"
//! serial = "0001A2B3"             # optional: the sensor's serial number (hex), checked
//!
//! # [[dongle]]                    # ... or wireless sensors behind a dongle
//! # port = "/dev/ttyACM0"
//! # sensors = { tibia = 0, thigh = 1, back = 2 }   # logical ids 0..=14
//!
//! # [replay]                      # ... or a recording stands in for the sensors
//! # recording = "demo.csv"
//! # realtime = true
//! # loop = true
//! ```
//!
//! Every error names the file, the line and column, and the key at fault, on one line.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use imupose_pipeline::types::SensorId;
use serde::Deserialize;
use toml::Spanned;

use imupose_formats::tomlfile::{self, KeySpec};

/// Where `imupose run` looks for its config when `--config` is not given.
pub const SYSTEM_CONFIG: &str = "/etc/imupose/imupose.toml";
/// The live stream's default address (interfaces.md §6: loopback, port 7600).
pub const DEFAULT_TCP: &str = "127.0.0.1:7600";
/// Where recordings go when neither `[record] dir` nor `$STATE_DIRECTORY` is set.
pub const DEFAULT_RECORD_DIR: &str = "/var/lib/imupose";
/// Highest logical id a 3-Space wireless dongle pairs.
pub const MAX_LOGICAL_ID: i64 = 14;

/// A config error: file, 1-based line and column (when known), key (when known), and
/// what is wrong and expected, in plain words (the TOML helper shared with the session
/// file).
pub use imupose_formats::tomlfile::TomlError as ConfigError;
pub use imupose_formats::tomlfile::line_col;

/// Every key of the daemon config and what it expects, in plain words (error messages
/// quote it). A new key: one line here, one field in its `Raw…` struct below.
pub const CONFIG_KEYS: &[KeySpec] = &[
    KeySpec {
        key: "session",
        expect: "the session file's path in double quotes (e.g. session = \"session.toml\")",
    },
    KeySpec {
        key: "calibration",
        expect: "the calibration recording's path (CSV) in double quotes",
    },
    KeySpec {
        key: "tuning",
        expect: "the tuning file's path in double quotes (as written by imupose tune)",
    },
    KeySpec {
        key: "serve",
        expect: "a [serve] table",
    },
    KeySpec {
        key: "serve.tcp",
        expect: "an address IP:PORT in double quotes (e.g. \"127.0.0.1:7600\")",
    },
    KeySpec {
        key: "serve.max_clients",
        expect: "a whole number of clients, 1 to 10000",
    },
    KeySpec {
        key: "serve.buffer_s",
        expect: "a number of seconds, above 0 and at most 60 (e.g. 2.0)",
    },
    KeySpec {
        key: "serve.client_timeout_s",
        expect: "a number of seconds above 0 (e.g. 10.0)",
    },
    KeySpec {
        key: "serve.status_interval_s",
        expect: "a number of seconds above 0 (e.g. 1.0)",
    },
    KeySpec {
        key: "serve.send_buffer_bytes",
        expect: "a whole number of bytes, 1024 to 1073741824",
    },
    KeySpec {
        key: "serve.http",
        expect: "an address IP:PORT in double quotes for the dashboard and HTTP API (e.g. \"127.0.0.1:7601\"); a non-loopback address needs serve.token_file",
    },
    KeySpec {
        key: "serve.token_file",
        expect: "the path, in double quotes, of a file holding the access token (at least 16 characters)",
    },
    KeySpec {
        key: "realtime",
        expect: "a [realtime] table",
    },
    KeySpec {
        key: "realtime.priority",
        expect: "a whole number 0 to 99: the SCHED_FIFO priority of the reader, estimator and network threads (0 = normal scheduling)",
    },
    KeySpec {
        key: "record",
        expect: "a [record] table",
    },
    KeySpec {
        key: "record.enabled",
        expect: "true or false",
    },
    KeySpec {
        key: "record.dir",
        expect: "a directory path in double quotes (e.g. \"/var/lib/imupose\")",
    },
    KeySpec {
        key: "record.flush_interval_s",
        expect: "a number of seconds above 0 (at most 0.5 is used)",
    },
    KeySpec {
        key: "record.sync_interval_s",
        expect: "a number of seconds above 0 (e.g. 5.0)",
    },
    KeySpec {
        key: "record.queue_samples",
        expect: "a whole number of samples, 64 to 16777216",
    },
    KeySpec {
        key: "sensors",
        expect: "a [sensors] table",
    },
    KeySpec {
        key: "sensors.stream_interval_us",
        expect: "a whole number of microseconds, 1000 to 1000000 (5000 = 200 Hz)",
    },
    KeySpec {
        key: "sensors.stale_after_s",
        expect: "a number of seconds above 0 (e.g. 0.25)",
    },
    KeySpec {
        key: "sensor",
        expect: "[[sensor]] tables, one per wired sensor",
    },
    KeySpec {
        key: "sensor.name",
        expect: "\"tibia\", \"thigh\" or \"back\"",
    },
    KeySpec {
        key: "sensor.port",
        expect: "the serial port's path in double quotes (e.g. \"/dev/imu/tibia\")",
    },
    KeySpec {
        key: "sensor.serial",
        expect: "the sensor's serial number in hex, in double quotes (e.g. \"0001A2B3\")",
    },
    KeySpec {
        key: "dongle",
        expect: "[[dongle]] tables, one per wireless dongle",
    },
    KeySpec {
        key: "dongle.port",
        expect: "the dongle's serial port path in double quotes (e.g. \"/dev/imu/dongle\")",
    },
    KeySpec {
        key: "dongle.sensors",
        expect: "the logical ids of the paired sensors, e.g. { tibia = 0, thigh = 1, back = 2 }",
    },
    KeySpec {
        key: "dongle.sensors.*",
        expect: "a logical id, a whole number 0 to 14",
    },
    KeySpec {
        key: "replay",
        expect: "a [replay] table",
    },
    KeySpec {
        key: "replay.recording",
        expect: "the recording's path (CSV) in double quotes",
    },
    KeySpec {
        key: "replay.realtime",
        expect: "true or false",
    },
    KeySpec {
        key: "replay.loop",
        expect: "true or false",
    },
];

/// The whole daemon configuration, validated, with every path absolute or as given
/// when absolute, and every default filled in.
#[derive(Debug, Clone, PartialEq)]
pub struct Config {
    /// The config file itself.
    pub path: PathBuf,
    /// The session file (interfaces.md §3).
    pub session: PathBuf,
    /// Optional calibration recording (interfaces.md §2 CSV).
    pub calibration: Option<PathBuf>,
    /// Optional tuning file (filter noise parameters).
    pub tuning: Option<PathBuf>,
    /// The live stream.
    pub serve: ServeConfig,
    /// Raw-sample recording.
    pub record: RecordConfig,
    /// Sensor-wide settings.
    pub sensors: SensorsConfig,
    /// Thread scheduling of the latency-critical threads.
    pub realtime: RealtimeConfig,
    /// Where samples come from.
    pub source: Source,
    /// What is not wrong but will not work yet: serial ports that do not exist (a sensor
    /// may be plugged in later), a recording directory that does not exist or is not a
    /// directory. `check-config` prints them; `run` logs them.
    pub warnings: Vec<ConfigError>,
}

/// `[serve]`: the live TCP stream.
#[derive(Debug, Clone, PartialEq)]
pub struct ServeConfig {
    /// Listening address; loopback 127.0.0.1:7600 by default.
    pub tcp: SocketAddr,
    /// Most clients served at once; further ones get an `error` line and are closed.
    pub max_clients: usize,
    /// Per-client backlog, seconds of frames, before a client is counted as lagging.
    pub buffer_s: f64,
    /// A client whose socket accepts no bytes for this long is disconnected, seconds.
    pub client_timeout_s: f64,
    /// Period of `status` messages, seconds.
    pub status_interval_s: f64,
    /// Kernel send buffer (SO_SNDBUF) per client socket, bytes; `None` = kernel default.
    pub send_buffer_bytes: Option<usize>,
    /// HTTP server address (dashboard, SSE, WebSocket, API); `None` = off.
    pub http: Option<SocketAddr>,
    /// File holding the HTTP access token (required when `http` is not loopback).
    pub token_file: Option<PathBuf>,
}

/// `[record]`: one CSV file per session of every raw sample.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordConfig {
    /// Whether samples are recorded.
    pub enabled: bool,
    /// Directory of the recordings.
    pub dir: PathBuf,
    /// Buffered lines reach the file at least this often, seconds.
    pub flush_interval_s: f64,
    /// fdatasync period, seconds.
    pub sync_interval_s: f64,
    /// Capacity of the estimator → writer queue, samples.
    pub queue_samples: usize,
}

/// `[sensors]`: settings common to all sensors.
#[derive(Debug, Clone, PartialEq)]
pub struct SensorsConfig {
    /// Streaming period asked of each sensor, microseconds (default 5000 = 200 Hz for
    /// wired sensors, 10000 = 100 Hz behind a dongle).
    pub stream_interval_us: u32,
    /// A sensor with no sample for this long is reported stale, seconds.
    pub stale_after_s: f64,
}

/// `[realtime]`: scheduling of the driver's reader threads and the estimator thread.
#[derive(Debug, Clone, PartialEq)]
pub struct RealtimeConfig {
    /// `SCHED_FIFO` priority, 1..=99; 0 = normal scheduling (default 10). When the
    /// policy is refused the threads fall back to nice −10, logged.
    pub priority: u8,
}

/// One wired sensor: `[[sensor]]`.
#[derive(Debug, Clone, PartialEq)]
pub struct WiredSensor {
    /// Which body segment it sits on.
    pub id: SensorId,
    /// Serial port path.
    pub port: PathBuf,
    /// Expected serial number, when given.
    pub serial: Option<u32>,
}

/// One wireless dongle: `[[dongle]]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Dongle {
    /// Serial port path of the dongle.
    pub port: PathBuf,
    /// The sensors paired with it, by logical id (0..=14).
    pub sensors: Vec<(SensorId, u8)>,
}

/// `[replay]`: a recording stands in for the sensors.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplaySource {
    /// The recording (interfaces.md §2 CSV).
    pub recording: PathBuf,
    /// Paced at recording speed when true, else as fast as possible.
    pub realtime: bool,
    /// Start over at the end, time shifted so that `time_s` keeps increasing.
    pub looping: bool,
}

/// Where the samples come from: exactly one kind.
#[derive(Debug, Clone, PartialEq)]
pub enum Source {
    /// Wired sensors, one per port.
    Wired(Vec<WiredSensor>),
    /// Wireless sensors behind one or more dongles.
    Dongle(Vec<Dongle>),
    /// A recording.
    Replay(ReplaySource),
}

impl Source {
    /// True for real sensors (wired or dongle).
    pub fn is_hardware(&self) -> bool {
        !matches!(self, Source::Replay(_))
    }
}

// ---------------------------------------------------------------------------------------
// Raw (serde) shapes.

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawConfig {
    session: Option<Spanned<String>>,
    calibration: Option<Spanned<String>>,
    tuning: Option<Spanned<String>>,
    serve: Option<RawServe>,
    record: Option<RawRecord>,
    sensors: Option<RawSensors>,
    realtime: Option<RawRealtime>,
    #[serde(default)]
    sensor: Vec<Spanned<RawSensor>>,
    #[serde(default)]
    dongle: Vec<Spanned<RawDongle>>,
    replay: Option<Spanned<RawReplay>>,
}

#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct RawServe {
    tcp: Option<Spanned<String>>,
    max_clients: Option<Spanned<i64>>,
    buffer_s: Option<Spanned<f64>>,
    client_timeout_s: Option<Spanned<f64>>,
    status_interval_s: Option<Spanned<f64>>,
    send_buffer_bytes: Option<Spanned<i64>>,
    http: Option<Spanned<String>>,
    token_file: Option<Spanned<String>>,
}

#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct RawRecord {
    enabled: Option<bool>,
    dir: Option<Spanned<String>>,
    flush_interval_s: Option<Spanned<f64>>,
    sync_interval_s: Option<Spanned<f64>>,
    queue_samples: Option<Spanned<i64>>,
}

#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct RawSensors {
    stream_interval_us: Option<Spanned<i64>>,
    stale_after_s: Option<Spanned<f64>>,
}

#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct RawRealtime {
    priority: Option<Spanned<i64>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSensor {
    name: Spanned<String>,
    port: Spanned<String>,
    serial: Option<Spanned<String>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawDongle {
    port: Spanned<String>,
    sensors: Spanned<BTreeMap<String, Spanned<i64>>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawReplay {
    recording: Spanned<String>,
    realtime: Option<bool>,
    #[serde(rename = "loop")]
    looping: Option<bool>,
}

// ---------------------------------------------------------------------------------------

struct Ctx<'a> {
    file: &'a Path,
    text: &'a str,
    dir: PathBuf,
}

impl Ctx<'_> {
    fn err_at(
        &self,
        span: std::ops::Range<usize>,
        key: &str,
        msg: impl Into<String>,
    ) -> ConfigError {
        tomlfile::error_at(self.file, self.text, span, key, msg)
    }

    fn resolve(&self, p: &str) -> PathBuf {
        let p = Path::new(p);
        if p.is_absolute() {
            p.to_path_buf()
        } else {
            self.dir.join(p)
        }
    }

    fn path(
        &self,
        s: &Spanned<String>,
        key: &str,
        must_exist: bool,
    ) -> Result<PathBuf, ConfigError> {
        if s.get_ref().trim().is_empty() {
            return Err(self.err_at(
                s.span(),
                key,
                "expected a file path in double quotes, found an empty text",
            ));
        }
        let p = self.resolve(s.get_ref());
        if must_exist && !p.is_file() {
            return Err(self.err_at(s.span(), key, format!("file not found: {}", p.display())));
        }
        Ok(p)
    }

    fn positive(
        &self,
        v: &Option<Spanned<f64>>,
        key: &str,
        default: f64,
    ) -> Result<f64, ConfigError> {
        match v {
            None => Ok(default),
            Some(s) if s.get_ref().is_finite() && *s.get_ref() > 0.0 => Ok(*s.get_ref()),
            Some(s) => Err(self.err_at(
                s.span(),
                key,
                format!("expected a number above 0, found {}", s.get_ref()),
            )),
        }
    }

    fn int_range(
        &self,
        v: &Option<Spanned<i64>>,
        key: &str,
        default: i64,
        lo: i64,
        hi: i64,
    ) -> Result<i64, ConfigError> {
        match v {
            None => Ok(default),
            Some(s) if (lo..=hi).contains(s.get_ref()) => Ok(*s.get_ref()),
            Some(s) => Err(self.err_at(
                s.span(),
                key,
                format!(
                    "expected a whole number from {lo} to {hi}, found {}",
                    s.get_ref()
                ),
            )),
        }
    }
}

impl Config {
    /// Reads and validates the config file at `path`. Referenced files (session,
    /// calibration, tuning, replay recording) must exist; serial ports need not (a sensor
    /// may be plugged in later).
    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError {
            file: path.to_path_buf(),
            line_col: None,
            key: None,
            message: format!("cannot read config: {e}"),
        })?;
        Config::parse(path, &text)
    }

    /// Validates config `text` as if read from `path` (relative paths resolve against
    /// `path`'s directory).
    pub fn parse(path: &Path, text: &str) -> Result<Config, ConfigError> {
        let abs = if path.is_absolute() {
            path.to_path_buf()
        } else {
            std::env::current_dir()
                .map(|d| d.join(path))
                .unwrap_or_else(|_| path.to_path_buf())
        };
        let dir = abs
            .parent()
            .map(Path::to_path_buf)
            .unwrap_or_else(|| PathBuf::from("."));
        let cx = Ctx {
            file: path,
            text,
            dir,
        };

        if imupose_formats::session::looks_like_session(text) {
            return Err(ConfigError {
                file: path.to_path_buf(),
                line_col: None,
                key: None,
                message: format!(
                    "this is a session file (docs/formats.md#session-file: [subject], [sensors.*], [calibration]), not a daemon config; a daemon config names it with session = \"{}\" (`imupose init --out DIR` writes both)",
                    path.file_name()
                        .map(|n| n.to_string_lossy())
                        .unwrap_or_default()
                ),
            });
        }
        let raw: RawConfig = tomlfile::from_str(path, text, CONFIG_KEYS)?;

        let session = match &raw.session {
            Some(s) => cx.path(s, "session", true)?,
            None => {
                return Err(ConfigError {
                    file: path.to_path_buf(),
                    line_col: Some((1, 1)),
                    key: Some("session".into()),
                    message: "missing: the session file (docs/formats.md#session-file) is required"
                        .into(),
                });
            }
        };
        let calibration = raw
            .calibration
            .as_ref()
            .map(|s| cx.path(s, "calibration", true))
            .transpose()?;
        let tuning = raw
            .tuning
            .as_ref()
            .map(|s| cx.path(s, "tuning", true))
            .transpose()?;

        // [serve]
        let rs = raw.serve.unwrap_or_default();
        let tcp = match &rs.tcp {
            None => DEFAULT_TCP.parse().expect("default address parses"),
            Some(s) => s.get_ref().trim().parse::<SocketAddr>().map_err(|_| {
                cx.err_at(
                    s.span(),
                    "serve.tcp",
                    format!("`{}` is not IP:PORT (e.g. 127.0.0.1:7600)", s.get_ref()),
                )
            })?,
        };
        let http = match &rs.http {
            None => None,
            Some(s) => Some(s.get_ref().trim().parse::<SocketAddr>().map_err(|_| {
                cx.err_at(
                    s.span(),
                    "serve.http",
                    format!("`{}` is not IP:PORT (e.g. 127.0.0.1:7601)", s.get_ref()),
                )
            })?),
        };
        let token_file = rs
            .token_file
            .as_ref()
            .map(|s| cx.path(s, "serve.token_file", true))
            .transpose()?;
        if let (Some(h), None) = (&http, &token_file)
            && !h.ip().is_loopback()
        {
            let s = rs.http.as_ref().expect("set");
            return Err(cx.err_at(
                s.span(),
                "serve.http",
                format!(
                    "{h} is not loopback: set [serve] token_file (a file holding the access token)"
                ),
            ));
        }
        let serve = ServeConfig {
            http,
            token_file,
            tcp,
            max_clients: cx.int_range(&rs.max_clients, "serve.max_clients", 32, 1, 10_000)?
                as usize,
            buffer_s: cx.positive(&rs.buffer_s, "serve.buffer_s", 2.0)?,
            client_timeout_s: cx.positive(&rs.client_timeout_s, "serve.client_timeout_s", 10.0)?,
            status_interval_s: cx.positive(
                &rs.status_interval_s,
                "serve.status_interval_s",
                1.0,
            )?,
            send_buffer_bytes: rs
                .send_buffer_bytes
                .as_ref()
                .map(|_| {
                    cx.int_range(
                        &rs.send_buffer_bytes,
                        "serve.send_buffer_bytes",
                        0,
                        1024,
                        1 << 30,
                    )
                    .map(|v| v as usize)
                })
                .transpose()?,
        };
        if serve.buffer_s > 60.0 {
            let s = rs.buffer_s.as_ref().expect("set");
            return Err(cx.err_at(s.span(), "serve.buffer_s", "at most 60 seconds"));
        }

        // Source.
        let kinds = [
            !raw.sensor.is_empty(),
            !raw.dongle.is_empty(),
            raw.replay.is_some(),
        ];
        let n_kinds = kinds.iter().filter(|k| **k).count();
        if n_kinds != 1 {
            let msg = if n_kinds == 0 {
                "no source: give [[sensor]] entries, [[dongle]] entries or a [replay] table"
            } else {
                "more than one source kind: give only one of [[sensor]], [[dongle]] or [replay]"
            };
            let span = raw
                .replay
                .as_ref()
                .map(|r| r.span())
                .or_else(|| raw.dongle.first().map(|d| d.span()))
                .unwrap_or(0..0);
            let mut e = cx.err_at(span, "sensor/dongle/replay", msg);
            if n_kinds == 0 {
                e.line_col = None;
            }
            return Err(e);
        }
        let mut seen: [Option<usize>; 3] = [None; 3];
        let mut note =
            |id: SensorId, span: std::ops::Range<usize>, key: &str| -> Result<(), ConfigError> {
                if let Some(prev) = seen[id.index()] {
                    let (pl, _) = line_col(text, prev);
                    return Err(cx.err_at(
                        span,
                        key,
                        format!("sensor `{id}` given twice (also on line {pl})"),
                    ));
                }
                seen[id.index()] = Some(span.start);
                Ok(())
            };
        let sensor_id = |s: &Spanned<String>, key: &str| -> Result<SensorId, ConfigError> {
            SensorId::from_name(s.get_ref()).ok_or_else(|| {
                cx.err_at(
                    s.span(),
                    key,
                    format!(
                        "unknown sensor `{}`; expected tibia, thigh or back",
                        s.get_ref()
                    ),
                )
            })
        };
        let source = if !raw.sensor.is_empty() {
            let mut out = Vec::new();
            for (i, s) in raw.sensor.iter().enumerate() {
                let s = s.get_ref();
                let id = sensor_id(&s.name, &format!("sensor[{i}].name"))?;
                note(id, s.name.span(), &format!("sensor[{i}].name"))?;
                if s.port.get_ref().trim().is_empty() {
                    return Err(cx.err_at(
                        s.port.span(),
                        &format!("sensor[{i}].port"),
                        "empty port",
                    ));
                }
                let serial = match &s.serial {
                    None => None,
                    Some(sr) => {
                        let t = sr.get_ref().trim().trim_start_matches("0x");
                        Some(u32::from_str_radix(t, 16).map_err(|_| {
                            cx.err_at(
                                sr.span(),
                                &format!("sensor[{i}].serial"),
                                format!(
                                    "`{}` is not a hex serial number (up to 8 digits)",
                                    sr.get_ref()
                                ),
                            )
                        })?)
                    }
                };
                out.push(WiredSensor {
                    id,
                    port: PathBuf::from(s.port.get_ref()),
                    serial,
                });
            }
            Source::Wired(out)
        } else if !raw.dongle.is_empty() {
            let mut out = Vec::new();
            for (i, d) in raw.dongle.iter().enumerate() {
                let d = d.get_ref();
                if d.port.get_ref().trim().is_empty() {
                    return Err(cx.err_at(
                        d.port.span(),
                        &format!("dongle[{i}].port"),
                        "empty port",
                    ));
                }
                if d.sensors.get_ref().is_empty() {
                    return Err(cx.err_at(
                        d.sensors.span(),
                        &format!("dongle[{i}].sensors"),
                        "no sensors paired",
                    ));
                }
                let mut ids: Vec<(SensorId, u8)> = Vec::new();
                for (name, lid) in d.sensors.get_ref() {
                    let key = format!("dongle[{i}].sensors.{name}");
                    let id = SensorId::from_name(name).ok_or_else(|| {
                        cx.err_at(
                            lid.span(),
                            &key,
                            format!("unknown sensor `{name}`; expected tibia, thigh or back"),
                        )
                    })?;
                    let v = *lid.get_ref();
                    if !(0..=MAX_LOGICAL_ID).contains(&v) {
                        return Err(cx.err_at(
                            lid.span(),
                            &key,
                            format!("expected a logical id from 0 to {MAX_LOGICAL_ID}, found {v}"),
                        ));
                    }
                    if let Some((other, _)) = ids.iter().find(|(_, l)| i64::from(*l) == v) {
                        return Err(cx.err_at(
                            lid.span(),
                            &key,
                            format!("logical id {v} already used by `{other}`"),
                        ));
                    }
                    note(id, lid.span(), &key)?;
                    ids.push((id, v as u8));
                }
                ids.sort();
                out.push(Dongle {
                    port: PathBuf::from(d.port.get_ref()),
                    sensors: ids,
                });
            }
            Source::Dongle(out)
        } else {
            let r = raw.replay.as_ref().expect("one kind").get_ref();
            Source::Replay(ReplaySource {
                recording: cx.path(&r.recording, "replay.recording", true)?,
                realtime: r.realtime.unwrap_or(true),
                looping: r.looping.unwrap_or(true),
            })
        };
        if source.is_hardware() {
            let missing: Vec<&str> = SensorId::ALL
                .iter()
                .filter(|id| seen[id.index()].is_none())
                .map(|id| id.name())
                .collect();
            if !missing.is_empty() {
                let span = raw
                    .sensor
                    .first()
                    .map(|s| s.span())
                    .or_else(|| raw.dongle.first().map(|d| d.span()))
                    .unwrap_or(0..0);
                let key = if raw.sensor.is_empty() {
                    "dongle"
                } else {
                    "sensor"
                };
                return Err(cx.err_at(
                    span,
                    key,
                    format!(
                        "all three sensors are needed; missing: {}",
                        missing.join(", ")
                    ),
                ));
            }
        }

        // [record]
        let rr = raw.record.unwrap_or_default();
        let dir = match &rr.dir {
            Some(d) => cx.path(d, "record.dir", false)?,
            None => default_record_dir(),
        };
        let record = RecordConfig {
            enabled: rr.enabled.unwrap_or(source.is_hardware()),
            dir,
            flush_interval_s: cx
                .positive(&rr.flush_interval_s, "record.flush_interval_s", 0.25)?
                .min(0.5),
            sync_interval_s: cx.positive(&rr.sync_interval_s, "record.sync_interval_s", 5.0)?,
            queue_samples: cx.int_range(
                &rr.queue_samples,
                "record.queue_samples",
                8192,
                64,
                1 << 24,
            )? as usize,
        };

        // [sensors]
        let rn = raw.sensors.unwrap_or_default();
        let sensors = SensorsConfig {
            stream_interval_us: cx.int_range(
                &rn.stream_interval_us,
                "sensors.stream_interval_us",
                if matches!(source, Source::Wired(_)) {
                    5_000
                } else {
                    10_000
                },
                1_000,
                1_000_000,
            )? as u32,
            stale_after_s: cx.positive(&rn.stale_after_s, "sensors.stale_after_s", 0.25)?,
        };

        // What exists on this machine: warnings, not errors.
        let mut warnings = Vec::new();
        for (i, s) in raw.sensor.iter().enumerate() {
            let s = s.get_ref();
            if !Path::new(s.port.get_ref()).exists() {
                warnings.push(cx.err_at(
                    s.port.span(),
                    &format!("sensor[{i}].port"),
                    format!(
                        "{} does not exist (sensor unplugged, or no udev rule: docs/install.md §3); the daemon retries until it appears",
                        s.port.get_ref()
                    ),
                ));
            }
        }
        for (i, d) in raw.dongle.iter().enumerate() {
            let d = d.get_ref();
            if !Path::new(d.port.get_ref()).exists() {
                warnings.push(cx.err_at(
                    d.port.span(),
                    &format!("dongle[{i}].port"),
                    format!(
                        "{} does not exist (dongle unplugged, or no udev rule: docs/install.md §3); the daemon retries until it appears",
                        d.port.get_ref()
                    ),
                ));
            }
        }
        if record.enabled {
            let problem = if !record.dir.exists() {
                Some(
                    "does not exist; the daemon will try to create it (under systemd, StateDirectory= does)",
                )
            } else if !record.dir.is_dir() {
                Some("is not a directory; recording will be disabled")
            } else {
                None
            };
            if let Some(p) = problem {
                let msg = format!("recording directory {} {p}", record.dir.display());
                warnings.push(match &rr.dir {
                    Some(d) => cx.err_at(d.span(), "record.dir", msg),
                    None => ConfigError {
                        file: path.to_path_buf(),
                        line_col: None,
                        key: Some("record.dir".into()),
                        message: format!("{msg} (the default: set [record] dir to choose another)"),
                    },
                });
            }
        }

        let rt = raw.realtime.unwrap_or_default();
        let realtime = RealtimeConfig {
            priority: cx.int_range(&rt.priority, "realtime.priority", 10, 0, 99)? as u8,
        };
        Ok(Config {
            warnings,
            path: path.to_path_buf(),
            session,
            calibration,
            tuning,
            serve,
            record,
            sensors,
            realtime,
            source,
        })
    }

    /// One line describing the config, for `imupose check-config`.
    pub fn summary(&self) -> String {
        let src = match &self.source {
            Source::Wired(s) => format!(
                "{} wired sensors ({})",
                s.len(),
                s.iter()
                    .map(|w| format!("{} on {}", w.id, w.port.display()))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
            Source::Dongle(d) => format!(
                "{} dongle(s) ({})",
                d.len(),
                d.iter()
                    .map(|d| {
                        let ids: Vec<String> =
                            d.sensors.iter().map(|(s, l)| format!("{s}={l}")).collect();
                        format!("{}: {}", d.port.display(), ids.join(" "))
                    })
                    .collect::<Vec<_>>()
                    .join("; ")
            ),
            Source::Replay(r) => format!(
                "replay of {} ({}{})",
                r.recording.display(),
                if r.realtime {
                    "realtime"
                } else {
                    "as fast as possible"
                },
                if r.looping { ", looping" } else { "" }
            ),
        };
        let rec = if self.record.enabled {
            format!("recording to {}", self.record.dir.display())
        } else {
            "recording off".to_string()
        };
        format!(
            "{}: ok: {src}; session {}; serving {}{}; {rec}",
            self.path.display(),
            self.session.display(),
            self.serve.tcp,
            if self.serve.tcp.ip().is_loopback() {
                ""
            } else {
                " (NOT loopback: reachable from the network)"
            },
        )
    }
}

/// `$STATE_DIRECTORY` (its first entry) when systemd sets it, else /var/lib/imupose.
pub fn default_record_dir() -> PathBuf {
    match std::env::var_os("STATE_DIRECTORY") {
        Some(v) if !v.is_empty() => {
            let s = v.to_string_lossy().to_string();
            PathBuf::from(s.split(':').next().unwrap_or(&s))
        }
        _ => PathBuf::from(DEFAULT_RECORD_DIR),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn setup() -> (imupose_testkit::TestDir, PathBuf) {
        let dir = imupose_testkit::temp_dir("cfg");
        std::fs::write(dir.join("session.toml"), "[subject]\nheight = 1.7\n").unwrap();
        std::fs::write(
            dir.join("rec.csv"),
            "time_s,sensor,gyro_x,gyro_y,gyro_z,accel_x,accel_y,accel_z\n",
        )
        .unwrap();
        let cfg = dir.join("imupose.toml");
        (dir, cfg)
    }

    fn parse(text: &str) -> Result<Config, ConfigError> {
        let (_dir, cfg) = setup();
        Config::parse(&cfg, text)
    }

    const REPLAY: &str = "session = \"session.toml\"\n[replay]\nrecording = \"rec.csv\"\n";

    #[test]
    fn replay_minimal_defaults() {
        let c = parse(REPLAY).unwrap();
        assert_eq!(c.serve.tcp.to_string(), "127.0.0.1:7600");
        assert!(c.session.is_absolute());
        assert!(!c.record.enabled, "replay records only when asked");
        match &c.source {
            Source::Replay(r) => {
                assert!(r.realtime && r.looping);
                assert!(r.recording.ends_with("rec.csv"));
            }
            s => panic!("{s:?}"),
        }
        assert!(c.summary().contains("ok: replay of"));
    }

    #[test]
    fn unknown_key_names_line_and_key() {
        let e = parse(&format!(
            "{REPLAY}[serve]\ntcp = \"127.0.0.1:7600\"\nport = 7\n"
        ))
        .unwrap_err();
        assert_eq!(e.line_col.map(|l| l.0), Some(6), "{e}");
        assert_eq!(e.key.as_deref(), Some("serve.port"), "{e}");
        assert!(e.message.contains("port"), "{e}");
    }

    #[test]
    fn wrong_type_names_line_and_key() {
        let e = parse(&format!("{REPLAY}realtime = \"yes\"\n")).unwrap_err();
        assert_eq!(e.line_col.map(|l| l.0), Some(4), "{e}");
        assert_eq!(e.key.as_deref(), Some("replay.realtime"), "{e}");
    }

    #[test]
    fn bad_address() {
        let e = parse(&format!("{REPLAY}[serve]\ntcp = \"localhost\"\n")).unwrap_err();
        assert_eq!(e.line_col.map(|l| l.0), Some(5));
        assert_eq!(e.key.as_deref(), Some("serve.tcp"));
    }

    #[test]
    fn duplicate_and_missing_sensors() {
        let base = "session = \"session.toml\"\n";
        let dup = format!(
            "{base}[[sensor]]\nname = \"tibia\"\nport = \"/dev/a\"\n[[sensor]]\nname = \"tibia\"\nport = \"/dev/b\"\n"
        );
        let e = parse(&dup).unwrap_err();
        assert_eq!(e.line_col.map(|l| l.0), Some(6), "{e}");
        assert!(e.message.contains("twice"), "{e}");
        let missing = format!("{base}[[sensor]]\nname = \"tibia\"\nport = \"/dev/a\"\n");
        let e = parse(&missing).unwrap_err();
        assert!(e.message.contains("thigh, back"), "{e}");
        let bad = format!("{base}[[sensor]]\nname = \"shin\"\nport = \"/dev/a\"\n");
        let e = parse(&bad).unwrap_err();
        assert_eq!(e.key.as_deref(), Some("sensor[0].name"));
    }

    #[test]
    fn two_source_kinds_rejected() {
        let t = format!(
            "{REPLAY}[[dongle]]\nport = \"/dev/ttyACM0\"\nsensors = {{ tibia = 0, thigh = 1, back = 2 }}\n"
        );
        let e = parse(&t).unwrap_err();
        assert!(e.message.contains("more than one source"), "{e}");
        let e = parse("session = \"session.toml\"\n").unwrap_err();
        assert!(e.message.contains("no source"), "{e}");
    }

    #[test]
    fn dongle_ids() {
        let base = "session = \"session.toml\"\n[[dongle]]\nport = \"/dev/ttyACM0\"\n";
        let ok = parse(&format!(
            "{base}sensors = {{ tibia = 0, thigh = 1, back = 2 }}\n"
        ))
        .unwrap();
        match ok.source {
            Source::Dongle(d) => assert_eq!(d[0].sensors[2], (SensorId::Back, 2)),
            s => panic!("{s:?}"),
        }
        assert!(ok.record.enabled);
        let e = parse(&format!(
            "{base}sensors = {{ tibia = 0, thigh = 0, back = 2 }}\n"
        ))
        .unwrap_err();
        assert!(e.message.contains("already used"), "{e}");
        assert_eq!(e.line_col.map(|l| l.0), Some(4));
        let e = parse(&format!(
            "{base}sensors = {{ tibia = 0, thigh = 1, back = 15 }}\n"
        ))
        .unwrap_err();
        assert!(e.message.contains("from 0 to 14, found 15"), "{e}");
    }

    #[test]
    fn missing_session_file_names_key_and_line() {
        let e =
            parse("\n\nsession = \"nope.toml\"\n[replay]\nrecording = \"rec.csv\"\n").unwrap_err();
        assert_eq!(e.line_col.map(|l| l.0), Some(3));
        assert_eq!(e.key.as_deref(), Some("session"));
        assert!(e.message.contains("not found"));
    }

    #[test]
    fn relative_paths_resolve_against_config_dir() {
        let (dir, cfg) = setup();
        std::fs::create_dir_all(dir.join("sub")).unwrap();
        std::fs::write(dir.join("sub/s.toml"), "").unwrap();
        let c = Config::parse(&cfg, "session = \"sub/s.toml\"\n[record]\ndir = \"recs\"\n[replay]\nrecording = \"rec.csv\"\n").unwrap();
        assert_eq!(c.session, dir.join("sub/s.toml"));
        assert_eq!(c.record.dir, dir.join("recs"));
    }

    #[test]
    fn line_col_math() {
        assert_eq!(line_col("ab\ncd", 0), (1, 1));
        assert_eq!(line_col("ab\ncd", 4), (2, 2));
    }
}
