//! What the controller declares for each vehicle it answers on ROS 2: a publisher per
//! topic, and on rmw_zenoh the liveliness tokens that make its node and endpoints visible
//! to `ros2 node list` and `ros2 topic info`; and the publishing of a decision there.

use std::collections::HashMap;
use std::sync::atomic::{AtomicI64, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use serde::Serialize;
use sha2::{Digest, Sha256};
use zenoh::key_expr::KeyExpr;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::Publisher;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::{Session, Wait};
use zenoh_ext::{AdvancedPublisher, AdvancedPublisherBuilderExt, CacheConfig, MissDetectionConfig};

use crosswalk_proto as wire;
use crosswalk_ros2::rmw::{
    self, Attachment, Distro, Durability, EndpointKind, Gid, Node, Qos, Reliability,
};
use crosswalk_ros2::{bridge, cdr, convert};

use super::{
    fully_qualified, Transport, COMMAND_TOPIC, COMMAND_TYPE, LONGITUDINAL_TOPIC, LONGITUDINAL_TYPE,
    MODE_TOPIC, MODE_TYPE, NODE_NAME, PERCEPTION_TOPIC, PERCEPTION_TYPE, VELOCITY_FACTORS_TOPIC,
    VELOCITY_FACTORS_TYPE,
};
use crate::config::Ros2Options;
use crate::fleet::Decision;
use crate::metrics::Metrics;

const BEST_EFFORT_LAST: Qos = Qos {
    reliability: Reliability::BestEffort,
    durability: Durability::Volatile,
    depth: 1,
};
const RELIABLE_LAST: Qos = Qos {
    reliability: Reliability::Reliable,
    durability: Durability::Volatile,
    depth: 1,
};
const LATCHED: Qos = Qos {
    reliability: Reliability::Reliable,
    durability: Durability::TransientLocal,
    depth: 1,
};
/// How often a transient-local publisher announces its last sample, so that a
/// subscriber that missed it asks again: rmw_zenoh's period.
const HEARTBEAT: Duration = Duration::from_millis(500);

/// A publisher with what rmw_zenoh attaches to its samples.
struct Endpoint<P> {
    publisher: P,
    gid: Gid,
    sequence: AtomicI64,
}

impl<P> Endpoint<P> {
    fn attachment(&self, wall_ns: u64) -> Attachment {
        Attachment {
            sequence_number: self.sequence.fetch_add(1, Ordering::Relaxed) + 1,
            source_timestamp_ns: i64::try_from(wall_ns).unwrap_or(i64::MAX),
            source_gid: self.gid,
        }
    }
}

/// Where a vehicle last was, for Autoware's "why it slows".
#[derive(Debug, Clone, Default)]
pub(in crate::bus) struct LastSeen {
    pub(super) distance_to_stop_m: f64,
    pub(super) speed_mps: f64,
    pub(super) reason: Option<wire::Reason>,
    /// When the velocity factors were last published, wall ns, and what they said
    /// (mode, status): they go out when that changes, and otherwise at
    /// [`VELOCITY_FACTORS_PERIOD_NS`].
    factors_sent: Option<(u64, i32, Option<u16>)>,
}

/// How often a vehicle's unchanged velocity factors are published again: Autoware's
/// planning rate, 10 Hz. A status message at every 50 Hz command would be most of the
/// controller's traffic for nothing new.
pub(in crate::bus) const VELOCITY_FACTORS_PERIOD_NS: u64 = 100_000_000;

/// One vehicle's declared ROS 2 endpoints.
pub(in crate::bus) struct VehicleEndpoints {
    transport: Transport,
    command: Endpoint<Publisher<'static>>,
    longitudinal: Endpoint<Publisher<'static>>,
    velocity_factors: Endpoint<Publisher<'static>>,
    mode: Endpoint<AdvancedPublisher<'static>>,
    /// Held only to keep the vehicle in the ROS 2 graph: dropping them withdraws it.
    _tokens: Vec<LivelinessToken>,
    /// The key its perceptions arrive on, declared here where they are received: Zenoh
    /// then routes each from a route computed once, where an undeclared key is matched
    /// against every key the session knows, a cost that grows with the fleet.
    _perception_key: Option<KeyExpr<'static>>,
    pub(in crate::bus) last: Mutex<LastSeen>,
}

/// A GID for an endpoint: rmw_zenoh derives its own from the token, and only copies the
/// attachment's into a message's metadata; a hash of the token keeps it stable and unique.
fn gid_of(token: &str) -> Gid {
    let digest = Sha256::digest(token.as_bytes());
    let mut gid = [0u8; 16];
    gid.copy_from_slice(&digest[..16]);
    gid
}

fn endpoint<P>(publisher: P, token: &str) -> Endpoint<P> {
    Endpoint {
        publisher,
        gid: gid_of(token),
        sequence: AtomicI64::new(0),
    }
}

fn lock<T>(mutex: &Mutex<T>) -> MutexGuard<'_, T> {
    match mutex.lock() {
        Ok(guard) => guard,
        Err(poisoned) => poisoned.into_inner(),
    }
}

