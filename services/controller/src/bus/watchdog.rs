//! The stale-input watchdog: every control period, a fail-safe command for each vehicle
//! without a fresh valid perception, and forgetting the vehicles silent too long.

use std::sync::atomic::Ordering;
use std::sync::Arc;

use tokio::sync::watch;

use super::modes::ModeEvent;
use super::Shared;

/// Every control period: fail-safe commands for vehicles whose input went stale.
pub(super) async fn run(shared: Arc<Shared>, mut stopped: watch::Receiver<bool>) {
    let mut interval = tokio::time::interval(shared.config.control_period);
    interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    loop {
        tokio::select! {
            _ = interval.tick() => {}
            _ = stopped.changed() => return,
        }
        let controller = &shared.controller;
        let settings = controller.settings.snapshot();
        let (decisions, forgotten) = controller.fleet.on_tick(&settings, controller.clock.now());
        shared.publish_all(decisions);
        for vehicle_id in forgotten {
            controller
                .metrics
                .vehicles_forgotten
                .fetch_add(1, Ordering::Relaxed);
            tracing::info!(vehicle = %vehicle_id, "vehicle silent too long: forgotten");
            shared.commands.forget(&vehicle_id);
            shared.queue.forget(&vehicle_id);
            if let Some(ros2) = &shared.ros2 {
                ros2.forget(&vehicle_id);
            }
            if shared.any_batched() {
                shared.unroute(&vehicle_id);
            }
            let _ = shared.modes.send(ModeEvent::Forgotten { vehicle_id });
        }
    }
}
