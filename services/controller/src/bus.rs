//! The Zenoh shell around the fleet: perception in, commands and mode changes out,
//! a liveliness token, a status queryable and the stale-input watchdog.
//!
//! A perception's path: the subscriber callback hands the payload to
//! [`Fleet::on_perception`] and publishes the command it returns straight from the
//! callback (real-time priority, dropped on congestion: a late command is worse than
//! none). Not `express`: an express message needs a batch of its own, and with Zenoh's
//! default real-time queue of two batches a burst of perceptions (a fleet's vehicles in
//! step) dropped commands; batched, they go out at once when the link is free and share
//! a batch only under back-pressure. Mode changes, rarer and meant to be reliable, go through a channel to a
//! task that owns one cached `AdvancedPublisher` per vehicle, so a late subscriber learns
//! the current mode.
//!
//! A batch source (a fleet gateway, a simulator) sends many vehicles' perceptions in one
//! `PerceptionBatch` and gets their commands and mode changes back in one
//! `CommandBatch`: per vehicle, Zenoh's routing and dispatch cost several times the
//! law's step, so a batch of twenty costs the bus about what one perception does. Its
//! vehicles get no keys of their own, so a fleet that joins through a batch declares
//! nothing per vehicle either.

use std::collections::HashMap;
use std::sync::Arc;

use crosswalk_proto::Message;
use tokio::sync::{mpsc, watch};
use tokio::task::JoinHandle;
use zenoh::key_expr::KeyExpr;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::query::{Query, Queryable};
use zenoh::sample::{Sample, SampleKind};
use zenoh::{Config, Session, Wait};
use zenoh_ext::{AdvancedPublisher, AdvancedPublisherBuilderExt, CacheConfig, MissDetectionConfig};

use crate::clock::Clock;
use crate::config::{ServiceConfig, ZenohOptions};
use crate::fleet::{Decision, Fleet, PerceptionOutcome};
use crate::metrics::{BatchFault, Metrics, Rejection};
use crate::settings::LiveSettings;

/// A failure to start or stop the bus.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    #[error("zenoh configuration: {0}")]
    Config(String),
    #[error("zenoh: {0}")]
    Zenoh(String),
}

fn zenoh_error(err: zenoh::Error) -> BusError {
    BusError::Zenoh(err.to_string())
}

fn json_array(items: &[String]) -> String {
    let quoted: Vec<String> = items.iter().map(|s| format!("{s:?}")).collect();
    format!("[{}]", quoted.join(","))
}

/// The priority of a batch source's answers (`CommandBatch`), dropped on congestion like
/// a vehicle's own command but not in its queue. A batch's answers go out as
/// back-to-back 32 KiB messages, and with Zenoh's default queue of two 64 KiB batches
/// a 4,000-vehicle batch's thirty-odd answers lost some whenever the transmit task fell
/// a millisecond behind on a loaded machine. A deep queue holds such a burst while the
/// link drains it; but the real-time queue stays shallow, for the vehicles on their own
/// keys: there, sixteen batches raised the p99 at 100 vehicles from 1.5-1.9 ms to
/// 2.0-3.2 ms in four paired runs, holding late what two would have dropped.
pub const BATCH_ANSWER_PRIORITY: Priority = Priority::InteractiveHigh;
/// Batches of 64 KiB the queue of [`BATCH_ANSWER_PRIORITY`] holds (Zenoh's most, 1 MiB a
/// link), where the integrator's file leaves Zenoh's default (2).
pub const BATCH_ANSWER_QUEUE_BATCHES: usize = 16;
const BATCH_ANSWER_QUEUE_KEY: &str = "transport/link/tx/queue/size/interactive_high";

