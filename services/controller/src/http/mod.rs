//! The operator HTTP API (axum): the right-of-way rules, the controller parameters, the
//! vehicles, the audit log, health, metrics and the OpenAPI document.
//!
//! | route | method | token | what |
//! | --- | --- | --- | --- |
//! | `/v1/rules` | GET | read* | every state's effective rule |
//! | `/v1/rules/{state}` | GET | read* | one state's rule, `ETag` = its revision |
//! | `/v1/rules/{state}` | PUT | rules.write | override it (body: a rule) |
//! | `/v1/rules/{state}/override` | GET | read* | the override, 404 while there is none |
//! | `/v1/rules/{state}/override` | DELETE | rules.write | remove it: the shipped row applies again (and is returned) |
//! | `/v1/params` | GET | read* | the controller parameters, `ETag` = their revision |
//! | `/v1/params` | PUT | params.write | replace them, validated as a whole |
//! | `/v1/vehicles`, `/v1/vehicles/{id}` | GET | read* | mode, reason, perception age, last command |
//! | `/v1/fleet/events` | GET | read* | the same as server-sent events: the fleet, then what changes |
//! | `/v1/audit?limit=&before=` | GET | audit.read | who changed what, newest first |
//! | `/healthz`, `/readyz` | GET | | liveness; readiness (503 until the service is ready) |
//! | `/metrics` | GET | read* | Prometheus text |
//! | `/openapi.json`, `/docs` | GET | | the OpenAPI 3.1 document, a page that renders it (its files at `/docs/{file}`) |
//! | `/console` | GET | | the operator's console (its files at `/console/{file}`) |
//!
//! The token column is the scope a request's token must grant. read*: only when the
//! controller runs with `--api-reads-need-token`; without it anyone who reaches the port
//! may read. Reading the audit log always needs a token: it names the token holders and
//! when they acted, which is for operators only.
//!
//! # Writes
//!
//! A write runs on the blocking pool with the store locked: the store's transaction
//! (fsynced before it returns), then [`Settings`] (what the control loop reads at its
//! next tick), then [`ApiState::on_change`] (the service publishes the change to other
//! instances), then the response. Doing all three under the store lock keeps their
//! order the store's order: two concurrent writes can never leave the settings at the
//! older one. `on_change` therefore runs on a blocking thread with the lock held: it
//! must be quick (hand the change to a channel) and must not call the API.
//!
//! # Concurrency
//!
//! Rules and params carry `ETag: "<revision>"` (the store's revision; 0 for a shipped
//! row or the default params). A PUT or DELETE with `If-Match` writes only if it names
//! the current revision, else 412 with the current ETag; `If-Match: *` or no header
//! writes unconditionally. The new ETag is on the write's response.
//!
//! # Connections
//!
//! [`serve`] closes a connection whose request line and headers have not all arrived
//! within [`HEADER_READ_TIMEOUT`] (a slow or silent client, or an idle keep-alive one),
//! and serves at most [`MAX_CONNECTIONS`] at once: clients that hold connections open
//! can delay other clients by at most the timeout, and cannot take the file descriptors
//! the control loop's Zenoh sessions and store need.

mod auth;
mod console;
mod error;
mod extract;
mod openapi;
mod ops;
mod params;
pub mod probe;
mod rules;
pub mod tls;
mod vehicles;

use std::future::Future;
use std::pin::pin;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use axum::extract::{DefaultBodyLimit, Request};
use axum::http::{Method, StatusCode};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::Router;
use serde::{Deserialize, Serialize};

pub use auth::{
    authorize, Actor, Scope, Scopes, TokenSource, Tokens, TokensError, MAX_NAME_LEN, MAX_TOKEN_LEN,
    MIN_TOKEN_LEN,
};
pub use error::{etag, ApiError, ErrorBody};
pub use extract::{
    parse_json, BodyReadTimeout, IfMatch, JsonBody, BODY_READ_TIMEOUT, MAX_BODY_BYTES,
};
pub use openapi::{openapi, ApiDoc, DOCS_HTML};
pub use ops::DEFAULT_AUDIT_PAGE;
pub use vehicles::{EVENTS_INTERVAL, LIVE_PERCEPTION_S, MAX_EVENT_STREAMS};

