//! Every vehicle this instance controls: its law state, sequence checking and the stale
//! watchdog.
//!
//! One perception's path: [`Fleet::on_perception`] decodes and checks it (through
//! [`crosswalk_bus::wire`], which owns the translation between the wire and the law),
//! finds the rule for its jurisdiction in the [`Settings`] snapshot, steps the law, and
//! returns the command (and mode change) to publish. Nothing here does I/O or reads a clock:
//! the caller passes [`Now`], so the service's behaviour is testable tick by tick.

use std::collections::HashMap;
use std::hash::BuildHasher;
use std::sync::{Mutex, MutexGuard};

use crosswalk_bus::wire::{self as translate, mode_to_wire, reason_to_wire};
use crosswalk_proto as wire;

use crate::settings::Settings;
use crosswalk_law::policy::{AnyMemory, Policy};
use crosswalk_law::rule_table::StateCode;
use crosswalk_law::{
    Cause, InputField, Inputs, Mode, PedestrianTrack, Reason, RightOfWayRule, RoadGeometry,
    MAX_PEDESTRIANS,
};

/// The service's two clocks at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Now {
    /// Monotonic, ns since the service started: drives the law and the watchdog.
    pub mono_ns: u64,
    /// Wall clock, ns since the Unix epoch: stamps outgoing messages.
    pub wall_ns: u64,
}

/// Whose clock the law runs on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LawClock {
    /// The controller's monotonic clock at reception: what a vehicle on the road needs,
    /// since the law's delay compensation must see the real age of its commands.
    #[default]
    Local,
    /// The perception's `stamp_ns`: for simulation and log replay, where time is the
    /// sender's and a run must be reproducible whatever the bus and the host do. Whether
    /// a vehicle went silent is still judged on the controller's own clock.
    Perception,
}

impl LawClock {
    pub fn as_str(self) -> &'static str {
        match self {
            LawClock::Local => "local",
            LawClock::Perception => "perception",
        }
    }
}

/// How old a perception stamped `stamp_ns` is at `wall_ns`, s. A stamp ahead of the
/// controller's clock (the clocks disagree by more than the transport took) counts as
/// fresh: the law cannot use a negative age, and a stamp far ahead is no evidence that
/// the perception is old.
pub fn perception_age_s(wall_ns: u64, stamp_ns: u64) -> f64 {
    wall_ns.saturating_sub(stamp_ns) as f64 / 1e9
}

/// Bounds on what the fleet keeps, and the clock its law runs on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FleetLimits {
    /// Most vehicles tracked at once; perceptions from more are refused.
    pub max_vehicles: usize,
    /// No fresh valid perception for this long puts a vehicle in FAIL_SAFE, ns.
    pub stale_after_ns: u64,
    /// A vehicle silent this long is forgotten (its fail-safe commands stop), ns.
    pub forget_after_ns: u64,
    /// Rejections are logged at most once per vehicle per this interval, ns.
    pub log_interval_ns: u64,
    /// How long a command may be applied (its `valid_until_ns` is this far ahead on the
    /// vehicle's clock), ns.
    pub command_horizon_ns: u64,
    pub law_clock: LawClock,
    /// Perceptions' stamps are wall-clock instants on a clock shared with the
    /// controller's: the law is given each one's age at receipt (SPEC section 5.9).
    pub age_from_stamps: bool,
}

impl Default for FleetLimits {
    fn default() -> Self {
        FleetLimits {
            max_vehicles: 20_000,
            stale_after_ns: 200_000_000,
            forget_after_ns: 60_000_000_000,
            log_interval_ns: 1_000_000_000,
            command_horizon_ns: 200_000_000,
            law_clock: LawClock::Local,
            age_from_stamps: false,
        }
    }
}

/// What to publish for one vehicle.
#[derive(Debug, Clone, PartialEq)]
pub struct Decision {
    pub command: wire::AccelerationCommand,
    /// Present when the mode changed on this tick.
    pub mode_change: Option<wire::ModeChange>,
}

impl Decision {
    /// The vehicle it is for: the command's addressee (held once, not copied beside it).
    pub fn vehicle_id(&self) -> &str {
        &self.command.vehicle_id
    }
}

