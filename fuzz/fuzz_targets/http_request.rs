//! Fuzzes the daemon's HTTP/1.1 request-head parser (crates/daemon/src/net/http/
//! request.rs, compiled in directly: it has no dependencies) on arbitrary bytes: it must
//! never panic, never claim more bytes than it was given, and keep every limit.
#![no_main]

#[path = "../../crates/daemon/src/net/http/request.rs"]
#[allow(dead_code)]
mod request;

use libfuzzer_sys::fuzz_target;
use request::{Limits, parse_request};

fuzz_target!(|data: &[u8]| {
    let limits = Limits {
        max_head: 1024,
        max_headers: 8,
        max_body: 4096,
    };
    // Every prefix, as the server sees the bytes arrive.
    for end in [data.len() / 3, data.len() / 2, data.len()] {
        let buf = &data[..end];
        match parse_request(buf, &limits) {
            Ok(Some(r)) => {
                assert!(r.head_len <= buf.len());
                assert!(r.head_len <= limits.max_head);
                assert!(r.headers.len() <= limits.max_headers);
                assert!(r.content_length <= limits.max_body);
                assert!(r.path.starts_with('/'));
                assert_eq!(&buf[r.head_len - 4..r.head_len], b"\r\n\r\n");
                let _ = r.query_param("rate_hz");
                let _ = r.header("host");
            }
            Ok(None) => assert!(buf.len() < limits.max_head),
            Err(e) => {
                assert!((400..=505).contains(&e.status));
                assert!(!e.reason.contains('\n'));
            }
        }
    }
});
