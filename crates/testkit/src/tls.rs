//! TLS test clients (rustls on *ring*, as the daemon): a connection that trusts only the
//! certificates of a PEM file, and a client of the TCP stream over it.

use std::io::{BufRead, BufReader, ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

use rustls_pki_types::pem::PemObject as _;
use rustls_pki_types::{CertificateDer, ServerName};

/// A client TLS connection over TCP.
pub type TlsStream = rustls::StreamOwned<rustls::ClientConnection, TcpStream>;

/// Connects to `addr` and completes the handshake, trusting only the certificates in `ca`
/// (PEM) and checking the certificate against `addr`'s IP address. `Err` with rustls's
/// reason when the handshake fails (e.g. `invalid peer certificate: UnknownIssuer`).
/// Reads time out after 10 s.
pub fn connect(addr: SocketAddr, ca: &Path, alpn: &[&[u8]]) -> Result<TlsStream, String> {
    let mut roots = rustls::RootCertStore::empty();
    for c in CertificateDer::pem_file_iter(ca).map_err(|e| format!("{}: {e}", ca.display()))? {
        let c = c.map_err(|e| format!("{}: {e}", ca.display()))?;
        roots.add(c).map_err(|e| e.to_string())?;
    }
    #[allow(deprecated)] // the daemon's provider (no aws-lc-rs); see its net::tls
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    let mut cfg = rustls::ClientConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .map_err(|e| e.to_string())?
        .with_root_certificates(roots)
        .with_no_client_auth();
    cfg.alpn_protocols = alpn.iter().map(|p| p.to_vec()).collect();
    let name = ServerName::IpAddress(addr.ip().into());
    let mut conn = rustls::ClientConnection::new(Arc::new(cfg), name).map_err(|e| e.to_string())?;
    let mut sock = TcpStream::connect(addr).map_err(|e| format!("connect {addr}: {e}"))?;
    sock.set_read_timeout(Some(Duration::from_secs(10)))
        .map_err(|e| e.to_string())?;
    while conn.is_handshaking() {
        conn.complete_io(&mut sock).map_err(|e| e.to_string())?;
    }
    Ok(rustls::StreamOwned::new(conn, sock))
}

/// A client of the TCP stream over TLS: NDJSON, one message a line.
pub struct StreamClient {
    /// The connection.
    pub rd: BufReader<TlsStream>,
}

impl StreamClient {
    /// Connects with TLS ([`connect`]) and sends `lines` (each gets its `\n`).
    pub fn connect(addr: SocketAddr, ca: &Path, lines: &[&str]) -> Result<StreamClient, String> {
        let mut s = connect(addr, ca, &[])?;
        for l in lines {
            s.write_all(format!("{l}\n").as_bytes())
                .map_err(|e| e.to_string())?;
        }
        s.flush().map_err(|e| e.to_string())?;
        Ok(StreamClient {
            rd: BufReader::new(s),
        })
    }

    /// Sends one line (its `\n` added).
    pub fn send(&mut self, line: &str) {
        let s = self.rd.get_mut();
        s.write_all(format!("{line}\n").as_bytes()).unwrap();
        s.flush().unwrap();
    }

    /// The next message, or `None` at the end of the connection or after 10 s.
    pub fn try_msg(&mut self) -> Option<serde_json::Value> {
        let mut line = String::new();
        match self.rd.read_line(&mut line) {
            Ok(0) | Err(_) => None,
            Ok(_) => Some(
                serde_json::from_str(&line)
                    .unwrap_or_else(|e| panic!("bad JSON line {line:?}: {e}")),
            ),
        }
    }

    /// The next message; panics at the end of the connection or after 10 s.
    pub fn msg(&mut self) -> serde_json::Value {
        self.try_msg().expect("a message before timeout/EOF")
    }

    /// True when nothing at all arrives for `d` (the connection stays open and silent).
    pub fn silent_for(&mut self, d: Duration) -> bool {
        self.rd.get_ref().sock.set_read_timeout(Some(d)).unwrap();
        let mut b = [0u8; 1];
        let r = self.rd.read(&mut b);
        self.rd
            .get_ref()
            .sock
            .set_read_timeout(Some(Duration::from_secs(10)))
            .unwrap();
        matches!(r, Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut))
    }
}