/// What became of one perception message.
#[derive(Debug, Clone, PartialEq)]
pub enum PerceptionOutcome {
    /// Valid: the law stepped on it.
    Applied(Decision),
    /// Refused; the vehicle is put in FAIL_SAFE. `log` is true at most once per
    /// vehicle per `log_interval_ns`.
    Rejected {
        decision: Decision,
        field: InputField,
        log: bool,
    },
    /// Older than (or the same as) the last applied sequence: dropped.
    OutOfOrder { last_applied: u64, received: u64 },
    /// A new vehicle while the fleet is full: dropped, no state created.
    OverCapacity,
}

/// What the service remembers of one vehicle.
#[derive(Debug, Clone)]
struct Vehicle {
    law: AnyMemory,
    last_sequence: Option<u64>,
    last_fresh_mono_ns: Option<u64>,
    last_heard_mono_ns: u64,
    /// Geometry and jurisdiction of the last valid perception, for fail-safe ticks.
    context: Option<(u8, RoadGeometry, StateCode)>,
    command_sequence: u64,
    last_command: Option<SentCommand>,
    last_rejection_log_mono_ns: Option<u64>,
    /// The law's time on its last tick, ns: what a tick without a perception reuses
    /// under [`LawClock::Perception`].
    last_law_stamp_ns: u64,
    /// The vehicle's clock against the service's: the `stamp_ns` of its last perception
    /// that decoded in order, and the service's monotonic time when it came.
    clock_anchor: Option<(u64, u64)>,
}

/// The last command sent to a vehicle, without the id its map key already holds: kept
/// for every perception, and a copy of the wire message would allocate the id again.
#[derive(Debug, Clone, Copy)]
struct SentCommand {
    sequence: u64,
    stamp_ns: u64,
    perception_sequence: u64,
    accel_mps2: f64,
    mode: i32,
    /// 0 without a clock anchor.
    valid_until_ns: u64,
    /// Kind, acceleration and end of the fallback, when there is a contract.
    fallback: Option<(i32, f64, u64)>,
}

impl SentCommand {
    fn to_wire(self, vehicle_id: &str) -> wire::AccelerationCommand {
        wire::AccelerationCommand {
            vehicle_id: vehicle_id.to_owned(),
            sequence: self.sequence,
            stamp_ns: self.stamp_ns,
            perception_sequence: self.perception_sequence,
            accel_mps2: self.accel_mps2,
            mode: self.mode,
            valid_until_ns: self.valid_until_ns,
            fallback: self
                .fallback
                .map(|(kind, accel_mps2, until_ns)| wire::Fallback {
                    kind,
                    accel_mps2,
                    until_ns,
                }),
            refusal: wire::Refusal::None as i32,
        }
    }
}

impl Vehicle {
    fn new(now: Now) -> Vehicle {
        Vehicle {
            law: AnyMemory::default(),
            last_sequence: None,
            last_fresh_mono_ns: None,
            last_heard_mono_ns: now.mono_ns,
            context: None,
            command_sequence: 0,
            last_command: None,
            last_rejection_log_mono_ns: None,
            last_law_stamp_ns: 0,
            clock_anchor: None,
        }
    }

    fn should_log(&mut self, now: Now, interval_ns: u64) -> bool {
        let due = self
            .last_rejection_log_mono_ns
            .is_none_or(|last| now.mono_ns.saturating_sub(last) >= interval_ns);
        if due {
            self.last_rejection_log_mono_ns = Some(now.mono_ns);
        }
        due
    }
}

/// A vehicle as the operator API shows it.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct VehicleSummary {
    pub vehicle_id: String,
    pub mode: Mode,
    pub reason: Reason,
    /// Time since the last valid perception, s (`None`: never had one).
    pub perception_age_s: Option<f64>,
    pub last_sequence: Option<u64>,
    pub last_accel_mps2: Option<f64>,
    pub state_code: Option<String>,
}

const SHARDS: usize = 16;

/// A shard's vehicles by id. foldhash rather than SipHash: an id is hashed twice a
/// perception here (its shard, its entry), and foldhash's per-process random seed still
/// keeps an id's bucket unpredictable to whoever chooses the ids.
type VehicleMap = HashMap<String, Box<Vehicle>, foldhash::quality::RandomState>;

/// Picks a vehicle's shard; a seed of its own, so that the ids of one shard do not share
/// the low bits of their hash in the shard's map.
const SHARD_SEED: u64 = 0x9e37_79b9_7f4a_7c15;

