//! Fuzzes the live stream's client request-line parser (`{"rate_hz": N}`, docs/stream.md):
//! never a panic; an accepted line gives a decimation of the 200 Hz base rate ≥ 1.
#![no_main]

use imupose_daemon::net::stream::parse_request_line;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(d) = parse_request_line(data) {
        assert!(d >= 1);
        assert!(d <= imupose_daemon::net::stream::BASE_RATE_HZ);
    }
});
