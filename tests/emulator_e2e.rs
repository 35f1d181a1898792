//! `imupose emulate` end to end: the built binary behind its pty link, spoken to with the
//! project's own codec (vendor-style connect sequence, 200 Hz streaming, recording
//! playback, unplug/replug, SIGTERM, bad arguments).

use imupose_e2e::pty::{EmulatorProcess, read_sent_log};
use imupose_testkit::imupose_bin;
use imupose_testkit::temp_dir;
use imupose_threespace::codec::{
    Decoder, DecoderConfig, Expect, Framing, HeaderFields, Item, StreamSlots, cmd, request,
};
use imupose_threespace::emulator::pty::PtyClient;
use std::path::Path;
use std::time::{Duration, Instant};

/// The vendor's open sequence (F7, no header), checking each answer; then the robust
/// header 0x4F.
fn connect(c: &mut PtyClient, dev_type: &str) -> u32 {
    c.send(request::simple(Framing::Plain, cmd::STOP_STREAMING).as_bytes())
        .unwrap();
    assert!(
        c.read_for(Duration::from_millis(30)).unwrap().is_empty(),
        "F7 stop: no reply"
    );
    let mut dec = Decoder::new(DecoderConfig {
        header: HeaderFields::NONE,
        stream_payload_len: None,
        strict_replies: true,
    });
    let asks = [
        (cmd::GET_FIRMWARE_VERSION, 12u8),
        (cmd::GET_HARDWARE_VERSION, 32),
        (cmd::GET_SERIAL_NUMBER, 4),
        (cmd::GET_WIRED_HEADER, 4),
    ];
    for (command, len) in asks {
        c.send(request::simple(Framing::Plain, command).as_bytes())
            .unwrap();
        dec.expect(Expect::Plain { cmd: command, len }).unwrap();
    }
    let bytes = c.read_at_least(52, Duration::from_secs(3)).unwrap();
    let mut replies = Vec::new();
    dec.feed(&bytes, |i| {
        if let Item::Reply(r) = i {
            replies.push(r.payload.to_vec())
        }
    });
    assert_eq!(replies.len(), 4, "four F7 replies");
    assert_eq!(&replies[0][..9], b"21Jun2014", "firmware date");
    assert_eq!(
        std::str::from_utf8(&replies[1][4..24]).unwrap().trim(),
        dev_type
    );
    let serial = u32::from_be_bytes(replies[2][..4].try_into().unwrap());
    assert_eq!(replies[3], [0, 0, 0, 0], "factory header bitfield 0");
    c.send(request::set_wired_header(Framing::Plain, HeaderFields::ROBUST_WIRED).as_bytes())
        .unwrap();
    c.send(request::simple(Framing::Plain, cmd::GET_WIRED_HEADER).as_bytes())
        .unwrap();
    assert_eq!(
        c.read_at_least(4, Duration::from_secs(2)).unwrap(),
        [0, 0, 0, 0x4F]
    );
    serial
}

/// Sets gyro+accel slots, 5 ms timing, axis directions 0x01, and starts streaming (F9);
/// checks the four F9 replies.
fn start_streaming(c: &mut PtyClient, dec: &mut Decoder) {
    let slots =
        StreamSlots::from_cmds(&[cmd::GET_CORRECTED_GYRO, cmd::GET_CORRECTED_ACCEL]).unwrap();
    c.send(request::set_axis_directions(Framing::Header, 0x01).as_bytes())
        .unwrap();
    c.send(request::set_streaming_slots(Framing::Header, &slots).as_bytes())
        .unwrap();
    c.send(request::set_streaming_timing(Framing::Header, 5000, u32::MAX, 0).as_bytes())
        .unwrap();
    c.send(request::simple(Framing::Header, cmd::START_STREAMING).as_bytes())
        .unwrap();
    let bytes = c.read_at_least(32, Duration::from_secs(2)).unwrap();
    let mut echoes = Vec::new();
    dec.feed(&bytes, |i| {
        if let Item::Reply(r) = i {
            assert!(r.is_success());
            echoes.push(r.cmd.unwrap());
        }
    });
    assert_eq!(echoes, [0x74, 0x50, 0x52, 0x55]);
}