/// All vehicles, in shards so that perceptions of different vehicles rarely contend.
#[derive(Debug)]
pub struct Fleet {
    /// Boxed: a vehicle is some 3.8 KB (the law's fixed-size history and tracks). Held
    /// inline, the map's buckets would be as large, and in a large fleet a lookup would
    /// read a bucket out of cache before it reached the vehicle; with a key and a pointer
    /// per bucket the table stays in cache (the bench row
    /// `perception_to_command/fleet_of_5000_in_turn` measures it).
    shards: Vec<Mutex<VehicleMap>>,
    limits: FleetLimits,
    count: std::sync::atomic::AtomicUsize,
}

fn lock<T>(mutex: &Mutex<T>) -> MutexGuard<'_, T> {
    // A panic while holding a shard cannot leave a vehicle half-updated in a way the
    // law cannot recover from (every tick rewrites it), so keep serving.
    match mutex.lock() {
        Ok(guard) => guard,
        Err(poisoned) => poisoned.into_inner(),
    }
}

/// Placeholder geometry for ticks where the law ignores it (stale or rejected input).
const NO_ROAD: RoadGeometry = RoadGeometry::TWO_LANES;

impl Fleet {
    pub fn new(limits: FleetLimits) -> Fleet {
        Fleet {
            shards: (0..SHARDS)
                .map(|_| Mutex::new(VehicleMap::default()))
                .collect(),
            limits,
            count: std::sync::atomic::AtomicUsize::new(0),
        }
    }

    pub fn limits(&self) -> FleetLimits {
        self.limits
    }

