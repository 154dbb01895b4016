//! The OpenAPI document, generated from the handlers' `#[utoipa::path]` annotations,
//! and `/docs`, a page that renders it with Swagger UI served from the binary.
//!
//! The law's types live in `crosswalk-law`, which knows nothing of HTTP, so their
//! schemas are described here by mirror types (`*Doc`, never built, only read by
//! `utoipa`). schemathesis (`tests/tests/suite/api_conformance.rs`) checks every
//! response against its mirror, so a field added to the law without its mirror fails
//! the tests.
//!
//! The mirrors state the validators' ranges as `minimum`/`maximum` (a generated client
//! can check them before sending) and `deny_unknown_fields` as `additionalProperties:
//! false`. schemathesis's coverage phase sends values at and just outside every
//! documented bound, so a bound here that drifts from its validator fails the tests.

// The mirrors only describe JSON; nothing constructs them.
#![allow(dead_code)]

use std::sync::{Arc, OnceLock};

use axum::extract::Path;

use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{Html, IntoResponse, Response};
use utoipa::openapi::path::ParameterIn;
use utoipa::openapi::schema::{AdditionalProperties, Schema, SchemaType, Type};
use utoipa::openapi::security::{Http, HttpAuthScheme, SecurityScheme};
use utoipa::openapi::RefOr;
use utoipa::{Modify, OpenApi, ToSchema};

use super::error::{ApiError, ErrorBody};
use super::extract::IF_MATCH_PATTERN;
use super::ops::Status;
use crosswalk_law::rule_table::RuleTable;

#[derive(OpenApi)]
#[openapi(
    info(
        title = "crosswalk controller operator API",
        description = "Configure the per-state right-of-way rules and the controller \
            parameters, watch the vehicles, read the audit log. Writes need \
            `Authorization: Bearer <token>`; rules and params carry an `ETag` for \
            `If-Match`. Errors are `{\"error\": code, \"detail\": sentence}`."
    ),
    paths(
        super::rules::list,
        super::rules::get,
        super::rules::put,
        super::rules::get_override,
        super::rules::delete,
        super::params::get,
        super::params::put,
        super::vehicles::list,
        super::vehicles::get,
        super::ops::audit,
        super::ops::healthz,
        super::ops::readyz,
        super::ops::metrics,
        json,
        docs,
        super::console::page,
    ),
    components(schemas(
        ErrorBody,
        Status,
        RuleDoc,
        ZoneDoc,
        ObligationDoc,
        EffectiveRuleDoc,
        ShippedRuleDoc,
        RuleListDoc,
        ParamsDoc,
        DecisionProfileDoc,
        PolicyKindDoc,
        VehicleDoc,
        VehicleListDoc,
        ModeDoc,
        AuditEntryDoc,
        AuditPageDoc,
    )),
    modifiers(&BearerScheme, &ClosedZoneKinds, &EnforcedFormats),
    tags(
        (name = "rules", description = "Right-of-way rules: the shipped table and operator overrides"),
        (name = "params", description = "Controller parameters"),
        (name = "vehicles", description = "Vehicles this instance controls"),
        (name = "operations", description = "Health, readiness, metrics, audit log"),
    )
)]
pub struct ApiDoc;

struct BearerScheme;

impl Modify for BearerScheme {
    fn modify(&self, openapi: &mut utoipa::openapi::OpenApi) {
        let components = openapi.components.get_or_insert_with(Default::default);
        components.add_security_scheme(
            "bearer",
            SecurityScheme::Http(Http::new(HttpAuthScheme::Bearer)),
        );
    }
}

/// Marks every kind of `Zone` `additionalProperties: false`, as the API refuses a field a
/// kind does not have. utoipa carries `deny_unknown_fields` to structs but not into the
/// variants of a tagged enum.
struct ClosedZoneKinds;

impl Modify for ClosedZoneKinds {
    fn modify(&self, openapi: &mut utoipa::openapi::OpenApi) {
        let Some(components) = openapi.components.as_mut() else {
            return;
        };
        if let Some(RefOr::T(Schema::OneOf(kinds))) = components.schemas.get_mut("Zone") {
            for kind in &mut kinds.items {
                if let RefOr::T(Schema::Object(object)) = kind {
                    object.additional_properties =
                        Some(Box::new(AdditionalProperties::FreeForm(false)));
                }
            }
        }
    }
}

/// States in the document what the server enforces of its path and header parameters,
/// from the same definitions the server checks them with: the state codes of the
/// shipped rule table (an enum, so a client can list them) and the `If-Match` grammar.
struct EnforcedFormats;

