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
//! # token_file = "token"          # one access token; required when `http` is not loopback
//! # tokens_file = "tokens"        # named tokens, one `NAME TOKEN` a line (reloaded on SIGHUP)
//! # tls_cert = "cert.pem"         # TLS for HTTP, and for `tcp` off loopback (`init --tls`)
//! # tls_key = "key.pem"
//! # plaintext_lan = false         # true: a non-loopback `http` without TLS (warned at start)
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
//! # [estimator]
//! # compass = false               # true: the sensors' compass holds their own headings
//!                                 # (off by default; docs/estimator.md, "The compass")
//!
//! # [archive]                     # default: SQLite beside the recordings (docs/archive.md)
//! # url = "postgres://imupose@db.clinic/imupose"   # a clinic's server (TLS off loopback)
//! # station = "room-2"            # this station's name (default: the host name)
//! # password_file = "pg-password" # else the URL's password, or $PGPASSFILE / ~/.pgpass
//! # ca_file = "clinic-ca.pem"     # the server certificate's authorities (else web roots)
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
use std::net::{Ipv4Addr, SocketAddr};
use std::ops::Range;
use std::path::{Path, PathBuf};

use imupose_formats::toml_table;
use imupose_formats::tomlfile::{
    self, Absent, Doc, Key, KeySpec, Spanned, TomlTable, address, custom, device, file, flag, int,
    missing, optional_table, parsed, path, real, table, tables, with,
};
use imupose_pipeline::types::SensorId;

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

toml_table! {
    /// The daemon config file as declared: each key once, with its type, check, default
    /// and what it expects. A new key of a table is one line in its table's block below
    /// (`[serve] tls_cert`: one line in `ServeConfig`). A new top-level key or table is
    /// one line here (a table: plus its block), plus its field in [`Config`] and the
    /// line that moves it there at the end of [`Config::parse`].
    struct ConfigFile / RawConfig () {
        session: PathBuf = file().required(), "the session file's path in double quotes (e.g. session = \"session.toml\")";
        calibration: Option<PathBuf> = file().optional(), "the calibration recording's path (CSV) in double quotes";
        tuning: Option<PathBuf> = file().optional(), "the tuning file's path in double quotes (as written by imupose tune)";
        serve: ServeConfig = table(()), "a [serve] table";
        sensor: Vec<WiredSensor> = tables(()), "[[sensor]] tables, one per wired sensor";
        dongle: Vec<Dongle> = tables(()), "[[dongle]] tables, one per wireless dongle";
        replay: Option<ReplaySource> = optional_table(()), "a [replay] table";
        // Defaults that depend on the source kind (checked to be one kind afterwards).
        record: RecordConfig = table((replay.is_none(),)), "a [record] table";
        sensors: SensorsConfig = table((!sensor.is_empty(),)), "a [sensors] table";
        realtime: RealtimeConfig = table(()), "a [realtime] table";
        archive: ArchiveConfig = table(()), "an [archive] table";
        estimator: EstimatorConfig = table(()), "an [estimator] table";
    }
}

/// Every key of the daemon config and what it expects, in plain words (error messages
/// quote it): the table [`toml_table!`] writes from the declarations in this module.
pub const CONFIG_KEYS: &[KeySpec] = <ConfigFile as TomlTable>::KEYS;

