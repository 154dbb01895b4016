//! The router's access control, made from a fleet registry: who may put, subscribe to,
//! query and be told what on the bus.
//!
//! A registry (TOML) lists every identity the router lets in, by role:
//!
//! | role | may put | receives |
//! | --- | --- | --- |
//! | `controller` | commands, mode changes, pongs, shared configuration; answers status and info queries | everything under the prefix |
//! | `monitor` | nothing | everything under the prefix |
//! | `gateway` | batches (`batch/<source>/perception`, the source its name or starting with one of its `vehicle_prefixes`), and the perceptions of the vehicles whose ids start with one of its prefixes | its batches' answers, and those vehicles' commands, mode changes and status |
//! | `vehicle` | its own perception (`vehicle/<id>/perception`) | its own commands, mode changes and status |
//!
//! Gateways and vehicles may also ping a controller, ask for its info and watch the
//! controllers' liveliness; everyone is told what the services declare (subscribers,
//! queryables, tokens): declarations are how a publisher learns someone listens, and say
//! nothing of the data. Each identity is a Zenoh user (user/password authentication);
//! the router refuses a session without one, and `default_permission: deny` refuses an
//! identity everything its role does not grant.
//!
//! Zenoh's rules cannot name the subject they are checked for, so each gateway and
//! vehicle has rules of its own; the rules every gateway and vehicle shares, and the
//! controllers' and monitors', are written once. A declaration or message is allowed
//! when its key expression is included in a rule's: a vehicle that subscribes to
//! `vehicle/*/command` is refused, not given every vehicle's commands.
//!
//! ```toml
//! prefix = "crosswalk/v1"
//!
//! [router]
//! listen = ["tcp/[::]:7447"]
//! users_file = "/run/secrets/zenoh-users"
//!
//! [[controller]]
//! name = "controller"
//!
//! [[gateway]]
//! name = "depot-3"
//! vehicle_prefixes = ["depot-3-"]
//!
//! [[vehicle]]
//! id = "car-17"
//! ```

use std::collections::BTreeMap;
use std::fmt::Write as _;

use serde::{Deserialize, Serialize};
use serde_json::{json, Value};

use crate::keys::{is_literal_chunk, KeySpace, DEFAULT_PREFIX};
use crosswalk_proto::MAX_VEHICLE_ID_BYTES;

/// Zenoh's default cap on a router's sessions: a registry with more identities raises it.
const ZENOH_DEFAULT_MAX_SESSIONS: usize = 1000;

/// A fleet registry as read from its file, and checked: only [`Registry::parse`] makes one.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Registry {
    #[serde(default = "default_prefix")]
    prefix: String,
    router: RouterSection,
    #[serde(default)]
    controller: Vec<Named>,
    #[serde(default)]
    monitor: Vec<Named>,
    #[serde(default)]
    gateway: Vec<Gateway>,
    #[serde(default)]
    vehicle: Vec<Vehicle>,
}

fn default_prefix() -> String {
    DEFAULT_PREFIX.to_owned()
}

/// What the router listens on and where its password dictionary is.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RouterSection {
    listen: Vec<String>,
    users_file: String,
    /// The router's certificate, for `tls/...` endpoints.
    tls: Option<RouterTls>,
}

/// Zenoh's `transport.link.tls` for the router's listeners (files on the router's host).
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RouterTls {
    listen_certificate: String,
    listen_private_key: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    root_ca_certificate: Option<String>,
}

/// A controller or a monitor: a user name.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Named {
    name: String,
}

/// A source of batches that may also speak for the vehicles under its id prefixes.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Gateway {
    name: String,
    #[serde(default)]
    vehicle_prefixes: Vec<String>,
}

impl Gateway {
    /// The gateway's user name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Whether `vehicle_id` is one of the gateway's vehicles (starts with one of its
    /// prefixes): the only vehicles its batches may carry. The router cannot see inside a
    /// batch, so the controller checks this for each perception in it.
    pub fn speaks_for(&self, vehicle_id: &str) -> bool {
        self.vehicle_prefixes
            .iter()
            .any(|prefix| vehicle_id.starts_with(prefix.as_str()))
    }
}