/// The vehicles answered on ROS 2, and how to reach them.
pub(crate) struct Ros2Routes {
    pub(in crate::bus) options: Ros2Options,
    /// The type hashes this instance's rmw_zenoh keys carry, by type.
    hashes: HashMap<&'static str, String>,
    /// Jazzy's hash of a perception: accepted whichever distribution this instance
    /// speaks, as is Humble's none.
    jazzy_perception_hash: String,
    vehicles: Mutex<HashMap<String, Arc<VehicleEndpoints>>>,
    /// How many vehicles are routed here: while none are, a decision need not look.
    routed: AtomicUsize,
    /// rmw_zenoh numbers nodes and entities with one counter per session.
    next_entity_id: AtomicU64,
}

impl Ros2Routes {
    pub(crate) fn new(options: Ros2Options) -> Result<Ros2Routes, crosswalk_ros2::msg::MsgError> {
        let distro = options.rmw.unwrap_or(Distro::Jazzy);
        let mut hashes = HashMap::new();
        for ty in [
            PERCEPTION_TYPE,
            COMMAND_TYPE,
            MODE_TYPE,
            LONGITUDINAL_TYPE,
            VELOCITY_FACTORS_TYPE,
        ] {
            hashes.insert(ty, rmw::distro_type_hash(distro, ty)?);
        }
        Ok(Ros2Routes {
            options,
            hashes,
            jazzy_perception_hash: rmw::distro_type_hash(Distro::Jazzy, PERCEPTION_TYPE)?,
            vehicles: Mutex::new(HashMap::new()),
            routed: AtomicUsize::new(0),
            next_entity_id: AtomicU64::new(0),
        })
    }

    fn hash(&self, ty: &'static str) -> &str {
        self.hashes.get(ty).map_or("", String::as_str)
    }

    /// Whether `hash` may come with a perception: this version's, or Humble's none.
    pub(in crate::bus) fn accepts_perception_hash(&self, hash: &str) -> bool {
        hash == rmw::HUMBLE_TYPE_HASH || hash == self.jazzy_perception_hash
    }

    pub(in crate::bus) fn any(&self) -> bool {
        self.routed.load(Ordering::Relaxed) > 0
    }

    pub(in crate::bus) fn get(&self, vehicle_id: &str) -> Option<Arc<VehicleEndpoints>> {
        lock(&self.vehicles).get(vehicle_id).cloned()
    }

    /// Stops answering `vehicle_id` on ROS 2; returns whether it was answered here.
    pub(in crate::bus) fn forget(&self, vehicle_id: &str) -> bool {
        let mut vehicles = lock(&self.vehicles);
        let removed = vehicles.remove(vehicle_id).is_some();
        self.routed.store(vehicles.len(), Ordering::Relaxed);
        removed
    }

    /// `vehicle_id`'s endpoints on `transport`, declared the first time it is heard there
    /// (or moved there from the other ROS 2 transport). The vehicle is the namespace, or
    /// the root-namespace vehicle (`namespace` is `None`).
    pub(in crate::bus) fn route(
        &self,
        session: &Session,
        vehicle_id: &str,
        namespace: Option<&str>,
        transport: Transport,
        perception_key: &str,
    ) -> Result<(Arc<VehicleEndpoints>, bool), zenoh::Error> {
        if let Some(known) = self.get(vehicle_id).filter(|e| e.transport == transport) {
            return Ok((known, false));
        }
        let declared = Arc::new(self.declare(session, namespace, transport, perception_key)?);
        let mut vehicles = lock(&self.vehicles);
        let endpoints = vehicles
            .entry(vehicle_id.to_owned())
            .and_modify(|e| {
                if e.transport != transport {
                    *e = Arc::clone(&declared);
                }
            })
            .or_insert_with(|| Arc::clone(&declared))
            .clone();
        self.routed.store(vehicles.len(), Ordering::Relaxed);
        Ok((endpoints, true))
    }

