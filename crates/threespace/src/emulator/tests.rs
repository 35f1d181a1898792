//! Emulator tests: the device logic with explicit time, then served behind an in-process
//! pty and spoken to with the codec.

use super::pty::{PtyClient, ServeOptions, serve};
use super::*;
use crate::codec::{
    CommandPacket, Decoder, DecoderConfig, Expect, Framing, HeaderFields, Item, MiniHeader,
    StreamSlots, request,
};
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

fn still_track(gyro: [f32; 3], accel: [f32; 3]) -> Arc<Vec<TrackSample>> {
    Arc::new(vec![
        TrackSample {
            time_s: 0.0,
            gyro_rad_s: gyro,
            accel_m_s2: accel,
        },
        TrackSample {
            time_s: 10.0,
            gyro_rad_s: gyro,
            accel_m_s2: accel,
        },
    ])
}

fn spec(name: &str, serial: u32, drift: f64) -> SensorSpec {
    SensorSpec {
        name: name.into(),
        serial,
        track: still_track([0.1, 0.2, 0.3], [0.0, 0.0, STANDARD_GRAVITY]),
        clock_offset_us: 1_000_000,
        clock_drift_ppm: drift,
    }
}

fn wired() -> Emulator {
    Emulator::new(DeviceKind::Wired, vec![spec("tibia", 0x1000_0A01, 0.0)]).unwrap()
}

fn dongle() -> Emulator {
    Emulator::new(
        DeviceKind::Dongle,
        vec![
            spec("tibia", 0x1000_0A01, 50.0),
            spec("thigh", 0x1000_0A02, -50.0),
            spec("back", 0x1000_0A03, 0.0),
        ],
    )
    .unwrap()
}

fn ask(emu: &mut Emulator, p: CommandPacket, t: f64) -> Vec<u8> {
    let mut out = Vec::new();
    emu.handle_input(p.as_bytes(), t, &mut out);
    out
}