/// One vehicle on its own keys; its id is its user name.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Vehicle {
    id: String,
}

/// A registry that cannot be used; the message names the entry.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RegistryError {
    #[error("fleet registry: {0}")]
    Toml(String),
    #[error("fleet registry: {0}")]
    Invalid(String),
}

impl Registry {
    /// Parses and checks a registry.
    pub fn parse(text: &str) -> Result<Registry, RegistryError> {
        let registry: Registry =
            toml::from_str(text).map_err(|e| RegistryError::Toml(e.to_string()))?;
        registry.check()?;
        Ok(registry)
    }

    /// Every identity's user name, in the registry's order by role.
    pub fn user_names(&self) -> impl Iterator<Item = &str> {
        self.controller
            .iter()
            .chain(&self.monitor)
            .map(|c| c.name.as_str())
            .chain(self.gateway.iter().map(|g| g.name.as_str()))
            .chain(self.vehicle.iter().map(|v| v.id.as_str()))
    }

    fn check(&self) -> Result<(), RegistryError> {
        let invalid = |message: String| Err(RegistryError::Invalid(message));
        if KeySpace::new(self.prefix.clone()).is_err() {
            return invalid(format!(
                "prefix {:?} is not literal key chunks (like crosswalk/v1)",
                self.prefix
            ));
        }
        if self.router.listen.is_empty() {
            return invalid("router.listen names no endpoint".to_owned());
        }
        if self.router.users_file.is_empty() {
            return invalid("router.users_file is empty".to_owned());
        }
        let tls_endpoint = self.router.listen.iter().any(|e| e.starts_with("tls/"));
        if tls_endpoint != self.router.tls.is_some() {
            return invalid(
                "router: a tls/ endpoint in listen needs [router.tls] with the router's certificate, and [router.tls] a tls/ endpoint"
                    .to_owned(),
            );
        }
        if self.controller.is_empty() {
            return invalid("no [[controller]]: nothing would command the vehicles".to_owned());
        }
        let mut seen: BTreeMap<&str, &str> = BTreeMap::new();
        let roles = self
            .controller
            .iter()
            .map(|c| ("controller", c.name.as_str()))
            .chain(self.monitor.iter().map(|m| ("monitor", m.name.as_str())))
            .chain(self.gateway.iter().map(|g| ("gateway", g.name.as_str())))
            .chain(self.vehicle.iter().map(|v| ("vehicle", v.id.as_str())));
        for (role, name) in roles {
            // A user name goes into `user:password` lines and, for gateways and
            // vehicles, into a key chunk.
            let usable =
                is_literal_chunk(name) && !name.contains(':') && name.len() <= MAX_VEHICLE_ID_BYTES;
            if !usable {
                return invalid(format!(
                    "{role} {name:?}: a name is 1 to {MAX_VEHICLE_ID_BYTES} bytes of one key chunk, without * $ : # ? [ ] / or spaces"
                ));
            }
            if let Some(other) = seen.insert(name, role) {
                return invalid(format!(
                    "{role} {name:?}: the name is taken by a {other}; each identity needs its own"
                ));
            }
        }
        let mut prefixes: Vec<(&str, &str)> = Vec::new();
        for gateway in &self.gateway {
            for prefix in &gateway.vehicle_prefixes {
                if !is_literal_chunk(prefix) || prefix.contains(':') {
                    return invalid(format!(
                        "gateway {:?}: vehicle prefix {prefix:?} is not the start of a key chunk (no * $ : # ? [ ] / or spaces)",
                        gateway.name
                    ));
                }
                if let Some((taken, other)) = prefixes
                    .iter()
                    .find(|(p, _)| p.starts_with(prefix.as_str()) || prefix.starts_with(p))
                {
                    return invalid(format!(
                        "gateway {:?}: vehicle prefix {prefix:?} overlaps {taken:?} of gateway {other:?}: a vehicle id would belong to both",
                        gateway.name
                    ));
                }
                prefixes.push((prefix, &gateway.name));
            }
        }
        for vehicle in &self.vehicle {
            if let Some((prefix, gateway)) =
                prefixes.iter().find(|(p, _)| vehicle.id.starts_with(p))
            {
                return invalid(format!(
                    "vehicle {:?}: its id starts with {prefix:?}, which gateway {gateway:?} speaks for",
                    vehicle.id
                ));
            }
        }
        Ok(())
    }

