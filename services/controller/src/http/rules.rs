//! `/v1/rules` and `/v1/rules/{state}`: the effective right-of-way rules and their
//! operator overrides.

use axum::extract::rejection::PathRejection;
use axum::extract::{Path, State};
use axum::response::Response;
use axum::Json;
use serde::Serialize;

use super::auth::{Actor, Reader, RulesWrite};
use super::error::{not_upper_case, unknown_state, ApiError};
use super::extract::{IfMatch, JsonBody};
use super::{with_etag, with_store, ApiState, ConfigChange};
use crate::settings::EffectiveRule;
use crosswalk_law::rule_table::StateCode;
use crosswalk_law::RightOfWayRule;

/// `GET /v1/rules`.
#[derive(Debug, Serialize)]
pub struct RuleList {
    pub rules: Vec<EffectiveRule>,
}

/// The state a path names, if the rule table has it. A path names a state by its code
/// as the document's enum lists it, upper case: one resource has one URL, and a client
/// that sends `ca` learns the code it meant.
fn known_state(
    state: &ApiState,
    path: Result<Path<String>, PathRejection>,
) -> Result<StateCode, ApiError> {
    let Path(text) = path?;
    let code = StateCode::parse(&text).map_err(|_| unknown_state(&text))?;
    if state.settings.snapshot().rule(code).is_none() {
        return Err(unknown_state(&text));
    }
    if code.as_str() != text {
        return Err(not_upper_case(&text, code));
    }
    Ok(code)
}

fn rule_response(rule: EffectiveRule) -> Response {
    with_etag(rule.revision, Json(rule))
}

/// Every state's effective rule, in state-code order.
#[utoipa::path(
    get,
    path = "/v1/rules",
    operation_id = "list_rules",
    tag = "rules",
    responses(
        (status = 200, description = "The 51 effective rules", body = super::openapi::RuleListDoc),
        (status = 401, description = "No bearer token, when the controller runs with --api-reads-need-token", body = super::ErrorBody),
        (status = 403, description = "With --api-reads-need-token: a wrong token, no token configured, or a token without the read scope (`insufficient_scope`)", body = super::ErrorBody),
    ),
    security((), ("bearer" = []))
)]
pub async fn list(_reader: Reader, State(state): State<ApiState>) -> Json<RuleList> {
    Json(RuleList {
        rules: state.settings.snapshot().rules(),
    })
}

/// One state's effective rule.
#[utoipa::path(
    get,
    path = "/v1/rules/{state}",
    operation_id = "get_rule",
    tag = "rules",
    params(("state" = String, Path, description = "Two-letter USPS code, upper case (CA, DC)")),
    responses(
        (status = 200, description = "The rule in force", body = super::openapi::EffectiveRuleDoc,
            headers(("ETag" = String, description = "The rule's revision, quoted (\"0\": the shipped row)"))),
        (status = 400, description = "The path's percent-encoding is not UTF-8", body = super::ErrorBody),
        (status = 404, description = "Not an upper-case state code of the table (`unknown_state`; for a lower-case one the detail names the code meant)", body = super::ErrorBody),
        (status = 401, description = "No bearer token, when the controller runs with --api-reads-need-token", body = super::ErrorBody),
        (status = 403, description = "With --api-reads-need-token: a wrong token, no token configured, or a token without the read scope (`insufficient_scope`)", body = super::ErrorBody),
    ),
    security((), ("bearer" = []))
)]
pub async fn get(
    _reader: Reader,
    State(state): State<ApiState>,
    path: Result<Path<String>, PathRejection>,
) -> Result<Response, ApiError> {
    let code = known_state(&state, path)?;
    let rule = state
        .settings
        .snapshot()
        .rule(code)
        .ok_or_else(|| unknown_state(code.as_str()))?;
    Ok(rule_response(rule))
}

