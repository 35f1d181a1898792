//! WebSocket (RFC 6455) on tokio-tungstenite: the checks of a client's opening handshake
//! (`GET /ws`), its accept key, and the server side of the upgraded connection with the
//! stream's request limit on every incoming message and frame.

use axum::http::HeaderMap;
use hyper::upgrade::Upgraded;
use hyper_util::rt::TokioIo;
use tokio_tungstenite::WebSocketStream;
use tokio_tungstenite::tungstenite::handshake::derive_accept_key;
use tokio_tungstenite::tungstenite::protocol::{Role, WebSocketConfig};

/// A client's WebSocket once the connection is upgraded.
pub type WsStream = WebSocketStream<TokioIo<Upgraded>>;

/// Why an upgrade request is refused: 426, a one-line reason, and the header to send
/// (`Upgrade: websocket` or `Sec-WebSocket-Version: 13`).
#[derive(Debug, PartialEq, Eq)]
pub struct Refused {
    /// The reason.
    pub reason: &'static str,
    /// The header to answer with.
    pub header: (&'static str, &'static str),
}

/// Checks an upgrade request's headers (RFC 6455 §4.2.1) and returns the
/// `Sec-WebSocket-Accept` value of its key.
pub fn check_upgrade(h: &HeaderMap) -> Result<String, Refused> {
    let has = |name: &str, token: &str| {
        h.get_all(name).iter().any(|v| {
            v.to_str()
                .is_ok_and(|v| v.split(',').any(|t| t.trim().eq_ignore_ascii_case(token)))
        })
    };
    let upgrade = ("Upgrade", "websocket");
    let Some(key) = h.get("sec-websocket-key") else {
        return Err(Refused {
            reason: "WebSocket upgrade required (Upgrade: websocket, Sec-WebSocket-Key)",
            header: upgrade,
        });
    };
    if !has("upgrade", "websocket") || !has("connection", "upgrade") {
        return Err(Refused {
            reason: "WebSocket upgrade required (Upgrade: websocket)",
            header: upgrade,
        });
    }
    if h.get("sec-websocket-version").map(|v| v.as_bytes()) != Some(b"13") {
        return Err(Refused {
            reason: "Sec-WebSocket-Version must be 13",
            header: ("Sec-WebSocket-Version", "13"),
        });
    }
    Ok(derive_accept_key(key.as_bytes().trim_ascii()))
}

/// The server side of an upgraded connection: client messages and frames of at most
/// `max` bytes (a longer one is an error before its payload is read; the stream passes
/// its request limit), masked client frames only (tungstenite's defaults).
pub async fn server(io: Upgraded, max: usize) -> WsStream {
    let config = WebSocketConfig::default()
        .max_message_size(Some(max))
        .max_frame_size(Some(max));
    WebSocketStream::from_raw_socket(TokioIo::new(io), Role::Server, Some(config)).await
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn handshake_checks_and_the_rfc_6455_key() {
        let mut h = HeaderMap::new();
        assert!(
            check_upgrade(&h)
                .unwrap_err()
                .reason
                .contains("Sec-WebSocket-Key")
        );
        h.insert(
            "sec-websocket-key",
            "dGhlIHNhbXBsZSBub25jZQ==".parse().unwrap(),
        );
        assert_eq!(
            check_upgrade(&h).unwrap_err().header,
            ("Upgrade", "websocket")
        );
        h.insert("upgrade", "websocket".parse().unwrap());
        h.insert("connection", "keep-alive, Upgrade".parse().unwrap());
        assert_eq!(
            check_upgrade(&h).unwrap_err().header,
            ("Sec-WebSocket-Version", "13")
        );
        h.insert("sec-websocket-version", "13".parse().unwrap());
        // RFC 6455 §1.3's example.
        assert_eq!(check_upgrade(&h).unwrap(), "s3pPLMBiTxaQ9kYGzzhZRbK+xOo=");
    }
}
