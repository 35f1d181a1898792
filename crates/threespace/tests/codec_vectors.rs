//! Every vector of `shared/docs/threespace-test-vectors.json` (vendored as
//! `tests/data/threespace-test-vectors.json`; bytes produced and parsed by
//! the vendor's own library) reproduced byte for byte by the codec, and decoded back.

use imupose_threespace::codec::{
    CommandPacket, CommandParser, Decoder, DecoderConfig, DeviceClass, Expect, Framing,
    HeaderFields, Item, MiniHeader, ReplyKind, ResponseHeader, StreamSlots, cmd, encode_mini_reply,
    encode_reply, request,
};
use std::collections::BTreeMap;

struct Vector {
    hex: String,
    direction: String,
}

fn vectors() -> BTreeMap<String, Vector> {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/threespace-test-vectors.json"
    );
    let text = std::fs::read_to_string(path).expect("read test vectors");
    let v: serde_json::Value = serde_json::from_str(&text).expect("vectors json");
    v.as_array()
        .expect("array")
        .iter()
        .map(|e| {
            (
                e["name"].as_str().unwrap().to_string(),
                Vector {
                    hex: e["hex"].as_str().unwrap().to_string(),
                    direction: e["direction"].as_str().unwrap().to_string(),
                },
            )
        })
        .collect()
}

fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

fn unhex(s: &str) -> Vec<u8> {
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
        .collect()
}

fn gyro_accel_quat() -> (StreamSlots, Vec<u8>) {
    let slots = StreamSlots::from_cmds(&[
        cmd::GET_CORRECTED_GYRO,
        cmd::GET_CORRECTED_ACCEL,
        cmd::GET_TARED_QUATERNION,
    ])
    .unwrap();
    let mut p = Vec::new();
    imupose_threespace::codec::be::put_f32s(
        &mut p,
        &[0.125, -0.25, 1.5, 0.0, 0.0, -1.0, 0.5, -0.5, 0.5, 0.5],
    );
    (slots, p)
}

fn quat() -> Vec<u8> {
    let mut p = Vec::new();
    imupose_threespace::codec::be::put_f32s(&mut p, &[0.5, -0.5, 0.5, 0.5]);
    p
}

/// The host → sensor vectors, built from their meaning.
fn host_packet(name: &str) -> Option<CommandPacket> {
    use Framing::*;
    let slots = gyro_accel_quat().0;
    let p = match name {
        "get_tared_quat_wired_f7" => request::simple(Plain, cmd::GET_TARED_QUATERNION),
        "get_tared_quat_wired_f9" => request::simple(Header, cmd::GET_TARED_QUATERNION),
        "get_tared_quat_wireless_lid0_fa" => request::simple(WirelessHeader(0), 0x00),
        "get_tared_quat_wireless_lid0_f8" => request::simple(WirelessMini(0), 0x00),
        "get_tared_quat_wireless_lid3_fa" => request::simple(WirelessHeader(3), 0x00),
        "get_tared_quat_wireless_lid3_f8" => request::simple(WirelessMini(3), 0x00),
        "set_streaming_slots_gyro_accel_quat_f9" => request::set_streaming_slots(Header, &slots),
        "set_streaming_slots_gyro_accel_quat_f7" => request::set_streaming_slots(Plain, &slots),
        "set_streaming_slots_gyro_accel_quat_lid3_fa" => {
            request::set_streaming_slots(WirelessHeader(3), &slots)
        }
        "set_streaming_timing_5000us_f9" => {
            request::set_streaming_timing(Header, 5000, u32::MAX, 0)
        }
        "set_streaming_timing_5000us_f7" => request::set_streaming_timing(Plain, 5000, u32::MAX, 0),
        "start_streaming_f9" => request::simple(Header, cmd::START_STREAMING),
        "start_streaming_f7" => request::simple(Plain, cmd::START_STREAMING),
        "start_streaming_lid3_fa" => request::simple(WirelessHeader(3), cmd::START_STREAMING),
        "stop_streaming_f7" => request::simple(Plain, cmd::STOP_STREAMING),
        "stop_streaming_f9" => request::simple(Header, cmd::STOP_STREAMING),
        "stop_streaming_lid3_f8" => request::simple(WirelessMini(3), cmd::STOP_STREAMING),
        "set_wired_response_header_0x47_f7" => {
            request::set_wired_header(Plain, HeaderFields::VENDOR_WIRED)
        }
        "set_wired_response_header_0x57_f7" => {
            request::set_wired_header(Plain, HeaderFields::VENDOR_WIRELESS)
        }
        "set_wireless_response_header_0x57_f7" => {
            request::set_wireless_header(Plain, HeaderFields::VENDOR_WIRELESS)
        }
        "get_wired_response_header_f7" => request::simple(Plain, cmd::GET_WIRED_HEADER),
        "get_serial_number_f7" => request::simple(Plain, cmd::GET_SERIAL_NUMBER),
        "get_serial_number_f9" => request::simple(Header, cmd::GET_SERIAL_NUMBER),
        "get_serial_number_lid3_fa" => request::simple(WirelessHeader(3), cmd::GET_SERIAL_NUMBER),
        "get_firmware_version_f7" => request::simple(Plain, cmd::GET_FIRMWARE_VERSION),
        "get_hardware_version_f7" => request::simple(Plain, cmd::GET_HARDWARE_VERSION),
        "tare_current_f9" => request::simple(Header, cmd::TARE_CURRENT),
        "update_timestamp_0_f9" => request::set_timestamp(Header, 0),
        "dongle_get_serial_at_lid3_f7" => request::get_serial_at_lid(Plain, 3),
        "dongle_set_serial_at_lid3_f7" => request::set_serial_at_lid(Plain, 3, 0x1000_BBBB),
        "dongle_autoflush_on_f9" => request::set_auto_flush(Header, true),
        _ => return None,
    };
    Some(p)
}