impl Modify for EnforcedFormats {
    fn modify(&self, openapi: &mut utoipa::openapi::OpenApi) {
        let codes: Vec<serde_json::Value> = RuleTable::shipped()
            .iter()
            .map(|row| serde_json::Value::from(row.state_code.as_str()))
            .collect();
        for item in openapi.paths.paths.values_mut() {
            let operations = [&mut item.get, &mut item.put, &mut item.delete];
            for operation in operations.into_iter().flatten() {
                for parameter in operation.parameters.iter_mut().flatten() {
                    let Some(RefOr::T(Schema::Object(schema))) = parameter.schema.as_mut() else {
                        continue;
                    };
                    match (parameter.name.as_str(), &parameter.parameter_in) {
                        ("state", ParameterIn::Path) => {
                            schema.enum_values = Some(codes.clone());
                        }
                        ("If-Match", ParameterIn::Header) => {
                            // A header is absent or text; `null` is not a header value.
                            schema.schema_type = SchemaType::Type(Type::String);
                            schema.pattern = Some(IF_MATCH_PATTERN.to_owned());
                        }
                        _ => {}
                    }
                }
            }
        }
    }
}

/// OpenAPI links from the lists to the items they name, so a client (and a stateful
/// tester) can go from `GET /v1/vehicles` to one vehicle, from `GET /v1/rules` to one
/// state's rule and its override, and from an `ETag` to a conditional write. Added to the JSON: utoipa 5 serializes a `Link`'s fields in snake
/// case (`operation_id`), which no OpenAPI tool reads.
fn add_links(document: &mut serde_json::Value) {
    let link = |operation_id: &str, parameters: serde_json::Value, description: &str| {
        serde_json::json!({
            "operationId": operation_id,
            "parameters": parameters,
            "description": description,
        })
    };
    let vehicle = "$response.body#/vehicles/0/vehicle_id";
    let listed = "$response.body#/rules/0/state_code";
    let this = "$response.body#/state_code";
    let etag = "$response.header.ETag";
    let links = [
        (
            "/v1/vehicles",
            "get",
            serde_json::json!({
                "get_vehicle": link("get_vehicle", serde_json::json!({"id": vehicle}), "The first vehicle listed"),
            }),
        ),
        (
            "/v1/rules",
            "get",
            serde_json::json!({
                "get_rule": link("get_rule", serde_json::json!({"state": listed}), "The first state listed"),
                "put_rule": link("put_rule", serde_json::json!({"state": listed}), "Override the first state listed"),
                "get_rule_override": link("get_rule_override", serde_json::json!({"state": listed}), "The first state's override"),
            }),
        ),
        (
            "/v1/rules/{state}",
            "get",
            serde_json::json!({
                "put_rule_if_match": link(
                    "put_rule",
                    serde_json::json!({"state": this, "header.If-Match": etag}),
                    "Override this rule if it is still the revision read",
                ),
            }),
        ),
        (
            "/v1/rules/{state}",
            "put",
            serde_json::json!({
                "get_rule": link("get_rule", serde_json::json!({"state": this}), "Read the rule written"),
                "get_rule_override": link("get_rule_override", serde_json::json!({"state": this}), "Read the override written"),
                "delete_rule_override_if_match": link(
                    "delete_rule_override",
                    serde_json::json!({"state": this, "header.If-Match": etag}),
                    "Remove the override if it is still the one written",
                ),
            }),
        ),
        (
            "/v1/rules/{state}/override",
            "get",
            serde_json::json!({
                "delete_rule_override_if_match": link(
                    "delete_rule_override",
                    serde_json::json!({"state": this, "header.If-Match": etag}),
                    "Remove the override if it is still the revision read",
                ),
            }),
        ),
        (
            "/v1/params",
            "get",
            serde_json::json!({
                "put_params_if_match": link(
                    "put_params",
                    serde_json::json!({"header.If-Match": etag}),
                    "Replace the parameters if they are still the revision read",
                ),
            }),
        ),
    ];
    for (path, method, links) in links {
        if let Some(ok) = document
            .pointer_mut(&format!(
                "/paths/{}/{method}/responses/200",
                path.replace('/', "~1")
            ))
            .and_then(serde_json::Value::as_object_mut)
        {
            ok.insert("links".to_owned(), links);
        }
    }
}

/// The OpenAPI document of [`super::router`], as `/openapi.json` serves it.
pub fn openapi() -> serde_json::Value {
    let mut document = serde_json::to_value(ApiDoc::openapi()).unwrap_or_default();
    add_links(&mut document);
    document
}

