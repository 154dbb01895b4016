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