/// The sensor → host vectors, built from their meaning.
fn sensor_bytes(name: &str) -> Option<Vec<u8>> {
    let mut out = Vec::new();
    let (_, gaq) = gyro_accel_quat();
    let hdr = |status, ts, echo, lid| ResponseHeader {
        status,
        timestamp_us: ts,
        echo,
        logical_id: lid,
        ..Default::default()
    };
    match name {
        "resp_tared_quat_wired_hdr47" => encode_reply(
            HeaderFields::VENDOR_WIRED,
            &hdr(0, 1_000_000, 0x00, 0),
            &quat(),
            &mut out,
        )
        .unwrap(),
        "resp_tared_quat_wired_noheader" => out = quat(),
        "stream_frame_wired_hdr47_gyro_accel_quat" => encode_reply(
            HeaderFields::VENDOR_WIRED,
            &hdr(0, 2_500_000, cmd::STREAM_ECHO, 0),
            &gaq,
            &mut out,
        )
        .unwrap(),
        "stream_frame_wired_noheader_gyro_accel_quat" => {
            encode_reply(HeaderFields::NONE, &hdr(0, 0, 0, 0), &gaq, &mut out).unwrap()
        }
        "resp_serial_wired_hdr47" => encode_reply(
            HeaderFields::VENDOR_WIRED,
            &hdr(0, 42, cmd::GET_SERIAL_NUMBER, 0),
            &0x1234_5678u32.to_be_bytes(),
            &mut out,
        )
        .unwrap(),
        "resp_failure_wired_hdr47" => {
            encode_reply(HeaderFields::VENDOR_WIRED, &hdr(1, 43, 0, 0), &[], &mut out).unwrap()
        }
        "resp_tared_quat_wireless_lid3_hdr57" => encode_reply(
            HeaderFields::VENDOR_WIRELESS,
            &hdr(0, 3_000_000, 0x00, 3),
            &quat(),
            &mut out,
        )
        .unwrap(),
        "resp_serial_lid3_f8" => {
            encode_mini_reply(3, Some(&0x1000_BBBBu32.to_be_bytes()), 0, &mut out).unwrap()
        }
        "stream_frame_wireless_lid3_hdr57" => encode_reply(
            HeaderFields::VENDOR_WIRELESS,
            &hdr(0, 4_000_000, cmd::STREAM_ECHO, 3),
            &gaq,
            &mut out,
        )
        .unwrap(),
        _ => return None,
    }
    Some(out)
}

