//! The live closed loop: a fleet of simulated vehicles, each driving an endless series
//! of crossings in real time, publishing perception at a fixed rate to whatever
//! controller serves them and applying the commands that come back through the plant.
//! A command that has not arrived by the vehicle's next step is missing, and counted.
//!
//! Each vehicle follows the command contract (SPEC section 5.5) with the law crate's
//! [`CommandFollower`], on its own clock (the wall clock it stamps its perceptions
//! with): the freshest command by sequence, never past its validity, then its fallback,
//! then its own FAIL_SAFE brake. So a vehicle whose controller (or router) dies does what
//! a real one must. Each expiry and recovery can be logged as a JSON line, which is how a
//! deployment test times them.
//!
//! Vehicles are spread evenly over the period, as a real fleet's unsynchronised
//! clocks are, so the controller sees a steady stream rather than one burst per period.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use hdrhistogram::Histogram;
use prost::Message;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::Sample;
use zenoh::{Session, Wait};

use crosswalk_law::rule_table::StateCode;
use crosswalk_law::{
    CommandFollower, DecisionProfile, Kinematics, Params, Receipt, RightOfWayRule, Source,
};
use crosswalk_proto as wire;

use crosswalk_bus::wire::received_command;
use crosswalk_bus::KeySpace;

use crate::bus::{
    command_keyexpr, declare_command_key, perception, perception_publisher, run_nonce, BusError,
};
use crate::contact::EscapeMargins;
use crate::pedestrian::GapAcceptance;
use crate::scenario::Profile;
use crate::sweep::CASES;
use crate::trial::{Crossing, Observation, TrialConfig};

/// The live loop wakes at most this often: perceptions that fall due within one tick
/// leave together. Waking for every vehicle (1,000 at 50 Hz are 20 µs apart) spends much
/// of the simulator's main thread on waking Zenoh's transmit task, once per message; a
/// tick of a millisecond makes the bursts themselves queue, and raises the latency of a
/// small fleet; a quarter of one does neither.
pub const SEND_TICK: Duration = Duration::from_micros(250);

/// The send tick of a fleet through batch keys, as a gateway batches: a millisecond's
/// perceptions in one batch. The transport's cost is per message rather than per byte
/// (Zenoh alone, echoing 5,000 vehicles' batches, spends 1.0 µs a perception at a
/// quarter-millisecond tick and 0.4 µs at a millisecond: `zenoh_echo_floor --tick-us`),
/// and on two cores shared with the controller the difference shows in the commands
/// missing. A perception waits in the gateway until the tick; its latency counts from
/// when its batch leaves.
pub const BATCH_SEND_TICK: Duration = Duration::from_millis(1);

/// Most perceptions the simulator puts in one batch: what falls due in a wake is sent in
/// batches of at most this many. Small enough that a batch (and its answer) fits one
/// Zenoh batch on the link, about 64 KiB, and is never fragmented: a loop that fell a
/// round behind would otherwise send the whole fleet as one fragmented message.
pub const BATCH_PERCEPTIONS: usize = 256;

/// What to run.
#[derive(Debug, Clone)]
pub struct LiveConfig {
    pub vehicles: usize,
    pub rate_hz: f64,
    pub duration: Duration,
    pub seed: u64,
    pub state_code: StateCode,
    pub rule: RightOfWayRule,
    /// The parameters the vehicles' plants and scenarios are drawn from (speed limit,
    /// delay, footprint); the controller decides with its own.
    pub params: Params,
    /// Vehicle ids start with these, in turn (`a-`, `b-`: one per controller shard);
    /// `[""]` for plain ids.
    pub id_prefixes: Vec<String>,
    /// How long a vehicle applies a command that carries no contract (from a controller
    /// without it) before it brakes on its own.
    pub command_timeout: Duration,
    pub keys: KeyLayout,
    /// What falls due within this is sent together ([`KeyLayout::send_tick`] unless set).
    pub send_tick: Duration,
}

/// How the fleet's perceptions and commands travel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum KeyLayout {
    /// Each vehicle on its own keys, as a vehicle on the road publishes.
    #[default]
    PerVehicle,
    /// A fleet gateway's way: what falls due in one send tick ([`BATCH_SEND_TICK`])
    /// goes in a `PerceptionBatch` per id prefix (of at most [`BATCH_PERCEPTIONS`]),
    /// answered in `CommandBatch`es.
    Batch,
    /// Each vehicle a ROS 2 node on rmw_zenoh (Jazzy's keys, domain 0), its id the
    /// namespace: CDR with rmw_zenoh's attachment, against `serve --ros2 jazzy`.
    Ros2,
    /// Half the fleet on its own protobuf keys, half as ROS 2 nodes, in one run: the
    /// latency of each path is reported apart.
    Mixed,
}

impl KeyLayout {
    pub fn as_str(self) -> &'static str {
        match self {
            KeyLayout::PerVehicle => "per-vehicle",
            KeyLayout::Batch => "batch",
            KeyLayout::Ros2 => "ros2",
            KeyLayout::Mixed => "mixed",
        }
    }

    /// How vehicle `index` of the fleet travels.
    fn link(self, index: usize) -> LinkKind {
        match self {
            KeyLayout::PerVehicle => LinkKind::OwnKeys,
            KeyLayout::Batch => LinkKind::Batch,
            KeyLayout::Ros2 => LinkKind::Ros2,
            KeyLayout::Mixed if index % 2 == 0 => LinkKind::OwnKeys,
            KeyLayout::Mixed => LinkKind::Ros2,
        }
    }

    fn uses(self, link: LinkKind) -> bool {
        match self {
            KeyLayout::Mixed => matches!(link, LinkKind::OwnKeys | LinkKind::Ros2),
            layout => layout.link(0) == link,
        }
    }

    /// How long the live loop lets perceptions fall due before it sends them.
    pub fn send_tick(self) -> Duration {
        match self {
            KeyLayout::Batch => BATCH_SEND_TICK,
            _ => SEND_TICK,
        }
    }
}