fn frames(dec: &mut Decoder, bytes: &[u8]) -> Vec<(u32, Vec<f32>)> {
    let mut out = Vec::new();
    dec.feed(bytes, |i| {
        if let Item::Frame(f) = i {
            out.push((f.timestamp_us().unwrap(), f.payload.f32s().collect()));
        }
    });
    out
}

fn robust() -> Decoder {
    Decoder::new(DecoderConfig {
        header: HeaderFields::ROBUST_WIRED,
        stream_payload_len: Some(24),
        strict_replies: true,
    })
}

#[test]
fn wired_emulator_streams_200_hz_to_the_codec() {
    let dir = temp_dir("emu-wired");
    let link = dir.join("imu");
    let emu = EmulatorProcess::spawn(
        &link,
        &[
            "--sensors",
            "thigh",
            "--sent-log",
            dir.join("sent.csv").to_str().unwrap(),
        ],
    )
    .unwrap();
    let mut c = PtyClient::open(&link).unwrap();
    assert_eq!(connect(&mut c, "USB"), 0x1000_0A02, "thigh's serial");
    let mut dec = robust();
    start_streaming(&mut c, &mut dec);
    let got = frames(&mut dec, &c.read_for(Duration::from_secs(1)).unwrap());
    c.send(request::simple(Framing::Plain, cmd::STOP_STREAMING).as_bytes())
        .unwrap();
    let _ = c.read_for(Duration::from_millis(50)).unwrap();
    assert!(
        (170..=230).contains(&got.len()),
        "≈200 frames in 1 s: {}",
        got.len()
    );
    for w in got.windows(2) {
        assert_eq!(
            w[1].0.wrapping_sub(w[0].0),
            5000,
            "monotonic, 5000 µs apart"
        );
    }
    assert_eq!(dec.stats().checksum_errors + dec.stats().framing_errors, 0);
    // Plausible data: |accel| ≈ 1 g for a squatting thigh (plus small dynamics).
    for (_, v) in &got {
        let a = (v[3] * v[3] + v[4] * v[4] + v[5] * v[5]).sqrt();
        assert!((0.8..1.2).contains(&a), "|accel| = {a} g");
    }
    let status = emu.terminate().unwrap();
    assert!(status.success(), "{status}");
    assert!(
        std::fs::symlink_metadata(&link).is_err(),
        "SIGTERM removes the link"
    );
    // The sent-log has every decoded frame, bit for bit.
    let sent = read_sent_log(&dir.join("sent.csv")).unwrap();
    for (ts, v) in &got {
        let s = sent
            .iter()
            .find(|s| s.timestamp_us == *ts)
            .expect("frame in the sent-log");
        assert_eq!(s.gyro.unwrap().to_vec(), v[..3].to_vec());
        assert_eq!(s.accel_g.unwrap().to_vec(), v[3..].to_vec());
        assert_eq!(
            (s.sensor.as_str(), s.lid, s.dropped, s.corrupted),
            ("thigh", None, false, false)
        );
    }
}