use crate::fleet::{Fleet, Now};
use crate::metrics::Metrics;
use crate::settings::{LiveSettings, Settings};
use crate::store::{Store, StoredConfig};
use crosswalk_law::rule_table::{RuleTable, StateCode};
use crosswalk_law::{ControllerParams, ParamsError, RightOfWayRule, RuleError};

/// Everything the handlers share. Cheap to clone (all `Arc`s).
#[derive(Clone)]
pub struct ApiState {
    /// The snapshot the control loop reads; writes replace it.
    pub settings: Arc<LiveSettings>,
    /// The durable store, called only from blocking tasks.
    pub store: Arc<Mutex<Store>>,
    pub fleet: Arc<Fleet>,
    pub metrics: Arc<Metrics>,
    pub tokens: Arc<TokenSource>,
    /// The service's clocks: `mono_ns` ages perceptions, `wall_ns` stamps audit entries.
    pub now: Arc<dyn Fn() -> Now + Send + Sync>,
    /// Called once per successful write, after the store and the settings, with the
    /// store lock held (see the module documentation).
    pub on_change: Arc<dyn Fn(ConfigChange) + Send + Sync>,
    /// `/readyz` answers 200 while this is true, 503 otherwise.
    pub ready: Arc<AtomicBool>,
    /// Whether reading the vehicles, rules, parameters and metrics needs a token with
    /// the `read` scope (`--api-reads-need-token`).
    pub reads_need_token: bool,
}

impl std::fmt::Debug for ApiState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ApiState")
            .field("settings", &self.settings)
            .field("fleet", &self.fleet)
            .field("tokens", &self.tokens)
            .field("ready", &self.ready)
            .field("reads_need_token", &self.reads_need_token)
            .finish_non_exhaustive()
    }
}

/// A configuration change an API write made, for the service to publish on
/// `<prefix>/config/...` as JSON so that other instances apply it too
/// ([`ConfigChange::apply_to`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum ConfigChange {
    /// `state_code`'s rule is now `rule`, at `revision`.
    RuleSet {
        #[serde(with = "state_code_text")]
        state_code: StateCode,
        rule: RightOfWayRule,
        revision: u64,
    },
    /// `state_code`'s override was removed (its shipped row applies again) by the write
    /// at `revision`; the state's own revision is 0 again.
    RuleDeleted {
        #[serde(with = "state_code_text")]
        state_code: StateCode,
        revision: u64,
    },
    /// The parameters are now `params`, at `revision`.
    ParamsSet {
        params: ControllerParams,
        revision: u64,
    },
}

/// Why a change or a stored configuration cannot be applied to [`Settings`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ApplyError {
    #[error("{0}")]
    Params(#[from] ParamsError),
    #[error("rule for {state_code}: {error}")]
    Rule {
        state_code: StateCode,
        error: RuleError,
    },
    #[error("{0} is not a state of the shipped rule table")]
    UnknownState(StateCode),
}

impl ConfigChange {
    /// The revision of the write that made this change.
    pub fn revision(&self) -> u64 {
        match *self {
            ConfigChange::RuleSet { revision, .. }
            | ConfigChange::RuleDeleted { revision, .. }
            | ConfigChange::ParamsSet { revision, .. } => revision,
        }
    }

    /// `settings` with this change applied, after validating it again (a change received
    /// from the bus is input from outside).
    pub fn apply_to(&self, settings: &Settings) -> Result<Settings, ApplyError> {
        match self {
            ConfigChange::RuleSet {
                state_code,
                rule,
                revision,
            } => {
                settings
                    .rule(*state_code)
                    .ok_or(ApplyError::UnknownState(*state_code))?;
                rule.validate().map_err(|error| ApplyError::Rule {
                    state_code: *state_code,
                    error,
                })?;
                Ok(settings.with_rule(*state_code, *rule, *revision))
            }
            ConfigChange::RuleDeleted { state_code, .. } => {
                settings
                    .rule(*state_code)
                    .ok_or(ApplyError::UnknownState(*state_code))?;
                Ok(settings.without_rule(*state_code))
            }
            ConfigChange::ParamsSet { params, revision } => {
                Ok(settings.with_params(params.validate()?, *revision))
            }
        }
    }
}

/// `StateCode` as its two-letter text (it has no `Deserialize` of its own).
mod state_code_text {
    use serde::{Deserialize, Deserializer, Serializer};

