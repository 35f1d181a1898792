//! TLS for the HTTP server (always, when `[serve] tls_cert` is set) and for the TCP stream
//! off loopback: rustls on the `ring` provider, the certificate chain and key read from PEM
//! (rustls-pki-types), served through a resolver whose certificate can be swapped while
//! connections live ([`Tls::reload`]: on SIGHUP and when a file changes). A connection
//! keeps the certificate of its handshake; the next handshake gets the new one. A reload
//! that fails (a half-written file, a key that is not the certificate's) keeps the
//! certificate in use and says why in the log.
//!
//! The certificate's expiry (x509-parser) is in `status.tls` and warned about
//! [`EXPIRY_WARNING_DAYS`] before.

use std::fmt;
use std::os::unix::fs::MetadataExt as _;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, RwLock};
use std::time::SystemTime;

use anyhow::{Context as _, anyhow};
use rustls::ServerConfig;
use rustls::server::{ClientHello, ResolvesServerCert};
use rustls::sign::CertifiedKey;
use rustls_pki_types::pem::PemObject as _;
use rustls_pki_types::{CertificateDer, PrivateKeyDer};
use tokio_rustls::TlsAcceptor;

/// A certificate that expires within this many days is warned about (log, `warning`
/// message, `status.tls.warning`), days.
pub const EXPIRY_WARNING_DAYS: f64 = 30.0;

/// What the daemon reports of its certificate.
#[derive(Debug, Clone, PartialEq)]
pub struct CertInfo {
    /// The leaf certificate's subject (e.g. `CN=clinic-pc`).
    pub subject: String,
    /// End of its validity, seconds since the Unix epoch (UTC).
    pub not_after_unix_s: i64,
}

impl CertInfo {
    /// Days until the certificate expires from `now_unix_s` (seconds since the Unix
    /// epoch); negative once expired, days.
    pub fn days_left(&self, now_unix_s: i64) -> f64 {
        (self.not_after_unix_s - now_unix_s) as f64 / 86_400.0
    }

    /// The end of validity as `YYYY-MM-DDTHH:MM:SSZ` (UTC).
    pub fn not_after(&self) -> String {
        match time::OffsetDateTime::from_unix_timestamp(self.not_after_unix_s) {
            Ok(t) => format!(
                "{:04}-{:02}-{:02}T{:02}:{:02}:{:02}Z",
                t.year(),
                u8::from(t.month()),
                t.day(),
                t.hour(),
                t.minute(),
                t.second()
            ),
            Err(_) => self.not_after_unix_s.to_string(),
        }
    }

    /// The warning to give at `now_unix_s` (seconds since the Unix epoch), if the
    /// certificate expires within [`EXPIRY_WARNING_DAYS`] or has expired.
    pub fn warning(&self, now_unix_s: i64) -> Option<String> {
        let d = self.days_left(now_unix_s);
        if d < 0.0 {
            Some(format!(
                "the TLS certificate ({}) expired on {}: browsers and clients refuse it; make a new one (`imupose init --tls --out DIR`) and send SIGHUP",
                self.subject,
                self.not_after()
            ))
        } else if d < EXPIRY_WARNING_DAYS {
            Some(format!(
                "the TLS certificate ({}) expires in {:.0} days ({}): make a new one (`imupose init --tls --out DIR`) and send SIGHUP",
                self.subject,
                d.floor(),
                self.not_after()
            ))
        } else {
            None
        }
    }

    /// `status.tls`: `{"subject", "not_after", "days_left", "warning"}` (days_left in
    /// days, one decimal; warning null unless within [`EXPIRY_WARNING_DAYS`]).
    pub fn status_json(&self, now_unix_s: i64) -> serde_json::Value {
        serde_json::json!({
            "subject": self.subject,
            "not_after": self.not_after(),
            "days_left": (self.days_left(now_unix_s) * 10.0).round() / 10.0,
            "warning": self.warning(now_unix_s),
        })
    }
}

/// Seconds since the Unix epoch, now.
pub fn now_unix_s() -> i64 {
    SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map(|d| d.as_secs() as i64)
        .unwrap_or(0)
}

