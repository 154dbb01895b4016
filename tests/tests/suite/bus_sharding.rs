//! Two controller instances share a fleet by key-expression filter.

use std::collections::HashMap;
use std::time::Duration;

use crosswalk_tests::{decode_command, listen, peer, perception, send, RunningController};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn each_vehicle_is_answered_by_exactly_one_shard() {
    let a = RunningController::start(&["--instance-id", "shard-a", "--vehicles", "a-$*"]).await;
    let b = RunningController::start(&["--instance-id", "shard-b", "--vehicles", "b-$*"]).await;
    let fleet = peer(&[&a.endpoint, &b.endpoint]).await;
    let (_sub, mut rx) = listen(&fleet, "crosswalk/v1/vehicle/*/command").await;
    tokio::time::sleep(Duration::from_millis(300)).await;

    let ids = ["a-1", "a-2", "b-1", "b-2", "c-1"];
    for id in ids {
        send(&fleet, &perception(id, 1, 30.0, 4.5, &[])).await;
    }
    let mut answered: HashMap<String, usize> = HashMap::new();
    let deadline = tokio::time::Instant::now() + Duration::from_secs(2);
    while let Ok(Some((_, payload))) = tokio::time::timeout_at(deadline, rx.recv()).await {
        let command = decode_command(&payload);
        if command.perception_sequence == 1 && command.mode() == crosswalk_proto::Mode::Driving {
            *answered.entry(command.vehicle_id).or_default() += 1;
        }
    }
    for id in ["a-1", "a-2", "b-1", "b-2"] {
        assert_eq!(answered.get(id), Some(&1), "{id}: {answered:?}");
    }
    assert_eq!(answered.get("c-1"), None, "no shard owns c-*");
    assert_eq!(a.controller.fleet.len(), 2);
    assert_eq!(b.controller.fleet.len(), 2);
    fleet.close().await.ok();
    a.stop().await;
    b.stop().await;
}

/// A shard with no fail-safe commands within a test's wait: only answers come.
async fn quiet_shard(id: &str, filter: &str) -> RunningController {
    RunningController::start(&[
        "--instance-id",
        id,
        "--vehicles",
        filter,
        "--stale-after-ms",
        "30000",
    ])
    .await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_gateway_names_its_batches_after_the_shard_that_serves_them() {
    use crosswalk_proto::Message;
    let a = quiet_shard("batch-shard-a", "a-$*").await;
    let b = quiet_shard("batch-shard-b", "b-$*").await;
    let gateway = peer(&[&a.endpoint, &b.endpoint]).await;
    let (_sub, mut rx) = listen(&gateway, "crosswalk/v1/batch/*/command").await;
    tokio::time::sleep(Duration::from_millis(300)).await;

    // One batch per shard; each also carries a vehicle of the other shard, which its
    // batch's shard must not take on.
    for (source, ids) in [
        ("a-gw", ["a-1", "a-2", "b-9"]),
        ("b-gw", ["b-1", "b-2", "a-9"]),
    ] {
        let batch = crosswalk_proto::PerceptionBatch {
            perceptions: ids
                .iter()
                .map(|id| perception(id, 1, 30.0, 4.5, &[]))
                .collect(),
        };
        gateway
            .put(
                format!("crosswalk/v1/batch/{source}/perception"),
                batch.encode_to_vec(),
            )
            .await
            .unwrap_or_else(|e| panic!("put: {e}"));
    }
    let mut answered: HashMap<String, Vec<String>> = HashMap::new();
    let deadline = tokio::time::Instant::now() + Duration::from_secs(2);
    while let Ok(Some((key, payload))) = tokio::time::timeout_at(deadline, rx.recv()).await {
        let batch = crosswalk_proto::CommandBatch::decode(payload.as_slice())
            .unwrap_or_else(|e| panic!("batch: {e}"));
        answered
            .entry(key)
            .or_default()
            .extend(batch.commands.into_iter().map(|c| c.vehicle_id));
    }
    assert_eq!(
        answered.get("crosswalk/v1/batch/a-gw/command"),
        Some(&vec!["a-1".to_owned(), "a-2".to_owned()]),
        "{answered:?}"
    );
    assert_eq!(
        answered.get("crosswalk/v1/batch/b-gw/command"),
        Some(&vec!["b-1".to_owned(), "b-2".to_owned()]),
        "{answered:?}"
    );
    assert_eq!(a.controller.fleet.len(), 2);
    assert_eq!(b.controller.fleet.len(), 2);
    assert_eq!(a.controller.metrics.rejections("vehicle_id"), 1);
    assert_eq!(b.controller.metrics.rejections("vehicle_id"), 1);
    gateway.close().await.ok();
    a.stop().await;
    b.stop().await;
}
