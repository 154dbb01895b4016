//! `/v1/vehicles`: what each vehicle this instance controls is doing, and why.

use std::collections::BTreeMap;
use std::convert::Infallible;
use std::sync::Arc;
use std::time::Duration;

use axum::extract::rejection::PathRejection;
use axum::extract::{Path, State};
use axum::http::StatusCode;
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::{Extension, Json};
use futures_util::Stream;
use serde::Serialize;
use tokio::sync::{watch, OwnedSemaphorePermit, Semaphore};

use super::auth::Reader;
use super::error::ApiError;
use super::ApiState;
use crate::fleet::VehicleSummary;

/// `GET /v1/vehicles`.
#[derive(Debug, Serialize)]
pub struct VehicleList {
    pub vehicles: Vec<VehicleSummary>,
}

/// Every vehicle, sorted by id: mode, the reason for it, perception age, last command.
#[utoipa::path(
    get,
    path = "/v1/vehicles",
    operation_id = "list_vehicles",
    tag = "vehicles",
    responses(
        (status = 200, description = "Every vehicle this instance controls", body = super::openapi::VehicleListDoc),
        (status = 401, description = "No bearer token, when the controller runs with --api-reads-need-token", body = super::ErrorBody),
        (status = 403, description = "With --api-reads-need-token: a wrong token, no token configured, or a token without the read scope (`insufficient_scope`)", body = super::ErrorBody),
    ),
    security((), ("bearer" = []))
)]
pub async fn list(_reader: Reader, State(state): State<ApiState>) -> Json<VehicleList> {
    let now = (state.now)();
    Json(VehicleList {
        vehicles: state.fleet.summaries(now),
    })
}

/// One vehicle.
#[utoipa::path(
    get,
    path = "/v1/vehicles/{id}",
    operation_id = "get_vehicle",
    tag = "vehicles",
    params(("id" = String, Path, description = "The vehicle id of its Zenoh keys")),
    responses(
        (status = 200, description = "The vehicle", body = super::openapi::VehicleDoc),
        (status = 400, description = "The path's percent-encoding is not UTF-8", body = super::ErrorBody),
        (status = 404, description = "This instance does not control such a vehicle", body = super::ErrorBody),
        (status = 401, description = "No bearer token, when the controller runs with --api-reads-need-token", body = super::ErrorBody),
        (status = 403, description = "With --api-reads-need-token: a wrong token, no token configured, or a token without the read scope (`insufficient_scope`)", body = super::ErrorBody),
    ),
    security((), ("bearer" = []))
)]
pub async fn get(
    _reader: Reader,
    State(state): State<ApiState>,
    path: Result<Path<String>, PathRejection>,
) -> Result<Json<VehicleSummary>, ApiError> {
    let Path(id) = path?;
    let now = (state.now)();
    // The fleet offers summaries of all vehicles; one operator request scanning them
    // costs far less than a control tick.
    state
        .fleet
        .summaries(now)
        .into_iter()
        .find(|vehicle| vehicle.vehicle_id == id)
        .map(Json)
        .ok_or_else(|| {
            let shown: String = id.chars().take(64).collect();
            ApiError::not_found(
                "unknown_vehicle",
                format!("this controller has no vehicle {shown:?} (it may be on another shard, or silent long enough to be forgotten)"),
            )
        })
}

/// How often [`events`] looks at the fleet for changes to send.
pub const EVENTS_INTERVAL: Duration = Duration::from_millis(250);

/// Most [`events`] streams served at once. Each looks at the whole fleet every
/// [`EVENTS_INTERVAL`]: a handful of consoles is what operators open, and the bound
/// keeps the streams' work small beside the control loop's, whatever clients do.
pub const MAX_EVENT_STREAMS: usize = 8;

/// A perception younger than this counts as live: the stream does not send a vehicle
/// again only because its perception age moved while it stays live, and a client ages
/// a vehicle that is not live itself, from the age it was last sent with.
pub const LIVE_PERCEPTION_S: f64 = 0.2;

/// The slots of [`MAX_EVENT_STREAMS`], shared by the router's handlers.
#[derive(Debug, Clone)]
pub struct EventStreams(pub Arc<Semaphore>);

impl Default for EventStreams {
    fn default() -> EventStreams {
        EventStreams(Arc::new(Semaphore::new(MAX_EVENT_STREAMS)))
    }
}

/// Ends every [`events`] stream when the server stops: a stream never ends by itself,
/// and the graceful shutdown waits for the responses in flight.
#[derive(Debug, Clone)]
pub struct StreamsClosing(pub watch::Receiver<()>);

/// One event's data: the vehicles that changed and the ids of those gone.
#[derive(Debug, Serialize)]
struct FleetChanges<'a> {
    vehicles: Vec<&'a VehicleSummary>,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    removed: Vec<&'a str>,
}

