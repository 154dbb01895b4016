//! The service's clocks. The law and the watchdog run on the monotonic clock, so a
//! wall-clock jump (NTP, a vehicle's own clock) never looks like a stale or a time-
//! travelling perception; messages leave stamped with the wall clock.

use std::time::{Instant, SystemTime, UNIX_EPOCH};

use crate::fleet::Now;

#[derive(Debug, Clone, Copy)]
pub struct Clock {
    start: Instant,
}

impl Default for Clock {
    fn default() -> Self {
        Clock::new()
    }
}

impl Clock {
    pub fn new() -> Clock {
        Clock {
            start: Instant::now(),
        }
    }

    pub fn now(&self) -> Now {
        let mono_ns = u64::try_from(self.start.elapsed().as_nanos()).unwrap_or(u64::MAX);
        let wall_ns = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX));
        Now { mono_ns, wall_ns }
    }
}
