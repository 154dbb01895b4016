//! The paper's study driven through a running controller: every crossing is its own
//! vehicle, stepped in lock-step (each step waits for the command that answers its
//! perception), many crossings in flight at once. With the controller's law on the
//! perception clock and the study's parameters, every crossing comes out exactly as
//! in-process.

use std::collections::HashMap;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use prost::Message;
use zenoh::qos::CongestionControl;
use zenoh::sample::Sample;
use zenoh::{Session, Wait};

use crosswalk_law::rule_table::StateCode;
use crosswalk_law::{ControllerParams, Mode, RightOfWayRule};
use crosswalk_proto as wire;

use crosswalk_bus::wire::mode_from_wire;
use crosswalk_bus::KeySpace;

use crate::bus::{
    command_keyexpr, controller_info, declare_command_key, find_controllers, perception,
    perception_publisher, run_nonce, BusError, BusOptions,
};
use crate::scenario::lane_name;
use crate::study::{crossing_setup, method_params, Method, StudyCrossing};
use crate::trial::Crossing;

/// How hard to drive the controller.
#[derive(Debug, Clone, Copy)]
pub struct LockStep {
    /// Crossings stepping at once.
    pub in_flight: usize,
    /// A perception unanswered this long fails the study.
    pub reply_timeout: Duration,
    /// A perception unanswered this long has its command fetched from the vehicle's
    /// status queryable: commands are sent best-effort (a late command is worse than
    /// none on the road), and lock-step cannot go on without every one.
    pub recover_after: Duration,
}

impl Default for LockStep {
    fn default() -> Self {
        LockStep {
            in_flight: 512,
            reply_timeout: Duration::from_secs(5),
            recover_after: Duration::from_millis(250),
        }
    }
}

/// Checks that every controller on the bus will compute what the in-process study
/// does: the law on the perception clock, the study's parameters, the shipped rule.
pub fn check_controllers(
    session: &Session,
    options: &BusOptions,
    params: &ControllerParams,
    state_code: StateCode,
) -> Result<Vec<String>, BusError> {
    let instances = find_controllers(session, options)?;
    for instance in &instances {
        let info = controller_info(session, &options.keys, instance)?;
        let misconfigured = |message: String| BusError::Misconfigured {
            instance: instance.clone(),
            message,
        };
        if info.law_clock != "perception" {
            return Err(misconfigured(format!(
                "its law runs on the {} clock; a reproducible bus study needs `serve --law-clock perception`",
                info.law_clock
            )));
        }
        if info.params != *params {
            return Err(misconfigured(format!(
                "its parameters differ from the study's (policy {} vs {}, decision {} vs {}); set them with PUT /v1/params or pass --controller-api and --api-token",
                info.params.policy.as_str(),
                params.policy.as_str(),
                info.params.decision.as_str(),
                params.decision.as_str()
            )));
        }
        if info
            .overridden_states
            .iter()
            .any(|s| s == state_code.as_str())
        {
            return Err(misconfigured(format!(
                "an operator overrides the rule for {state_code}; the study uses the shipped row"
            )));
        }
    }
    Ok(instances)
}

/// How the lock-step went.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct LockStepStats {
    /// Perception-command round trips.
    pub round_trips: u64,
    /// Commands lost on the way and fetched from the status queryable instead.
    pub recovered_commands: u64,
}

/// The command a controller last sent each of `vehicle_ids`, from its status
/// queryable, in the same order. The queries go out together and are answered
/// together: asked one after another, a loaded controller's answers would add up to
/// seconds in which no crossing steps.
fn last_commands(
    session: &Session,
    keys: &KeySpace,
    vehicle_ids: &[&str],
) -> Vec<Option<wire::AccelerationCommand>> {
    let pending: Vec<_> = vehicle_ids
        .iter()
        .map(|vehicle_id| {
            session
                .get(keys.status(vehicle_id))
                .timeout(Duration::from_secs(1))
                .wait()
                .ok()
        })
        .collect();
    pending
        .into_iter()
        .map(|replies| {
            let replies = replies?;
            while let Ok(reply) = replies.recv() {
                let Ok(sample) = reply.result() else {
                    continue;
                };
                if let Ok(status) = wire::VehicleStatus::decode(&*sample.payload().to_bytes()) {
                    if status.last_command.is_some() {
                        return status.last_command;
                    }
                }
            }
            None
        })
        .collect()
}

struct InFlight {
    index: usize,
    vehicle_id: String,
    publisher: zenoh::pubsub::Publisher<'static>,
    /// Its command key, declared where the commands arrive so they are routed fast;
    /// held only to keep it declared.
    _command_key: zenoh::key_expr::KeyExpr<'static>,
    crossing: Crossing,
    /// The sequence of the perception awaiting its command.
    sequence: u64,
    sent_at: Instant,
}

