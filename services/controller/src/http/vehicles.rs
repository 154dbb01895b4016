//! `/v1/vehicles`: what each vehicle this instance controls is doing, and why.

use axum::extract::rejection::PathRejection;
use axum::extract::{Path, State};
use axum::Json;
use serde::Serialize;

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
