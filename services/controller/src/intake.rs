//! The queue between the bus and the law, for perceptions on vehicles' own keys.
//!
//! The subscriber only files each perception here; a decision thread takes them out.
//! That keeps the bus drained when deciding falls behind, so the backlog is here, where
//! it can be judged, instead of in the transport's buffers, where it cannot:
//! - one entry per vehicle: a newer perception replaces the one still waiting (the
//!   newest by sequence wins), so the law never works through a vehicle's backlog;
//! - earliest deadline first, a perception's deadline being its arrival plus its
//!   vehicle's time to the stopping point scaled down to at most [`MAX_URGENCY_NS`]: of
//!   the vehicles waiting together, the nearest to its stopping point is decided first,
//!   and none waits longer than that behind nearer ones that came after it;
//! - a perception older than the stale limit when its turn comes is not decided (the
//!   watchdog's FAIL_SAFE covers its vehicle);
//! - past the decision-lag budget the queue is overloaded, and a vehicle not yet served
//!   is refused rather than queued, so the vehicles already served keep their latency.
//!
//! The rules are SPEC section 5.6. Pure: the caller gives every instant, so a saturated
//! queue is tested without timing.

use std::collections::{BTreeSet, HashMap};

/// The most a vehicle's distance from its stopping point counts for, ns: a vehicle at
/// rest or far away waits no longer than this behind vehicles arriving after it. Short,
/// because a fleet joining makes every decision slow for a while (each new vehicle's
/// keys are declared), and a new vehicle far from its stopping point must still join.
pub const MAX_URGENCY_NS: u64 = 50_000_000;

/// Times to the stopping point up to this are told apart; they map linearly onto
/// `0..=MAX_URGENCY_NS`.
const URGENCY_HORIZON_S: f64 = 5.0;

/// Below this speed a vehicle is taken to be at rest: it has no time to its stopping
/// point.
const AT_REST_MPS: f64 = 0.1;

/// How soon a vehicle reaches its stopping point, as a deadline offset, ns: the time to
/// it, up to 5 s, scaled onto `0..=MAX_URGENCY_NS`; zero when past it while moving, or
/// when the numbers are not numbers (an invalid perception is refused quickly, and its
/// FAIL_SAFE should go out soon).
pub fn urgency_ns(distance_to_stop_m: f64, speed_mps: f64) -> u64 {
    if !(distance_to_stop_m.is_finite() && speed_mps.is_finite()) {
        return 0;
    }
    if speed_mps < AT_REST_MPS {
        return MAX_URGENCY_NS;
    }
    let seconds = (distance_to_stop_m.max(0.0) / speed_mps).min(URGENCY_HORIZON_S);
    ((seconds / URGENCY_HORIZON_S * MAX_URGENCY_NS as f64) as u64).min(MAX_URGENCY_NS)
}

/// The queue's bounds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct IntakeLimits {
    /// A perception that waited longer than this puts the queue in overload; it leaves
    /// overload when one waits less than half of it, ns.
    pub lag_budget_ns: u64,
    /// A perception older than this when its turn comes is dropped undecided, ns.
    pub stale_after_ns: u64,
    /// A refused vehicle is refused again (a fresh refusal command) at most this often;
    /// its perceptions between are dropped, ns.
    pub refusal_interval_ns: u64,
    /// Most vehicles waiting at once, and most refused vehicles remembered.
    pub max_vehicles: usize,
}

/// What [`Intake::offer`] did with a perception.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Offer {
    /// Filed: its vehicle had none waiting.
    Queued,
    /// It replaced its vehicle's perception that was still waiting.
    Coalesced,
    /// Its vehicle has a perception waiting with a sequence at or above its own: dropped,
    /// as the law would have dropped it after that one.
    Older,
    /// Overloaded, and its vehicle is not served yet: the caller answers with a refusal.
    Refused,
    /// Its vehicle was refused less than a refusal interval ago: dropped.
    Shed,
    /// As many vehicles wait as may: dropped.
    Full,
}

