//! Operations endpoints: health, readiness, metrics, and the audit log.

use std::sync::atomic::Ordering;

use axum::extract::rejection::QueryRejection;
use axum::extract::{Query, State};
use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};

use super::auth::{Actor, AuditRead, Reader};
use super::error::ApiError;
use super::{with_store, ApiState};
use crate::store::{AuditEntry, MAX_AUDIT_PAGE};

/// Entries per audit page when the request gives no `limit`.
pub const DEFAULT_AUDIT_PAGE: usize = 50;

/// The Prometheus text exposition format's content type.
const PROMETHEUS_TEXT: &str = "text/plain; version=0.0.4; charset=utf-8";

/// The body of `/healthz` and `/readyz`.
#[derive(Debug, Serialize, ToSchema)]
pub struct Status {
    /// `ok` (healthz) or `ready` (readyz).
    pub status: &'static str,
}

/// Liveness: 200 whenever the process serves HTTP.
#[utoipa::path(
    get,
    path = "/healthz",
    operation_id = "healthz",
    tag = "operations",
    responses((status = 200, description = "The process is serving", body = Status))
)]
pub async fn healthz() -> Json<Status> {
    Json(Status { status: "ok" })
}

/// Readiness: 200 once the service has loaded its configuration and joined Zenoh; 503
/// before that, while it shuts down, and while it is overloaded (its decisions behind
/// `--decision-lag-budget-ms`, refusing new vehicles: the signal to add a shard).
#[utoipa::path(
    get,
    path = "/readyz",
    operation_id = "readyz",
    tag = "operations",
    responses(
        (status = 200, description = "Ready to control vehicles", body = Status),
        (status = 503, description = "Not ready: starting or stopping (`not_ready`), or overloaded and refusing new vehicles (`overloaded`)", body = super::ErrorBody),
    )
)]
pub async fn readyz(State(state): State<ApiState>) -> Response {
    if !state.ready.load(Ordering::Acquire) {
        ApiError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "not_ready",
            "the controller is starting or stopping",
        )
        .into_response()
    } else if state.metrics.overloaded.load(Ordering::Relaxed) {
        ApiError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "overloaded",
            "decisions are behind the lag budget: vehicles not yet served are refused",
        )
        .into_response()
    } else {
        Json(Status { status: "ready" }).into_response()
    }
}

/// The service's counters and gauges in the Prometheus text format.
#[utoipa::path(
    get,
    path = "/metrics",
    operation_id = "metrics",
    tag = "operations",
    responses(
        (status = 200, description = "Prometheus text exposition format 0.0.4",
            content_type = "text/plain; version=0.0.4", body = String),
        (status = 401, description = "No bearer token, when the controller runs with --api-reads-need-token", body = super::ErrorBody),
        (status = 403, description = "With --api-reads-need-token: a wrong token, no token configured, or a token without the read scope (`insufficient_scope`)", body = super::ErrorBody),
    ),
    security((), ("bearer" = []))
)]
pub async fn metrics(_reader: Reader, State(state): State<ApiState>) -> Response {
    let text = state.metrics.render(state.fleet.len());
    (
        [(
            header::CONTENT_TYPE,
            HeaderValue::from_static(PROMETHEUS_TEXT),
        )],
        text,
    )
        .into_response()
}

/// `GET /v1/audit` query.
#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct AuditQuery {
    /// Entries to return, newest first (default 50, at most 1000).
    pub limit: Option<usize>,
    /// Only entries older than this id: pass the previous page's `next_before`.
    pub before: Option<i64>,
}

/// `GET /v1/audit`.
#[derive(Debug, Serialize)]
pub struct AuditPage {
    pub entries: Vec<AuditEntry>,
    /// The `before` of the next (older) page; absent on the last page.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub next_before: Option<i64>,
}

/// The audit log, newest first: who changed which rule or the params, when, from what
/// to what. Needs a token: it names the operators.
#[utoipa::path(
    get,
    path = "/v1/audit",
    operation_id = "list_audit",
    tag = "operations",
    params(AuditQuery),
    responses(
        (status = 200, description = "One page of the audit log", body = super::openapi::AuditPageDoc),
        (status = 400, description = "Bad query string", body = super::ErrorBody),
        (status = 401, description = "No bearer token", body = super::ErrorBody),
        (status = 403, description = "Wrong token, no token configured, or a token without the scope this request needs (`insufficient_scope`, naming it in `scope`)", body = super::ErrorBody),
        (status = 500, description = "The audit log could not be read", body = super::ErrorBody),
    ),
    security(("bearer" = []))
)]
pub async fn audit(
    State(state): State<ApiState>,
    _actor: Actor<AuditRead>,
    query: Result<Query<AuditQuery>, QueryRejection>,
) -> Result<Json<AuditPage>, ApiError> {
    let Query(query) = query?;
    let limit = query
        .limit
        .unwrap_or(DEFAULT_AUDIT_PAGE)
        .min(MAX_AUDIT_PAGE);
    let before = query.before;
    let entries = with_store(&state, move |store, _| Ok(store.audit(limit, before)?)).await?;
    let next_before = match entries.last() {
        Some(last) if entries.len() == limit => Some(last.id),
        _ => None,
    };
    Ok(Json(AuditPage {
        entries,
        next_before,
    }))
}