#[test]
fn all_forty_vectors_are_reproduced_byte_for_byte() {
    let v = vectors();
    assert_eq!(v.len(), 40, "the vector file has 40 vectors");
    let mut checked = 0;
    for (name, vec) in &v {
        let built = match vec.direction.as_str() {
            "host_to_sensor" => host_packet(name).map(|p| p.as_bytes().to_vec()),
            "sensor_to_host" => sensor_bytes(name),
            d => panic!("unknown direction {d}"),
        };
        let built =
            built.unwrap_or_else(|| panic!("vector {name} has no construction in this test"));
        assert_eq!(hex(&built), vec.hex, "vector {name}");
        checked += 1;
    }
    assert_eq!(checked, 40);
}

#[test]
fn host_vectors_parse_back_with_the_sensor_side_parser() {
    for (name, vec) in vectors()
        .iter()
        .filter(|(_, v)| v.direction == "host_to_sensor")
    {
        let bytes = unhex(&vec.hex);
        let expected = host_packet(name).unwrap();
        // Dongle commands use the dongle table directly, relayed ones the WL table.
        let mut parser = CommandParser::new(DeviceClass::Dongle, DeviceClass::Wl);
        if !name.starts_with("dongle") && !name.contains("wireless_response") {
            parser = CommandParser::new(DeviceClass::Usb, DeviceClass::Wl);
        }
        let mut got = Vec::new();
        parser.feed(&bytes, |c| got.push(c));
        assert_eq!(got.len(), 1, "vector {name}: one command");
        let c = got[0];
        assert!(c.known, "{name}");
        assert_eq!(c.framing, expected.framing(), "{name}");
        assert_eq!(c.cmd, expected.cmd(), "{name}");
        let re = CommandPacket::new(c.framing, c.cmd, c.args()).unwrap();
        assert_eq!(re.as_bytes(), &bytes[..], "{name}");
    }
}

fn decode_all(config: DecoderConfig, expects: &[Expect], bytes: &[u8]) -> Vec<Item> {
    let mut d = Decoder::new(config);
    for e in expects {
        d.expect(*e).unwrap();
    }
    let mut items = Vec::new();
    d.feed(bytes, |i| items.push(i));
    assert_eq!(d.stats().skipped_bytes, 0);
    assert_eq!(d.buffered(), 0);
    items
}

