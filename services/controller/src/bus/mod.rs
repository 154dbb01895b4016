//! The Zenoh shell around the fleet: perception in, commands and mode changes out,
//! a liveliness token, the status and info queryables and the stale-input watchdog.
//!
//! A perception's path, by file:
//! - [`ingress`]: the subscriber callback takes a vehicle's perception and files it
//!   in the intake queue, or takes a batch of them, hands it to [`Fleet`], and
//!   publishes what it returns straight from the callback;
//! - [`decisions`]: the decision thread, which takes the perceptions filed on
//!   vehicles' own keys out of the queue ([`crate::intake`]: the newest of each
//!   vehicle, the nearest its stopping point first, new vehicles refused in overload),
//!   hands them to [`Fleet`] and publishes the answers;
//! - [`egress`]: a vehicle's command on its own key, at real-time priority and dropped
//!   on congestion (a late command is worse than none), or its source's
//!   `CommandBatch`; mode changes go to the mode task;
//! - [`vehicle_keys`]: the keys declared for each vehicle, so Zenoh routes its messages
//!   from a cached route;
//! - [`batch_routes`]: which vehicles are answered through which batch source;
//! - [`modes`]: the task that owns one cached `AdvancedPublisher` per vehicle, so a late
//!   subscriber learns the current mode;
//! - [`watchdog`]: fail-safe commands for vehicles whose input went stale;
//! - [`queries`]: the status and info queryables and the ping echo;
//! - [`ros2`]: the same, for ROS 2 nodes on rmw_zenoh and topics bridged from DDS.
//!
//! Commands are not `express`: an express message needs a batch of its own, and with
//! Zenoh's default real-time queue of two batches a burst of perceptions (a fleet's
//! vehicles in step) drops commands; batched, they go out at once when the link is
//! free and share a batch only under back-pressure.
//!
//! A batch source (a fleet gateway, a simulator) sends many vehicles' perceptions in one
//! `PerceptionBatch` and gets their commands and mode changes back in one
//! `CommandBatch`: per vehicle, Zenoh's routing and dispatch cost several times the
//! law's step, and a batch pays them once for all its vehicles.
//! Its vehicles get no keys of their own, so a fleet that joins through a batch declares
//! nothing per vehicle either.

use std::sync::atomic::{AtomicU64, AtomicUsize};
use std::sync::{Arc, Mutex};

use tokio::sync::{mpsc, watch};
use tokio::task::JoinHandle;
use zenoh::key_expr::KeyExpr;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::Subscriber;
use zenoh::query::{Query, Queryable};
use zenoh::sample::Sample;
use zenoh::Session;

use crate::clock::Clock;
use crate::config::ServiceConfig;
use crate::fleet::Fleet;
use crate::intake::IntakeLimits;
use crate::live::Live;
use crate::metrics::Metrics;
use crate::settings::LiveSettings;
use crosswalk_bus::acl::Registry;

mod batch_routes;
mod decisions;
mod egress;
mod ingress;
mod modes;
mod queries;
mod ros2;
mod vehicle_keys;
mod watchdog;

pub use batch_routes::{COMMAND_BATCH_BYTES, MAX_BATCH_SOURCES};

use batch_routes::{BatchSource, Batches};
use modes::ModeEvent;
use vehicle_keys::CommandPublishers;

