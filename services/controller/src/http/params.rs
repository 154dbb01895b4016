//! `/v1/params`: the controller parameters, read and replaced as a whole.

use axum::extract::State;
use axum::response::Response;
use axum::Json;

use super::auth::{Actor, ParamsWrite, Reader};
use super::error::ApiError;
use super::extract::{IfMatch, JsonBody};
use super::{with_etag, with_store, ApiState, ConfigChange};
use crosswalk_law::policy::PolicyKind;
use crosswalk_law::ControllerParams;

/// The parameters in force. The body is exactly what a PUT takes, so a client can GET,
/// edit one field and PUT the document back with the ETag in `If-Match`.
#[utoipa::path(
    get,
    path = "/v1/params",
    operation_id = "get_params",
    tag = "params",
    responses(
        (status = 200, description = "The parameters in force", body = super::openapi::ParamsDoc,
            headers(("ETag" = String, description = "The parameters' revision, quoted (\"0\": the defaults)"))),
        (status = 401, description = "No bearer token, when the controller runs with --api-reads-need-token", body = super::ErrorBody),
        (status = 403, description = "With --api-reads-need-token: a wrong token, no token configured, or a token without the read scope (`insufficient_scope`)", body = super::ErrorBody),
    ),
    security((), ("bearer" = []))
)]
pub async fn get(_reader: Reader, State(state): State<ApiState>) -> Response {
    let settings = state.settings.snapshot();
    with_etag(settings.params_revision(), Json(*settings.params().get()))
}

/// Replaces the parameters. Every field but `policy` (default `hybrid`) is required and
/// the set is validated as a whole (e.g. `comfort_accel_mps2` must not exceed
/// `max_accel_mps2`); the first field out of range is named in a 422. With `policy`
/// `pomdp` the POMDP's table is loaded from the cache or solved before the answer.
/// Applies to every vehicle at its next control tick (a vehicle whose policy changes
/// starts the new policy with fresh memory).
#[utoipa::path(
    put,
    path = "/v1/params",
    operation_id = "put_params",
    tag = "params",
    params(("If-Match" = Option<String>, Header, description = "Write only if the parameters' ETag is still this one (or *)")),
    request_body(content = super::openapi::ParamsDoc, content_type = "application/json"),
    responses(
        (status = 200, description = "The new parameters", body = super::openapi::ParamsDoc,
            headers(("ETag" = String, description = "The new revision, quoted"))),
        (status = 400, description = "Not JSON, or a malformed If-Match", body = super::ErrorBody),
        (status = 401, description = "No bearer token", body = super::ErrorBody),
        (status = 403, description = "Wrong token, no token configured, or a token without the scope this request needs (`insufficient_scope`, naming it in `scope`)", body = super::ErrorBody),
        (status = 408, description = "The body did not arrive within the body read timeout (10 s); the connection is closed", body = super::ErrorBody),
        (status = 412, description = "Stale If-Match; the body has the current ETag", body = super::ErrorBody),
        (status = 413, description = "Body over 64 KiB", body = super::ErrorBody),
        (status = 415, description = "Not application/json", body = super::ErrorBody),
        (status = 422, description = "A field out of its range, or out of the range another field sets (comfort_accel_mps2 <= full_throttle_accel_mps2 <= max_accel_mps2); `field` names the first", body = super::ErrorBody,
            example = json!({"error": "invalid", "detail": "comfort_accel_mps2 = 50 is out of range: a finite number in (0, max_accel_mps2 = 9]", "field": "comfort_accel_mps2"})),
        (status = 500, description = "The configuration store failed; nothing was changed", body = super::ErrorBody),
    ),
    security(("bearer" = []))
)]
pub async fn put(
    State(state): State<ApiState>,
    Actor(actor, _): Actor<ParamsWrite>,
    if_match: IfMatch,
    JsonBody(raw): JsonBody<ControllerParams>,
) -> Result<Response, ApiError> {
    let params = raw
        .validate()
        .map_err(|err| ApiError::invalid(err.to_string(), Some(err.field)))?;
    let wall_ns = (state.now)().wall_ns;
    let actor_name = actor.clone();
    let revision = with_store(&state, move |store, state| {
        if params.policy == PolicyKind::Pomdp {
            // Loaded or solved here, before anything is written, so that the settings
            // swap below never waits for a solve and a POMDP that cannot be had is
            // refused rather than stored.
            let tables = state
                .settings
                .snapshot()
                .pomdp_tables()
                .cloned()
                .ok_or_else(|| {
                    ApiError::invalid("this instance has no POMDP tables", Some("policy"))
                })?;
            tables
                .policy_for(&params)
                .map_err(|err| ApiError::invalid(err.to_string(), Some("policy")))?;
        }
        let expected = if_match.expected(|| Ok(store.load()?.params_revision()))?;
        let revision = store.put_params(&raw, expected, &actor_name, wall_ns)?;
        state
            .settings
            .update(|current| current.with_params(params, revision));
        (state.on_change)(ConfigChange::ParamsSet {
            params: raw,
            revision,
        });
        Ok(revision)
    })
    .await?;
    tracing::info!(actor, revision, params = ?raw, "controller parameters written");
    Ok(with_etag(revision, Json(raw)))
}