/// The Zenoh configuration: the integrator's JSON5 file (or defaults), then the
/// command-line overrides.
pub fn zenoh_config(config: &ZenohOptions) -> Result<Config, BusError> {
    let bad = |err: zenoh::Error| BusError::Config(err.to_string());
    let mut zenoh = match &config.zenoh_config {
        Some(path) => Config::from_file(path)
            .map_err(|err| BusError::Config(format!("{}: {err}", path.display())))?,
        None => Config::default(),
    };
    if let Some(mode) = config.mode {
        zenoh
            .insert_json5("mode", &format!("{:?}", mode.as_str()))
            .map_err(bad)?;
    }
    if !config.connect.is_empty() {
        zenoh
            .insert_json5("connect/endpoints", &json_array(&config.connect))
            .map_err(bad)?;
    }
    if !config.listen.is_empty() {
        zenoh
            .insert_json5("listen/endpoints", &json_array(&config.listen))
            .map_err(bad)?;
    }
    if !config.multicast_scouting {
        zenoh
            .insert_json5("scouting/multicast/enabled", "false")
            .map_err(bad)?;
    }
    // A file that sets its own size keeps it; only Zenoh's default is raised.
    if zenoh.get_json(BATCH_ANSWER_QUEUE_KEY).ok()
        == Config::default().get_json(BATCH_ANSWER_QUEUE_KEY).ok()
    {
        zenoh
            .insert_json5(
                BATCH_ANSWER_QUEUE_KEY,
                &BATCH_ANSWER_QUEUE_BATCHES.to_string(),
            )
            .map_err(bad)?;
    }
    if let Some(credentials) = &config.credentials {
        let quoted = |text: &str| serde_json::to_string(text).unwrap_or_default();
        zenoh
            .insert_json5("transport/auth/usrpwd/user", &quoted(&credentials.user))
            .map_err(bad)?;
        zenoh
            .insert_json5(
                "transport/auth/usrpwd/password",
                &quoted(credentials.password.expose()),
            )
            .map_err(bad)?;
    }
    Ok(zenoh)
}

/// The state the bus shares with the HTTP API.
#[derive(Debug, Clone)]
pub struct Controller {
    pub settings: Arc<LiveSettings>,
    pub fleet: Arc<Fleet>,
    pub metrics: Arc<Metrics>,
    pub clock: Clock,
}

enum ModeEvent {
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

/// What the controller declares for each vehicle it serves: the publisher of its
/// commands, and its perception key.
///
/// Zenoh 1.10.2, peer to peer: an arriving sample is routed through the receiving
/// session's own resource for its key. A key the *sender* declared exists only in the
/// sender's session (declarations of key expressions are not sent to peers:
/// eclipse-zenoh/zenoh#2077), so without a resource of its own for
/// `<prefix>/vehicle/<id>/perception` the controller has no route cached for it and
/// matches every sample against every key under `<prefix>/vehicle` (each vehicle brings
/// several: command, mode, the mode publisher's cache and token), once per routing
/// table: per sample that grows with the fleet, in all the fleet grows as its square.
/// Declaring that key here, where it is received, gives it a resource whose route is
/// computed once and kept (until a declaration changes the routes). The command
/// publisher is declared on a declared key for the same reason on the sending side: a
/// put on a bare key resolves its route every time.
struct VehicleKeys {
    command: Publisher<'static>,
    /// Held only to keep the key declared: dropping it undeclares it.
    _perception: Option<KeyExpr<'static>>,
}

struct CommandPublishers {
    shards: Vec<std::sync::Mutex<HashMap<String, VehicleKeys>>>,
}

const PUBLISHER_SHARDS: usize = 16;

impl CommandPublishers {
    fn new() -> CommandPublishers {
        CommandPublishers {
            shards: (0..PUBLISHER_SHARDS)
                .map(|_| std::sync::Mutex::new(HashMap::new()))
                .collect(),
        }
    }

    fn shard(&self, vehicle_id: &str) -> std::sync::MutexGuard<'_, HashMap<String, VehicleKeys>> {
        use std::hash::{Hash, Hasher};
        let mut hasher = std::collections::hash_map::DefaultHasher::new();
        vehicle_id.hash(&mut hasher);
        let shard = &self.shards[(hasher.finish() as usize) % PUBLISHER_SHARDS];
        match shard.lock() {
            Ok(guard) => guard,
            Err(poisoned) => poisoned.into_inner(),
        }
    }

    /// Puts `payload` on `vehicle_id`'s command key, declaring its keys the first
    /// time; returns whether it did.
    fn put(
        &self,
        session: &Session,
        config: &ServiceConfig,
        vehicle_id: &str,
        payload: Vec<u8>,
    ) -> Result<bool, zenoh::Error> {
        let mut shard = self.shard(vehicle_id);
        let mut declared = false;
        if !shard.contains_key(vehicle_id) {
            let key = session
                .declare_keyexpr(config.command_key(vehicle_id))
                .wait()?;
            let command = session
                .declare_publisher(key)
                .priority(Priority::RealTime)
                .congestion_control(CongestionControl::Drop)
                .wait()?;
            // Only speed is at stake: a vehicle whose perception key cannot be
            // declared is still served, through the subscriber's wildcard.
            let perception = session
                .declare_keyexpr(config.perception_key(vehicle_id))
                .wait()
                .map_err(|err| {
                    tracing::debug!(vehicle = %vehicle_id, error = %err, "perception key not declared");
                })
                .ok();
            shard.insert(
                vehicle_id.to_owned(),
                VehicleKeys {
                    command,
                    _perception: perception,
                },
            );
            declared = true;
        }
        match shard.get(vehicle_id) {
            Some(keys) => keys.command.put(payload).wait().map(|()| declared),
            None => Ok(declared),
        }
    }