#[test]
fn sensor_vectors_decode_to_their_meaning() {
    let v = vectors();
    let b = |n: &str| unhex(&v[n].hex);
    let cfg = |h: HeaderFields, s: Option<u8>| DecoderConfig {
        header: h,
        stream_payload_len: s,
        strict_replies: true,
    };
    let f32s = |p: &[u8]| -> Vec<f32> {
        p.chunks(4)
            .map(|c| f32::from_be_bytes(c.try_into().unwrap()))
            .collect()
    };

    let items = decode_all(
        cfg(HeaderFields::VENDOR_WIRED, None),
        &[],
        &b("resp_tared_quat_wired_hdr47"),
    );
    let Item::Reply(r) = items[0] else {
        panic!("reply expected")
    };
    assert_eq!(
        (r.kind, r.cmd, r.header.timestamp_us(), r.header.length()),
        (ReplyKind::Header, Some(0), Some(1_000_000), Some(16))
    );
    assert!(r.is_success());
    assert_eq!(f32s(&r.payload), [0.5, -0.5, 0.5, 0.5]);

    let items = decode_all(
        cfg(HeaderFields::NONE, None),
        &[Expect::Plain { cmd: 0, len: 16 }],
        &b("resp_tared_quat_wired_noheader"),
    );
    let Item::Reply(r) = items[0] else { panic!() };
    assert_eq!(r.kind, ReplyKind::Plain);
    assert_eq!(f32s(&r.payload), [0.5, -0.5, 0.5, 0.5]);

    let items = decode_all(
        cfg(HeaderFields::VENDOR_WIRED, Some(40)),
        &[],
        &b("stream_frame_wired_hdr47_gyro_accel_quat"),
    );
    let Item::Frame(f) = items[0] else { panic!() };
    assert_eq!(f.timestamp_us(), Some(2_500_000));
    assert_eq!(
        f.payload.f32s().collect::<Vec<_>>(),
        [0.125, -0.25, 1.5, 0.0, 0.0, -1.0, 0.5, -0.5, 0.5, 0.5]
    );
    let (slots, _) = gyro_accel_quat();
    assert_eq!(slots.payload_len(DeviceClass::Usb), Some(40));
    let parts = slots.split(DeviceClass::Usb, &f.payload).unwrap();
    assert_eq!(
        parts.iter().map(|(c, p)| (*c, p.len())).collect::<Vec<_>>(),
        [(0x26, 12), (0x27, 12), (0x00, 16)]
    );

    let items = decode_all(
        cfg(HeaderFields::NONE, Some(40)),
        &[],
        &b("stream_frame_wired_noheader_gyro_accel_quat"),
    );
    let Item::Frame(f) = items[0] else { panic!() };
    assert_eq!(f.payload.f32s().nth(2), Some(1.5));

    let items = decode_all(
        cfg(HeaderFields::VENDOR_WIRED, None),
        &[],
        &b("resp_serial_wired_hdr47"),
    );
    let Item::Reply(r) = items[0] else { panic!() };
    assert_eq!(
        (r.cmd, &r.payload[..]),
        (Some(0xED), &0x1234_5678u32.to_be_bytes()[..])
    );

    let items = decode_all(
        cfg(HeaderFields::VENDOR_WIRED, None),
        &[],
        &b("resp_failure_wired_hdr47"),
    );
    let Item::Reply(r) = items[0] else { panic!() };
    assert!(!r.is_success());
    assert_eq!((r.header.timestamp_us(), r.payload.len()), (Some(43), 0));

    let items = decode_all(
        cfg(HeaderFields::VENDOR_WIRELESS, None),
        &[],
        &b("resp_tared_quat_wireless_lid3_hdr57"),
    );
    let Item::Reply(r) = items[0] else { panic!() };
    assert_eq!(
        (r.logical_id(), r.header.timestamp_us()),
        (Some(3), Some(3_000_000))
    );

    let items = decode_all(
        cfg(HeaderFields::VENDOR_WIRELESS, None),
        &[Expect::Mini { cmd: 0xED, lid: 3 }],
        &b("resp_serial_lid3_f8"),
    );
    let Item::Reply(r) = items[0] else { panic!() };
    assert_eq!(
        r.mini,
        Some(MiniHeader {
            status: 0,
            logical_id: 3,
            length: Some(4)
        })
    );
    assert_eq!(&r.payload[..], &0x1000_BBBBu32.to_be_bytes());

    let items = decode_all(
        cfg(HeaderFields::VENDOR_WIRELESS, Some(40)),
        &[],
        &b("stream_frame_wireless_lid3_hdr57"),
    );
    let Item::Frame(f) = items[0] else { panic!() };
    assert_eq!(
        (f.logical_id(), f.timestamp_us()),
        (Some(3), Some(4_000_000))
    );
}

#[test]
fn f8_failure_reply_is_two_bytes() {
    let mut out = Vec::new();
    encode_mini_reply(3, None, 1, &mut out).unwrap();
    assert_eq!(out, [1, 3]);
    let mut d = Decoder::new(DecoderConfig {
        header: HeaderFields::NONE,
        stream_payload_len: None,
        strict_replies: true,
    });
    d.expect(Expect::Mini { cmd: 0x56, lid: 3 }).unwrap();
    let mut items = Vec::new();
    d.feed(&out, |i| items.push(i));
    let Item::Reply(r) = items[0] else { panic!() };
    assert!(!r.is_success());
    assert_eq!(d.pending(), 0);
}