/// One vehicle's path to the controller.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum LinkKind {
    OwnKeys,
    Batch,
    Ros2,
}

impl LinkKind {
    const ALL: [LinkKind; 3] = [LinkKind::OwnKeys, LinkKind::Batch, LinkKind::Ros2];

    fn as_str(self) -> &'static str {
        match self {
            LinkKind::OwnKeys => "per-vehicle",
            LinkKind::Batch => "batch",
            LinkKind::Ros2 => "ros2",
        }
    }

    fn index(self) -> usize {
        match self {
            LinkKind::OwnKeys => 0,
            LinkKind::Batch => 1,
            LinkKind::Ros2 => 2,
        }
    }
}

/// Latency percentiles, µs.
#[derive(Debug, Clone, Copy, Default, Serialize, PartialEq)]
pub struct LatencyUs {
    pub p50: f64,
    pub p90: f64,
    pub p99: f64,
    pub max: f64,
    pub samples: u64,
}

impl LatencyUs {
    pub fn of(histogram: &Histogram<u64>) -> LatencyUs {
        let us = |ns: u64| ns as f64 / 1e3;
        if histogram.is_empty() {
            return LatencyUs::default();
        }
        LatencyUs {
            p50: us(histogram.value_at_quantile(0.50)),
            p90: us(histogram.value_at_quantile(0.90)),
            p99: us(histogram.value_at_quantile(0.99)),
            max: us(histogram.max()),
            samples: histogram.len(),
        }
    }
}

/// The end-to-end latency in two legs, µs.
#[derive(Debug, Clone, Copy, Default, Serialize, PartialEq)]
pub struct Legs {
    /// Perception published to the controller taking it.
    pub to_controller: LatencyUs,
    /// The controller taking it to its command's arrival.
    pub from_controller: LatencyUs,
}

/// The result of a live run.
#[derive(Debug, Clone, Serialize)]
pub struct LiveReport {
    pub vehicles: usize,
    pub rate_hz: f64,
    pub duration_s: f64,
    /// Crossings finished (the ego's rear cleared the crosswalk).
    pub crossings: u64,
    pub collisions: u64,
    /// Of the collisions, those one escape could have avoided from the instant the
    /// pedestrian stepped off (the safety envelope's judgement, replayed from the
    /// crossing's own state): what the closed loop is accountable for.
    pub contacts_avoidable: u64,
    /// Those no escape could have avoided: she stepped off too close ahead.
    pub contacts_unavoidable: u64,
    pub legality_violations: u64,
    /// Closest any pedestrian came to any footprint, m.
    pub min_distance_m: f64,
    /// The fleet's speed averaged over every vehicle step, m/s: what yielding, late
    /// commands, fallbacks and the vehicles' own brake cost in progress. Runs with the
    /// same seed and fleet compare; a run under a fault against one without tells what
    /// the fault cost.
    pub mean_speed_mps: f64,
    /// Perception publication to the answering command's arrival.
    pub latency_us: LatencyUs,
    /// The same, of the perceptions sent once every vehicle had had its first command:
    /// keeping up with a fleet already joined, apart from taking it on.
    pub latency_once_joined_us: LatencyUs,
    /// The same, split at the command's stamp (the controller's wall clock when it took
    /// the perception): which way the time goes. Meaningful when both processes read
    /// the same clock, as on one machine.
    pub legs_us: Legs,
    /// The end-to-end latency of each path the fleet used (`per-vehicle`, `batch`,
    /// `ros2`): in a mixed run, the two paths side by side.
    pub latency_by_keys_us: std::collections::BTreeMap<&'static str, LatencyUs>,
    pub perceptions_sent: u64,
    pub commands_received: u64,
    /// Perceptions whose command arrived before the vehicle's next step.
    pub answered_in_time: u64,
    /// Steps on which the answer to the previous perception had not arrived.
    pub missing_commands: u64,
    /// Of those, the steps before every vehicle had had a command in time: the
    /// controller taking the fleet on (declaring each new vehicle's keys), not falling
    /// behind a fleet it already controls.
    pub missing_while_fleet_joins: u64,
    /// When the last vehicle got its first command, s after the start; `None` if some
    /// vehicle never got one.
    pub fleet_joined_after_s: Option<f64>,
    /// Commands that answered an older perception than the last one sent. The vehicle
    /// still follows one when it is the freshest it has.
    pub late_commands: u64,
    /// Commands the vehicles ignored: duplicates, or older by sequence than the one held.
    pub ignored_commands: u64,
    /// Refusals received: an overloaded controller would not take the vehicle on (it
    /// brakes on its own). Not counted as answers.
    pub refusals: u64,
    pub messages_per_s: f64,
    /// Times a vehicle's command expired with no fresher one come: it went on to the
    /// command's fallback (or, without one, its own brake).
    pub command_expiries: u64,
    /// Steps driven on a fallback.
    pub fallback_steps: u64,
    /// Times a vehicle that had been commanded came to its own FAIL_SAFE brake: its
    /// last command and that command's fallback were spent.
    pub vehicle_fail_safe_entries: u64,
    /// Steps driven on its own FAIL_SAFE brake, before the first command included.
    pub vehicle_fail_safe_steps: u64,
}