toml_table! {
    /// `[serve]`: the live TCP stream.
    #[derive(Debug, Clone, PartialEq)]
    pub struct ServeConfig / RawServe () {
        /// Listening address; loopback 127.0.0.1:7600 by default.
        pub tcp: SocketAddr = address().or(default_tcp()), "an address IP:PORT in double quotes (e.g. \"127.0.0.1:7600\")";
        /// Most clients served at once; further ones get an `error` line and are closed.
        pub max_clients: usize = int(1, 10_000).or(32), "a whole number of clients, 1 to 10000";
        /// Per-client backlog, seconds of frames, before a client is counted as lagging.
        pub buffer_s: f64 = real().above(0.0).at_most(60.0).or(2.0), "a number of seconds, above 0 and at most 60 (e.g. 2.0)";
        /// A client whose socket accepts no bytes for this long is disconnected, seconds.
        pub client_timeout_s: f64 = real().above(0.0).or(10.0), "a number of seconds above 0 (e.g. 10.0)";
        /// Period of `status` messages, seconds.
        pub status_interval_s: f64 = real().above(0.0).or(1.0), "a number of seconds above 0 (e.g. 1.0)";
        /// Kernel send buffer (SO_SNDBUF) per client socket, bytes; `None` = kernel default.
        pub send_buffer_bytes: Option<usize> = int(1024, 1 << 30).optional(), "a whole number of bytes, 1024 to 1073741824";
        /// HTTP server address (dashboard, SSE, WebSocket, API); `None` = off.
        pub http: Option<SocketAddr> = address().optional(), "an address IP:PORT in double quotes for the dashboard and HTTP API (e.g. \"127.0.0.1:7601\"); a non-loopback address needs serve.token_file";
        /// File holding one access token, unnamed (logged as `token_file`); a token is
        /// required when `http` or `tcp` is not loopback.
        pub token_file: Option<PathBuf> = file().optional(), "the path, in double quotes, of a file holding the access token (at least 16 characters)";
        /// File of named access tokens, one `NAME TOKEN` a line (docs/dashboard.md,
        /// "Tokens"); reloaded on SIGHUP; logs name who connected, never the token.
        pub tokens_file: Option<PathBuf> = file().optional(), "the path, in double quotes, of a file of named tokens, one `NAME TOKEN` a line (e.g. \"tokens\")";
        /// TLS certificate chain (PEM) for HTTP, and for `tcp` when it is not loopback;
        /// reloaded on SIGHUP and when the file changes.
        pub tls_cert: Option<PathBuf> = file().optional(), "the path, in double quotes, of the PEM certificate (e.g. \"cert.pem\", written by imupose init --tls)";
        /// TLS private key (PEM, PKCS#8, PKCS#1 or SEC1) of `tls_cert`.
        pub tls_key: Option<PathBuf> = file().optional(), "the path, in double quotes, of the certificate's PEM private key (e.g. \"key.pem\")";
        /// Serve a non-loopback `http` without TLS (tokens and patient data in clear text
        /// on the network); warned about at every start.
        pub plaintext_lan: bool = flag().or(false), "true or false: allow a non-loopback http address without TLS (not recommended)";
    }
}

toml_table! {
    /// `[record]`: one CSV file per session of every raw sample.
    #[derive(Debug, Clone, PartialEq)]
    pub struct RecordConfig / RawRecord (hardware: bool) {
        /// Whether samples are recorded (default: for sensors, not for a replay).
        pub enabled: bool = flag().or(hardware), "true or false";
        /// Directory of the recordings.
        pub dir: PathBuf = path().or(default_record_dir()), "a directory path in double quotes (e.g. \"/var/lib/imupose\")";
        /// Buffered lines reach the file at least this often, seconds.
        pub flush_interval_s: f64 = real().above(0.0).use_at_most(0.5).or(0.25), "a number of seconds above 0 (at most 0.5 is used)";
        /// fdatasync period, seconds.
        pub sync_interval_s: f64 = real().above(0.0).or(5.0), "a number of seconds above 0 (e.g. 5.0)";
        /// Capacity of the estimator → writer queue, samples.
        pub queue_samples: usize = int(64, 1 << 24).or(8192), "a whole number of samples, 64 to 16777216";
    }
}

/// `[archive] url`: a `postgres://` URL, shown without its password (`Debug` too).
#[derive(Clone, PartialEq, Eq)]
pub struct ArchiveUrl(pub String);

impl std::fmt::Debug for ArchiveUrl {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", imupose_archive::redacted(&self.0))
    }
}

toml_table! {
    /// `[archive]`: where the session archive is (docs/archive.md): SQLite beside the
    /// recordings by default, or a clinic's PostgreSQL server shared by its stations.
    #[derive(Debug, Clone, PartialEq)]
    pub struct ArchiveConfig / RawArchive () {
        /// The server, `postgres://user@host[:port]/database`; `None`: SQLite beside the recordings.
        pub url: Option<ArchiveUrl> as String = custom(|u: &String| imupose_archive::check_url(u).map(|_| ArchiveUrl(u.clone()))).optional(), "a postgres://user@host[:port]/database URL in double quotes (TLS is used off loopback)";
        /// This station's name, stored with its sessions (default: the host name).
        pub station: String = custom(|s: &String| imupose_archive::check_station(s).map(|_| s.clone())).or(default_station()), "a station name in double quotes, 1 to 32 of A-Z a-z 0-9 . _ - (default: the host name)";
        /// File whose first line is the server's password (else the URL's, or the PostgreSQL password file).
        pub password_file: Option<PathBuf> = file().optional(), "the path, in double quotes, of a file holding the archive server's password";
        /// PEM file of the authorities that sign the server's certificate (else the public web roots).
        pub ca_file: Option<PathBuf> = file().optional(), "the path, in double quotes, of a PEM file of the certificate authorities of the archive server";
    }
}

