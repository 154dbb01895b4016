//! ROS 2 perceptions in: the key names the vehicle and, on rmw_zenoh, the type hash; the
//! attachment must be rmw_zenoh's; the payload is CDR. What passes becomes the protobuf
//! perception the fleet steps, exactly as one from the protobuf keys.

use std::sync::atomic::Ordering;

use zenoh::sample::Sample;

use crosswalk_ros2::rmw::Attachment;
use crosswalk_ros2::types::Perception;
use crosswalk_ros2::{cdr, convert};

use super::{Transport, PERCEPTION_TOPIC};
use crate::bus::Shared;
use crate::fleet::PerceptionOutcome;
use crate::metrics::{Rejection, Ros2Fault};

/// The namespace of a perception key, past what comes before it (the domain, or the
/// bridge's namespace): `Some(Some("car_1"))` for `car_1/crosswalk/perception/...`,
/// `Some(None)` for the root namespace, `None` for a key of another shape.
fn namespace_of(rest: &str) -> Option<(Option<&str>, &str)> {
    match rest.strip_prefix(PERCEPTION_TOPIC) {
        Some(tail) if tail.is_empty() || tail.starts_with('/') => Some((None, tail)),
        _ => {
            let (namespace, rest) = rest.split_once('/')?;
            let tail = rest.strip_prefix(PERCEPTION_TOPIC)?;
            (tail.is_empty() || tail.starts_with('/')).then_some((Some(namespace), tail))
        }
    }
}

impl Shared {
    fn refuse_ros2(&self, fault: Ros2Fault, key: &str) {
        self.controller
            .metrics
            .count_rejection(Rejection::Ros2(fault));
        tracing::debug!(key = %key, cause = fault.as_str(), "ROS 2 perception refused");
    }

    /// A perception from a ROS 2 node (rmw_zenoh) or a bridged DDS topic.
    pub(in crate::bus) fn on_ros2_perception(&self, sample: &Sample, transport: Transport) {
        let Some(ros2) = &self.ros2 else {
            return;
        };
        let metrics = &self.controller.metrics;
        metrics.perceptions_received.fetch_add(1, Ordering::Relaxed);
        let key = sample.key_expr().as_str();
        let rest = match transport {
            Transport::Rmw => key
                .split_once('/')
                .map(|(_domain, rest)| rest)
                .unwrap_or(""),
            Transport::Bridge => {
                let bridge = ros2.options.bridge_namespace.as_deref().unwrap_or("");
                if bridge.is_empty() {
                    key
                } else {
                    key.strip_prefix(bridge)
                        .and_then(|k| k.strip_prefix('/'))
                        .unwrap_or("")
                }
            }
        };
        let Some((namespace, tail)) = namespace_of(rest) else {
            return self.refuse_ros2(Ros2Fault::Namespace, key);
        };
        let vehicle_id = match (namespace, &ros2.options.root_vehicle) {
            (Some(namespace), _) => namespace,
            (None, Some(root)) => root.as_str(),
            (None, None) => return self.refuse_ros2(Ros2Fault::Namespace, key),
        };
        if !self.serves(vehicle_id) {
            return self.refuse_ros2(Ros2Fault::Namespace, key);
        }
        if transport == Transport::Rmw {
            // `/<type>/<hash>` after the topic.
            let hash = tail.rsplit('/').next().unwrap_or("");
            if !ros2.accepts_perception_hash(hash) {
                return self.refuse_ros2(Ros2Fault::TypeHash, key);
            }
            // rmw_zenoh drops a sample without its attachment; so does the controller.
            let attached = sample.attachment().map(Attachment::from_bytes);
            if !matches!(attached, Some(Ok(_))) {
                return self.refuse_ros2(Ros2Fault::Attachment, key);
            }
        }
        let message: Perception = match cdr::decode(&sample.payload().to_bytes()) {
            Ok(message) => message,
            Err(err) => {
                tracing::debug!(key = %key, error = %err, "undecodable ROS 2 perception");
                return self.refuse_ros2(Ros2Fault::Cdr, key);
            }
        };
        let (endpoints, new) = match ros2.route(
            &self.session,
            vehicle_id,
            namespace,
            transport,
            key,
        ) {
            Ok(routed) => routed,
            Err(err) => {
                metrics.publish_errors.fetch_add(1, Ordering::Relaxed);
                tracing::warn!(vehicle = %vehicle_id, error = %err, "ROS 2 endpoints not declared");
                return;
            }
        };
        if new {
            // Answered on ROS 2 from now on, not on keys it may have had before.
            self.commands.forget(vehicle_id);
            if self.any_batched() {
                self.unroute(vehicle_id);
            }
            tracing::info!(vehicle = %vehicle_id, transport = ?transport, "vehicle on ROS 2");
        }
        let perception = convert::perception_to_wire(vehicle_id, &message);
        let controller = &self.controller;
        let settings = controller.settings.snapshot();
        let now = controller.clock.now();
        let outcome = controller
            .fleet
            .on_batched_perception(&perception, &settings, now);
        if matches!(outcome, PerceptionOutcome::Applied(_)) {
            let mut last = match endpoints.last.lock() {
                Ok(guard) => guard,
                Err(poisoned) => poisoned.into_inner(),
            };
            last.distance_to_stop_m = message.distance_to_stop_m;
            last.speed_mps = message.speed_mps;
        }
        if let Some(decision) =
            super::super::ingress::counted_decision(controller, vehicle_id, outcome)
        {
            ros2.publish(
                &endpoints,
                &decision,
                settings.params().get().speed_limit_mps,
                now.wall_ns,
                metrics,
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_namespace_is_the_chunk_before_the_topic() {
        assert_eq!(
            namespace_of("car_1/crosswalk/perception/T_/H"),
            Some((Some("car_1"), "/T_/H"))
        );
        assert_eq!(
            namespace_of("crosswalk/perception/T_/H"),
            Some((None, "/T_/H"))
        );
        assert_eq!(
            namespace_of("car_1/crosswalk/perception"),
            Some((Some("car_1"), ""))
        );
        assert_eq!(namespace_of("crosswalk/perception"), Some((None, "")));
        assert_eq!(namespace_of("car_1/other/perception"), None);
        assert_eq!(namespace_of("car_1/crosswalk/perceptions"), None);
    }
}