/// A line of the events log.
#[derive(Debug, Serialize)]
#[serde(tag = "event", rename_all = "snake_case")]
enum Event<'a> {
    Started {
        wall_ns: u64,
        vehicles: usize,
        vehicle_ids: &'a [String],
    },
    /// Its command expired with no fresher one: `then` is `fallback` or `fail_safe`.
    Expired {
        wall_ns: u64,
        vehicle_id: &'a str,
        /// Since the command it held was received.
        silent_ms: f64,
        then: Source,
    },
    /// It came to its own FAIL_SAFE brake: the fallback, too, is spent.
    FailSafe {
        wall_ns: u64,
        vehicle_id: &'a str,
        silent_ms: f64,
    },
    /// The footprint touched the pedestrian, judged as the safety envelope judges a
    /// cell from the crossing's state when she stepped off.
    Contact {
        wall_ns: u64,
        vehicle_id: &'a str,
        avoidable: bool,
        /// Each escape's closest pass from the step-off, m (0 on contact; null when she
        /// never came near).
        escapes: EscapeMargins,
        /// What the vehicle applied at the contact.
        applying: Source,
        mode: crosswalk_law::Mode,
        speed_mps: f64,
        /// The vehicle when she stepped off.
        step_off_distance_to_stop_m: f64,
        step_off_speed_mps: f64,
        /// From her step-off to the contact.
        since_step_off_s: f64,
        ego_lane: u8,
        accepted_gap_s: f64,
    },
    /// A valid command again after an expiry.
    Commanded {
        wall_ns: u64,
        vehicle_id: &'a str,
        /// How long it went without a valid command.
        expired_ms: f64,
    },
}

fn log_event(
    events: &mut Option<&mut dyn std::io::Write>,
    event: &Event<'_>,
) -> Result<(), BusError> {
    let Some(out) = events else {
        return Ok(());
    };
    let line = serde_json::to_string(event).map_err(|e| BusError::Events(e.into()))?;
    writeln!(out, "{line}")
        .and_then(|()| out.flush())
        .map_err(BusError::Events)
}

/// What a vehicle hears, shared with the subscriber callback: its command follower,
/// and whether the perception it awaits has been answered.
#[derive(Debug)]
struct Mailbox {
    link: Option<LinkKind>,
    awaiting: u64,
    sent_at: Option<Instant>,
    sent_wall_ns: u64,
    answered: bool,
    follower: CommandFollower,
    /// The vehicle's clock when the follower last took a command, ns.
    taken_wall_ns: Option<u64>,
}

impl Mailbox {
    fn new(link: Option<LinkKind>, legacy_hold: Duration) -> Mailbox {
        Mailbox {
            link,
            awaiting: 0,
            sent_at: None,
            sent_wall_ns: 0,
            answered: false,
            follower: CommandFollower::new(duration_ns(legacy_hold)),
            taken_wall_ns: None,
        }
    }
}

fn duration_ns(duration: Duration) -> u64 {
    u64::try_from(duration.as_nanos()).unwrap_or(u64::MAX)
}

fn lock<T>(mutex: &Mutex<T>) -> MutexGuard<'_, T> {
    match mutex.lock() {
        Ok(guard) => guard,
        Err(poisoned) => poisoned.into_inner(),
    }
}

/// The part of the run the subscriber callback writes.
struct Inbox {
    mailboxes: Vec<Mutex<Mailbox>>,
    latency: Mutex<Latencies>,
    /// When the last vehicle had its first command.
    joined_at: std::sync::OnceLock<Instant>,
    received: AtomicU64,
    late: AtomicU64,
    ignored: AtomicU64,
    refused: AtomicU64,
}

impl Inbox {
    /// Vehicle `index`'s perception `sequence` leaves now: the answer to it is awaited.
    fn sending(&self, index: usize, sequence: u64, sent_at: Instant, sent_wall_ns: u64) {
        if let Some(mailbox) = self.mailboxes.get(index) {
            let mut mailbox = lock(mailbox);
            mailbox.awaiting = sequence;
            mailbox.answered = false;
            mailbox.sent_at = Some(sent_at);
            mailbox.sent_wall_ns = sent_wall_ns;
        }
    }

    /// A command for vehicle `index`, arrived at `(instant, wall clock ns)`.
    fn deliver(&self, index: usize, command: &wire::AccelerationCommand, arrived: (Instant, u64)) {
        let (arrived, arrived_wall_ns) = arrived;
        let Some(mailbox) = self.mailboxes.get(index) else {
            return;
        };
        self.received.fetch_add(1, Ordering::Relaxed);
        let mut mailbox = lock(mailbox);
        // A command whose acceleration is not a number is no command: the vehicle keeps
        // to what it held.
        if let Some(received) = received_command(command) {
            match mailbox.follower.receive(received, arrived_wall_ns) {
                Receipt::Taken => mailbox.taken_wall_ns = Some(arrived_wall_ns),
                Receipt::Duplicate | Receipt::Older => {
                    self.ignored.fetch_add(1, Ordering::Relaxed);
                }
            }
        } else {
            self.ignored.fetch_add(1, Ordering::Relaxed);
        }
        if command.refusal() != wire::Refusal::None {
            self.refused.fetch_add(1, Ordering::Relaxed);
            return;
        }
        if command.perception_sequence != mailbox.awaiting || mailbox.answered {
            self.late.fetch_add(1, Ordering::Relaxed);
            return;
        }
        mailbox.answered = true;
        if let Some(sent_at) = mailbox.sent_at {
            let ns = arrived.saturating_duration_since(sent_at).as_nanos();
            let ns = u64::try_from(ns).unwrap_or(u64::MAX);
            let mut latencies = lock(&self.latency);
            let _ = latencies.end_to_end.record(ns);
            if self.joined_at.get().is_some_and(|&at| sent_at >= at) {
                let _ = latencies.once_joined.record(ns);
            }
            if let Some(link) = mailbox.link {
                let _ = latencies.by_link[link.index()].record(ns);
            }
            // Clocks apart, or stepped in between: no legs rather than wrong ones.
            if (mailbox.sent_wall_ns..=arrived_wall_ns).contains(&command.stamp_ns) {
                let _ = latencies
                    .to_controller
                    .record(command.stamp_ns - mailbox.sent_wall_ns);
                let _ = latencies
                    .from_controller
                    .record(arrived_wall_ns - command.stamp_ns);
            }
        }
    }
}