/// This machine's host name as a station name (`/proc/sys/kernel/hostname`).
fn default_station() -> String {
    imupose_archive::station_from_hostname(
        &std::fs::read_to_string("/proc/sys/kernel/hostname").unwrap_or_default(),
    )
}

impl ArchiveConfig {
    /// Where the archive is: the server of `url`, else SQLite beside the recordings.
    pub fn store(&self) -> imupose_archive::Store {
        match &self.url {
            None => imupose_archive::Store::Sqlite,
            Some(u) => imupose_archive::Store::Postgres(imupose_archive::PgSettings {
                url: u.0.clone(),
                station: self.station.clone(),
                password_file: self.password_file.clone(),
                ca_file: self.ca_file.clone(),
            }),
        }
    }
}

toml_table! {
    /// `[sensors]`: settings common to all sensors.
    #[derive(Debug, Clone, PartialEq)]
    pub struct SensorsConfig / RawSensors (wired: bool) {
        /// Streaming period asked of each sensor, microseconds (default 5000 = 200 Hz for
        /// wired sensors, 10000 = 100 Hz behind a dongle).
        pub stream_interval_us: u32 = int(1_000, 1_000_000).or(if wired { 5_000 } else { 10_000 }), "a whole number of microseconds, 1000 to 1000000 (5000 = 200 Hz)";
        /// A sensor with no sample for this long is reported stale, seconds.
        pub stale_after_s: f64 = real().above(0.0).or(0.25), "a number of seconds above 0 (e.g. 0.25)";
    }
}

toml_table! {
    /// `[estimator]`: options of the live estimator.
    #[derive(Debug, Clone, PartialEq)]
    pub struct EstimatorConfig / RawEstimator () {
        /// Hold each sensor's own orientation (the turn keeping's, the free angles', the
        /// hip's rotation at a re-acquisition) at the heading its compass gives, where the
        /// field agrees with the session's first standing (`PipelineConfig::compass`;
        /// docs/estimator.md, "The compass"). Off by default: on the simulated sessions
        /// held out it was worse than none. Needs sensors that stream the compass (the
        /// 3-Space driver does; a `[replay]` recording needs the mag columns).
        pub compass: bool = flag().or(false), "true or false: use the sensors' compass for their own headings (off by default)";
    }
}

toml_table! {
    /// `[realtime]`: scheduling of the driver's reader threads and the estimator thread.
    #[derive(Debug, Clone, PartialEq)]
    pub struct RealtimeConfig / RawRealtime () {
        /// `SCHED_FIFO` priority, 1..=99; 0 = normal scheduling (default 10). When the
        /// policy is refused the threads fall back to nice −10, logged.
        pub priority: u8 = int(0, 99).or(10), "a whole number 0 to 99: the SCHED_FIFO priority of the reader, estimator and network threads (0 = normal scheduling)";
    }
}

toml_table! {
    /// One wired sensor: `[[sensor]]`.
    #[derive(Debug, Clone, PartialEq)]
    pub struct WiredSensor / RawWiredSensor () {
        /// Which body segment it sits on (key `name`).
        pub id = "name": SensorId as String = parsed(SensorId::from_name).required(), "\"tibia\", \"thigh\" or \"back\"";
        /// Serial port path.
        pub port: PathBuf = device().required(), "the serial port's path in double quotes (e.g. \"/dev/imu/tibia\")";
        /// Expected serial number, when given.
        pub serial: Option<u32> as String = custom(|s: &String| {
            u32::from_str_radix(s.trim().trim_start_matches("0x"), 16)
                .map_err(|_| format!("`{s}` is not a hex serial number (up to 8 digits)"))
        }).optional(), "the sensor's serial number in hex, in double quotes (e.g. \"0001A2B3\")";
    }
}

toml_table! {
    /// One wireless dongle: `[[dongle]]`.
    #[derive(Debug, Clone, PartialEq)]
    pub struct Dongle / RawDongle () {
        /// Serial port path of the dongle.
        pub port: PathBuf = device().required(), "the dongle's serial port path in double quotes (e.g. \"/dev/imu/dongle\")";
        /// The sensors paired with it, by logical id (0..=14), in sensor order.
        pub sensors: Vec<(SensorId, u8)> as BTreeMap<String, Spanned<i64>> = with(paired), "the logical ids of the paired sensors, e.g. { tibia = 0, thigh = 1, back = 2 }",
            "*" => "a logical id, a whole number 0 to 14";
    }
}

