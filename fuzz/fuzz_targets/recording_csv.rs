//! Fuzzes the raw-recording CSV reader (interfaces.md §2) and the embedded-session
//! extractor of recording headers. Any text must give a recording or an error, never a
//! panic; an accepted recording must hold only finite values, per-sensor non-decreasing
//! times, and survive a write/parse round trip with the same number of samples.
#![no_main]

use std::path::Path;

use imupose_formats::recording::Recording;
use imupose_formats::recording::embedded_session;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    let _ = embedded_session(&text);
    let Ok(rec) = Recording::parse_csv(&text, Path::new("fuzz.csv")) else {
        return;
    };
    let mut last = [f64::NEG_INFINITY; 3];
    for s in &rec.samples {
        assert!(s.time_s.is_finite());
        assert!(s.gyro.iter().chain(s.accel.iter()).all(|v| v.is_finite()));
        let i = s.sensor.index();
        assert!(
            s.time_s >= last[i],
            "time went backwards for {:?}",
            s.sensor
        );
        last[i] = s.time_s;
    }
    let mut out = Vec::new();
    out.extend_from_slice(imupose_formats::recording::RAW_HEADER.as_bytes());
    out.push(b'\n');
    for s in &rec.samples {
        imupose_formats::recording::push_raw_row(&mut out, s);
    }
    let again = Recording::parse_csv(
        std::str::from_utf8(&out).expect("utf-8"),
        Path::new("again.csv"),
    );
    // Rounding to the CSV's decimals may merge two times into one but never reorders them,
    // so the round trip parses; it has as many samples.
    let again = again.expect("a written recording parses");
    assert_eq!(again.samples.len(), rec.samples.len());
});