    /// The key prefix the registry's rules are under.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// The gateway that may put batches from `source` (`batch/<source>/perception`): the
    /// one named `source`, else the one with a vehicle prefix `source` starts with.
    /// `None`: no identity may, so the router lets no such batch through.
    pub fn batch_gateway(&self, source: &str) -> Option<&Gateway> {
        self.gateway
            .iter()
            .find(|g| g.name == source)
            .or_else(|| self.gateway.iter().find(|g| g.speaks_for(source)))
    }

    /// The number of identities.
    pub fn identities(&self) -> usize {
        self.user_names().count()
    }

    /// The router's whole configuration (JSON5: comments, then JSON).
    pub fn router_config(&self, registry_path: &str) -> String {
        let keys = KeySpace::new(self.prefix.clone()).expect("checked by parse");
        let acl = AclBuilder::new(&keys).build(self);
        let mut transport = json!({
            "auth": { "usrpwd": { "dictionary_file": self.router.users_file } },
            // A batch's answers (priority interactive-high, dropped on congestion) come
            // as back-to-back 32 KiB messages; the services deepen the same queue.
            "link": { "tx": { "queue": { "size": { "interactive_high": 16 } } } },
        });
        if let Some(tls) = &self.router.tls {
            transport["link"]["tls"] = serde_json::to_value(tls).expect("strings");
        }
        let identities = self.identities();
        if identities > ZENOH_DEFAULT_MAX_SESSIONS / 2 {
            // Controller shards share their identity and every identity may reconnect
            // while its old session lingers: room for two sessions each.
            transport["unicast"] = json!({ "max_sessions": 2 * identities });
        }
        let config = RouterConfig {
            mode: "router",
            listen: Endpoints {
                endpoints: &self.router.listen,
            },
            scouting: json!({ "multicast": { "enabled": false } }),
            transport,
            access_control: acl,
        };
        let mut text = String::new();
        let _ = writeln!(
            text,
            "// The Zenoh router of a crosswalk deployment (zenohd 1.10.2), made by\n\
             //   crosswalk-controller acl --fleet {registry_path}\n\
             // from the fleet registry. Do not edit it: edit the registry and make it again.\n\
             // {identities} identities; each authenticates with user/password (the dictionary\n\
             // is a secret, one `user:password` a line, never committed) and may do only what\n\
             // its role grants (default_permission: deny). See docs/service.md, \"Trust\"."
        );
        text.push_str(&serde_json::to_string_pretty(&config).expect("a JSON value"));
        text.push('\n');
        text
    }
}

/// Zenoh's names for the messages a rule covers.
const PUT: [&str; 2] = ["put", "delete"];
const LISTEN: [&str; 4] = [
    "declare_subscriber",
    "query",
    "liveliness_query",
    "declare_liveliness_subscriber",
];
const DECLARATIONS: [&str; 3] = [
    "declare_subscriber",
    "declare_queryable",
    "declare_liveliness_subscriber",
];

struct AclBuilder<'k> {
    keys: &'k KeySpace,
    rules: Vec<Rule>,
    subjects: Vec<Subject>,
    policies: Vec<Policy>,
}

// Zenoh's configuration, in the order a reader looks for things.
#[derive(Serialize)]
struct RouterConfig<'r> {
    mode: &'static str,
    listen: Endpoints<'r>,
    scouting: Value,
    transport: Value,
    access_control: Acl,
}

#[derive(Serialize)]
struct Endpoints<'r> {
    endpoints: &'r [String],
}

