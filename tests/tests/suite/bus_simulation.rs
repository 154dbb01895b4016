//! What a simulator or a load test needs from the controller on the bus: the law on the
//! perception clock, a vehicle that signs off, the raw echo and the instance's info.

use std::time::Duration;

use crosswalk_proto as wire;
use crosswalk_tests::{
    decode_command, listen, next_matching, peer, perception, send, RunningController,
};
use zenoh::Wait;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn on_the_perception_clock_the_law_runs_on_the_senders_stamps() {
    let controller = RunningController::start(&[
        "--instance-id",
        "sim-clock",
        "--law-clock",
        "perception",
        "--stale-after-ms",
        "30000",
    ])
    .await;
    let vehicle = peer(&[&controller.endpoint]).await;
    let (_sub, mut commands) = listen(&vehicle, "crosswalk/v1/vehicle/replay/command").await;
    tokio::time::sleep(Duration::from_millis(200)).await;

    let mut first = perception("replay", 1, 30.0, 4.5, &[]);
    first.stamp_ns = 10_000_000_000;
    send(&vehicle, &first).await;
    let answer = next_matching(&mut commands, Duration::from_secs(5), |_, p| {
        Some(decode_command(p))
    })
    .await;
    assert_eq!(answer.mode(), wire::Mode::Driving);

    // A later sequence with an earlier stamp: the sender's time ran backwards, which on
    // the perception clock is the law's time running backwards.
    let mut second = perception("replay", 2, 29.9, 4.5, &[]);
    second.stamp_ns = 9_000_000_000;
    send(&vehicle, &second).await;
    let answer = next_matching(&mut commands, Duration::from_secs(5), |_, p| {
        let c = decode_command(p);
        (c.perception_sequence == 2).then_some(c)
    })
    .await;
    assert_eq!(answer.mode(), wire::Mode::FailSafe);
    controller.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn on_the_local_clock_sender_stamps_do_not_matter() {
    let controller =
        RunningController::start(&["--instance-id", "local-clock", "--stale-after-ms", "30000"])
            .await;
    let vehicle = peer(&[&controller.endpoint]).await;
    let (_sub, mut commands) = listen(&vehicle, "crosswalk/v1/vehicle/road/command").await;
    tokio::time::sleep(Duration::from_millis(200)).await;
    for (sequence, stamp_ns) in [(1, 10_000_000_000), (2, 9_000_000_000)] {
        let mut p = perception("road", sequence, 30.0, 4.5, &[]);
        p.stamp_ns = stamp_ns;
        send(&vehicle, &p).await;
        let answer = next_matching(&mut commands, Duration::from_secs(5), |_, p| {
            let c = decode_command(p);
            (c.perception_sequence == sequence).then_some(c)
        })
        .await;
        assert_eq!(answer.mode(), wire::Mode::Driving, "sequence {sequence}");
    }
    controller.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_vehicle_that_deletes_its_perception_key_is_forgotten_at_once() {
    let controller = RunningController::start(&[
        "--instance-id",
        "sign-off",
        "--stale-after-ms",
        "50",
        "--control-rate-hz",
        "50",
    ])
    .await;
    let vehicle = peer(&[&controller.endpoint]).await;
    let (_sub, mut commands) = listen(&vehicle, "crosswalk/v1/vehicle/parked/command").await;
    tokio::time::sleep(Duration::from_millis(200)).await;
    send(&vehicle, &perception("parked", 1, 30.0, 4.5, &[])).await;
    next_matching(&mut commands, Duration::from_secs(5), |_, p| {
        Some(decode_command(p))
    })
    .await;
    // Silent past the stale timeout: the watchdog fail-safes it.
    let fail_safe = next_matching(&mut commands, Duration::from_secs(5), |_, p| {
        let c = decode_command(p);
        (c.mode() == wire::Mode::FailSafe).then_some(c)
    })
    .await;
    assert!(fail_safe.accel_mps2 <= 0.0);

    vehicle
        .delete("crosswalk/v1/vehicle/parked/perception")
        .await
        .unwrap_or_else(|e| panic!("delete: {e}"));
    tokio::time::sleep(Duration::from_millis(300)).await;
    while commands.try_recv().is_ok() {}
    // Four control periods of silence: no more fail-safe commands for it.
    tokio::time::sleep(Duration::from_millis(200)).await;
    assert!(
        commands.try_recv().is_err(),
        "commands still flow after the vehicle signed off"
    );
    let http = controller.http;
    let listed: serde_json::Value = reqwest::get(format!("http://{http}/v1/vehicles"))
        .await
        .unwrap_or_else(|e| panic!("GET: {e}"))
        .json()
        .await
        .unwrap_or_else(|e| panic!("json: {e}"));
    assert!(
        !listed.to_string().contains("parked"),
        "still listed: {listed}"
    );
    let metrics = reqwest::get(format!("http://{http}/metrics"))
        .await
        .unwrap_or_else(|e| panic!("GET: {e}"))
        .text()
        .await
        .unwrap_or_else(|e| panic!("text: {e}"));
    assert!(
        metrics.contains("crosswalk_vehicles_signed_off_total 1"),
        "{metrics}"
    );
    controller.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_controller_echoes_pings_and_describes_itself() {
    let controller = RunningController::start(&["--instance-id", "diag"]).await;
    let client = peer(&[&controller.endpoint]).await;
    let (_sub, mut pongs) = listen(&client, "crosswalk/v1/controller/diag/pong").await;
    tokio::time::sleep(Duration::from_millis(200)).await;
    let payload: Vec<u8> = (0..120u8).collect();
    client
        .put("crosswalk/v1/controller/diag/ping", payload.clone())
        .await
        .unwrap_or_else(|e| panic!("put: {e}"));
    let echoed = next_matching(&mut pongs, Duration::from_secs(5), |_, p| Some(p.to_vec())).await;
    assert_eq!(echoed, payload);

    let replies = client
        .get("crosswalk/v1/controller/diag/info")
        .timeout(Duration::from_secs(5))
        .wait()
        .unwrap_or_else(|e| panic!("get: {e}"));
    let reply = replies
        .recv_async()
        .await
        .unwrap_or_else(|e| panic!("no info: {e}"));
    let sample = reply.result().unwrap_or_else(|_| panic!("error reply"));
    let info: serde_json::Value = serde_json::from_slice(&sample.payload().to_bytes())
        .unwrap_or_else(|e| panic!("info json: {e}"));
    assert_eq!(info["instance_id"], "diag");
    assert_eq!(info["law_clock"], "local");
    assert_eq!(info["params"]["decision"], "guarded");
    assert!(
        info["rss_bytes"].as_u64().unwrap_or(0) > 1_000_000,
        "{info}"
    );
    // What a load test divides: the process's CPU time so far, and no perception yet.
    let cpu_s = info["cpu_seconds"].as_f64().unwrap_or(-1.0);
    assert!((0.0..60.0).contains(&cpu_s), "{info}");
    assert_eq!(info["perceptions_applied"], 0, "{info}");
    controller.stop().await;
}
