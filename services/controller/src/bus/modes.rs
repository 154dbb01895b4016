//! The mode-change task: one cached `AdvancedPublisher` per vehicle, so that a late
//! subscriber learns a vehicle's current mode.

use std::collections::HashMap;
use std::sync::atomic::Ordering;
use std::sync::Arc;

use tokio::sync::mpsc;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::Session;
use zenoh_ext::{AdvancedPublisher, AdvancedPublisherBuilderExt, CacheConfig, MissDetectionConfig};

use crate::config::ServiceConfig;
use crate::metrics::Metrics;

pub(super) enum ModeEvent {
    /// A vehicle heard from for the first time: declare its publisher.
    Joined {
        vehicle_id: String,
    },
    Changed {
        vehicle_id: String,
        payload: Vec<u8>,
    },
    Forgotten {
        vehicle_id: String,
    },
    /// Everything sent before this is published; then the task ends.
    Stop,
}

pub(super) fn log_mode_change(vehicle_id: &str, change: &crosswalk_proto::ModeChange) {
    tracing::info!(
        vehicle = %vehicle_id,
        from = change.from_mode().as_str_name(),
        to = change.to_mode().as_str_name(),
        cause = change.reason.as_ref().map_or("", |r| r.cause.as_str()),
        "mode change"
    );
}

/// Owns the per-vehicle mode publishers; ends on [`ModeEvent::Stop`], after publishing
/// what was queued before it.
pub(super) async fn publish_modes(
    session: Session,
    config: ServiceConfig,
    metrics: Arc<Metrics>,
    mut events: mpsc::UnboundedReceiver<ModeEvent>,
) {
    let mut publishers: HashMap<String, AdvancedPublisher<'static>> = HashMap::new();
    let declare = |vehicle_id: String| {
        let session = session.clone();
        let key = config.keys.mode(&vehicle_id);
        async move {
            let declared = session
                .declare_publisher(key)
                .cache(CacheConfig::default().max_samples(1))
                .sample_miss_detection(MissDetectionConfig::default())
                .publisher_detection()
                .congestion_control(CongestionControl::Block)
                .priority(Priority::InteractiveHigh)
                .await;
            if let Err(err) = &declared {
                tracing::warn!(vehicle = %vehicle_id, error = %err, "mode publisher not declared");
            }
            declared.ok()
        }
    };
    while let Some(event) = events.recv().await {
        match event {
            ModeEvent::Joined { vehicle_id } => {
                if let std::collections::hash_map::Entry::Vacant(slot) =
                    publishers.entry(vehicle_id.clone())
                {
                    if let Some(publisher) = declare(vehicle_id).await {
                        slot.insert(publisher);
                    }
                }
            }
            ModeEvent::Changed {
                vehicle_id,
                payload,
            } => {
                if !publishers.contains_key(&vehicle_id) {
                    match declare(vehicle_id.clone()).await {
                        Some(publisher) => {
                            publishers.insert(vehicle_id.clone(), publisher);
                        }
                        None => continue,
                    }
                }
                if let Some(publisher) = publishers.get(&vehicle_id) {
                    match publisher.put(payload).await {
                        Ok(()) => {
                            metrics
                                .mode_changes_published
                                .fetch_add(1, Ordering::Relaxed);
                        }
                        Err(err) => {
                            metrics.publish_errors.fetch_add(1, Ordering::Relaxed);
                            tracing::warn!(vehicle = %vehicle_id, error = %err, "mode change not published");
                        }
                    }
                }
            }
            ModeEvent::Forgotten { vehicle_id } => {
                publishers.remove(&vehicle_id);
            }
            ModeEvent::Stop => return,
        }
    }
}