    fn forget(&self, vehicle_id: &str) {
        // Dropping a publisher or a declared key expression undeclares it.
        self.shard(vehicle_id).remove(vehicle_id);
    }
}

/// Most batch sources one instance answers at once: each holds a declared publisher.
pub const MAX_BATCH_SOURCES: usize = 256;

/// Largest `CommandBatch` the controller sends, bytes; more answers go in further
/// batches. Half of Zenoh's default 64 KiB batch on a link, so an answer is never
/// fragmented: a fragmented message is lost whole when one fragment is dropped, and the
/// simulator's run with unfragmented batches lost no command where one with whole-fleet
/// batches of about 95 KB went silent for 200 ms at a time.
pub const COMMAND_BATCH_BYTES: usize = 32 * 1024;

/// A repeated message field's tag and length prefix, at most, for messages this size.
const REPEATED_FIELD_OVERHEAD: usize = 4;

/// What a batch source is answered on.
struct BatchSource {
    publisher: Publisher<'static>,
    /// Held only to keep the key declared where it is received, as a vehicle's.
    _perception: Option<KeyExpr<'static>>,
}

/// The vehicles last heard through a batch, and the sources (`S`: what each is answered
/// on) they were heard through. A source is dropped with its last vehicle.
struct Batches<S> {
    vehicles: HashMap<String, Arc<str>>,
    /// Each source, with how many vehicles are routed through it.
    sources: HashMap<Arc<str>, (S, usize)>,
}

impl<S> Default for Batches<S> {
    fn default() -> Self {
        Batches {
            vehicles: HashMap::new(),
            sources: HashMap::new(),
        }
    }
}

impl<S> Batches<S> {
    /// Routes `vehicle_id`'s commands through `source` (which must be known); returns
    /// whether it was not routed there before.
    fn route(&mut self, vehicle_id: &str, source: &Arc<str>) -> bool {
        if self.vehicles.get(vehicle_id) == Some(source) {
            return false;
        }
        if let Some(previous) = self
            .vehicles
            .insert(vehicle_id.to_owned(), Arc::clone(source))
        {
            self.left(&previous);
        }
        if let Some((_, members)) = self.sources.get_mut(source) {
            *members += 1;
        }
        true
    }

    fn unroute(&mut self, vehicle_id: &str) {
        if let Some(source) = self.vehicles.remove(vehicle_id) {
            self.left(&source);
        }
    }

    fn left(&mut self, source: &Arc<str>) {
        if let Some((_, members)) = self.sources.get_mut(source) {
            *members = members.saturating_sub(1);
            if *members == 0 {
                // Dropping a publisher and its key undeclares them.
                self.sources.remove(source);
            }
        }
    }

    /// Every vehicle routed through `source`, which is dropped.
    fn sign_off(&mut self, source: &str) -> Vec<String> {
        let leaving: Vec<String> = self
            .vehicles
            .iter()
            .filter(|(_, via)| &***via == source)
            .map(|(id, _)| id.clone())
            .collect();
        for id in &leaving {
            self.vehicles.remove(id);
        }
        self.sources.remove(source);
        leaving
    }
}

struct Shared {
    controller: Controller,
    session: Session,
    config: ServiceConfig,
    modes: mpsc::UnboundedSender<ModeEvent>,
    commands: CommandPublishers,
    batches: std::sync::Mutex<Batches<BatchSource>>,
    /// How many vehicles are routed through batches: while none are, a perception on
    /// a vehicle's own key need not look at [`Shared::batches`].
    batched_vehicles: std::sync::atomic::AtomicUsize,
    /// `<prefix>/vehicle/<filter>/perception`: which vehicle ids this instance serves,
    /// for the ids inside a batch.
    served: KeyExpr<'static>,
    /// Rate limit of the warnings about refused batches, mono ns of the last one.
    last_batch_warning_ns: std::sync::atomic::AtomicU64,
}