/// What a console shows of a vehicle, to tell whether it changed: everything but the
/// sequence number and the perception age (only whether it is live), with numbers to
/// the hundredth.
fn shown(vehicle: &VehicleSummary) -> serde_json::Value {
    fn round(value: &mut serde_json::Value) {
        match value {
            serde_json::Value::Number(n) if n.is_f64() => {
                if let Some(x) = n.as_f64() {
                    *value = serde_json::json!((x * 100.0).round() / 100.0);
                }
            }
            serde_json::Value::Array(items) => items.iter_mut().for_each(round),
            serde_json::Value::Object(fields) => fields.values_mut().for_each(round),
            _ => {}
        }
    }
    let mut value = serde_json::to_value(vehicle).unwrap_or(serde_json::Value::Null);
    if let Some(fields) = value.as_object_mut() {
        fields.remove("last_sequence");
        let live = vehicle
            .perception_age_s
            .is_some_and(|age| age < LIVE_PERCEPTION_S);
        fields.insert("perception_age_s".into(), serde_json::Value::Bool(live));
    }
    round(&mut value);
    value
}

struct Watcher {
    state: ApiState,
    closing: Option<watch::Receiver<()>>,
    interval: tokio::time::Interval,
    sent: BTreeMap<String, serde_json::Value>,
    first: bool,
    _slot: OwnedSemaphorePermit,
}

impl Watcher {
    /// The next event: the whole fleet first, then every [`EVENTS_INTERVAL`] what changed,
    /// when anything did; `None` when the server stops.
    async fn next(&mut self) -> Option<Event> {
        loop {
            let closing = &mut self.closing;
            let stopped = async move {
                match closing.as_mut() {
                    // The server drops the sender when it stops.
                    Some(closing) => while closing.changed().await.is_ok() {},
                    None => std::future::pending().await,
                }
            };
            tokio::select! {
                () = stopped => return None,
                _ = self.interval.tick() => {}
            }
            let now = (self.state.now)();
            let all = self.state.fleet.summaries(now);
            let mut next = BTreeMap::new();
            let mut changed = Vec::new();
            for vehicle in &all {
                let view = shown(vehicle);
                if self.first || self.sent.get(&vehicle.vehicle_id) != Some(&view) {
                    changed.push(vehicle);
                }
                next.insert(vehicle.vehicle_id.clone(), view);
            }
            let removed: Vec<&str> = self
                .sent
                .keys()
                .filter(|id| !next.contains_key(*id))
                .map(String::as_str)
                .collect();
            if !self.first && changed.is_empty() && removed.is_empty() {
                continue;
            }
            let kind = if self.first { "snapshot" } else { "changes" };
            let event = Event::default().event(kind).json_data(FleetChanges {
                vehicles: changed,
                removed,
            });
            self.first = false;
            self.sent = next;
            return match event {
                Ok(event) => Some(event),
                Err(err) => {
                    tracing::warn!(error = %err, "fleet event failed to serialize; stream ended");
                    None
                }
            };
        }
    }
}

/// `GET /v1/fleet/events`: the fleet as server-sent events, for the console. The
/// first event (`snapshot`) lists every vehicle as `GET /v1/vehicles` does; then,
/// every 250 ms in which anything a console shows changed, a `changes` event lists
/// the vehicles that changed and, in `removed`, the ids of those forgotten. A vehicle
/// whose perception is not live (older than 0.2 s) is sent when it stops being live,
/// not as its age grows: a client adds the time since. Comments keep the connection
/// alive every 15 s. Not in the OpenAPI document, which cannot describe a stream's
/// events (OpenAPI 3.1 has no schema for them); the reads' token rules apply.
pub async fn events(
    _reader: Reader,
    State(state): State<ApiState>,
    Extension(streams): Extension<EventStreams>,
    closing: Option<Extension<StreamsClosing>>,
) -> Result<Sse<impl Stream<Item = Result<Event, Infallible>>>, ApiError> {
    let slot = Arc::clone(&streams.0).try_acquire_owned().map_err(|_| {
        ApiError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "too_many_streams",
            format!("{MAX_EVENT_STREAMS} fleet event streams are open already; close one or read GET /v1/vehicles"),
        )
    })?;
    let mut interval = tokio::time::interval(EVENTS_INTERVAL);
    interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let watcher = Watcher {
        state,
        closing: closing.map(|Extension(StreamsClosing(closing))| closing),
        interval,
        sent: BTreeMap::new(),
        first: true,
        _slot: slot,
    };
    let stream = futures_util::stream::unfold(watcher, |mut watcher| async move {
        let event = watcher.next().await?;
        Some((Ok(event), watcher))
    });
    Ok(Sse::new(stream).keep_alive(KeepAlive::new().interval(Duration::from_secs(15))))
}
