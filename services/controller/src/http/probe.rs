//! A minimal HTTP/1.1 GET, plain or over TLS, for `crosswalk-controller healthcheck`:
//! container images carry no curl, and the probe must not pull an HTTP client stack into
//! the service.

use std::io::{Read, Write};
use std::net::{TcpStream, ToSocketAddrs};
use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant};

use rustls::{ClientConfig, ClientConnection, RootCertStore, StreamOwned};
use rustls_pki_types::pem::PemObject;
use rustls_pki_types::{CertificateDer, ServerName};

#[derive(Debug, thiserror::Error)]
pub enum ProbeError {
    #[error("{0}")]
    BadUrl(String),
    #[error("{0}")]
    Io(#[from] std::io::Error),
    #[error("no HTTP status line in the answer")]
    NoStatus,
    #[error("no answer within {0:?}")]
    Timeout(Duration),
    /// The CA file cannot be used, or an https URL came without one.
    #[error("{0}")]
    Tls(String),
}

/// A URL split up: whether it is https, the address to connect to (also the Host
/// header), the host alone (the name the certificate is checked for) and the path.
#[derive(Debug, PartialEq, Eq)]
struct Target {
    https: bool,
    authority: String,
    host: String,
    path: String,
}

fn split_url(url: &str) -> Result<Target, ProbeError> {
    let (https, rest) = if let Some(rest) = url.strip_prefix("http://") {
        (false, rest)
    } else if let Some(rest) = url.strip_prefix("https://") {
        (true, rest)
    } else {
        return Err(ProbeError::BadUrl(format!(
            "{url:?}: only http:// and https:// URLs (like http://127.0.0.1:8080/healthz)"
        )));
    };
    let (authority, path) = match rest.find('/') {
        Some(i) => (&rest[..i], &rest[i..]),
        None => (rest, "/"),
    };
    if authority.is_empty() || path.chars().any(|c| c.is_whitespace() || c.is_control()) {
        return Err(ProbeError::BadUrl(format!(
            "{url:?} has no host or a bad path"
        )));
    }
    let has_port = authority
        .rsplit_once(':')
        .is_some_and(|(_, p)| !p.contains(']'));
    let (host, authority) = if has_port {
        let (host, _) = authority.rsplit_once(':').unwrap_or((authority, ""));
        (host, authority.to_owned())
    } else {
        (
            authority,
            format!("{authority}:{}", if https { 443 } else { 80 }),
        )
    };
    Ok(Target {
        https,
        authority,
        host: host
            .trim_start_matches('[')
            .trim_end_matches(']')
            .to_owned(),
        path: path.to_owned(),
    })
}

/// How the probe checks an https server: the CA certificates it trusts, and the name
/// the server's certificate must carry when it is not the URL's host (a probe of
/// 127.0.0.1 in the server's own container, say).
#[derive(Debug, Clone)]
pub struct ProbeTls {
    config: Arc<ClientConfig>,
    server_name: Option<String>,
}

impl ProbeTls {
    /// Trusts the CA certificates in `ca_file` (PEM) and no other.
    pub fn from_ca_file(
        ca_file: &Path,
        server_name: Option<String>,
    ) -> Result<ProbeTls, ProbeError> {
        let bad = |message: String| ProbeError::Tls(format!("{}: {message}", ca_file.display()));
        let mut roots = RootCertStore::empty();
        for certificate in CertificateDer::pem_file_iter(ca_file).map_err(|e| bad(e.to_string()))? {
            roots
                .add(certificate.map_err(|e| bad(e.to_string()))?)
                .map_err(|e| bad(e.to_string()))?;
        }
        if roots.is_empty() {
            return Err(bad("no PEM certificate in it".to_owned()));
        }
        // ring, as the server's side (http::tls).
        #[allow(deprecated)]
        let provider = Arc::new(rustls::crypto::ring::default_provider());
        let config = ClientConfig::builder_with_provider(provider)
            .with_safe_default_protocol_versions()
            .map_err(|e| bad(e.to_string()))?
            .with_root_certificates(roots)
            .with_no_client_auth();
        Ok(ProbeTls {
            config: Arc::new(config),
            server_name,
        })
    }
}

/// A connection the probe reads and writes, with its socket for the timeouts.
trait Connection: Read + Write {
    fn socket(&self) -> &TcpStream;
}

impl Connection for TcpStream {
    fn socket(&self) -> &TcpStream {
        self
    }
}

impl Connection for StreamOwned<ClientConnection, TcpStream> {
    fn socket(&self) -> &TcpStream {
        &self.sock
    }
}

/// The status code `url` answers a GET with; an https URL needs `tls`.
pub fn get_status(url: &str, timeout: Duration, tls: Option<&ProbeTls>) -> Result<u16, ProbeError> {
    let target = split_url(url)?;
    if target.https && tls.is_none() {
        return Err(ProbeError::Tls(format!(
            "{url:?} is https: give the CA certificate to check the server with (--ca-file)"
        )));
    }
    let deadline = Instant::now() + timeout;
    let address = target
        .authority
        .to_socket_addrs()
        .map_err(|e| ProbeError::BadUrl(format!("{}: {e}", target.authority)))?
        .next()
        .ok_or_else(|| ProbeError::BadUrl(format!("{}: no address", target.authority)))?;
    let tcp = TcpStream::connect_timeout(&address, timeout)?;
    let mut connection: Box<dyn Connection> = match tls.filter(|_| target.https) {
        None => Box::new(tcp),
        Some(tls) => {
            let name = tls
                .server_name
                .clone()
                .unwrap_or_else(|| target.host.clone());
            let name = ServerName::try_from(name)
                .map_err(|e| ProbeError::BadUrl(format!("server name: {e}")))?;
            let client = ClientConnection::new(Arc::clone(&tls.config), name)
                .map_err(|e| ProbeError::Tls(e.to_string()))?;
            Box::new(StreamOwned::new(client, tcp))
        }
    };
    let left = || {
        deadline
            .checked_duration_since(Instant::now())
            .filter(|d| !d.is_zero())
            .ok_or(ProbeError::Timeout(timeout))
    };
    let timed_out = |e: &std::io::Error| {
        matches!(
            e.kind(),
            std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
        )
    };
    connection.socket().set_write_timeout(Some(left()?))?;
    connection.socket().set_read_timeout(Some(left()?))?;
    // One write: `write!` on a socket sends each fragment on its own, and a server that
    // answers after the first and closes makes the next a broken pipe. Over TLS the
    // write runs the handshake first.
    let request = format!(
        "GET {} HTTP/1.1\r\nHost: {}\r\nConnection: close\r\nUser-Agent: crosswalk-healthcheck\r\n\r\n",
        target.path, target.authority
    );
    match connection
        .write_all(request.as_bytes())
        .and_then(|()| connection.flush())
    {
        Ok(()) => {}
        Err(e) if timed_out(&e) => return Err(ProbeError::Timeout(timeout)),
        Err(e) => return Err(e.into()),
    }
    let mut head = Vec::with_capacity(64);
    let mut buffer = [0u8; 256];
    while !head.contains(&b'\n') && head.len() < 4096 {
        connection.socket().set_read_timeout(Some(left()?))?;
        let n = match connection.read(&mut buffer) {
            Ok(n) => n,
            Err(e) if timed_out(&e) => return Err(ProbeError::Timeout(timeout)),
            Err(e) => return Err(e.into()),
        };
        if n == 0 {
            break;
        }
        head.extend_from_slice(&buffer[..n]);
    }
    let line = String::from_utf8_lossy(&head);
    let mut words = line.split_whitespace();
    match (
        words.next(),
        words.next().and_then(|code| code.parse().ok()),
    ) {
        (Some(version), Some(status)) if version.starts_with("HTTP/1.") => Ok(status),
        _ => Err(ProbeError::NoStatus),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn urls_split_into_address_and_path() {
        let cases = [
            (
                "http://127.0.0.1:8080/healthz",
                "127.0.0.1:8080",
                "/healthz",
            ),
            ("http://localhost:9000", "localhost:9000", "/"),
            ("http://example", "example:80", "/"),
            ("http://[::1]:8080/readyz", "[::1]:8080", "/readyz"),
            ("http://[::1]/x", "[::1]:80", "/x"),
        ];
        for (url, authority, path) in cases {
            let target = split_url(url).unwrap();
            assert!(!target.https, "{url}");
            assert_eq!(
                (target.authority.as_str(), target.path.as_str()),
                (authority, path),
                "{url}"
            );
        }
        let target = split_url("https://[::1]/readyz").unwrap();
        assert!(target.https);
        assert_eq!(
            (target.authority.as_str(), target.host.as_str()),
            ("[::1]:443", "::1")
        );
        let target = split_url("https://controller.local:8443").unwrap();
        assert_eq!(target.host, "controller.local");
        assert_eq!(target.authority, "controller.local:8443");
        for bad in [
            "ftp://127.0.0.1/healthz",
            "127.0.0.1:8080",
            "http:///x",
            "http://h/a b",
        ] {
            assert!(
                matches!(split_url(bad), Err(ProbeError::BadUrl(_))),
                "{bad}"
            );
        }
    }

    #[test]
    fn reads_the_status_of_a_real_answer_and_times_out_on_silence() {
        let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let port = listener.local_addr().unwrap().port();
        let server = std::thread::spawn(move || {
            for answer in [
                "HTTP/1.1 200 OK\r\ncontent-length: 2\r\n\r\nok",
                "HTTP/1.1 503 Service Unavailable\r\n\r\n",
                "",
            ] {
                let (mut stream, _) = listener.accept().unwrap();
                let mut request = Vec::new();
                let mut chunk = [0u8; 512];
                while !request.ends_with(b"\r\n\r\n") {
                    match stream.read(&mut chunk) {
                        Ok(0) | Err(_) => break,
                        Ok(n) => request.extend_from_slice(&chunk[..n]),
                    }
                }
                if answer.is_empty() {
                    // Silent: hold the connection past the client's deadline.
                    std::thread::sleep(Duration::from_millis(400));
                } else {
                    stream.write_all(answer.as_bytes()).unwrap();
                }
            }
        });
        let url = format!("http://127.0.0.1:{port}/healthz");
        assert_eq!(get_status(&url, Duration::from_secs(2), None).unwrap(), 200);
        assert_eq!(get_status(&url, Duration::from_secs(2), None).unwrap(), 503);
        assert!(matches!(
            get_status(&url, Duration::from_millis(100), None),
            Err(ProbeError::Timeout(_))
        ));
        server.join().unwrap();
    }
}