/// [`Shared::batches`] locked, with the count beside it that a perception on its own key
/// reads without the lock.
struct BatchesGuard<'a> {
    batches: std::sync::MutexGuard<'a, Batches<BatchSource>>,
    batched_vehicles: &'a std::sync::atomic::AtomicUsize,
}

impl std::ops::Deref for BatchesGuard<'_> {
    type Target = Batches<BatchSource>;
    fn deref(&self) -> &Self::Target {
        &self.batches
    }
}

impl std::ops::DerefMut for BatchesGuard<'_> {
    fn deref_mut(&mut self) -> &mut Self::Target {
        &mut self.batches
    }
}

impl Drop for BatchesGuard<'_> {
    fn drop(&mut self) {
        self.batched_vehicles.store(
            self.batches.vehicles.len(),
            std::sync::atomic::Ordering::Relaxed,
        );
    }
}

/// What became of one perception, ready to publish (or nothing to publish).
fn counted_decision(
    controller: &Controller,
    vehicle_id: &str,
    outcome: PerceptionOutcome,
) -> Option<Decision> {
    let metrics = &controller.metrics;
    match outcome {
        PerceptionOutcome::Applied(decision) => {
            metrics
                .perceptions_applied
                .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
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
                .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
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

fn log_mode_change(vehicle_id: &str, change: &crosswalk_proto::ModeChange) {
    tracing::info!(
        vehicle = %vehicle_id,
        from = change.from_mode().as_str_name(),
        to = change.to_mode().as_str_name(),
        cause = change.reason.as_ref().map_or("", |r| r.cause.as_str()),
        "mode change"
    );
}

impl Shared {
    /// Publishes one decision: the command now, the mode change through the mode task.
    fn publish(&self, decision: &Decision) {
        let metrics = &self.controller.metrics;
        let sent = self.commands.put(
            &self.session,
            &self.config,
            &decision.vehicle_id,
            decision.command.encode_to_vec(),
        );
        match sent {
            Ok(new_vehicle) => {
                if new_vehicle {
                    // Its mode publisher too, now rather than at its first mode change:
                    // each declaration makes every route be computed again, so a fleet
                    // settles once all its vehicles are declared.
                    let _ = self.modes.send(ModeEvent::Joined {
                        vehicle_id: decision.vehicle_id.clone(),
                    });
                }
                metrics.count_published([&decision.command]);
            }
            Err(err) => {
                metrics
                    .publish_errors
                    .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                tracing::warn!(vehicle = %decision.vehicle_id, error = %err, "command not published");
            }
        }
        if let Some(change) = &decision.mode_change {
            log_mode_change(&decision.vehicle_id, change);
            let _ = self.modes.send(ModeEvent::Changed {
                vehicle_id: decision.vehicle_id.clone(),
                payload: change.encode_to_vec(),
            });
        }
    }

    fn on_sample(&self, sample: &Sample) {
        let controller = &self.controller;
        controller
            .metrics
            .perceptions_received
            .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let Some(vehicle_id) = self.config.vehicle_id_of(sample.key_expr().as_str()) else {
            return;
        };
        if !crate::batch::is_vehicle_id(vehicle_id) {
            // No state for it: a flood of long ids must not grow the fleet's memory.
            controller
                .metrics
                .count_rejection(Rejection::Invalid(crate::law::InputField::VehicleId));
            return;
        }
        if self.any_batched() {
            // Heard on its own key again: answered there from now on.
            self.unroute(vehicle_id);
        }
        if sample.kind() == SampleKind::Delete {
            // The vehicle signs off (parked, or a simulated crossing over): no fail-safe
            // commands for it until the forget timeout.
            if controller.fleet.forget(vehicle_id) {
                self.commands.forget(vehicle_id);
                controller
                    .metrics
                    .vehicles_signed_off
                    .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                tracing::debug!(vehicle = %vehicle_id, "vehicle signed off");
                let _ = self.modes.send(ModeEvent::Forgotten {
                    vehicle_id: vehicle_id.to_owned(),
                });
            }
            return;
        }
        let payload = sample.payload().to_bytes();
        let settings = controller.settings.snapshot();
        let now = controller.clock.now();
        let outcome = controller
            .fleet
            .on_perception(vehicle_id, &payload, &settings, now);
        if let Some(decision) = counted_decision(controller, vehicle_id, outcome) {
            self.publish(&decision);
        }
    }

    /// The routing table, locked. [`Shared::batched_vehicles`] is brought up to date
    /// when the lock is released, whatever the holder changed.
    fn batches(&self) -> BatchesGuard<'_> {
        let batches = match self.batches.lock() {
            Ok(guard) => guard,
            Err(poisoned) => poisoned.into_inner(),
        };
        BatchesGuard {
            batches,
            batched_vehicles: &self.batched_vehicles,
        }
    }

    /// Whether any vehicle is routed through a batch, without taking the lock.
    fn any_batched(&self) -> bool {
        self.batched_vehicles
            .load(std::sync::atomic::Ordering::Relaxed)
            > 0
    }

    fn unroute(&self, vehicle_id: &str) {
        self.batches().unroute(vehicle_id);
    }

    fn refuse_batch(&self, source: &str, fault: BatchFault, detail: &str) {
        self.controller
            .metrics
            .count_rejection(Rejection::Batch(fault));
        let now = self.controller.clock.now().mono_ns;
        let last = self
            .last_batch_warning_ns
            .load(std::sync::atomic::Ordering::Relaxed);
        if last == 0 || now.saturating_sub(last) >= 1_000_000_000 {
            self.last_batch_warning_ns
                .store(now.max(1), std::sync::atomic::Ordering::Relaxed);
            tracing::warn!(source = %source, reason = %detail, "perception batch refused");
        }
    }

    /// Whether this instance serves `vehicle_id`: one key chunk its filter admits.
    fn serves(&self, vehicle_id: &str) -> bool {
        if !crate::batch::is_vehicle_id(vehicle_id) {
            return false;
        }
        // The usual filter admits every chunk: no key to build per perception.
        self.config.vehicles == "*"
            || KeyExpr::try_from(self.config.perception_key(vehicle_id))
                .is_ok_and(|key| self.served.includes(&key))
    }

    /// A [`crosswalk_proto::PerceptionBatch`]: each perception stepped as if it had come
    /// alone, the answers published together on the source's command key.
    fn on_batch(&self, sample: &Sample) {
        let controller = &self.controller;
        let metrics = &controller.metrics;
        let Some(source) = self.config.batch_source_of(sample.key_expr().as_str()) else {
            return;
        };
        if sample.kind() == SampleKind::Delete {
            let leaving = self.batches().sign_off(source);
            for vehicle_id in leaving {
                if controller.fleet.forget(&vehicle_id) {
                    metrics
                        .vehicles_signed_off
                        .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                }
            }
            tracing::debug!(source = %source, "batch source signed off");
            return;
        }
        metrics
            .batches_received
            .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let batch = match crate::batch::decode(&sample.payload().to_bytes()) {
            Ok(batch) => batch,
            Err(refused) => {
                self.refuse_batch(source, refused.fault, &refused.detail);
                return;
            }
        };
        metrics.perceptions_received.fetch_add(
            batch.perceptions.len() as u64,
            std::sync::atomic::Ordering::Relaxed,
        );
        // Before any perception is stepped: a vehicle stepped but never answered would
        // have its fail-safe commands sent on keys of its own.
        let full = {
            let batches = self.batches();
            !batches.sources.contains_key(source) && batches.sources.len() >= MAX_BATCH_SOURCES
        };
        if full {
            self.refuse_batch(source, BatchFault::Sources, "too many batch sources");
            return;
        }
        let settings = controller.settings.snapshot();
        let now = controller.clock.now();
        let mut heard = Vec::with_capacity(batch.perceptions.len());
        let mut decisions = Vec::with_capacity(batch.perceptions.len());
        for perception in &batch.perceptions {
            let vehicle_id = perception.vehicle_id.as_str();
            if !self.serves(vehicle_id) {
                metrics.count_rejection(Rejection::Invalid(crate::law::InputField::VehicleId));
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
                    metrics
                        .publish_errors
                        .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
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

    fn declare_batch_source(&self, source: &str) -> Result<BatchSource, zenoh::Error> {
        let key = self
            .session
            .declare_keyexpr(self.config.batch_command_key(source))
            .wait()?;
        let publisher = self
            .session
            .declare_publisher(key)
            .priority(BATCH_ANSWER_PRIORITY)
            .congestion_control(CongestionControl::Drop)
            // Not express, as a vehicle's own command. Express took the way back's p99
            // at 1,000 vehicles from 1.3 ms to 0.4 ms in 10 s runs, but over 30 s runs it
            // lost most of the answers silently: each express message takes a batch of
            // the real-time queue to itself, and when none is free within Zenoh's drop
            // wait the message is dropped without an error to count. Dropped rather than
            // blocking all the same: the receive path and the watchdog must never wait
            // on one congested subscriber.
            .wait()?;
        let perception = self
            .session
            .declare_keyexpr(self.config.batch_perception_key(source))
            .wait()
            .ok();
        Ok(BatchSource {
            publisher,
            _perception: perception,
        })
    }

    /// `decisions`' commands and mode changes as [`crosswalk_proto::CommandBatch`]es, in
    /// order, each at most [`COMMAND_BATCH_BYTES`].
    fn publish_batch(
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
            batch.commands.push(decision.command);
            if let Some(change) = decision.mode_change {
                log_mode_change(&decision.vehicle_id, &change);
                batch.mode_changes.push(change);
            }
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
                metrics.mode_changes_published.fetch_add(
                    batch.mode_changes.len() as u64,
                    std::sync::atomic::Ordering::Relaxed,
                );
            }
            Err(err) => {
                metrics
                    .publish_errors
                    .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                tracing::warn!(source = %source, error = %err, "command batch not published");
            }
        }
    }

    /// The watchdog's decisions: each through the batch its vehicle was last heard
    /// through, or on its own key.
    fn publish_all(&self, decisions: Vec<Decision>) {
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
            match batches.vehicles.get(&decision.vehicle_id) {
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

    /// The raw round trip: the payload back, untouched, with the commands' QoS.
    fn on_ping(&self, sample: &Sample) {
        let sent = self
            .session
            .put(self.config.pong_key(), sample.payload().clone())
            .priority(Priority::RealTime)
            .congestion_control(CongestionControl::Drop)
            .wait();
        if let Err(err) = sent {
            tracing::debug!(error = %err, "pong not published");
        }
    }

    fn on_info(&self, query: &Query) {
        let settings = self.controller.settings.snapshot();
        let info = serde_json::json!({
            "instance_id": self.config.instance_id,
            "version": env!("CARGO_PKG_VERSION"),
            "law_clock": self.config.law_clock.as_str(),
            "vehicles": self.controller.fleet.len(),
            "rss_bytes": resident_set_bytes(),
            "params_revision": settings.params_revision(),
            "params": settings.params().get(),
            "overridden_states": settings
                .overridden_states()
                .iter()
                .map(|code| code.as_str())
                .collect::<Vec<_>>(),
        });
        if let Err(err) = query.reply(self.config.info_key(), info.to_string()).wait() {
            tracing::debug!(error = %err, "info reply failed");
        }
    }

    fn on_query(&self, query: &Query) {
        let now = self.controller.clock.now();
        let fleet = &self.controller.fleet;
        let asked = query.key_expr();
        let ids: Vec<String> = match self.config.vehicle_id_of(asked.as_str()) {
            Some(id) if !id.contains('*') && !id.contains('$') => vec![id.to_owned()],
            _ => fleet
                .summaries(now)
                .into_iter()
                .map(|v| v.vehicle_id)
                .collect(),
        };
        for id in ids {
            let Ok(key) = KeyExpr::try_from(format!("{}/vehicle/{id}/status", self.config.prefix))
            else {
                continue;
            };
            if !asked.intersects(&key) {
                continue;
            }
            if let Some(status) = fleet.status(&id, now) {
                if let Err(err) = query.reply(key, status.encode_to_vec()).wait() {
                    tracing::debug!(vehicle = %id, error = %err, "status reply failed");
                }
            }
        }
    }
}

/// This process's resident memory, from `/proc` (`None` where there is no `/proc`).
fn resident_set_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmRSS:"))?;
    let kib: u64 = line
        .trim_start_matches("VmRSS:")
        .trim()
        .trim_end_matches("kB")
        .trim()
        .parse()
        .ok()?;
    Some(kib * 1024)
}

/// The running bus; [`BusHandle::shutdown`] stops it cleanly.
pub struct BusHandle {
    shared: Arc<Shared>,
    token: LivelinessToken,
    subscriber: Subscriber<()>,
    batch_subscriber: Subscriber<()>,
    queryable: Queryable<()>,
    ping: Subscriber<()>,
    info: Queryable<()>,
    stop: watch::Sender<bool>,
    watchdog: JoinHandle<()>,
    mode_task: JoinHandle<()>,
}

impl std::fmt::Debug for BusHandle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BusHandle")
            .field("zid", &self.shared.session.zid())
            .finish()
    }
}

/// Opens the Zenoh session and starts serving the fleet on it.
pub async fn start(config: &ServiceConfig, controller: Controller) -> Result<BusHandle, BusError> {
    let session = zenoh::open(zenoh_config(&config.zenoh)?)
        .await
        .map_err(zenoh_error)?;
    let (modes_tx, modes_rx) = mpsc::unbounded_channel();
    let served = KeyExpr::try_from(config.perception_keyexpr())
        .map_err(|err| BusError::Config(err.to_string()))?;
    let shared = Arc::new(Shared {
        controller,
        session: session.clone(),
        config: config.clone(),
        modes: modes_tx,
        commands: CommandPublishers::new(),
        batches: std::sync::Mutex::new(Batches::default()),
        batched_vehicles: std::sync::atomic::AtomicUsize::new(0),
        served,
        last_batch_warning_ns: std::sync::atomic::AtomicU64::new(0),
    });

    let mode_task = tokio::spawn(publish_modes(
        session.clone(),
        config.clone(),
        Arc::clone(&shared.controller.metrics),
        modes_rx,
    ));
    let on_sample = Arc::clone(&shared);
    let subscriber = session
        .declare_subscriber(config.perception_keyexpr())
        .callback(move |sample: Sample| on_sample.on_sample(&sample))
        .await
        .map_err(zenoh_error)?;
    let on_batch = Arc::clone(&shared);
    let batch_subscriber = session
        .declare_subscriber(config.batch_keyexpr())
        .callback(move |sample: Sample| on_batch.on_batch(&sample))
        .await
        .map_err(zenoh_error)?;
    let on_query = Arc::clone(&shared);
    let queryable = session
        .declare_queryable(config.status_keyexpr())
        .callback(move |query: Query| on_query.on_query(&query))
        .await
        .map_err(zenoh_error)?;
    let on_ping = Arc::clone(&shared);
    let ping = session
        .declare_subscriber(config.ping_key())
        .callback(move |sample: Sample| on_ping.on_ping(&sample))
        .await
        .map_err(zenoh_error)?;
    let on_info = Arc::clone(&shared);
    let info = session
        .declare_queryable(config.info_key())
        .callback(move |query: Query| on_info.on_info(&query))
        .await
        .map_err(zenoh_error)?;
    let token = session
        .liveliness()
        .declare_token(config.liveliness_key())
        .await
        .map_err(zenoh_error)?;

    let (stop, stopped) = watch::channel(false);
    let watchdog = tokio::spawn(run_watchdog(Arc::clone(&shared), stopped));
    tracing::info!(
        zid = %session.zid(),
        perception = %config.perception_keyexpr(),
        liveliness = %config.liveliness_key(),
        "controller on the bus"
    );
    Ok(BusHandle {
        shared,
        token,
        subscriber,
        batch_subscriber,
        queryable,
        ping,
        info,
        stop,
        watchdog,
        mode_task,
    })
}

/// Every control period: fail-safe commands for vehicles whose input went stale.
async fn run_watchdog(shared: Arc<Shared>, mut stopped: watch::Receiver<bool>) {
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
                .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            tracing::info!(vehicle = %vehicle_id, "vehicle silent too long: forgotten");
            shared.commands.forget(&vehicle_id);
            if shared.any_batched() {
                shared.unroute(&vehicle_id);
            }
            let _ = shared.modes.send(ModeEvent::Forgotten { vehicle_id });
        }
    }
}