/// A state's override, while it has one: the same representation as its effective rule.
/// The override is a resource of its own so that removing it (`DELETE`) leaves nothing
/// at this URL, while the state's rule (the shipped row again) stays at its own.
#[utoipa::path(
    get,
    path = "/v1/rules/{state}/override",
    operation_id = "get_rule_override",
    tag = "rules",
    params(("state" = String, Path, description = "Two-letter USPS code, upper case")),
    responses(
        (status = 200, description = "The override in force", body = super::openapi::EffectiveRuleDoc,
            headers(("ETag" = String, description = "The override's revision, quoted"))),
        (status = 400, description = "The path's percent-encoding is not UTF-8", body = super::ErrorBody),
        (status = 404, description = "Not an upper-case state code of the table (`unknown_state`), or a state without an override (`no_override`)", body = super::ErrorBody),
        (status = 401, description = "No bearer token, when the controller runs with --api-reads-need-token", body = super::ErrorBody),
        (status = 403, description = "With --api-reads-need-token: a wrong token, no token configured, or a token without the read scope (`insufficient_scope`)", body = super::ErrorBody),
    ),
    security((), ("bearer" = []))
)]
pub async fn get_override(
    _reader: Reader,
    State(state): State<ApiState>,
    path: Result<Path<String>, PathRejection>,
) -> Result<Response, ApiError> {
    let code = known_state(&state, path)?;
    match state.settings.snapshot().rule(code) {
        Some(rule) if rule.overridden => Ok(rule_response(rule)),
        _ => Err(ApiError::not_found(
            "no_override",
            format!("{code} has no override: its shipped row applies (GET /v1/rules/{code})"),
        )),
    }
}

/// Overrides a state's rule. The change applies to every vehicle at its next control
/// tick, is stored durably before the response, and is recorded in the audit log.
#[utoipa::path(
    put,
    path = "/v1/rules/{state}",
    operation_id = "put_rule",
    tag = "rules",
    params(
        ("state" = String, Path, description = "Two-letter USPS code, upper case"),
        ("If-Match" = Option<String>, Header, description = "Write only if the rule's ETag is still this one (or *)"),
    ),
    request_body(content = super::openapi::RuleDoc, content_type = "application/json",
        example = json!({"obligation": "stop", "zone": {"kind": "half_roadway", "extra_lane": true, "extra_margin_m": 0.0}})),
    responses(
        (status = 200, description = "The new effective rule", body = super::openapi::EffectiveRuleDoc,
            headers(("ETag" = String, description = "The new revision, quoted"))),
        (status = 400, description = "Not JSON, a malformed If-Match, or a path whose percent-encoding is not UTF-8", body = super::ErrorBody),
        (status = 401, description = "No bearer token", body = super::ErrorBody),
        (status = 403, description = "Wrong token, no token configured, or a token without the scope this request needs (`insufficient_scope`, naming it in `scope`)", body = super::ErrorBody),
        (status = 404, description = "Not an upper-case state code of the table (`unknown_state`; for a lower-case one the detail names the code meant)", body = super::ErrorBody),
        (status = 408, description = "The body did not arrive within the body read timeout (10 s); the connection is closed", body = super::ErrorBody),
        (status = 412, description = "Stale If-Match; the body has the current ETag", body = super::ErrorBody),
        (status = 413, description = "Body over 64 KiB", body = super::ErrorBody),
        (status = 415, description = "Not application/json", body = super::ErrorBody),
        (status = 422, description = "Invalid rule; `field` names the field", body = super::ErrorBody),
        (status = 500, description = "The configuration store failed; nothing was changed", body = super::ErrorBody),
    ),
    security(("bearer" = []))
)]
pub async fn put(
    State(state): State<ApiState>,
    Actor(actor, _): Actor<RulesWrite>,
    path: Result<Path<String>, PathRejection>,
    if_match: IfMatch,
    body: Result<JsonBody<RightOfWayRule>, ApiError>,
) -> Result<Response, ApiError> {
    // The state first: a PUT to an unknown state is 404 whatever its body.
    let code = known_state(&state, path)?;
    let JsonBody(rule) = body?;
    rule.validate()
        .map_err(|err| ApiError::invalid(err.to_string(), Some(err.field)))?;
    let wall_ns = (state.now)().wall_ns;
    let actor_name = actor.clone();
    let effective = with_store(&state, move |store, state| {
        let expected = if_match.expected(|| Ok(store.load()?.rule_revision(code)))?;
        let revision = store.put_rule(code, &rule, expected, &actor_name, wall_ns)?;
        let settings = state
            .settings
            .update(|current| current.with_rule(code, rule, revision));
        (state.on_change)(ConfigChange::RuleSet {
            state_code: code,
            rule,
            revision,
        });
        settings
            .rule(code)
            .ok_or_else(|| ApiError::internal("the rule vanished from the settings"))
    })
    .await?;
    tracing::info!(actor, state = %code, revision = effective.revision, rule = ?effective.rule, "rule override written");
    Ok(rule_response(effective))
}