/// This document.
#[utoipa::path(
    get,
    path = "/openapi.json",
    operation_id = "openapi",
    tag = "operations",
    responses((status = 200, description = "The OpenAPI 3.1 document of this API", content_type = "application/json", body = Object))
)]
pub async fn json() -> Response {
    static DOCUMENT: OnceLock<Result<String, String>> = OnceLock::new();
    match DOCUMENT.get_or_init(|| serde_json::to_string(&openapi()).map_err(|err| err.to_string()))
    {
        Ok(text) => (
            StatusCode::OK,
            [(
                header::CONTENT_TYPE,
                HeaderValue::from_static("application/json"),
            )],
            text.clone(),
        )
            .into_response(),
        Err(err) => ApiError::internal(format!("the OpenAPI document failed to serialize: {err}"))
            .into_response(),
    }
}

/// The `/docs` page: Swagger UI rendering `openapi.json`, with its script and style
/// served from the binary at `/docs/{file}` (no CDN: the page works on a depot or
/// vehicle network without internet). Every URL is relative, so the page also works
/// behind a path-prefixing proxy. The online validator badge is off, as it would call
/// out to swagger.io.
pub const DOCS_HTML: &str = r##"<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>crosswalk controller operator API</title>
<link rel="stylesheet" href="docs/swagger-ui.css">
<style>body { margin: 0; } noscript { display: block; padding: 1em; font-family: sans-serif; }</style>
</head>
<body>
<noscript>This page needs JavaScript to render the API reference; the document itself is <a href="openapi.json">openapi.json</a>.</noscript>
<div id="swagger-ui"></div>
<script src="docs/swagger-ui-bundle.js"></script>
<script>
window.ui = SwaggerUIBundle({
  url: "openapi.json",
  dom_id: "#swagger-ui",
  deepLinking: true,
  validatorUrl: null,
});
</script>
</body>
</html>
"##;

/// The files of Swagger UI the page loads; nothing else of its distribution is served.
const DOCS_ASSETS: [&str; 2] = ["swagger-ui.css", "swagger-ui-bundle.js"];

/// A page rendering this document (Swagger UI, from files inside the binary).
#[utoipa::path(
    get,
    path = "/docs",
    operation_id = "docs",
    tag = "operations",
    responses((status = 200, description = "HTML", content_type = "text/html", body = String))
)]
pub async fn docs() -> Html<&'static str> {
    Html(DOCS_HTML)
}

/// One of the page's files (`/docs/{file}`), from the Swagger UI distribution vendored
/// into the binary. Not an operation of the API, so not in its document.
pub async fn docs_asset(Path(file): Path<String>) -> Response {
    static CONFIG: OnceLock<Arc<utoipa_swagger_ui::Config<'static>>> = OnceLock::new();
    if !DOCS_ASSETS.contains(&file.as_str()) {
        return ApiError::not_found("not_found", "no such file of the API reference")
            .into_response();
    }
    let config = CONFIG.get_or_init(|| Arc::new(utoipa_swagger_ui::Config::new(["openapi.json"])));
    match utoipa_swagger_ui::serve(&file, Arc::clone(config)) {
        Ok(Some(asset)) => (
            StatusCode::OK,
            [
                (header::CONTENT_TYPE, asset.content_type),
                (header::CACHE_CONTROL, "public, max-age=3600".to_owned()),
            ],
            asset.bytes.into_owned(),
        )
            .into_response(),
        Ok(None) => ApiError::internal(format!("{file} is missing from the vendored Swagger UI"))
            .into_response(),
        Err(err) => ApiError::internal(format!("serving {file}: {err}")).into_response(),
    }
}

/// What a driver owes a pedestrian in the zone.
#[derive(ToSchema)]
#[schema(as = Obligation)]
#[serde(rename_all = "snake_case")]
pub enum ObligationDoc {
    /// Come to rest before the stopping point while a pedestrian is in the zone.
    Stop,
    /// May pass ahead of a pedestrian whose time advantage exceeds `max_time_advantage_s`.
    Yield,
}