#[derive(Serialize)]
struct Acl {
    enabled: bool,
    default_permission: &'static str,
    rules: Vec<Rule>,
    subjects: Vec<Subject>,
    policies: Vec<Policy>,
}

#[derive(Serialize)]
struct Rule {
    id: String,
    messages: Vec<String>,
    flows: Vec<String>,
    permission: &'static str,
    key_exprs: Vec<String>,
}

#[derive(Serialize)]
struct Subject {
    id: String,
    usernames: Vec<String>,
}

#[derive(Serialize)]
struct Policy {
    id: String,
    rules: Vec<String>,
    subjects: Vec<String>,
}

impl<'k> AclBuilder<'k> {
    fn new(keys: &'k KeySpace) -> Self {
        AclBuilder {
            keys,
            rules: Vec::new(),
            subjects: Vec::new(),
            policies: Vec::new(),
        }
    }

    fn rule(&mut self, id: &str, flow: &str, messages: &[&str], key_exprs: &[String]) -> String {
        self.rules.push(Rule {
            id: id.to_owned(),
            messages: messages.iter().map(|m| (*m).to_owned()).collect(),
            flows: vec![flow.to_owned()],
            permission: "allow",
            key_exprs: key_exprs.to_vec(),
        });
        id.to_owned()
    }

    fn policy(&mut self, id: &str, users: &[&str], rules: &[String]) {
        if users.is_empty() {
            return;
        }
        self.subjects.push(Subject {
            id: id.to_owned(),
            usernames: users.iter().map(|u| (*u).to_owned()).collect(),
        });
        self.policies.push(Policy {
            id: id.to_owned(),
            rules: rules.to_vec(),
            subjects: vec![id.to_owned()],
        });
    }

    /// The keys of the vehicles `chunk` selects (an id, or a prefix with `$*`).
    fn vehicle_keys(&self, chunk: &str) -> VehicleKeys {
        let k = self.keys;
        let mode = k.mode(chunk);
        VehicleKeys {
            perception: k.perception(chunk),
            command: k.command(chunk),
            status: k.status(chunk),
            mode_cache: format!("{mode}/@adv/**"),
            mode_subscriber: format!("{mode}/@adv/sub/**"),
            mode,
        }
    }