/// The next thing for the decision thread to do.
#[derive(Debug, Clone, PartialEq)]
pub enum Next<T> {
    /// Decide on `item`, which waited `age_ns` since it arrived.
    Decide {
        vehicle_id: String,
        item: T,
        received_ns: u64,
        age_ns: u64,
    },
    /// A vehicle not yet served whose perception waited past the budget: refuse it.
    Refuse {
        vehicle_id: String,
        item: T,
        received_ns: u64,
        age_ns: u64,
    },
    /// Its perception went stale waiting: nothing to decide on it.
    Stale {
        vehicle_id: String,
        item: T,
        age_ns: u64,
    },
}

#[derive(Debug, Clone)]
struct Waiting<T> {
    item: T,
    sequence: Option<u64>,
    received_ns: u64,
    deadline_ns: u64,
    ticket: u64,
    served: bool,
}

/// Perceptions waiting for the law, one per vehicle. See the module's documentation.
#[derive(Debug, Clone)]
pub struct Intake<T> {
    limits: IntakeLimits,
    waiting: HashMap<String, Waiting<T>>,
    /// (deadline, ticket, vehicle): the ticket breaks ties by arrival.
    order: BTreeSet<(u64, u64, String)>,
    /// Refused vehicles, with the instant of their last refusal.
    refused: HashMap<String, u64>,
    tickets: u64,
    overloaded: bool,
}

impl<T> Intake<T> {
    pub fn new(limits: IntakeLimits) -> Intake<T> {
        Intake {
            limits,
            waiting: HashMap::new(),
            order: BTreeSet::new(),
            refused: HashMap::new(),
            tickets: 0,
            overloaded: false,
        }
    }

    /// Whether deciding is behind its budget (refusing vehicles not yet served).
    pub fn overloaded(&self) -> bool {
        self.overloaded
    }

    /// Vehicles waiting.
    pub fn len(&self) -> usize {
        self.waiting.len()
    }

    pub fn is_empty(&self) -> bool {
        self.waiting.is_empty()
    }

    /// Files `item` for `vehicle_id`, received at `now_ns`. `sequence`: the item's, by
    /// which a waiting item is replaced only by a higher one (`None`, an item without
    /// one, replaces and is replaced by any); `urgency_ns`: its vehicle's
    /// [`urgency_ns`]; `served`: whether the fleet already serves that vehicle. The item
    /// comes back when it was not filed (older, refused, shed or full).
    pub fn offer(
        &mut self,
        vehicle_id: &str,
        item: T,
        sequence: Option<u64>,
        urgency_ns: u64,
        served: bool,
        now_ns: u64,
    ) -> (Offer, Option<T>) {
        let deadline_ns = now_ns.saturating_add(urgency_ns.min(MAX_URGENCY_NS));
        if let Some(waiting) = self.waiting.get_mut(vehicle_id) {
            if let (Some(new), Some(old)) = (sequence, waiting.sequence) {
                if new <= old {
                    return (Offer::Older, Some(item));
                }
            }
            // The earlier deadline stays: a vehicle that keeps sending must not keep
            // moving itself to the back.
            let deadline_ns = deadline_ns.min(waiting.deadline_ns);
            if deadline_ns != waiting.deadline_ns {
                self.order
                    .remove(&(waiting.deadline_ns, waiting.ticket, vehicle_id.to_owned()));
                self.order
                    .insert((deadline_ns, waiting.ticket, vehicle_id.to_owned()));
                waiting.deadline_ns = deadline_ns;
            }
            waiting.item = item;
            waiting.sequence = sequence;
            waiting.received_ns = now_ns;
            waiting.served |= served;
            return (Offer::Coalesced, None);
        }
        if !served && self.overloaded {
            return (self.refuse(vehicle_id, now_ns), Some(item));
        }
        if self.waiting.len() >= self.limits.max_vehicles {
            return (Offer::Full, Some(item));
        }
        self.tickets += 1;
        self.order
            .insert((deadline_ns, self.tickets, vehicle_id.to_owned()));
        self.waiting.insert(
            vehicle_id.to_owned(),
            Waiting {
                item,
                sequence,
                received_ns: now_ns,
                deadline_ns,
                ticket: self.tickets,
                served,
            },
        );
        (Offer::Queued, None)
    }