/// Which part of the crosswalk counts.
#[derive(ToSchema)]
#[schema(as = Zone)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum ZoneDoc {
    /// The whole crosswalk, curb to curb.
    FullRoadway,
    /// The ego's half, plus one lane with `extra_lane`, plus `extra_margin_m` metres.
    HalfRoadway {
        #[serde(default)]
        extra_lane: bool,
        /// Metres, in [0, 50].
        #[serde(default)]
        #[schema(minimum = 0.0, maximum = 50.0)]
        extra_margin_m: f64,
    },
    /// The ego's lane and `adjacent` lanes on either side of it (0 to 16).
    Lanes {
        #[schema(minimum = 0, maximum = 16)]
        adjacent: u8,
    },
}

/// A right-of-way rule (the body of `PUT /v1/rules/{state}`).
#[derive(ToSchema)]
#[schema(as = RightOfWayRule)]
#[serde(deny_unknown_fields)]
pub struct RuleDoc {
    pub obligation: ObligationDoc,
    pub zone: ZoneDoc,
}

/// A state's rule as it applies now.
#[derive(ToSchema)]
#[schema(as = EffectiveRule)]
pub struct EffectiveRuleDoc {
    /// Two-letter USPS code, upper case.
    pub state_code: String,
    pub state_name: String,
    pub rule: RuleDoc,
    /// False for shipped rows the research could not confirm (ND, WV) and not overridden.
    pub verified: bool,
    /// True when an operator's override replaces the shipped row.
    pub overridden: bool,
    /// The override's revision (0: the shipped row); the ETag.
    pub revision: u64,
    /// The shipped table's row, in force when there is no override.
    pub shipped: ShippedRuleDoc,
}

/// A state's row of the shipped rule table.
#[derive(ToSchema)]
#[schema(as = ShippedRule)]
pub struct ShippedRuleDoc {
    pub rule: RuleDoc,
    /// False where the research found no statute text (ND, WV): the rule is the
    /// conservative default (stop, full roadway), not the law.
    pub verified: bool,
    /// The statute the rule comes from, as the research cites it.
    pub statute: String,
    /// Where the research read it.
    pub sources: Vec<String>,
}

/// `GET /v1/rules`.
#[derive(ToSchema)]
#[schema(as = RuleList)]
pub struct RuleListDoc {
    pub rules: Vec<EffectiveRuleDoc>,
}

/// `paper` (Algorithm 1 as corrected) or `guarded` (the default).
#[derive(ToSchema)]
#[schema(as = DecisionProfile)]
#[serde(rename_all = "snake_case")]
pub enum DecisionProfileDoc {
    Paper,
    Guarded,
}

/// `hybrid` (the hybrid controller, the default) or `pomdp` (the POMDP baseline solved
/// by QMDP).
#[derive(ToSchema)]
#[schema(as = PolicyKind)]
#[serde(rename_all = "snake_case")]
pub enum PolicyKindDoc {
    Hybrid,
    Pomdp,
}

