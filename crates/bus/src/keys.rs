//! The key space: every key expression the crosswalk services put, subscribe to, query
//! or declare a token on, under one prefix (default `crosswalk/v1`).
//!
//! The strings are written here once, so the controller, the simulator and an
//! integrator's tools built on this crate cannot disagree on them. Under the prefix:
//!
//! | key | what |
//! | --- | --- |
//! | `vehicle/<id>/perception` | a vehicle's `Perception` (a delete: it signs off) |
//! | `vehicle/<id>/command` | its `AccelerationCommand` |
//! | `vehicle/<id>/mode` | its `ModeChange` |
//! | `vehicle/<id>/status` | queryable: its `VehicleStatus` |
//! | `batch/<source>/perception` | a fleet gateway's `PerceptionBatch` (a delete: it signs off) |
//! | `batch/<source>/command` | the `CommandBatch` answering it |
//! | `controller/<instance>` | liveliness token of a controller instance |
//! | `controller/<instance>/ping`, `/pong` | a payload echoed untouched: the raw round trip |
//! | `controller/<instance>/info` | queryable: the instance's version, clock and parameters |
//! | `config/rules/<STATE>`, `config/params` | an operator's change, for the other instances |
//!
//! Where a method takes a vehicle id or a source, a key-expression chunk pattern (`*`,
//! `shard-a-$*`) gives the matching selector instead of one key.

use crosswalk_proto::MAX_VEHICLE_ID_BYTES;

/// The prefix every deployment uses unless told otherwise.
pub const DEFAULT_PREFIX: &str = "crosswalk/v1";

/// A prefix that is not a key expression of literal chunks.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0:?} is not a key expression of literal chunks (like crosswalk/v1)")]
pub struct BadPrefix(pub String);

/// The keys under one validated prefix.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct KeySpace {
    prefix: String,
}

impl Default for KeySpace {
    fn default() -> Self {
        KeySpace {
            prefix: DEFAULT_PREFIX.to_owned(),
        }
    }
}

/// Characters a key-expression chunk may not hold literally (Zenoh reserves them).
fn bad_chunk_char(c: char) -> bool {
    matches!(c, '/' | '#' | '?' | '[' | ']') || c.is_whitespace() || c.is_control()
}

/// Whether `text` is one key-expression chunk without wildcards: what an instance id or
/// a batch source may be.
pub fn is_literal_chunk(text: &str) -> bool {
    !text.is_empty() && !text.chars().any(bad_chunk_char) && !text.contains(['*', '$'])
}

/// Whether `id` can name a vehicle: what a vehicle's own key would have as its id chunk,
/// within [`MAX_VEHICLE_ID_BYTES`].
pub fn is_vehicle_id(id: &str) -> bool {
    !id.is_empty() && id.len() <= MAX_VEHICLE_ID_BYTES && !id.contains(['/', '*', '$', '?', '#'])
}

/// Whether `filter` is one key-expression chunk that selects vehicle ids: `*`, an id, or
/// a pattern with `$*` (`shard-a-$*`), so that a fleet shards across instances.
pub fn is_vehicle_filter(filter: &str) -> bool {
    !filter.is_empty()
        && !filter.chars().any(bad_chunk_char)
        && !filter.contains("**")
        && (filter == "*" || !filter.replace("$*", "").contains(['*', '$']))
}

impl KeySpace {
    /// The keys under `prefix`, which must be literal chunks separated by `/`.
    pub fn new(prefix: impl Into<String>) -> Result<KeySpace, BadPrefix> {
        let prefix = prefix.into();
        let literal = !prefix.is_empty()
            && prefix.split('/').all(|chunk| {
                !chunk.is_empty()
                    && !chunk.contains(['*', '$'])
                    && !chunk.chars().any(bad_chunk_char)
            });
        if literal {
            Ok(KeySpace { prefix })
        } else {
            Err(BadPrefix(prefix))
        }
    }

    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    fn vehicle_key(&self, vehicle: &str, leaf: &str) -> String {
        format!("{}/vehicle/{vehicle}/{leaf}", self.prefix)
    }

    pub fn perception(&self, vehicle: &str) -> String {
        self.vehicle_key(vehicle, "perception")
    }

    pub fn command(&self, vehicle: &str) -> String {
        self.vehicle_key(vehicle, "command")
    }

    pub fn mode(&self, vehicle: &str) -> String {
        self.vehicle_key(vehicle, "mode")
    }

    pub fn status(&self, vehicle: &str) -> String {
        self.vehicle_key(vehicle, "status")
    }

    pub fn batch_perception(&self, source: &str) -> String {
        format!("{}/batch/{source}/perception", self.prefix)
    }

    pub fn batch_command(&self, source: &str) -> String {
        format!("{}/batch/{source}/command", self.prefix)
    }

    /// The liveliness token of a controller instance.
    pub fn controller(&self, instance: &str) -> String {
        format!("{}/controller/{instance}", self.prefix)
    }

    /// Every controller instance's liveliness token.
    pub fn controllers(&self) -> String {
        self.controller("*")
    }