    fn key(
        &self,
        transport: Transport,
        namespace: Option<&str>,
        topic: &str,
        ty: &'static str,
    ) -> String {
        let fq = fully_qualified(namespace, topic);
        match transport {
            Transport::Rmw => rmw::topic_key(self.options.domain, &fq, ty, self.hash(ty)),
            Transport::Bridge => {
                bridge::topic_key(self.options.bridge_namespace.as_deref().unwrap_or(""), &fq)
            }
        }
    }

    fn declare(
        &self,
        session: &Session,
        namespace: Option<&str>,
        transport: Transport,
        perception_key: &str,
    ) -> Result<VehicleEndpoints, zenoh::Error> {
        let node = Node {
            domain: self.options.domain,
            session_zid: session.zid().to_string(),
            node_id: self.next_entity_id.fetch_add(6, Ordering::Relaxed),
            enclave: String::new(),
            namespace: namespace.map(|n| format!("/{n}")).unwrap_or_default(),
            name: NODE_NAME.to_owned(),
        };
        let token_of = |entity: u64, kind, topic: &str, ty: &'static str, qos: &Qos| {
            node.endpoint_token(
                node.node_id + entity,
                kind,
                &fully_qualified(namespace, topic),
                ty,
                self.hash(ty),
                qos,
            )
        };
        let endpoints = [
            (
                1,
                EndpointKind::Subscription,
                PERCEPTION_TOPIC,
                PERCEPTION_TYPE,
                RELIABLE_LAST,
            ),
            (
                2,
                EndpointKind::Publisher,
                COMMAND_TOPIC,
                COMMAND_TYPE,
                BEST_EFFORT_LAST,
            ),
            (3, EndpointKind::Publisher, MODE_TOPIC, MODE_TYPE, LATCHED),
            (
                4,
                EndpointKind::Publisher,
                LONGITUDINAL_TOPIC,
                LONGITUDINAL_TYPE,
                BEST_EFFORT_LAST,
            ),
            (
                5,
                EndpointKind::Publisher,
                VELOCITY_FACTORS_TOPIC,
                VELOCITY_FACTORS_TYPE,
                RELIABLE_LAST,
            ),
        ];
        let tokens: Vec<String> = endpoints
            .iter()
            .map(|(entity, kind, topic, ty, qos)| token_of(*entity, *kind, topic, ty, qos))
            .collect();
        // Publishers on declared keys: a put on a bare key resolves its route every time.
        let declared_key = |topic: &str, ty: &'static str| {
            session
                .declare_keyexpr(self.key(transport, namespace, topic, ty))
                .wait()
        };
        let plain = |topic: &str, ty: &'static str, priority: Priority| {
            session
                .declare_publisher(declared_key(topic, ty)?)
                .priority(priority)
                // Never blocking, as a vehicle's protobuf command: late is worse than lost.
                .congestion_control(CongestionControl::Drop)
                .wait()
        };
        let command = endpoint(
            plain(COMMAND_TOPIC, COMMAND_TYPE, Priority::RealTime)?,
            &tokens[1],
        );
        let longitudinal = endpoint(
            plain(LONGITUDINAL_TOPIC, LONGITUDINAL_TYPE, Priority::RealTime)?,
            &tokens[3],
        );
        let velocity_factors = endpoint(
            plain(
                VELOCITY_FACTORS_TOPIC,
                VELOCITY_FACTORS_TYPE,
                Priority::Data,
            )?,
            &tokens[4],
        );
        // Transient local, as rmw_zenoh does it: a cache of the last sample that a late
        // subscriber's history query reaches, and heartbeats so a missed one is asked for.
        let mode = session
            .declare_publisher(declared_key(MODE_TOPIC, MODE_TYPE)?)
            .cache(CacheConfig::default().max_samples(1))
            .sample_miss_detection(MissDetectionConfig::default().sporadic_heartbeat(HEARTBEAT))
            .publisher_detection()
            .congestion_control(CongestionControl::Drop)
            .wait()?;
        let mode = endpoint(mode, &tokens[2]);
        let mut held = Vec::new();
        if transport == Transport::Rmw {
            held.push(session.liveliness().declare_token(node.token()).wait()?);
            for token in &tokens {
                held.push(session.liveliness().declare_token(token).wait()?);
            }
        }
        Ok(VehicleEndpoints {
            transport,
            command,
            longitudinal,
            velocity_factors,
            mode,
            _tokens: held,
            // Only speed is at stake: without it the vehicle is still served.
            _perception_key: session
                .declare_keyexpr(perception_key.to_owned())
                .wait()
                .ok(),
            last: Mutex::new(LastSeen::default()),
        })
    }

    /// Publishes one decision on the vehicle's ROS 2 topics: the command and Autoware's
    /// longitudinal command every time, the mode change when there is one, and Autoware's
    /// velocity factors.
    pub(in crate::bus) fn publish(
        &self,
        endpoints: &VehicleEndpoints,
        decision: &Decision,
        speed_limit_mps: f64,
        wall_ns: u64,
        metrics: &Metrics,
    ) {
        let command = &decision.command;
        let factors = {
            let mut last = lock(&endpoints.last);
            if let Some(change) = &decision.mode_change {
                last.reason = change.reason.clone();
            }
            let factors = convert::velocity_factors(
                command,
                last.reason.as_ref().unwrap_or(&wire::Reason::default()),
                last.distance_to_stop_m,
                last.speed_mps,
            );
            let status = factors.factors.first().map(|f| f.status);
            let due = match last.factors_sent {
                None => true,
                Some((at, mode, said)) => {
                    mode != command.mode
                        || said != status
                        || wall_ns.saturating_sub(at) >= VELOCITY_FACTORS_PERIOD_NS
                }
            };
            if due {
                last.factors_sent = Some((wall_ns, command.mode, status));
            }
            due.then_some(factors)
        };
        let mut sent = true;
        sent &= put(
            endpoints,
            &endpoints.command,
            &convert::command_from_wire(command),
            wall_ns,
        );
        sent &= put(
            endpoints,
            &endpoints.longitudinal,
            &convert::longitudinal(command, speed_limit_mps),
            wall_ns,
        );
        if let Some(change) = &decision.mode_change {
            let message = convert::mode_change_from_wire(change);
            if put_latched(endpoints, &message, wall_ns) {
                metrics
                    .mode_changes_published
                    .fetch_add(1, Ordering::Relaxed);
            } else {
                sent = false;
            }
        }
        if let Some(factors) = factors {
            sent &= put(endpoints, &endpoints.velocity_factors, &factors, wall_ns);
        }
        if sent {
            metrics.count_published([command]);
        } else {
            metrics.publish_errors.fetch_add(1, Ordering::Relaxed);
            tracing::warn!(vehicle = %decision.vehicle_id(), "ROS 2 publication failed");
        }
    }
}

