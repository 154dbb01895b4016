//! A minimal HTTP/1.1 GET for `crosswalk-controller healthcheck`: container images carry
//! no curl, and the probe must not pull an HTTP client stack into the service.

use std::io::{Read, Write};
use std::net::{TcpStream, ToSocketAddrs};
use std::time::{Duration, Instant};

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
}

/// `http://host:port/path` split into the address to connect to, the Host header and
/// the path.
fn split_url(url: &str) -> Result<(String, String), ProbeError> {
    let rest = url.strip_prefix("http://").ok_or_else(|| {
        ProbeError::BadUrl(format!(
            "{url:?}: only http:// URLs (like http://127.0.0.1:8080/healthz)"
        ))
    })?;
    let (authority, path) = match rest.find('/') {
        Some(i) => (&rest[..i], &rest[i..]),
        None => (rest, "/"),
    };
    if authority.is_empty() || path.chars().any(|c| c.is_whitespace() || c.is_control()) {
        return Err(ProbeError::BadUrl(format!(
            "{url:?} has no host or a bad path"
        )));
    }
    let authority = if authority
        .rsplit_once(':')
        .is_some_and(|(_, p)| !p.contains(']'))
    {
        authority.to_owned()
    } else {
        format!("{authority}:80")
    };
    Ok((authority, path.to_owned()))
}

/// The status code `url` answers a GET with.
pub fn get_status(url: &str, timeout: Duration) -> Result<u16, ProbeError> {
    let (authority, path) = split_url(url)?;
    let deadline = Instant::now() + timeout;
    let address = authority
        .to_socket_addrs()
        .map_err(|e| ProbeError::BadUrl(format!("{authority}: {e}")))?
        .next()
        .ok_or_else(|| ProbeError::BadUrl(format!("{authority}: no address")))?;
    let mut stream = TcpStream::connect_timeout(&address, timeout)?;
    let left = || {
        deadline
            .checked_duration_since(Instant::now())
            .filter(|d| !d.is_zero())
            .ok_or(ProbeError::Timeout(timeout))
    };
    stream.set_write_timeout(Some(left()?))?;
    // One write: `write!` on a socket sends each fragment on its own, and a server that
    // answers after the first and closes makes the next a broken pipe.
    let request = format!(
        "GET {path} HTTP/1.1\r\nHost: {authority}\r\nConnection: close\r\nUser-Agent: crosswalk-healthcheck\r\n\r\n"
    );
    stream.write_all(request.as_bytes())?;
    let mut head = Vec::with_capacity(64);
    let mut buffer = [0u8; 256];
    while !head.contains(&b'\n') && head.len() < 4096 {
        stream.set_read_timeout(Some(left()?))?;
        let n = match stream.read(&mut buffer) {
            Ok(n) => n,
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                return Err(ProbeError::Timeout(timeout))
            }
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
            let (a, p) = split_url(url).unwrap();
            assert_eq!((a.as_str(), p.as_str()), (authority, path), "{url}");
        }
        for bad in [
            "https://127.0.0.1/healthz",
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
        assert_eq!(get_status(&url, Duration::from_secs(2)).unwrap(), 200);
        assert_eq!(get_status(&url, Duration::from_secs(2)).unwrap(), 503);
        assert!(matches!(
            get_status(&url, Duration::from_millis(100)),
            Err(ProbeError::Timeout(_))
        ));
        server.join().unwrap();
    }
}
