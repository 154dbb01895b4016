//! The stale-input watchdog over the bus: FAIL_SAFE within one control period after the
//! timeout, commands flowing at the control rate until fresh input returns.

use std::time::Duration;

use crosswalk_proto as wire;
use crosswalk_tests::{
    decode_command, listen, next_matching, peer, perception, send, RunningController,
};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn silence_fails_safe_within_a_control_period_of_the_timeout() {
    let controller = RunningController::start(&[
        "--instance-id",
        "watchdog",
        "--stale-after-ms",
        "200",
        "--control-rate-hz",
        "50",
    ])
    .await;
    let vehicle = peer(&[&controller.endpoint]).await;
    let (_sub, mut commands) = listen(&vehicle, "crosswalk/v1/vehicle/quiet/command").await;
    tokio::time::sleep(Duration::from_millis(200)).await;

    send(&vehicle, &perception("quiet", 1, 30.0, 4.5, &[])).await;
    let last_fresh = next_matching(&mut commands, Duration::from_secs(5), |_, p| {
        Some(decode_command(p))
    })
    .await;
    assert_eq!(last_fresh.mode(), wire::Mode::Driving);

    // Then nothing: the service's own stamps say when it noticed.
    let mut fail_safe = Vec::new();
    while fail_safe.len() < 10 {
        let c = next_matching(&mut commands, Duration::from_secs(5), |_, p| {
            Some(decode_command(p))
        })
        .await;
        assert_eq!(c.mode(), wire::Mode::FailSafe);
        assert!(c.accel_mps2 <= 0.0);
        fail_safe.push(c);
    }
    let first_after_ms = (fail_safe[0].stamp_ns - last_fresh.stamp_ns) as f64 / 1e6;
    // 200 ms timeout + one 20 ms period; the slack is for a loaded CI machine.
    assert!(
        first_after_ms >= 200.0,
        "failed safe after {first_after_ms} ms"
    );
    assert!(
        first_after_ms <= 200.0 + 20.0 + 100.0,
        "failed safe after {first_after_ms} ms"
    );
    // Ten fail-safe commands at 50 Hz span about 180 ms.
    let span_ms = (fail_safe[9].stamp_ns - fail_safe[0].stamp_ns) as f64 / 1e6;
    assert!(
        (120.0..=400.0).contains(&span_ms),
        "ten fail-safe commands over {span_ms} ms"
    );
    assert!(fail_safe.windows(2).all(|w| w[1].sequence > w[0].sequence));

    send(&vehicle, &perception("quiet", 2, 29.0, 4.0, &[])).await;
    next_matching(&mut commands, Duration::from_secs(5), |_, p| {
        (decode_command(p).mode() == wire::Mode::Driving).then_some(())
    })
    .await;
    vehicle.close().await.ok();
    controller.stop().await;
}