    /// Refused now, or shed if it was refused less than an interval ago.
    fn refuse(&mut self, vehicle_id: &str, now_ns: u64) -> Offer {
        let interval_ns = self.limits.refusal_interval_ns;
        if let Some(at) = self.refused.get_mut(vehicle_id) {
            if now_ns.saturating_sub(*at) < interval_ns {
                return Offer::Shed;
            }
            *at = now_ns;
            return Offer::Refused;
        }
        if self.refused.len() >= self.limits.max_vehicles {
            self.refused
                .retain(|_, at| now_ns.saturating_sub(*at) < interval_ns);
        }
        // Past the bound a vehicle is refused without being remembered: it may be
        // refused again sooner, which costs a put, where remembering would cost memory
        // that a flood of ids could grow.
        if self.refused.len() < self.limits.max_vehicles {
            self.refused.insert(vehicle_id.to_owned(), now_ns);
        }
        Offer::Refused
    }

    /// Takes the most urgent perception out, at `now_ns`. An empty queue has caught up:
    /// it is not overloaded.
    pub fn pop(&mut self, now_ns: u64) -> Option<Next<T>> {
        let Some((_, _, vehicle_id)) = self.order.pop_first() else {
            self.overloaded = false;
            return None;
        };
        let waiting = self.waiting.remove(&vehicle_id)?;
        let age_ns = now_ns.saturating_sub(waiting.received_ns);
        if age_ns > self.limits.lag_budget_ns {
            self.overloaded = true;
        } else if age_ns <= self.limits.lag_budget_ns / 2 {
            self.overloaded = false;
        }
        if age_ns > self.limits.stale_after_ns {
            return Some(Next::Stale {
                vehicle_id,
                item: waiting.item,
                age_ns,
            });
        }
        if !waiting.served && age_ns > self.limits.lag_budget_ns {
            self.refused.insert(vehicle_id.clone(), now_ns);
            return Some(Next::Refuse {
                vehicle_id,
                item: waiting.item,
                received_ns: waiting.received_ns,
                age_ns,
            });
        }
        if !waiting.served {
            self.refused.remove(&vehicle_id);
        }
        Some(Next::Decide {
            vehicle_id,
            item: waiting.item,
            received_ns: waiting.received_ns,
            age_ns,
        })
    }