    use crosswalk_law::rule_table::StateCode;

    pub fn serialize<S: Serializer>(code: &StateCode, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.serialize_str(code.as_str())
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(deserializer: D) -> Result<StateCode, D::Error> {
        let text = String::deserialize(deserializer)?;
        StateCode::parse(&text).map_err(serde::de::Error::custom)
    }
}

/// The settings a service starts with: the shipped table, the stored overrides and, if
/// any were stored, the stored params (else `default_params`), each at its stored
/// revision, so that ETags survive a restart.
pub fn settings_from_store(
    shipped: Arc<RuleTable>,
    stored: &StoredConfig,
    default_params: ControllerParams,
) -> Result<Settings, ApplyError> {
    let mut settings = Settings::new(Arc::clone(&shipped), default_params.validate()?);
    for (&code, stored_rule) in &stored.rules {
        if shipped.get(code).is_none() {
            return Err(ApplyError::UnknownState(code));
        }
        stored_rule
            .value
            .validate()
            .map_err(|error| ApplyError::Rule {
                state_code: code,
                error,
            })?;
        settings = settings.with_rule(code, stored_rule.value, stored_rule.revision);
    }
    if let Some(params) = &stored.params {
        settings = settings.with_params(params.value.validate()?, params.revision);
    }
    Ok(settings)
}

/// The API's routes, with JSON 404 and 405 fallbacks, the body limit and request logs.
pub fn router(state: ApiState) -> Router {
    Router::new()
        .route("/v1/rules", get(rules::list))
        .route("/v1/rules/{state}", get(rules::get).put(rules::put))
        .route(
            "/v1/rules/{state}/override",
            get(rules::get_override).delete(rules::delete),
        )
        .route("/v1/params", get(params::get).put(params::put))
        .route("/v1/vehicles", get(vehicles::list))
        .route("/v1/fleet/events", get(vehicles::events))
        .route("/v1/vehicles/{id}", get(vehicles::get))
        .route("/v1/audit", get(ops::audit))
        .route("/healthz", get(ops::healthz))
        .route("/readyz", get(ops::readyz))
        .route("/metrics", get(ops::metrics))
        .route("/openapi.json", get(openapi::json))
        .route("/docs", get(openapi::docs))
        .route("/docs/{file}", get(openapi::docs_asset))
        .route("/console", get(console::page))
        .route("/console/", get(console::page_with_slash))
        .route("/console/{file}", get(console::file))
        // After the routes: it applies to the method routers registered before it.
        .method_not_allowed_fallback(method_not_allowed)
        .fallback(not_found)
        .layer(DefaultBodyLimit::max(MAX_BODY_BYTES))
        .layer(axum::Extension(vehicles::EventStreams::default()))
        .layer(middleware::from_fn(log_request))
        .with_state(state)
}

/// How long a client may take to send a request's line and headers, counted from when
/// the server starts waiting for them (on a new connection, or on a keep-alive one after
/// its last answer); then the connection is closed. Without it a client that sends
/// slowly, or never (slowloris), holds its connection forever. The API's clients
/// (operators, scrapers, probes) send a request head in one packet: 10 s is generous.
pub const HEADER_READ_TIMEOUT: Duration = Duration::from_secs(10);

/// Most connections served at once; further ones wait in the listen backlog until one
/// closes. Bounds the file descriptors and memory the API can take from the rest of the
/// process, whatever clients do; with [`HEADER_READ_TIMEOUT`], a slot held by a client
/// that sends nothing frees within the timeout.
pub const MAX_CONNECTIONS: usize = 256;

/// The connection limits of [`serve_with`]; [`serve`] uses the defaults
/// ([`HEADER_READ_TIMEOUT`], [`BODY_READ_TIMEOUT`], [`MAX_CONNECTIONS`]). Tests shorten
/// them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ServeLimits {
    pub header_read_timeout: Duration,
    /// How long a handler waits for a JSON body ([`BODY_READ_TIMEOUT`]).
    pub body_read_timeout: Duration,
    /// At least 1.
    pub max_connections: usize,
}

impl Default for ServeLimits {
    fn default() -> ServeLimits {
        ServeLimits {
            header_read_timeout: HEADER_READ_TIMEOUT,
            body_read_timeout: BODY_READ_TIMEOUT,
            max_connections: MAX_CONNECTIONS,
        }
    }
}

