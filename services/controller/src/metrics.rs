//! Counters the service exposes (Prometheus text on `/metrics`, and in logs).

use std::fmt::Write;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use crosswalk_bus::wire::BatchFault;
use crosswalk_law::InputField;

/// Why a perception was refused, as a metric label.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rejection {
    /// A field failed validation (decode, vehicle id, state code or the law's checks).
    Invalid(InputField),
    /// The instance tracks as many vehicles as it may.
    Capacity,
    /// A whole [`crosswalk_proto::PerceptionBatch`] refused before any of its
    /// perceptions was looked at.
    Batch(BatchFault),
    /// A batch from a new source while the instance already answers as many as it may.
    BatchSources,
    /// A batch from a source that no gateway of the fleet registry may put.
    BatchSource,
    /// A perception in a batch for a vehicle its gateway does not speak for (not under
    /// one of the gateway's prefixes in the fleet registry).
    BatchVehicle,
    /// A ROS 2 sample refused before it became a perception.
    Ros2(Ros2Fault),
}

/// Why a ROS 2 sample was refused; none of them creates vehicle state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ros2Fault {
    /// The payload is not a `crosswalk_msgs/msg/Perception` in CDR.
    Cdr,
    /// The key's type hash is neither this version's nor Humble's none.
    TypeHash,
    /// No rmw_zenoh attachment, or not one.
    Attachment,
    /// The namespace is not a vehicle id this instance serves.
    Namespace,
}

impl Ros2Fault {
    pub fn as_str(self) -> &'static str {
        match self {
            Ros2Fault::Cdr => "ros2_cdr",
            Ros2Fault::TypeHash => "ros2_type_hash",
            Ros2Fault::Attachment => "ros2_attachment",
            Ros2Fault::Namespace => "ros2_namespace",
        }
    }
}

impl Rejection {
    pub fn label(self) -> &'static str {
        match self {
            Rejection::Invalid(field) => field.as_str(),
            Rejection::Capacity => "capacity",
            Rejection::Batch(BatchFault::Payload) => "batch_payload",
            Rejection::Batch(BatchFault::Size) => "batch_size",
            Rejection::BatchSources => "batch_sources",
            Rejection::BatchSource => "batch_source",
            Rejection::BatchVehicle => "batch_vehicle",
            Rejection::Ros2(fault) => fault.as_str(),
        }
    }
}

const REJECTION_LABELS: [&str; 25] = [
    "payload",
    "vehicle_id",
    "state_code",
    "distance_to_stop_m",
    "speed_mps",
    "lane",
    "road.lanes",
    "road.lane_width_m",
    "road.crosswalk_width_m",
    "pedestrians",
    "pedestrians.lateral_position_m",
    "pedestrians.lateral_velocity_mps",
    "perception_age_s",
    "rule",
    "capacity",
    "batch_payload",
    "batch_size",
    "batch_sources",
    "batch_source",
    "batch_vehicle",
    "ros2_cdr",
    "ros2_type_hash",
    "ros2_attachment",
    "ros2_namespace",
    "other",
];

/// Upper bounds of the perception-age histogram's buckets, ns (Prometheus `le`, in
/// seconds when rendered): from a tenth of a millisecond, an idle controller's wait, to
/// the default stale limit.
const AGE_BUCKETS_NS: [u64; 11] = [
    100_000,
    250_000,
    500_000,
    1_000_000,
    2_500_000,
    5_000_000,
    10_000_000,
    25_000_000,
    50_000_000,
    100_000_000,
    200_000_000,
];

/// How long perceptions waited to be decided: a Prometheus histogram kept in atomics,
/// because it is observed on the decision path for every perception and a lock there
/// would be the one point every decision waits on.
#[derive(Debug, Default)]
pub struct AgeHistogram {
    /// Per bucket, not cumulative; the last one is `+Inf`.
    buckets: [AtomicU64; AGE_BUCKETS_NS.len() + 1],
    sum_ns: AtomicU64,
    count: AtomicU64,
}

impl AgeHistogram {
    pub fn observe(&self, age_ns: u64) {
        let index = AGE_BUCKETS_NS.partition_point(|&le| le < age_ns);
        self.buckets[index].fetch_add(1, Ordering::Relaxed);
        self.sum_ns.fetch_add(age_ns, Ordering::Relaxed);
        self.count.fetch_add(1, Ordering::Relaxed);
    }

