//! Which vehicles are answered through which batch source, and what each source is
//! answered on.

use std::collections::HashMap;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, MutexGuard};

use zenoh::key_expr::KeyExpr;
use zenoh::pubsub::Publisher;
use zenoh::qos::CongestionControl;
use zenoh::Wait;

use crosswalk_bus::session::BATCH_ANSWER_PRIORITY;

use super::Shared;

/// Most batch sources one instance answers at once: each holds a declared publisher.
pub const MAX_BATCH_SOURCES: usize = 256;

/// Largest `CommandBatch` the controller sends, bytes; more answers go in further
/// batches. Half of Zenoh's default 64 KiB batch on a link, so an answer is never
/// fragmented: a fragmented message is lost whole when one of its fragments is dropped,
/// so a whole fleet's answers sent as one message fall silent together; split into
/// unfragmented batches, only a dropped batch's answers are lost.
pub const COMMAND_BATCH_BYTES: usize = 32 * 1024;

/// A repeated message field's tag and length prefix, at most, for messages this size.
pub(super) const REPEATED_FIELD_OVERHEAD: usize = 4;

/// What a batch source is answered on.
pub(super) struct BatchSource {
    pub(super) publisher: Publisher<'static>,
    /// Held only to keep the key declared where it is received, as a vehicle's.
    _perception: Option<KeyExpr<'static>>,
}

/// The vehicles last heard through a batch, and the sources (`S`: what each is answered
/// on) they were heard through. A source is dropped with its last vehicle.
pub(super) struct Batches<S> {
    /// Looked up for every perception of a batch: foldhash, as the fleet's maps.
    pub(super) vehicles: HashMap<String, Arc<str>, foldhash::quality::RandomState>,
    /// Each source, with how many vehicles are routed through it.
    pub(super) sources: HashMap<Arc<str>, (S, usize)>,
}

impl<S> Default for Batches<S> {
    fn default() -> Self {
        Batches {
            vehicles: HashMap::default(),
            sources: HashMap::new(),
        }
    }
}

impl<S> Batches<S> {
    /// Routes `vehicle_id`'s commands through `source` (which must be known); returns
    /// whether it was not routed there before.
    pub(super) fn route(&mut self, vehicle_id: &str, source: &Arc<str>) -> bool {
        // The same `Arc` as the source's key unless the source was dropped and heard
        // again since: a pointer's comparison before the name's.
        if self
            .vehicles
            .get(vehicle_id)
            .is_some_and(|routed| Arc::ptr_eq(routed, source) || routed == source)
        {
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

    pub(super) fn unroute(&mut self, vehicle_id: &str) {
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
    pub(super) fn sign_off(&mut self, source: &str) -> Vec<String> {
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

/// [`Shared::batches`] locked, with the count beside it that a perception on its own key
/// reads without the lock.
pub(super) struct BatchesGuard<'a> {
    batches: MutexGuard<'a, Batches<BatchSource>>,
    batched_vehicles: &'a AtomicUsize,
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
        self.batched_vehicles
            .store(self.batches.vehicles.len(), Ordering::Relaxed);
    }
}

impl Shared {
    /// The routing table, locked. [`Shared::batched_vehicles`] is brought up to date
    /// when the lock is released, whatever the holder changed.
    pub(super) fn batches(&self) -> BatchesGuard<'_> {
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
    pub(super) fn any_batched(&self) -> bool {
        self.batched_vehicles.load(Ordering::Relaxed) > 0
    }

    pub(super) fn unroute(&self, vehicle_id: &str) {
        self.batches().unroute(vehicle_id);
    }

    pub(super) fn declare_batch_source(&self, source: &str) -> Result<BatchSource, zenoh::Error> {
        let key = self
            .session
            .declare_keyexpr(self.config.keys.batch_command(source))
            .wait()?;
        let publisher = self
            .session
            .declare_publisher(key)
            .priority(BATCH_ANSWER_PRIORITY)
            .congestion_control(CongestionControl::Drop)
            // Not express, as a vehicle's own command: each express message takes a
            // batch of the queue to itself, and when none is free within Zenoh's drop
            // wait the message is dropped without an error to count, which under a
            // sustained load loses most answers. Dropped rather than blocking all the
            // same: the receive path and the watchdog must never wait on one congested
            // subscriber.
            .wait()?;
        let perception = self
            .session
            .declare_keyexpr(self.config.keys.batch_perception(source))
            .wait()
            .ok();
        Ok(BatchSource {
            publisher,
            _perception: perception,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
