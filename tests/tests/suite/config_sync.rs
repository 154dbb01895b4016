//! An operator's rule change: it takes effect at the next command, and a second
//! controller instance, connected over Zenoh, applies it too.

use std::time::Duration;

use crosswalk_proto as wire;
use crosswalk_tests::{
    decode_command, listen, next_matching, peer, perception, send, RunningController, TOKEN,
};

const WAIT: Duration = Duration::from_secs(5);

async fn put_rule(
    http: std::net::SocketAddr,
    state: &str,
    body: serde_json::Value,
) -> reqwest::Response {
    reqwest::Client::new()
        .put(format!("http://{http}/v1/rules/{state}"))
        .bearer_auth(TOKEN)
        .json(&body)
        .send()
        .await
        .unwrap_or_else(|e| panic!("PUT: {e}"))
}

async fn get_rule(http: std::net::SocketAddr, state: &str) -> serde_json::Value {
    reqwest::Client::new()
        .get(format!("http://{http}/v1/rules/{state}"))
        .send()
        .await
        .unwrap_or_else(|e| panic!("GET: {e}"))
        .json()
        .await
        .unwrap_or_else(|e| panic!("GET body: {e}"))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_rule_change_on_one_instance_changes_the_next_command_on_both() {
    let a = RunningController::start(&[
        "--instance-id",
        "sync-a",
        "--vehicles",
        "a-$*",
        "--stale-after-ms",
        "30000",
    ])
    .await;
    let b = RunningController::start(&[
        "--instance-id",
        "sync-b",
        "--vehicles",
        "b-$*",
        "--stale-after-ms",
        "30000",
        "--connect",
        &a.endpoint,
    ])
    .await;
    let vehicles = peer(&[&a.endpoint, &b.endpoint]).await;
    let (_sub, mut commands) = listen(&vehicles, "crosswalk/v1/vehicle/*/command").await;
    tokio::time::sleep(Duration::from_millis(300)).await;

    // Far-side pedestrian: California (yield) passes on time advantage.
    let far = [(15.0, -1.2)];
    for (seq, expected) in [(1, wire::Mode::Driving)] {
        for id in ["a-1", "b-1"] {
            send(&vehicles, &perception(id, seq, 20.0, 4.5, &far)).await;
            let c = next_matching(&mut commands, WAIT, |_, p| {
                Some(decode_command(p)).filter(|c| c.vehicle_id == id)
            })
            .await;
            assert_eq!(c.mode(), expected, "{id}");
        }
    }

    let response = put_rule(
        a.http,
        "CA",
        serde_json::json!({"obligation": "stop", "zone": {"kind": "full_roadway"}}),
    )
    .await;
    assert_eq!(response.status(), 200);

    // A applied it at once; B applies it from the bus.
    for _ in 0..250 {
        if get_rule(b.http, "CA").await["rule"]["obligation"] == "stop" {
            break;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let on_b = get_rule(b.http, "CA").await;
    assert_eq!(on_b["rule"]["obligation"], "stop", "{on_b}");
    assert_eq!(on_b["overridden"], true);

    for id in ["a-1", "b-1"] {
        send(&vehicles, &perception(id, 2, 19.0, 4.5, &far)).await;
        let c = next_matching(&mut commands, WAIT, |_, p| {
            Some(decode_command(p)).filter(|c| c.vehicle_id == id && c.perception_sequence == 2)
        })
        .await;
        assert_eq!(
            c.mode(),
            wire::Mode::Yielding,
            "{id} now stops for the pedestrian"
        );
    }

    // B's audit log names the origin.
    let audit: serde_json::Value = reqwest::Client::new()
        .get(format!("http://{}/v1/audit", b.http))
        .bearer_auth(TOKEN)
        .send()
        .await
        .unwrap_or_else(|e| panic!("{e}"))
        .json()
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    let text = audit.to_string();
    assert!(text.contains("peer:sync-a"), "{text}");

    vehicles.close().await.ok();
    b.stop().await;
    a.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn concurrent_writes_on_two_instances_converge_on_the_last() {
    let a = RunningController::start(&["--instance-id", "lww-a"]).await;
    let b = RunningController::start(&["--instance-id", "lww-b", "--connect", &a.endpoint]).await;
    tokio::time::sleep(Duration::from_millis(300)).await;
    let stop = serde_json::json!({"obligation": "stop", "zone": {"kind": "full_roadway"}});
    let half = serde_json::json!({"obligation": "yield", "zone": {"kind": "half_roadway", "extra_lane": true, "extra_margin_m": 0.0}});
    let (ra, rb) = tokio::join!(put_rule(a.http, "TX", stop), put_rule(b.http, "TX", half));
    assert_eq!((ra.status().as_u16(), rb.status().as_u16()), (200, 200));
    let mut last = (serde_json::Value::Null, serde_json::Value::Null);
    for _ in 0..250 {
        last = (
            get_rule(a.http, "TX").await["rule"].clone(),
            get_rule(b.http, "TX").await["rule"].clone(),
        );
        if last.0 == last.1 {
            break;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert_eq!(last.0, last.1, "instances disagree");
    b.stop().await;
    a.stop().await;
}