    pub fn count(&self) -> u64 {
        self.count.load(Ordering::Relaxed)
    }

    /// The smallest bucket bound at or above the `q` quantile, ns (`None` when empty or
    /// past the last bound).
    pub fn quantile_bound_ns(&self, q: f64) -> Option<u64> {
        let count = self.count();
        if count == 0 {
            return None;
        }
        let rank = ((q.clamp(0.0, 1.0) * count as f64).ceil() as u64).max(1);
        let mut seen = 0;
        for (i, bucket) in self.buckets.iter().enumerate() {
            seen += bucket.load(Ordering::Relaxed);
            if seen >= rank {
                return AGE_BUCKETS_NS.get(i).copied();
            }
        }
        None
    }

    fn render(&self, out: &mut String, name: &str, help: &str) {
        let _ = writeln!(out, "# HELP crosswalk_{name} {help}");
        let _ = writeln!(out, "# TYPE crosswalk_{name} histogram");
        let mut cumulative = 0;
        for (i, bucket) in self.buckets.iter().enumerate() {
            cumulative += bucket.load(Ordering::Relaxed);
            match AGE_BUCKETS_NS.get(i) {
                Some(le) => {
                    let le = *le as f64 * 1e-9;
                    let _ = writeln!(out, "crosswalk_{name}_bucket{{le=\"{le}\"}} {cumulative}");
                }
                None => {
                    let _ = writeln!(out, "crosswalk_{name}_bucket{{le=\"+Inf\"}} {cumulative}");
                }
            }
        }
        let sum = self.sum_ns.load(Ordering::Relaxed) as f64 * 1e-9;
        let _ = writeln!(out, "crosswalk_{name}_sum {sum}");
        let _ = writeln!(out, "crosswalk_{name}_count {cumulative}");
    }
}

#[derive(Debug, Default)]
pub struct Metrics {
    pub perceptions_received: AtomicU64,
    pub batches_received: AtomicU64,
    pub perceptions_applied: AtomicU64,
    pub perceptions_out_of_order: AtomicU64,
    rejections: [AtomicU64; REJECTION_LABELS.len()],
    pub commands_published: AtomicU64,
    pub fail_safe_commands: AtomicU64,
    pub mode_changes_published: AtomicU64,
    pub publish_errors: AtomicU64,
    pub vehicles_forgotten: AtomicU64,
    pub vehicles_signed_off: AtomicU64,
    /// Perceptions replaced in the intake queue by a newer one of the same vehicle.
    pub perceptions_coalesced: AtomicU64,
    /// Perceptions that went stale waiting in the intake queue: not decided.
    pub perceptions_stale: AtomicU64,
    /// Perceptions of refused vehicles dropped between two refusals.
    pub perceptions_shed: AtomicU64,
    /// Refusal commands sent to vehicles the controller would not take on in overload.
    pub vehicles_refused: AtomicU64,
    /// Whether decisions are behind the lag budget (refusing new vehicles).
    pub overloaded: AtomicBool,
    /// Perceptions waiting in the intake queue.
    pub queued: AtomicU64,
    /// How long each perception on a vehicle's own key waited to be decided.
    pub perception_age: AgeHistogram,
}

impl Metrics {
    pub fn count_rejection(&self, rejection: Rejection) {
        let label = rejection.label();
        let index = REJECTION_LABELS
            .iter()
            .position(|known| *known == label)
            .unwrap_or(REJECTION_LABELS.len() - 1);
        self.rejections[index].fetch_add(1, Ordering::Relaxed);
    }