/// Removes a state's override, restoring its shipped row, and returns that row (at
/// revision 0). Deleting an override that is not there changes nothing.
#[utoipa::path(
    delete,
    path = "/v1/rules/{state}/override",
    operation_id = "delete_rule_override",
    tag = "rules",
    params(
        ("state" = String, Path, description = "Two-letter USPS code, upper case"),
        ("If-Match" = Option<String>, Header, description = "Delete only if the rule's ETag is still this one (or *)"),
    ),
    responses(
        (status = 200, description = "The shipped rule, in force again", body = super::openapi::EffectiveRuleDoc,
            headers(("ETag" = String, description = "\"0\": the shipped row"))),
        (status = 400, description = "A malformed If-Match, or a path whose percent-encoding is not UTF-8", body = super::ErrorBody),
        (status = 401, description = "No bearer token", body = super::ErrorBody),
        (status = 403, description = "Wrong token, no token configured, or a token without the scope this request needs (`insufficient_scope`, naming it in `scope`)", body = super::ErrorBody),
        (status = 404, description = "Not an upper-case state code of the table (`unknown_state`; for a lower-case one the detail names the code meant)", body = super::ErrorBody),
        (status = 412, description = "Stale If-Match; the body has the current ETag", body = super::ErrorBody),
        (status = 500, description = "The configuration store failed; nothing was changed", body = super::ErrorBody),
    ),
    security(("bearer" = []))
)]
pub async fn delete(
    State(state): State<ApiState>,
    Actor(actor, _): Actor<RulesWrite>,
    path: Result<Path<String>, PathRejection>,
    if_match: IfMatch,
) -> Result<Response, ApiError> {
    let code = known_state(&state, path)?;
    let wall_ns = (state.now)().wall_ns;
    let actor_name = actor.clone();
    let (effective, deleted) = with_store(&state, move |store, state| {
        // Whether there is an override to delete: a delete of the shipped row writes
        // nothing, so there is no change to publish.
        let config = store.load()?;
        let had_override = config.rules.contains_key(&code);
        let expected = if_match.expected(|| Ok(config.rule_revision(code)))?;
        let revision = store.delete_rule(code, expected, &actor_name, wall_ns)?;
        let settings = state.settings.update(|current| current.without_rule(code));
        if had_override {
            (state.on_change)(ConfigChange::RuleDeleted {
                state_code: code,
                revision,
            });
        }
        let effective = settings
            .rule(code)
            .ok_or_else(|| ApiError::internal("the rule vanished from the settings"))?;
        Ok((effective, had_override.then_some(revision)))
    })
    .await?;
    match deleted {
        Some(revision) => {
            tracing::info!(actor, state = %code, revision, "rule override removed, shipped row restored")
        }
        None => tracing::debug!(actor, state = %code, "delete of a state without an override"),
    }
    Ok(rule_response(effective))
}
