//! Publishing decisions: a vehicle's command on its own key, or its batch source's
//! `CommandBatch`es; mode changes through the mode task.

use std::collections::HashMap;
use std::sync::atomic::Ordering;

use crosswalk_proto::Message;
use zenoh::pubsub::Publisher;
use zenoh::Wait;

use crate::fleet::Decision;

use super::batch_routes::{COMMAND_BATCH_BYTES, REPEATED_FIELD_OVERHEAD};
use super::modes::{log_mode_change, ModeEvent};
use super::Shared;

impl Shared {
    /// Publishes one decision: the command now, the mode change through the mode task;
    /// for a vehicle answered on ROS 2, on its ROS 2 topics instead.
    pub(super) fn publish(&self, decision: &Decision) {
        let metrics = &self.controller.metrics;
        if let Some(ros2) = self.ros2.as_ref().filter(|r| r.any()) {
            if let Some(endpoints) = ros2.get(decision.vehicle_id()) {
                let settings = self.controller.settings.snapshot();
                let wall_ns = self.controller.clock.now().wall_ns;
                let limit = settings.params().get().speed_limit_mps;
                return ros2.publish(&endpoints, decision, limit, wall_ns, metrics);
            }
        }
        let sent = self.commands.put(
            &self.session,
            &self.config,
            decision.vehicle_id(),
            decision.command.encode_to_vec(),
        );
        match sent {
            Ok(new_vehicle) => {
                if new_vehicle {
                    // Its mode publisher too, now rather than at its first mode change:
                    // each declaration makes every route be computed again, so a fleet
                    // settles once all its vehicles are declared.
                    let _ = self.modes.send(ModeEvent::Joined {
                        vehicle_id: decision.vehicle_id().to_owned(),
                    });
                }
                metrics.count_published([&decision.command]);
            }
            Err(err) => {
                metrics.publish_errors.fetch_add(1, Ordering::Relaxed);
                tracing::warn!(vehicle = %decision.vehicle_id(), error = %err, "command not published");
            }
        }
        if let Some(change) = &decision.mode_change {
            log_mode_change(decision.vehicle_id(), change);
            let _ = self.modes.send(ModeEvent::Changed {
                vehicle_id: decision.vehicle_id().to_owned(),
                payload: change.encode_to_vec(),
            });
        }
    }

    /// `decisions`' commands and mode changes as [`crosswalk_proto::CommandBatch`]es, in
    /// order, each at most [`COMMAND_BATCH_BYTES`].
    pub(super) fn publish_batch(
        &self,
        source: &str,
        publisher: &Publisher<'static>,
        decisions: Vec<Decision>,
    ) {
        let mut batch = crosswalk_proto::CommandBatch::default();
        let mut bytes = 0;
        for decision in decisions {
            let size = decision.command.encoded_len()
                + decision.mode_change.as_ref().map_or(0, |c| c.encoded_len())
                + 2 * REPEATED_FIELD_OVERHEAD;
            if bytes + size > COMMAND_BATCH_BYTES && !batch.commands.is_empty() {
                self.put_command_batch(source, publisher, std::mem::take(&mut batch));
                bytes = 0;
            }
            bytes += size;
            if let Some(change) = decision.mode_change {
                log_mode_change(&decision.command.vehicle_id, &change);
                batch.mode_changes.push(change);
            }
            batch.commands.push(decision.command);
        }
        if !batch.commands.is_empty() {
            self.put_command_batch(source, publisher, batch);
        }
    }

    fn put_command_batch(
        &self,
        source: &str,
        publisher: &Publisher<'static>,
        batch: crosswalk_proto::CommandBatch,
    ) {
        let metrics = &self.controller.metrics;
        match publisher.put(batch.encode_to_vec()).wait() {
            Ok(()) => {
                metrics.count_published(&batch.commands);
                metrics
                    .mode_changes_published
                    .fetch_add(batch.mode_changes.len() as u64, Ordering::Relaxed);
            }
            Err(err) => {
                metrics.publish_errors.fetch_add(1, Ordering::Relaxed);
                tracing::warn!(source = %source, error = %err, "command batch not published");
            }
        }
    }

    /// The watchdog's decisions: each through the batch its vehicle was last heard
    /// through, or on its own key.
    pub(super) fn publish_all(&self, decisions: Vec<Decision>) {
        if !self.any_batched() {
            for decision in &decisions {
                self.publish(decision);
            }
            return;
        }
        let batches = self.batches();
        let mut by_source: HashMap<&str, Vec<Decision>> = HashMap::new();
        let mut alone = Vec::new();
        for decision in decisions {
            match batches.vehicles.get(decision.vehicle_id()) {
                Some(source) => by_source.entry(&**source).or_default().push(decision),
                None => alone.push(decision),
            }
        }
        for (source, decisions) in by_source {
            if let Some((entry, _)) = batches.sources.get(source) {
                self.publish_batch(source, &entry.publisher, decisions);
            }
        }
        drop(batches);
        for decision in &alone {
            self.publish(decision);
        }
    }
}
