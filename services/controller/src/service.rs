//! `crosswalk-controller serve`: the control law as a Zenoh service with its operator
//! HTTP API.
//!
//! [`open`] builds an instance from its configuration (store, settings, tokens); [`run`]
//! serves it until a shutdown future resolves, mini-redis style, so tests start the real
//! service in-process on `127.0.0.1:0` and stop it when they are done.

use std::future::Future;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

use tokio::sync::{mpsc, watch};

use crate::bus::{self, BusError, Controller};
use crate::clock::Clock;
use crate::config::ServiceConfig;
use crate::fleet::{Fleet, FleetLimits};
use crate::http::tls::ApiTls;
use crate::http::{self, ApiState, TokenSource, Tokens, TokensError};
use crate::live::Live;
use crate::metrics::Metrics;
use crate::pomdp_tables::PomdpTables;
use crate::settings::LiveSettings;
use crate::store::Store;
use crate::sync::{self, SyncContext};
use crosswalk_bus::acl::Registry;
use crosswalk_law::policy::pomdp::PedestrianRates;
use crosswalk_law::policy::PolicyKind;
use crosswalk_law::rule_table::RuleTable;
use crosswalk_law::ControllerParams;

#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error("store: {0}")]
    Store(#[from] crate::store::StoreError),
    #[error("stored configuration: {0}")]
    Stored(#[from] http::ApplyError),
    #[error("API tokens: {0}")]
    Tokens(#[from] http::TokensError),
    #[error("HTTP API on {addr}: {source}")]
    Http {
        addr: String,
        source: std::io::Error,
    },
    #[error("configuration sync: {0}")]
    Sync(#[source] zenoh::Error),
    #[error("POMDP: {0}")]
    Pomdp(#[from] crosswalk_law::policy::pomdp::PomdpError),
    #[error("operator API TLS: {0}")]
    Tls(#[from] http::tls::TlsError),
    #[error("--fleet-registry {}: {message}", path.display())]
    Registry { path: PathBuf, message: String },
}

fn duration_ns(d: std::time::Duration) -> u64 {
    u64::try_from(d.as_nanos()).unwrap_or(u64::MAX)
}

/// One controller instance, before it is on the network.
pub struct Instance {
    pub controller: Controller,
    pub store: Arc<Mutex<Store>>,
    pub tokens: Arc<TokenSource>,
    /// The API's TLS (`--api-tls-cert`); `None`: plain HTTP.
    pub tls: Option<Arc<ApiTls>>,
    pub ready: Arc<AtomicBool>,
}

/// Opens the store under `--data-dir`, loads the rules and parameters it holds (else
/// `default_params`), and reads the API tokens. When the parameters name the POMDP,
/// its table is loaded from `<data-dir>/pomdp` or solved (and cached there) before
/// the instance serves.
pub fn open(
    config: &ServiceConfig,
    default_params: ControllerParams,
) -> Result<Instance, ServiceError> {
    let store = Store::open(&config.data_dir)?;
    let stored = store.load()?;
    let tables = Arc::new(PomdpTables::new(
        Some(config.data_dir.join("pomdp")),
        PedestrianRates::shipped().map_err(crosswalk_law::policy::pomdp::PomdpError::from)?,
    ));
    let settings =
        http::settings_from_store(Arc::new(RuleTable::shipped()), &stored, default_params)?;
    if settings.params().policy == PolicyKind::Pomdp {
        // Ready before the first perception: the control loop never waits for a solve.
        tables.policy_for(settings.params())?;
    }
    let settings = settings.with_pomdp_tables(tables);
    tracing::info!(
        policy = %settings.policy().kind(),
        decision = settings.params().decision.as_str(),
        "policy in force"
    );
    let tokens = load_tokens(config)?;
    if tokens.is_empty() {
        tracing::warn!("no API tokens configured: the operator API refuses every write");
    }
    let tls = match &config.api_tls {
        Some((cert, key)) => Some(Arc::new(ApiTls::load(cert, key)?)),
        None => None,
    };
    let registry = load_registry(config)?;
    if registry.is_none() {
        tracing::info!(
            "no fleet registry (--fleet-registry): batches are answered for any vehicle in them"
        );
    }
    warn_on_bbr();
    let controller = Controller {
        settings: Arc::new(LiveSettings::new(settings)),
        fleet: Arc::new(Fleet::new(FleetLimits {
            max_vehicles: config.max_vehicles,
            stale_after_ns: duration_ns(config.stale_after),
            command_horizon_ns: duration_ns(config.command_horizon),
            forget_after_ns: duration_ns(config.forget_after),
            law_clock: config.law_clock,
            age_from_stamps: config.perception_age_from_stamps,
            ..FleetLimits::default()
        })),
        metrics: Arc::new(Metrics::default()),
        clock: Clock::new(),
        registry: Arc::new(Live::new(registry)),
    };
    Ok(Instance {
        controller,
        store: Arc::new(Mutex::new(store)),
        tokens: Arc::new(TokenSource::new(tokens)),
        tls,
        ready: Arc::new(AtomicBool::new(false)),
    })
}

/// The API tokens of the file and of the value, merged.
fn load_tokens(config: &ServiceConfig) -> Result<Tokens, TokensError> {
    let mut tokens = Tokens::none();
    if let Some(path) = &config.api_tokens_file {
        tokens = tokens.merged(Tokens::from_file(path)?)?;
    }
    if let Some(value) = &config.api_tokens {
        tokens = tokens.merged(Tokens::from_env_value(value)?)?;
    }
    Ok(tokens)
}

/// The fleet registry of `--fleet-registry`, checked against the service's prefix.
fn load_registry(config: &ServiceConfig) -> Result<Option<Registry>, ServiceError> {
    let Some(path) = &config.fleet_registry else {
        return Ok(None);
    };
    let invalid = |message: String| ServiceError::Registry {
        path: path.clone(),
        message,
    };
    let text = std::fs::read_to_string(path).map_err(|e| invalid(e.to_string()))?;
    let registry = Registry::parse(&text).map_err(|e| invalid(e.to_string()))?;
    if registry.prefix() != config.keys.prefix() {
        return Err(invalid(format!(
            "its prefix is {:?}, this controller's --prefix {:?}",
            registry.prefix(),
            config.keys.prefix()
        )));
    }
    Ok(Some(registry))
}

/// On SIGHUP, reads the API tokens, the API's certificate and the fleet registry again
/// and puts them in force; a file that cannot be used is logged and what is in force
/// from it stays.
fn reload_on_hangup(
    config: &ServiceConfig,
    tokens: Arc<TokenSource>,
    tls: Option<Arc<ApiTls>>,
    registry: Arc<Live<Option<Registry>>>,
) {
    #[cfg(unix)]
    {
        let mut hangups = match tokio::signal::unix::signal(
            tokio::signal::unix::SignalKind::hangup(),
        ) {
            Ok(stream) => stream,
            Err(err) => {
                tracing::warn!(error = %err, "cannot listen for SIGHUP: API tokens and the fleet registry are read at start only");
                return;
            }
        };
        let config = config.clone();
        tokio::spawn(async move {
            while hangups.recv().await.is_some() {
                match load_tokens(&config) {
                    Ok(read) => {
                        tracing::info!(tokens = read.len(), "API tokens read again (SIGHUP)");
                        tokens.replace(read);
                    }
                    Err(err) => tracing::error!(
                        error = %err,
                        "API tokens not read again (SIGHUP): the tokens in force stay"
                    ),
                }
                if let Some(tls) = &tls {
                    match tls.reload() {
                        Ok(()) => tracing::info!("API certificate read again (SIGHUP)"),
                        Err(err) => tracing::error!(
                            error = %err,
                            "API certificate not read again (SIGHUP): the certificate in force stays"
                        ),
                    }
                }
                if config.fleet_registry.is_some() {
                    match load_registry(&config) {
                        Ok(read) => {
                            tracing::info!(
                                identities = read.as_ref().map_or(0, Registry::identities),
                                "fleet registry read again (SIGHUP)"
                            );
                            registry.replace(read);
                        }
                        Err(err) => tracing::error!(
                            error = %err,
                            "fleet registry not read again (SIGHUP): the registry in force stays"
                        ),
                    }
                }
            }
        });
    }
    #[cfg(not(unix))]
    {
        let _ = (config, tokens, tls, registry);
    }
}

/// BBR (version 1, Linux's `tcp_bbr`) takes a bandwidth cap that drops packets for a
/// policer and goes on sending at the capped rate for 48 round trips after the cap
/// lifts: measured on the deployment's topology, a 4 s cap left a shard's commands
/// arriving stale for 30 s and more. An operator should hear it at start-up, not
/// from a stalled fleet.
fn warn_on_bbr() {
    let setting = "/proc/sys/net/ipv4/tcp_congestion_control";
    if let Ok(algorithm) = std::fs::read_to_string(setting) {
        if algorithm.trim() == "bbr" {
            tracing::warn!(
                setting,
                "TCP congestion control is bbr: after a bandwidth cap its links can stay at the capped rate for tens of seconds, so commands arrive stale; use cubic (deploy/README.md)"
            );
        }
    }
}

/// Serves until `shutdown` resolves, then stops cleanly: readiness withdrawn, the API
/// drained, no new perceptions, the liveliness token withdrawn, queued mode changes
/// published, the session closed. `http` is the API's listener (`None`: no API).
pub async fn run(
    config: ServiceConfig,
    instance: Instance,
    http: Option<tokio::net::TcpListener>,
    shutdown: impl Future<Output = ()>,
) -> Result<(), ServiceError> {
    let Instance {
        controller,
        store,
        tokens,
        tls,
        ready,
    } = instance;
    let bus = bus::start(&config, controller.clone()).await?;
    reload_on_hangup(
        &config,
        Arc::clone(&tokens),
        tls.clone(),
        Arc::clone(&controller.registry),
    );

    let stamps = {
        let guard = match store.lock() {
            Ok(guard) => guard,
            Err(poisoned) => poisoned.into_inner(),
        };
        sync::stamps_from_store(&guard, &config.instance_id)
    };
    let context = SyncContext {
        keys: config.keys.clone(),
        instance_id: config.instance_id.clone(),
        settings: Arc::clone(&controller.settings),
        store: Arc::clone(&store),
        stamps,
        clock: controller.clock,
    };
    let (outbox_tx, outbox_rx) = mpsc::unbounded_channel();
    let on_change = sync::local_change_hook(&context, outbox_tx);
    let sync = sync::start(bus.session(), context, outbox_rx)
        .await
        .map_err(ServiceError::Sync)?;

    let (stop_http, http_stopped) = watch::channel(false);
    let api = http.map(|listener| {
        let clock = controller.clock;
        let state = ApiState {
            settings: Arc::clone(&controller.settings),
            store: Arc::clone(&store),
            fleet: Arc::clone(&controller.fleet),
            metrics: Arc::clone(&controller.metrics),
            tokens: Arc::clone(&tokens),
            now: Arc::new(move || clock.now()),
            on_change,
            ready: Arc::clone(&ready),
            reads_need_token: config.api_reads_need_token,
        };
        let mut stopped = http_stopped;
        let stop = async move {
            let _ = stopped.changed().await;
        };
        let limits = http::ServeLimits::default();
        match tls {
            Some(tls) => tokio::spawn(http::serve_tls(listener, state, limits, tls, stop)),
            None => tokio::spawn(http::serve_with(listener, state, limits, stop)),
        }
    });
    ready.store(true, Ordering::SeqCst);

    shutdown.await;
    tracing::info!("shutting down");
    ready.store(false, Ordering::SeqCst);
    let _ = stop_http.send(true);
    if let Some(api) = api {
        match api.await {
            Ok(Err(err)) => tracing::warn!(error = %err, "HTTP API stopped with an error"),
            Err(err) => tracing::warn!(error = %err, "HTTP API task failed"),
            Ok(Ok(())) => {}
        }
    }
    sync.shutdown().await;
    bus.shutdown().await?;
    Ok(())
}

/// Binds the API's address from the configuration.
pub async fn bind_http(
    config: &ServiceConfig,
) -> Result<Option<tokio::net::TcpListener>, ServiceError> {
    match config.http {
        None => Ok(None),
        Some(addr) => tokio::net::TcpListener::bind(addr)
            .await
            .map(Some)
            .map_err(|source| ServiceError::Http {
                addr: addr.to_string(),
                source,
            }),
    }
}

/// Resolves on SIGINT or SIGTERM.
pub async fn signal() {
    let interrupt = tokio::signal::ctrl_c();
    #[cfg(unix)]
    {
        let mut terminate =
            match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
                Ok(stream) => stream,
                Err(err) => {
                    tracing::warn!(error = %err, "cannot listen for SIGTERM; SIGINT only");
                    let _ = interrupt.await;
                    return;
                }
            };
        tokio::select! {
            _ = interrupt => {}
            _ = terminate.recv() => {}
        }
    }
    #[cfg(not(unix))]
    {
        let _ = interrupt.await;
    }
}