#[test]
fn recording_rows_are_played_in_g() {
    let dir = temp_dir("emu-rec");
    let csv = dir.join("rec.csv");
    let mut text = String::from(
        "# constant sample\ntime_s,sensor,gyro_x,gyro_y,gyro_z,accel_x,accel_y,accel_z\n",
    );
    for k in 0..100 {
        let t = k as f64 * 0.01;
        text += &format!(
            "{t:.6},tibia,0.5,-0.25,0.125,0.0,4.903325,9.80665\n{t:.6},thigh,0,0,0,9.80665,0,0\n{t:.6},back,0,0,0,9.80665,0,0\n"
        );
    }
    std::fs::write(&csv, text).unwrap();
    let link = dir.join("imu");
    let emu = EmulatorProcess::spawn(&link, &["--recording", csv.to_str().unwrap()]).unwrap();
    let mut c = PtyClient::open(&link).unwrap();
    connect(&mut c, "USB");
    c.send(request::set_axis_directions(Framing::Plain, 0x01).as_bytes())
        .unwrap();
    c.send(request::simple(Framing::Plain, cmd::GET_ALL_CORRECTED).as_bytes())
        .unwrap();
    let b = c.read_at_least(36, Duration::from_secs(2)).unwrap();
    let v: Vec<f32> = b
        .chunks_exact(4)
        .map(|x| f32::from_be_bytes(x.try_into().unwrap()))
        .collect();
    assert_eq!(
        &v[..6],
        &[0.5, -0.25, 0.125, 0.0, 0.5, 1.0],
        "tibia's rows, accel in g"
    );
    emu.terminate().unwrap();
}