/// Reads a certificate chain and its key (PEM), checks that they belong together and
/// returns them with the leaf's subject and expiry. Errors name the file and what is
/// wrong, on one line.
pub fn load_pair(cert: &Path, key: &Path) -> anyhow::Result<(Arc<CertifiedKey>, CertInfo)> {
    let certs: Vec<CertificateDer<'static>> = CertificateDer::pem_file_iter(cert)
        .map_err(|e| anyhow!("{}: cannot read [serve] tls_cert: {e}", cert.display()))?
        .collect::<Result<_, _>>()
        .map_err(|e| anyhow!("{}: [serve] tls_cert is not PEM: {e}", cert.display()))?;
    anyhow::ensure!(
        !certs.is_empty(),
        "{}: [serve] tls_cert holds no certificate (-----BEGIN CERTIFICATE-----)",
        cert.display()
    );
    let k = PrivateKeyDer::from_pem_file(key).map_err(|e| {
        anyhow!(
            "{}: [serve] tls_key: no PEM private key ({e})",
            key.display()
        )
    })?;
    let signer = rustls::crypto::ring::sign::any_supported_type(&k)
        .map_err(|e| anyhow!("{}: [serve] tls_key: {e}", key.display()))?;
    let info = cert_info(&certs[0]).with_context(|| format!("{}", cert.display()))?;
    let ck = CertifiedKey::new(certs, signer);
    match ck.keys_match() {
        Ok(()) | Err(rustls::Error::InconsistentKeys(rustls::InconsistentKeys::Unknown)) => {}
        Err(e) => {
            return Err(anyhow!(
                "{} and {}: the key is not the certificate's ({e})",
                key.display(),
                cert.display()
            ));
        }
    }
    Ok((Arc::new(ck), info))
}

/// The subject and expiry of a DER certificate.
pub fn cert_info(der: &[u8]) -> anyhow::Result<CertInfo> {
    let (_, c) = x509_parser::parse_x509_certificate(der)
        .map_err(|e| anyhow!("not an X.509 certificate: {e}"))?;
    Ok(CertInfo {
        subject: c.subject().to_string(),
        not_after_unix_s: c.validity().not_after.timestamp(),
    })
}

/// The certificate every new handshake gets; swapped by [`Tls::reload`].
#[derive(Debug)]
struct Resolver(RwLock<Arc<CertifiedKey>>);

impl ResolvesServerCert for Resolver {
    fn resolve(&self, _: ClientHello<'_>) -> Option<Arc<CertifiedKey>> {
        self.0.read().ok().map(|k| k.clone())
    }
}

/// What identifies a file's version: modification time, size, inode.
type Stamp = Option<(SystemTime, u64, u64)>;

fn stamp(p: &Path) -> Stamp {
    let m = std::fs::metadata(p).ok()?;
    Some((m.modified().ok()?, m.len(), m.ino()))
}

/// The daemon's TLS: the certificate files, the resolver its acceptors share, and what
/// it reports.
pub struct Tls {
    cert: PathBuf,
    key: PathBuf,
    resolver: Arc<Resolver>,
    info: Mutex<CertInfo>,
    stamps: Mutex<(Stamp, Stamp)>,
    http: TlsAcceptor,
    stream: TlsAcceptor,
}

impl fmt::Debug for Tls {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Tls")
            .field("cert", &self.cert)
            .field("key", &self.key)
            .field("info", &self.info())
            .finish_non_exhaustive()
    }
}

/// The crypto provider of the daemon and its clients: rustls on *ring* (no aws-lc-rs,
/// whose build needs cmake and a C toolchain's time). rustls 0.23.48 deprecated it for
/// lacking post-quantum key exchange; X25519 and the NIST curves remain.
#[allow(deprecated)]
pub fn provider() -> Arc<rustls::crypto::CryptoProvider> {
    Arc::new(rustls::crypto::ring::default_provider())
}

fn acceptor(resolver: Arc<Resolver>, alpn: &[&[u8]]) -> anyhow::Result<TlsAcceptor> {
    let mut c = ServerConfig::builder_with_provider(provider())
        .with_safe_default_protocol_versions()
        .context("TLS protocol versions")?
        .with_no_client_auth()
        .with_cert_resolver(resolver);
    c.alpn_protocols = alpn.iter().map(|p| p.to_vec()).collect();
    Ok(TlsAcceptor::from(Arc::new(c)))
}

impl Tls {
    /// Loads `cert` and `key` (PEM; [`load_pair`]).
    pub fn load(cert: &Path, key: &Path) -> anyhow::Result<Arc<Tls>> {
        let stamps = (stamp(cert), stamp(key));
        let (ck, info) = load_pair(cert, key)?;
        let resolver = Arc::new(Resolver(RwLock::new(ck)));
        Ok(Arc::new(Tls {
            cert: cert.to_path_buf(),
            key: key.to_path_buf(),
            http: acceptor(resolver.clone(), &[b"http/1.1"])?,
            stream: acceptor(resolver.clone(), &[])?,
            resolver,
            info: Mutex::new(info),
            stamps: Mutex::new(stamps),
        }))
    }