    fn build(mut self, registry: &Registry) -> Acl {
        let k = self.keys;
        let prefix = k.prefix();
        let all = vec![format!("{prefix}/**"), format!("{prefix}/**/@adv/**")];

        // Declarations reach everyone: a publisher learns from them that someone listens
        // (and sends nothing where no one does), and they carry no data.
        let told = self.rule("told-declarations", "egress", &DECLARATIONS, &all);
        let told_tokens = self.rule("told-tokens", "egress", &["liveliness_token"], &all);

        // Controllers and monitors: sent everything, may listen anywhere.
        let deliver = self.rule(
            "deliver-all",
            "egress",
            &["put", "delete", "query", "reply"],
            &all,
        );
        let listen = self.rule("listen-all", "ingress", &LISTEN, &all);
        // zenoh-ext's advanced publishers: the cached mode and configuration topics.
        let mode_cache = format!("{}/@adv/**", k.mode("*"));
        let config_cache = format!("{}/@adv/**", k.config_changes());
        let controller_put = self.rule(
            "controller-put",
            "ingress",
            &PUT,
            &[
                k.command("*"),
                k.batch_command("*"),
                k.mode("*"),
                mode_cache.clone(),
                k.pong("*"),
                k.config_changes(),
                config_cache.clone(),
            ],
        );
        let controller_serve = self.rule(
            "controller-serve",
            "ingress",
            &["declare_queryable", "reply"],
            &[
                k.status("*"),
                k.info("*"),
                mode_cache.clone(),
                config_cache.clone(),
            ],
        );
        let controller_tokens = self.rule(
            "controller-liveliness",
            "ingress",
            &["liveliness_token"],
            &[k.controllers(), mode_cache.clone(), config_cache.clone()],
        );
        // A perception bridge may ask a controller what it is and measure the round trip.
        let ask = self.rule(
            "ask-controllers",
            "ingress",
            &[
                "put",
                "declare_subscriber",
                "query",
                "liveliness_query",
                "declare_liveliness_subscriber",
            ],
            &[k.ping("*"), k.pong("*"), k.info("*"), k.controllers()],
        );
        let answered = self.rule(
            "answered-by-controllers",
            "egress",
            &["put", "reply"],
            &[k.pong("*"), k.info("*")],
        );

        let controllers: Vec<&str> = registry
            .controller
            .iter()
            .map(|c| c.name.as_str())
            .collect();
        self.policy(
            "controllers",
            &controllers,
            &[
                told.clone(),
                told_tokens.clone(),
                deliver.clone(),
                listen.clone(),
                controller_put,
                controller_serve,
                controller_tokens,
            ],
        );
        let monitors: Vec<&str> = registry.monitor.iter().map(|m| m.name.as_str()).collect();
        self.policy(
            "monitors",
            &monitors,
            &[told.clone(), told_tokens.clone(), deliver, listen],
        );

        let shared = [told, told_tokens, ask, answered];
        for gateway in &registry.gateway {
            let name = &gateway.name;
            let mut rules = shared.to_vec();
            // Its batches go by its name, or by a name under one of its prefixes (the
            // simulator names each run's).
            let sources: Vec<String> = std::iter::once(name.clone())
                .chain(gateway.vehicle_prefixes.iter().map(|p| format!("{p}$*")))
                .collect();
            let batch_perceptions: Vec<String> =
                sources.iter().map(|s| k.batch_perception(s)).collect();
            let batch_commands: Vec<String> = sources.iter().map(|s| k.batch_command(s)).collect();
            rules.push(self.rule(
                &format!("gateway-{name}-batch-put"),
                "ingress",
                &PUT,
                &batch_perceptions,
            ));
            rules.push(self.rule(
                &format!("gateway-{name}-batch-listen"),
                "ingress",
                &LISTEN,
                &batch_commands,
            ));
            rules.push(self.rule(
                &format!("gateway-{name}-batch-told"),
                "egress",
                &PUT,
                &batch_commands,
            ));
            for (i, vehicle_prefix) in gateway.vehicle_prefixes.iter().enumerate() {
                let keys = self.vehicle_keys(&format!("{vehicle_prefix}$*"));
                rules.extend(self.vehicle_rules(&format!("gateway-{name}-{i}"), &keys));
            }
            self.policy(&format!("gateway-{name}"), &[name.as_str()], &rules);
        }
        for vehicle in &registry.vehicle {
            let id = &vehicle.id;
            let keys = self.vehicle_keys(id);
            let mut rules = shared.to_vec();
            rules.extend(self.vehicle_rules(&format!("vehicle-{id}"), &keys));
            self.policy(&format!("vehicle-{id}"), &[id.as_str()], &rules);
        }
        Acl {
            enabled: true,
            default_permission: "deny",
            rules: self.rules,
            subjects: self.subjects,
            policies: self.policies,
        }
    }

    /// What a vehicle (or a gateway for the vehicles under a prefix) may do on its own
    /// keys: put its perception; listen for its commands, mode changes and status; be
    /// told them.
    fn vehicle_rules(&mut self, id: &str, keys: &VehicleKeys) -> Vec<String> {
        vec![
            self.rule(
                &format!("{id}-put"),
                "ingress",
                &PUT,
                std::slice::from_ref(&keys.perception),
            ),
            self.rule(
                &format!("{id}-listen"),
                "ingress",
                &LISTEN,
                &[
                    keys.command.clone(),
                    keys.mode.clone(),
                    keys.mode_cache.clone(),
                    keys.status.clone(),
                ],
            ),
            self.rule(
                &format!("{id}-subscribed"),
                "ingress",
                &["liveliness_token"],
                std::slice::from_ref(&keys.mode_subscriber),
            ),
            self.rule(
                &format!("{id}-told"),
                "egress",
                &["put", "delete", "reply"],
                &[
                    keys.command.clone(),
                    keys.mode.clone(),
                    keys.mode_cache.clone(),
                    keys.status.clone(),
                ],
            ),
        ]
    }
}

