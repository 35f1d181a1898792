//! The stream's wire format (interfaces.md §6, docs/stream.md): one JSON object per line.
//!
//! The daemon writes `sample` lines with a hand-rolled, allocation-free serialiser
//! ([`write_sample`]); every message also has a typed shape ([`Message`]) that clients
//! (`imupose watch`, tests) parse with serde. Fields a client does not know are ignored,
//! missing optional ones take their defaults, so older clients read newer daemons.

use std::collections::BTreeMap;
use std::io::Write as _;

use imupose_pipeline::types::{
    ANGLE_NAMES, FrameMode, JOINT_NAMES, JointFrame, NullReason, SensorId,
};
use serde::{Deserialize, Serialize};

/// The estimator's output rate, Hz; `seq` advances by one per step.
pub const BASE_RATE_HZ: u32 = 200;
/// Stream schema version (the `schema` field of `hello`).
pub const SCHEMA: u32 = 1;

/// Any message of the stream, tagged by its `type` field.
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq)]
#[serde(tag = "type", rename_all = "lowercase")]
pub enum Message {
    /// First message of a connection, and again when a new patient session starts.
    Hello(Hello),
    /// One estimator step.
    Sample(Sample),
    /// Daemon health, every `status_interval_s`.
    Status(Status),
    /// A slow client missed samples.
    Gap(Gap),
    /// Something degraded; the stream goes on.
    Warning(Text),
    /// Answer to a later `rate_hz` request.
    Rate(Rate),
    /// A bad request, or too many clients.
    Error(Text),
    /// A non-looping replay ended.
    End,
    /// The daemon closes the connection.
    Bye(Bye),
    /// A type this client does not know (ignored).
    #[serde(other)]
    Unknown,
}

/// `hello`: what the `sample` arrays hold.
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq, Default)]
#[serde(default)]
pub struct Hello {
    /// Stream schema version ([`SCHEMA`]).
    pub schema: u32,
    /// Rate this client receives, Hz.
    pub rate_hz: f64,
    /// The estimator's rate, Hz.
    pub base_rate_hz: u32,
    /// `base_rate_hz / rate_hz`.
    pub decimation: u32,
    /// The squatting leg, `right` or `left`.
    pub leg: String,
    /// Angle names, in the order of `sample.angles` (degrees).
    pub angles: Vec<String>,
    /// Velocity names, in the order of `sample.velocities` (deg/s).
    pub velocities: Vec<String>,
    /// Sensor names, in the order of `sample.sensor_fresh`.
    pub sensors: Vec<String>,
    /// Joint names, in the order of `sample.joint_fresh`.
    pub joints: Vec<String>,
    /// Units of angles, velocities and time (sent in that order, as docs/stream.md shows).
    pub units: Units,
    /// `imupose VERSION`.
    pub server: String,
    /// Patient session id (absent before the first `POST /api/session` and from
    /// `imupose replay --serve`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub session: Option<String>,
}

/// The `units` object of `hello`.
#[derive(Clone, Debug, PartialEq, Default, Serialize, Deserialize)]
pub struct Units {
    /// Unit of `angles` (`deg`).
    pub angles: String,
    /// Unit of `velocities` (`deg/s`); absent from older daemons' hellos.
    #[serde(default)]
    pub velocities: String,
    /// Unit of `time_s` (`s`).
    pub time: String,
}

impl Hello {
    /// The daemon's `hello` for a client that receives every `decimation`-th step.
    pub fn new(leg: &str, decimation: u32, session: Option<&str>) -> Hello {
        let names = || {
            ANGLE_NAMES
                .iter()
                .map(|s| s.to_string())
                .collect::<Vec<_>>()
        };
        Hello {
            schema: SCHEMA,
            rate_hz: f64::from(BASE_RATE_HZ) / f64::from(decimation),
            base_rate_hz: BASE_RATE_HZ,
            decimation,
            leg: leg.to_string(),
            angles: names(),
            velocities: names(),
            sensors: SensorId::ALL.map(|s| s.name().to_string()).to_vec(),
            joints: JOINT_NAMES.iter().map(|s| s.to_string()).collect(),
            units: Units {
                angles: "deg".into(),
                velocities: "deg/s".into(),
                time: "s".into(),
            },
            server: concat!("imupose ", env!("CARGO_PKG_VERSION")).to_string(),
            session: session.map(String::from),
        }
    }
}

