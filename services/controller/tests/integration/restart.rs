//! An acknowledged write survives `kill -9` of the service process and a restart.

use std::net::TcpListener;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

const TOKEN: &str = "restart-test-token-0123456789";

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .unwrap_or_else(|e| panic!("{e}"))
}

fn start(data_dir: &std::path::Path, http_port: u16, zenoh_port: u16) -> Child {
    Command::new(env!("CARGO_BIN_EXE_crosswalk-controller"))
        .args([
            "serve",
            "--no-multicast-scouting",
            "--instance-id",
            "restart",
        ])
        .args(["--listen", &format!("tcp/127.0.0.1:{zenoh_port}")])
        .args(["--http", &format!("127.0.0.1:{http_port}")])
        .arg("--data-dir")
        .arg(data_dir)
        .env("CROSSWALK_API_TOKENS", format!("ops:{TOKEN}"))
        .env("RUST_LOG", "warn")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap_or_else(|e| panic!("spawn: {e}"))
}

async fn wait_ready(client: &reqwest::Client, base: &str) {
    for _ in 0..500 {
        if let Ok(r) = client.get(format!("{base}/readyz")).send().await {
            if r.status() == 200 {
                return;
            }
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    panic!("service not ready");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn acknowledged_writes_survive_kill_9_and_restart() {
    let data_dir = std::env::temp_dir().join(format!("crosswalk-restart-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&data_dir);
    let http_port = free_port();
    let base = format!("http://127.0.0.1:{http_port}");
    let client = reqwest::Client::new();

    let mut first = start(&data_dir, http_port, free_port());
    wait_ready(&client, &base).await;
    let rule = serde_json::json!({"obligation": "stop", "zone": {"kind": "lanes", "adjacent": 1}});
    let put = client
        .put(format!("{base}/v1/rules/NY"))
        .bearer_auth(TOKEN)
        .json(&rule)
        .send()
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(put.status(), 200);
    let etag = put.headers().get("etag").cloned().expect("etag");
    let mut params: serde_json::Value = client
        .get(format!("{base}/v1/params"))
        .send()
        .await
        .unwrap_or_else(|e| panic!("{e}"))
        .json()
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    params["speed_limit_mps"] = serde_json::json!(9.0);
    let put = client
        .put(format!("{base}/v1/params"))
        .bearer_auth(TOKEN)
        .json(&params)
        .send()
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(put.status(), 200);

    // SIGKILL: no chance to flush anything the store had not already made durable.
    first.kill().unwrap_or_else(|e| panic!("kill: {e}"));
    let _ = first.wait();

    let mut second = start(&data_dir, http_port, free_port());
    wait_ready(&client, &base).await;
    let got = client
        .get(format!("{base}/v1/rules/NY"))
        .send()
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(got.headers().get("etag"), Some(&etag));
    let body: serde_json::Value = got.json().await.unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(body["rule"], rule);
    assert_eq!(body["overridden"], true);
    let params: serde_json::Value = client
        .get(format!("{base}/v1/params"))
        .send()
        .await
        .unwrap_or_else(|e| panic!("{e}"))
        .json()
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(params["speed_limit_mps"], 9.0);
    let _ = second.kill();
    let _ = second.wait();
    let _ = std::fs::remove_dir_all(&data_dir);
}