struct Latencies {
    end_to_end: Histogram<u64>,
    once_joined: Histogram<u64>,
    to_controller: Histogram<u64>,
    from_controller: Histogram<u64>,
    /// By [`LinkKind::index`].
    by_link: [Histogram<u64>; 3],
}

impl Latencies {
    fn new() -> Latencies {
        Latencies {
            end_to_end: histogram(),
            once_joined: histogram(),
            to_controller: histogram(),
            from_controller: histogram(),
            by_link: [histogram(), histogram(), histogram()],
        }
    }

    fn by_keys(&self) -> std::collections::BTreeMap<&'static str, LatencyUs> {
        LinkKind::ALL
            .iter()
            .filter(|link| !self.by_link[link.index()].is_empty())
            .map(|link| (link.as_str(), LatencyUs::of(&self.by_link[link.index()])))
            .collect()
    }

    fn legs(&self) -> Legs {
        Legs {
            to_controller: LatencyUs::of(&self.to_controller),
            from_controller: LatencyUs::of(&self.from_controller),
        }
    }
}

pub(crate) fn histogram() -> Histogram<u64> {
    // Auto-resizing, so no latency is ever out of range.
    Histogram::new(3).expect("3 significant figures is within hdrhistogram's 0..=5")
}

/// A vehicle's own keys, in [`KeyLayout::PerVehicle`].
struct OwnKeys {
    /// Declared once: a put on a bare key resolves its route every time.
    publisher: zenoh::pubsub::Publisher<'static>,
    /// Its command key, declared where the commands arrive so they are routed fast;
    /// held only to keep it declared.
    _command_key: zenoh::key_expr::KeyExpr<'static>,
}

/// One id prefix's batch keys, in [`KeyLayout::Batch`].
struct BatchKeys {
    publisher: zenoh::pubsub::Publisher<'static>,
    /// Held only to keep it declared, as a vehicle's command key.
    _command_key: zenoh::key_expr::KeyExpr<'static>,
    /// What fell due in this wake, not yet sent, with each vehicle's index.
    pending: Vec<(usize, wire::Perception)>,
}

impl BatchKeys {
    /// Sends what is pending as one batch, stamped and timed from now: one reading of
    /// each clock for the batch rather than two a vehicle.
    fn flush(&mut self, inbox: &Inbox) -> Result<(), BusError> {
        if self.pending.is_empty() {
            return Ok(());
        }
        let (sent_at, sent_wall_ns) = (Instant::now(), wall_ns());
        let perceptions = std::mem::take(&mut self.pending)
            .into_iter()
            .map(|(index, mut perception)| {
                perception.stamp_ns = sent_wall_ns;
                inbox.sending(index, perception.sequence, sent_at, sent_wall_ns);
                perception
            })
            .collect();
        let batch = wire::PerceptionBatch { perceptions };
        self.publisher
            .put(batch.encode_to_vec())
            .wait()
            .map_err(BusError::Zenoh)
    }
}

/// A vehicle's ROS 2 node, in [`KeyLayout::Ros2`]: its perception publisher on
/// rmw_zenoh's key, and what rmw_zenoh attaches to every sample.
struct Ros2Keys {
    publisher: zenoh::pubsub::Publisher<'static>,
    /// Its command key, declared where the commands arrive (as a vehicle's own command
    /// key is); held only to keep it declared.
    _command_key: zenoh::key_expr::KeyExpr<'static>,
    gid: crosswalk_ros2::rmw::Gid,
    sequence: i64,
}

impl Ros2Keys {
    fn put(&mut self, message: &wire::Perception) -> Result<(), BusError> {
        let payload =
            crosswalk_ros2::cdr::encode(&crosswalk_ros2::convert::perception_from_wire(message))
                .map_err(|e| BusError::Zenoh(e.to_string().into()))?;
        self.sequence += 1;
        let attachment = crosswalk_ros2::rmw::Attachment {
            sequence_number: self.sequence,
            source_timestamp_ns: i64::try_from(message.stamp_ns).unwrap_or(i64::MAX),
            source_gid: self.gid,
        };
        self.publisher
            .put(payload)
            .attachment(attachment.to_bytes())
            .wait()
            .map_err(BusError::Zenoh)
    }
}

/// The ROS 2 domain the simulated nodes are in.
const ROS2_DOMAIN: u32 = 0;

/// The rmw_zenoh key of a topic of vehicle `id` (its namespace), with Jazzy's hash.
fn ros2_key(id: &str, topic: &str, ty: &str) -> Result<String, BusError> {
    let hash =
        crosswalk_ros2::msg::type_hash(ty).map_err(|e| BusError::Zenoh(e.to_string().into()))?;
    Ok(crosswalk_ros2::rmw::topic_key(
        ROS2_DOMAIN,
        &crosswalk_ros2::topics::fully_qualified(Some(id), topic),
        ty,
        &hash,
    ))
}

/// How one vehicle reaches the controller.
enum Link {
    OwnKeys(OwnKeys),
    /// Through its id prefix's batch.
    Batch,
    Ros2(Ros2Keys),
}

struct Vehicle {
    id: String,
    link: Link,
    /// Which id prefix (and so which batch) it belongs to.
    group: usize,
    rng: ChaCha8Rng,
    crossing: Crossing,
    sequence: u64,
    next_due: Instant,
    /// Whether any command has answered it yet.
    answered_once: bool,
    /// Where its last step's acceleration came from.
    source: Source,
    /// Since when (its clock, ns) it has been without a valid command, if it is.
    expired_since_ns: Option<u64>,
    /// What it last reported of itself: its own fail-safe brake is computed from it.
    last_seen: Kinematics,
    /// Its crossing as it stood when the pedestrian stepped off, and what it saw then:
    /// a contact is judged from there.
    step_off: Option<(Crossing, Observation)>,
}