/// `sample`: one estimator step. `None` is a JSON `null` (a number the estimator could not
/// produce).
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq, Default)]
#[serde(default)]
pub struct Sample {
    /// Step number, 200 per second.
    pub seq: u64,
    /// Grid time on the session clock, s.
    pub time_s: Option<f64>,
    /// The seven angles, deg, in `hello.angles` order.
    pub angles: Vec<Option<f64>>,
    /// Their velocities, deg/s.
    pub velocities: Vec<Option<f64>>,
    /// Per sensor: fresh data on this step.
    pub sensor_fresh: Vec<bool>,
    /// Per joint: its filter (and every upstream one) was updated on this step.
    pub joint_fresh: Vec<bool>,
    /// The first quiet standing has been found.
    pub settled: bool,
    /// The subject's motion is one the model describes (false: the foot off the ground,
    /// until the next quiet standing; docs/stream.md). Absent from older servers: true.
    #[serde(default = "yes")]
    pub in_model: bool,
    /// Per joint (ankle, knee, hip): why its angles are `null` (`stale`, `out_of_model`,
    /// `inconsistent`, `settling`), `None` when they are not. Absent from older servers:
    /// empty.
    #[serde(default)]
    pub null_reason: Vec<Option<String>>,
    /// What the frame's angles come from: `chain` (the fixed-foot chain, in `angles`) or
    /// `free` (out of the model: `free_angles`). Absent from older servers: `chain`.
    #[serde(default = "chain")]
    pub mode: String,
    /// In `free` mode, the seven angles from the segments' own orientations, deg (`null`
    /// where they cannot be had: the ankle's always); `None` in `chain` mode and from older
    /// servers.
    #[serde(default)]
    pub free_angles: Option<Vec<Option<f64>>>,
}

fn chain() -> String {
    "chain".to_string()
}

fn yes() -> bool {
    true
}

/// `status`: the parts clients use (every other field is kept in `extra`).
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq, Default)]
#[serde(default)]
pub struct Status {
    /// Seconds since the daemon started.
    pub uptime_s: f64,
    /// Clients connected (TCP, SSE and WebSocket).
    pub clients: u64,
    /// Latency percentiles, ms.
    pub latency_ms: Latency,
    /// Per sensor, by name.
    pub sensors: BTreeMap<String, SensorStatus>,
    /// Everything else (frames, recording, counters).
    #[serde(flatten)]
    pub extra: BTreeMap<String, serde_json::Value>,
}

/// `status.latency_ms`.
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq, Default)]
#[serde(default)]
pub struct Latency {
    /// Median, ms.
    pub p50: f64,
    /// 99th percentile, ms.
    pub p99: f64,
}

/// One sensor in `status.sensors`.
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq, Default)]
#[serde(default)]
pub struct SensorStatus {
    /// `streaming`, `stale` or `absent`.
    pub state: String,
    /// Raw samples received.
    pub samples_in: u64,
    /// Sample rate over the last status interval, Hz.
    pub rate_hz: f64,
    /// Seconds since the newest sample, `None` when never seen.
    pub age_s: Option<f64>,
    /// Every other counter.
    #[serde(flatten)]
    pub extra: BTreeMap<String, serde_json::Value>,
}

/// `gap`: samples a slow client missed.
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq, Default)]
#[serde(default)]
pub struct Gap {
    /// Samples missed at this client's rate.
    pub missed: u64,
    /// Last `seq` received before the gap.
    pub last_seq: Option<u64>,
    /// `seq` of the sample that follows.
    pub next_seq: u64,
}

/// `warning` and `error`.
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq, Default)]
#[serde(default)]
pub struct Text {
    /// One line for a person.
    pub message: String,
}

/// `rate`: the rate now served.
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq, Default)]
#[serde(default)]
pub struct Rate {
    /// Hz.
    pub rate_hz: f64,
    /// 200 / rate_hz.
    pub decimation: u32,
}

/// `bye`.
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq, Default)]
#[serde(default)]
pub struct Bye {
    /// Why (`shutdown`).
    pub reason: String,
}

impl Message {
    /// Parses one line (with or without its `\n`).
    pub fn parse(line: &[u8]) -> Result<Message, serde_json::Error> {
        serde_json::from_slice(line.trim_ascii())
    }
}

// ---------------------------------------------------------------------------------------
// Serialisation: into a caller's reused buffer, no allocation once it has grown.

fn num(buf: &mut Vec<u8>, v: f64, decimals: usize) {
    if v.is_finite() {
        let _ = write!(buf, "{v:.decimals$}");
    } else {
        buf.extend_from_slice(b"null");
    }
}