struct VehicleKeys {
    perception: String,
    command: String,
    mode: String,
    mode_cache: String,
    mode_subscriber: String,
    status: String,
}

#[cfg(test)]
mod tests {
    use super::*;
    use zenoh::key_expr::KeyExpr;

    const FLEET: &str = r#"
        [router]
        listen = ["tcp/[::]:7447"]
        users_file = "/run/secrets/zenoh-users"

        [[controller]]
        name = "controller"

        [[monitor]]
        name = "monitor"

        [[gateway]]
        name = "depot"
        vehicle_prefixes = ["d-"]

        [[vehicle]]
        id = "car-1"

        [[vehicle]]
        id = "car-2"
    "#;

    fn config(text: &str) -> Value {
        let registry = Registry::parse(text).unwrap_or_else(|e| panic!("{e}"));
        let json5 = registry.router_config("fleet.toml");
        // What zenohd will read: it must load as a Zenoh configuration.
        zenoh::Config::from_json5(&json5).unwrap_or_else(|e| panic!("{e}\n{json5}"));
        let json = json5
            .lines()
            .filter(|l| !l.starts_with("//"))
            .collect::<Vec<_>>()
            .join("\n");
        serde_json::from_str(&json).unwrap()
    }

    /// Zenoh's decision for a message of `user`'s on `key` under the default prefix
    /// (default deny; allowed when a rule of the user's policy with that flow and
    /// message has a key expression including it).
    fn allowed(acl: &Value, user: &str, flow: &str, message: &str, key: &str) -> bool {
        let key = KeyExpr::try_from(format!("crosswalk/v1/{key}")).unwrap();
        let subjects: Vec<&str> = acl["subjects"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|s| s["usernames"].as_array().unwrap().iter().any(|u| u == user))
            .map(|s| s["id"].as_str().unwrap())
            .collect();
        let rule_ids: Vec<&str> = acl["policies"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|p| {
                p["subjects"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .any(|s| subjects.contains(&s.as_str().unwrap()))
            })
            .flat_map(|p| p["rules"].as_array().unwrap().iter())
            .map(|r| r.as_str().unwrap())
            .collect();
        acl["rules"].as_array().unwrap().iter().any(|rule| {
            rule_ids.contains(&rule["id"].as_str().unwrap())
                && rule["flows"].as_array().unwrap().iter().any(|f| f == flow)
                && rule["messages"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .any(|m| m == message)
                && rule["key_exprs"].as_array().unwrap().iter().any(|k| {
                    KeyExpr::try_from(k.as_str().unwrap())
                        .unwrap()
                        .includes(&key)
                })
        })
    }

    #[test]
    fn a_vehicle_puts_and_hears_only_its_own_keys() {
        let config = config(FLEET);
        let acl = &config["access_control"];
        assert_eq!(acl["default_permission"], "deny");
        let may = |user, flow, message, key| allowed(acl, user, flow, message, key);
        assert!(may("car-1", "ingress", "put", "vehicle/car-1/perception"));
        assert!(!may("car-1", "ingress", "put", "vehicle/car-2/perception"));
        assert!(!may("car-1", "ingress", "put", "vehicle/car-1/command"));
        assert!(!may("car-1", "ingress", "put", "batch/car-1/perception"));
        assert!(may(
            "car-1",
            "ingress",
            "declare_subscriber",
            "vehicle/car-1/command"
        ));
        assert!(!may(
            "car-1",
            "ingress",
            "declare_subscriber",
            "vehicle/car-2/command"
        ));
        // Included, not intersecting: a wildcard subscription is refused.
        assert!(!may(
            "car-1",
            "ingress",
            "declare_subscriber",
            "vehicle/*/command"
        ));
        assert!(!may(
            "car-1",
            "ingress",
            "declare_subscriber",
            "vehicle/car-2/perception"
        ));
        assert!(may("car-1", "egress", "put", "vehicle/car-1/command"));
        assert!(!may("car-1", "egress", "put", "vehicle/car-2/command"));
        assert!(!may("car-1", "egress", "put", "vehicle/car-2/mode"));
        assert!(!may("car-1", "egress", "put", "vehicle/car-2/perception"));
        assert!(may("car-1", "egress", "reply", "vehicle/car-1/status"));
        assert!(!may("car-1", "egress", "reply", "vehicle/car-2/status"));
        // What every client needs of the controllers.
        assert!(may("car-1", "ingress", "put", "controller/shard-a/ping"));
        assert!(may("car-1", "ingress", "liveliness_query", "controller/*"));
        assert!(may(
            "car-1",
            "egress",
            "declare_subscriber",
            "vehicle/*/perception"
        ));
        assert!(!may("car-1", "ingress", "put", "config/params"));
    }

    #[test]
    fn a_gateway_speaks_for_the_vehicles_under_its_prefixes_and_no_other() {
        let config = config(FLEET);
        let acl = &config["access_control"];
        let may = |user, flow, message, key| allowed(acl, user, flow, message, key);
        assert!(may(
            "depot",
            "ingress",
            "put",
            "vehicle/d-live-1f-2a-7/perception"
        ));
        assert!(may("depot", "ingress", "put", "batch/depot/perception"));
        assert!(may(
            "depot",
            "ingress",
            "put",
            "batch/d-live-1f-2a-/perception"
        ));
        assert!(may(
            "depot",
            "ingress",
            "declare_subscriber",
            "vehicle/d-live-1f-2a-$*/command"
        ));
        assert!(may(
            "depot",
            "egress",
            "put",
            "vehicle/d-live-1f-2a-7/command"
        ));
        assert!(may("depot", "egress", "put", "batch/depot/command"));
        assert!(!may("depot", "ingress", "put", "vehicle/car-1/perception"));
        assert!(!may("depot", "ingress", "put", "batch/other/perception"));
        assert!(!may("depot", "egress", "put", "vehicle/car-1/command"));
        assert!(!may(
            "depot",
            "ingress",
            "declare_subscriber",
            "vehicle/*/command"
        ));
    }

    #[test]
    fn the_batches_a_gateway_may_put_are_the_ones_the_controller_answers_for_it() {
        let registry = Registry::parse(FLEET).unwrap();
        let config = config(FLEET);
        let acl = &config["access_control"];
        for source in ["depot", "d-7", "d-", "car-1", "other", "dep"] {
            let router_lets_in = allowed(
                acl,
                "depot",
                "ingress",
                "put",
                &format!("batch/{source}/perception"),
            );
            let gateway = registry.batch_gateway(source).map(Gateway::name);
            assert_eq!(router_lets_in, gateway == Some("depot"), "{source}");
        }
        let depot = registry.batch_gateway("depot").unwrap();
        assert!(depot.speaks_for("d-17") && depot.speaks_for("d-"));
        // What the router cannot see: the ids inside the batch.
        assert!(!depot.speaks_for("car-1") && !depot.speaks_for("x-d-1") && !depot.speaks_for(""));
    }

    #[test]
    fn controllers_command_monitors_read_and_neither_poses_as_a_vehicle() {
        let config = config(FLEET);
        let acl = &config["access_control"];
        let may = |user, flow, message, key| allowed(acl, user, flow, message, key);
        assert!(may("controller", "ingress", "put", "vehicle/car-1/command"));
        assert!(may("controller", "ingress", "put", "batch/depot/command"));
        assert!(may(
            "controller",
            "ingress",
            "declare_subscriber",
            "vehicle/*/perception"
        ));
        assert!(may(
            "controller",
            "ingress",
            "declare_queryable",
            "vehicle/*/status"
        ));
        assert!(!may(
            "controller",
            "ingress",
            "put",
            "vehicle/car-1/perception"
        ));
        assert!(may(
            "monitor",
            "ingress",
            "declare_subscriber",
            "vehicle/*/command"
        ));
        assert!(may("monitor", "egress", "put", "vehicle/car-2/command"));
        for key in [
            "vehicle/car-1/perception",
            "vehicle/car-1/command",
            "config/params",
        ] {
            assert!(!may("monitor", "ingress", "put", key), "{key}");
        }
        // Everyone is told who listens: a publisher sends nothing where it knows of no
        // subscriber, so a controller not told of a vehicle's would stop commanding it.
        for user in ["controller", "monitor", "depot", "car-1"] {
            assert!(
                may(
                    user,
                    "egress",
                    "declare_subscriber",
                    "vehicle/car-1/command"
                ),
                "{user}"
            );
            assert!(
                may(user, "egress", "liveliness_token", "controller/shard-a"),
                "{user}"
            );
        }
        // Someone the registry does not name may do nothing.
        assert!(!may("car-3", "ingress", "put", "vehicle/car-3/perception"));
        assert!(!may("car-3", "egress", "put", "vehicle/car-3/command"));
    }

    #[test]
    fn a_registry_that_would_give_two_identities_one_key_is_refused() {
        let cases = [
            ("[[vehicle]]\nid = \"controller\"", "taken by a controller"),
            ("[[vehicle]]\nid = \"car 1\"", "one key chunk"),
            ("[[vehicle]]\nid = \"car:1\"", "one key chunk"),
            ("[[vehicle]]\nid = \"car-*\"", "one key chunk"),
            (
                "[[vehicle]]\nid = \"d-7\"",
                "which gateway \"depot\" speaks for",
            ),
            (
                "[[gateway]]\nname = \"yard\"\nvehicle_prefixes = [\"d-live\"]",
                "overlaps \"d-\"",
            ),
            (
                "[[gateway]]\nname = \"yard\"\nvehicle_prefixes = [\"y-$*\"]",
                "not the start of a key chunk",
            ),
            ("[[vehicle]]\nid = \"car-1\"", "taken by a vehicle"),
            ("[[vehicle]]\nname = \"car-9\"", "unknown field"),
        ];
        for (extra, expected) in cases {
            let text = format!("{FLEET}\n{extra}\n");
            let err = Registry::parse(&text).expect_err(extra).to_string();
            assert!(err.contains(expected), "{extra}: {err}");
        }
        let no_controller = FLEET.replace("[[controller]]\n        name = \"controller\"", "");
        let err = Registry::parse(&no_controller).unwrap_err().to_string();
        assert!(err.contains("no [[controller]]"), "{err}");
        let bad_prefix = format!("prefix = \"crosswalk/*\"\n{FLEET}");
        let err = Registry::parse(&bad_prefix).unwrap_err().to_string();
        assert!(err.contains("literal key chunks"), "{err}");
    }

    #[test]
    fn a_tls_listener_takes_the_routers_certificate_from_the_registry() {
        let tls = FLEET.replace("tcp/[::]:7447", "tls/[::]:7447").replace(
            r#"users_file = "/run/secrets/zenoh-users""#,
            "users_file = \"/run/secrets/zenoh-users\"\n[router.tls]\nlisten_certificate = \"/run/c.pem\"\nlisten_private_key = \"/run/k.pem\"",
        );
        let made = config(&tls);
        assert_eq!(
            made["transport"]["link"]["tls"]["listen_certificate"],
            "/run/c.pem"
        );
        assert_eq!(made["listen"]["endpoints"][0], "tls/[::]:7447");
        let no_certificate = FLEET.replace("tcp/[::]:7447", "tls/[::]:7447");
        let err = Registry::parse(&no_certificate).unwrap_err().to_string();
        assert!(err.contains("[router.tls]"), "{err}");
    }

    #[test]
    fn a_large_fleet_raises_the_routers_session_cap() {
        let vehicles: String = (0..600)
            .map(|i| format!("[[vehicle]]\nid = \"v{i}\"\n"))
            .collect();
        let large = config(&format!("{FLEET}\n{vehicles}"));
        assert_eq!(large["transport"]["unicast"]["max_sessions"], 2 * 605);
        assert!(config(FLEET)["transport"].get("unicast").is_none());
    }
}