    /// Reads the files again; new handshakes get the new certificate, connections keep
    /// theirs. On an error the certificate in use stays.
    pub fn reload(&self) -> anyhow::Result<CertInfo> {
        if let Ok(mut s) = self.stamps.lock() {
            *s = (stamp(&self.cert), stamp(&self.key));
        }
        let (ck, info) = load_pair(&self.cert, &self.key)?;
        if let Ok(mut r) = self.resolver.0.write() {
            *r = ck;
        }
        if let Ok(mut i) = self.info.lock() {
            *i = info.clone();
        }
        Ok(info)
    }

    /// True when either file changed (time, size or inode) since the last (attempted)
    /// load.
    pub fn files_changed(&self) -> bool {
        let now = (stamp(&self.cert), stamp(&self.key));
        self.stamps.lock().map(|s| *s != now).unwrap_or(false)
    }

    /// The certificate in use.
    pub fn info(&self) -> CertInfo {
        self.info.lock().map(|i| i.clone()).unwrap_or(CertInfo {
            subject: String::new(),
            not_after_unix_s: 0,
        })
    }

    /// The HTTP server's acceptor (ALPN `http/1.1`).
    pub fn http_acceptor(&self) -> &TlsAcceptor {
        &self.http
    }

    /// The TCP stream's acceptor (no ALPN).
    pub fn stream_acceptor(&self) -> &TlsAcceptor {
        &self.stream
    }
}

/// A client's TLS config that trusts the certificates in `ca` (PEM: the daemon's own
/// self-signed certificate, or the authority that signed it) and nothing else; for
/// `imupose watch` and `imupose session` (`--tls-ca FILE`). `alpn`: `http/1.1` for HTTP,
/// none for the stream.
pub fn client_config(ca: &Path, alpn: &[&[u8]]) -> anyhow::Result<Arc<rustls::ClientConfig>> {
    let mut roots = rustls::RootCertStore::empty();
    let certs: Vec<CertificateDer<'static>> = CertificateDer::pem_file_iter(ca)
        .map_err(|e| anyhow!("{}: cannot read --tls-ca: {e}", ca.display()))?
        .collect::<Result<_, _>>()
        .map_err(|e| anyhow!("{}: --tls-ca is not PEM: {e}", ca.display()))?;
    let (added, _) = roots.add_parsable_certificates(certs);
    anyhow::ensure!(
        added > 0,
        "{}: --tls-ca holds no usable certificate (-----BEGIN CERTIFICATE-----)",
        ca.display()
    );
    let mut c = rustls::ClientConfig::builder_with_provider(provider())
        .with_safe_default_protocol_versions()
        .context("TLS protocol versions")?
        .with_root_certificates(roots)
        .with_no_client_auth();
    c.alpn_protocols = alpn.iter().map(|p| p.to_vec()).collect();
    Ok(Arc::new(c))
}

/// The name a client checks the certificate against: the host part of `addr`
/// (`HOST:PORT`, `[IPv6]:PORT`, or a bare host), an IP address or a DNS name.
pub fn server_name(addr: &str) -> anyhow::Result<rustls_pki_types::ServerName<'static>> {
    let host = match addr.rsplit_once(':') {
        Some((h, p)) if p.bytes().all(|b| b.is_ascii_digit()) && !h.ends_with(':') => h,
        _ => addr,
    };
    let host = host.trim_start_matches('[').trim_end_matches(']');
    rustls_pki_types::ServerName::try_from(host.to_string())
        .map_err(|e| anyhow!("`{host}` is not a host name or address for TLS: {e}"))
}