/// The driver's 3-slot frame (0x25 all corrected, 0x26 corrected gyro, 0x27 corrected
/// accelerometer: 60 bytes), wired with header 0x4F and wireless with 0x5F (logical id 2).
/// The bytes were written out independently of the codec (Python's `struct.pack('>15f')`,
/// the checksum as the byte sum mod 256 = 0x4E): gyro (0.125, −0.25, 1.5) rad/s,
/// accelerometer (0, 0.5, −1) g, compass (0.25, 0, −0.4375) G, timestamp 0x01020304 µs.
#[test]
fn the_drivers_three_slot_frame_decodes_wired_and_wireless() {
    const WIRED: &str = "0001020304ff4e3c3e000000be8000003fc00000000000003f000000bf8000003e80000000000000bee000003e000000be8000003fc00000000000003f000000bf800000";
    const WIRELESS: &str = "0001020304ff4e023c3e000000be8000003fc00000000000003f000000bf8000003e80000000000000bee000003e000000be8000003fc00000000000003f000000bf800000";
    let slots = StreamSlots::from_cmds(&[
        cmd::GET_ALL_CORRECTED,
        cmd::GET_CORRECTED_GYRO,
        cmd::GET_CORRECTED_ACCEL,
    ])
    .unwrap();
    let (g, a, m) = (
        [0.125f32, -0.25, 1.5],
        [0.0f32, 0.5, -1.0],
        [0.25f32, 0.0, -0.4375],
    );
    for (fields, text, class, lid) in [
        (HeaderFields::ROBUST_WIRED, WIRED, DeviceClass::Usb, None),
        (
            HeaderFields::ROBUST_WIRELESS,
            WIRELESS,
            DeviceClass::Wl,
            Some(2u8),
        ),
    ] {
        let bytes = unhex(text);
        assert_eq!(slots.payload_len(class), Some(60));
        // The encoder writes the same bytes.
        let mut payload = Vec::new();
        imupose_threespace::codec::be::put_f32s(&mut payload, &[g, a, m, g, a].concat());
        let h = ResponseHeader {
            timestamp_us: 0x0102_0304,
            echo: 0xFF,
            logical_id: lid.unwrap_or(0),
            ..Default::default()
        };
        let mut out = Vec::new();
        encode_reply(fields, &h, &payload, &mut out).unwrap();
        assert_eq!(hex(&out), text, "{fields:?}");
        // Decoded with the length known (60) and unknown (the header's length field).
        for len in [Some(60), None] {
            let items = decode_all(
                DecoderConfig {
                    header: fields,
                    stream_payload_len: len,
                    strict_replies: true,
                },
                &[],
                &bytes,
            );
            assert_eq!(items.len(), 1, "{fields:?} {len:?}: {items:?}");
            let Item::Frame(f) = &items[0] else {
                panic!("{items:?}")
            };
            assert_eq!(f.timestamp_us(), Some(0x0102_0304));
            assert_eq!(f.logical_id(), lid);
            assert!(f.header.is_success());
            let parts = slots.split(class, f.payload.as_slice()).unwrap();
            assert_eq!(
                parts.iter().map(|p| (p.0, p.1.len())).collect::<Vec<_>>(),
                [(0x25, 36), (0x26, 12), (0x27, 12)]
            );
            let f32s = |b: &[u8]| -> Vec<f32> {
                b.chunks_exact(4)
                    .map(|c| f32::from_be_bytes(c.try_into().unwrap()))
                    .collect()
            };
            assert_eq!(f32s(parts[0].1), [g, a, m].concat());
            assert_eq!(f32s(parts[1].1), g);
            assert_eq!(f32s(parts[2].1), a);
        }
        // A decoder expecting the 2-slot frame (24 bytes) does not take it: it skips the
        // bytes as misaligned.
        let mut d = Decoder::new(DecoderConfig {
            header: fields,
            stream_payload_len: Some(24),
            strict_replies: true,
        });
        let mut frames = 0;
        d.feed(&bytes, |i| {
            frames += usize::from(matches!(i, Item::Frame(_)))
        });
        assert_eq!(frames, 0);
        assert!(d.stats().skipped_bytes > 0);
    }
}
