//! Perceptions in: on a vehicle's own key, and in a source's `PerceptionBatch`.

use std::sync::atomic::Ordering;
use std::sync::Arc;

use crosswalk_bus::keys::is_vehicle_id;
use crosswalk_bus::wire::decode_batch;
use crosswalk_law::InputField;
use zenoh::key_expr::KeyExpr;
use zenoh::sample::{Sample, SampleKind};

use crate::fleet::{Decision, PerceptionOutcome};
use crate::metrics::Rejection;

use super::batch_routes::MAX_BATCH_SOURCES;
use super::modes::ModeEvent;
use super::{Controller, Shared};

/// What became of one perception, ready to publish (or nothing to publish).
pub(super) fn counted_decision(
    controller: &Controller,
    vehicle_id: &str,
    outcome: PerceptionOutcome,
) -> Option<Decision> {
    let metrics = &controller.metrics;
    match outcome {
        PerceptionOutcome::Applied(decision) => {
            metrics.perceptions_applied.fetch_add(1, Ordering::Relaxed);
            Some(decision)
        }
        PerceptionOutcome::Rejected {
            decision,
            field,
            log,
        } => {
            metrics.count_rejection(Rejection::Invalid(field));
            if log {
                tracing::warn!(vehicle = %vehicle_id, field = field.as_str(), "perception rejected: vehicle in FAIL_SAFE");
            }
            Some(decision)
        }
        PerceptionOutcome::OutOfOrder {
            last_applied,
            received,
        } => {
            metrics
                .perceptions_out_of_order
                .fetch_add(1, Ordering::Relaxed);
            tracing::debug!(vehicle = %vehicle_id, last_applied, received, "out-of-order perception dropped");
            None
        }
        PerceptionOutcome::OverCapacity => {
            metrics.count_rejection(Rejection::Capacity);
            tracing::debug!(vehicle = %vehicle_id, "fleet full: perception dropped");
            None
        }
    }
}

impl Shared {
    /// The vehicle signs off (parked, or a simulated crossing over): no fail-safe commands
    /// for it until the forget timeout.
    pub(super) fn sign_off(&self, vehicle_id: &str) {
        let controller = &self.controller;
        if controller.fleet.forget(vehicle_id) {
            self.commands.forget(vehicle_id);
            controller
                .metrics
                .vehicles_signed_off
                .fetch_add(1, Ordering::Relaxed);
            tracing::debug!(vehicle = %vehicle_id, "vehicle signed off");
            let _ = self.modes.send(ModeEvent::Forgotten {
                vehicle_id: vehicle_id.to_owned(),
            });
        }
    }

    pub(super) fn on_sample(&self, sample: &Sample) {
        let controller = &self.controller;
        controller
            .metrics
            .perceptions_received
            .fetch_add(1, Ordering::Relaxed);
        let Some(vehicle_id) = self.config.keys.vehicle_of(sample.key_expr().as_str()) else {
            return;
        };
        if !is_vehicle_id(vehicle_id) {
            // No state for it: a flood of long ids must not grow the fleet's memory.
            controller
                .metrics
                .count_rejection(Rejection::Invalid(InputField::VehicleId));
            return;
        }
        if self.any_batched() {
            // Heard on its own key again: answered there from now on.
            self.unroute(vehicle_id);
        }
        if let Some(ros2) = self.ros2.as_ref().filter(|r| r.any()) {
            ros2.forget(vehicle_id);
        }
        if sample.kind() == SampleKind::Delete {
            // Through the queue, so it comes after the perceptions before it.
            self.file_sign_off(vehicle_id);
            return;
        }
        self.file_perception(vehicle_id, &sample.payload().to_bytes());
    }

    fn refuse_batch(&self, source: &str, rejection: Rejection, detail: &str) {
        self.controller.metrics.count_rejection(rejection);
        let now = self.controller.clock.now().mono_ns;
        let last = self.last_batch_warning_ns.load(Ordering::Relaxed);
        if last == 0 || now.saturating_sub(last) >= 1_000_000_000 {
            self.last_batch_warning_ns
                .store(now.max(1), Ordering::Relaxed);
            tracing::warn!(source = %source, reason = %detail, "perception batch, or a perception in it, refused");
        }
    }

    /// Whether this instance serves `vehicle_id`: one key chunk its filter admits.
    pub(super) fn serves(&self, vehicle_id: &str) -> bool {
        if !is_vehicle_id(vehicle_id) {
            return false;
        }
        // The usual filter admits every chunk: no key to build per perception.
        self.config.vehicles == "*"
            || KeyExpr::try_from(self.config.keys.perception(vehicle_id))
                .is_ok_and(|key| self.served.includes(&key))
    }