/// True when the first byte a client sent is not a TLS handshake record (a plain-text
/// client on a TLS port: it gets a readable refusal instead of a TLS alert).
pub(crate) async fn plain_text_client(sock: &tokio::net::TcpStream) -> bool {
    let mut b = [0u8; 1];
    matches!(sock.peek(&mut b).await, Ok(1) if b[0] != 0x16)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn expiry_warnings() {
        let i = CertInfo {
            subject: "CN=x".into(),
            not_after_unix_s: 1_800_000_000,
        };
        assert_eq!(i.not_after(), "2027-01-15T08:00:00Z");
        let day = 86_400;
        assert!(i.warning(1_800_000_000 - 31 * day).is_none());
        let w = i.warning(1_800_000_000 - 29 * day - 10).unwrap();
        assert!(w.contains("expires in 29 days"), "{w}");
        let w = i.warning(1_800_000_000 + 1).unwrap();
        assert!(w.contains("expired on 2027-01-15"), "{w}");
        let j = i.status_json(1_800_000_000 - 10 * day);
        assert_eq!(j["days_left"], 10.0);
        assert!(j["warning"].as_str().unwrap().contains("10 days"));
    }

    #[test]
    fn server_names_from_addresses() {
        for (a, n) in [
            ("10.213.7.2:7600", "10.213.7.2"),
            ("[::1]:7601", "::1"),
            ("clinic-pc.local:7601", "clinic-pc.local"),
            ("localhost", "localhost"),
        ] {
            let s = server_name(a).unwrap();
            let shown = match &s {
                rustls_pki_types::ServerName::DnsName(d) => d.as_ref().to_string(),
                rustls_pki_types::ServerName::IpAddress(i) => {
                    std::net::IpAddr::from(*i).to_string()
                }
                _ => String::new(),
            };
            assert_eq!(shown, n, "{a}");
        }
        assert!(server_name("bad name:1").is_err());
    }

    /// A certificate and key for `names` valid `days` days, written to `dir` as
    /// `NAME.cert.pem` and `NAME.key.pem`.
    fn pair(dir: &Path, name: &str, days: i64) -> (PathBuf, PathBuf) {
        let mut p = rcgen::CertificateParams::new(vec!["localhost".to_string()]).unwrap();
        p.not_after = time::OffsetDateTime::now_utc() + time::Duration::days(days);
        let mut dn = rcgen::DistinguishedName::new();
        dn.push(rcgen::DnType::CommonName, name);
        p.distinguished_name = dn;
        let k = rcgen::KeyPair::generate().unwrap();
        let c = p.self_signed(&k).unwrap();
        let (cp, kp) = (
            dir.join(format!("{name}.cert.pem")),
            dir.join(format!("{name}.key.pem")),
        );
        std::fs::write(&cp, c.pem()).unwrap();
        std::fs::write(&kp, k.serialize_pem()).unwrap();
        (cp, kp)
    }

    #[test]
    fn reload_swaps_the_certificate_and_keeps_it_on_error() {
        let d = imupose_testkit::temp_dir("tls-reload");
        let (c1, k1) = pair(&d, "one", 365);
        let (c2, k2) = pair(&d, "two", 20);
        let cert = d.join("cert.pem");
        let key = d.join("key.pem");
        std::fs::copy(&c1, &cert).unwrap();
        std::fs::copy(&k1, &key).unwrap();
        let t = Tls::load(&cert, &key).unwrap();
        assert_eq!(t.info().subject, "CN=one");
        assert!(t.info().warning(now_unix_s()).is_none());
        assert!(!t.files_changed());
        // The certificate replaced, its key not yet: the reload fails, `one` stays.
        std::fs::copy(&c2, &cert).unwrap();
        assert!(t.files_changed());
        let e = t.reload().unwrap_err().to_string();
        assert!(e.contains("not the certificate's"), "{e}");
        assert_eq!(t.info().subject, "CN=one");
        assert!(
            !t.files_changed(),
            "an attempt is not repeated until a file changes"
        );
        std::fs::copy(&k2, &key).unwrap();
        assert!(t.files_changed());
        let i = t.reload().unwrap();
        assert_eq!(i.subject, "CN=two");
        let w = t.info().warning(now_unix_s()).unwrap();
        // 20 days from the second it was made (19 once a second passed).
        assert!(
            w.contains("expires in 20 days") || w.contains("expires in 19 days"),
            "{w}"
        );
        // A client config trusting `two` builds; a file with no certificate does not.
        assert!(client_config(&c2, &[]).is_ok());
        let e = client_config(&k2, &[]).unwrap_err().to_string();
        assert!(e.contains("no usable certificate"), "{e}");
    }

    #[test]
    fn bad_files_are_clear_errors() {
        let d = imupose_testkit::temp_dir("tls-files");
        std::fs::write(d.join("empty.pem"), "").unwrap();
        std::fs::write(d.join("junk.pem"), "-----BEGIN CERTIFICATE-----\n!!!\n").unwrap();
        let e = load_pair(&d.join("empty.pem"), &d.join("empty.pem"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("holds no certificate"), "{e}");
        let e = load_pair(&d.join("junk.pem"), &d.join("empty.pem"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("tls_cert"), "{e}");
        let e = load_pair(&d.join("missing.pem"), &d.join("empty.pem"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("cannot read"), "{e}");
        assert!(cert_info(b"\x30\x03\x02\x01\x00").is_err());
    }
}