fn next_crossing(config: &LiveConfig, rng: &mut ChaCha8Rng) -> Crossing {
    use rand::Rng;
    let (lane, side) = CASES[rng.random_range(0..CASES.len())];
    let gap = GapAcceptance::default().sample(rng);
    let mut trial = TrialConfig::new(
        config.params,
        config.rule,
        Profile::Simulation.road(),
        lane,
        side,
        gap,
    );
    trial.step_s = 1.0 / config.rate_hz;
    Crossing::new(&trial)
}

/// Counts and logs the contact `vehicle`'s crossing has just made, avoidable or not.
fn judge_contact(
    vehicle: &Vehicle,
    applied: &crosswalk_law::Applied,
    now_wall_ns: u64,
    report: &mut LiveReport,
    events: &mut Option<&mut dyn std::io::Write>,
) -> Result<(), BusError> {
    report.collisions += 1;
    let Some((at_step_off, seen)) = &vehicle.step_off else {
        // A pedestrian still on the curb cannot be touched; were it to happen, it would
        // count against the loop rather than be excused.
        report.contacts_avoidable += 1;
        return Ok(());
    };
    let escapes = EscapeMargins::replayed_from(at_step_off);
    let avoidable = escapes.avoidable();
    if avoidable {
        report.contacts_avoidable += 1;
    } else {
        report.contacts_unavoidable += 1;
    }
    let step_s = at_step_off.config().step_s;
    let since_step_off_s =
        (vehicle.crossing.outcome().duration_s - at_step_off.outcome().duration_s - step_s)
            .max(0.0);
    log_event(
        events,
        &Event::Contact {
            wall_ns: now_wall_ns,
            vehicle_id: &vehicle.id,
            avoidable,
            escapes,
            applying: applied.source,
            mode: applied.mode,
            speed_mps: vehicle.last_seen.speed_mps,
            step_off_distance_to_stop_m: seen.distance_to_stop_m,
            step_off_speed_mps: seen.speed_mps,
            since_step_off_s,
            ego_lane: at_step_off.config().ego_lane,
            accepted_gap_s: at_step_off.config().accepted_gap_s,
        },
    )
}

/// Progress as the run goes: `(elapsed, report so far)`.
pub type Progress<'a> = &'a mut dyn FnMut(Duration, &LiveReport);