    /// A vehicle the fleet no longer serves (signed off or forgotten): its waiting
    /// perception goes too.
    pub fn forget(&mut self, vehicle_id: &str) {
        if let Some(waiting) = self.waiting.remove(vehicle_id) {
            self.order
                .remove(&(waiting.deadline_ns, waiting.ticket, vehicle_id.to_owned()));
        }
        self.refused.remove(vehicle_id);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn intake() -> Intake<u32> {
        Intake::new(IntakeLimits {
            lag_budget_ns: 20 * MS,
            stale_after_ns: 200 * MS,
            refusal_interval_ns: 500 * MS,
            max_vehicles: 4,
        })
    }

    fn decided(next: Option<Next<u32>>) -> (String, u32, u64) {
        match next {
            Some(Next::Decide {
                vehicle_id,
                item,
                age_ns,
                ..
            }) => (vehicle_id, item, age_ns),
            other => panic!("expected a decision, got {other:?}"),
        }
    }

    #[test]
    fn urgency_is_the_time_to_the_stopping_point_capped() {
        // 1 s of the 5 s told apart: a fifth of the span.
        assert_eq!(urgency_ns(10.0, 10.0), MAX_URGENCY_NS / 5);
        assert_eq!(urgency_ns(5.0, 10.0), MAX_URGENCY_NS / 10);
        assert_eq!(urgency_ns(-3.0, 10.0), 0, "past it while moving");
        assert_eq!(urgency_ns(5.0, 0.0), MAX_URGENCY_NS, "at rest");
        assert_eq!(urgency_ns(500.0, 10.0), MAX_URGENCY_NS);
        assert_eq!(urgency_ns(50.0, 10.0), MAX_URGENCY_NS);
        assert_eq!(urgency_ns(f64::NAN, 10.0), 0);
        assert_eq!(urgency_ns(5.0, f64::INFINITY), 0);
    }

    #[test]
    fn the_newest_perception_of_a_vehicle_wins_and_the_queue_holds_one_per_vehicle() {
        let mut q = intake();
        assert_eq!(
            q.offer("a", 1, None, MAX_URGENCY_NS, true, 0).0,
            Offer::Queued
        );
        assert_eq!(
            q.offer("a", 2, None, MAX_URGENCY_NS, true, 5 * MS).0,
            Offer::Coalesced
        );
        assert_eq!(
            q.offer("a", 3, None, MAX_URGENCY_NS, true, 8 * MS).0,
            Offer::Coalesced
        );
        assert_eq!(q.len(), 1);
        let (id, item, age) = decided(q.pop(10 * MS));
        assert_eq!((id.as_str(), item), ("a", 3));
        assert_eq!(
            age,
            2 * MS,
            "its age runs from the newest perception's arrival"
        );
        assert_eq!(q.pop(10 * MS), None);
    }

    #[test]
    fn the_vehicle_nearest_its_stopping_point_is_decided_first() {
        let mut q = intake();
        q.offer("far", 1, None, urgency_ns(80.0, 10.0), true, 0);
        q.offer("at_rest", 2, None, urgency_ns(2.0, 0.0), true, 0);
        q.offer("near", 3, None, urgency_ns(6.0, 12.0), true, MS);
        q.offer("past", 4, None, urgency_ns(-1.0, 8.0), true, 2 * MS);
        let order: Vec<String> = (0..4).map(|_| decided(q.pop(3 * MS)).0).collect();
        assert_eq!(order, ["past", "near", "far", "at_rest"]);
    }

    #[test]
    fn a_waiting_perception_is_replaced_only_by_a_higher_sequence() {
        let mut q = intake();
        assert_eq!(q.offer("a", 5, Some(5), 0, true, 0).0, Offer::Queued);
        assert_eq!(
            q.offer("a", 4, Some(4), 0, true, MS),
            (Offer::Older, Some(4))
        );
        assert_eq!(q.offer("a", 5, Some(5), 0, true, MS).0, Offer::Older);
        assert_eq!(
            q.offer("a", 7, Some(7), 0, true, 2 * MS).0,
            Offer::Coalesced
        );
        // Without a sequence (a payload that did not decode, a sign-off): by arrival.
        assert_eq!(q.offer("a", 0, None, 0, true, 3 * MS).0, Offer::Coalesced);
        assert_eq!(
            q.offer("a", 2, Some(2), 0, true, 4 * MS).0,
            Offer::Coalesced
        );
        assert_eq!(decided(q.pop(5 * MS)).1, 2);
    }

    #[test]
    fn a_vehicle_far_from_its_stopping_point_is_not_starved() {
        let mut q = intake();
        // Both send every 10 ms and one perception is decided each time: the near one
        // goes first until the far one's deadline, set when it first arrived, is the
        // earliest.
        let mut far_decided_at = None;
        for i in 0..200u64 {
            let now = i * 10 * MS;
            q.offer("far", 0, None, MAX_URGENCY_NS, true, now);
            q.offer("near", 1, None, 0, true, now);
            let (id, _, age) = decided(q.pop(now));
            assert_eq!(age, 0);
            if id == "far" {
                far_decided_at = Some(now);
                break;
            }
        }
        assert_eq!(far_decided_at, Some(MAX_URGENCY_NS));
    }

    #[test]
    fn a_vehicle_that_keeps_sending_keeps_its_place() {
        let mut q = intake();
        q.offer("a", 1, None, 500 * MS, true, 0);
        q.offer("b", 2, None, 600 * MS, true, MS);
        // a's later perceptions would have a later deadline than b's: a stays first.
        q.offer("a", 3, None, 500 * MS, true, 300 * MS);
        assert_eq!(decided(q.pop(301 * MS)).0, "a");
    }

    #[test]
    fn a_perception_gone_stale_in_the_queue_is_not_decided() {
        let mut q = intake();
        q.offer("a", 1, None, 0, true, 0);
        assert_eq!(
            q.pop(201 * MS),
            Some(Next::Stale {
                vehicle_id: "a".into(),
                item: 1,
                age_ns: 201 * MS
            })
        );
    }

    #[test]
    fn a_saturated_queue_refuses_new_vehicles_and_keeps_serving_the_served() {
        let mut q = intake();
        // Three served vehicles; the decision thread falls 30 ms behind.
        for id in ["a", "b", "c"] {
            q.offer(id, 0, None, 0, true, 0);
        }
        decided(q.pop(30 * MS));
        assert!(q.overloaded());
        // A vehicle not served yet is refused at once, and then shed until the
        // refusal interval has passed.
        // The refused perception comes back, for the refusal to answer.
        assert_eq!(
            q.offer("new", 0, None, 0, false, 31 * MS),
            (Offer::Refused, Some(0))
        );
        assert_eq!(q.offer("new", 1, None, 0, false, 51 * MS).0, Offer::Shed);
        assert_eq!(
            q.offer("new", 2, None, 0, false, 540 * MS).0,
            Offer::Refused
        );
        // The served ones are still queued and decided.
        assert_eq!(q.offer("a", 1, None, 0, true, 32 * MS).0, Offer::Queued);
        let served: Vec<String> = (0..3).map(|_| decided(q.pop(40 * MS)).0).collect();
        assert_eq!(served, ["b", "c", "a"]);
        // The last waited 8 ms, under half the budget: overload is over and the new
        // vehicle is taken.
        assert!(!q.overloaded());
        assert_eq!(q.offer("new", 3, None, 0, false, 600 * MS).0, Offer::Queued);
        assert_eq!(decided(q.pop(601 * MS)).0, "new");
    }

    #[test]
    fn a_drained_queue_is_not_overloaded() {
        let mut q = intake();
        q.offer("a", 0, None, 0, true, 0);
        q.offer("b", 0, None, 0, true, 0);
        decided(q.pop(50 * MS));
        assert!(q.overloaded());
        decided(q.pop(50 * MS));
        assert!(q.overloaded(), "the last one waited as long");
        assert_eq!(q.pop(50 * MS), None);
        assert!(!q.overloaded());
        assert_eq!(q.offer("new", 0, None, 0, false, 60 * MS).0, Offer::Queued);
    }

    #[test]
    fn a_new_vehicle_that_waited_past_the_budget_is_refused_not_decided() {
        let mut q = intake();
        q.offer("new", 7, None, 0, false, 0);
        q.offer("old", 8, None, 0, true, 0);
        assert_eq!(
            q.pop(25 * MS),
            Some(Next::Refuse {
                vehicle_id: "new".into(),
                item: 7,
                received_ns: 0,
                age_ns: 25 * MS
            })
        );
        // A served vehicle that waited as long is still decided.
        assert_eq!(decided(q.pop(25 * MS)).0, "old");
        // The refused one is shed while the refusal holds.
        assert_eq!(q.offer("new", 9, None, 0, false, 30 * MS).0, Offer::Shed);
    }

    #[test]
    fn the_queue_and_the_refused_are_bounded() {
        let mut q = intake();
        for (i, id) in ["a", "b", "c", "d"].into_iter().enumerate() {
            assert_eq!(q.offer(id, i as u32, None, 0, true, 0).0, Offer::Queued);
        }
        assert_eq!(q.offer("e", 0, None, 0, true, 0).0, Offer::Full);
        decided(q.pop(30 * MS));
        for id in ["r1", "r2", "r3", "r4"] {
            assert_eq!(q.offer(id, 0, None, 0, false, 31 * MS).0, Offer::Refused);
        }
        // Refused, but not remembered: refused again at its next perception, where a
        // remembered one is shed.
        assert_eq!(q.offer("r5", 0, None, 0, false, 32 * MS).0, Offer::Refused);
        assert_eq!(q.offer("r5", 0, None, 0, false, 33 * MS).0, Offer::Refused);
        assert_eq!(q.offer("r1", 0, None, 0, false, 33 * MS).0, Offer::Shed);
        // Once the old refusals have run out they make room.
        assert_eq!(q.offer("r6", 0, None, 0, false, 600 * MS).0, Offer::Refused);
        assert_eq!(q.offer("r6", 0, None, 0, false, 601 * MS).0, Offer::Shed);
    }

    #[test]
    fn a_forgotten_vehicle_leaves_the_queue() {
        let mut q = intake();
        q.offer("a", 1, None, 0, true, 0);
        q.offer("b", 2, None, 0, true, 0);
        q.forget("a");
        assert_eq!(decided(q.pop(MS)).0, "b");
        assert_eq!(q.pop(MS), None);
    }
}