fn wait_for(cond: impl Fn() -> bool, what: &str) {
    let t0 = Instant::now();
    while !cond() {
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "timed out waiting for {what}"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

#[test]
fn disconnect_and_reconnect_flags_replug_the_device() {
    let dir = temp_dir("emu-replug");
    let link = dir.join("imu");
    let emu = EmulatorProcess::spawn(
        &link,
        // Plugged for 2.5 s at a time: room for a loaded test machine to connect and read
        // before the next unplug.
        &["--disconnect-after", "2.5", "--reconnect-after", "0.5"],
    )
    .unwrap();
    let exists = |p: &Path| std::fs::symlink_metadata(p).is_ok();
    let mut c = PtyClient::open(&link).unwrap();
    connect(&mut c, "USB");
    let mut dec = robust();
    start_streaming(&mut c, &mut dec);
    let mut n = 0;
    let err = loop {
        match c.read_for(Duration::from_millis(20)) {
            Ok(b) => n += frames(&mut dec, &b).len(),
            Err(e) => break e,
        }
    };
    assert_eq!(err.kind(), std::io::ErrorKind::BrokenPipe, "{err}");
    assert!(n > 20, "streamed before the unplug: {n}");
    assert!(!exists(&link), "link removed while unplugged");
    drop(c);
    wait_for(|| exists(&link), "the link to come back");
    let mut c = PtyClient::open(&link).unwrap();
    connect(&mut c, "USB"); // checks the header is back to 0: power-cycled
    let mut dec = robust();
    start_streaming(&mut c, &mut dec);
    let got = frames(&mut dec, &c.read_for(Duration::from_millis(300)).unwrap());
    assert!(
        got.len() > 30,
        "streams again after the replug: {}",
        got.len()
    );
    emu.terminate().unwrap();
}

#[test]
fn dongle_emulator_relays_to_three_lids() {
    let dir = temp_dir("emu-dongle");
    let link = dir.join("dng");
    let emu = EmulatorProcess::spawn(
        &link,
        &[
            "--dongle",
            "--sensors",
            "tibia,thigh,back",
            "--clock-drift-ppm",
            "80,-80,0",
        ],
    )
    .unwrap();
    let mut c = PtyClient::open(&link).unwrap();
    connect(&mut c, "DNG");
    c.send(request::set_wireless_header(Framing::Plain, HeaderFields::ROBUST_WIRELESS).as_bytes())
        .unwrap();
    c.send(request::set_wired_header(Framing::Plain, HeaderFields::ROBUST_WIRELESS).as_bytes())
        .unwrap();
    let mut dec = Decoder::new(DecoderConfig {
        header: HeaderFields::ROBUST_WIRELESS,
        stream_payload_len: Some(24),
        strict_replies: true,
    });
    let slots =
        StreamSlots::from_cmds(&[cmd::GET_CORRECTED_GYRO, cmd::GET_CORRECTED_ACCEL]).unwrap();
    for lid in 0..3 {
        c.send(request::simple(Framing::WirelessHeader(lid), cmd::GET_SERIAL_NUMBER).as_bytes())
            .unwrap();
        c.send(request::set_streaming_slots(Framing::WirelessHeader(lid), &slots).as_bytes())
            .unwrap();
        c.send(
            request::set_streaming_timing(Framing::WirelessHeader(lid), 10_000, u32::MAX, 0)
                .as_bytes(),
        )
        .unwrap();
        c.send(request::simple(Framing::WirelessHeader(lid), cmd::START_STREAMING).as_bytes())
            .unwrap();
    }
    c.send(request::set_auto_flush(Framing::Header, true).as_bytes())
        .unwrap();
    let bytes = c.read_for(Duration::from_millis(1000)).unwrap();
    let mut serials = Vec::new();
    let mut per_lid = [Vec::new(), Vec::new(), Vec::new()];
    dec.feed(&bytes, |i| match i {
        Item::Reply(r) if r.cmd == Some(cmd::GET_SERIAL_NUMBER) => {
            serials.push((r.logical_id().unwrap(), r.payload.to_vec()))
        }
        Item::Frame(f) => per_lid[f.logical_id().unwrap() as usize].push(f.timestamp_us().unwrap()),
        _ => {}
    });
    assert_eq!(serials.len(), 3);
    for (lid, s) in serials {
        assert_eq!(
            u32::from_be_bytes(s[..4].try_into().unwrap()),
            0x1000_0A01 + u32::from(lid)
        );
    }
    for (lid, ts) in per_lid.iter().enumerate() {
        assert!(
            (70..=110).contains(&ts.len()),
            "lid {lid}: {} frames at 100 Hz",
            ts.len()
        );
        assert!(
            ts.windows(2).all(|w| w[1].wrapping_sub(w[0]) == 10_000),
            "lid {lid}: 10 ms grid"
        );
    }
    assert_eq!(dec.stats().skipped_bytes, 0);
    emu.terminate().unwrap();
}

#[test]
fn bad_arguments_give_a_one_line_error() {
    let dir = temp_dir("emu-bad");
    for (args, needle) in [
        (vec!["--sensors", "knee"], "unknown sensor 'knee'"),
        (vec!["--corrupt-rate", "2"], "--corrupt-rate"),
        (
            vec!["--recording", "/nonexistent/rec.csv"],
            "/nonexistent/rec.csv",
        ),
        (vec!["--clock-drift-ppm", "1,2"], "--clock-drift-ppm"),
        (vec!["--mute", "thigh:1"], "'thigh' is not emulated"),
        (vec!["--mute", "tibia:x"], "not a number"),
        (vec!["--mute", "tibia"], "SENSOR:AFTER_S"),
    ] {
        let out = std::process::Command::new(imupose_bin())
            .args(["emulate", "--link"])
            .arg(dir.join("x"))
            .args(&args)
            .output()
            .unwrap();
        assert!(!out.status.success(), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(err.trim().lines().count(), 1, "{err}");
        assert!(err.contains(needle), "{args:?}: {err}");
        assert!(!err.contains("panicked"));
    }
    // A link path that is a regular file, or in a missing directory.
    let file = dir.join("occupied");
    std::fs::write(&file, "keep me").unwrap();
    for (link, needle) in [
        (file.clone(), "not a symbolic link"),
        (dir.join("no/such/dir/imu"), "does not exist"),
    ] {
        let out = std::process::Command::new(imupose_bin())
            .args(["emulate", "--link"])
            .arg(&link)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && err.contains(needle) && err.trim().lines().count() == 1,
            "{err}"
        );
    }
    assert_eq!(
        std::fs::read_to_string(&file).unwrap(),
        "keep me",
        "a regular file is never replaced"
    );
    // A bad recording row names file and line.
    let csv = dir.join("bad.csv");
    std::fs::write(
        &csv,
        "time_s,sensor,gyro_x,gyro_y,gyro_z,accel_x,accel_y,accel_z\n0,tibia,1,2,x,0,0,9.8\n",
    )
    .unwrap();
    let out = std::process::Command::new(imupose_bin())
        .args(["emulate", "--link"])
        .arg(dir.join("y"))
        .arg("--recording")
        .arg(&csv)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("bad.csv:2") && err.contains("gyro_z"),
        "{err}"
    );
}

#[test]
fn a_muted_sensor_goes_silent_then_resumes() {
    let dir = temp_dir("emu-mute");
    let link = dir.join("dng");
    let log = dir.join("sent.csv");
    let emu = EmulatorProcess::spawn(
        &link,
        &[
            "--dongle",
            "--sensors",
            "tibia,thigh",
            "--mute",
            "thigh:0.6:0.5",
            "--sent-log",
            log.to_str().unwrap(),
        ],
    )
    .unwrap();
    let t_start = Instant::now();
    let mut c = PtyClient::open(&link).unwrap();
    c.send(request::set_wireless_header(Framing::Plain, HeaderFields::ROBUST_WIRELESS).as_bytes())
        .unwrap();
    c.send(request::set_auto_flush(Framing::Plain, true).as_bytes())
        .unwrap();
    let slots =
        StreamSlots::from_cmds(&[cmd::GET_CORRECTED_GYRO, cmd::GET_CORRECTED_ACCEL]).unwrap();
    for lid in 0..2 {
        c.send(request::set_streaming_slots(Framing::WirelessHeader(lid), &slots).as_bytes())
            .unwrap();
        c.send(
            request::set_streaming_timing(Framing::WirelessHeader(lid), 10_000, u32::MAX, 0)
                .as_bytes(),
        )
        .unwrap();
        c.send(request::simple(Framing::WirelessHeader(lid), cmd::START_STREAMING).as_bytes())
            .unwrap();
    }
    let mut dec = Decoder::new(DecoderConfig {
        header: HeaderFields::ROBUST_WIRELESS,
        stream_payload_len: Some(24),
        strict_replies: true,
    });
    // (arrival s since spawn, lid, timestamp)
    let mut seen = Vec::new();
    while t_start.elapsed() < Duration::from_millis(1600) {
        let b = c.read_for(Duration::from_millis(10)).unwrap();
        let at = t_start.elapsed().as_secs_f64();
        dec.feed(&b, |i| {
            if let Item::Frame(f) = i {
                seen.push((at, f.logical_id().unwrap(), f.timestamp_us().unwrap()));
            }
        });
    }
    emu.terminate().unwrap();
    let thigh: Vec<_> = seen.iter().filter(|s| s.1 == 1).collect();
    let tibia = seen.iter().filter(|s| s.1 == 0).count();
    let gap = thigh
        .windows(2)
        .map(|w| w[1].2.wrapping_sub(w[0].2))
        .max()
        .unwrap();
    assert!(
        (400_000..=600_000).contains(&gap),
        "a ~0.5 s hole in thigh's timestamps: {gap} µs"
    );
    assert!(
        thigh
            .windows(2)
            .all(|w| w[1].2.wrapping_sub(w[0].2) % 10_000 == 0),
        "same grid after the mute"
    );
    assert!(
        tibia > thigh.len() + 30,
        "tibia goes on: {tibia} vs {}",
        thigh.len()
    );
    let sent = read_sent_log(&log).unwrap();
    let muted = sent
        .iter()
        .filter(|s| s.sensor == "thigh" && s.dropped)
        .count();
    assert!(
        (40..=60).contains(&muted),
        "{muted} thigh frames lost while muted"
    );
}

/// `--timestamps sample`: each frame is one recording row, stamped with the sensor clock at
/// that row's own (irregular) time; asked for 200 Hz, it delivers the rows' ~90 Hz.
/// `--clock-reset` makes the timestamps jump back while streaming goes on; `--burst`
/// delivers them in bursts.
#[test]
fn sample_stamps_bursts_and_a_clock_reset() {
    let dir = temp_dir("emu-sample");
    let csv = dir.join("rec.csv");
    // Rows at irregular 9–13 ms steps (a sensor at ~90 Hz), tibia only.
    let mut text = String::from("time_s,sensor,gyro_x,gyro_y,gyro_z,accel_x,accel_y,accel_z\n");
    let mut t = 0.0f64;
    let mut times = Vec::new();
    for k in 0..400 {
        t += 0.009 + 0.004 * ((k * 7919 % 13) as f64 / 12.0);
        times.push(t);
        text += &format!(
            "{t:.6},tibia,{:.6},0,0,0,0,9.80665\n{t:.6},thigh,0,0,0,9.80665,0,0\n{t:.6},back,0,0,0,9.80665,0,0\n",
            k as f64 * 0.001
        );
    }
    std::fs::write(&csv, text).unwrap();
    let link = dir.join("imu");
    let log = dir.join("sent.csv");
    let emu = EmulatorProcess::spawn(
        &link,
        &[
            "--recording",
            csv.to_str().unwrap(),
            "--timestamps",
            "sample",
            "--burst",
            "3",
            "--clock-reset",
            "tibia:1.2:5000",
            "--clock-drift-ppm",
            "0",
            "--sent-log",
            log.to_str().unwrap(),
        ],
    )
    .unwrap();
    let mut c = PtyClient::open(&link).unwrap();
    connect(&mut c, "USB");
    let mut dec = robust();
    start_streaming(&mut c, &mut dec);
    let t0 = Instant::now();
    let mut got: Vec<(Instant, u32, Vec<f32>)> = Vec::new();
    while t0.elapsed() < Duration::from_millis(1800) {
        let b = c.read_for(Duration::from_millis(2)).unwrap();
        let at = Instant::now();
        for (ts, v) in frames(&mut dec, &b) {
            got.push((at, ts, v));
        }
    }
    emu.terminate().unwrap();
    let n = got.len() as f64 / 1.8;
    assert!(
        (70.0..=110.0).contains(&n),
        "{n} frames/s: the rows' rate, not 200 Hz"
    );
    // Each frame is a row: gyro x = row index / 1000, exactly (as f32).
    let rows: Vec<usize> = got
        .iter()
        .map(|(_, _, v)| (f64::from(v[0]) * 1000.0).round() as usize)
        .collect();
    for (g, r) in got.iter().zip(&rows) {
        assert_eq!(g.2[0], (*r as f64 * 0.001) as f32);
    }
    // Timestamp steps equal the rows' own time steps (µs, ±1 for rounding), except once, at
    // the clock reset, where the clock jumps to 5000 µs.
    let mut jumps = 0;
    for w in got.windows(2).zip(rows.windows(2)) {
        let ((a, b), (ra, rb)) = ((&w.0[0], &w.0[1]), (w.1[0], w.1[1]));
        let d = i64::from(b.1.wrapping_sub(a.1));
        let want = ((times[rb] - times[ra]) * 1e6).round() as i64;
        if (d - want).abs() > 1 {
            jumps += 1;
            assert!(
                b.1 < 20_000,
                "after the reset the clock reads ~5000 µs: {}",
                b.1
            );
        }
    }
    assert_eq!(jumps, 1, "one clock reset");
    // Bursts: several frames in one read, most reads no more than the burst (a reader the
    // loaded test machine did not schedule on time finds more waiting).
    let sizes: Vec<usize> = got.chunk_by(|a, b| a.0 == b.0).map(|c| c.len()).collect();
    let max_same = sizes.iter().copied().max().unwrap();
    let small = sizes.iter().filter(|&&n| n <= 3).count();
    assert!(max_same >= 2, "bursts: at most {max_same} frame per read");
    assert!(
        small as f64 >= 0.9 * sizes.len() as f64,
        "bursts of up to 3: only {small} of {} reads",
        sizes.len()
    );
    let sent = read_sent_log(&log).unwrap();
    assert!(sent.iter().all(|s| !s.corrupted));
    assert!(sent.len() >= got.len());
}