fn num_list(buf: &mut Vec<u8>, vs: &[f64], decimals: usize) {
    buf.push(b'[');
    for (i, v) in vs.iter().enumerate() {
        if i > 0 {
            buf.push(b',');
        }
        num(buf, *v, decimals);
    }
    buf.push(b']');
}

fn bool_list(buf: &mut Vec<u8>, vs: &[bool]) {
    buf.push(b'[');
    for (i, v) in vs.iter().enumerate() {
        if i > 0 {
            buf.push(b',');
        }
        buf.extend_from_slice(if *v { b"true" } else { b"false" });
    }
    buf.push(b']');
}

/// Appends one `sample` line (with its `\n`) for `f` to `buf`: angles to 0.001 deg,
/// velocities to 0.01 deg/s, time to 1 µs; non-finite numbers, and the angles and
/// velocities of joints that are not valid (`JointFrame::joint_valid`), become `null`, and
/// `null_reason` says why per joint (ankle, knee, hip): `null` for a valid joint, else
/// `stale`, `out_of_model`, `inconsistent` or `settling` (`JointFrame::null_reason`).
/// `mode` is `chain` or `free` (`JointFrame::mode`); `free_angles` is `null` in chain mode
/// and in free mode the segments' own angles (`JointFrame::free_angles_deg`, deg, 0.001).
pub fn write_sample(buf: &mut Vec<u8>, f: &JointFrame) {
    let (mut angles, mut velocities) = (f.angles_deg, f.velocities_deg_s);
    for (j, r) in imupose_pipeline::types::JOINT_ANGLES.iter().enumerate() {
        if !f.joint_valid[j] {
            angles[r.clone()].fill(f64::NAN);
            velocities[r.clone()].fill(f64::NAN);
        }
    }
    let _ = write!(buf, "{{\"type\":\"sample\",\"seq\":{},\"time_s\":", f.seq);
    num(buf, f.time_s, 6);
    buf.extend_from_slice(b",\"angles\":");
    num_list(buf, &angles, 3);
    buf.extend_from_slice(b",\"velocities\":");
    num_list(buf, &velocities, 2);
    buf.extend_from_slice(b",\"sensor_fresh\":");
    bool_list(buf, &f.sensor_fresh);
    buf.extend_from_slice(b",\"joint_fresh\":");
    bool_list(buf, &f.joint_fresh);
    buf.extend_from_slice(if f.settled {
        b",\"settled\":true"
    } else {
        b",\"settled\":false"
    });
    buf.extend_from_slice(if f.in_model {
        b",\"in_model\":true"
    } else {
        b",\"in_model\":false"
    });
    match f.mode {
        FrameMode::Chain => buf.extend_from_slice(b",\"mode\":\"chain\",\"free_angles\":null"),
        FrameMode::Free => {
            buf.extend_from_slice(b",\"mode\":\"free\",\"free_angles\":");
            num_list(buf, &f.free_angles_deg, 3);
        }
    }
    buf.extend_from_slice(b",\"null_reason\":[");
    for (j, r) in f.null_reason.iter().enumerate() {
        if j > 0 {
            buf.push(b',');
        }
        // (a valid joint has none; one not valid always has one, `stale` if unset)
        match (f.joint_valid[j], r) {
            (true, _) => buf.extend_from_slice(b"null"),
            (false, NullReason::None) => buf.extend_from_slice(b"\"stale\""),
            (false, r) => {
                buf.push(b'"');
                buf.extend_from_slice(r.as_str().as_bytes());
                buf.push(b'"');
            }
        }
    }
    buf.extend_from_slice(b"]}\n");
}

/// The `hello` line (with its `\n`) for a client that receives every `decimation`-th
/// step; `session` is the patient session id, when one was started.
pub fn hello_line(leg: &str, decimation: u32, session: Option<&str>) -> String {
    let mut s = serde_json::to_string(&Message::Hello(Hello::new(leg, decimation, session)))
        .unwrap_or_default();
    s.push('\n');
    s
}

