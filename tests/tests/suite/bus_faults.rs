//! Faults on the wire, against a running controller on loopback: perception duplicated,
//! delayed past a newer one, in a burst, with a clock that jumps; a vehicle that goes
//! silent in the middle of a yield; ten thousand vehicles appearing at once; a vehicle id
//! past the length limit.

use std::collections::BTreeSet;
use std::sync::atomic::Ordering;
use std::time::Duration;

use crosswalk_proto::{self as wire, Message};
use crosswalk_tests::{
    decode_command, listen, next_matching, peer, perception, send, RunningController,
};
use zenoh::qos::CongestionControl;

const WAIT: Duration = Duration::from_secs(10);

/// The command that answers perception `seq`.
async fn answer_to(
    rx: &mut tokio::sync::mpsc::UnboundedReceiver<(String, Vec<u8>)>,
    seq: u64,
) -> wire::AccelerationCommand {
    next_matching(rx, WAIT, |_, p| {
        let c = decode_command(p);
        (c.perception_sequence == seq).then_some(c)
    })
    .await
}

/// Every command received within `quiet` of the previous one, decoded.
async fn drain(
    rx: &mut tokio::sync::mpsc::UnboundedReceiver<(String, Vec<u8>)>,
    quiet: Duration,
) -> Vec<wire::AccelerationCommand> {
    let mut out = Vec::new();
    while let Ok(Some((_, payload))) = tokio::time::timeout(quiet, rx.recv()).await {
        out.push(decode_command(&payload));
    }
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn duplicated_and_late_perceptions_get_no_second_answer() {
    let controller =
        RunningController::start(&["--instance-id", "dup", "--stale-after-ms", "30000"]).await;
    let vehicle = peer(&[&controller.endpoint]).await;
    let (_sub, mut commands) = listen(&vehicle, "crosswalk/v1/vehicle/dup/command").await;
    tokio::time::sleep(Duration::from_millis(200)).await;

    // Each message twice (a retransmitting link), then 4 arriving after 5 (a slow path).
    for seq in [1, 1, 2, 2, 3, 3, 5, 4, 6] {
        send(&vehicle, &perception("dup", seq, 30.0, 4.5, &[])).await;
    }
    let mut answered = Vec::new();
    while answered.last() != Some(&6) {
        let c = next_matching(&mut commands, WAIT, |_, p| Some(decode_command(p))).await;
        assert_eq!(c.mode(), wire::Mode::Driving);
        answered.push(c.perception_sequence);
    }
    answered.extend(
        drain(&mut commands, Duration::from_millis(300))
            .await
            .iter()
            .map(|c| c.perception_sequence),
    );
    // At most one answer per new sequence, never backwards; 4 after 5 is never answered.
    // A repeat or a late one is dropped as out of order, or, if a newer perception came
    // while it waited, gave way to it (coalesced), as did perceptions that came faster
    // than they were decided: every one of the nine is accounted for.
    assert!(answered.windows(2).all(|w| w[1] > w[0]), "{answered:?}");
    assert!(!answered.contains(&4), "{answered:?}");
    let metrics = &controller.controller.metrics;
    let load = |c: &std::sync::atomic::AtomicU64| c.load(Ordering::Relaxed);
    assert_eq!(load(&metrics.perceptions_applied), answered.len() as u64);
    assert_eq!(
        load(&metrics.perceptions_applied)
            + load(&metrics.perceptions_out_of_order)
            + load(&metrics.perceptions_coalesced),
        9
    );
    vehicle.close().await.ok();
    controller.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_burst_is_answered_with_its_newest_and_never_backwards() {
    let controller =
        RunningController::start(&["--instance-id", "burst", "--stale-after-ms", "30000"]).await;
    let vehicle = peer(&[&controller.endpoint]).await;
    let (_sub, mut commands) = listen(&vehicle, "crosswalk/v1/vehicle/burst/command").await;
    tokio::time::sleep(Duration::from_millis(200)).await;

    // 2,000 perceptions as fast as the session takes them: a sensor that buffered
    // through a stall and flushes at once. Sent blocking, so none is lost on the way in.
    const BURST: u64 = 2_000;
    for seq in 1..=BURST {
        let d = 40.0 - seq as f64 * 0.01;
        let p = perception("burst", seq, d, 4.5, &[(-1.0, 1.2)]);
        vehicle
            .put("crosswalk/v1/vehicle/burst/perception", p.encode_to_vec())
            .congestion_control(CongestionControl::Block)
            .await
            .unwrap_or_else(|e| panic!("put: {e}"));
    }
    // Each perception is decided or gives way, while it waits, to a newer one of the
    // same vehicle (coalesced): the law never works through the backlog.
    let metrics = &controller.controller.metrics;
    let taken = || {
        metrics.perceptions_applied.load(Ordering::Relaxed)
            + metrics.perceptions_coalesced.load(Ordering::Relaxed)
    };
    let deadline = tokio::time::Instant::now() + WAIT;
    while taken() < BURST && tokio::time::Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert_eq!(taken(), BURST);
    // Commands are sent latest-wins (a full queue drops the older), so some answers of
    // a burst may be skipped, but never one older than an answer already sent.
    let answered: Vec<u64> = drain(&mut commands, Duration::from_millis(500))
        .await
        .iter()
        .map(|c| {
            assert!(c.accel_mps2.is_finite());
            assert_ne!(c.mode(), wire::Mode::FailSafe, "{c:?}");
            c.perception_sequence
        })
        .collect();
    assert!(!answered.is_empty());
    assert!(
        answered.windows(2).all(|w| w[1] > w[0]),
        "answers went backwards"
    );
    // And the vehicle is answered as ever once the burst is over.
    send(
        &vehicle,
        &perception("burst", BURST + 1, 20.0, 4.5, &[(-1.0, 1.2)]),
    )
    .await;
    let c = next_matching(&mut commands, WAIT, |_, p| Some(decode_command(p))).await;
    assert_eq!(c.perception_sequence, BURST + 1);
    assert_eq!(c.mode(), wire::Mode::Yielding);
    vehicle.close().await.ok();
    controller.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_sender_clock_that_jumps_back_fails_safe_then_recovers() {
    // On the perception clock the law runs on the sender's stamps, so a jump is seen.
    let controller = RunningController::start(&[
        "--instance-id",
        "jump",
        "--stale-after-ms",
        "30000",
        "--law-clock",
        "perception",
    ])
    .await;
    let vehicle = peer(&[&controller.endpoint]).await;
    let (_sub, mut commands) = listen(&vehicle, "crosswalk/v1/vehicle/jump/command").await;
    let (_modes, mut modes) = listen(&vehicle, "crosswalk/v1/vehicle/jump/mode").await;
    tokio::time::sleep(Duration::from_millis(200)).await;

    let at = |seq: u64, stamp_s: f64| {
        let mut p = perception("jump", seq, 30.0, 4.5, &[]);
        p.stamp_ns = (stamp_s * 1e9) as u64;
        p
    };
    // Each perception answered before the next goes, as at a sensor's rate: sent
    // together, the controller would decide only the newest of them.
    send(&vehicle, &at(1, 100.0)).await;
    answer_to(&mut commands, 1).await;
    send(&vehicle, &at(2, 100.02)).await;
    answer_to(&mut commands, 2).await;
    // The clock steps back an hour.
    send(&vehicle, &at(3, 100.02 - 3600.0)).await;
    let change = next_matching(&mut modes, WAIT, |_, payload| {
        wire::ModeChange::decode(payload)
            .ok()
            .filter(|c| c.to_mode() == wire::Mode::FailSafe)
    })
    .await;
    assert_eq!(change.reason.expect("reason").cause, "clock_went_backwards");
    let braked = next_matching(&mut commands, WAIT, |_, p| {
        let c = decode_command(p);
        (c.perception_sequence == 3).then_some(c)
    })
    .await;
    assert_eq!(braked.mode(), wire::Mode::FailSafe);
    assert!(braked.accel_mps2 <= -2.0, "{braked:?}");
    // From the new clock on, fresh input drives again; a jump forward by a day is
    // just a long tick.
    send(&vehicle, &at(4, 100.04 - 3600.0)).await;
    answer_to(&mut commands, 4).await;
    send(&vehicle, &at(5, 100.04 + 86_400.0)).await;
    let c = next_matching(&mut commands, WAIT, |_, p| {
        let c = decode_command(p);
        (c.perception_sequence == 5).then_some(c)
    })
    .await;
    assert_eq!(c.mode(), wire::Mode::Driving);
    assert!(
        c.accel_mps2.is_finite() && c.accel_mps2.abs() <= 2.0,
        "{c:?}"
    );
    vehicle.close().await.ok();
    controller.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_vehicle_silent_mid_yield_brakes_to_stop_before_the_line() {
    let controller = RunningController::start(&[
        "--instance-id",
        "silent",
        "--stale-after-ms",
        "200",
        "--control-rate-hz",
        "50",
    ])
    .await;
    let vehicle = peer(&[&controller.endpoint]).await;
    let (_sub, mut commands) = listen(&vehicle, "crosswalk/v1/vehicle/silent/command").await;
    tokio::time::sleep(Duration::from_millis(200)).await;

    // Yielding to a pedestrian, 6 m before the stopping point at 4.5 m/s: a_cmf stops
    // in 5.06 m. Then the perception stops coming.
    send(&vehicle, &perception("silent", 1, 6.0, 4.5, &[(-1.0, 1.2)])).await;
    let yielding = next_matching(&mut commands, WAIT, |_, p| Some(decode_command(p))).await;
    assert_eq!(yielding.mode(), wire::Mode::Yielding);

    let mut fail_safe = Vec::new();
    // Stopping from 4.5 m/s at about a_cmf takes some 2.3 s: 150 commands at 50 Hz.
    while fail_safe.len() < 150 {
        let c = next_matching(&mut commands, WAIT, |_, p| Some(decode_command(p))).await;
        assert_eq!(c.mode(), wire::Mode::FailSafe, "{c:?}");
        fail_safe.push(c);
    }
    // It brakes on its dead-reckoned state: at least a_cmf while it believes it rolls,
    // then holds (0) once it believes it is at rest; never anything positive.
    assert!(fail_safe.iter().all(|c| c.accel_mps2 <= 0.0));
    assert!(fail_safe[0].accel_mps2 <= -2.0, "{:?}", fail_safe[0]);
    // Braking at what it commanded from 6 m and 4.5 m/s, the car stops before d = 0:
    // integrate the commands as the vehicle would (20 ms each).
    let (mut d, mut v) = (6.0_f64, 4.5_f64);
    let first_stamp = yielding.stamp_ns;
    let mut previous = (first_stamp, yielding.accel_mps2);
    for c in &fail_safe {
        let dt = (c.stamp_ns - previous.0) as f64 / 1e9;
        let a = previous.1;
        let t_stop = if a < 0.0 { (v / -a).min(dt) } else { dt };
        d -= v * t_stop + 0.5 * a * t_stop * t_stop;
        v = (v + a * t_stop).max(0.0);
        previous = (c.stamp_ns, c.accel_mps2);
    }
    assert!(v <= 1e-9, "still rolling at {v} m/s");
    // When a_cmf alone would overrun (here by some 5 cm), the brake is sized to stop
    // exactly at the line, so the reconstruction lands on it give or take rounding and
    // the microseconds between the controller's monotonic and wall-clock reads.
    assert!(d >= -1e-3, "stopped {:.4} m past the stopping point", -d);
    vehicle.close().await.ok();
    controller.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ten_thousand_vehicles_at_once_are_served_or_refused_and_counted() {
    // Admitting a vehicle declares its keys, and zenoh matches each declaration against
    // every key already declared: the admissions cost the square of the capacity, so it
    // is kept to what a slow, busy CI machine gets through well inside the stale timeout.
    const CAPACITY: usize = 2_000;
    const ARRIVING: usize = 10_000;
    let capacity = CAPACITY.to_string();
    let controller = RunningController::start(&[
        "--instance-id",
        "crowd",
        "--stale-after-ms",
        "60000",
        "--forget-after-s",
        "120",
        "--max-vehicles",
        capacity.as_str(),
    ])
    .await;
    let vehicle = peer(&[&controller.endpoint]).await;
    let (sub, mut commands) = listen(&vehicle, "crosswalk/v1/vehicle/*/command").await;
    tokio::time::sleep(Duration::from_millis(200)).await;

    for i in 0..ARRIVING {
        send(
            &vehicle,
            &perception(&format!("crowd-{i}"), 1, 30.0, 4.5, &[]),
        )
        .await;
    }
    // Each vehicle is served (up to the capacity), refused because the controller fell
    // behind its lag budget taking the crowd on (a refusal command: the vehicle brakes on
    // its own), or refused for capacity (no command): every one counted, none lost.
    let metrics = &controller.controller.metrics;
    let settled = || {
        metrics.perceptions_applied.load(Ordering::Relaxed)
            + metrics.vehicles_refused.load(Ordering::Relaxed)
            + metrics.rejections("capacity")
    };
    let mut served = BTreeSet::new();
    let mut refused = BTreeSet::new();
    let deadline = tokio::time::Instant::now() + Duration::from_secs(120);
    while settled() < ARRIVING as u64 && tokio::time::Instant::now() < deadline {
        if let Ok(Some((_, payload))) =
            tokio::time::timeout(Duration::from_millis(500), commands.recv()).await
        {
            let c = decode_command(&payload);
            if c.refusal() == wire::Refusal::Overload {
                assert_eq!((c.mode(), c.sequence), (wire::Mode::FailSafe, 0), "{c:?}");
                refused.insert(c.vehicle_id);
            } else {
                assert_eq!(c.mode(), wire::Mode::Driving, "{c:?}");
                served.insert(c.vehicle_id);
            }
        }
    }
    assert_eq!(settled(), ARRIVING as u64);
    let fleet = controller.controller.fleet.len();
    assert!((1..=CAPACITY).contains(&fleet), "{fleet} served");
    assert_eq!(
        metrics.perceptions_applied.load(Ordering::Relaxed),
        fleet as u64
    );
    // Commands are dropped rather than queued when the link is congested, so some
    // answers may not arrive; none went to a vehicle both served and refused.
    assert!(served.len() <= fleet && !served.is_empty());
    assert!(refused.len() as u64 <= metrics.vehicles_refused.load(Ordering::Relaxed));
    assert!(served.is_disjoint(&refused));
    let known = served.iter().next().cloned().unwrap_or_default();
    // Still serving: a vehicle it knows gets answered again. Like a real vehicle, it
    // keeps sending: one best-effort perception may be dropped while the controller is
    // still working through the crowd it refused, and the point is that it answers.
    // Only its commands are listened to now: should the crowd have gone stale on a slow
    // machine, its fail-safe commands (the fleet's worth every control period) would
    // bury the answer in the wildcard's queue.
    drop(sub);
    drop(commands);
    let (_known, mut known_commands) =
        listen(&vehicle, &format!("crosswalk/v1/vehicle/{known}/command")).await;
    let mut answered_again = false;
    for sequence in 2..32u64 {
        send(&vehicle, &perception(&known, sequence, 29.0, 4.5, &[])).await;
        let answer = tokio::time::timeout(Duration::from_secs(1), async {
            while let Some((_, payload)) = known_commands.recv().await {
                if decode_command(&payload).perception_sequence >= 2 {
                    return true;
                }
            }
            false
        })
        .await;
        if answer == Ok(true) {
            answered_again = true;
            break;
        }
    }
    assert!(
        answered_again,
        "{known} got no answer to 30 perceptions, one a second, after the crowd"
    );
    vehicle.close().await.ok();
    controller.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_vehicle_id_past_the_length_limit_gets_no_state_and_no_command() {
    let controller =
        RunningController::start(&["--instance-id", "long-ids", "--stale-after-ms", "30000"]).await;
    let vehicle = peer(&[&controller.endpoint]).await;
    let (_sub, mut commands) = listen(&vehicle, "crosswalk/v1/vehicle/*/command").await;
    tokio::time::sleep(Duration::from_millis(200)).await;
    let longest = "v".repeat(wire::MAX_VEHICLE_ID_BYTES);
    let too_long = "v".repeat(wire::MAX_VEHICLE_ID_BYTES + 1);
    send(&vehicle, &perception(&too_long, 1, 30.0, 4.5, &[])).await;
    send(&vehicle, &perception(&longest, 1, 30.0, 4.5, &[])).await;
    let answered = next_matching(&mut commands, WAIT, |key, payload| {
        (key == format!("crosswalk/v1/vehicle/{longest}/command")).then(|| decode_command(payload))
    })
    .await;
    assert_eq!(answered.mode(), wire::Mode::Driving);
    let metrics = &controller.controller.metrics;
    assert_eq!(metrics.rejections("vehicle_id"), 1);
    assert_eq!(controller.controller.fleet.len(), 1);
    while let Ok((key, _)) = commands.try_recv() {
        assert!(!key.contains(&too_long), "{key}");
    }
    vehicle.close().await.ok();
    controller.stop().await;
}
