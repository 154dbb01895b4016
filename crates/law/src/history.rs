//! The commands the controller issued recently, and the prediction built on them
//! (SPEC section 3.3): a command issued at `t` acts from `t + t_delay`, so the commands of the
//! last `t_delay` decide where the vehicle will be when a new command starts to act.

/// Entries the history holds. It is a fixed array so a tick never allocates.
pub const HISTORY_CAPACITY: usize = 128;

/// Commands issued, oldest first, in a ring.
#[derive(Debug, Clone)]
pub struct CommandHistory {
    stamps_ns: [u64; HISTORY_CAPACITY],
    accels_mps2: [f64; HISTORY_CAPACITY],
    oldest: usize,
    len: usize,
    /// The command that was acting before the oldest one kept (0 before any was issued).
    accel_before_oldest_mps2: f64,
    /// No entry was issued before an older one. The law never issues out of order (a
    /// clock that goes back clears the history), so the entries issued after an
    /// instant are a run at the newest end, found without walking the whole ring.
    in_order: bool,
}

impl Default for CommandHistory {
    fn default() -> Self {
        CommandHistory {
            stamps_ns: [0; HISTORY_CAPACITY],
            accels_mps2: [0.0; HISTORY_CAPACITY],
            oldest: 0,
            len: 0,
            accel_before_oldest_mps2: 0.0,
            in_order: true,
        }
    }
}

fn ns_to_s(ns: u64) -> f64 {
    ns as f64 * 1e-9
}

impl CommandHistory {
    pub fn clear(&mut self) {
        *self = CommandHistory::default();
    }

    fn index(&self, nth: usize) -> usize {
        (self.oldest + nth) % HISTORY_CAPACITY
    }

    /// Records a command. Commands closer than `min_spacing_ns` to the newest one
    /// replace its value rather than take a slot, so that a fast control loop still
    /// keeps a span of history longer than the brake delay.
    pub fn push(&mut self, stamp_ns: u64, accel_mps2: f64, min_spacing_ns: u64) {
        if self.len > 0 {
            let newest = self.index(self.len - 1);
            if stamp_ns.saturating_sub(self.stamps_ns[newest]) < min_spacing_ns {
                self.accels_mps2[newest] = accel_mps2;
                return;
            }
            if stamp_ns < self.stamps_ns[newest] {
                self.in_order = false;
            }
        }
        if self.len == HISTORY_CAPACITY {
            self.accel_before_oldest_mps2 = self.accels_mps2[self.oldest];
            self.oldest = (self.oldest + 1) % HISTORY_CAPACITY;
            self.len -= 1;
        }
        let slot = self.index(self.len);
        self.stamps_ns[slot] = stamp_ns;
        self.accels_mps2[slot] = accel_mps2;
        self.len += 1;
    }

    /// Number of the first entry issued after `issued_ns`, i.e. the entries `0..n` were
    /// issued at or before it.
    fn issued_at_or_before(&self, issued_ns: i128) -> usize {
        let issued_after = |nth: usize| i128::from(self.stamps_ns[self.index(nth)]) > issued_ns;
        if self.in_order {
            // With a brake delay the ring spans several delays: counting back from the
            // newest entry reads a delay's worth of it, not the whole ring.
            let mut first_after = self.len;
            while first_after > 0 && issued_after(first_after - 1) {
                first_after -= 1;
            }
            first_after
        } else {
            (0..self.len)
                .find(|&nth| issued_after(nth))
                .unwrap_or(self.len)
        }
    }

    /// Integrates the vehicle from `(distance, speed)` at `from_ns` to `to_ns`, with the
    /// acceleration acting at each instant being the command issued `delay_ns` before it.
    pub fn predict(
        &self,
        state: Kinematics,
        from_ns: u64,
        to_ns: u64,
        delay_ns: u64,
        max_accel_mps2: f64,
    ) -> Kinematics {
        if to_ns <= from_ns {
            return state;
        }
        let delay = i128::from(delay_ns);
        let mut now = i128::from(from_ns);
        let end = i128::from(to_ns);
        let mut next = self.issued_at_or_before(now - delay);
        let mut accel = if next == 0 {
            self.accel_before_oldest_mps2
        } else {
            self.accels_mps2[self.index(next - 1)]
        };
        let mut kin = state;
        while now < end {
            let change = if next < self.len {
                (i128::from(self.stamps_ns[self.index(next)]) + delay).min(end)
            } else {
                end
            };
            let dt = ns_to_s((change - now).max(0) as u64);
            kin = kin.advance(accel.clamp(-max_accel_mps2, max_accel_mps2), dt);
            now = change;
            if next < self.len {
                accel = self.accels_mps2[self.index(next)];
                next += 1;
            }
        }
        kin
    }
}

