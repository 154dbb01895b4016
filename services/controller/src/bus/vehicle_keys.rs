//! The keys the controller declares for each vehicle on its own keys.

use std::collections::HashMap;
use std::sync::{Mutex, MutexGuard};

use zenoh::key_expr::KeyExpr;
use zenoh::pubsub::Publisher;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::{Session, Wait};

use crate::config::ServiceConfig;

/// What the controller declares for each vehicle it serves: the publisher of its
/// commands, and its perception key.
///
/// Zenoh 1.10.2, peer to peer: an arriving sample is routed through the receiving
/// session's own resource for its key. A key the *sender* declared exists only in the
/// sender's session (declarations of key expressions are not sent to peers:
/// eclipse-zenoh/zenoh#2077), so without a resource of its own for
/// `<prefix>/vehicle/<id>/perception` the controller has no route cached for it and
/// matches every sample against every key under `<prefix>/vehicle` (each vehicle brings
/// several: command, mode, the mode publisher's cache and token), once per routing
/// table: per sample that grows with the fleet, in all the fleet grows as its square.
/// Declaring that key here, where it is received, gives it a resource whose route is
/// computed once and kept (until a declaration changes the routes). The command
/// publisher is declared on a declared key for the same reason on the sending side: a
/// put on a bare key resolves its route every time.
pub(super) struct VehicleKeys {
    command: Publisher<'static>,
    /// Held only to keep the key declared: dropping it undeclares it.
    _perception: Option<KeyExpr<'static>>,
}

pub(super) struct CommandPublishers {
    shards: Vec<Mutex<HashMap<String, VehicleKeys>>>,
}

const PUBLISHER_SHARDS: usize = 16;

impl CommandPublishers {
    pub(super) fn new() -> CommandPublishers {
        CommandPublishers {
            shards: (0..PUBLISHER_SHARDS)
                .map(|_| Mutex::new(HashMap::new()))
                .collect(),
        }
    }

    fn shard(&self, vehicle_id: &str) -> MutexGuard<'_, HashMap<String, VehicleKeys>> {
        use std::hash::{Hash, Hasher};
        let mut hasher = std::collections::hash_map::DefaultHasher::new();
        vehicle_id.hash(&mut hasher);
        let shard = &self.shards[(hasher.finish() as usize) % PUBLISHER_SHARDS];
        match shard.lock() {
            Ok(guard) => guard,
            Err(poisoned) => poisoned.into_inner(),
        }
    }

    /// Declares `vehicle_id`'s keys if they are not yet; returns whether it did.
    pub(super) fn declare(
        &self,
        session: &Session,
        config: &ServiceConfig,
        vehicle_id: &str,
    ) -> Result<bool, zenoh::Error> {
        let mut shard = self.shard(vehicle_id);
        if shard.contains_key(vehicle_id) {
            return Ok(false);
        }
        shard.insert(
            vehicle_id.to_owned(),
            declare_keys(session, config, vehicle_id)?,
        );
        Ok(true)
    }

    /// Puts `payload` on `vehicle_id`'s command key, declaring its keys the first
    /// time; returns whether it did.
    pub(super) fn put(
        &self,
        session: &Session,
        config: &ServiceConfig,
        vehicle_id: &str,
        payload: Vec<u8>,
    ) -> Result<bool, zenoh::Error> {
        let mut shard = self.shard(vehicle_id);
        let mut declared = false;
        if !shard.contains_key(vehicle_id) {
            shard.insert(
                vehicle_id.to_owned(),
                declare_keys(session, config, vehicle_id)?,
            );
            declared = true;
        }
        match shard.get(vehicle_id) {
            Some(keys) => keys.command.put(payload).wait().map(|()| declared),
            None => Ok(declared),
        }
    }

    pub(super) fn contains(&self, vehicle_id: &str) -> bool {
        self.shard(vehicle_id).contains_key(vehicle_id)
    }

    pub(super) fn forget(&self, vehicle_id: &str) {
        // Dropping a publisher or a declared key expression undeclares it.
        self.shard(vehicle_id).remove(vehicle_id);
    }
}

fn declare_keys(
    session: &Session,
    config: &ServiceConfig,
    vehicle_id: &str,
) -> Result<VehicleKeys, zenoh::Error> {
    let key = session
        .declare_keyexpr(config.keys.command(vehicle_id))
        .wait()?;
    let command = session
        .declare_publisher(key)
        .priority(Priority::RealTime)
        .congestion_control(CongestionControl::Drop)
        .wait()?;
    // Only speed is at stake: a vehicle whose perception key cannot be declared is
    // still served, through the subscriber's wildcard.
    let perception = session
        .declare_keyexpr(config.keys.perception(vehicle_id))
        .wait()
        .map_err(|err| {
            tracing::debug!(vehicle = %vehicle_id, error = %err, "perception key not declared");
        })
        .ok();
    Ok(VehicleKeys {
        command,
        _perception: perception,
    })
}
