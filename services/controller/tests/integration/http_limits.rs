//! The operator API's limits, over real sockets on 127.0.0.1: request bodies and header
//! sections too large, and clients that connect and then send slowly or not at all.
//!
//! Every wait has a generous deadline ([`DEADLINE`]): the tests assert that the server
//! answers and closes what it must, not how fast (the machine may be busy).

use std::net::SocketAddr;
use std::time::Duration;

use tokio::io::{AsyncRead, AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tokio::task::JoinHandle;

use crate::support::{Fixture, TOKEN};
use crosswalk_controller::http::{
    serve, serve_with, ServeLimits, HEADER_READ_TIMEOUT, MAX_BODY_BYTES,
};
use crosswalk_law::ControllerParams;

/// The longest the tests wait for anything to happen.
const DEADLINE: Duration = Duration::from_secs(10);

/// A short header-read timeout, so that a test of it takes a second, not ten.
const SHORT_HEADER_READ_TIMEOUT: Duration = Duration::from_secs(1);
/// Likewise for the body.
const SHORT_BODY_READ_TIMEOUT: Duration = Duration::from_secs(1);

/// The API serving on 127.0.0.1:0 until stopped.
struct Server {
    addr: SocketAddr,
    stop: tokio::sync::oneshot::Sender<()>,
    task: JoinHandle<std::io::Result<()>>,
    fixture: Fixture,
}

impl Server {
    /// With `limits`, or `serve`'s defaults if `None`.
    async fn start(name: &str, limits: Option<ServeLimits>) -> Server {
        let fixture = Fixture::new(name);
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
            .await
            .expect("bind 127.0.0.1:0");
        let addr = listener.local_addr().expect("the bound address");
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        let shutdown = async move {
            let _ = stopped.await;
        };
        let state = fixture.state.clone();
        let task = match limits {
            Some(limits) => tokio::spawn(serve_with(listener, state, limits, shutdown)),
            None => tokio::spawn(serve(listener, state, shutdown)),
        };
        Server {
            addr,
            stop,
            task,
            fixture,
        }
    }

    async fn connect(&self) -> TcpStream {
        TcpStream::connect(self.addr)
            .await
            .expect("connect to the server")
    }

    /// `GET /healthz` on a new connection: the server still serves.
    async fn assert_healthy(&self) {
        let mut stream = self.connect().await;
        let reply = exchange(
            &mut stream,
            b"GET /healthz HTTP/1.1\r\nHost: test\r\nConnection: close\r\n\r\n",
        )
        .await;
        assert_eq!(reply.map(|r| r.status), Some(200), "GET /healthz");
    }

    async fn stop(self) {
        let _ = self.stop.send(());
        let result = tokio::time::timeout(DEADLINE, self.task)
            .await
            .expect("the server did not stop within the deadline")
            .expect("the server task");
        assert!(result.is_ok(), "{result:?}");
    }
}

struct Answer {
    status: u16,
    head: String,
    body: Vec<u8>,
}

/// Reads one HTTP/1.1 answer (its head and a `Content-Length` body); `None` if the
/// connection closed (or was reset) first.
async fn read_answer(stream: &mut (impl AsyncRead + Unpin)) -> Option<Answer> {
    let mut bytes = Vec::new();
    let mut buffer = [0u8; 8192];
    let head_end = loop {
        if let Some(at) = bytes.windows(4).position(|w| w == b"\r\n\r\n") {
            break at + 4;
        }
        match stream.read(&mut buffer).await {
            Ok(0) | Err(_) => return None,
            Ok(n) => bytes.extend_from_slice(&buffer[..n]),
        }
    };
    let head = String::from_utf8_lossy(&bytes[..head_end]).into_owned();
    let status = head
        .split_whitespace()
        .nth(1)
        .and_then(|code| code.parse().ok())
        .unwrap_or_else(|| panic!("no status in {head:?}"));
    let length: usize = head
        .lines()
        .find_map(|line| {
            let (name, value) = line.split_once(':')?;
            name.eq_ignore_ascii_case("content-length")
                .then(|| value.trim().parse().ok())
                .flatten()
        })
        .unwrap_or(0);
    let mut body = bytes[head_end..].to_vec();
    while body.len() < length {
        match stream.read(&mut buffer).await {
            Ok(0) | Err(_) => break,
            Ok(n) => body.extend_from_slice(&buffer[..n]),
        }
    }
    Some(Answer { status, head, body })
}

/// Writes `request` and reads the answer, within the deadline.
async fn exchange(stream: &mut TcpStream, request: &[u8]) -> Option<Answer> {
    let start = String::from_utf8_lossy(&request[..request.len().min(300)]).into_owned();
    tokio::time::timeout(DEADLINE, async {
        // A server that refuses early may close before it has read everything.
        if stream.write_all(request).await.is_err() {
            return None;
        }
        read_answer(stream).await
    })
    .await
    .unwrap_or_else(|_| panic!("no answer and no close within the deadline to {start:?}"))
}

/// Waits until the server closes `stream` (end of file or reset), returning whatever
/// it sent first; panics if it is still open at the deadline.
async fn closed_by_server(stream: &mut (impl AsyncRead + Unpin), what: &str) -> Vec<u8> {
    let mut sent = Vec::new();
    let mut buffer = [0u8; 1024];
    tokio::time::timeout(DEADLINE, async {
        loop {
            match stream.read(&mut buffer).await {
                Ok(0) | Err(_) => break,
                Ok(n) => sent.extend_from_slice(&buffer[..n]),
            }
        }
    })
    .await
    .unwrap_or_else(|_| panic!("the server kept {what} open past the deadline"));
    sent
}

fn put_params(body: &[u8], extra_headers: &str) -> Vec<u8> {
    let mut request = format!(
        "PUT /v1/params HTTP/1.1\r\nHost: test\r\nAuthorization: Bearer {TOKEN}\r\n\
         Content-Type: application/json\r\nContent-Length: {}\r\n{extra_headers}\r\n",
        body.len()
    )
    .into_bytes();
    request.extend_from_slice(body);
    request
}

fn params_padded_to(len: usize) -> Vec<u8> {
    let mut body = serde_json::to_vec(&ControllerParams::EXPERIMENTAL).expect("params as JSON");
    assert!(body.len() <= len);
    // Trailing whitespace is valid JSON: the body parses whatever its length.
    body.resize(len, b' ');
    body
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_body_at_the_limit_is_processed_and_one_byte_more_is_413() {
    let server = Server::start("limits-body", None).await;

    let mut stream = server.connect().await;
    let at_limit = exchange(
        &mut stream,
        &put_params(&params_padded_to(MAX_BODY_BYTES), ""),
    )
    .await
    .expect("an answer to a body at the limit");
    assert_eq!(
        at_limit.status,
        200,
        "{}",
        String::from_utf8_lossy(&at_limit.body)
    );
    let stored = server
        .fixture
        .state
        .settings
        .snapshot()
        .params()
        .get()
        .speed_limit_mps;
    assert_eq!(stored, ControllerParams::EXPERIMENTAL.speed_limit_mps);

    let refused = [
        (
            "Content-Length one byte over",
            put_params(&params_padded_to(MAX_BODY_BYTES + 1), ""),
        ),
        ("a chunked body one byte over", {
            let body = params_padded_to(MAX_BODY_BYTES + 1);
            let mut request = format!(
                "PUT /v1/params HTTP/1.1\r\nHost: test\r\nAuthorization: Bearer {TOKEN}\r\n\
                 Content-Type: application/json\r\nTransfer-Encoding: chunked\r\n\r\n"
            )
            .into_bytes();
            for chunk in body.chunks(4096) {
                request.extend_from_slice(format!("{:x}\r\n", chunk.len()).as_bytes());
                request.extend_from_slice(chunk);
                request.extend_from_slice(b"\r\n");
            }
            request.extend_from_slice(b"0\r\n\r\n");
            request
        }),
        // Refused from the header alone: the server does not wait for 10 GiB.
        ("a declared 10 GiB that never comes", {
            format!(
                "PUT /v1/params HTTP/1.1\r\nHost: test\r\nAuthorization: Bearer {TOKEN}\r\n\
                 Content-Type: application/json\r\nContent-Length: 10737418240\r\n\r\n"
            )
            .into_bytes()
        }),
    ];
    for (what, request) in refused {
        let mut stream = server.connect().await;
        let answer = exchange(&mut stream, &request)
            .await
            .unwrap_or_else(|| panic!("{what}: closed without an answer"));
        assert_eq!(answer.status, 413, "{what}: {}", answer.head);
        let body: serde_json::Value = serde_json::from_slice(&answer.body)
            .unwrap_or_else(|err| panic!("{what}: the 413 is not JSON ({err})"));
        assert_eq!(body["error"], "payload_too_large", "{what}: {body}");
    }
    server.assert_healthy().await;
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_huge_header_section_is_refused_and_the_server_still_answers() {
    let server = Server::start("limits-headers", None).await;
    let one_huge_header = format!(
        "GET /healthz HTTP/1.1\r\nHost: test\r\nX-Huge: {}\r\n\r\n",
        "a".repeat(1 << 20)
    );
    let many_headers = format!(
        "GET /healthz HTTP/1.1\r\nHost: test\r\n{}\r\n",
        (0..500)
            .map(|i| format!("X-Header-{i}: {i}\r\n"))
            .collect::<String>()
    );
    let long_request_line = format!(
        "GET /healthz?{} HTTP/1.1\r\nHost: test\r\n\r\n",
        "a".repeat(1 << 20)
    );
    for (what, request) in [
        ("a 1 MiB header", one_huge_header),
        ("500 headers", many_headers),
        ("a 1 MiB request line", long_request_line),
    ] {
        let mut stream = server.connect().await;
        let (mut reader, mut writer) = stream.split();
        // The server may refuse and close before it has read it all: write while reading.
        let (_, answer) = tokio::join!(
            tokio::time::timeout(DEADLINE, writer.write_all(request.as_bytes())),
            tokio::time::timeout(DEADLINE, read_answer(&mut reader)),
        );
        match answer.unwrap_or_else(|_| panic!("{what}: neither answered nor closed")) {
            None => {}
            Some(answer) => assert!(
                (400..500).contains(&answer.status),
                "{what}: answered {}",
                answer.head
            ),
        }
        server.assert_healthy().await;
    }
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn slow_clients_do_not_starve_others_and_are_closed() {
    let limits = ServeLimits {
        header_read_timeout: SHORT_HEADER_READ_TIMEOUT,
        ..ServeLimits::default()
    };
    let server = Server::start("limits-slow", Some(limits)).await;
    let mut readers = Vec::new();
    let mut tricklers = Vec::new();
    for i in 0..200 {
        let stream = server.connect().await;
        let (reader, mut writer) = stream.into_split();
        if i % 2 == 0 {
            // Slowloris: a request head that never ends, one byte at a time.
            tricklers.push(tokio::spawn(async move {
                if writer
                    .write_all(b"GET /healthz HTTP/1.1\r\nHost: test\r\nX-Slow: ")
                    .await
                    .is_err()
                {
                    return;
                }
                while writer.write_all(b"a").await.is_ok() {
                    tokio::time::sleep(Duration::from_millis(100)).await;
                }
            }));
        } else {
            // Connected and silent; the write half stays open.
            tricklers.push(tokio::spawn(async move {
                let _writer = writer;
                std::future::pending::<()>().await;
            }));
        }
        readers.push(reader);
    }
    // A keep-alive client that asked once and then went quiet.
    let mut idle = server.connect().await;
    let first = exchange(&mut idle, b"GET /healthz HTTP/1.1\r\nHost: test\r\n\r\n").await;
    assert_eq!(first.map(|a| a.status), Some(200));

    // Meanwhile a normal client is served.
    server.assert_healthy().await;

    for (i, reader) in readers.iter_mut().enumerate() {
        let sent = closed_by_server(reader, &format!("slow connection {i}")).await;
        // Whatever came before the close is a refusal, never an answer to the request.
        if !sent.is_empty() {
            let head = String::from_utf8_lossy(&sent);
            assert!(
                head.starts_with("HTTP/1.1 4"),
                "slow connection {i}: {head}"
            );
        }
    }
    closed_by_server(&mut idle, "an idle keep-alive connection").await;
    for trickler in tricklers {
        trickler.abort();
    }
    server.assert_healthy().await;
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_body_that_trickles_in_is_refused_with_408_and_nothing_is_written() {
    let limits = ServeLimits {
        body_read_timeout: SHORT_BODY_READ_TIMEOUT,
        ..ServeLimits::default()
    };
    let server = Server::start("limits-slow-body", Some(limits)).await;
    let mut slow_bodies = Vec::new();
    for _ in 0..8 {
        let (reader, mut writer) = server.connect().await.into_split();
        // The head declares a whole, valid parameter set; a third of it comes at once,
        // then a byte every 100 ms: the body would take minutes.
        let request = put_params(&params_padded_to(2000), "");
        let trickler = tokio::spawn(async move {
            let (sent_now, rest) = request.split_at(request.len() - 1400);
            if writer.write_all(sent_now).await.is_err() {
                return;
            }
            for byte in rest {
                tokio::time::sleep(Duration::from_millis(100)).await;
                if writer.write_all(std::slice::from_ref(byte)).await.is_err() {
                    return;
                }
            }
        });
        slow_bodies.push((reader, trickler));
    }
    // Meanwhile a normal client is served.
    server.assert_healthy().await;
    for (i, (mut reader, trickler)) in slow_bodies.into_iter().enumerate() {
        let answer = tokio::time::timeout(DEADLINE, read_answer(&mut reader))
            .await
            .unwrap_or_else(|_| panic!("slow body {i}: no answer within the deadline"))
            .unwrap_or_else(|| panic!("slow body {i}: closed without an answer"));
        assert_eq!(answer.status, 408, "slow body {i}: {}", answer.head);
        let body: serde_json::Value = serde_json::from_slice(&answer.body)
            .unwrap_or_else(|err| panic!("slow body {i}: the 408 is not JSON ({err})"));
        assert_eq!(body["error"], "request_timeout", "slow body {i}: {body}");
        closed_by_server(&mut reader, &format!("slow body {i}'s connection")).await;
        trickler.abort();
    }
    // None of the eight was applied, in memory or in the store.
    assert_eq!(
        server.fixture.state.settings.snapshot().params_revision(),
        0
    );
    let stored = server
        .fixture
        .state
        .store
        .lock()
        .expect("the store lock")
        .load()
        .expect("load the store");
    assert_eq!(stored.params, None);
    server.assert_healthy().await;
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn connections_over_the_limit_wait_for_a_free_slot() {
    const SLOTS: usize = 4;
    let limits = ServeLimits {
        // Long enough that no held connection times out during the test.
        header_read_timeout: Duration::from_secs(60),
        body_read_timeout: Duration::from_secs(60),
        max_connections: SLOTS,
    };
    let server = Server::start("limits-slots", Some(limits)).await;
    // Each asks once, so it has certainly been accepted, then holds its connection.
    let mut held = Vec::new();
    for _ in 0..SLOTS {
        let mut stream = server.connect().await;
        let answer = exchange(&mut stream, b"GET /healthz HTTP/1.1\r\nHost: test\r\n\r\n").await;
        assert_eq!(answer.map(|a| a.status), Some(200));
        held.push(stream);
    }
    let mut waiting = server.connect().await;
    waiting
        .write_all(b"GET /healthz HTTP/1.1\r\nHost: test\r\nConnection: close\r\n\r\n")
        .await
        .expect("the request waits in the backlog");
    // With every slot held, the server must not take it. Any answer at all in half a
    // second shows the limit is not enforced; a correct server never answers until a
    // slot frees, so this cannot fail by slowness.
    let mut byte = [0u8; 1];
    let early = tokio::time::timeout(Duration::from_millis(500), waiting.peek(&mut byte)).await;
    assert!(
        early.is_err(),
        "answered with all {SLOTS} slots held: {early:?}"
    );
    drop(held.pop());
    let answer = tokio::time::timeout(DEADLINE, read_answer(&mut waiting))
        .await
        .expect("not served within the deadline after a slot freed");
    assert_eq!(answer.map(|a| a.status), Some(200));
    drop(held);
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn serve_closes_a_silent_connection_after_its_header_read_timeout() {
    // `serve`, as the service runs it: its default timeout applies.
    let server = Server::start("limits-default", None).await;
    let mut silent = server.connect().await;
    let sent = tokio::time::timeout(HEADER_READ_TIMEOUT + DEADLINE, async {
        let mut buffer = [0u8; 256];
        let mut sent = Vec::new();
        loop {
            match silent.read(&mut buffer).await {
                Ok(0) | Err(_) => break sent,
                Ok(n) => sent.extend_from_slice(&buffer[..n]),
            }
        }
    })
    .await
    .expect("serve kept a silent connection open past its header read timeout");
    assert!(
        sent.is_empty() || sent.starts_with(b"HTTP/1.1 4"),
        "{}",
        String::from_utf8_lossy(&sent)
    );
    server.stop().await;
}