/// Longitudinal state in the stopping-point frame: `d` and `v`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Kinematics {
    pub distance_to_stop_m: f64,
    pub speed_mps: f64,
}

impl Kinematics {
    /// Constant acceleration for `dt_s`; a braking vehicle stops and stays stopped.
    pub fn advance(self, accel_mps2: f64, dt_s: f64) -> Kinematics {
        let v = self.speed_mps;
        if accel_mps2 < 0.0 && v + accel_mps2 * dt_s <= 0.0 {
            let travelled = if v > 0.0 {
                v * v / (-2.0 * accel_mps2)
            } else {
                0.0
            };
            Kinematics {
                distance_to_stop_m: self.distance_to_stop_m - travelled,
                speed_mps: 0.0,
            }
        } else {
            Kinematics {
                distance_to_stop_m: self.distance_to_stop_m
                    - (v * dt_s + 0.5 * accel_mps2 * dt_s * dt_s),
                speed_mps: v + accel_mps2 * dt_s,
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn at(d: f64, v: f64) -> Kinematics {
        Kinematics {
            distance_to_stop_m: d,
            speed_mps: v,
        }
    }

    #[test]
    fn empty_history_coasts() {
        let history = CommandHistory::default();
        let predicted = history.predict(at(20.0, 7.0), 0, 500 * MS, 500 * MS, 9.0);
        assert!((predicted.distance_to_stop_m - 16.5).abs() < 1e-9);
        assert_eq!(predicted.speed_mps, 7.0);
    }

    #[test]
    fn commands_in_flight_are_replayed_from_when_they_act() {
        let mut history = CommandHistory::default();
        // -2 issued at 0 acts from 500 ms; measured at 600 ms, predicted to 1100 ms.
        history.push(0, -2.0, 0);
        let predicted = history.predict(at(20.0, 7.0), 600 * MS, 1100 * MS, 500 * MS, 9.0);
        assert!((predicted.speed_mps - 6.0).abs() < 1e-9);
        assert!((predicted.distance_to_stop_m - (20.0 - (3.5 - 0.25))).abs() < 1e-9);
        // A later command changes the acceleration halfway through the window.
        history.push(350 * MS, 0.0, 0);
        let predicted = history.predict(at(20.0, 7.0), 600 * MS, 1100 * MS, 500 * MS, 9.0);
        // -2 for 250 ms (0.875 - 0.0625 m), then 6.5 m/s for 250 ms.
        assert!((predicted.speed_mps - 6.5).abs() < 1e-9);
        let expected = 20.0 - (7.0 * 0.25 - 0.0625) - 6.5 * 0.25;
        assert!((predicted.distance_to_stop_m - expected).abs() < 1e-9);
    }

    #[test]
    fn entries_out_of_order_are_searched_from_the_oldest() {
        let entries = [(0, -1.0), (100, -2.0), (40, -3.0), (200, -4.0)];
        let mut out_of_order = CommandHistory::default();
        for (stamp_ms, accel) in entries {
            out_of_order.push(stamp_ms * MS, accel, 0);
        }
        assert!(!out_of_order.in_order);
        // The first entry issued after 50 ms is the one at 100 ms, found from the oldest.
        assert_eq!(out_of_order.issued_at_or_before(50 * i128::from(MS)), 1);
        let mut in_order = CommandHistory::default();
        for stamp_ms in [0, 40, 100, 200] {
            in_order.push(stamp_ms * MS, 0.0, 0);
        }
        assert!(in_order.in_order);
        for (issued_ms, expected) in [(-1, 0), (0, 1), (50, 2), (100, 3), (200, 4), (900, 4)] {
            assert_eq!(
                in_order.issued_at_or_before(issued_ms * i128::from(MS)),
                expected
            );
        }
        in_order.clear();
        assert!(in_order.in_order);
    }

    #[test]
    fn braking_stops_and_stays_stopped() {
        let stopped = at(10.0, 2.0).advance(-4.0, 5.0);
        assert_eq!(stopped.speed_mps, 0.0);
        assert!((stopped.distance_to_stop_m - 9.5).abs() < 1e-12);
    }

    #[test]
    fn a_full_ring_keeps_the_newest_and_remembers_what_acted_before() {
        let mut history = CommandHistory::default();
        for i in 0..(HISTORY_CAPACITY as u64 + 10) {
            history.push(i * 10 * MS, i as f64, 0);
        }
        assert_eq!(history.len, HISTORY_CAPACITY);
        assert_eq!(history.accel_before_oldest_mps2, 9.0);
        // Closely spaced commands overwrite the newest entry.
        history.push((HISTORY_CAPACITY as u64 + 9) * 10 * MS + 1, -1.0, 5 * MS);
        assert_eq!(history.len, HISTORY_CAPACITY);
        assert_eq!(
            history.accels_mps2[history.index(HISTORY_CAPACITY - 1)],
            -1.0
        );
    }
}
