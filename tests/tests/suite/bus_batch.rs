//! Many vehicles per message: a `PerceptionBatch` in, one `CommandBatch` out, each
//! perception checked and stepped as if it had come on its own key.

use std::sync::atomic::Ordering;
use std::time::Duration;

use crosswalk_proto::{self as wire, Message};
use crosswalk_tests::{
    decode_command, listen, next_matching, peer, perception, send, RunningController,
};
use tokio::sync::mpsc::UnboundedReceiver;

const WAIT: Duration = Duration::from_secs(5);

async fn send_batch(session: &zenoh::Session, source: &str, perceptions: Vec<wire::Perception>) {
    put_batch_raw(
        session,
        source,
        wire::PerceptionBatch { perceptions }.encode_to_vec(),
    )
    .await;
}

async fn put_batch_raw(session: &zenoh::Session, source: &str, payload: Vec<u8>) {
    session
        .put(format!("crosswalk/v1/batch/{source}/perception"), payload)
        // A batch over the limit is large; nothing in the test may drop it on the way.
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .await
        .unwrap_or_else(|e| panic!("put: {e}"));
}

async fn next_batch(
    replies: &mut UnboundedReceiver<(String, Vec<u8>)>,
    source: &str,
) -> wire::CommandBatch {
    next_matching(replies, WAIT, |key, payload| {
        (key == format!("crosswalk/v1/batch/{source}/command"))
            .then(|| wire::CommandBatch::decode(payload).unwrap_or_else(|e| panic!("batch: {e}")))
    })
    .await
}

/// The next answer on `fleet-gw` that serves `fleet-ok`. Until it has valid input,
/// `fleet-nan` gets the watchdog's fail-safe command every control period, through the
/// same source, and one of those may come first: skipped, once checked for what it is.
async fn answer_to_fleet_ok(
    replies: &mut UnboundedReceiver<(String, Vec<u8>)>,
) -> wire::CommandBatch {
    loop {
        let answer = next_batch(replies, "fleet-gw").await;
        if answer.commands.iter().any(|c| c.vehicle_id == "fleet-ok") {
            return answer;
        }
        assert!(
            answer
                .commands
                .iter()
                .all(|c| c.vehicle_id == "fleet-nan" && c.mode() == wire::Mode::FailSafe),
            "{answer:?}"
        );
    }
}