/// A failure to start or stop the bus.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    #[error(transparent)]
    Config(#[from] crosswalk_bus::SessionError),
    #[error("the served key expression {keyexpr}: {source}")]
    KeyExpr {
        keyexpr: String,
        #[source]
        source: zenoh::Error,
    },
    #[error("zenoh: {0}")]
    Zenoh(#[source] zenoh::Error),
    #[error("the ROS 2 messages: {0}")]
    Ros2(#[from] crosswalk_ros2::msg::MsgError),
    #[error("the decision thread: {0}")]
    Thread(#[source] std::io::Error),
}

fn duration_ns(duration: std::time::Duration) -> u64 {
    u64::try_from(duration.as_nanos()).unwrap_or(u64::MAX)
}

/// The state the bus shares with the HTTP API.
#[derive(Debug, Clone)]
pub struct Controller {
    pub settings: Arc<LiveSettings>,
    pub fleet: Arc<Fleet>,
    pub metrics: Arc<Metrics>,
    pub clock: Clock,
    /// The fleet registry (`--fleet-registry`), which says whose vehicles a batch may
    /// carry; `None`: any batch is answered for every vehicle in it that this instance
    /// serves.
    pub registry: Arc<Live<Option<Registry>>>,
}

struct Shared {
    controller: Controller,
    session: Session,
    config: ServiceConfig,
    modes: mpsc::UnboundedSender<ModeEvent>,
    commands: CommandPublishers,
    batches: Mutex<Batches<BatchSource>>,
    /// How many vehicles are routed through batches: while none are, a perception on
    /// a vehicle's own key need not look at [`Shared::batches`].
    batched_vehicles: AtomicUsize,
    /// `<prefix>/vehicle/<filter>/perception`: which vehicle ids this instance serves,
    /// for the ids inside a batch.
    served: KeyExpr<'static>,
    /// Rate limit of the warnings about refused batches, mono ns of the last one.
    last_batch_warning_ns: AtomicU64,
    /// The ROS 2 interface, when `serve` was asked for one.
    ros2: Option<ros2::Ros2Routes>,
    /// Own-key perceptions waiting for the decision thread.
    queue: decisions::Queue,
}

/// The running bus; [`BusHandle::shutdown`] stops it cleanly.
pub struct BusHandle {
    shared: Arc<Shared>,
    token: LivelinessToken,
    subscriber: Subscriber<()>,
    batch_subscriber: Subscriber<()>,
    queryable: Queryable<()>,
    ping: Subscriber<()>,
    info: Queryable<()>,
    ros2_subscribers: Vec<Subscriber<()>>,
    stop: watch::Sender<bool>,
    watchdog: JoinHandle<()>,
    mode_task: JoinHandle<()>,
    decider: std::thread::JoinHandle<()>,
}

impl std::fmt::Debug for BusHandle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BusHandle")
            .field("zid", &self.shared.session.zid())
            .finish()
    }
}

/// Opens the Zenoh session and starts serving the fleet on it.
pub async fn start(config: &ServiceConfig, controller: Controller) -> Result<BusHandle, BusError> {
    let session = zenoh::open(crosswalk_bus::zenoh_config(&config.zenoh)?)
        .await
        .map_err(BusError::Zenoh)?;
    let (modes_tx, modes_rx) = mpsc::unbounded_channel();
    let served =
        KeyExpr::try_from(config.perception_keyexpr()).map_err(|source| BusError::KeyExpr {
            keyexpr: config.perception_keyexpr(),
            source,
        })?;
    let shared = Arc::new(Shared {
        controller,
        session: session.clone(),
        config: config.clone(),
        modes: modes_tx,
        commands: CommandPublishers::new(),
        batches: Mutex::new(Batches::default()),
        batched_vehicles: AtomicUsize::new(0),
        served,
        last_batch_warning_ns: AtomicU64::new(0),
        ros2: if config.ros2.enabled() {
            Some(ros2::Ros2Routes::new(config.ros2.clone())?)
        } else {
            None
        },
        queue: decisions::Queue::new(IntakeLimits {
            lag_budget_ns: duration_ns(config.decision_lag_budget),
            stale_after_ns: duration_ns(config.stale_after),
            refusal_interval_ns: decisions::REFUSAL_INTERVAL_NS,
            max_vehicles: config.max_vehicles,
        }),
    });
    let decider = {
        let shared = Arc::clone(&shared);
        std::thread::Builder::new()
            .name("crosswalk-decide".into())
            .spawn(move || decisions::run(shared))
            .map_err(BusError::Thread)?
    };

    let mode_task = tokio::spawn(modes::publish_modes(
        session.clone(),
        config.clone(),
        Arc::clone(&shared.controller.metrics),
        modes_rx,
    ));
    let on_sample = Arc::clone(&shared);
    let subscriber = session
        .declare_subscriber(config.perception_keyexpr())
        .callback(move |sample: Sample| on_sample.on_sample(&sample))
        .await
        .map_err(BusError::Zenoh)?;
    let on_batch = Arc::clone(&shared);
    let batch_subscriber = session
        .declare_subscriber(config.batch_keyexpr())
        .callback(move |sample: Sample| on_batch.on_batch(&sample))
        .await
        .map_err(BusError::Zenoh)?;
    let on_query = Arc::clone(&shared);
    let queryable = session
        .declare_queryable(config.status_keyexpr())
        .callback(move |query: Query| on_query.on_query(&query))
        .await
        .map_err(BusError::Zenoh)?;
    let on_ping = Arc::clone(&shared);
    let ping = session
        .declare_subscriber(config.keys.ping(&config.instance_id))
        .callback(move |sample: Sample| on_ping.on_ping(&sample))
        .await
        .map_err(BusError::Zenoh)?;
    let on_info = Arc::clone(&shared);
    let info = session
        .declare_queryable(config.keys.info(&config.instance_id))
        .callback(move |query: Query| on_info.on_info(&query))
        .await
        .map_err(BusError::Zenoh)?;
    let token = session
        .liveliness()
        .declare_token(config.liveliness_key())
        .await
        .map_err(BusError::Zenoh)?;
    let mut ros2_subscribers = Vec::new();
    for (keyexpr, transport) in ros2::perception_keyexprs(&config.ros2) {
        let on_ros2 = Arc::clone(&shared);
        ros2_subscribers.push(
            session
                .declare_subscriber(keyexpr)
                .callback(move |sample: Sample| on_ros2.on_ros2_perception(&sample, transport))
                .await
                .map_err(BusError::Zenoh)?,
        );
    }

    let (stop, stopped) = watch::channel(false);
    let watchdog = tokio::spawn(watchdog::run(Arc::clone(&shared), stopped));
    tracing::info!(
        zid = %session.zid(),
        perception = %config.perception_keyexpr(),
        liveliness = %config.liveliness_key(),
        "controller on the bus"
    );
    Ok(BusHandle {
        shared,
        token,
        subscriber,
        batch_subscriber,
        queryable,
        ping,
        info,
        ros2_subscribers,
        stop,
        watchdog,
        mode_task,
        decider,
    })
}

impl BusHandle {
    pub fn session(&self) -> &Session {
        &self.shared.session
    }

    /// Stops taking perceptions, withdraws the liveliness token, publishes the mode
    /// changes still queued, and closes the session.
    pub async fn shutdown(self) -> Result<(), BusError> {
        let BusHandle {
            shared,
            token,
            subscriber,
            batch_subscriber,
            queryable,
            ping,
            info,
            ros2_subscribers,
            stop,
            watchdog,
            mode_task,
            decider,
        } = self;
        let _ = stop.send(true);
        let _ = watchdog.await;
        subscriber.undeclare().await.map_err(BusError::Zenoh)?;
        // Nothing more is filed: what waits is decided no more.
        shared.queue.stop();
        let _ = tokio::task::spawn_blocking(move || decider.join()).await;
        batch_subscriber
            .undeclare()
            .await
            .map_err(BusError::Zenoh)?;
        queryable.undeclare().await.map_err(BusError::Zenoh)?;
        ping.undeclare().await.map_err(BusError::Zenoh)?;
        info.undeclare().await.map_err(BusError::Zenoh)?;
        for subscriber in ros2_subscribers {
            subscriber.undeclare().await.map_err(BusError::Zenoh)?;
        }
        token.undeclare().await.map_err(BusError::Zenoh)?;
        let _ = shared.modes.send(ModeEvent::Stop);
        let _ = mode_task.await;
        shared.session.close().await.map_err(BusError::Zenoh)?;
        Ok(())
    }
}