    pub fn len(&self) -> usize {
        self.count.load(std::sync::atomic::Ordering::Relaxed)
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    fn shard(&self, vehicle_id: &str) -> &Mutex<VehicleMap> {
        let hash = foldhash::quality::FixedState::with_seed(SHARD_SEED).hash_one(vehicle_id);
        &self.shards[(hash as usize) % SHARDS]
    }

    /// Handles one perception message received on `vehicle_id`'s key.
    pub fn on_perception(
        &self,
        vehicle_id: &str,
        payload: &[u8],
        settings: &Settings,
        now: Now,
    ) -> PerceptionOutcome {
        let decoded = translate::decode_perception(payload);
        self.on_message(vehicle_id, decoded.as_ref(), settings, now, now.mono_ns)
    }

    /// Handles one perception received on `vehicle_id`'s key at `received_mono_ns` and
    /// decided now, after waiting in the intake queue; `None` when its payload did not
    /// decode.
    pub fn on_queued_perception(
        &self,
        vehicle_id: &str,
        perception: Option<&wire::Perception>,
        settings: &Settings,
        now: Now,
        received_mono_ns: u64,
    ) -> PerceptionOutcome {
        self.on_message(vehicle_id, perception, settings, now, received_mono_ns)
    }

    /// Whether the fleet serves `vehicle_id` (has state for it).
    pub fn contains(&self, vehicle_id: &str) -> bool {
        lock(self.shard(vehicle_id)).contains_key(vehicle_id)
    }

    /// The command that refuses a vehicle this instance will not serve now (overload),
    /// answering `perception`, received at `received_mono_ns`: FAIL_SAFE, already
    /// expired, no fallback. No state is created for it.
    pub fn refusal(
        &self,
        vehicle_id: &str,
        perception: Option<&wire::Perception>,
        settings: &Settings,
        now: Now,
        received_mono_ns: u64,
    ) -> wire::AccelerationCommand {
        let kinematics = perception
            .filter(|p| p.distance_to_stop_m.is_finite() && p.speed_mps.is_finite())
            .map(|p| crosswalk_law::Kinematics {
                distance_to_stop_m: p.distance_to_stop_m,
                speed_mps: p.speed_mps.max(0.0),
            });
        wire::AccelerationCommand {
            vehicle_id: vehicle_id.to_owned(),
            sequence: 0,
            stamp_ns: now.wall_ns,
            perception_sequence: perception.map_or(0, |p| p.sequence),
            accel_mps2: crosswalk_law::fail_safe_accel(kinematics, settings.params()),
            mode: wire::Mode::FailSafe as i32,
            // The vehicle's clock now: expired on arrival.
            valid_until_ns: perception.map_or(0, |p| {
                p.stamp_ns
                    .saturating_add(now.mono_ns.saturating_sub(received_mono_ns))
            }),
            fallback: None,
            refusal: wire::Refusal::Overload as i32,
        }
    }

    /// Handles one perception that came decoded in a batch: checked and stepped as if
    /// it had come alone on its own vehicle's key. The caller has checked that its
    /// `vehicle_id` is one this instance may serve.
    pub fn on_batched_perception(
        &self,
        perception: &wire::Perception,
        settings: &Settings,
        now: Now,
    ) -> PerceptionOutcome {
        self.on_message(
            &perception.vehicle_id,
            Some(perception),
            settings,
            now,
            now.mono_ns,
        )
    }

    /// `perception` is `None` when the payload did not decode; `received_mono_ns` is
    /// when it came, which anchors the vehicle's clock.
    fn on_message(
        &self,
        vehicle_id: &str,
        perception: Option<&wire::Perception>,
        settings: &Settings,
        now: Now,
        received_mono_ns: u64,
    ) -> PerceptionOutcome {
        let mut shard = lock(self.shard(vehicle_id));
        let step = |vehicle: &mut Vehicle| {
            self.on_vehicle_message(
                vehicle_id,
                vehicle,
                perception,
                settings,
                now,
                received_mono_ns,
            )
        };
        // One lookup for a vehicle already served, the case of nearly every perception:
        // in a large fleet each lookup is a cache miss on the vehicle's id.
        if let Some(vehicle) = shard.get_mut(vehicle_id) {
            return step(vehicle);
        }
        if self.len() >= self.limits.max_vehicles {
            return PerceptionOutcome::OverCapacity;
        }
        let vehicle = shard
            .entry(vehicle_id.to_owned())
            .or_insert_with(|| Box::new(Vehicle::new(now)));
        self.count
            .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        step(vehicle)
    }

    fn on_vehicle_message(
        &self,
        vehicle_id: &str,
        vehicle: &mut Vehicle,
        perception: Option<&wire::Perception>,
        settings: &Settings,
        now: Now,
        received_mono_ns: u64,
    ) -> PerceptionOutcome {
        vehicle.last_heard_mono_ns = now.mono_ns;

        let perception = match perception {
            Some(perception) => perception,
            None => {
                return self.reject(
                    vehicle_id,
                    vehicle,
                    settings,
                    now,
                    InputField::Payload,
                    None,
                )
            }
        };
        if perception.vehicle_id != vehicle_id {
            return self.reject(
                vehicle_id,
                vehicle,
                settings,
                now,
                InputField::VehicleId,
                None,
            );
        }
        if let Some(last) = vehicle.last_sequence {
            if perception.sequence <= last {
                return PerceptionOutcome::OutOfOrder {
                    last_applied: last,
                    received: perception.sequence,
                };
            }
        }
        vehicle.last_sequence = Some(perception.sequence);
        vehicle.clock_anchor = Some((perception.stamp_ns, received_mono_ns));
        let Some((code, rule)) = translate::state_code(perception)
            .ok()
            .and_then(|code| settings.rule_only(code).map(|rule| (code, rule)))
        else {
            return self.reject(
                vehicle_id,
                vehicle,
                settings,
                now,
                InputField::StateCode,
                None,
            );
        };
        let mut tracks = [PedestrianTrack {
            id: 0,
            lateral_position_m: 0.0,
            lateral_velocity_mps: 0.0,
        }; MAX_PEDESTRIANS];
        let perceived = match translate::perceived(perception, &mut tracks) {
            Ok(perceived) => perceived,
            Err(field) => {
                return self.reject(vehicle_id, vehicle, settings, now, field, Some(code))
            }
        };
        let inputs = Inputs {
            stamp_ns: match self.limits.law_clock {
                LawClock::Local => now.mono_ns,
                LawClock::Perception => perceived.stamp_ns,
            },
            distance_to_stop_m: perceived.distance_to_stop_m,
            speed_mps: perceived.speed_mps,
            ego_lane: perceived.ego_lane,
            road: perceived.road,
            pedestrians: perceived.pedestrians,
            input_stale: false,
            rejected: None,
            perception_age_s: if self.limits.age_from_stamps {
                perception_age_s(now.wall_ns, perceived.stamp_ns)
            } else {
                0.0
            },
        };
        let (decision, cause) = self.decide(
            vehicle_id,
            vehicle,
            &inputs,
            settings,
            &rule,
            Some(code),
            now,
        );
        match cause {
            Cause::InvalidInput(field) => {
                let log = vehicle.should_log(now, self.limits.log_interval_ns);
                PerceptionOutcome::Rejected {
                    decision,
                    field,
                    log,
                }
            }
            _ => {
                vehicle.last_fresh_mono_ns = Some(now.mono_ns);
                vehicle.context = Some((inputs.ego_lane, inputs.road, code));
                PerceptionOutcome::Applied(decision)
            }
        }
    }

    fn reject(
        &self,
        vehicle_id: &str,
        vehicle: &mut Vehicle,
        settings: &Settings,
        now: Now,
        field: InputField,
        code: Option<StateCode>,
    ) -> PerceptionOutcome {
        let stamp = Self::stamp_for(self.limits.law_clock, vehicle, now);
        let (decision, _) = self.decide_without_numbers(
            vehicle_id,
            vehicle,
            settings,
            code,
            stamp,
            now,
            false,
            Some(field),
        );
        let log = vehicle.should_log(now, self.limits.log_interval_ns);
        PerceptionOutcome::Rejected {
            decision,
            field,
            log,
        }
    }

    /// The law's time on a tick that has no valid perception to take it from.
    fn stamp_for(clock: LawClock, vehicle: &Vehicle, now: Now) -> u64 {
        match clock {
            LawClock::Local => now.mono_ns,
            LawClock::Perception => vehicle.last_law_stamp_ns,
        }
    }

    /// A vehicle that signed off: forgotten now rather than fail-safed until
    /// `forget_after_ns`. Returns whether it was known.
    pub fn forget(&self, vehicle_id: &str) -> bool {
        let removed = lock(self.shard(vehicle_id)).remove(vehicle_id).is_some();
        if removed {
            self.count
                .fetch_sub(1, std::sync::atomic::Ordering::Relaxed);
        }
        removed
    }

    /// A tick on which the law ignores the numbers (stale or rejected input): the
    /// geometry and jurisdiction of the last valid perception stand in for them.
    #[allow(clippy::too_many_arguments)]
    fn decide_without_numbers(
        &self,
        vehicle_id: &str,
        vehicle: &mut Vehicle,
        settings: &Settings,
        code: Option<StateCode>,
        law_stamp_ns: u64,
        now: Now,
        input_stale: bool,
        rejected: Option<InputField>,
    ) -> (Decision, Cause) {
        let (lane, road, last_code) = vehicle
            .context
            .map_or((0, NO_ROAD, None), |(lane, road, code)| {
                (lane, road, Some(code))
            });
        let code = code.or(last_code);
        let rule = code
            .and_then(|c| settings.rule_only(c))
            .unwrap_or(RightOfWayRule::CONSERVATIVE);
        let inputs = Inputs {
            stamp_ns: law_stamp_ns,
            distance_to_stop_m: 0.0,
            speed_mps: 0.0,
            ego_lane: lane,
            road,
            pedestrians: &[],
            input_stale,
            rejected,
            perception_age_s: 0.0,
        };
        self.decide(vehicle_id, vehicle, &inputs, settings, &rule, code, now)
    }

    #[allow(clippy::too_many_arguments)]
    fn decide(
        &self,
        vehicle_id: &str,
        vehicle: &mut Vehicle,
        inputs: &Inputs<'_>,
        settings: &Settings,
        rule: &RightOfWayRule,
        code: Option<StateCode>,
        now: Now,
    ) -> (Decision, Cause) {
        let command = settings
            .policy()
            .step(&mut vehicle.law, inputs, settings.params(), rule);
        vehicle.last_law_stamp_ns = inputs.stamp_ns;
        vehicle.command_sequence += 1;
        let horizon_ns = self.limits.command_horizon_ns;
        // The vehicle's clock now, as the last perception's stamp carried on by the
        // service's own clock: the transit time is left out, so it errs early.
        let valid_until_ns = vehicle.clock_anchor.map(|(stamp_ns, at_mono_ns)| {
            stamp_ns
                .saturating_add(now.mono_ns.saturating_sub(at_mono_ns))
                .saturating_add(horizon_ns)
        });
        let fallback = valid_until_ns.map(|until_ns| {
            let fallback = vehicle
                .law
                .fallback(horizon_ns, &inputs.road, settings.params());
            (
                translate::fallback_kind_to_wire(fallback.kind) as i32,
                fallback.accel_mps2,
                until_ns.saturating_add(fallback.duration_ns),
            )
        });
        let sent = SentCommand {
            sequence: vehicle.command_sequence,
            stamp_ns: now.wall_ns,
            perception_sequence: vehicle.last_sequence.unwrap_or(0),
            accel_mps2: command.accel_mps2,
            mode: mode_to_wire(command.mode) as i32,
            valid_until_ns: valid_until_ns.unwrap_or(0),
            fallback,
        };
        vehicle.last_command = Some(sent);
        let wire_command = sent.to_wire(vehicle_id);
        let mode_change = translate::mode_change(vehicle_id, &command, code, now.wall_ns);
        let decision = Decision {
            command: wire_command,
            mode_change,
        };
        (decision, command.reason.cause)
    }

    /// The watchdog: every vehicle with no fresh valid perception for `stale_after_ns`
    /// gets a FAIL_SAFE command now; vehicles silent past `forget_after_ns` are dropped.
    /// Returns the decisions to publish and the vehicles forgotten.
    pub fn on_tick(&self, settings: &Settings, now: Now) -> (Vec<Decision>, Vec<String>) {
        let mut decisions = Vec::new();
        let mut forgotten = Vec::new();
        let forget_after_ns = self.limits.forget_after_ns;
        for shard in &self.shards {
            let mut shard = lock(shard);
            shard.retain(|id, v| {
                let keep = now.mono_ns.saturating_sub(v.last_heard_mono_ns) < forget_after_ns;
                if !keep {
                    forgotten.push(id.clone());
                }
                keep
            });
            for (vehicle_id, vehicle) in shard.iter_mut() {
                let fresh = vehicle
                    .last_fresh_mono_ns
                    .is_some_and(|at| now.mono_ns.saturating_sub(at) < self.limits.stale_after_ns);
                if fresh {
                    continue;
                }
                let stamp = Self::stamp_for(self.limits.law_clock, vehicle, now);
                let (decision, _) = self.decide_without_numbers(
                    vehicle_id, vehicle, settings, None, stamp, now, true, None,
                );
                decisions.push(decision);
            }
        }
        if !forgotten.is_empty() {
            self.count
                .fetch_sub(forgotten.len(), std::sync::atomic::Ordering::Relaxed);
        }
        (decisions, forgotten)
    }

    /// The status a queryable answers for one vehicle.
    pub fn status(&self, vehicle_id: &str, now: Now) -> Option<wire::VehicleStatus> {
        let shard = lock(self.shard(vehicle_id));
        let vehicle = shard.get(vehicle_id)?;
        let code = vehicle.context.map(|(_, _, code)| code);
        Some(wire::VehicleStatus {
            vehicle_id: vehicle_id.to_owned(),
            mode: mode_to_wire(vehicle.law.mode()) as i32,
            last_command: vehicle.last_command.map(|sent| sent.to_wire(vehicle_id)),
            reason: Some(reason_to_wire(vehicle.law.reason(), code)),
            perception_age_ns: vehicle
                .last_fresh_mono_ns
                .map_or(u64::MAX, |at| now.mono_ns.saturating_sub(at)),
        })
    }

    /// Every vehicle, sorted by id, for the operator API.
    pub fn summaries(&self, now: Now) -> Vec<VehicleSummary> {
        let mut all: Vec<VehicleSummary> = self
            .shards
            .iter()
            .flat_map(|shard| {
                let shard = lock(shard);
                shard
                    .iter()
                    .map(|(id, v)| VehicleSummary {
                        vehicle_id: id.clone(),
                        mode: v.law.mode(),
                        reason: *v.law.reason(),
                        perception_age_s: v
                            .last_fresh_mono_ns
                            .map(|at| now.mono_ns.saturating_sub(at) as f64 * 1e-9),
                        last_sequence: v.last_sequence,
                        last_accel_mps2: v.last_command.map(|c| c.accel_mps2),
                        state_code: v.context.map(|(_, _, c)| c.as_str().to_owned()),
                    })
                    .collect::<Vec<_>>()
            })
            .collect();
        all.sort_by(|a, b| a.vehicle_id.cmp(&b.vehicle_id));
        all
    }
}
