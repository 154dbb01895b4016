//! Track memory: a relevant pedestrian that perception loses is held for `track_hold`
//! at its predicted position (SPEC section 5), so a flicker in tracking does not send a
//! yielding vehicle on its way.

use super::geometry::PedestrianTrack;

/// Most pedestrians one perception message may carry, and most the memory holds.
pub const MAX_PEDESTRIANS: usize = 32;

#[derive(Debug, Clone, Copy, PartialEq)]
struct Remembered {
    track: PedestrianTrack,
    seen_ns: u64,
    relevant: bool,
}

/// The pedestrians seen lately, in a fixed array.
#[derive(Debug, Clone, Default)]
pub struct TrackMemory {
    slots: [Option<Remembered>; MAX_PEDESTRIANS],
    /// Every slot from here on is empty. A new track takes the first empty slot, so the
    /// slots in use gather at the front, and a tick that sees one pedestrian looks at
    /// one slot instead of all 32 (the law runs at 100 Hz for every vehicle).
    end: usize,
}

fn elapsed_s(now_ns: u64, then_ns: u64) -> f64 {
    now_ns.saturating_sub(then_ns) as f64 * 1e-9
}

impl TrackMemory {
    pub fn clear(&mut self) {
        *self = TrackMemory::default();
    }

    /// At most this many tracks can be [`held`](TrackMemory::held).
    pub fn held_bound(&self) -> usize {
        self.end
    }

    fn in_use(&self) -> &[Option<Remembered>] {
        &self.slots[..self.end]
    }

    /// Tracks that were relevant when last seen, are missing from `current`, and were
    /// seen within `hold_ns`: each at its predicted position now.
    pub fn held<'a>(
        &'a self,
        current: &'a [PedestrianTrack],
        now_ns: u64,
        hold_ns: u64,
    ) -> impl Iterator<Item = PedestrianTrack> + 'a {
        self.in_use().iter().flatten().filter_map(move |held| {
            let missing = !current.iter().any(|track| track.id == held.track.id);
            let recent = now_ns.saturating_sub(held.seen_ns) <= hold_ns;
            (held.relevant && missing && recent)
                .then(|| held.track.predicted(elapsed_s(now_ns, held.seen_ns)))
        })
    }

    /// Remembers `current`, forgets what was not relevant or has expired.
    // Once per tick, from the inlined `step_in_place`: left out of line (as the code
    // generation units happen to fall), it would cost the simulator a call and a return
    // on every step.
    #[inline]
    pub fn update(
        &mut self,
        current: &[PedestrianTrack],
        now_ns: u64,
        hold_ns: u64,
        is_relevant: impl Fn(&PedestrianTrack) -> bool,
    ) {
        for slot in self.slots[..self.end].iter_mut() {
            let Some(held) = slot else { continue };
            if let Some(seen) = current.iter().find(|track| track.id == held.track.id) {
                *held = Remembered {
                    track: *seen,
                    seen_ns: now_ns,
                    relevant: is_relevant(seen),
                };
            } else {
                let predicted = held.track.predicted(elapsed_s(now_ns, held.seen_ns));
                let expired = now_ns.saturating_sub(held.seen_ns) > hold_ns;
                if expired || !held.relevant || !is_relevant(&predicted) {
                    *slot = None;
                }
            }
        }
        while self.end > 0 && self.slots[self.end - 1].is_none() {
            self.end -= 1;
        }
        for track in current {
            if self
                .in_use()
                .iter()
                .flatten()
                .any(|held| held.track.id == track.id)
            {
                continue;
            }
            let entry = Remembered {
                track: *track,
                seen_ns: now_ns,
                relevant: is_relevant(track),
            };
            if let Some(free) = self.slots.iter().position(|slot| slot.is_none()) {
                self.slots[free] = Some(entry);
                self.end = self.end.max(free + 1);
            } else if let Some(stalest) = self
                .slots
                .iter_mut()
                .min_by_key(|slot| slot.map_or(0, |held| held.seen_ns))
            {
                *stalest = Some(entry);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: u64 = 1_000_000_000;

    fn walker(id: u64, y: f64) -> PedestrianTrack {
        PedestrianTrack {
            id,
            lateral_position_m: y,
            lateral_velocity_mps: 1.2,
        }
    }

    #[test]
    fn a_vanished_relevant_track_is_held_at_its_predicted_position() {
        let mut memory = TrackMemory::default();
        memory.update(&[walker(7, 2.0)], 0, S, |_| true);
        let held: Vec<_> = memory.held(&[], S / 2, S).collect();
        assert_eq!(held.len(), 1);
        assert!((held[0].lateral_position_m - 2.6).abs() < 1e-9);
        // Past the hold it is gone.
        memory.update(&[], S + S / 2, S, |_| true);
        assert_eq!(memory.held(&[], S + S / 2, S).count(), 0);
    }

    #[test]
    fn irrelevant_tracks_are_not_held_and_present_tracks_are_not_doubled() {
        let mut memory = TrackMemory::default();
        memory.update(&[walker(1, 2.0), walker(2, 30.0)], 0, S, |t| {
            t.lateral_position_m < 14.0
        });
        assert_eq!(memory.held(&[], S / 10, S).count(), 1);
        assert_eq!(memory.held(&[walker(1, 2.1)], S / 10, S).count(), 0);
    }

    #[test]
    fn a_full_memory_evicts_the_stalest() {
        let mut memory = TrackMemory::default();
        for id in 0..MAX_PEDESTRIANS as u64 {
            memory.update(&[walker(id, 1.0)], id, 10 * S, |_| true);
        }
        memory.update(&[walker(99, 1.0)], 100, 10 * S, |_| true);
        let ids: Vec<u64> = memory.held(&[], 200, 10 * S).map(|t| t.id).collect();
        assert!(ids.contains(&99));
        assert!(!ids.contains(&0));
        assert_eq!(ids.len(), MAX_PEDESTRIANS);
    }

    #[test]
    fn forgotten_slots_are_reused_first_and_the_bound_shrinks() {
        let mut memory = TrackMemory::default();
        let relevant = |t: &PedestrianTrack| t.id != 2;
        memory.update(
            &[walker(1, 1.0), walker(2, 1.0), walker(3, 1.0)],
            0,
            S,
            relevant,
        );
        assert_eq!(memory.held_bound(), 3);
        // 2 was not relevant: forgotten, leaving a hole that the next new track takes.
        memory.update(&[walker(1, 1.0), walker(3, 1.0)], 1, S, relevant);
        assert_eq!(memory.held_bound(), 3);
        memory.update(
            &[walker(1, 1.0), walker(3, 1.0), walker(4, 1.0)],
            2,
            S,
            relevant,
        );
        assert_eq!(memory.held_bound(), 3);
        let ids: Vec<u64> = memory.held(&[], 3, S).map(|t| t.id).collect();
        assert_eq!(ids, vec![1, 4, 3], "slot order");
        // Past the hold all are forgotten and the loops have nothing to look at.
        memory.update(&[], 3 * S, S, relevant);
        assert_eq!(memory.held_bound(), 0);
        memory.clear();
        assert_eq!(memory.held_bound(), 0);
    }
}