fn f32s(b: &[u8]) -> Vec<f32> {
    b.chunks_exact(4)
        .map(|c| f32::from_be_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}

/// A command byte in no table of `class` (and not a start byte).
fn unknown_cmd(class: DeviceClass) -> u8 {
    (0u8..=0xF6)
        .find(|c| class.lookup(*c).is_none())
        .expect("some command byte is unknown")
}

#[test]
fn wired_open_sequence_matches_the_vendor_expectations() {
    let mut e = wired();
    assert!(
        ask(
            &mut e,
            request::simple(Framing::Plain, cmd::STOP_STREAMING),
            0.0
        )
        .is_empty()
    );
    let fw = ask(
        &mut e,
        request::simple(Framing::Plain, cmd::GET_FIRMWARE_VERSION),
        0.0,
    );
    assert_eq!(fw, b"21Jun2014A00");
    let hw = ask(
        &mut e,
        request::simple(Framing::Plain, cmd::GET_HARDWARE_VERSION),
        0.0,
    );
    assert_eq!(hw.len(), 32);
    assert_eq!(std::str::from_utf8(&hw[4..24]).unwrap().trim(), "USB");
    assert_eq!(
        ask(
            &mut e,
            request::simple(Framing::Plain, cmd::GET_SERIAL_NUMBER),
            0.0
        ),
        0x1000_0A01u32.to_be_bytes()
    );
    assert_eq!(
        ask(
            &mut e,
            request::simple(Framing::Plain, cmd::GET_WIRED_HEADER),
            0.0
        ),
        [0, 0, 0, 0]
    );
    assert!(
        ask(
            &mut e,
            request::set_wired_header(Framing::Plain, HeaderFields::VENDOR_WIRED),
            0.0
        )
        .is_empty()
    );
    assert_eq!(
        ask(
            &mut e,
            request::simple(Framing::Plain, cmd::GET_WIRED_HEADER),
            0.0
        ),
        [0, 0, 0, 0x47]
    );
    // F9 reply: 7-byte header (status, ts, echo, len) + the quaternion.
    let r = ask(
        &mut e,
        request::simple(Framing::Header, cmd::GET_TARED_QUATERNION),
        0.5,
    );
    assert_eq!(r.len(), 7 + 16);
    assert_eq!((r[0], r[5], r[6]), (0, 0x00, 16));
    let ts = u32::from_be_bytes([r[1], r[2], r[3], r[4]]);
    assert_eq!(ts, 1_500_000, "clock offset 1 s + 0.5 s");
    assert_eq!(f32s(&r[7..]), [0.0, 0.0, 0.0, 1.0]);
}

#[test]
fn unknown_commands_fail_properly_in_every_framing() {
    let mut e = wired();
    ask(
        &mut e,
        request::set_wired_header(Framing::Plain, HeaderFields::VENDOR_WIRED),
        0.0,
    );
    let u = unknown_cmd(DeviceClass::Usb);
    assert!(
        ask(&mut e, request::simple(Framing::Plain, u), 0.0).is_empty(),
        "F7: nothing"
    );
    let r = ask(&mut e, request::simple(Framing::Header, u), 0.0);
    assert_eq!(r.len(), 7);
    assert_eq!(
        (r[0], r[5], r[6]),
        (1, u, 0),
        "F9: status 1, echo, length 0"
    );
    // A battery command exists on WL, not on USB: fails on the wired USB sensor.
    let r = ask(
        &mut e,
        request::simple(Framing::Header, cmd::GET_BATTERY_VOLTAGE),
        0.0,
    );
    assert_eq!((r[0], r[6]), (1, 0));
    // A bad checksum is ignored silently.
    let mut bad = request::simple(Framing::Header, cmd::GET_SERIAL_NUMBER)
        .as_bytes()
        .to_vec();
    bad[2] ^= 1;
    let mut out = Vec::new();
    e.handle_input(&bad, 0.0, &mut out);
    assert!(out.is_empty());

    let mut d = dongle();
    ask(
        &mut d,
        request::set_wireless_header(Framing::Plain, HeaderFields::VENDOR_WIRELESS),
        0.0,
    );
    let uw = unknown_cmd(DeviceClass::Wl);
    assert_eq!(
        ask(&mut d, request::simple(Framing::WirelessMini(1), uw), 0.0),
        [1, 1],
        "F8: status, lid"
    );
    assert_eq!(
        ask(
            &mut d,
            request::simple(Framing::WirelessMini(7), cmd::GET_SERIAL_NUMBER),
            0.0
        ),
        [1, 7],
        "unpaired lid"
    );
    let r = ask(
        &mut d,
        request::simple(Framing::WirelessHeader(7), cmd::GET_SERIAL_NUMBER),
        0.0,
    );
    assert_eq!(r.len(), 8);
    assert_eq!(
        (r[0], r[5], r[6], r[7]),
        (1, cmd::GET_SERIAL_NUMBER, 7, 0),
        "FA: status 1, echo, lid, length 0"
    );
}

#[test]
fn streaming_follows_the_configured_slots_interval_and_own_clock() {
    for drift in [0.0, 100.0, -100.0] {
        let mut e = Emulator::new(DeviceKind::Wired, vec![spec("tibia", 7, drift)]).unwrap();
        let slots =
            StreamSlots::from_cmds(&[cmd::GET_CORRECTED_GYRO, cmd::GET_CORRECTED_ACCEL]).unwrap();
        ask(
            &mut e,
            request::set_wired_header(Framing::Plain, HeaderFields::ROBUST_WIRED),
            0.0,
        );
        assert_eq!(
            ask(
                &mut e,
                request::set_streaming_slots(Framing::Header, &slots),
                0.0
            )[0],
            0
        );
        ask(
            &mut e,
            request::set_streaming_timing(Framing::Plain, 5000, u32::MAX, 0),
            0.0,
        );
        let start = ask(
            &mut e,
            request::simple(Framing::Header, cmd::START_STREAMING),
            2.0,
        );
        assert_eq!(start.len(), 8, "F9 setter reply: header, length 0");
        let frames = e.poll_stream(12.0);
        // Frames every 5000 µs of the sensor's clock: 10 s of host time hold 2000 (1 + drift).
        let expect = (10.0 * (1.0 + drift * 1e-6) / 0.005).floor() as usize + 1;
        assert_eq!(frames.len(), expect, "drift {drift}");
        for w in frames.windows(2) {
            assert_eq!(
                w[1].timestamp_us.wrapping_sub(w[0].timestamp_us),
                5000,
                "exact grid on the sensor clock"
            );
        }
        let span = frames.last().unwrap().host_time_s - frames[0].host_time_s;
        let steps = (frames.len() - 1) as f64;
        assert!(
            (span / steps - 0.005 / (1.0 + drift * 1e-6)).abs() < 1e-12,
            "host spacing shows the drift"
        );
        // Timestamps from the sensor's own clock: offset 1 s, 2 s elapsed at start.
        let ts0 = 1_000_000.0 + 2e6 * (1.0 + drift * 1e-6);
        assert!((f64::from(frames[0].timestamp_us) - ts0).abs() <= 1.0);
        // The frame on the wire decodes, with the robust header.
        let mut dec = Decoder::new(DecoderConfig {
            header: HeaderFields::ROBUST_WIRED,
            stream_payload_len: Some(24),
            strict_replies: true,
        });
        let mut n = 0;
        for f in &frames {
            dec.feed(&f.bytes, |i| {
                if let Item::Frame(fr) = i {
                    assert_eq!(fr.timestamp_us(), Some(f.timestamp_us));
                    n += 1;
                }
            });
        }
        assert_eq!(n, frames.len());
        assert_eq!(dec.stats().checksum_errors, 0);
        assert!(e.poll_stream(12.0).is_empty(), "nothing due twice");
    }
}

#[test]
fn duration_and_delay_bound_the_stream_and_stop_stops_it() {
    let mut e = wired();
    let slots = StreamSlots::from_cmds(&[cmd::GET_CORRECTED_GYRO]).unwrap();
    ask(
        &mut e,
        request::set_streaming_slots(Framing::Plain, &slots),
        0.0,
    );
    ask(
        &mut e,
        request::set_streaming_timing(Framing::Plain, 10_000, 40_000, 100_000),
        0.0,
    );
    ask(
        &mut e,
        request::simple(Framing::Plain, cmd::START_STREAMING),
        1.0,
    );
    assert!(e.poll_stream(1.099).is_empty(), "100 ms start delay");
    let f = e.poll_stream(5.0);
    assert_eq!(
        f.len(),
        5,
        "frames at 0, 10, 20, 30, 40 ms of a 40 ms duration"
    );
    assert!((f[0].host_time_s - 1.1).abs() < 1e-9);
    // Headerless streaming (started with F7): bare 12-byte payloads.
    assert!(f.iter().all(|x| x.bytes.len() == 12));
    ask(
        &mut e,
        request::set_streaming_timing(Framing::Plain, 10_000, u32::MAX, 0),
        5.0,
    );
    ask(
        &mut e,
        request::simple(Framing::Plain, cmd::START_STREAMING),
        5.0,
    );
    assert_eq!(e.poll_stream(5.05).len(), 6);
    ask(
        &mut e,
        request::simple(Framing::Plain, cmd::STOP_STREAMING),
        5.05,
    );
    assert!(e.poll_stream(9.0).is_empty());
    assert!(e.next_stream_time().is_none());
}

#[test]
fn data_is_the_track_in_g_and_axis_directions_remap_it() {
    let mut e = wired();
    let all = |e: &mut Emulator| {
        f32s(&ask(
            e,
            request::simple(Framing::Plain, cmd::GET_ALL_CORRECTED),
            1.0,
        ))
    };
    // Natural axes: y and z of the recording frame swapped (as a real, left-handed sensor).
    let v = all(&mut e);
    assert_eq!(&v[..6], &[0.1, 0.3, 0.2, 0.0, 1.0, 0.0]);
    // 0x01 (XZY, the right-handed setting): the recording's values unchanged.
    ask(
        &mut e,
        request::set_axis_directions(Framing::Plain, 0x01),
        1.0,
    );
    assert_eq!(
        ask(
            &mut e,
            request::simple(Framing::Plain, cmd::GET_AXIS_DIRECTIONS),
            1.0
        ),
        [0x01]
    );
    let v = all(&mut e);
    assert_eq!(&v[..6], &[0.1, 0.2, 0.3, 0.0, 0.0, 1.0]);
    let g = f32s(&ask(
        &mut e,
        request::simple(Framing::Plain, cmd::GET_CORRECTED_GYRO),
        1.0,
    ));
    assert_eq!(g, [0.1, 0.2, 0.3]);
    // Negate x (0x20) on top.
    ask(
        &mut e,
        request::set_axis_directions(Framing::Plain, 0x21),
        1.0,
    );
    assert_eq!(&all(&mut e)[..3], &[-0.1, 0.2, 0.3]);
    // An invalid order fails.
    ask(
        &mut e,
        request::set_wired_header(Framing::Plain, HeaderFields::VENDOR_WIRED),
        1.0,
    );
    assert_eq!(
        ask(
            &mut e,
            request::set_axis_directions(Framing::Header, 0x07),
            1.0
        )[0],
        1
    );
}

#[test]
fn track_playback_interpolates_and_loops() {
    let track = Arc::new(vec![
        TrackSample {
            time_s: 0.0,
            gyro_rad_s: [0.0; 3],
            accel_m_s2: [0.0; 3],
        },
        TrackSample {
            time_s: 1.0,
            gyro_rad_s: [1.0, 0.0, 0.0],
            accel_m_s2: [2.0, 0.0, 0.0],
        },
    ]);
    let (g, a) = sensor::sample_track(&track, 0.25);
    assert!((g[0] - 0.25).abs() < 1e-9 && (a[0] - 0.5).abs() < 1e-9);
    // Period = 1 s + one step (1 s): at 1.5 s halfway from the last back to the first.
    let (g, _) = sensor::sample_track(&track, 1.5);
    assert!((g[0] - 0.5).abs() < 1e-9);
    let (g, _) = sensor::sample_track(&track, 2.25);
    assert!((g[0] - 0.25).abs() < 1e-9, "looped");
    let (g, a) = sensor::sample_track(&Arc::new(vec![]), 3.0);
    assert_eq!((g, a), ([0.0; 3], [0.0, 0.0, f64::from(STANDARD_GRAVITY)]));
}

#[test]
fn builtin_track_is_a_plausible_squat() {
    let t = builtin_track("thigh", 8.0);
    assert_eq!(t.len(), 1600);
    let g = f64::from(STANDARD_GRAVITY);
    // Standing at t = 0: gravity along sensor x (up along the thigh).
    assert!((f64::from(t[0].accel_m_s2[0]) - g).abs() < 1e-3);
    // The gyro integrates to the 70° squat depth at half a period.
    let theta: f64 = t[..400]
        .iter()
        .map(|s| f64::from(s.gyro_rad_s[1]) / 200.0)
        .sum();
    assert!(
        (theta.to_degrees().abs() - 70.0).abs() < 1.0,
        "{}",
        theta.to_degrees()
    );
}

#[test]
fn dongle_pairing_reception_relay_and_flush() {
    let mut d = dongle();
    assert_eq!(
        ask(
            &mut d,
            request::simple(Framing::Plain, cmd::DONGLE_GET_RECEPTION_BITFIELD),
            0.0
        ),
        [0, 0b111]
    );
    for (lid, serial) in [
        (0u8, 0x1000_0A01u32),
        (1, 0x1000_0A02),
        (2, 0x1000_0A03),
        (3, 0),
    ] {
        assert_eq!(
            ask(&mut d, request::get_serial_at_lid(Framing::Plain, lid), 0.0),
            serial.to_be_bytes()
        );
    }
    let hw = ask(
        &mut d,
        request::simple(Framing::Plain, cmd::GET_HARDWARE_VERSION),
        0.0,
    );
    assert_eq!(std::str::from_utf8(&hw[4..24]).unwrap().trim(), "DNG");
    // Stop on each lid (vendor open): F8 reply 00 lid 00.
    assert_eq!(
        ask(
            &mut d,
            request::simple(Framing::WirelessMini(2), cmd::STOP_STREAMING),
            0.0
        ),
        [0, 2, 0]
    );
    // Relayed getters use the WL table; the F8 serial reply.
    let r = ask(
        &mut d,
        request::simple(Framing::WirelessMini(1), cmd::GET_SERIAL_NUMBER),
        0.0,
    );
    assert_eq!(MiniHeader::parse(&r).unwrap().length, Some(4));
    assert_eq!(&r[3..], 0x1000_0A02u32.to_be_bytes());
    let hw = ask(
        &mut d,
        request::simple(Framing::WirelessMini(1), cmd::GET_HARDWARE_VERSION),
        0.0,
    );
    assert_eq!(
        std::str::from_utf8(&hw[3 + 4..3 + 24]).unwrap().trim(),
        "WL"
    );
    assert_eq!(
        ask(
            &mut d,
            request::simple(Framing::WirelessMini(1), cmd::GET_BATTERY_PERCENT),
            0.0
        ),
        [0, 1, 1, 87]
    );
    // Headers: FA replies carry the 0xDB header with the lid.
    ask(
        &mut d,
        request::set_wireless_header(Framing::Plain, HeaderFields::ROBUST_WIRELESS),
        0.0,
    );
    ask(
        &mut d,
        request::set_wired_header(Framing::Plain, HeaderFields::ROBUST_WIRELESS),
        0.0,
    );
    assert_eq!(
        ask(
            &mut d,
            request::simple(Framing::Plain, cmd::DONGLE_GET_WIRELESS_HEADER),
            0.0
        ),
        [0, 0, 0, 0x5F]
    );
    let slots =
        StreamSlots::from_cmds(&[cmd::GET_CORRECTED_GYRO, cmd::GET_CORRECTED_ACCEL]).unwrap();
    let mut dec = Decoder::new(DecoderConfig {
        header: HeaderFields::ROBUST_WIRELESS,
        stream_payload_len: Some(24),
        strict_replies: true,
    });
    let mut replies = Vec::new();
    for lid in 0..3 {
        let mut out = ask(
            &mut d,
            request::set_streaming_slots(Framing::WirelessHeader(lid), &slots),
            0.0,
        );
        out.extend(ask(
            &mut d,
            request::set_streaming_timing(Framing::WirelessHeader(lid), 10_000, u32::MAX, 0),
            0.0,
        ));
        out.extend(ask(
            &mut d,
            request::simple(Framing::WirelessHeader(lid), cmd::START_STREAMING),
            0.0,
        ));
        dec.feed(&out, |i| replies.push(i));
    }
    assert_eq!(replies.len(), 9);
    assert!(
        replies
            .iter()
            .all(|i| matches!(i, Item::Reply(r) if r.is_success() && r.payload.is_empty()))
    );
    // Auto-flush is off after power-up: frames are held; manual flush returns one F8-style.
    assert!(d.poll_stream(0.1).is_empty());
    let r = ask(&mut d, request::manual_flush(Framing::Plain, 1), 0.1);
    assert_eq!(&r[..3], &[0, 1, 24]);
    assert_eq!(f32s(&r[3..15]), [0.1, 0.3, 0.2]);
    // Auto-flush on: frames of all three lids, with the lid in the wireless header.
    ask(&mut d, request::set_auto_flush(Framing::Header, true), 0.1);
    let frames = d.poll_stream(0.5);
    for lid in 0..3u8 {
        let n = frames.iter().filter(|f| f.logical_id == Some(lid)).count();
        assert!(
            (39..=41).contains(&n),
            "lid {lid}: {n} frames in 0.4 s at 100 Hz"
        );
    }
    let mut lids = Vec::new();
    for f in &frames {
        dec.feed(&f.bytes, |i| {
            if let Item::Frame(fr) = i {
                lids.push(fr.logical_id().unwrap());
                assert_eq!(
                    fr.payload.f32s().take(3).collect::<Vec<_>>(),
                    [0.1, 0.3, 0.2]
                );
            }
        });
    }
    assert_eq!(lids.len(), frames.len());
    // Clearing a pairing slot makes that lid unreachable and silent.
    ask(
        &mut d,
        request::set_serial_at_lid(Framing::Plain, 2, 0),
        0.5,
    );
    assert_eq!(
        ask(
            &mut d,
            request::simple(Framing::Plain, cmd::DONGLE_GET_RECEPTION_BITFIELD),
            0.5
        ),
        [0, 0b011]
    );
    assert!(d.poll_stream(1.0).iter().all(|f| f.logical_id != Some(2)));
}

#[test]
fn set_timestamp_and_power_cycle() {
    let mut e = wired();
    ask(
        &mut e,
        request::set_wired_header(Framing::Plain, HeaderFields::VENDOR_WIRED),
        0.0,
    );
    let r = ask(&mut e, request::set_timestamp(Framing::Header, 0), 3.0);
    assert_eq!(
        u32::from_be_bytes([r[1], r[2], r[3], r[4]]),
        0,
        "the reply is stamped with the new clock"
    );
    let r = ask(
        &mut e,
        request::simple(Framing::Header, cmd::GET_SERIAL_NUMBER),
        3.25,
    );
    assert_eq!(u32::from_be_bytes([r[1], r[2], r[3], r[4]]), 250_000);
    e.power_cycle(4.0);
    assert_eq!(
        ask(
            &mut e,
            request::simple(Framing::Plain, cmd::GET_WIRED_HEADER),
            4.0
        ),
        [0, 0, 0, 0],
        "header back to 0"
    );
}

#[test]
fn bad_specs_are_rejected() {
    assert!(Emulator::new(DeviceKind::Wired, vec![]).is_err());
    assert!(
        Emulator::new(
            DeviceKind::Dongle,
            vec![spec("a", 5, 0.0), spec("b", 5, 0.0)]
        )
        .is_err()
    );
    assert!(Emulator::new(DeviceKind::Dongle, vec![spec("a", 0, 0.0)]).is_err());
    let many = (1..=16).map(|i| spec("x", i, 0.0)).collect();
    assert!(Emulator::new(DeviceKind::Dongle, many).is_err());
}

// ---- behind a pty ------------------------------------------------------------------

fn temp_dir(tag: &str) -> PathBuf {
    static N: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    let n = N.fetch_add(1, Ordering::Relaxed);
    let d = std::env::temp_dir().join(format!("imupose-emu-{}-{tag}-{n}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

use std::sync::atomic::Ordering;

struct Served {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<std::io::Result<pty::ServeStats>>>,
    link: PathBuf,
}

impl Served {
    fn start(emu: Emulator, link: PathBuf, opts: ServeOptions) -> Served {
        let stop = Arc::new(AtomicBool::new(false));
        let (tx, rx) = std::sync::mpsc::channel();
        let (s, l) = (stop.clone(), link.clone());
        let thread =
            std::thread::spawn(move || serve(emu, &l, &opts, &s, |_| tx.send(()).unwrap()));
        rx.recv_timeout(Duration::from_secs(5))
            .expect("emulator ready");
        Served {
            stop,
            thread: Some(thread),
            link,
        }
    }
    fn finish(mut self) -> pty::ServeStats {
        self.stop.store(true, Ordering::Relaxed);
        let stats = self.thread.take().unwrap().join().unwrap().unwrap();
        assert!(
            std::fs::symlink_metadata(&self.link).is_err(),
            "link removed on stop"
        );
        stats
    }
}

impl Drop for Served {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Configures the robust header, gyro+accel slots at `interval_us`, starts streaming (F9).
fn start_stream(c: &mut PtyClient, interval_us: u32) {
    c.send(request::simple(Framing::Plain, cmd::STOP_STREAMING).as_bytes())
        .unwrap();
    let _ = c.read_for(Duration::from_millis(20)).unwrap();
    c.send(request::set_wired_header(Framing::Plain, HeaderFields::ROBUST_WIRED).as_bytes())
        .unwrap();
    let slots =
        StreamSlots::from_cmds(&[cmd::GET_CORRECTED_GYRO, cmd::GET_CORRECTED_ACCEL]).unwrap();
    c.send(request::set_streaming_slots(Framing::Header, &slots).as_bytes())
        .unwrap();
    c.send(request::set_streaming_timing(Framing::Header, interval_us, u32::MAX, 0).as_bytes())
        .unwrap();
    c.send(request::simple(Framing::Header, cmd::START_STREAMING).as_bytes())
        .unwrap();
}

fn robust_decoder() -> Decoder {
    Decoder::new(DecoderConfig {
        header: HeaderFields::ROBUST_WIRED,
        stream_payload_len: Some(24),
        strict_replies: true,
    })
}

/// (timestamp, 6 values) of every frame decoded.
fn stream_for(c: &mut PtyClient, dec: &mut Decoder, dur: Duration) -> Vec<(u32, Vec<f32>)> {
    let bytes = c.read_for(dur).unwrap();
    let mut out = Vec::new();
    dec.feed(&bytes, |i| {
        if let Item::Frame(f) = i {
            out.push((f.timestamp_us().unwrap(), f.payload.f32s().collect()));
        }
    });
    out
}

#[test]
fn pty_wired_streams_at_200_hz_with_monotonic_timestamps() {
    let dir = temp_dir("wired");
    let link = dir.join("imu");
    let s = Served::start(wired(), link.clone(), ServeOptions::default());
    assert!(std::fs::read_link(&link).unwrap().starts_with("/dev/pts"));
    let mut c = PtyClient::open(&link).unwrap();
    c.send(request::simple(Framing::Plain, cmd::GET_SERIAL_NUMBER).as_bytes())
        .unwrap();
    assert_eq!(
        c.read_at_least(4, Duration::from_secs(2)).unwrap(),
        0x1000_0A01u32.to_be_bytes()
    );
    start_stream(&mut c, 5000);
    let mut dec = robust_decoder();
    let frames = stream_for(&mut c, &mut dec, Duration::from_secs(1));
    assert!(
        (160..=230).contains(&frames.len()),
        "{} frames in 1 s at 200 Hz",
        frames.len()
    );
    assert!(
        frames
            .windows(2)
            .all(|w| w[1].0.wrapping_sub(w[0].0) == 5000)
    );
    assert_eq!(dec.stats().replies, 3, "three F9 replies");
    assert_eq!(dec.stats().skipped_bytes, 0);
    s.finish();
}

#[test]
fn pty_corruption_is_caught_by_the_checksum_and_sent_log_matches() {
    let dir = temp_dir("corrupt");
    let log = dir.join("sent.csv");
    let opts = ServeOptions {
        corrupt_rate: 0.003,
        sent_log: Some(log.clone()),
        seed: 7,
        ..Default::default()
    };
    let s = Served::start(wired(), dir.join("imu"), opts);
    let mut c = PtyClient::open(&dir.join("imu")).unwrap();
    start_stream(&mut c, 5000);
    let mut dec = robust_decoder();
    let frames = stream_for(&mut c, &mut dec, Duration::from_millis(1500));
    let stats = s.finish();
    assert!(stats.bytes_corrupted > 0);
    let ds = dec.stats();
    assert!(ds.checksum_errors + ds.framing_errors > 0, "{ds:?}");
    assert!(frames.len() > 150, "most frames survive: {}", frames.len());
    // Every decoded frame was sent exactly so (a corruption that slipped through would not be).
    let text = std::fs::read_to_string(&log).unwrap();
    let sent: std::collections::HashMap<u32, (Vec<f32>, bool)> = text
        .lines()
        .filter(|l| !l.starts_with('#') && !l.starts_with("wall_s"))
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            let vals = f[4..10].iter().map(|v| v.parse().unwrap()).collect();
            (f[3].parse().unwrap(), (vals, f[11] == "1"))
        })
        .collect();
    assert!(sent.len() >= frames.len());
    let mut clean = 0;
    for (ts, v) in &frames {
        let Some((vals, corrupted)) = sent.get(ts) else {
            // A corrupted timestamp byte passes the payload checksum: must be a corrupted frame.
            continue;
        };
        if !corrupted {
            assert_eq!(vals, v, "frame {ts}");
            clean += 1;
        }
    }
    assert!(clean > 100);
}

#[test]
fn pty_drops_and_jitter() {
    let dir = temp_dir("drop");
    let log = dir.join("sent.csv");
    let opts = ServeOptions {
        drop_rate: 0.5,
        jitter: true,
        sent_log: Some(log.clone()),
        seed: 3,
        ..Default::default()
    };
    let s = Served::start(wired(), dir.join("imu"), opts);
    let mut c = PtyClient::open(&dir.join("imu")).unwrap();
    start_stream(&mut c, 5000);
    let _ = c.read_for(Duration::from_millis(100)).unwrap();
    // Arrival instants: with bursts at ~90 Hz, far fewer read wake-ups than frames.
    let mut dec = robust_decoder();
    let mut got = 0;
    let mut wakeups = 0;
    let t_end = std::time::Instant::now() + Duration::from_secs(1);
    while std::time::Instant::now() < t_end {
        let b = c.read_at_least(1, Duration::from_millis(50)).unwrap();
        if !b.is_empty() {
            wakeups += 1;
            dec.feed(&b, |i| got += usize::from(matches!(i, Item::Frame(_))));
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    let stats = s.finish();
    assert!(stats.frames_dropped > 0);
    assert!((60..=140).contains(&got), "about half of 200 frames: {got}");
    assert!(
        wakeups <= 110,
        "bursts at ~90 Hz, not per frame: {wakeups} arrivals"
    );
    let text = std::fs::read_to_string(&log).unwrap();
    let dropped = text
        .lines()
        .filter(|l| l.split(',').nth(10) == Some("1"))
        .count();
    let total = text
        .lines()
        .filter(|l| !l.starts_with('#') && !l.starts_with("wall_s"))
        .count();
    assert!(
        dropped * 3 > total && dropped * 3 < total * 2,
        "{dropped} of {total} dropped"
    );
}

#[test]
fn pty_disconnect_and_reconnect_replug_the_device() {
    let dir = temp_dir("replug");
    let link = dir.join("imu");
    let opts = ServeOptions {
        disconnect_after_s: Some(0.4),
        reconnect_after_s: Some(0.4),
        ..Default::default()
    };
    let s = Served::start(wired(), link.clone(), opts);
    let mut c = PtyClient::open(&link).unwrap();
    start_stream(&mut c, 5000);
    let mut dec = robust_decoder();
    // Streams until the unplug, then the client sees a hangup.
    let mut frames = 0;
    let t0 = std::time::Instant::now();
    let err = loop {
        match c.read_for(Duration::from_millis(20)) {
            Ok(b) => dec.feed(&b, |i| frames += usize::from(matches!(i, Item::Frame(_)))),
            Err(e) => break e,
        }
        assert!(t0.elapsed() < Duration::from_secs(3), "no hangup");
    };
    assert_eq!(err.kind(), std::io::ErrorKind::BrokenPipe);
    assert!(frames > 20, "{frames}");
    assert!(
        std::fs::symlink_metadata(&link).is_err(),
        "link gone while unplugged"
    );
    drop(c);
    // Reappears: a power-cycled sensor (header 0, not streaming).
    let t1 = std::time::Instant::now();
    while std::fs::symlink_metadata(&link).is_err() {
        assert!(
            t1.elapsed() < Duration::from_secs(3),
            "link did not come back"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    let mut c = PtyClient::open(&link).unwrap();
    c.send(request::simple(Framing::Plain, cmd::GET_WIRED_HEADER).as_bytes())
        .unwrap();
    assert_eq!(
        c.read_at_least(4, Duration::from_secs(1)).unwrap(),
        [0, 0, 0, 0]
    );
    assert!(
        c.read_for(Duration::from_millis(50)).unwrap().is_empty(),
        "not streaming after replug"
    );
    let stats = s.finish();
    assert!(stats.disconnects >= 1);
}

#[test]
fn pty_dongle_mini_replies_and_expectations() {
    let dir = temp_dir("dongle");
    let s = Served::start(dongle(), dir.join("dng"), ServeOptions::default());
    let mut c = PtyClient::open(&dir.join("dng")).unwrap();
    let mut dec = Decoder::new(DecoderConfig {
        header: HeaderFields::NONE,
        stream_payload_len: None,
        strict_replies: true,
    });
    c.send(request::simple(Framing::Plain, cmd::DONGLE_GET_RECEPTION_BITFIELD).as_bytes())
        .unwrap();
    dec.expect(Expect::Plain {
        cmd: cmd::DONGLE_GET_RECEPTION_BITFIELD,
        len: 2,
    })
    .unwrap();
    for lid in 0..3 {
        c.send(request::simple(Framing::WirelessMini(lid), cmd::STOP_STREAMING).as_bytes())
            .unwrap();
        dec.expect(Expect::Mini {
            cmd: cmd::STOP_STREAMING,
            lid,
        })
        .unwrap();
    }
    let bytes = c.read_at_least(2 + 9, Duration::from_secs(2)).unwrap();
    let mut items = Vec::new();
    dec.feed(&bytes, |i| items.push(i));
    assert_eq!(items.len(), 4);
    let Item::Reply(r) = items[0] else { panic!() };
    assert_eq!(&r.payload[..], &[0, 7]);
    for (k, it) in items[1..].iter().enumerate() {
        let Item::Reply(r) = it else { panic!() };
        assert!(r.is_success());
        assert_eq!(r.logical_id(), Some(k as u8));
    }
    s.finish();
}

#[test]
fn a_muted_wireless_sensor_falls_silent_and_comes_back_on_its_grid() {
    let mut d = dongle();
    d.set_mute(1, 0.2, Some(0.3)).unwrap();
    assert!(d.set_mute(5, 0.0, None).is_err());
    assert!(d.set_mute(0, -1.0, None).is_err());
    ask(
        &mut d,
        request::set_wireless_header(Framing::Plain, HeaderFields::ROBUST_WIRELESS),
        0.0,
    );
    ask(&mut d, request::set_auto_flush(Framing::Plain, true), 0.0);
    let slots = StreamSlots::from_cmds(&[cmd::GET_CORRECTED_GYRO]).unwrap();
    for lid in 0..3 {
        ask(
            &mut d,
            request::set_streaming_slots(Framing::WirelessHeader(lid), &slots),
            0.0,
        );
        ask(
            &mut d,
            request::set_streaming_timing(Framing::WirelessHeader(lid), 10_000, u32::MAX, 0),
            0.0,
        );
        ask(
            &mut d,
            request::simple(Framing::WirelessHeader(lid), cmd::START_STREAMING),
            0.0,
        );
    }
    let frames = d.poll_stream(0.3);
    // While muted: no reply to lid 1, its bit is gone, the others answer.
    assert!(
        ask(
            &mut d,
            request::simple(Framing::WirelessHeader(1), cmd::GET_SERIAL_NUMBER),
            0.3
        )
        .is_empty()
    );
    assert!(
        ask(
            &mut d,
            request::simple(Framing::WirelessMini(1), cmd::GET_SERIAL_NUMBER),
            0.3
        )
        .is_empty()
    );
    assert_eq!(
        ask(
            &mut d,
            request::simple(Framing::WirelessMini(0), cmd::STOP_STREAMING),
            0.3
        ),
        [0, 0, 0]
    );
    assert_eq!(
        ask(
            &mut d,
            request::simple(Framing::Plain, cmd::DONGLE_GET_RECEPTION_BITFIELD),
            0.3
        ),
        [0, 0b101]
    );
    let mut frames2 = d.poll_stream(1.0);
    let mut all = frames;
    all.append(&mut frames2);
    let lid1: Vec<_> = all.iter().filter(|f| f.logical_id == Some(1)).collect();
    assert!(
        lid1.iter()
            .all(|f| f.muted == (0.2..0.5).contains(&f.host_time_s)),
        "muted exactly in [0.2, 0.5)"
    );
    assert!(lid1.iter().filter(|f| f.muted).count() >= 29);
    assert!(
        all.iter()
            .filter(|f| f.logical_id == Some(2))
            .all(|f| !f.muted)
    );
    let ts: Vec<u32> = lid1.iter().map(|f| f.timestamp_us).collect();
    assert!(
        ts.windows(2).all(|w| w[1].wrapping_sub(w[0]) == 10_000),
        "the grid runs on through the mute"
    );
    // After the mute: replies again.
    assert_eq!(
        ask(
            &mut d,
            request::simple(Framing::WirelessMini(1), cmd::STOP_STREAMING),
            1.0
        ),
        [0, 1, 0]
    );
}

/// The driver's 3-slot set (0x25, 0x26, 0x27): the copies of gyro and accelerometer are
/// bit-identical (one sample fills every slot); `set_copies_apart` fills 0x25 from a sample
/// 2 ms earlier (in motion the copies differ); `set_refused_slot` makes the set fail.
#[test]
fn three_slots_copies_apart_and_a_refused_slot() {
    let three = StreamSlots::from_cmds(&[
        cmd::GET_ALL_CORRECTED,
        cmd::GET_CORRECTED_GYRO,
        cmd::GET_CORRECTED_ACCEL,
    ])
    .unwrap();
    let squat = |name: &str, serial| SensorSpec {
        track: Arc::new(builtin_track("thigh", 10.0)),
        ..spec(name, serial, 0.0)
    };
    for (apart, refused) in [(false, false), (true, false), (false, true)] {
        let mut e = Emulator::new(DeviceKind::Wired, vec![squat("thigh", 7)]).unwrap();
        if apart {
            e.set_copies_apart(0, true).unwrap();
        }
        if refused {
            e.set_refused_slot(0, cmd::GET_ALL_CORRECTED).unwrap();
        }
        assert!(e.set_refused_slot(3, 0x25).is_err() && e.set_copies_apart(3, true).is_err());
        ask(
            &mut e,
            request::set_wired_header(Framing::Plain, HeaderFields::ROBUST_WIRED),
            0.0,
        );
        let r = ask(
            &mut e,
            request::set_streaming_slots(Framing::Header, &three),
            0.0,
        );
        assert_eq!(r[0], u8::from(refused), "status of set slots");
        let back = ask(
            &mut e,
            request::simple(Framing::Header, cmd::GET_STREAMING_SLOTS),
            0.0,
        );
        let want = if refused {
            StreamSlots::default().0
        } else {
            three.0
        };
        assert_eq!(&back[8..], &want, "slots read back");
        if refused {
            // The 2-slot set still works.
            let two = StreamSlots::from_cmds(&[cmd::GET_CORRECTED_GYRO, cmd::GET_CORRECTED_ACCEL])
                .unwrap();
            let r = ask(
                &mut e,
                request::set_streaming_slots(Framing::Header, &two),
                0.0,
            );
            assert_eq!(r[0], 0);
            continue;
        }
        ask(
            &mut e,
            request::set_streaming_timing(Framing::Plain, 5000, u32::MAX, 0),
            0.0,
        );
        ask(
            &mut e,
            request::simple(Framing::Header, cmd::START_STREAMING),
            0.5,
        );
        let frames = e.poll_stream(3.0);
        assert!(frames.len() > 400);
        let mut differ = 0;
        for f in &frames {
            assert_eq!(f.values.len(), 15);
            assert_eq!(f.bytes.len(), 8 + 60);
            let (all, pair) = (&f.values[..6], &f.values[9..]);
            let same = all
                .iter()
                .zip(pair)
                .all(|(a, b)| a.to_bits() == b.to_bits());
            differ += usize::from(!same);
            // The sent-log's gyro and accelerometer are 0x26/0x27's.
            assert_eq!(f.gyro_rad_s.unwrap().to_vec(), pair[..3].to_vec());
            assert_eq!(f.accel_g.unwrap().to_vec(), pair[3..].to_vec());
            // A compass of about 0.49 gauss.
            let m = &f.values[6..9];
            let n = m.iter().map(|x| x * x).sum::<f32>().sqrt();
            assert!((n - 0.492).abs() < 0.01, "{m:?}");
        }
        if apart {
            assert!(
                differ * 10 > frames.len() * 9,
                "{differ} of {}",
                frames.len()
            );
        } else {
            assert_eq!(differ, 0);
        }
    }
}