/// Serves the API on `listener` until `shutdown` completes, then stops accepting and
/// waits for the requests in flight (graceful shutdown).
pub async fn serve(
    listener: tokio::net::TcpListener,
    state: ApiState,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    serve_with(listener, state, ServeLimits::default(), shutdown).await
}

/// [`serve`] with the given connection limits.
///
/// HTTP/1.1 only: each connection is hyper's HTTP/1 server (the workspace builds axum
/// and hyper without HTTP/2). The loop takes a connection slot before it accepts, so at
/// the limit new connections wait in the kernel's backlog rather than being accepted
/// and dropped.
pub async fn serve_with(
    listener: tokio::net::TcpListener,
    state: ApiState,
    limits: ServeLimits,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    serve_on(listener, state, limits, None, shutdown).await
}

/// [`serve_with`] over TLS: each connection's handshake, with the certificate in force
/// when it starts, must end within [`ServeLimits::header_read_timeout`], as a request's
/// head must, else the connection is closed.
pub async fn serve_tls(
    listener: tokio::net::TcpListener,
    state: ApiState,
    limits: ServeLimits,
    tls: Arc<tls::ApiTls>,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    serve_on(listener, state, limits, Some(tls), shutdown).await
}

async fn serve_on(
    listener: tokio::net::TcpListener,
    state: ApiState,
    limits: ServeLimits,
    tls: Option<Arc<tls::ApiTls>>,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    if let Ok(addr) = listener.local_addr() {
        let scheme = if tls.is_some() { "https" } else { "http" };
        tracing::info!(%addr, scheme, ?limits, "operator HTTP API listening");
    }
    let slots = Arc::new(tokio::sync::Semaphore::new(limits.max_connections.max(1)));
    // Dropping the sender tells every connection to finish its request and close.
    let (closing, closing_seen) = tokio::sync::watch::channel(());
    let app = router(state)
        .layer(axum::Extension(BodyReadTimeout(limits.body_read_timeout)))
        .layer(axum::Extension(vehicles::StreamsClosing(
            closing_seen.clone(),
        )));
    let mut connections = tokio::task::JoinSet::new();
    let mut shutdown = pin!(shutdown);
    loop {
        let slot = tokio::select! {
            () = &mut shutdown => break,
            slot = Arc::clone(&slots).acquire_owned() => match slot {
                Ok(slot) => slot,
                // Unreachable: the semaphore is never closed.
                Err(_) => break,
            },
        };
        let stream = tokio::select! {
            () = &mut shutdown => break,
            accepted = listener.accept() => match accepted {
                Ok((stream, _peer)) => stream,
                Err(err) if is_connection_error(&err) => continue,
                Err(err) => {
                    // Out of file descriptors, most likely: accepting again at once
                    // would spin. Wait, as axum::serve and hyper's examples do.
                    tracing::warn!(error = %err, "operator HTTP API cannot accept; retrying in 1 s");
                    tokio::select! {
                        () = &mut shutdown => break,
                        () = tokio::time::sleep(Duration::from_secs(1)) => continue,
                    }
                }
            },
        };
        // Forget the connections that have ended, so the set holds only live ones.
        while connections.try_join_next().is_some() {}
        let (app, closing) = (app.clone(), closing_seen.clone());
        let timeout = limits.header_read_timeout;
        match &tls {
            None => {
                connections.spawn(serve_connection(stream, app, timeout, closing, slot));
            }
            Some(tls) => {
                let acceptor = tls.acceptor();
                connections.spawn(async move {
                    let mut stopping = closing.clone();
                    let handshake = tokio::select! {
                        handshake = tokio::time::timeout(timeout, acceptor.accept(stream)) => handshake,
                        _ = stopping.changed() => return,
                    };
                    match handshake {
                        Ok(Ok(stream)) => {
                            serve_connection(stream, app, timeout, closing, slot).await;
                        }
                        // A client that does not speak TLS, or distrusts the certificate.
                        Ok(Err(err)) => {
                            tracing::debug!(error = %err, "operator API TLS handshake failed");
                        }
                        Err(_) => tracing::debug!("operator API TLS handshake timed out"),
                    }
                });
            }
        }
    }
    drop(listener);
    drop(closing);
    while connections.join_next().await.is_some() {}
    tracing::info!("operator HTTP API stopped");
    Ok(())
}

