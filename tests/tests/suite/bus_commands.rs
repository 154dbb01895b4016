//! Perception in, command out, over a real Zenoh session on loopback.
//!
//! These tests are not about staleness: a long stale timeout keeps a slow, loaded CI
//! machine from putting a vehicle in FAIL_SAFE between two of their messages.

use std::sync::atomic::Ordering;
use std::time::Duration;

use crosswalk_proto::{self as wire, Message};
use crosswalk_tests::{
    decode_command, listen, next_matching, peer, perception, send, send_raw, RunningController,
};

const WAIT: Duration = Duration::from_secs(5);

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_mode_is_commanded_over_the_bus() {
    let controller =
        RunningController::start(&["--instance-id", "modes", "--stale-after-ms", "30000"]).await;
    let vehicle = peer(&[&controller.endpoint]).await;
    let (_sub, mut commands) = listen(&vehicle, "crosswalk/v1/vehicle/*/command").await;
    tokio::time::sleep(Duration::from_millis(200)).await;

    let cases = [
        ("drive", 30.0, 4.5, vec![], wire::Mode::Driving),
        ("yield", 20.0, 4.5, vec![(-1.0, 1.2)], wire::Mode::Yielding),
        (
            "brake",
            3.0,
            4.5,
            vec![(-1.0, 1.2)],
            wire::Mode::HardBraking,
        ),
        ("speed", 1.0, 4.5, vec![(7.0, -1.2)], wire::Mode::SpeedUp),
    ];
    for (id, d, v, peds, expected) in cases {
        send(&vehicle, &perception(id, 1, d, v, &peds)).await;
        let command = next_matching(&mut commands, WAIT, |key, payload| {
            (key == format!("crosswalk/v1/vehicle/{id}/command")).then(|| decode_command(payload))
        })
        .await;
        assert_eq!(command.vehicle_id, id);
        assert_eq!(command.perception_sequence, 1);
        assert_eq!(command.mode(), expected, "{id}");
        assert!(command.accel_mps2.is_finite());
    }
    vehicle.close().await.ok();
    controller.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_vehicles_each_get_their_own_answers_and_old_sequences_are_dropped() {
    let controller =
        RunningController::start(&["--instance-id", "two", "--stale-after-ms", "30000"]).await;
    let vehicle = peer(&[&controller.endpoint]).await;
    let (_sub, mut commands) = listen(&vehicle, "crosswalk/v1/vehicle/*/command").await;
    tokio::time::sleep(Duration::from_millis(200)).await;

    for seq in 1..=5 {
        send(&vehicle, &perception("left", seq, 30.0, 4.5, &[])).await;
        send(
            &vehicle,
            &perception("right", seq, 20.0, 4.5, &[(-1.0, 1.2)]),
        )
        .await;
    }
    // A stale one for "left": sequence 3 again, after 5.
    send(&vehicle, &perception("left", 3, 30.0, 4.5, &[])).await;
    send(&vehicle, &perception("left", 6, 30.0, 4.5, &[])).await;

    let mut left = Vec::new();
    let mut right = Vec::new();
    while left.last() != Some(&6) || right.last() != Some(&5) {
        let (key, payload) = tokio::time::timeout(WAIT, commands.recv())
            .await
            .ok()
            .flatten()
            .expect("commands");
        let command = decode_command(&payload);
        match command.vehicle_id.as_str() {
            "left" => {
                assert_eq!(key, "crosswalk/v1/vehicle/left/command");
                assert_eq!(command.mode(), wire::Mode::Driving);
                left.push(command.perception_sequence);
            }
            "right" => {
                assert_eq!(command.mode(), wire::Mode::Yielding);
                right.push(command.perception_sequence);
            }
            other => panic!("command for {other}"),
        }
    }
    // Perceptions that came faster than they were decided gave way to their vehicle's
    // newer one (coalesced): each vehicle's answers only go forward, the repeated 3 is
    // never answered twice, and every perception is accounted for.
    for answers in [&left, &right] {
        assert!(
            answers.windows(2).all(|w| w[1] > w[0]),
            "{left:?} {right:?}"
        );
    }
    assert!(left.iter().filter(|&&s| s == 3).count() <= 1, "{left:?}");
    let metrics = &controller.controller.metrics;
    let load = |c: &std::sync::atomic::AtomicU64| c.load(Ordering::Relaxed);
    assert_eq!(
        load(&metrics.perceptions_applied)
            + load(&metrics.perceptions_out_of_order)
            + load(&metrics.perceptions_coalesced),
        12
    );
    assert_eq!(
        load(&metrics.perceptions_applied),
        (left.len() + right.len()) as u64
    );
    vehicle.close().await.ok();
    controller.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn garbage_and_nan_put_the_vehicle_in_fail_safe_and_are_counted() {
    let controller =
        RunningController::start(&["--instance-id", "garbage", "--stale-after-ms", "30000"]).await;
    let vehicle = peer(&[&controller.endpoint]).await;
    let (_sub, mut commands) = listen(&vehicle, "crosswalk/v1/vehicle/*/command").await;
    let (_modes, mut modes) = listen(&vehicle, "crosswalk/v1/vehicle/*/mode").await;
    tokio::time::sleep(Duration::from_millis(200)).await;

    send(&vehicle, &perception("g", 1, 30.0, 4.5, &[])).await;
    send_raw(&vehicle, "g", b"\xff\xfe not protobuf".to_vec()).await;
    let fail_safe = next_matching(&mut commands, WAIT, |_, payload| {
        let c = decode_command(payload);
        (c.mode() == wire::Mode::FailSafe).then_some(c)
    })
    .await;
    assert!(fail_safe.accel_mps2 <= -2.0);
    let change = next_matching(&mut modes, WAIT, |_, payload| {
        wire::ModeChange::decode(payload).ok()
    })
    .await;
    assert_eq!(change.to_mode(), wire::Mode::FailSafe);
    let reason = change.reason.expect("reason");
    assert_eq!(
        (reason.cause.as_str(), reason.invalid_field.as_str()),
        ("invalid_input", "payload")
    );

    // Fresh valid input recovers; then NaN fails safe again.
    send(&vehicle, &perception("g", 2, 30.0, 4.5, &[])).await;
    next_matching(&mut commands, WAIT, |_, p| {
        (decode_command(p).mode() == wire::Mode::Driving).then_some(())
    })
    .await;
    let mut nan = perception("g", 3, 30.0, 4.5, &[]);
    nan.speed_mps = f64::NAN;
    send(&vehicle, &nan).await;
    let change = next_matching(&mut modes, WAIT, |_, payload| {
        wire::ModeChange::decode(payload)
            .ok()
            .filter(|c| c.to_mode() == wire::Mode::FailSafe)
    })
    .await;
    assert_eq!(change.reason.expect("reason").invalid_field, "speed_mps");

    let metrics = &controller.controller.metrics;
    assert_eq!(metrics.rejections("payload"), 1);
    assert_eq!(metrics.rejections("speed_mps"), 1);
    vehicle.close().await.ok();
    controller.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_service_also_works_as_a_zenoh_client() {
    // The test session plays the infrastructure: it listens, the controller connects
    // to it in client mode.
    let endpoint = format!("tcp/127.0.0.1:{}", crosswalk_tests::free_port());
    let mut config = zenoh::Config::default();
    for (key, value) in [
        ("mode", r#""peer""#.to_owned()),
        ("listen/endpoints", format!("[{endpoint:?}]")),
        ("scouting/multicast/enabled", "false".to_owned()),
    ] {
        config.insert_json5(key, &value).expect("config");
    }
    let infrastructure = zenoh::open(config).await.expect("open");
    let (_sub, mut commands) = listen(&infrastructure, "crosswalk/v1/vehicle/*/command").await;
    let controller = RunningController::start_on(
        &format!("tcp/127.0.0.1:{}", crosswalk_tests::free_port()),
        &crosswalk_tests::temp_dir("client"),
        &[
            "--instance-id",
            "client",
            "--mode",
            "client",
            "--connect",
            &endpoint,
            "--stale-after-ms",
            "30000",
        ],
    )
    .await;
    // Resend until the controller's subscription has reached us.
    let mut seq = 0;
    let command = loop {
        seq += 1;
        send(
            &infrastructure,
            &perception("via-client", seq, 30.0, 4.5, &[]),
        )
        .await;
        match tokio::time::timeout(Duration::from_millis(200), commands.recv()).await {
            Ok(Some((_, payload))) => break decode_command(&payload),
            _ if seq < 25 => continue,
            _ => panic!("no command through the client session"),
        }
    };
    assert_eq!(command.vehicle_id, "via-client");
    assert_eq!(command.mode(), wire::Mode::Driving);
    controller.stop().await;
    infrastructure.close().await.ok();
}