toml_table! {
    /// `[replay]`: a recording stands in for the sensors.
    #[derive(Debug, Clone, PartialEq)]
    pub struct ReplaySource / RawReplay () {
        /// The recording (interfaces.md §2 CSV).
        pub recording: PathBuf = file().required(), "the recording's path (CSV) in double quotes";
        /// Paced at recording speed when true, else as fast as possible.
        pub realtime: bool = flag().or(true), "true or false";
        /// Start over at the end, time shifted so that `time_s` keeps increasing (key
        /// `loop`).
        pub looping = "loop": bool = flag().or(true), "true or false";
    }
}

/// The live stream's default address, [`DEFAULT_TCP`].
fn default_tcp() -> SocketAddr {
    SocketAddr::from((Ipv4Addr::LOCALHOST, 7600))
}

/// `[[dongle]] sensors`: each name a sensor, each logical id 0..=14 and used once.
fn paired(
    doc: &Doc<'_>,
    key: &Key,
    v: Option<&Spanned<BTreeMap<String, Spanned<i64>>>>,
) -> Result<Vec<(SensorId, u8)>, ConfigError> {
    let Some(map) = v else {
        return Err(missing(doc, key));
    };
    if map.get_ref().is_empty() {
        return Err(doc.error(Some(map.span()), &key.path, "no sensors paired"));
    }
    let mut ids: Vec<(SensorId, u8)> = Vec::new();
    for (name, lid) in map.get_ref() {
        let at = |msg: String| doc.error(Some(lid.span()), &format!("{}.{name}", key.path), msg);
        let id = SensorId::from_name(name).ok_or_else(|| {
            at(format!(
                "unknown sensor `{name}`; expected tibia, thigh or back"
            ))
        })?;
        let v = *lid.get_ref();
        let l = u8::try_from(v)
            .ok()
            .filter(|l| i64::from(*l) <= MAX_LOGICAL_ID)
            .ok_or_else(|| {
                at(format!(
                    "expected a logical id from 0 to {MAX_LOGICAL_ID}, found {v}"
                ))
            })?;
        if let Some((other, _)) = ids.iter().find(|(_, o)| *o == l) {
            return Err(at(format!("logical id {v} already used by `{other}`")));
        }
        ids.push((id, l));
    }
    ids.sort();
    Ok(ids)
}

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
    /// Where the session archive is.
    pub archive: ArchiveConfig,
    /// Options of the live estimator.
    pub estimator: EstimatorConfig,
    /// Where samples come from.
    pub source: Source,
    /// What is not wrong but will not work yet: serial ports that do not exist (a sensor
    /// may be plugged in later), a recording directory that does not exist or is not a
    /// directory. `check-config` prints them; `run` logs them.
    pub warnings: Vec<ConfigError>,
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
    /// `path`'s directory). Each key is checked as declared above; what follows here are
    /// the rules across keys.
    pub fn parse(path: &Path, text: &str) -> Result<Config, ConfigError> {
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
        let (file, raw) = tomlfile::read::<ConfigFile>(path, text, ())?;
        let doc = Doc::new(path, text);
        let raw_sensor = |i: usize| {
            raw.sensor
                .as_ref()
                .and_then(|v| v.get_ref().get(i))
                .map(Spanned::get_ref)
        };
        let raw_dongle = |i: usize| {
            raw.dongle
                .as_ref()
                .and_then(|v| v.get_ref().get(i))
                .map(Spanned::get_ref)
        };
        let span = |s: Option<&Spanned<String>>| s.map(Spanned::span);

        // Off loopback: tokens, and TLS (the TCP stream always; HTTP unless
        // plaintext_lan), both files of a certificate or neither.
        let serve = &file.serve;
        let serve_span = |k: fn(&RawServe) -> Option<&Spanned<String>>| {
            raw.serve.as_ref().and_then(|s| span(k(s.get_ref())))
        };
        let has_token = serve.token_file.is_some() || serve.tokens_file.is_some();
        let has_tls = serve.tls_cert.is_some() && serve.tls_key.is_some();
        if serve.tls_cert.is_some() != serve.tls_key.is_some() {
            let (key, at) = if serve.tls_cert.is_some() {
                ("serve.tls_key", serve_span(|s| s.tls_cert.as_ref()))
            } else {
                ("serve.tls_cert", serve_span(|s| s.tls_key.as_ref()))
            };
            return Err(doc.error(
                at,
                key,
                "set both [serve] tls_cert and tls_key (`imupose init --tls --out DIR` writes a pair)",
            ));
        }
        if let Some(h) = &serve.http
            && !h.ip().is_loopback()
            && (!has_token || !(has_tls || serve.plaintext_lan))
        {
            let need = match (has_token, has_tls || serve.plaintext_lan) {
                (false, false) => {
                    "set [serve] token_file or tokens_file (the access tokens) and tls_cert and tls_key (`imupose init --tls`)"
                }
                (false, true) => "set [serve] token_file or tokens_file (the access tokens)",
                _ => {
                    "set [serve] tls_cert and tls_key (`imupose init --tls`), or plaintext_lan = true to send tokens and patient data in clear text"
                }
            };
            return Err(doc.error(
                serve_span(|s| s.http.as_ref()),
                "serve.http",
                format!("{h} is not loopback: {need}"),
            ));
        }
        if !(serve.tcp.ip().is_loopback() || has_token && has_tls) {
            return Err(doc.error(
                serve_span(|s| s.tcp.as_ref()),
                "serve.tcp",
                format!(
                    "{} is not loopback: the stream off loopback needs TLS and a token: set [serve] tls_cert, tls_key and token_file or tokens_file (docs/stream.md, \"Off loopback\")",
                    serve.tcp
                ),
            ));
        }

        // Exactly one source kind.
        let kinds = [
            !file.sensor.is_empty(),
            !file.dongle.is_empty(),
            file.replay.is_some(),
        ];
        let n_kinds = kinds.iter().filter(|k| **k).count();
        if n_kinds != 1 {
            let (msg, at) = if n_kinds == 0 {
                (
                    "no source: give [[sensor]] entries, [[dongle]] entries or a [replay] table",
                    None,
                )
            } else {
                let at = raw.replay.as_ref().map(Spanned::span).or_else(|| {
                    raw.dongle
                        .as_ref()
                        .and_then(|d| d.get_ref().first())
                        .map(Spanned::span)
                });
                (
                    "more than one source kind: give only one of [[sensor]], [[dongle]] or [replay]",
                    at,
                )
            };
            return Err(doc.error(at, "sensor/dongle/replay", msg));
        }

        // Each sensor once, across the [[sensor]] or [[dongle]] entries.
        let mut seen: [Option<usize>; 3] = [None; 3];
        let mut note = |id: SensorId, at: Option<Range<usize>>, key: &str| {
            let at = at.unwrap_or(0..0);
            if let Some(prev) = seen[id.index()] {
                let (pl, _) = line_col(text, prev);
                return Err(doc.error(
                    Some(at),
                    key,
                    format!("sensor `{id}` given twice (also on line {pl})"),
                ));
            }
            seen[id.index()] = Some(at.start);
            Ok(())
        };
        for (i, s) in file.sensor.iter().enumerate() {
            let at = raw_sensor(i).and_then(|r| span(r.id.as_ref()));
            note(s.id, at, &format!("sensor[{i}].name"))?;
        }
        for (i, d) in file.dongle.iter().enumerate() {
            for (id, _) in &d.sensors {
                let at = raw_dongle(i)
                    .and_then(|r| r.sensors.as_ref())
                    .and_then(|m| m.get_ref().get(id.name()))
                    .map(Spanned::span);
                note(*id, at, &format!("dongle[{i}].sensors.{id}"))?;
            }
        }
        if file.replay.is_none() {
            let missing: Vec<&str> = SensorId::ALL
                .iter()
                .filter(|id| seen[id.index()].is_none())
                .map(|id| id.name())
                .collect();
            if !missing.is_empty() {
                let (key, at) = if file.sensor.is_empty() {
                    let first = raw.dongle.as_ref().and_then(|d| d.get_ref().first());
                    ("dongle", first.map(Spanned::span))
                } else {
                    let first = raw.sensor.as_ref().and_then(|s| s.get_ref().first());
                    ("sensor", first.map(Spanned::span))
                };
                return Err(doc.error(
                    at,
                    key,
                    format!(
                        "all three sensors are needed; missing: {}",
                        missing.join(", ")
                    ),
                ));
            }
        }

        // What exists on this machine: warnings, not errors.
        let mut warnings = Vec::new();
        let ports = file
            .sensor
            .iter()
            .enumerate()
            .map(|(i, s)| {
                let at = raw_sensor(i).and_then(|r| span(r.port.as_ref()));
                (format!("sensor[{i}].port"), &s.port, at, "sensor")
            })
            .chain(file.dongle.iter().enumerate().map(|(i, d)| {
                let at = raw_dongle(i).and_then(|r| span(r.port.as_ref()));
                (format!("dongle[{i}].port"), &d.port, at, "dongle")
            }));
        for (key, port, at, what) in ports {
            if !port.exists() {
                warnings.push(doc.error(
                    at,
                    &key,
                    format!(
                        "{} does not exist ({what} unplugged, or no udev rule: docs/install.md §3); the daemon retries until it appears",
                        port.display()
                    ),
                ));
            }
        }
        let record = file.record;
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
                let at = raw
                    .record
                    .as_ref()
                    .and_then(|r| span(r.get_ref().dir.as_ref()));
                warnings.push(match at {
                    Some(at) => doc.error(Some(at), "record.dir", msg),
                    None => doc.error(
                        None,
                        "record.dir",
                        format!("{msg} (the default: set [record] dir to choose another)"),
                    ),
                });
            }
        }

        let source = match file.replay {
            Some(r) => Source::Replay(r),
            None if !file.sensor.is_empty() => Source::Wired(file.sensor),
            None => Source::Dongle(file.dongle),
        };
        Ok(Config {
            warnings,
            path: path.to_path_buf(),
            session: file.session,
            calibration: file.calibration,
            tuning: file.tuning,
            serve: file.serve,
            record,
            sensors: file.sensors,
            realtime: file.realtime,
            archive: file.archive,
            estimator: file.estimator,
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
    fn the_archive_table() {
        let c = parse(REPLAY).unwrap();
        assert_eq!(c.archive.store(), imupose_archive::Store::Sqlite);
        assert!(imupose_archive::check_station(&c.archive.station).is_ok());
        let c = parse(&format!(
            "{REPLAY}[archive]\nurl = \"postgres://imu:s3cret@db.clinic/imupose\"\nstation = \"room-2\"\n"
        ))
        .unwrap();
        match c.archive.store() {
            imupose_archive::Store::Postgres(s) => {
                assert_eq!(s.station, "room-2");
                assert_eq!(s.url, "postgres://imu:s3cret@db.clinic/imupose");
            }
            s => panic!("{s:?}"),
        }
        assert!(!format!("{c:?}").contains("s3cret"), "never printed");
        for (bad, key, want) in [
            ("url = \"mysql://x/y\"", "archive.url", "postgres://"),
            (
                "url = \"postgres://u:s3cret@10.1.1.1/db?sslmode=disable\"",
                "archive.url",
                "TLS is required",
            ),
            ("station = \"a b\"", "archive.station", "station name"),
            ("user = \"x\"", "archive.user", "user"),
        ] {
            let e = parse(&format!("{REPLAY}[archive]\n{bad}\n")).unwrap_err();
            assert_eq!(e.key.as_deref(), Some(key), "{e}");
            assert_eq!(e.line_col.map(|l| l.0), Some(5), "{e}");
            assert!(e.message.contains(want), "{e}");
            assert!(!e.to_string().contains("s3cret"), "{e}");
        }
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

    /// Every dotted key of `keys` (tables and their keys; `*` as written).
    fn declared(keys: &[KeySpec], prefix: &str, out: &mut Vec<String>) {
        for k in keys {
            let p = if prefix.is_empty() {
                k.key.to_string()
            } else {
                format!("{prefix}.{}", k.key)
            };
            declared(k.sub, &p, out);
            out.push(p);
        }
    }

    /// Every dotted key a TOML text sets (array indices left out).
    fn set_keys(v: &toml::Value, prefix: &str, out: &mut Vec<String>) {
        let mut walk_table = |t: &toml::Table| {
            for (k, v) in t {
                let p = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                set_keys(v, &p, out);
                out.push(p);
            }
        };
        match v {
            toml::Value::Table(t) => walk_table(t),
            toml::Value::Array(a) => {
                for v in a {
                    if let toml::Value::Table(t) = v {
                        walk_table(t);
                    }
                }
            }
            _ => {}
        }
    }

    #[test]
    fn the_key_table_and_the_shape_cannot_disagree() {
        // The serde shape refuses an unknown key in each table naming exactly the
        // declared keys, and every key says what it expects.
        tomlfile::keys_agree::<ConfigFile>().unwrap();
        assert_eq!(default_tcp().to_string(), DEFAULT_TCP);
        // Every declared key is accepted by a file that sets it.
        let (dir, cfg) = setup();
        std::fs::write(dir.join("token"), "0123456789abcdef0123").unwrap();
        let common = "session = \"session.toml\"\ncalibration = \"rec.csv\"\ntuning = \"session.toml\"\n\
            [serve]\ntcp = \"127.0.0.1:7600\"\nmax_clients = 4\nbuffer_s = 1.5\nclient_timeout_s = 3.0\n\
            status_interval_s = 0.5\nsend_buffer_bytes = 65536\nhttp = \"0.0.0.0:7601\"\ntoken_file = \"token\"\n\
            tokens_file = \"token\"\ntls_cert = \"token\"\ntls_key = \"token\"\nplaintext_lan = true\n\
            [record]\nenabled = false\ndir = \"recs\"\nflush_interval_s = 2.0\nsync_interval_s = 4.0\nqueue_samples = 128\n\
            [sensors]\nstream_interval_us = 2500\nstale_after_s = 0.5\n[realtime]\npriority = 0\n\
            [estimator]\ncompass = true\n\
            [archive]\nurl = \"postgres://imu@db.clinic/imupose\"\nstation = \"room-2\"\npassword_file = \"token\"\nca_file = \"token\"\n";
        let files = [
            format!("{common}[replay]\nrecording = \"rec.csv\"\nrealtime = false\nloop = false\n"),
            format!(
                "{common}[[sensor]]\nname = \"tibia\"\nport = \"/dev/a\"\nserial = \"0001A2B3\"\n\
                 [[sensor]]\nname = \"thigh\"\nport = \"/dev/b\"\n[[sensor]]\nname = \"back\"\nport = \"/dev/c\"\n"
            ),
            format!(
                "{common}[[dongle]]\nport = \"/dev/d\"\nsensors = {{ tibia = 0, thigh = 1, back = 14 }}\n"
            ),
        ];
        let mut set = Vec::new();
        for f in &files {
            let c = Config::parse(&cfg, f).unwrap_or_else(|e| panic!("{e}\n{f}"));
            assert_eq!(c.serve.max_clients, 4);
            assert_eq!(c.record.flush_interval_s, 0.5, "at most 0.5 is used");
            assert_eq!(c.record.queue_samples, 128);
            assert_eq!(c.sensors.stream_interval_us, 2500);
            assert_eq!(c.realtime.priority, 0);
            assert_eq!(c.serve.send_buffer_bytes, Some(65536));
            assert!(!c.record.enabled);
            assert!(c.estimator.compass);
            set_keys(&toml::Value::Table(f.parse().unwrap()), "", &mut set);
        }
        let mut keys = Vec::new();
        declared(CONFIG_KEYS, "", &mut keys);
        for k in &keys {
            let pat: Vec<&str> = k.split('.').collect();
            let hit = set.iter().any(|s| {
                let seg: Vec<&str> = s.split('.').collect();
                seg.len() == pat.len() && pat.iter().zip(&seg).all(|(p, s)| *p == "*" || p == s)
            });
            assert!(hit, "declared key `{k}` is not set by any test file");
        }
        assert!(keys.len() >= 35, "{keys:?}");
    }

    #[test]
    fn ranges_and_defaults_come_from_the_declarations() {
        let cases = [
            (
                "[serve]\nbuffer_s = 75\n",
                "key `serve.buffer_s`: expected a number of seconds, above 0 and at most 60 (e.g. 2.0), found 75.0 (out of range)",
            ),
            (
                "[realtime]\npriority = 100\n",
                "key `realtime.priority`: expected a whole number 0 to 99",
            ),
            (
                "[serve]\nmax_clients = 0\n",
                "key `serve.max_clients`: expected a whole number of clients, 1 to 10000, found 0 (out of range)",
            ),
            (
                "[sensors]\nstale_after_s = nan\n",
                "key `sensors.stale_after_s`: expected a number of seconds above 0 (e.g. 0.25), found NaN",
            ),
            (
                "[serve]\ntcp = \"localhost\"\n",
                "key `serve.tcp`: expected an address IP:PORT in double quotes (e.g. \"127.0.0.1:7600\"), found the text \"localhost\"",
            ),
            (
                "[estimator]\ncompass = 1\n",
                "key `estimator.compass`: expected true or false: use the sensors' compass for their own headings (off by default), found",
            ),
            (
                "[record]\ndir = \"\"\n",
                "key `record.dir`: expected a directory path in double quotes (e.g. \"/var/lib/imupose\"), found an empty text",
            ),
        ];
        for (body, words) in cases {
            let e = parse(&format!("{REPLAY}{body}")).unwrap_err().to_string();
            assert!(e.contains(words), "{body:?} -> {e}");
            assert!(e.contains("imupose.toml:5:"), "{body:?} -> {e}");
        }
        // (the compass is off unless asked for)
        assert!(!parse(REPLAY).unwrap().estimator.compass);
        let e = parse("[replay]\nrecording = \"rec.csv\"\n").unwrap_err();
        assert_eq!(e.key.as_deref(), Some("session"));
        assert!(
            e.message.contains(
                "the required key `session` is missing: expected the session file's path"
            ),
            "{e}"
        );
        let c = parse(REPLAY).unwrap();
        assert_eq!(
            (
                c.serve.max_clients,
                c.serve.buffer_s,
                c.record.queue_samples
            ),
            (32, 2.0, 8192)
        );
        assert_eq!(c.sensors.stream_interval_us, 10_000, "not wired: 100 Hz");
        assert_eq!(c.realtime.priority, 10);
        assert_eq!(c.serve.send_buffer_bytes, None);
    }

    #[test]
    fn non_loopback_http_needs_a_token_file() {
        let e = parse(&format!("{REPLAY}[serve]\nhttp = \"0.0.0.0:7601\"\n")).unwrap_err();
        assert_eq!(e.key.as_deref(), Some("serve.http"), "{e}");
        assert_eq!(e.line_col.map(|l| l.0), Some(5), "{e}");
        assert!(e.message.contains("token_file"), "{e}");
    }

    #[test]
    fn off_loopback_needs_tls_and_a_token() {
        let (dir, cfg) = setup();
        for f in ["token", "cert.pem", "key.pem"] {
            std::fs::write(dir.join(f), "x").unwrap();
        }
        let tok = "token_file = \"token\"\n";
        let tls = "tls_cert = \"cert.pem\"\ntls_key = \"key.pem\"\n";
        let cases = [
            // (serve keys, Err(key, words) or Ok)
            (
                format!("http = \"0.0.0.0:7601\"\n{tok}"),
                Err(("serve.http", "tls_cert")),
            ),
            (
                format!("http = \"0.0.0.0:7601\"\n{tls}"),
                Err(("serve.http", "tokens_file")),
            ),
            (format!("http = \"0.0.0.0:7601\"\n{tok}{tls}"), Ok(())),
            (
                format!("http = \"0.0.0.0:7601\"\n{tok}plaintext_lan = true\n"),
                Ok(()),
            ),
            (
                format!("tcp = \"0.0.0.0:7600\"\n{tok}"),
                Err(("serve.tcp", "TLS and a token")),
            ),
            (
                format!("tcp = \"0.0.0.0:7600\"\n{tls}"),
                Err(("serve.tcp", "TLS and a token")),
            ),
            // plaintext_lan is for HTTP only: the stream off loopback is TLS or nothing.
            (
                format!("tcp = \"0.0.0.0:7600\"\n{tok}plaintext_lan = true\n"),
                Err(("serve.tcp", "tls_cert")),
            ),
            (format!("tcp = \"10.0.0.1:7600\"\n{tok}{tls}"), Ok(())),
            (
                "tls_cert = \"cert.pem\"\n".to_string(),
                Err(("serve.tls_key", "both")),
            ),
            (
                "tls_key = \"key.pem\"\n".to_string(),
                Err(("serve.tls_cert", "both")),
            ),
            // Loopback as before: nothing needed.
            (
                "tcp = \"127.0.0.1:7600\"\nhttp = \"127.0.0.1:7601\"\n".to_string(),
                Ok(()),
            ),
        ];
        for (serve, want) in cases {
            let r = Config::parse(&cfg, &format!("{REPLAY}[serve]\n{serve}"));
            match (r, want) {
                (Ok(_), Ok(())) => {}
                (Err(e), Err((key, words))) => {
                    assert_eq!(e.key.as_deref(), Some(key), "{serve:?}: {e}");
                    assert!(e.message.contains(words), "{serve:?}: {e}");
                    assert!(!e.to_string().contains('\n'), "one line: {e}");
                }
                (r, w) => panic!("{serve:?}: {r:?}, expected {w:?}"),
            }
        }
    }

    #[test]
    fn line_col_math() {
        assert_eq!(line_col("ab\ncd", 0), (1, 1));
        assert_eq!(line_col("ab\ncd", 4), (2, 2));
    }
}