/// A message's CDR and, on rmw_zenoh, the attachment its publisher owes it; `None` if it
/// does not encode.
fn sample<P>(
    endpoints: &VehicleEndpoints,
    endpoint: &Endpoint<P>,
    message: &impl Serialize,
    wall_ns: u64,
) -> Option<(Vec<u8>, Option<zenoh::bytes::ZBytes>)> {
    let payload = cdr::encode(message).ok()?;
    let attachment = match endpoints.transport {
        Transport::Rmw => Some(endpoint.attachment(wall_ns).to_bytes()),
        Transport::Bridge => None,
    };
    Some((payload, attachment))
}

fn put(
    endpoints: &VehicleEndpoints,
    endpoint: &Endpoint<Publisher<'static>>,
    message: &impl Serialize,
    wall_ns: u64,
) -> bool {
    sample(endpoints, endpoint, message, wall_ns).is_some_and(|(payload, attachment)| {
        endpoint
            .publisher
            .put(payload)
            .attachment(attachment)
            .wait()
            .is_ok()
    })
}

fn put_latched(endpoints: &VehicleEndpoints, message: &impl Serialize, wall_ns: u64) -> bool {
    let endpoint = &endpoints.mode;
    sample(endpoints, endpoint, message, wall_ns).is_some_and(|(payload, attachment)| {
        endpoint
            .publisher
            .put(payload)
            .attachment(attachment)
            .wait()
            .is_ok()
    })
}