/// Runs the fleet for `config.duration` against the controller(s) on the bus.
pub fn run(
    session: &Session,
    keys: &KeySpace,
    config: &LiveConfig,
    progress: Progress<'_>,
    mut events: Option<&mut dyn std::io::Write>,
) -> Result<LiveReport, BusError> {
    let nonce = run_nonce("live");
    let prefixes: &[String] = if config.id_prefixes.is_empty() {
        &[String::new()]
    } else {
        &config.id_prefixes
    };
    let ids: Vec<String> = (0..config.vehicles)
        .map(|i| format!("{}{nonce}{i}", prefixes[i % prefixes.len()]))
        .collect();
    let inbox = Arc::new(Inbox {
        mailboxes: (0..config.vehicles)
            .map(|_| Mutex::new(Mailbox::new(None, config.command_timeout)))
            .collect(),
        latency: Mutex::new(Latencies::new()),
        joined_at: std::sync::OnceLock::new(),
        received: AtomicU64::new(0),
        late: AtomicU64::new(0),
        ignored: AtomicU64::new(0),
        refused: AtomicU64::new(0),
    });
    let mut subscribers = Vec::with_capacity(prefixes.len());
    let mut batches = Vec::new();
    for id_prefix in prefixes {
        let callback_inbox = Arc::clone(&inbox);
        let callback_keys = keys.clone();
        let callback_start = format!("{id_prefix}{nonce}");
        let index_of = move |vehicle_id: &str| {
            vehicle_id
                .strip_prefix(callback_start.as_str())
                .and_then(|n| n.parse::<usize>().ok())
        };
        if config.keys.uses(LinkKind::OwnKeys) {
            let callback_inbox = Arc::clone(&callback_inbox);
            let index_of = index_of.clone();
            subscribers.push(
                session
                    .declare_subscriber(command_keyexpr(keys, &format!("{id_prefix}{nonce}")))
                    .callback(move |sample: Sample| {
                        let arrived = (Instant::now(), wall_ns());
                        let Some(index) = callback_keys
                            .vehicle_of(sample.key_expr().as_str())
                            .and_then(&index_of)
                        else {
                            return;
                        };
                        if let Ok(command) =
                            wire::AccelerationCommand::decode(&*sample.payload().to_bytes())
                        {
                            callback_inbox.deliver(index, &command, arrived);
                        }
                    })
                    .wait()
                    .map_err(BusError::Zenoh)?,
            );
        }
        if config.keys.uses(LinkKind::Ros2) {
            let callback_inbox = Arc::clone(&callback_inbox);
            let index_of = index_of.clone();
            // Every vehicle of the prefix: its namespace is the key's second chunk.
            let keyexpr = ros2_key(
                &format!("{id_prefix}{nonce}$*"),
                crosswalk_ros2::topics::COMMAND,
                crosswalk_ros2::topics::COMMAND_TYPE,
            )?;
            subscribers.push(
                session
                    .declare_subscriber(keyexpr)
                    .callback(move |sample: Sample| {
                        let arrived = (Instant::now(), wall_ns());
                        let key = sample.key_expr().as_str();
                        let Some(vehicle_id) = key.split('/').nth(1) else {
                            return;
                        };
                        let Some(index) = index_of(vehicle_id) else {
                            return;
                        };
                        if let Ok(command) = crosswalk_ros2::cdr::decode::<
                            crosswalk_ros2::types::AccelerationCommand,
                        >(&sample.payload().to_bytes())
                        {
                            let command =
                                crosswalk_ros2::convert::command_to_wire(vehicle_id, &command);
                            callback_inbox.deliver(index, &command, arrived);
                        }
                    })
                    .wait()
                    .map_err(BusError::Zenoh)?,
            );
        }
        if config.keys.uses(LinkKind::Batch) {
            let source = format!("{id_prefix}{nonce}");
            let command_key = session
                .declare_keyexpr(keys.batch_command(&source))
                .wait()
                .map_err(BusError::Zenoh)?;
            let perception_key = session
                .declare_keyexpr(keys.batch_perception(&source))
                .wait()
                .map_err(BusError::Zenoh)?;
            let publisher = session
                .declare_publisher(perception_key)
                .priority(Priority::RealTime)
                .congestion_control(CongestionControl::Drop)
                .wait()
                .map_err(BusError::Zenoh)?;
            let callback_inbox = Arc::clone(&callback_inbox);
            subscribers.push(
                session
                    .declare_subscriber(command_key.clone())
                    .callback(move |sample: Sample| {
                        let arrived = (Instant::now(), wall_ns());
                        let Ok(batch) = wire::CommandBatch::decode(&*sample.payload().to_bytes())
                        else {
                            return;
                        };
                        for command in &batch.commands {
                            if let Some(index) = index_of(&command.vehicle_id) {
                                callback_inbox.deliver(index, command, arrived);
                            }
                        }
                    })
                    .wait()
                    .map_err(BusError::Zenoh)?,
            );
            batches.push(BatchKeys {
                publisher,
                _command_key: command_key,
                pending: Vec::new(),
            });
        }
    }

    let period = Duration::from_secs_f64(1.0 / config.rate_hz);
    let started = Instant::now();
    let mut fleet: Vec<Vehicle> = Vec::with_capacity(config.vehicles);
    for (i, id) in ids.iter().enumerate() {
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
        rng.set_stream(i as u64);
        let crossing = next_crossing(config, &mut rng);
        let id = id.clone();
        let link_kind = config.keys.link(i);
        lock(&inbox.mailboxes[i]).link = Some(link_kind);
        let link = match link_kind {
            LinkKind::OwnKeys => Link::OwnKeys(OwnKeys {
                publisher: perception_publisher(session, keys, &id, CongestionControl::Drop)?,
                _command_key: declare_command_key(session, keys, &id)?,
            }),
            LinkKind::Batch => Link::Batch,
            LinkKind::Ros2 => {
                let key = ros2_key(
                    &id,
                    crosswalk_ros2::topics::PERCEPTION,
                    crosswalk_ros2::topics::PERCEPTION_TYPE,
                )?;
                let mut gid = [0u8; 16];
                gid[..8].copy_from_slice(&(i as u64).to_le_bytes());
                let key = session
                    .declare_keyexpr(key)
                    .wait()
                    .map_err(BusError::Zenoh)?;
                let command_key = ros2_key(
                    &id,
                    crosswalk_ros2::topics::COMMAND,
                    crosswalk_ros2::topics::COMMAND_TYPE,
                )?;
                Link::Ros2(Ros2Keys {
                    _command_key: session
                        .declare_keyexpr(command_key)
                        .wait()
                        .map_err(BusError::Zenoh)?,
                    publisher: session
                        .declare_publisher(key)
                        .priority(Priority::RealTime)
                        .congestion_control(CongestionControl::Drop)
                        .wait()
                        .map_err(BusError::Zenoh)?,
                    gid,
                    sequence: 0,
                })
            }
        };
        fleet.push(Vehicle {
            id,
            link,
            group: i % prefixes.len(),
            rng,
            crossing,
            sequence: 0,
            next_due: started + period.mul_f64(i as f64 / config.vehicles.max(1) as f64),
            answered_once: false,
            source: Source::FailSafe,
            expired_since_ns: None,
            last_seen: Kinematics {
                distance_to_stop_m: f64::INFINITY,
                speed_mps: 0.0,
            },
            step_off: None,
        });
    }
    // Declaring a large fleet takes a while; the clock starts once it is on the bus.
    let started = Instant::now();
    let spread = config.vehicles.max(1) as f64;
    for (i, vehicle) in fleet.iter_mut().enumerate() {
        vehicle.next_due = started + period.mul_f64(i as f64 / spread);
    }
    log_event(
        &mut events,
        &Event::Started {
            wall_ns: wall_ns(),
            vehicles: config.vehicles,
            vehicle_ids: &ids,
        },
    )?;
    let mut report = LiveReport {
        vehicles: config.vehicles,
        rate_hz: config.rate_hz,
        duration_s: 0.0,
        crossings: 0,
        collisions: 0,
        contacts_avoidable: 0,
        contacts_unavoidable: 0,
        legality_violations: 0,
        min_distance_m: f64::INFINITY,
        mean_speed_mps: 0.0,
        latency_us: LatencyUs::default(),
        latency_once_joined_us: LatencyUs::default(),
        legs_us: Legs::default(),
        latency_by_keys_us: std::collections::BTreeMap::new(),
        perceptions_sent: 0,
        commands_received: 0,
        answered_in_time: 0,
        missing_commands: 0,
        missing_while_fleet_joins: 0,
        fleet_joined_after_s: None,
        late_commands: 0,
        ignored_commands: 0,
        refusals: 0,
        messages_per_s: 0.0,
        command_expiries: 0,
        fallback_steps: 0,
        vehicle_fail_safe_entries: 0,
        vehicle_fail_safe_steps: 0,
    };
    let fleet_size = fleet.len();
    let send_tick = config.send_tick;
    let mut joined = 0usize;
    let (mut speed_sum_mps, mut speed_steps) = (0.0_f64, 0u64);
    let end = started + config.duration;
    let mut next_progress = started + Duration::from_secs(1);
    let mut cursor = 0usize;
    loop {
        let now = Instant::now();
        if now >= end {
            break;
        }
        // Each vehicle keeps its offset in the period, so they fall due in index order,
        // round and round, and the next one due is the one at the cursor: a wake costs
        // what falls due, not a scan of the fleet. At most one round per wake, so a loop
        // that has fallen behind still looks at the clock.
        for _ in 0..fleet_size {
            let index = cursor;
            let vehicle = &mut fleet[index];
            if vehicle.next_due > now {
                break;
            }
            cursor = (cursor + 1) % fleet_size;
            vehicle.next_due += period;
            if vehicle.sequence > 0 {
                let now_wall_ns = wall_ns();
                let (answered, applied, taken_wall_ns) = {
                    let mut mailbox = lock(&inbox.mailboxes[index]);
                    let answered = std::mem::take(&mut mailbox.answered);
                    let applied = mailbox.follower.apply(
                        now_wall_ns,
                        Some(vehicle.last_seen),
                        &config.params,
                    );
                    (answered, applied, mailbox.taken_wall_ns)
                };
                if answered {
                    if !vehicle.answered_once {
                        vehicle.answered_once = true;
                        joined += 1;
                        if joined == fleet_size {
                            report.fleet_joined_after_s = Some((now - started).as_secs_f64());
                            let _ = inbox.joined_at.set(now);
                        }
                    }
                    report.answered_in_time += 1;
                } else {
                    report.missing_commands += 1;
                    if report.fleet_joined_after_s.is_none() {
                        report.missing_while_fleet_joins += 1;
                    }
                }
                let silent_ms = |taken: Option<u64>| {
                    taken.map_or(0.0, |at| now_wall_ns.saturating_sub(at) as f64 * 1e-6)
                };
                match applied.source {
                    Source::Command => {
                        if let Some(since) = vehicle.expired_since_ns.take() {
                            log_event(
                                &mut events,
                                &Event::Commanded {
                                    wall_ns: now_wall_ns,
                                    vehicle_id: &vehicle.id,
                                    expired_ms: now_wall_ns.saturating_sub(since) as f64 * 1e-6,
                                },
                            )?;
                        }
                    }
                    Source::Fallback => report.fallback_steps += 1,
                    Source::FailSafe => report.vehicle_fail_safe_steps += 1,
                }
                if vehicle.source == Source::Command && applied.source != Source::Command {
                    vehicle.expired_since_ns = Some(now_wall_ns);
                    report.command_expiries += 1;
                    log_event(
                        &mut events,
                        &Event::Expired {
                            wall_ns: now_wall_ns,
                            vehicle_id: &vehicle.id,
                            silent_ms: silent_ms(taken_wall_ns),
                            then: applied.source,
                        },
                    )?;
                }
                if vehicle.source != Source::FailSafe
                    && applied.source == Source::FailSafe
                    && taken_wall_ns.is_some()
                {
                    report.vehicle_fail_safe_entries += 1;
                    log_event(
                        &mut events,
                        &Event::FailSafe {
                            wall_ns: now_wall_ns,
                            vehicle_id: &vehicle.id,
                            silent_ms: silent_ms(taken_wall_ns),
                        },
                    )?;
                }
                vehicle.source = applied.source;
                let (accel, mode) = (applied.accel_mps2, applied.mode);
                let touched_before = vehicle.crossing.outcome().collision;
                let going_on = vehicle.crossing.apply(accel, mode);
                if !touched_before && vehicle.crossing.outcome().collision {
                    judge_contact(vehicle, &applied, now_wall_ns, &mut report, &mut events)?;
                }
                if !going_on {
                    let finished = std::mem::replace(
                        &mut vehicle.crossing,
                        next_crossing(config, &mut vehicle.rng),
                    )
                    .finish();
                    vehicle.step_off = None;
                    report.crossings += u64::from(finished.cleared);
                    report.legality_violations += u64::from(finished.legality_violations);
                    report.min_distance_m = report.min_distance_m.min(finished.min_distance_m);
                }
            }
            vehicle.sequence += 1;
            let observation = vehicle.crossing.observe();
            if vehicle.step_off.is_none() && vehicle.crossing.pedestrian_has_stepped_off() {
                vehicle.step_off = Some((vehicle.crossing.clone(), observation));
            }
            vehicle.last_seen = Kinematics {
                distance_to_stop_m: observation.distance_to_stop_m,
                speed_mps: observation.speed_mps,
            };
            speed_sum_mps += observation.speed_mps;
            speed_steps += 1;
            let mut message = perception(
                &vehicle.id,
                vehicle.sequence,
                &observation,
                config.state_code,
            );
            // On the road a perception carries the sender's clock; each crossing's own
            // time restarts at zero, which a controller on the perception clock would
            // take for time running backwards. A batch's perceptions are stamped when
            // the batch leaves.
            if !matches!(vehicle.link, Link::Batch) {
                message.stamp_ns = wall_ns();
                inbox.sending(index, vehicle.sequence, Instant::now(), message.stamp_ns);
            }
            match (&mut vehicle.link, batches.get_mut(vehicle.group)) {
                (Link::OwnKeys(keys), _) => keys
                    .publisher
                    .put(message.encode_to_vec())
                    .wait()
                    .map_err(BusError::Zenoh)?,
                (Link::Ros2(node), _) => node.put(&message)?,
                (Link::Batch, Some(batch)) => {
                    batch.pending.push((index, message));
                    if batch.pending.len() >= BATCH_PERCEPTIONS {
                        batch.flush(&inbox)?;
                    }
                }
                (Link::Batch, None) => {}
            }
            report.perceptions_sent += 1;
        }
        for batch in &mut batches {
            batch.flush(&inbox)?;
        }
        if now >= next_progress {
            next_progress += Duration::from_secs(1);
            report.latency_us = LatencyUs::of(&lock(&inbox.latency).end_to_end);
            report.commands_received = inbox.received.load(Ordering::Relaxed);
            progress(now - started, &report);
        }
        let soonest = fleet.get(cursor).map_or(end, |vehicle| vehicle.next_due);
        // Waking for each vehicle alone would cost a thread wake-up per message (Zenoh's
        // transmit task sleeps between messages): what falls due within a tick is sent
        // together, up to a tick after its time, and timed from when it is sent. Behind
        // time, it goes straight on.
        let due = soonest.min(end);
        let after = Instant::now();
        if due > after {
            std::thread::sleep(due.max(now + send_tick) - after);
        }
    }
    let elapsed = started.elapsed();
    // The crossings still under way count for their distances so far (their contacts
    // were counted as they happened).
    for vehicle in &fleet {
        let so_far = vehicle.crossing.outcome();
        report.legality_violations += u64::from(so_far.legality_violations);
        report.min_distance_m = report.min_distance_m.min(so_far.min_distance_m);
    }
    // Sign every vehicle off so the controller stops commanding them.
    for vehicle in fleet {
        match vehicle.link {
            Link::OwnKeys(keys) => {
                let _ = keys.publisher.delete().wait();
                let _ = keys.publisher.undeclare().wait();
            }
            // ROS 2 has no sign-off: the controller forgets a node that falls silent.
            Link::Ros2(node) => {
                let _ = node.publisher.undeclare().wait();
            }
            Link::Batch => {}
        }
    }
    for batch in batches {
        let _ = batch.publisher.delete().wait();
        let _ = batch.publisher.undeclare().wait();
    }
    std::thread::sleep(Duration::from_millis(50));
    for subscriber in subscribers {
        subscriber.undeclare().wait().map_err(BusError::Zenoh)?;
    }
    report.duration_s = elapsed.as_secs_f64();
    if speed_steps > 0 {
        report.mean_speed_mps = speed_sum_mps / speed_steps as f64;
    }
    {
        let latencies = lock(&inbox.latency);
        report.latency_us = LatencyUs::of(&latencies.end_to_end);
        report.latency_once_joined_us = LatencyUs::of(&latencies.once_joined);
        report.legs_us = latencies.legs();
        report.latency_by_keys_us = latencies.by_keys();
    }
    report.commands_received = inbox.received.load(Ordering::Relaxed);
    report.late_commands = inbox.late.load(Ordering::Relaxed);
    report.ignored_commands = inbox.ignored.load(Ordering::Relaxed);
    report.refusals = inbox.refused.load(Ordering::Relaxed);
    report.messages_per_s =
        (report.perceptions_sent + report.commands_received) as f64 / report.duration_s.max(1e-9);
    Ok(report)
}