    pub fn ping(&self, instance: &str) -> String {
        format!("{}/ping", self.controller(instance))
    }

    pub fn pong(&self, instance: &str) -> String {
        format!("{}/pong", self.controller(instance))
    }

    pub fn info(&self, instance: &str) -> String {
        format!("{}/info", self.controller(instance))
    }

    /// Where an operator's change to one state's rule is shared (`state`: its code).
    pub fn config_rule(&self, state: &str) -> String {
        format!("{}/config/rules/{state}", self.prefix)
    }

    /// Where an operator's change to the parameters is shared.
    pub fn config_params(&self) -> String {
        format!("{}/config/params", self.prefix)
    }

    /// Every shared configuration change.
    pub fn config_changes(&self) -> String {
        format!("{}/config/**", self.prefix)
    }

    /// The vehicle id in any `vehicle/<id>/...` key of this prefix.
    pub fn vehicle_of<'k>(&self, key: &'k str) -> Option<&'k str> {
        self.chunk_after(key, "/vehicle/")
    }

    /// The source id in any `batch/<source>/...` key of this prefix.
    pub fn batch_source_of<'k>(&self, key: &'k str) -> Option<&'k str> {
        self.chunk_after(key, "/batch/")
    }

    fn chunk_after<'k>(&self, key: &'k str, section: &str) -> Option<&'k str> {
        let rest = key.strip_prefix(&self.prefix)?.strip_prefix(section)?;
        let (id, _) = rest.split_once('/')?;
        (!id.is_empty()).then_some(id)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_prefix_gives_the_documented_keys() {
        let keys = KeySpace::default();
        assert_eq!(keys.perception("v7"), "crosswalk/v1/vehicle/v7/perception");
        assert_eq!(keys.command("v7"), "crosswalk/v1/vehicle/v7/command");
        assert_eq!(keys.mode("v7"), "crosswalk/v1/vehicle/v7/mode");
        assert_eq!(keys.status("*"), "crosswalk/v1/vehicle/*/status");
        assert_eq!(
            keys.batch_perception("gw"),
            "crosswalk/v1/batch/gw/perception"
        );
        assert_eq!(keys.batch_command("gw"), "crosswalk/v1/batch/gw/command");
        assert_eq!(keys.controllers(), "crosswalk/v1/controller/*");
        assert_eq!(keys.ping("c1"), "crosswalk/v1/controller/c1/ping");
        assert_eq!(keys.pong("c1"), "crosswalk/v1/controller/c1/pong");
        assert_eq!(keys.info("c1"), "crosswalk/v1/controller/c1/info");
        assert_eq!(keys.config_rule("CA"), "crosswalk/v1/config/rules/CA");
        assert_eq!(keys.config_params(), "crosswalk/v1/config/params");
        assert_eq!(keys.config_changes(), "crosswalk/v1/config/**");
    }

    #[test]
    fn ids_are_read_back_from_keys_of_the_same_prefix_only() {
        let keys = KeySpace::new("fleet/a").unwrap();
        assert_eq!(keys.vehicle_of(&keys.command("car-1")), Some("car-1"));
        assert_eq!(keys.vehicle_of(&keys.perception("car-1")), Some("car-1"));
        assert_eq!(keys.batch_source_of(&keys.batch_command("gw")), Some("gw"));
        assert_eq!(keys.vehicle_of("crosswalk/v1/vehicle/car-1/command"), None);
        assert_eq!(keys.vehicle_of("fleet/a/vehicle//command"), None);
        assert_eq!(keys.vehicle_of("fleet/a/batch/gw/command"), None);
    }

    #[test]
    fn a_prefix_is_literal_chunks() {
        for bad in [
            "", "a//b", "/a", "a/", "a/*", "a/$*", "a b", "a?b", "a#b", "a[b]",
        ] {
            assert_eq!(
                KeySpace::new(bad),
                Err(BadPrefix(bad.to_owned())),
                "{bad:?}"
            );
        }
        assert!(KeySpace::new("crosswalk/v1").is_ok());
    }

    #[test]
    fn vehicle_ids_filters_and_literal_chunks() {
        assert!(is_vehicle_id("car-1"));
        assert!(is_vehicle_id(&"x".repeat(MAX_VEHICLE_ID_BYTES)));
        assert!(!is_vehicle_id(&"x".repeat(MAX_VEHICLE_ID_BYTES + 1)));
        for bad in ["", "a/b", "a*", "$*", "a?b", "a#b"] {
            assert!(!is_vehicle_id(bad), "{bad:?}");
        }
        for good in ["*", "car-1", "shard-a-$*"] {
            assert!(is_vehicle_filter(good), "{good:?}");
        }
        for bad in ["", "**", "a/b", "a*", "a b"] {
            assert!(!is_vehicle_filter(bad), "{bad:?}");
        }
        assert!(is_literal_chunk("host-42"));
        for bad in ["", "a b", "a*", "a$", "a/b"] {
            assert!(!is_literal_chunk(bad), "{bad:?}");
        }
    }
}
