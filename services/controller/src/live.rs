//! A value the operator replaces whole while the service runs: the API tokens and the
//! fleet registry, read again on SIGHUP.

use std::fmt;
use std::sync::{Arc, RwLock};

/// The value in force. A reader takes the value in force when it starts and keeps that
/// one to its end; from a replacement on, every new reader sees the new value, so a
/// token rotated out is refused from the next request.
pub struct Live<T> {
    current: RwLock<Arc<T>>,
}

impl<T> Live<T> {
    pub fn new(value: T) -> Live<T> {
        Live {
            current: RwLock::new(Arc::new(value)),
        }
    }

    /// The value in force now.
    pub fn current(&self) -> Arc<T> {
        // The lock guards a pointer swap: a panic while it is held leaves a whole value.
        let guard = match self.current.read() {
            Ok(guard) => guard,
            Err(poisoned) => poisoned.into_inner(),
        };
        Arc::clone(&guard)
    }

    /// Puts `value` in force.
    pub fn replace(&self, value: T) {
        let mut guard = match self.current.write() {
            Ok(guard) => guard,
            Err(poisoned) => poisoned.into_inner(),
        };
        *guard = Arc::new(value);
    }
}

impl<T: fmt::Debug> fmt::Debug for Live<T> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        self.current().fmt(f)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_reader_keeps_its_value_and_later_readers_see_the_replacement() {
        let live = Live::new(1);
        let before = live.current();
        live.replace(2);
        assert_eq!((*before, *live.current()), (1, 2));
    }
}