    /// Commands that went out, on a vehicle's own key or in a batch: all of them, and
    /// the FAIL_SAFE ones apart.
    pub fn count_published<'a>(
        &self,
        commands: impl IntoIterator<Item = &'a crosswalk_proto::AccelerationCommand>,
    ) {
        let (mut published, mut fail_safe) = (0, 0);
        for command in commands {
            published += 1;
            fail_safe += u64::from(command.mode() == crosswalk_proto::Mode::FailSafe);
        }
        self.commands_published
            .fetch_add(published, Ordering::Relaxed);
        self.fail_safe_commands
            .fetch_add(fail_safe, Ordering::Relaxed);
    }

    pub fn rejections(&self, label: &str) -> u64 {
        REJECTION_LABELS
            .iter()
            .position(|known| *known == label)
            .map_or(0, |i| self.rejections[i].load(Ordering::Relaxed))
    }

    pub fn total_rejections(&self) -> u64 {
        self.rejections
            .iter()
            .map(|c| c.load(Ordering::Relaxed))
            .sum()
    }

    /// The Prometheus text exposition format.
    pub fn render(&self, vehicles: usize) -> String {
        let mut out = String::new();
        let counter = |out: &mut String, name: &str, help: &str, value: u64| {
            let _ = writeln!(out, "# HELP crosswalk_{name} {help}");
            let _ = writeln!(out, "# TYPE crosswalk_{name} counter");
            let _ = writeln!(out, "crosswalk_{name} {value}");
        };
        let load = |c: &AtomicU64| c.load(Ordering::Relaxed);
        counter(
            &mut out,
            "perceptions_received_total",
            "Perception messages received.",
            load(&self.perceptions_received),
        );
        counter(
            &mut out,
            "perception_batches_received_total",
            "PerceptionBatch messages received (their perceptions count in perceptions_received_total).",
            load(&self.batches_received),
        );
        counter(
            &mut out,
            "perceptions_applied_total",
            "Valid perceptions the law stepped on.",
            load(&self.perceptions_applied),
        );
        counter(
            &mut out,
            "perceptions_out_of_order_total",
            "Perceptions older than the last applied, dropped.",
            load(&self.perceptions_out_of_order),
        );
        let _ = writeln!(out, "# HELP crosswalk_perceptions_rejected_total Perceptions refused, by the field that failed.");
        let _ = writeln!(out, "# TYPE crosswalk_perceptions_rejected_total counter");
        for (label, value) in REJECTION_LABELS.iter().zip(&self.rejections) {
            let _ = writeln!(
                out,
                "crosswalk_perceptions_rejected_total{{field=\"{label}\"}} {}",
                load(value)
            );
        }
        counter(
            &mut out,
            "commands_published_total",
            "Acceleration commands published.",
            load(&self.commands_published),
        );
        counter(
            &mut out,
            "fail_safe_commands_total",
            "Commands published in FAIL_SAFE.",
            load(&self.fail_safe_commands),
        );
        counter(
            &mut out,
            "mode_changes_published_total",
            "Mode changes published.",
            load(&self.mode_changes_published),
        );
        counter(
            &mut out,
            "publish_errors_total",
            "Publications Zenoh refused.",
            load(&self.publish_errors),
        );
        counter(
            &mut out,
            "vehicles_forgotten_total",
            "Vehicles dropped after a long silence.",
            load(&self.vehicles_forgotten),
        );
        counter(
            &mut out,
            "vehicles_signed_off_total",
            "Vehicles forgotten because they deleted their perception key.",
            load(&self.vehicles_signed_off),
        );
        counter(
            &mut out,
            "perceptions_coalesced_total",
            "Perceptions replaced by a newer one of the same vehicle before they were decided.",
            load(&self.perceptions_coalesced),
        );
        counter(
            &mut out,
            "perceptions_stale_total",
            "Perceptions that went stale waiting to be decided, dropped.",
            load(&self.perceptions_stale),
        );
        counter(
            &mut out,
            "perceptions_shed_total",
            "Perceptions of refused vehicles dropped between two refusals.",
            load(&self.perceptions_shed),
        );
        counter(
            &mut out,
            "vehicles_refused_total",
            "Refusal commands sent in overload to vehicles not yet served.",
            load(&self.vehicles_refused),
        );
        self.perception_age.render(
            &mut out,
            "perception_age_seconds",
            "Time from a perception's arrival to its decision (own-key perceptions).",
        );
        let gauge = |out: &mut String, name: &str, help: &str, value: u64| {
            let _ = writeln!(out, "# HELP crosswalk_{name} {help}");
            let _ = writeln!(out, "# TYPE crosswalk_{name} gauge");
            let _ = writeln!(out, "crosswalk_{name} {value}");
        };
        gauge(
            &mut out,
            "overloaded",
            "1 while decisions are behind the lag budget and new vehicles are refused.",
            u64::from(self.overloaded.load(Ordering::Relaxed)),
        );
        gauge(
            &mut out,
            "perceptions_queued",
            "Perceptions waiting to be decided.",
            load(&self.queued),
        );
        let _ = writeln!(
            out,
            "# HELP crosswalk_vehicles Vehicles this instance controls."
        );
        let _ = writeln!(out, "# TYPE crosswalk_vehicles gauge");
        let _ = writeln!(out, "crosswalk_vehicles {vehicles}");
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_input_field_has_its_own_label() {
        for field in [
            InputField::Payload,
            InputField::VehicleId,
            InputField::StateCode,
            InputField::DistanceToStopM,
            InputField::SpeedMps,
            InputField::EgoLane,
            InputField::RoadLanes,
            InputField::RoadLaneWidthM,
            InputField::RoadCrosswalkWidthM,
            InputField::PedestrianCount,
            InputField::PedestrianLateralPositionM,
            InputField::PedestrianLateralVelocityMps,
            InputField::PerceptionAgeS,
            InputField::Rule,
        ] {
            assert!(REJECTION_LABELS.contains(&field.as_str()), "{field:?}");
        }
    }

    #[test]
    fn rejections_are_counted_by_field_and_rendered() {
        let m = Metrics::default();
        m.count_rejection(Rejection::Invalid(InputField::SpeedMps));
        m.count_rejection(Rejection::Invalid(InputField::SpeedMps));
        m.count_rejection(Rejection::Capacity);
        assert_eq!(m.rejections("speed_mps"), 2);
        assert_eq!(m.total_rejections(), 3);
        let text = m.render(4);
        assert!(text.contains("crosswalk_perceptions_rejected_total{field=\"speed_mps\"} 2"));
        assert!(text.contains("crosswalk_vehicles 4"));
    }

    #[test]
    fn perception_ages_are_a_prometheus_histogram() {
        let m = Metrics::default();
        for age_ns in [50_000, 100_000, 300_000, 30_000_000, 900_000_000] {
            m.perception_age.observe(age_ns);
        }
        let text = m.render(0);
        assert!(text.contains("# TYPE crosswalk_perception_age_seconds histogram"));
        // Cumulative, `le` inclusive.
        assert!(text.contains("crosswalk_perception_age_seconds_bucket{le=\"0.0001\"} 2"));
        assert!(text.contains("crosswalk_perception_age_seconds_bucket{le=\"0.0005\"} 3"));
        assert!(text.contains("crosswalk_perception_age_seconds_bucket{le=\"0.05\"} 4"));
        assert!(text.contains("crosswalk_perception_age_seconds_bucket{le=\"0.2\"} 4"));
        assert!(text.contains("crosswalk_perception_age_seconds_bucket{le=\"+Inf\"} 5"));
        assert!(text.contains("crosswalk_perception_age_seconds_count 5"));
        assert!(text.contains("crosswalk_perception_age_seconds_sum 0.93045"));
        assert_eq!(m.perception_age.quantile_bound_ns(0.5), Some(500_000));
        assert_eq!(m.perception_age.quantile_bound_ns(0.8), Some(50_000_000));
        assert_eq!(m.perception_age.quantile_bound_ns(1.0), None);
        assert!(text.contains("crosswalk_overloaded 0"));
    }

    #[test]
    fn batch_faults_have_their_own_labels() {
        let m = Metrics::default();
        for rejection in [
            Rejection::Batch(BatchFault::Payload),
            Rejection::Batch(BatchFault::Size),
            Rejection::BatchSources,
            Rejection::BatchSource,
            Rejection::BatchVehicle,
        ] {
            m.count_rejection(rejection);
        }
        assert_eq!(m.rejections("other"), 0);
        let text = m.render(0);
        for label in [
            "batch_payload",
            "batch_size",
            "batch_sources",
            "batch_source",
            "batch_vehicle",
        ] {
            assert!(
                text.contains(&format!(
                    "crosswalk_perceptions_rejected_total{{field=\"{label}\"}} 1"
                )),
                "{label}"
            );
        }
    }
}
