//! What the Zenoh-alone examples share: a peer session's configuration on loopback.

use std::net::TcpListener;

/// A peer that `kind`s (`listen` or `connect`) on `endpoint` only: multicast scouting
/// off, so the example reaches nothing but its own sessions.
pub fn config(kind: &str, endpoint: &str) -> zenoh::Config {
    let mut config = zenoh::Config::default();
    for (key, value) in [
        ("mode", "\"peer\"".to_string()),
        ("scouting/multicast/enabled", "false".to_string()),
        (
            &format!("{kind}/endpoints") as &str,
            format!("[\"{endpoint}\"]"),
        ),
    ] {
        config
            .insert_json5(key, &value)
            .unwrap_or_else(|e| panic!("zenoh config {key}: {e}"));
    }
    config
}

/// A TCP endpoint on 127.0.0.1 that nothing listens on now.
pub fn free_endpoint() -> String {
    let port = TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("a free loopback port")
        .port();
    format!("tcp/127.0.0.1:{port}")
}
