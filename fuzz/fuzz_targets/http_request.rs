//! Fuzzes the dashboard server's handling of one connection (crates/daemon/src/net/http:
//! hyper's HTTP/1.1 parser with the daemon's limits, the axum router, the access checks,
//! the handlers and the WebSocket upgrade, through `net::http::serve_io`) on arbitrary
//! bytes sent by a client that then closes its side: never a panic, and whatever the
//! server writes is HTTP/1.x responses with a status the daemon uses.
#![no_main]

use std::time::Duration;

use libfuzzer_sys::fuzz_target;
use tokio::io::{AsyncReadExt as _, AsyncWriteExt as _};

/// Every status the server may answer with (hyper's own included: 400, 431).
const STATUSES: &[&[u8]] = &[
    b"101", b"200", b"400", b"401", b"403", b"404", b"405", b"408", b"413", b"414", b"415", b"426",
    b"431", b"501", b"503", b"505",
];

fuzz_target!(|data: &[u8]| {
    // A paused clock: the server's timeouts (head 5 s) pass at once when it waits.
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .start_paused(true)
        .build()
        .expect("runtime");
    let out = rt.block_on(async {
        let (mut client, server) = tokio::io::duplex(1 << 16);
        let (stop, stopped) = tokio::sync::watch::channel(false);
        let task = tokio::spawn(imupose_daemon::net::http::serve_io(server, stopped));
        // As bytes arrive: in three pieces.
        let (a, b) = data.split_at(data.len() / 3);
        let (b, c) = b.split_at(b.len() / 2);
        for piece in [a, b, c] {
            if client.write_all(piece).await.is_err() {
                break;
            }
            tokio::task::yield_now().await;
        }
        let _ = client.shutdown().await;
        let mut out = Vec::new();
        // A stream (SSE, WebSocket) never ends by itself: read what 10 s bring.
        let _ = tokio::time::timeout(Duration::from_secs(10), client.read_to_end(&mut out)).await;
        let _ = stop.send(true);
        let _ = tokio::time::timeout(Duration::from_secs(1), task).await;
        out
    });
    if !out.is_empty() {
        // (hyper answers an HTTP/1.0 request in HTTP/1.0)
        assert!(
            out.starts_with(b"HTTP/1.1 ") || out.starts_with(b"HTTP/1.0 "),
            "{:?}",
            String::from_utf8_lossy(&out)
        );
        let status = &out[9..12.min(out.len())];
        assert!(
            STATUSES.contains(&status),
            "status {:?}",
            String::from_utf8_lossy(status)
        );
    }
});