/// Runs `crossings` crossings of `method` through the controller(s) on the bus.
/// `progress` hears the number of crossings finished so far.
#[allow(clippy::too_many_arguments)]
pub fn run_study_via_bus(
    session: &Session,
    options: &BusOptions,
    lock_step: LockStep,
    crossings: usize,
    method: Method,
    rule: RightOfWayRule,
    state_code: StateCode,
    seed: u64,
    progress: &mut dyn FnMut(usize),
) -> Result<(Vec<StudyCrossing>, LockStepStats), BusError> {
    let params = method_params(method).map_err(|e| BusError::Misconfigured {
        instance: "-".to_owned(),
        message: e.to_string(),
    })?;
    let keys = &options.keys;
    let nonce = run_nonce("study");
    let (tx, rx) = mpsc::channel::<(String, wire::AccelerationCommand)>();
    let callback_keys = keys.clone();
    let subscriber = session
        .declare_subscriber(command_keyexpr(keys, &nonce))
        .callback(move |sample: Sample| {
            let key = sample.key_expr().as_str();
            let Some(vehicle_id) = callback_keys.vehicle_of(key) else {
                return;
            };
            if let Ok(command) = wire::AccelerationCommand::decode(&*sample.payload().to_bytes()) {
                let _ = tx.send((vehicle_id.to_owned(), command));
            }
        })
        .wait()
        .map_err(BusError::Zenoh)?;

    let send = |flight: &mut InFlight| -> Result<(), BusError> {
        let observation = flight.crossing.observe();
        let message = perception(
            &flight.vehicle_id,
            flight.sequence,
            &observation,
            state_code,
        );
        flight.sent_at = Instant::now();
        flight
            .publisher
            .put(message.encode_to_vec())
            .wait()
            .map_err(BusError::Zenoh)
    };
    let start = |index: usize| -> Result<InFlight, BusError> {
        let (_, _, config) = crossing_setup(&params, rule, seed, index);
        let vehicle_id = format!("{nonce}{index}");
        // Lock-step: a dropped perception would stall its crossing until the timeout,
        // so wait for room instead.
        let publisher = perception_publisher(session, keys, &vehicle_id, CongestionControl::Block)?;
        let command_key = declare_command_key(session, keys, &vehicle_id)?;
        Ok(InFlight {
            index,
            vehicle_id,
            publisher,
            _command_key: command_key,
            crossing: Crossing::new(&config),
            sequence: 1,
            sent_at: Instant::now(),
        })
    };

    let mut flights: HashMap<String, InFlight> = HashMap::new();
    let mut results = Vec::with_capacity(crossings);
    let mut next = 0;
    while next < crossings && flights.len() < lock_step.in_flight.max(1) {
        let mut flight = start(next)?;
        send(&mut flight)?;
        flights.insert(flight.vehicle_id.clone(), flight);
        next += 1;
    }
    let mut stats = LockStepStats::default();
    let mut recovered: Vec<(String, wire::AccelerationCommand)> = Vec::new();
    while !flights.is_empty() {
        let received = match recovered.pop() {
            Some(command) => Ok(command),
            None => rx.recv_timeout(lock_step.recover_after),
        };
        let first = match received {
            Ok(received) => received,
            Err(_) => {
                let now = Instant::now();
                let overdue: Vec<&InFlight> = flights
                    .values()
                    .filter(|f| now.saturating_duration_since(f.sent_at) >= lock_step.recover_after)
                    .collect();
                let ids: Vec<&str> = overdue.iter().map(|f| f.vehicle_id.as_str()).collect();
                let commands = last_commands(session, keys, &ids);
                for (flight, command) in overdue.into_iter().zip(commands) {
                    match command {
                        Some(command) if command.perception_sequence == flight.sequence => {
                            stats.recovered_commands += 1;
                            recovered.push((flight.vehicle_id.clone(), command));
                        }
                        _ => {
                            let waited = now.saturating_duration_since(flight.sent_at);
                            if waited >= lock_step.reply_timeout {
                                return Err(BusError::NoReply {
                                    vehicle_id: flight.vehicle_id.clone(),
                                    sequence: flight.sequence,
                                    waited,
                                });
                            }
                        }
                    }
                }
                continue;
            }
        };
        // Everything that has arrived is answered in one go, and the perceptions go
        // out back to back: Zenoh then batches them, and the two processes wake once
        // per batch rather than once per message.
        let mut batch = vec![first];
        batch.extend(rx.try_iter());
        let mut answered: Vec<String> = Vec::with_capacity(batch.len());
        for (vehicle_id, command) in batch {
            let Some(flight) = flights.get_mut(&vehicle_id) else {
                continue;
            };
            if command.perception_sequence != flight.sequence {
                continue;
            }
            if command.refusal() != wire::Refusal::None {
                return Err(BusError::Refused { vehicle_id });
            }
            let mode = mode_from_wire(command.mode()).unwrap_or(Mode::FailSafe);
            if mode == Mode::FailSafe {
                return Err(BusError::FailSafe {
                    vehicle_id,
                    sequence: flight.sequence,
                });
            }
            stats.round_trips += 1;
            if flight.crossing.apply(command.accel_mps2, mode) {
                flight.sequence += 1;
                answered.push(vehicle_id);
                continue;
            }
            let Some(done) = flights.remove(&vehicle_id) else {
                continue;
            };
            // Signs the vehicle off, so the controller stops commanding it.
            done.publisher.delete().wait().map_err(BusError::Zenoh)?;
            done.publisher.undeclare().wait().map_err(BusError::Zenoh)?;
            let (lane, side, _) = crossing_setup(&params, rule, seed, done.index);
            results.push(StudyCrossing {
                index: done.index,
                method,
                lane: lane_name(lane),
                side,
                outcome: done.crossing.finish(),
            });
            progress(results.len());
            if next < crossings {
                let flight = start(next)?;
                answered.push(flight.vehicle_id.clone());
                flights.insert(flight.vehicle_id.clone(), flight);
                next += 1;
            }
        }
        for vehicle_id in answered {
            if let Some(flight) = flights.get_mut(&vehicle_id) {
                send(flight)?;
            }
        }
    }
    subscriber.undeclare().wait().map_err(BusError::Zenoh)?;
    results.sort_by_key(|c| c.index);
    Ok((results, stats))
}
