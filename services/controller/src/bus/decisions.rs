//! The decision thread: perceptions on vehicles' own keys wait in the [`Intake`] queue
//! (filed by the subscriber) and are decided here, the most urgent first.

use std::sync::atomic::Ordering;
use std::sync::{Arc, Condvar, Mutex, MutexGuard};

use crosswalk_bus::wire::decode_perception;
use crosswalk_proto as wire;
use crosswalk_proto::Message;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::Wait;

use crate::intake::{urgency_ns, Intake, IntakeLimits, Next, Offer};
use crate::metrics::Rejection;

use crate::fleet::PerceptionOutcome;

use super::ingress::counted_decision;
use super::modes::ModeEvent;
use super::Shared;

/// A refused vehicle is refused again at most this often while it keeps sending.
pub(super) const REFUSAL_INTERVAL_NS: u64 = 1_000_000_000;

/// What waits for the decision thread, per vehicle.
enum Item {
    /// Decoded; `None` when its payload did not decode.
    Perception(Option<wire::Perception>),
    /// The vehicle deleted its perception key: it replaces the perception still waiting
    /// and comes after the one being decided.
    SignOff,
}

struct State {
    queue: Intake<Item>,
    /// The decision thread waits on [`Queue::ready`]: only then is it worth a wake-up.
    idle: bool,
    stop: bool,
}

/// The queue the subscriber fills and the decision thread drains.
pub(super) struct Queue {
    state: Mutex<State>,
    ready: Condvar,
}

impl Queue {
    pub(super) fn new(limits: IntakeLimits) -> Queue {
        Queue {
            state: Mutex::new(State {
                queue: Intake::new(limits),
                idle: false,
                stop: false,
            }),
            ready: Condvar::new(),
        }
    }

    fn lock(&self) -> MutexGuard<'_, State> {
        // Every operation leaves the queue whole, so a panic elsewhere while it was held
        // leaves nothing to repair.
        match self.state.lock() {
            Ok(guard) => guard,
            Err(poisoned) => poisoned.into_inner(),
        }
    }

    pub(super) fn forget(&self, vehicle_id: &str) {
        self.lock().queue.forget(vehicle_id);
    }

    pub(super) fn stop(&self) {
        self.lock().stop = true;
        self.ready.notify_all();
    }
}

impl Shared {
    /// Files a perception received on `vehicle_id`'s own key.
    pub(super) fn file_perception(&self, vehicle_id: &str, payload: &[u8]) {
        let controller = &self.controller;
        let metrics = &controller.metrics;
        let received = controller.clock.now();
        let perception = decode_perception(payload);
        let urgency = perception
            .as_ref()
            .map_or(0, |p| urgency_ns(p.distance_to_stop_m, p.speed_mps));
        let served = controller.fleet.contains(vehicle_id);
        let (offer, wake) = {
            let mut state = self.queue.lock();
            let sequence = perception.as_ref().map(|p| p.sequence);
            let offer = state.queue.offer(
                vehicle_id,
                Item::Perception(perception),
                sequence,
                urgency,
                served,
                received.mono_ns,
            );
            metrics
                .queued
                .store(state.queue.len() as u64, Ordering::Relaxed);
            (offer, std::mem::take(&mut state.idle))
        };
        let (offer, returned) = offer;
        match offer {
            Offer::Queued | Offer::Coalesced => {
                if offer == Offer::Coalesced {
                    metrics
                        .perceptions_coalesced
                        .fetch_add(1, Ordering::Relaxed);
                }
                if wake {
                    self.queue.ready.notify_one();
                }
                if offer == Offer::Queued && !served {
                    self.declare_new_vehicle(vehicle_id);
                }
            }
            Offer::Refused => self.refuse(
                vehicle_id,
                match &returned {
                    Some(Item::Perception(p)) => p.as_ref(),
                    _ => None,
                },
                received.mono_ns,
            ),
            Offer::Older => {
                metrics
                    .perceptions_out_of_order
                    .fetch_add(1, Ordering::Relaxed);
            }
            Offer::Shed => {
                metrics.perceptions_shed.fetch_add(1, Ordering::Relaxed);
            }
            Offer::Full => metrics.count_rejection(Rejection::Capacity),
        }
    }

    /// A vehicle taken on: its keys are declared here, on the subscriber's thread, before
    /// its first command. While the subscriber declares it reads nothing from the bus,
    /// which holds a joining fleet's senders back; and each perception on a key without
    /// a declared resource costs the router a match against every key there is, so the
    /// sooner they exist the cheaper the join.
    fn declare_new_vehicle(&self, vehicle_id: &str) {
        let fleet = &self.controller.fleet;
        if fleet.len() >= fleet.limits().max_vehicles || self.commands.contains(vehicle_id) {
            return;
        }
        match self
            .commands
            .declare(&self.session, &self.config, vehicle_id)
        {
            Ok(true) => {
                let _ = self.modes.send(ModeEvent::Joined {
                    vehicle_id: vehicle_id.to_owned(),
                });
            }
            Ok(false) => {}
            Err(err) => {
                tracing::debug!(vehicle = %vehicle_id, error = %err, "keys not declared");
            }
        }
    }