/// Owns the per-vehicle mode publishers; ends on [`ModeEvent::Stop`], after publishing
/// what was queued before it.
async fn publish_modes(
    session: Session,
    config: ServiceConfig,
    metrics: Arc<Metrics>,
    mut events: mpsc::UnboundedReceiver<ModeEvent>,
) {
    let mut publishers: HashMap<String, AdvancedPublisher<'static>> = HashMap::new();
    let declare = |vehicle_id: String| {
        let session = session.clone();
        let key = config.mode_key(&vehicle_id);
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
                                .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        }
                        Err(err) => {
                            metrics
                                .publish_errors
                                .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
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

impl BusHandle {
    pub fn session(&self) -> &Session {
        &self.shared.session
    }

    /// Stops taking perceptions, withdraws the liveliness token, publishes the mode
    /// changes still queued, and closes the session.
    pub async fn shutdown(self) -> Result<(), BusError> {
        let BusHandle {
            shared,
            token,
            subscriber,
            batch_subscriber,
            queryable,
            ping,
            info,
            stop,
            watchdog,
            mode_task,
        } = self;
        let _ = stop.send(true);
        let _ = watchdog.await;
        subscriber.undeclare().await.map_err(zenoh_error)?;
        batch_subscriber.undeclare().await.map_err(zenoh_error)?;
        queryable.undeclare().await.map_err(zenoh_error)?;
        ping.undeclare().await.map_err(zenoh_error)?;
        info.undeclare().await.map_err(zenoh_error)?;
        token.undeclare().await.map_err(zenoh_error)?;
        let _ = shared.modes.send(ModeEvent::Stop);
        let _ = mode_task.await;
        shared.session.close().await.map_err(zenoh_error)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const REAL_TIME_QUEUE_KEY: &str = "transport/link/tx/queue/size/real_time";

    fn options(file: Option<std::path::PathBuf>) -> ZenohOptions {
        ZenohOptions {
            zenoh_config: file,
            connect: Vec::new(),
            listen: Vec::new(),
            mode: None,
            multicast_scouting: false,
            credentials: None,
        }
    }

    #[test]
    fn the_batch_answers_queue_is_deepened_unless_the_integrators_file_sizes_it() {
        let raised = zenoh_config(&options(None)).unwrap();
        assert_eq!(
            raised.get_json(BATCH_ANSWER_QUEUE_KEY).unwrap(),
            BATCH_ANSWER_QUEUE_BATCHES.to_string()
        );
        assert_eq!(
            raised.get_json(REAL_TIME_QUEUE_KEY).unwrap(),
            Config::default().get_json(REAL_TIME_QUEUE_KEY).unwrap(),
            "a vehicle's own commands keep Zenoh's shallow queue"
        );
        let file = std::env::temp_dir().join(format!(
            "crosswalk-batch-answer-queue-{}.json5",
            std::process::id()
        ));
        std::fs::write(
            &file,
            "{ transport: { link: { tx: { queue: { size: { interactive_high: 4 } } } } } }",
        )
        .unwrap();
        let kept = zenoh_config(&options(Some(file.clone())));
        std::fs::remove_file(&file).ok();
        assert_eq!(kept.unwrap().get_json(BATCH_ANSWER_QUEUE_KEY).unwrap(), "4");
    }

    fn with_sources(names: &[&str]) -> (Batches<()>, Vec<Arc<str>>) {
        let mut batches = Batches::default();
        let keys: Vec<Arc<str>> = names.iter().map(|n| Arc::from(*n)).collect();
        for key in &keys {
            batches.sources.insert(Arc::clone(key), ((), 0));
        }
        (batches, keys)
    }

    #[test]
    fn a_source_lives_as_long_as_a_vehicle_is_routed_through_it() {
        let (mut batches, keys) = with_sources(&["gw-a", "gw-b"]);
        assert!(batches.route("v1", &keys[0]));
        assert!(!batches.route("v1", &keys[0]), "already routed there");
        assert!(batches.route("v2", &keys[0]));
        assert_eq!(batches.sources["gw-a"].1, 2);
        // v1 moves to the other gateway; v2 still holds gw-a.
        assert!(batches.route("v1", &keys[1]));
        assert_eq!(batches.sources["gw-a"].1, 1);
        assert_eq!(batches.sources["gw-b"].1, 1);
        batches.unroute("v2");
        assert!(
            !batches.sources.contains_key("gw-a"),
            "its last vehicle left"
        );
        assert_eq!(batches.vehicles.len(), 1);
        batches.unroute("never-routed");
        assert_eq!(batches.vehicles.len(), 1);
    }

    #[test]
    fn a_sign_off_takes_exactly_its_sources_vehicles() {
        let (mut batches, keys) = with_sources(&["gw-a", "gw-b"]);
        for id in ["a1", "a2", "a3"] {
            batches.route(id, &keys[0]);
        }
        batches.route("b1", &keys[1]);
        let mut leaving = batches.sign_off("gw-a");
        leaving.sort();
        assert_eq!(leaving, ["a1", "a2", "a3"]);
        assert!(!batches.sources.contains_key("gw-a"));
        assert_eq!(batches.vehicles.keys().collect::<Vec<_>>(), ["b1"]);
        assert!(batches.sign_off("gw-unknown").is_empty());
        assert_eq!(batches.sources["gw-b"].1, 1);
    }
}