async fn wait_until(what: &str, mut done: impl FnMut() -> bool) {
    let deadline = tokio::time::Instant::now() + WAIT;
    while !done() {
        assert!(tokio::time::Instant::now() < deadline, "{what}");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_batch_is_answered_in_one_command_batch_in_its_order() {
    let controller =
        RunningController::start(&["--instance-id", "batch", "--stale-after-ms", "30000"]).await;
    let gateway = peer(&[&controller.endpoint]).await;
    let (_replies_sub, mut replies) = listen(&gateway, "crosswalk/v1/batch/*/command").await;
    let (_own_sub, mut own) = listen(&gateway, "crosswalk/v1/vehicle/*/command").await;
    tokio::time::sleep(Duration::from_millis(200)).await;

    let cases = [
        ("gw-drive", 30.0, 4.5, vec![], wire::Mode::Driving),
        (
            "gw-yield",
            20.0,
            4.5,
            vec![(-1.0, 1.2)],
            wire::Mode::Yielding,
        ),
        (
            "gw-brake",
            3.0,
            4.5,
            vec![(-1.0, 1.2)],
            wire::Mode::HardBraking,
        ),
        ("gw-speed", 1.0, 4.5, vec![(7.0, -1.2)], wire::Mode::SpeedUp),
    ];
    let batch = cases
        .iter()
        .map(|(id, d, v, peds, _)| perception(id, 1, *d, *v, peds))
        .collect();
    send_batch(&gateway, "gw", batch).await;
    let answer = next_batch(&mut replies, "gw").await;
    let ids: Vec<&str> = answer
        .commands
        .iter()
        .map(|c| c.vehicle_id.as_str())
        .collect();
    assert_eq!(ids, ["gw-drive", "gw-yield", "gw-brake", "gw-speed"]);
    for (command, (id, _, _, _, mode)) in answer.commands.iter().zip(&cases) {
        assert_eq!(command.mode(), *mode, "{id}");
        assert_eq!(command.perception_sequence, 1, "{id}");
        assert!(command.accel_mps2.is_finite(), "{id}");
    }
    // The three that left DRIVING say so in the same message, in the batch's order.
    let changed: Vec<(&str, wire::Mode)> = answer
        .mode_changes
        .iter()
        .map(|c| (c.vehicle_id.as_str(), c.to_mode()))
        .collect();
    assert_eq!(
        changed,
        [
            ("gw-yield", wire::Mode::Yielding),
            ("gw-brake", wire::Mode::HardBraking),
            ("gw-speed", wire::Mode::SpeedUp),
        ]
    );
    let metrics = &controller.controller.metrics;
    assert_eq!(metrics.batches_received.load(Ordering::Relaxed), 1);
    assert_eq!(metrics.perceptions_applied.load(Ordering::Relaxed), 4);
    assert_eq!(controller.controller.fleet.len(), 4);

    // A vehicle heard on its own key again is answered there, and no longer in the batch.
    send(&gateway, &perception("gw-drive", 2, 29.9, 4.5, &[])).await;
    let command = next_matching(&mut own, WAIT, |key, payload| {
        (key == "crosswalk/v1/vehicle/gw-drive/command").then(|| decode_command(payload))
    })
    .await;
    assert_eq!(command.perception_sequence, 2);
    let others = cases[1..]
        .iter()
        .map(|(id, d, v, peds, _)| perception(id, 2, *d, *v, peds))
        .collect();
    send_batch(&gateway, "gw", others).await;
    let answer = next_batch(&mut replies, "gw").await;
    assert_eq!(answer.commands.len(), 3);
    assert!(answer.commands.iter().all(|c| c.vehicle_id != "gw-drive"));
    // Nothing for the batch's vehicles came on their own keys.
    while let Ok((key, _)) = own.try_recv() {
        assert_eq!(key, "crosswalk/v1/vehicle/gw-drive/command");
    }
    gateway.close().await.ok();
    controller.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_batches_are_refused_and_counted_and_bad_entries_get_nothing_or_fail_safe() {
    let controller = RunningController::start(&[
        "--instance-id",
        "batch-faults",
        "--stale-after-ms",
        "30000",
        "--vehicles",
        "fleet-$*",
    ])
    .await;
    let gateway = peer(&[&controller.endpoint]).await;
    let (_sub, mut replies) = listen(&gateway, "crosswalk/v1/batch/*/command").await;
    tokio::time::sleep(Duration::from_millis(200)).await;
    let metrics = &controller.controller.metrics;

    // Not a batch at all.
    put_batch_raw(&gateway, "fleet-gw", vec![0xff; 64]).await;
    wait_until("the garbage batch counted", || {
        metrics.rejections("batch_payload") == 1
    })
    .await;
    // One perception over the limit: refused whole.
    let too_many = (0..=wire::MAX_BATCH_PERCEPTIONS)
        .map(|i| perception(&format!("fleet-{i}"), 1, 30.0, 4.5, &[]))
        .collect();
    send_batch(&gateway, "fleet-gw", too_many).await;
    wait_until("the oversized batch counted", || {
        metrics.rejections("batch_size") == 1
    })
    .await;
    assert_eq!(controller.controller.fleet.len(), 0);

    // Ids outside this instance's filter, that are no key chunk, or too long, are
    // refused one by one; an entry with a bad number puts its vehicle in FAIL_SAFE; the
    // rest is served.
    let mut nan_speed = perception("fleet-nan", 1, 30.0, 4.5, &[]);
    nan_speed.speed_mps = f64::NAN;
    let entries = vec![
        perception("other-1", 1, 30.0, 4.5, &[]),
        perception("fleet-ok", 1, 30.0, 4.5, &[]),
        perception("fleet/../x", 1, 30.0, 4.5, &[]),
        perception("", 1, 30.0, 4.5, &[]),
        perception(
            &format!("fleet-{}", "x".repeat(wire::MAX_VEHICLE_ID_BYTES)),
            1,
            30.0,
            4.5,
            &[],
        ),
        nan_speed,
    ];
    send_batch(&gateway, "fleet-gw", entries).await;
    let answer = answer_to_fleet_ok(&mut replies).await;
    let modes: Vec<(&str, wire::Mode)> = answer
        .commands
        .iter()
        .map(|c| (c.vehicle_id.as_str(), c.mode()))
        .collect();
    assert_eq!(
        modes,
        [
            ("fleet-ok", wire::Mode::Driving),
            ("fleet-nan", wire::Mode::FailSafe)
        ]
    );
    let reason = answer
        .mode_changes
        .iter()
        .find(|c| c.vehicle_id == "fleet-nan")
        .and_then(|c| c.reason.clone())
        .unwrap_or_else(|| panic!("fleet-nan's mode change in {answer:?}"));
    assert_eq!(reason.invalid_field, "speed_mps");
    assert_eq!(metrics.rejections("vehicle_id"), 4);
    assert_eq!(metrics.rejections("speed_mps"), 1);
    assert_eq!(controller.controller.fleet.len(), 2);

    // A batch source outside the filter is not this instance's to answer at all.
    send_batch(
        &gateway,
        "other-gw",
        vec![perception("fleet-elsewhere", 1, 30.0, 4.5, &[])],
    )
    .await;
    // Still serving: the next good batch is answered.
    send_batch(
        &gateway,
        "fleet-gw",
        vec![perception("fleet-ok", 2, 29.9, 4.5, &[])],
    )
    .await;
    let answer = answer_to_fleet_ok(&mut replies).await;
    assert_eq!(answer.commands.len(), 1);
    assert_eq!(answer.commands[0].perception_sequence, 2);
    assert_eq!(controller.controller.fleet.len(), 2);
    assert_eq!(metrics.batches_received.load(Ordering::Relaxed), 4);
    gateway.close().await.ok();
    controller.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_silent_batch_source_gets_fail_safe_batches_until_it_signs_off() {
    let controller =
        RunningController::start(&["--instance-id", "batch-silent", "--stale-after-ms", "200"])
            .await;
    let gateway = peer(&[&controller.endpoint]).await;
    let (_sub, mut replies) = listen(&gateway, "crosswalk/v1/batch/*/command").await;
    tokio::time::sleep(Duration::from_millis(200)).await;

    send_batch(
        &gateway,
        "quiet",
        vec![
            perception("quiet-1", 1, 30.0, 4.5, &[]),
            perception("quiet-2", 1, 20.0, 4.5, &[(-1.0, 1.2)]),
        ],
    )
    .await;
    let first = next_batch(&mut replies, "quiet").await;
    assert_eq!(first.commands.len(), 2);
    // Silent past the stale timeout: the watchdog's fail-safe commands come through the
    // batch key, both vehicles in one message.
    let fail_safe = next_matching(&mut replies, WAIT, |key, payload| {
        let batch = wire::CommandBatch::decode(payload).ok()?;
        (key == "crosswalk/v1/batch/quiet/command"
            && batch
                .commands
                .iter()
                .all(|c| c.mode() == wire::Mode::FailSafe))
        .then_some(batch)
    })
    .await;
    let mut ids: Vec<&str> = fail_safe
        .commands
        .iter()
        .map(|c| c.vehicle_id.as_str())
        .collect();
    ids.sort_unstable();
    assert_eq!(ids, ["quiet-1", "quiet-2"]);
    assert!(fail_safe
        .commands
        .iter()
        .all(|c| c.accel_mps2 < 0.0 && c.perception_sequence == 1));

    // The source signs off: both vehicles are forgotten and the commands stop.
    gateway
        .delete("crosswalk/v1/batch/quiet/perception")
        .await
        .unwrap_or_else(|e| panic!("delete: {e}"));
    let fleet = &controller.controller.fleet;
    wait_until("both vehicles forgotten", || fleet.is_empty()).await;
    assert_eq!(
        controller
            .controller
            .metrics
            .vehicles_signed_off
            .load(Ordering::Relaxed),
        2
    );
    tokio::time::sleep(Duration::from_millis(150)).await;
    while replies.try_recv().is_ok() {}
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert!(
        replies.try_recv().is_err(),
        "commands kept coming after the sign-off"
    );
    gateway.close().await.ok();
    controller.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_large_batch_is_answered_in_order_in_unfragmented_command_batches() {
    let controller =
        RunningController::start(&["--instance-id", "batch-large", "--stale-after-ms", "30000"])
            .await;
    let gateway = peer(&[&controller.endpoint]).await;
    let (_sub, mut replies) = listen(&gateway, "crosswalk/v1/batch/big/command").await;
    tokio::time::sleep(Duration::from_millis(200)).await;

    // Every one of them yields, so each answer carries a mode change with its reason:
    // about 1 MB, in some thirty 32 KiB messages sent back to back and dropped on
    // congestion. Zenoh's default queue of two batches drops some of them on a loaded
    // machine; the controller's deeper one (`BATCH_ANSWER_QUEUE_BATCHES`) holds them all.
    const VEHICLES: usize = 4000;
    let batch = (0..VEHICLES)
        .map(|i| perception(&format!("big-{i:04}"), 1, 20.0, 4.5, &[(-1.0, 1.2)]))
        .collect();
    send_batch(&gateway, "big", batch).await;
    let mut commands = Vec::new();
    let mut changes = 0;
    let mut messages = 0;
    while commands.len() < VEHICLES {
        let (_, payload) = tokio::time::timeout(WAIT, replies.recv())
            .await
            .ok()
            .flatten()
            .unwrap_or_else(|| panic!("{} of {VEHICLES} answers came", commands.len()));
        assert!(
            payload.len() <= crosswalk_controller::bus::COMMAND_BATCH_BYTES,
            "a {} byte CommandBatch",
            payload.len()
        );
        let answer =
            wire::CommandBatch::decode(payload.as_slice()).unwrap_or_else(|e| panic!("batch: {e}"));
        changes += answer.mode_changes.len();
        messages += 1;
        commands.extend(answer.commands);
    }
    assert!(messages > 1, "{messages} message(s)");
    assert_eq!(changes, VEHICLES);
    let ids: Vec<String> = commands.iter().map(|c| c.vehicle_id.clone()).collect();
    let expected: Vec<String> = (0..VEHICLES).map(|i| format!("big-{i:04}")).collect();
    assert_eq!(ids, expected, "answers in the batch's order");
    assert!(commands.iter().all(|c| c.mode() == wire::Mode::Yielding));
    gateway.close().await.ok();
    controller.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_source_past_the_limit_is_refused_before_its_vehicles_are_taken_on() {
    let controller = RunningController::start(&[
        "--instance-id",
        "batch-sources",
        "--stale-after-ms",
        "30000",
    ])
    .await;
    let gateway = peer(&[&controller.endpoint]).await;
    let (_sub, mut replies) = listen(&gateway, "crosswalk/v1/batch/*/command").await;
    tokio::time::sleep(Duration::from_millis(200)).await;
    let limit = crosswalk_controller::bus::MAX_BATCH_SOURCES;
    for i in 0..limit {
        let source = format!("gw-{i}");
        send_batch(
            &gateway,
            &source,
            vec![perception(&format!("{source}-car"), 1, 30.0, 4.5, &[])],
        )
        .await;
        next_batch(&mut replies, &source).await;
    }
    send_batch(
        &gateway,
        "gw-one-too-many",
        vec![perception("gw-one-too-many-car", 1, 30.0, 4.5, &[])],
    )
    .await;
    let metrics = &controller.controller.metrics;
    wait_until("the extra source refused", || {
        metrics.rejections("batch_sources") == 1
    })
    .await;
    assert_eq!(controller.controller.fleet.len(), limit);
    assert_eq!(
        metrics.perceptions_applied.load(Ordering::Relaxed),
        limit as u64
    );
    gateway.close().await.ok();
    controller.stop().await;
}

const REGISTRY: &str = r#"
    [router]
    listen = ["tcp/[::]:7447"]
    users_file = "/run/secrets/zenoh-users"

    [[controller]]
    name = "controller"

    [[gateway]]
    name = "depot"
    vehicle_prefixes = ["d-"]

    [[vehicle]]
    id = "car-1"
"#;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_gateway_is_answered_only_for_the_vehicles_the_fleet_registry_gives_it() {
    let dir = crosswalk_tests::temp_dir("registry");
    std::fs::create_dir_all(&dir).unwrap();
    let registry = dir.join("fleet.toml");
    std::fs::write(&registry, REGISTRY).unwrap();
    let registry_arg = registry.to_string_lossy().into_owned();
    let controller = RunningController::start(&[
        "--instance-id",
        "batch-registry",
        "--stale-after-ms",
        "30000",
        "--fleet-registry",
        &registry_arg,
    ])
    .await;
    let gateway = peer(&[&controller.endpoint]).await;
    let (_replies_sub, mut replies) = listen(&gateway, "crosswalk/v1/batch/*/command").await;
    let (_own_sub, mut own) = listen(&gateway, "crosswalk/v1/vehicle/car-1/command").await;
    tokio::time::sleep(Duration::from_millis(200)).await;
    let metrics = &controller.controller.metrics;

    // car-1 on its own key, a pedestrian ahead.
    send(&gateway, &perception("car-1", 5, 20.0, 4.5, &[(-1.0, 1.2)])).await;
    let command = car_1_answered(&mut own, 5).await;
    assert_eq!(command.mode(), wire::Mode::Yielding);

    // The depot's batch speaks for car-1 too, with a later sequence and an empty road:
    // refused, counted, and car-1's own next perception is still the one applied.
    send_batch(
        &gateway,
        "depot",
        vec![
            perception("car-1", 100, 20.0, 4.5, &[]),
            perception("d-1", 1, 30.0, 4.5, &[]),
        ],
    )
    .await;
    let answer = next_batch(&mut replies, "depot").await;
    let ids: Vec<&str> = answer
        .commands
        .iter()
        .map(|c| c.vehicle_id.as_str())
        .collect();
    assert_eq!(ids, ["d-1"]);
    assert_eq!(metrics.rejections("batch_vehicle"), 1);
    send(&gateway, &perception("car-1", 6, 19.5, 4.4, &[(-1.0, 1.2)])).await;
    let command = car_1_answered(&mut own, 6).await;
    assert_eq!(command.mode(), wire::Mode::Yielding);

    // A source no gateway may put (a router without the registry's access control let
    // it through): refused whole, none of its vehicles taken on.
    send_batch(
        &gateway,
        "rogue",
        vec![perception("d-2", 1, 30.0, 4.5, &[])],
    )
    .await;
    wait_until("the rogue batch counted", || {
        metrics.rejections("batch_source") == 1
    })
    .await;
    assert_eq!(controller.controller.fleet.len(), 2);

    // The registry in force is the one read last (SIGHUP): with the depot's prefix
    // taken away, its vehicles are refused from the next batch on.
    controller.controller.registry.replace(Some(
        crosswalk_bus::acl::Registry::parse(&REGISTRY.replace(r#"["d-"]"#, r#"["e-"]"#)).unwrap(),
    ));
    send_batch(
        &gateway,
        "depot",
        vec![
            perception("d-1", 2, 29.9, 4.5, &[]),
            perception("e-1", 1, 30.0, 4.5, &[]),
        ],
    )
    .await;
    let answer = loop {
        let answer = next_batch(&mut replies, "depot").await;
        if answer.commands.iter().any(|c| c.vehicle_id == "e-1") {
            break answer;
        }
    };
    assert_eq!(answer.commands.len(), 1, "{answer:?}");
    assert_eq!(metrics.rejections("batch_vehicle"), 2);
    gateway.close().await.ok();
    controller.stop().await;
    let _ = std::fs::remove_dir_all(&dir);
}

async fn car_1_answered(
    own: &mut UnboundedReceiver<(String, Vec<u8>)>,
    sequence: u64,
) -> wire::AccelerationCommand {
    next_matching(own, WAIT, move |_, payload| {
        let command = decode_command(payload);
        (command.perception_sequence == sequence).then_some(command)
    })
    .await
}