/// The simulation parameters with the given decision profile: the vehicles' physics.
pub fn vehicle_params(method: DecisionProfile) -> Result<Params, BusError> {
    crate::study::study_params(method).map_err(|e| BusError::Misconfigured {
        instance: "-".to_owned(),
        message: e.to_string(),
    })
}

fn wall_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

/// The size of a typical perception (one pedestrian), for a raw round trip that
/// carries the same bytes.
pub fn perception_size(config: &LiveConfig) -> usize {
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let mut crossing = next_crossing(config, &mut rng);
    let mut observation = crossing.observe();
    if observation.pedestrians.is_empty() {
        observation
            .pedestrians
            .push(crosswalk_law::PedestrianTrack {
                id: 1,
                lateral_position_m: -1.0,
                lateral_velocity_mps: 1.2,
            });
    }
    let mut message = perception("live-0000-000000000-0", 1, &observation, config.state_code);
    message.stamp_ns = wall_ns();
    message.encoded_len()
}

/// A raw Zenoh round trip to one controller, repeated at `rate_hz` until `until`: the
/// controller echoes the bytes without decoding them, so this is the bus alone.
pub fn raw_round_trips(
    session: &Session,
    keys: &KeySpace,
    instance: &str,
    payload_len: usize,
    rate_hz: f64,
    until: Instant,
) -> Result<Histogram<u64>, BusError> {
    let (tx, rx) = std::sync::mpsc::channel::<(u64, Instant)>();
    let pong = session
        .declare_subscriber(keys.pong(instance))
        .callback(move |sample: Sample| {
            let arrived = Instant::now();
            let bytes = sample.payload().to_bytes();
            if let Some(head) = bytes.get(..8) {
                let mut sequence = [0u8; 8];
                sequence.copy_from_slice(head);
                let _ = tx.send((u64::from_le_bytes(sequence), arrived));
            }
        })
        .wait()
        .map_err(BusError::Zenoh)?;
    let ping_key = keys.ping(instance);
    let mut rtt = histogram();
    let pace = Duration::from_secs_f64(1.0 / rate_hz);
    let mut payload = vec![0u8; payload_len.max(8)];
    let mut sequence = 0u64;
    while Instant::now() < until {
        sequence += 1;
        payload[..8].copy_from_slice(&sequence.to_le_bytes());
        let sent_at = Instant::now();
        session
            .put(&ping_key, payload.clone())
            .priority(Priority::RealTime)
            .congestion_control(CongestionControl::Drop)
            .wait()
            .map_err(BusError::Zenoh)?;
        let deadline = sent_at + Duration::from_secs(1);
        while let Ok((echoed, arrived)) =
            rx.recv_timeout(deadline.saturating_duration_since(Instant::now()))
        {
            if echoed == sequence {
                let ns = arrived.saturating_duration_since(sent_at).as_nanos();
                let _ = rtt.record(u64::try_from(ns).unwrap_or(u64::MAX));
                break;
            }
        }
        std::thread::sleep(pace.saturating_sub(sent_at.elapsed()));
    }
    pong.undeclare().wait().map_err(BusError::Zenoh)?;
    Ok(rtt)
}