/// The controller parameters; every field but `full_throttle_accel_mps2`, the two
/// pedestrian noise fields and `policy` is required, units are in the names.
///
/// Three bounds are set by other fields, which JSON Schema cannot state, so a body
/// inside every field's own range can still be refused (422, `field` naming the first
/// one out): `comfort_accel_mps2 <= max_accel_mps2`, and
/// `comfort_accel_mps2 <= full_throttle_accel_mps2 <= max_accel_mps2` (with the default
/// full throttle of 3 when it is left out).
#[derive(ToSchema)]
#[schema(as = ControllerParams)]
#[serde(deny_unknown_fields)]
pub struct ParamsDoc {
    /// `k_s`, 1/s, in (0, 20].
    #[schema(exclusive_minimum = 0.0, maximum = 20.0)]
    pub speed_gain_per_s: f64,
    /// `t_delay`, s, in [0, 1].
    #[schema(minimum = 0.0, maximum = 1.0)]
    pub brake_delay_s: f64,
    /// `v_speedlimit`, m/s, in (0, 40].
    #[schema(exclusive_minimum = 0.0, maximum = 40.0)]
    pub speed_limit_mps: f64,
    /// `a_cmf`, m/s^2, in (0, max_accel_mps2].
    #[schema(exclusive_minimum = 0.0, maximum = 15.0)]
    pub comfort_accel_mps2: f64,
    /// `tau_max`, s, in [0, 60].
    #[schema(minimum = 0.0, maximum = 60.0)]
    pub max_time_advantage_s: f64,
    /// `a_max`, m/s^2, in (0, 15].
    #[schema(exclusive_minimum = 0.0, maximum = 15.0)]
    pub max_accel_mps2: f64,
    /// `a_accel_max` (full throttle), m/s^2, in [comfort_accel_mps2, max_accel_mps2];
    /// 3 when left out. A number when given: `null` is refused.
    #[serde(default)]
    #[schema(default = 3.0, exclusive_minimum = 0.0, maximum = 15.0)]
    pub full_throttle_accel_mps2: f64,
    /// `Delta`, m, in [0, 50].
    #[schema(minimum = 0.0, maximum = 50.0)]
    pub stop_offset_m: f64,
    /// `v_walk_min`, m/s, in (0, 2].
    #[schema(exclusive_minimum = 0.0, maximum = 2.0)]
    pub min_walking_speed_mps: f64,
    /// s, in [0, 10].
    #[schema(minimum = 0.0, maximum = 10.0)]
    pub track_hold_s: f64,
    /// m, in (0, 30].
    #[schema(exclusive_minimum = 0.0, maximum = 30.0)]
    pub vehicle_length_m: f64,
    /// m, in (0, 5].
    #[schema(exclusive_minimum = 0.0, maximum = 5.0)]
    pub vehicle_width_m: f64,
    /// m, in [0, 10].
    #[schema(minimum = 0.0, maximum = 10.0)]
    pub min_clearance_m: f64,
    /// The standard deviation of perception's noise on pedestrian lateral positions, m,
    /// in [0, 2]; 0 when left out. Above 0 (or with the velocity's above 0) the law
    /// filters each pedestrian over the frames seen of her.
    #[serde(default)]
    #[schema(default = 0.0, minimum = 0.0, maximum = 2.0)]
    pub pedestrian_position_sigma_m: f64,
    /// The standard deviation of perception's noise on pedestrian lateral velocities,
    /// m/s, in [0, 2]; 0 when left out.
    #[serde(default)]
    #[schema(default = 0.0, minimum = 0.0, maximum = 2.0)]
    pub pedestrian_velocity_sigma_mps: f64,
    pub decision: DecisionProfileDoc,
    /// The policy that drives the vehicles; `hybrid` when absent.
    #[serde(default)]
    pub policy: PolicyKindDoc,
}

/// A control mode.
#[derive(ToSchema)]
#[schema(as = Mode)]
#[serde(rename_all = "snake_case")]
pub enum ModeDoc {
    Driving,
    Yielding,
    HardBraking,
    SpeedUp,
    FailSafe,
}

/// A vehicle as this instance sees it.
#[derive(ToSchema)]
#[schema(as = Vehicle)]
pub struct VehicleDoc {
    pub vehicle_id: String,
    pub mode: ModeDoc,
    /// Why the vehicle is in its mode: the cause, the deciding pedestrian, the rule and
    /// the numbers (`distance_to_stop_m`, `speed_mps`, stopping distances, time
    /// advantage, clearances).
    #[schema(value_type = Object)]
    pub reason: serde_json::Value,
    /// Seconds since the last valid perception (null: never had one).
    pub perception_age_s: Option<f64>,
    /// Sequence number of the last perception applied.
    pub last_sequence: Option<u64>,
    /// The last commanded acceleration, m/s^2.
    pub last_accel_mps2: Option<f64>,
    /// Jurisdiction of the last valid perception.
    pub state_code: Option<String>,
}

/// `GET /v1/vehicles`.
#[derive(ToSchema)]
#[schema(as = VehicleList)]
pub struct VehicleListDoc {
    pub vehicles: Vec<VehicleDoc>,
}

/// One change: who, when, what, from what to what.
#[derive(ToSchema)]
#[schema(as = AuditEntry)]
pub struct AuditEntryDoc {
    /// Increasing with time.
    pub id: i64,
    /// When, ns since the Unix epoch.
    pub at_ns: u64,
    /// The name of the token that made the change.
    pub actor: String,
    /// `put_rule`, `delete_rule` or `put_params`.
    pub action: String,
    /// The scope the token acted under: `rules.write` for the rules' actions,
    /// `params.write` for `put_params`.
    pub scope: Option<String>,
    /// `rules/<STATE>` or `params`.
    pub target: String,
    /// The revision the change created.
    pub revision: u64,
    /// The effective value before (null: params never stored before).
    #[schema(value_type = Option<Object>)]
    pub before: Option<serde_json::Value>,
    /// The effective value after.
    #[schema(value_type = Option<Object>)]
    pub after: Option<serde_json::Value>,
}

/// `GET /v1/audit`.
#[derive(ToSchema)]
#[schema(as = AuditPage)]
pub struct AuditPageDoc {
    pub entries: Vec<AuditEntryDoc>,
    /// Pass as `before` for the next (older) page; absent on the last page.
    pub next_before: Option<i64>,
}