    /// A [`crosswalk_proto::PerceptionBatch`]: each perception stepped as if it had come
    /// alone, the answers published together on the source's command key.
    pub(super) fn on_batch(&self, sample: &Sample) {
        let controller = &self.controller;
        let metrics = &controller.metrics;
        let Some(source) = self.config.keys.batch_source_of(sample.key_expr().as_str()) else {
            return;
        };
        if sample.kind() == SampleKind::Delete {
            let leaving = self.batches().sign_off(source);
            for vehicle_id in leaving {
                if controller.fleet.forget(&vehicle_id) {
                    metrics.vehicles_signed_off.fetch_add(1, Ordering::Relaxed);
                }
            }
            tracing::debug!(source = %source, "batch source signed off");
            return;
        }
        metrics.batches_received.fetch_add(1, Ordering::Relaxed);
        let batch = match decode_batch(&sample.payload().to_bytes()) {
            Ok(batch) => batch,
            Err(refused) => {
                self.refuse_batch(source, Rejection::Batch(refused.fault), &refused.detail);
                return;
            }
        };
        metrics
            .perceptions_received
            .fetch_add(batch.perceptions.len() as u64, Ordering::Relaxed);
        let registry = controller.registry.current();
        let gateway = match registry.as_ref() {
            None => None,
            Some(registry) => match registry.batch_gateway(source) {
                Some(gateway) => Some(gateway),
                None => {
                    // Past a router whose access control is not the registry's.
                    self.refuse_batch(
                        source,
                        Rejection::BatchSource,
                        "no gateway of the fleet registry puts this source's batches",
                    );
                    return;
                }
            },
        };
        // Before any perception is stepped: a vehicle stepped but never answered would
        // have its fail-safe commands sent on keys of its own.
        let full = {
            let batches = self.batches();
            !batches.sources.contains_key(source) && batches.sources.len() >= MAX_BATCH_SOURCES
        };
        if full {
            self.refuse_batch(source, Rejection::BatchSources, "too many batch sources");
            return;
        }
        let settings = controller.settings.snapshot();
        let now = controller.clock.now();
        let mut heard = Vec::with_capacity(batch.perceptions.len());
        let mut decisions = Vec::with_capacity(batch.perceptions.len());
        for perception in &batch.perceptions {
            let vehicle_id = perception.vehicle_id.as_str();
            if !self.serves(vehicle_id) {
                metrics.count_rejection(Rejection::Invalid(InputField::VehicleId));
                continue;
            }
            if gateway.is_some_and(|gateway| !gateway.speaks_for(vehicle_id)) {
                // Another identity's vehicle: taking it on would let this gateway
                // move that vehicle's sequence on and have its commands sent here.
                self.refuse_batch(
                    source,
                    Rejection::BatchVehicle,
                    "a vehicle in the batch is not one its gateway speaks for",
                );
                continue;
            }
            let outcome = controller
                .fleet
                .on_batched_perception(perception, &settings, now);
            if outcome != PerceptionOutcome::OverCapacity {
                heard.push(vehicle_id);
            }
            decisions.extend(counted_decision(controller, vehicle_id, outcome));
        }
        if heard.is_empty() {
            return;
        }
        let mut batches = self.batches();
        if !batches.sources.contains_key(source) {
            match self.declare_batch_source(source) {
                Ok(declared) => {
                    batches.sources.insert(Arc::from(source), (declared, 0));
                }
                Err(err) => {
                    metrics.publish_errors.fetch_add(1, Ordering::Relaxed);
                    tracing::warn!(source = %source, error = %err, "batch source not declared");
                    return;
                }
            }
        }
        let Some(source_key) = batches
            .sources
            .get_key_value(source)
            .map(|(k, _)| Arc::clone(k))
        else {
            return;
        };
        for vehicle_id in heard {
            if batches.route(vehicle_id, &source_key) {
                // Its own keys, if it had them, are no longer where it is answered.
                self.commands.forget(vehicle_id);
                let _ = self.modes.send(ModeEvent::Forgotten {
                    vehicle_id: vehicle_id.to_owned(),
                });
            }
        }
        if let Some((entry, _)) = batches.sources.get(source) {
            self.publish_batch(source, &entry.publisher, decisions);
        }
    }
}