/// The divisor of 200 nearest to `requested_hz` (ties go to the higher rate), returned
/// as the decimation factor 200 / rate. `None` for a non-positive or non-finite request.
pub fn decimation_for(requested_hz: f64) -> Option<u32> {
    if !requested_hz.is_finite() || requested_hz <= 0.0 {
        return None;
    }
    let mut best = (f64::INFINITY, 1u32);
    for rate in (1..=BASE_RATE_HZ)
        .rev()
        .filter(|r| BASE_RATE_HZ.is_multiple_of(*r))
    {
        let d = (f64::from(rate) - requested_hz).abs();
        if d < best.0 {
            best = (d, BASE_RATE_HZ / rate);
        }
    }
    Some(best.1)
}

/// An `error` line (with its `\n`).
pub fn error_line(msg: &str) -> String {
    format!("{}\n", serde_json::json!({"type": "error", "message": msg}))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(seq: u64) -> JointFrame {
        JointFrame {
            seq,
            time_s: seq as f64 / 200.0,
            angles_deg: [1.0, -2.5, 3.25, 40.0, 20.0, f64::NAN, 0.0],
            velocities_deg_s: [0.0; 7],
            accelerations_deg_s2: [0.0; 7],
            sensor_fresh: [true, false, true],
            joint_fresh: [true, false, false],
            joint_valid: [true; 3],
            settled: true,
            in_model: true,
            null_reason: Default::default(),
            mode: Default::default(),
            free_angles_deg: [f64::NAN; 7],
        }
    }

    #[test]
    fn sample_line_is_json_with_contract_fields() {
        let mut buf = Vec::new();
        write_sample(&mut buf, &frame(7));
        assert_eq!(*buf.last().unwrap(), b'\n');
        let v: serde_json::Value = serde_json::from_slice(&buf).unwrap();
        assert_eq!(v["type"], "sample");
        assert_eq!(v["seq"], 7);
        assert_eq!(v["time_s"], 0.035);
        assert_eq!(v["angles"].as_array().unwrap().len(), 7);
        assert_eq!(v["angles"][2], 3.25);
        assert!(v["angles"][5].is_null(), "NaN becomes null");
        assert_eq!(v["sensor_fresh"][1], false);
    }

    #[test]
    fn serialising_reuses_the_buffer() {
        let mut buf = Vec::with_capacity(1024);
        let ptr = buf.as_ptr();
        for s in 0..100 {
            buf.clear();
            write_sample(&mut buf, &frame(s));
        }
        assert_eq!(ptr, buf.as_ptr(), "no reallocation");
    }

    #[test]
    fn hello_is_contract_shaped() {
        let v: serde_json::Value = serde_json::from_str(&hello_line("left", 4, None)).unwrap();
        assert_eq!(v["type"], "hello");
        assert_eq!(v["schema"], 1);
        assert_eq!(v["rate_hz"], 50.0);
        assert_eq!(v["leg"], "left");
        assert_eq!(v["angles"][0], "ankle_internal_rotation");
        assert_eq!(v["units"]["angles"], "deg");
        assert_eq!(v["units"]["time"], "s");
    }

    #[test]
    fn decimation_picks_nearest_divisor() {
        assert_eq!(decimation_for(50.0), Some(4));
        assert_eq!(decimation_for(200.0), Some(1));
        assert_eq!(decimation_for(1000.0), Some(1));
        assert_eq!(decimation_for(60.0), Some(4)); // 50 Hz is nearest
        assert_eq!(decimation_for(30.0), Some(8)); // 25 Hz (5 away) beats 40 Hz (10 away)
        assert_eq!(decimation_for(0.1), Some(200));
        assert_eq!(decimation_for(0.0), None);
        assert_eq!(decimation_for(f64::NAN), None);
    }

    #[test]
    fn typed_messages_parse_what_the_daemon_writes() {
        let mut buf = Vec::new();
        write_sample(&mut buf, &frame(9));
        let Message::Sample(s) = Message::parse(&buf).unwrap() else {
            panic!("not a sample")
        };
        assert_eq!(s.seq, 9);
        assert_eq!(s.angles.len(), 7);
        assert_eq!(s.angles[5], None);
        assert_eq!(s.angles[3], Some(40.0));
        assert_eq!(s.sensor_fresh, vec![true, false, true]);
        assert!(s.settled);
        assert!(s.in_model);
        buf.clear();
        write_sample(
            &mut buf,
            &JointFrame {
                in_model: false,
                ..frame(10)
            },
        );
        let Message::Sample(s) = Message::parse(&buf).unwrap() else {
            panic!("not a sample")
        };
        assert!(!s.in_model, "out of the model is carried");
        let old = br#"{"type":"sample","seq":3,"time_s":0.015,"angles":[0,0,0,0,0,0,0],"velocities":[0,0,0,0,0,0,0],"sensor_fresh":[true,true,true],"joint_fresh":[true,true,true],"settled":true}"#;
        let Message::Sample(s) = Message::parse(old).unwrap() else {
            panic!("not a sample")
        };
        assert!(s.in_model, "a server without the field: in the model");
        assert!(s.null_reason.is_empty(), "a server without the field: none");
        assert_eq!(s.mode, "chain", "a server without the field: chain");
        assert_eq!(s.free_angles, None);
        // Free mode: the chain's angles null, the segments' own carried beside them.
        buf.clear();
        let mut free = [f64::NAN; 7];
        free[3] = 41.25;
        free[6] = -3.5;
        write_sample(
            &mut buf,
            &JointFrame {
                in_model: false,
                joint_valid: [false; 3],
                null_reason: [NullReason::OutOfModel; 3],
                mode: FrameMode::Free,
                free_angles_deg: free,
                ..frame(11)
            },
        );
        let Message::Sample(s) = Message::parse(&buf).unwrap() else {
            panic!("not a sample")
        };
        assert_eq!(s.mode, "free");
        assert!(
            s.angles.iter().all(Option::is_none),
            "the chain's angles stay null"
        );
        let fa = s.free_angles.expect("free angles sent in free mode");
        assert_eq!(fa[3], Some(41.25));
        assert_eq!(fa[6], Some(-3.5));
        assert!(
            fa[..3].iter().all(Option::is_none),
            "no ankle without a foot sensor"
        );
        buf.clear();
        write_sample(&mut buf, &frame(12));
        let text = std::str::from_utf8(&buf).unwrap();
        assert!(
            text.contains(",\"mode\":\"chain\",\"free_angles\":null,"),
            "{text}"
        );
        // Every null carries its reason; a valid joint none.
        buf.clear();
        write_sample(
            &mut buf,
            &JointFrame {
                joint_valid: [true, false, false],
                null_reason: [
                    NullReason::None,
                    NullReason::Inconsistent,
                    NullReason::Stale,
                ],
                ..frame(11)
            },
        );
        let text = std::str::from_utf8(&buf).unwrap();
        assert!(
            text.ends_with(",\"null_reason\":[null,\"inconsistent\",\"stale\"]}\n"),
            "{text}"
        );
        let Message::Sample(s) = Message::parse(&buf).unwrap() else {
            panic!("not a sample")
        };
        assert_eq!(
            s.null_reason,
            [None, Some("inconsistent".into()), Some("stale".into())]
        );
        assert!(s.angles[0].is_some() && s.angles[3].is_none() && s.angles[6].is_none());
        for (r, name) in [
            (NullReason::OutOfModel, "out_of_model"),
            (NullReason::Settling, "settling"),
        ] {
            buf.clear();
            write_sample(
                &mut buf,
                &JointFrame {
                    joint_valid: [false; 3],
                    null_reason: [r; 3],
                    ..frame(12)
                },
            );
            let Message::Sample(s) = Message::parse(&buf).unwrap() else {
                panic!("not a sample")
            };
            assert_eq!(s.null_reason, vec![Some(name.to_string()); 3]);
        }
        let Message::Hello(h) =
            Message::parse(hello_line("right", 20, Some("S1")).as_bytes()).unwrap()
        else {
            panic!("not a hello")
        };
        assert_eq!(h.rate_hz, 10.0);
        assert_eq!(h.session.as_deref(), Some("S1"));
        assert_eq!(h.angles[3], "knee_flexion");
        let v: serde_json::Value = serde_json::from_str(&hello_line("right", 1, None)).unwrap();
        assert!(
            v.get("session").is_none(),
            "no session key before a session starts"
        );
        assert_eq!(
            Message::parse(b"{\"type\":\"future\",\"x\":1}").unwrap(),
            Message::Unknown
        );
        assert_eq!(Message::parse(b"{\"type\":\"end\"}").unwrap(), Message::End);
        let Message::Gap(g) =
            Message::parse(b"{\"type\":\"gap\",\"missed\":3,\"last_seq\":null,\"next_seq\":7}")
                .unwrap()
        else {
            panic!("not a gap")
        };
        assert_eq!((g.missed, g.last_seq, g.next_seq), (3, None, 7));
        let Message::Error(e) = Message::parse(error_line("bad").as_bytes()).unwrap() else {
            panic!("not an error")
        };
        assert_eq!(e.message, "bad");
    }
}
