//! What a late or curious participant learns: the cached mode, the status queryable and
//! the controller's liveliness token.

use std::time::Duration;

use crosswalk_proto::{self as wire, Message};
use crosswalk_tests::{
    decode_command, listen, next_matching, peer, perception, send, RunningController,
};
use zenoh::sample::{Sample, SampleKind};
use zenoh_ext::{AdvancedSubscriberBuilderExt, HistoryConfig};

const WAIT: Duration = Duration::from_secs(5);

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_late_subscriber_learns_the_current_mode_and_the_queryable_answers() {
    // A long stale timeout: the vehicle sends once and must stay yielding meanwhile.
    let controller =
        RunningController::start(&["--instance-id", "status", "--stale-after-ms", "30000"]).await;
    let vehicle = peer(&[&controller.endpoint]).await;
    let (_sub, mut commands) = listen(&vehicle, "crosswalk/v1/vehicle/late/command").await;
    tokio::time::sleep(Duration::from_millis(200)).await;
    send(&vehicle, &perception("late", 1, 20.0, 4.5, &[(-1.0, 1.2)])).await;
    next_matching(&mut commands, WAIT, |_, p| {
        (decode_command(p).mode() == wire::Mode::Yielding).then_some(())
    })
    .await;
    tokio::time::sleep(Duration::from_millis(300)).await;

    // A dashboard joining now.
    let dashboard = peer(&[&controller.endpoint]).await;
    let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel();
    let _modes = dashboard
        .declare_subscriber("crosswalk/v1/vehicle/*/mode")
        .history(HistoryConfig::default().detect_late_publishers())
        .callback(move |s: Sample| {
            let _ = tx.send(s.payload().to_bytes().into_owned());
        })
        .await
        .expect("advanced subscriber");
    let payload = tokio::time::timeout(WAIT, rx.recv())
        .await
        .ok()
        .flatten()
        .expect("cached mode");
    let change = wire::ModeChange::decode(payload.as_slice()).expect("mode change");
    assert_eq!(
        (change.vehicle_id.as_str(), change.to_mode()),
        ("late", wire::Mode::Yielding)
    );
    assert_eq!(
        change.reason.expect("reason").cause,
        "comfortable_stop_possible"
    );

    for selector in [
        "crosswalk/v1/vehicle/late/status",
        "crosswalk/v1/vehicle/*/status",
    ] {
        let replies = dashboard.get(selector).timeout(WAIT).await.expect("get");
        let mut statuses = Vec::new();
        while let Ok(reply) = replies.recv_async().await {
            if let Ok(sample) = reply.result() {
                statuses.push(
                    wire::VehicleStatus::decode(sample.payload().to_bytes().as_ref())
                        .expect("status"),
                );
            }
        }
        assert_eq!(statuses.len(), 1, "{selector}");
        assert_eq!(statuses[0].vehicle_id, "late");
        assert_eq!(statuses[0].mode(), wire::Mode::Yielding);
        assert_eq!(
            statuses[0]
                .last_command
                .as_ref()
                .map(|c| c.perception_sequence),
            Some(1)
        );
    }
    dashboard.close().await.ok();
    vehicle.close().await.ok();
    controller.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_liveliness_token_comes_and_goes_with_the_instance() {
    let endpoint = format!("tcp/127.0.0.1:{}", crosswalk_tests::free_port());
    let observer_config = endpoint.clone();
    // The observer listens; the controller connects to it, so the observer outlives it.
    let observer = {
        let mut config = zenoh::Config::default();
        for (key, value) in [
            ("mode", r#""peer""#.to_owned()),
            ("listen/endpoints", format!("[{observer_config:?}]")),
            ("scouting/multicast/enabled", "false".to_owned()),
        ] {
            config.insert_json5(key, &value).expect("config");
        }
        zenoh::open(config).await.expect("open")
    };
    let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel();
    let _alive = observer
        .liveliness()
        .declare_subscriber("crosswalk/v1/controller/*")
        .history(true)
        .callback(move |s: Sample| {
            let _ = tx.send((s.kind(), s.key_expr().as_str().to_owned()));
        })
        .await
        .expect("liveliness subscriber");
    let port = crosswalk_tests::free_port();
    let controller = crosswalk_tests::RunningController::start_on(
        &format!("tcp/127.0.0.1:{port}"),
        &crosswalk_tests::temp_dir("alive"),
        &["--instance-id", "alive-1", "--connect", &endpoint],
    )
    .await;
    let (kind, key) = tokio::time::timeout(WAIT, rx.recv())
        .await
        .ok()
        .flatten()
        .expect("token");
    assert_eq!(
        (kind, key.as_str()),
        (SampleKind::Put, "crosswalk/v1/controller/alive-1")
    );
    controller.stop().await;
    let (kind, key) = tokio::time::timeout(WAIT, rx.recv())
        .await
        .ok()
        .flatten()
        .expect("token gone");
    assert_eq!(
        (kind, key.as_str()),
        (SampleKind::Delete, "crosswalk/v1/controller/alive-1")
    );
    observer.close().await.ok();
}