    /// Keys declared for a vehicle that did not join after all (refused, over capacity,
    /// or stale before its turn) are undeclared.
    fn undeclare_unserved(&self, vehicle_id: &str) {
        if !self.controller.fleet.contains(vehicle_id) {
            self.commands.forget(vehicle_id);
        }
    }

    /// Files a vehicle's sign-off.
    pub(super) fn file_sign_off(&self, vehicle_id: &str) {
        let now = self.controller.clock.now().mono_ns;
        let (offer, wake) = {
            let mut state = self.queue.lock();
            // As served: a sign-off is never refused.
            let (offer, _) = state
                .queue
                .offer(vehicle_id, Item::SignOff, None, 0, true, now);
            (offer, std::mem::take(&mut state.idle))
        };
        if offer == Offer::Full {
            self.controller.metrics.count_rejection(Rejection::Capacity);
        } else if wake {
            self.queue.ready.notify_one();
        }
    }

    /// Sends the refusal command on the vehicle's command key, without declaring keys
    /// for it: a refused vehicle costs the bus one put per refusal interval.
    fn refuse(&self, vehicle_id: &str, perception: Option<&wire::Perception>, received_ns: u64) {
        let controller = &self.controller;
        let settings = controller.settings.snapshot();
        let command = controller.fleet.refusal(
            vehicle_id,
            perception,
            &settings,
            controller.clock.now(),
            received_ns,
        );
        let sent = self
            .session
            .put(
                self.config.keys.command(vehicle_id),
                command.encode_to_vec(),
            )
            .priority(Priority::RealTime)
            .congestion_control(CongestionControl::Drop)
            .wait();
        match sent {
            Ok(()) => {
                controller
                    .metrics
                    .vehicles_refused
                    .fetch_add(1, Ordering::Relaxed);
                controller.metrics.count_published([&command]);
                tracing::info!(vehicle = %vehicle_id, "overloaded: vehicle refused");
            }
            Err(err) => {
                controller
                    .metrics
                    .publish_errors
                    .fetch_add(1, Ordering::Relaxed);
                tracing::warn!(vehicle = %vehicle_id, error = %err, "refusal not published");
            }
        }
    }
}

/// Decides what the queue holds until [`Queue::stop`].
pub(super) fn run(shared: Arc<Shared>) {
    let controller = &shared.controller;
    let metrics = &controller.metrics;
    loop {
        let (next, now) = {
            let mut state = shared.queue.lock();
            loop {
                if state.stop {
                    return;
                }
                let now = controller.clock.now();
                if let Some(next) = state.queue.pop(now.mono_ns) {
                    metrics
                        .overloaded
                        .store(state.queue.overloaded(), Ordering::Relaxed);
                    metrics
                        .queued
                        .store(state.queue.len() as u64, Ordering::Relaxed);
                    break (next, now);
                }
                metrics
                    .overloaded
                    .store(state.queue.overloaded(), Ordering::Relaxed);
                state.idle = true;
                state = match shared.queue.ready.wait(state) {
                    Ok(guard) => guard,
                    Err(poisoned) => poisoned.into_inner(),
                };
            }
        };
        match next {
            Next::Decide {
                vehicle_id,
                item: Item::SignOff,
                ..
            }
            | Next::Refuse {
                vehicle_id,
                item: Item::SignOff,
                ..
            }
            | Next::Stale {
                vehicle_id,
                item: Item::SignOff,
                ..
            } => shared.sign_off(&vehicle_id),
            Next::Decide {
                vehicle_id,
                item: Item::Perception(perception),
                received_ns,
                age_ns,
            } => {
                metrics.perception_age.observe(age_ns);
                let settings = controller.settings.snapshot();
                let outcome = controller.fleet.on_queued_perception(
                    &vehicle_id,
                    perception.as_ref(),
                    &settings,
                    now,
                    received_ns,
                );
                let over_capacity = outcome == PerceptionOutcome::OverCapacity;
                if let Some(decision) = counted_decision(controller, &vehicle_id, outcome) {
                    shared.publish(&decision);
                }
                if over_capacity {
                    shared.undeclare_unserved(&vehicle_id);
                }
            }
            Next::Refuse {
                vehicle_id,
                item: Item::Perception(perception),
                received_ns,
                ..
            } => {
                shared.refuse(&vehicle_id, perception.as_ref(), received_ns);
                shared.undeclare_unserved(&vehicle_id);
            }
            Next::Stale {
                vehicle_id, age_ns, ..
            } => {
                metrics.perceptions_stale.fetch_add(1, Ordering::Relaxed);
                shared.undeclare_unserved(&vehicle_id);
                tracing::debug!(vehicle = %vehicle_id, age_ns, "perception went stale in the queue");
            }
        }
    }
}