/// Errors of one incoming connection, not of the listener: accept the next one.
fn is_connection_error(err: &std::io::Error) -> bool {
    matches!(
        err.kind(),
        std::io::ErrorKind::ConnectionRefused
            | std::io::ErrorKind::ConnectionAborted
            | std::io::ErrorKind::ConnectionReset
    )
}

/// Serves one connection until the client closes it, the header read times out, or
/// `closing` says the server stops (then the request in flight is finished first).
/// `_slot` is the connection's place under [`ServeLimits::max_connections`], given back
/// when this returns.
async fn serve_connection<S>(
    stream: S,
    app: Router,
    header_read_timeout: Duration,
    mut closing: tokio::sync::watch::Receiver<()>,
    _slot: tokio::sync::OwnedSemaphorePermit,
) where
    S: tokio::io::AsyncRead + tokio::io::AsyncWrite + Unpin + Send + 'static,
{
    let mut builder = hyper::server::conn::http1::Builder::new();
    builder
        .timer(hyper_util::rt::TokioTimer::new())
        .header_read_timeout(header_read_timeout);
    let connection = builder.serve_connection(
        hyper_util::rt::TokioIo::new(stream),
        hyper_util::service::TowerToHyperService::new(app),
    );
    let mut connection = pin!(connection);
    let result = tokio::select! {
        result = connection.as_mut() => result,
        _ = closing.changed() => {
            connection.as_mut().graceful_shutdown();
            connection.await
        }
    };
    if let Err(err) = result {
        // A client that went away or was too slow: nothing the operator must act on.
        tracing::debug!(error = %err, "operator HTTP connection ended");
    }
}

async fn not_found() -> ApiError {
    ApiError::not_found(
        "not_found",
        "no such route; GET /openapi.json lists the API",
    )
}

async fn method_not_allowed(method: Method) -> ApiError {
    ApiError::new(
        StatusCode::METHOD_NOT_ALLOWED,
        "method_not_allowed",
        format!("{method} is not allowed on this route; the Allow header lists what is"),
    )
}

/// One log line per request: writes and failures at info or above, reads at debug.
/// Never logs headers (the token is in one) or bodies.
async fn log_request(req: Request, next: Next) -> Response {
    let method = req.method().clone();
    // The path is the client's: bound what goes into the log.
    let path: String = req.uri().path().chars().take(200).collect();
    let started = Instant::now();
    let response = next.run(req).await;
    let status = response.status().as_u16();
    let elapsed_ms = started.elapsed().as_secs_f64() * 1e3;
    let write = !matches!(method, Method::GET | Method::HEAD | Method::OPTIONS);
    if response.status().is_server_error() {
        tracing::warn!(%method, path, status, elapsed_ms, "http request failed");
    } else if write || response.status().is_client_error() {
        tracing::info!(%method, path, status, elapsed_ms, "http request");
    } else {
        tracing::debug!(%method, path, status, elapsed_ms, "http request");
    }
    response
}

fn lock_store(store: &Mutex<Store>) -> MutexGuard<'_, Store> {
    // A panic while holding the lock happened outside any SQLite transaction or inside
    // one that was rolled back when it unwound: the connection is still sound.
    match store.lock() {
        Ok(guard) => guard,
        Err(poisoned) => poisoned.into_inner(),
    }
}

/// Runs `work` on the blocking pool with the store locked (the store is synchronous
/// SQLite). The work runs to completion even if the client goes away meanwhile, so a
/// write is never half done: store, settings and `on_change` all happen, or none does.
async fn with_store<T, F>(state: &ApiState, work: F) -> Result<T, ApiError>
where
    T: Send + 'static,
    F: FnOnce(&mut Store, &ApiState) -> Result<T, ApiError> + Send + 'static,
{
    let state = state.clone();
    tokio::task::spawn_blocking(move || {
        let mut store = lock_store(&state.store);
        work(&mut store, &state)
    })
    .await
    .map_err(|err| {
        tracing::error!(error = %err, "operator API store task failed");
        ApiError::internal("the request's store task failed; see the controller's log")
    })?
}

/// A JSON response with an `ETag`.
fn with_etag(revision: u64, body: impl IntoResponse) -> Response {
    (
        [(axum::http::header::ETAG, error::etag_value(revision))],
        body,
    )
        .into_response()
}
