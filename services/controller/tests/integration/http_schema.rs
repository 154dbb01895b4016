//! Schema-driven tests of the operator HTTP API. The harness reads the API's own OpenAPI
//! document (`GET /openapi.json`) and, for every operation in it, sends good requests
//! made from the document's schemas and bad requests made by breaking them, each with a
//! valid token, without a token and with a wrong one. It checks what the document
//! promises a client:
//!
//! - no 5xx, and only statuses the document lists for the operation;
//! - every body conforms to the schema documented for its status, errors included, and
//!   carries the documented content type and headers; error codes are documented ones;
//! - writes and the audit log are 401 without a token and 403 with a wrong one;
//! - nothing but an acknowledged write changes what the GETs return;
//! - an acknowledged write is visible on the next GET;
//! - every operation is exercised, and every status it documents is seen (so an endpoint
//!   added to the document without coverage here, or a status it cannot return, fails).
//!
//! Values come from proptest strategies built from the schemas and drawn by a
//! deterministic runner: the same cases every run, a bounded number per operation.

use std::collections::{BTreeMap, BTreeSet};
use std::sync::atomic::Ordering;

use axum::body::Body;
use axum::http::{header, HeaderMap, HeaderValue, Method, Request};
use axum::Router;
use http_body_util::BodyExt;
use proptest::prelude::*;
use proptest::strategy::{BoxedStrategy, Union, ValueTree};
use proptest::test_runner::TestRunner;
use serde_json::{json, Map, Value};
use tower::ServiceExt;

use crate::support::{Fixture, TOKEN, WRONG_TOKEN};
use crosswalk_controller::http::{router, BodyReadTimeout, MAX_BODY_BYTES};

/// Good bodies drawn for each operation that takes one.
const GOOD_BODIES: usize = 16;
/// Good query strings drawn for each operation with query parameters.
const GOOD_QUERIES: usize = 12;
/// Good path values drawn for each write. Writes draw from the first
/// [`WRITE_PATH_POOL`] valid values only, so that a later operation on the same path (a
/// DELETE after a PUT) meets values an earlier one wrote.
const GOOD_WRITE_PATHS: usize = 8;
const WRITE_PATH_POOL: usize = 5;
/// A string long enough to hurt a careless parser, short enough to stay under the body
/// limit inside a whole request body.
const HUGE_STRING_LEN: usize = 60_000;

/// Where the harness finds valid values of each path parameter the document names: the
/// GET that lists them, the array in its body and the field of each item. A path
/// parameter missing here fails the test: a new endpoint needs a source of valid values.
const PATH_PARAMETER_SOURCES: &[(&str, &str, &str, &str)] = &[
    ("state", "/v1/rules", "rules", "state_code"),
    ("id", "/v1/vehicles", "vehicles", "vehicle_id"),
];

/// Paths whose resource may be absent for a valid path value (a state without an
/// override): their GET answers 200 or its documented 404, and a DELETE of them leaves
/// the GET a 404.
const OPTIONAL_RESOURCES: &[&str] = &["/v1/rules/{state}/override"];

/// The vehicles the fleet controls during the test (the API cannot create vehicles).
const VEHICLES: &[&str] = &["car-1", "shuttle-7"];

// ---------------------------------------------------------------------------------------
// The document
// ---------------------------------------------------------------------------------------

struct Doc(Value);

#[derive(Debug, Clone)]
struct Operation {
    id: String,
    method: Method,
    /// The path template, e.g. `/v1/rules/{state}`.
    path: String,
    /// The documented responses by status.
    responses: BTreeMap<u16, Value>,
    /// Whether the operation needs a bearer token (a security requirement without the
    /// empty alternative).
    secured: bool,
    /// Whether the operation may need a token, by the service's configuration: a
    /// bearer requirement beside the empty one (the reads, behind
    /// `--api-reads-need-token`).
    token_optional: bool,
    params: Vec<Param>,
    /// The schema of the JSON request body, if the operation takes one.
    body: Option<Value>,
}

#[derive(Debug, Clone)]
struct Param {
    name: String,
    location: String,
    required: bool,
    description: String,
    schema: Value,
}

impl Operation {
    fn params_in<'a>(&'a self, location: &'a str) -> impl Iterator<Item = &'a Param> + 'a {
        self.params.iter().filter(move |p| p.location == location)
    }

    fn takes_if_match(&self) -> bool {
        self.params_in("header")
            .any(|p| p.name.eq_ignore_ascii_case("if-match"))
    }

    fn is_write(&self) -> bool {
        !matches!(self.method, Method::GET | Method::HEAD | Method::OPTIONS)
    }

    fn name(&self) -> String {
        format!("{} {} ({})", self.method, self.path, self.id)
    }
}

impl Doc {
    /// `schema` with its `$ref`s followed.
    fn resolve<'a>(&'a self, mut schema: &'a Value) -> &'a Value {
        for _ in 0..16 {
            let Some(reference) = schema.get("$ref").and_then(Value::as_str) else {
                return schema;
            };
            let name = reference
                .strip_prefix("#/components/schemas/")
                .unwrap_or_else(|| {
                    panic!("the harness only follows local schema refs: {reference}")
                });
            schema = &self.0["components"]["schemas"][name];
            assert!(!schema.is_null(), "{reference} names no schema");
        }
        panic!("a $ref chain longer than 16 at {schema}");
    }

    fn operations(&self) -> Vec<Operation> {
        let global_security = self.0.get("security").is_some_and(requires_token);
        let mut operations = Vec::new();
        let paths = self.0["paths"].as_object().expect("the document has paths");
        for (path, item) in paths {
            for (method, op) in item.as_object().expect("a path item is an object") {
                let method = Method::from_bytes(method.to_ascii_uppercase().as_bytes())
                    .unwrap_or_else(|_| panic!("{method} {path}: not a method"));
                let id = op["operationId"]
                    .as_str()
                    .unwrap_or_else(|| panic!("{method} {path} has no operationId"))
                    .to_owned();
                let responses = op["responses"]
                    .as_object()
                    .unwrap_or_else(|| panic!("{id} has no responses"))
                    .iter()
                    .map(|(status, response)| {
                        let status = status.parse::<u16>().unwrap_or_else(|_| {
                            panic!("{id}: response {status:?} is not a status code")
                        });
                        (status, response.clone())
                    })
                    .collect();
                let secured = match op.get("security") {
                    Some(security) => requires_token(security),
                    None => global_security,
                };
                let token_optional = !secured
                    && op
                        .get("security")
                        .and_then(Value::as_array)
                        .is_some_and(|a| {
                            a.iter()
                                .any(|r| r.as_object().is_some_and(|o| !o.is_empty()))
                        });
                let params = op
                    .get("parameters")
                    .and_then(Value::as_array)
                    .map(|params| {
                        params
                            .iter()
                            .map(|p| Param {
                                name: p["name"].as_str().expect("a named parameter").to_owned(),
                                location: p["in"]
                                    .as_str()
                                    .expect("a parameter location")
                                    .to_owned(),
                                required: p["required"].as_bool().unwrap_or(false),
                                description: p["description"].as_str().unwrap_or("").to_owned(),
                                schema: p["schema"].clone(),
                            })
                            .collect()
                    })
                    .unwrap_or_default();
                let body = op.get("requestBody").map(|body| {
                    let content = body["content"].as_object().expect("request content");
                    assert!(
                        content.keys().all(|k| k == "application/json"),
                        "{id}: the harness only knows JSON request bodies, not {:?}",
                        content.keys().collect::<Vec<_>>()
                    );
                    content["application/json"]["schema"].clone()
                });
                operations.push(Operation {
                    id,
                    method,
                    path: path.clone(),
                    responses,
                    secured,
                    token_optional,
                    params,
                    body,
                });
            }
        }
        operations
    }

    /// The error codes the document lists: the backquoted words of `ErrorBody.error`.
    fn error_codes(&self) -> BTreeSet<String> {
        let description = self.0["components"]["schemas"]["ErrorBody"]["properties"]["error"]
            ["description"]
            .as_str()
            .expect("ErrorBody.error has a description listing the codes");
        description
            .split('`')
            .skip(1)
            .step_by(2)
            .map(str::to_owned)
            .collect()
    }

    // --- Validation: the subset of JSON Schema the document uses ---------------------

    fn conforms(&self, schema: &Value, value: &Value) -> Result<(), String> {
        self.check(schema, value, "$")
    }

    fn check(&self, schema: &Value, value: &Value, at: &str) -> Result<(), String> {
        let schema = self.resolve(schema);
        if let Some(alternatives) = schema.get("oneOf").and_then(Value::as_array) {
            let matching = alternatives
                .iter()
                .filter(|alternative| self.check(alternative, value, at).is_ok())
                .count();
            if matching != 1 {
                return Err(format!(
                    "{at}: {} matches {matching} of the oneOf alternatives",
                    shown(value)
                ));
            }
        }
        if let Some(allowed) = schema.get("enum").and_then(Value::as_array) {
            if !allowed.contains(value) {
                return Err(format!("{at}: {} is not one of {allowed:?}", shown(value)));
            }
        }
        if let Some(types) = types_of(schema) {
            if !types.iter().any(|t| is_of_type(value, t, schema)) {
                return Err(format!("{at}: {} is not of type {types:?}", shown(value)));
            }
        }
        match value {
            Value::Number(number) => {
                let x = number.as_f64().unwrap_or(f64::NAN);
                let bounds = Bounds::of(schema);
                if !bounds.contains(x) {
                    return Err(format!("{at}: {x} is outside {bounds:?}"));
                }
            }
            Value::Object(map) => {
                let properties = schema.get("properties").and_then(Value::as_object);
                for name in required_of(schema) {
                    if !map.contains_key(name) {
                        return Err(format!("{at}: the required {name} is missing"));
                    }
                }
                for (name, item) in map {
                    match properties.and_then(|p| p.get(name)) {
                        Some(property) => self.check(property, item, &format!("{at}.{name}"))?,
                        None if schema.get("additionalProperties") == Some(&Value::Bool(false)) => {
                            return Err(format!("{at}: {name} is not a documented property"))
                        }
                        None => {}
                    }
                }
            }
            Value::Array(items) => {
                if let Some(item_schema) = schema.get("items") {
                    for (i, item) in items.iter().enumerate() {
                        self.check(item_schema, item, &format!("{at}[{i}]"))?;
                    }
                }
            }
            _ => {}
        }
        Ok(())
    }

    // --- Good values -------------------------------------------------------------------

    /// A strategy for values that conform to `schema`. `seed`, a valid value, supplies
    /// the properties whose validity the schema alone cannot decide (see
    /// [`linked_properties`]).
    fn good(&self, schema: &Value, seed: Option<&Value>) -> BoxedStrategy<Value> {
        let schema = self.resolve(schema);
        if let Some(alternatives) = schema.get("oneOf").and_then(Value::as_array) {
            let choices: Vec<BoxedStrategy<Value>> = alternatives
                .iter()
                .map(|alternative| {
                    let seed = seed.filter(|s| self.conforms(alternative, s).is_ok());
                    self.good(alternative, seed)
                })
                .collect();
            return Union::new(choices).boxed();
        }
        if let Some(allowed) = schema.get("enum").and_then(Value::as_array) {
            return proptest::sample::select(allowed.clone()).boxed();
        }
        let Some(types) = types_of(schema) else {
            // A free-form value (`{}`): any object conforms.
            return Just(json!({})).boxed();
        };
        let choices: Vec<BoxedStrategy<Value>> = types
            .iter()
            .map(|t| match t.as_str() {
                "null" => Just(Value::Null).boxed(),
                "boolean" => any::<bool>().prop_map(Value::Bool).boxed(),
                "integer" => integer_strategy(schema),
                "number" => number_strategy(schema),
                "string" => proptest::string::string_regex("[a-z0-9_-]{0,16}")
                    .expect("a valid regex")
                    .prop_map(Value::String)
                    .boxed(),
                "object" => self.object_strategy(schema, seed),
                "array" => {
                    let items = self.good(&schema["items"], None);
                    proptest::collection::vec(items, 0..3)
                        .prop_map(Value::Array)
                        .boxed()
                }
                other => panic!("the harness does not know the type {other:?}"),
            })
            .collect();
        Union::new(choices).boxed()
    }

    fn object_strategy(&self, schema: &Value, seed: Option<&Value>) -> BoxedStrategy<Value> {
        let empty = Map::new();
        let properties = schema
            .get("properties")
            .and_then(Value::as_object)
            .unwrap_or(&empty);
        let required: BTreeSet<&str> = required_of(schema).collect();
        let linked = linked_properties(properties);
        let parts: Vec<BoxedStrategy<Option<(String, Value)>>> = properties
            .iter()
            .map(|(name, property)| {
                let name = name.clone();
                let seeded = seed.and_then(|s| s.get(&name)).cloned();
                if linked.contains(&name) {
                    // The schema cannot say which values are valid together with the
                    // others (its description names another property): keep the seed's.
                    return Just(seeded.map(|value| (name, value))).boxed();
                }
                let values = self.good(property, seeded.as_ref());
                if required.contains(name.as_str()) {
                    values.prop_map(move |v| Some((name.clone(), v))).boxed()
                } else {
                    proptest::option::of(values)
                        .prop_map(move |v| v.map(|v| (name.clone(), v)))
                        .boxed()
                }
            })
            .collect();
        parts
            .prop_map(|pairs| Value::Object(pairs.into_iter().flatten().collect()))
            .boxed()
    }

    // --- Bad values --------------------------------------------------------------------

    /// Request bodies made by breaking `seed` (a valid body for `schema`) one way at a
    /// time, with the status the document's description of the operation's responses
    /// leads a client to expect.
    fn broken_bodies(&self, schema: &Value, seed: &Value) -> Vec<BodyCase> {
        let mut cases = Vec::new();
        self.break_inside(schema, seed, &mut Vec::new(), seed, &mut cases);
        let text = seed.to_string();
        // Not JSON: 400.
        let malformed: Vec<(&str, Vec<u8>)> = vec![
            ("an empty body", Vec::new()),
            ("truncated JSON", text.as_bytes()[..text.len() / 2].to_vec()),
            ("JSON followed by garbage", format!("{text} x").into_bytes()),
            ("single-quoted JSON", text.replace('"', "'").into_bytes()),
            ("a bare NaN", b"NaN".to_vec()),
            (
                "a comment before the JSON",
                format!("/* why */ {text}").into_bytes(),
            ),
            (
                "a byte-order mark before the JSON",
                format!("\u{feff}{text}").into_bytes(),
            ),
            (
                "bytes that are not UTF-8",
                [&[0xff, 0xfe][..], text.as_bytes()].concat(),
            ),
            ("a lone surrogate escape", br#"["\ud800"]"#.to_vec()),
            ("arrays nested 60000 deep", "[".repeat(60_000).into_bytes()),
        ];
        for (label, body) in malformed {
            cases.push(BodyCase::new(label, body, Expect::Status(400)));
        }
        // JSON of the wrong shape: 422.
        for (label, value) in [
            ("an array", json!([])),
            ("a string", json!("text")),
            ("a number", json!(1)),
            ("null", Value::Null),
            ("true", json!(true)),
            ("the body inside an array", json!([seed])),
        ] {
            cases.push(BodyCase::json(
                &format!("the body is {label}"),
                &value,
                Expect::Status(422),
            ));
        }
        // The same property twice: JSON allows it and does not say which one wins, so
        // any documented answer will do.
        if let Some((name, value)) = seed.as_object().and_then(|m| m.iter().next()) {
            let body = text.replacen('{', &format!("{{{}:{value},", json!(name)), 1);
            cases.push(BodyCase::new(
                &format!("{name} given twice"),
                body.into_bytes(),
                Expect::Documented,
            ));
        }
        cases
    }

    /// Which oneOf alternative `value` takes at each place it has a choice: two bodies
    /// with different signatures exercise different parts of the schema.
    fn branches(&self, schema: &Value, value: &Value, at: &str, out: &mut Vec<(String, usize)>) {
        let schema = self.resolve(schema);
        if let Some(alternatives) = schema.get("oneOf").and_then(Value::as_array) {
            if let Some(i) = alternatives
                .iter()
                .position(|a| self.conforms(a, value).is_ok())
            {
                out.push((at.to_owned(), i));
                self.branches(&alternatives[i], value, at, out);
            }
            return;
        }
        if let (Some(properties), Some(object)) = (
            schema.get("properties").and_then(Value::as_object),
            value.as_object(),
        ) {
            for (name, item) in object {
                if let Some(property) = properties.get(name) {
                    self.branches(property, item, &format!("{at}.{name}"), out);
                }
            }
        }
    }

    fn break_inside(
        &self,
        schema: &Value,
        value: &Value,
        path: &mut Vec<String>,
        root: &Value,
        cases: &mut Vec<BodyCase>,
    ) {
        let schema = self.resolve(schema);
        if let Some(alternatives) = schema.get("oneOf").and_then(Value::as_array) {
            if let Some(alternative) = alternatives
                .iter()
                .find(|alternative| self.conforms(alternative, value).is_ok())
            {
                self.break_inside(alternative, value, path, root, cases);
            }
            return;
        }
        let Some(object) = value.as_object() else {
            return;
        };
        let at = if path.is_empty() {
            "the body".to_owned()
        } else {
            path.join(".")
        };
        let empty = Map::new();
        let properties = schema
            .get("properties")
            .and_then(Value::as_object)
            .unwrap_or(&empty);
        for name in required_of(schema) {
            if object.contains_key(name) {
                let mut broken = root.clone();
                object_at(&mut broken, path).remove(name);
                cases.push(BodyCase::json(
                    &format!("{at}: the required {name} is missing"),
                    &broken,
                    Expect::Status(422),
                ));
            }
        }
        // A property the document does not list: refused if the document says so
        // (additionalProperties: false), else accepted and ignored.
        let mut broken = root.clone();
        object_at(&mut broken, path).insert("unexpected_property".into(), json!(1));
        let denied = schema.get("additionalProperties") == Some(&Value::Bool(false));
        cases.push(BodyCase::json(
            &format!("{at}: an undocumented property"),
            &broken,
            if denied {
                Expect::Status(422)
            } else {
                Expect::Success
            },
        ));
        for (name, property) in properties {
            path.push(name.clone());
            let label = path.join(".");
            let resolved = self.resolve(property);
            let mut replace = |what: &str, replacement: Replacement| {
                let body = replacement.place(root, path);
                cases.push(BodyCase::new(
                    &format!("{label}: {what}"),
                    body,
                    Expect::Status(422),
                ));
            };
            for (what, sample) in wrong_type_samples() {
                if self.conforms(property, &sample).is_err() {
                    replace(what, Replacement::Value(sample));
                }
            }
            let huge = Value::String("x".repeat(HUGE_STRING_LEN));
            if self.conforms(property, &huge).is_err() {
                replace("a huge string", Replacement::Value(huge));
            }
            if let Some(allowed) = resolved.get("enum").and_then(Value::as_array) {
                replace(
                    "a value not in the enum",
                    Replacement::Value(json!("not_a_documented_value")),
                );
                if let Some(first) = allowed.first().and_then(Value::as_str) {
                    let shouted = Value::String(first.to_ascii_uppercase());
                    if !allowed.contains(&shouted) {
                        replace("an enum value in upper case", Replacement::Value(shouted));
                    }
                }
            }
            let numeric = types_of(resolved)
                .is_some_and(|t| t.iter().any(|t| t == "number" || t == "integer"));
            if numeric {
                for text in ["NaN", "Infinity", "-Infinity", "1e999"] {
                    replace(
                        &format!("the string {text:?}"),
                        Replacement::Value(json!(text)),
                    );
                }
                for (what, replacement) in out_of_range(resolved) {
                    replace(&what, replacement);
                }
            }
            if let Some(inner) = object.get(name) {
                self.break_inside(property, inner, path, root, cases);
            }
            path.pop();
        }
    }
}

fn non_empty_array(value: &Value) -> bool {
    value.as_array().is_some_and(|a| !a.is_empty())
}

/// Whether a security requirement list makes a token necessary: some requirement, and
/// none of them empty (`{}`, OpenAPI's "no token is fine too").
fn requires_token(security: &Value) -> bool {
    non_empty_array(security)
        && security.as_array().is_some_and(|a| {
            a.iter()
                .all(|r| r.as_object().is_some_and(|o| !o.is_empty()))
        })
}

fn types_of(schema: &Value) -> Option<Vec<String>> {
    match schema.get("type")? {
        Value::String(t) => Some(vec![t.clone()]),
        Value::Array(types) => Some(
            types
                .iter()
                .map(|t| t.as_str().expect("a type name").to_owned())
                .collect(),
        ),
        other => panic!("a type that is neither a name nor a list: {other}"),
    }
}

fn required_of(schema: &Value) -> impl Iterator<Item = &str> {
    schema
        .get("required")
        .and_then(Value::as_array)
        .into_iter()
        .flatten()
        .filter_map(Value::as_str)
}

/// The range of integers a `format` allows (none: the harness stays within int64, the
/// widest integer OpenAPI names).
fn format_range(schema: &Value) -> (i128, i128) {
    match schema.get("format").and_then(Value::as_str) {
        Some("int32") => (i128::from(i32::MIN), i128::from(i32::MAX)),
        _ => (i128::from(i64::MIN), i128::from(i64::MAX)),
    }
}

fn is_of_type(value: &Value, name: &str, schema: &Value) -> bool {
    match name {
        "null" => value.is_null(),
        "boolean" => value.is_boolean(),
        "string" => value.is_string(),
        // As serde reads it: a JSON number written as an integer, within the format.
        "integer" => {
            let (low, high) = format_range(schema);
            let n = value
                .as_i64()
                .map(i128::from)
                .or_else(|| value.as_u64().map(i128::from));
            n.is_some_and(|n| (low..=high).contains(&n))
        }
        "number" => value.is_number(),
        "object" => value.is_object(),
        "array" => value.is_array(),
        other => panic!("the harness does not know the type {other:?}"),
    }
}

/// A number's documented range: `(bound, inclusive)` at either end.
#[derive(Debug, Clone, Copy)]
struct Bounds {
    low: Option<(f64, bool)>,
    high: Option<(f64, bool)>,
}

impl Bounds {
    fn of(schema: &Value) -> Bounds {
        let number = |key: &str| schema.get(key).and_then(Value::as_f64);
        Bounds {
            low: number("exclusiveMinimum")
                .map(|x| (x, false))
                .or(number("minimum").map(|x| (x, true))),
            high: number("exclusiveMaximum")
                .map(|x| (x, false))
                .or(number("maximum").map(|x| (x, true))),
        }
    }

    fn contains(&self, x: f64) -> bool {
        let above = match self.low {
            Some((low, true)) => x >= low,
            Some((low, false)) => x > low,
            None => true,
        };
        let below = match self.high {
            Some((high, true)) => x <= high,
            Some((high, false)) => x < high,
            None => true,
        };
        above && below
    }
}

fn number_value(x: f64) -> Value {
    serde_json::Number::from_f64(x).map_or(Value::Null, Value::Number)
}

fn number_strategy(schema: &Value) -> BoxedStrategy<Value> {
    let bounds = Bounds::of(schema);
    // Without documented bounds, any finite number is valid as far as the document
    // says, so that is what is drawn: a validator refusing some of them shows that the
    // document should state its range.
    let low = bounds.low.map_or(-1e6, |(x, _)| x);
    let high = bounds.high.map_or(1e6, |(x, _)| x);
    let inside = move |x: f64| {
        if bounds.contains(x) {
            x
        } else {
            (low + high) / 2.0
        }
    };
    let mut choices: Vec<BoxedStrategy<f64>> = vec![(low..=high).prop_map(inside).boxed()];
    // The bounds themselves, or the next number inside an exclusive one: the edges a
    // validator gets wrong.
    for bound in [bounds.low, bounds.high].into_iter().flatten() {
        let edge = match bound {
            (x, true) => x,
            (x, false) if Some(bound) == bounds.low => x.next_up(),
            (x, false) => x.next_down(),
        };
        choices.push(Just(edge).boxed());
    }
    Union::new(choices).prop_map(number_value).boxed()
}

fn integer_range(schema: &Value) -> (i64, i64) {
    let (format_low, format_high) = format_range(schema);
    let bounds = Bounds::of(schema);
    let low = match bounds.low {
        Some((x, true)) => x.ceil() as i128,
        Some((x, false)) => x.floor() as i128 + 1,
        None => format_low,
    }
    .max(format_low);
    let high = match bounds.high {
        Some((x, true)) => x.floor() as i128,
        Some((x, false)) => x.ceil() as i128 - 1,
        None => format_high,
    }
    .min(format_high);
    let clamp = |x: i128| i64::try_from(x).expect("within int64 by the format range");
    (clamp(low), clamp(high))
}

fn integer_strategy(schema: &Value) -> BoxedStrategy<Value> {
    let (low, high) = integer_range(schema);
    Union::new(vec![
        (low..=high).boxed(),
        // Small values near the low end are the ones clients send.
        (low..=low.saturating_add(100).min(high)).boxed(),
        Just(low).boxed(),
        Just(high).boxed(),
    ])
    .prop_map(Value::from)
    .boxed()
}

/// The properties whose valid values depend on each other: each property whose
/// description names another property of the same object, and that other property. The
/// schema cannot express such a constraint (e.g. `comfort_accel_mps2` in
/// `(0, max_accel_mps2]`), so good values for them come from a valid seed instead.
fn linked_properties(properties: &Map<String, Value>) -> BTreeSet<String> {
    let mut linked = BTreeSet::new();
    for (name, property) in properties {
        let description = property
            .get("description")
            .and_then(Value::as_str)
            .unwrap_or("");
        for other in properties.keys().filter(|other| *other != name) {
            if mentions(description, other) {
                linked.insert(name.clone());
                linked.insert(other.clone());
            }
        }
    }
    linked
}

/// Whether `text` contains `word` as a whole identifier.
fn mentions(text: &str, word: &str) -> bool {
    let is_ident = |c: char| c.is_ascii_alphanumeric() || c == '_';
    text.match_indices(word).any(|(at, _)| {
        let before = text[..at].chars().next_back();
        let after = text[at + word.len()..].chars().next();
        !before.is_some_and(is_ident) && !after.is_some_and(is_ident)
    })
}

fn wrong_type_samples() -> Vec<(&'static str, Value)> {
    vec![
        ("a string", json!("text")),
        ("a fraction", json!(1.5)),
        ("an integer", json!(7)),
        ("a boolean", json!(true)),
        ("null", Value::Null),
        ("an array", json!([])),
        ("an object", json!({})),
    ]
}

/// Numbers just and far outside a documented range, and numbers no f64 or integer type
/// holds (written as raw JSON text: no `Value` can hold them).
fn out_of_range(schema: &Value) -> Vec<(String, Replacement)> {
    let mut out = Vec::new();
    let integer = types_of(schema).is_some_and(|t| t.iter().any(|t| t == "integer"));
    if integer {
        let (low, high) = integer_range(schema);
        let (format_low, format_high) = format_range(schema);
        if let Some(below) = low.checked_sub(1) {
            out.push((
                format!("{below}, below the range"),
                Replacement::Value(json!(below)),
            ));
        }
        if let Some(above) = high.checked_add(1) {
            out.push((
                format!("{above}, above the range"),
                Replacement::Value(json!(above)),
            ));
        }
        out.push((
            "beyond the format's range".into(),
            Replacement::Raw((format_high + 1).to_string()),
        ));
        out.push((
            "beyond the format's range, negative".into(),
            Replacement::Raw((format_low - 1).to_string()),
        ));
        out.push((
            "a fraction inside the range".into(),
            Replacement::Value(json!(low as f64 + 0.5)),
        ));
    } else {
        let bounds = Bounds::of(schema);
        if let Some((low, inclusive)) = bounds.low {
            let below = if inclusive { low.next_down() } else { low };
            out.push((
                format!("{below:e}, just below the range"),
                Replacement::Value(number_value(below)),
            ));
            if low == 0.0 && !inclusive {
                out.push(("-0.0".into(), Replacement::Value(number_value(-0.0))));
            }
            out.push(("-1e308".into(), Replacement::Value(number_value(-1e308))));
        }
        if let Some((high, inclusive)) = bounds.high {
            let above = if inclusive { high.next_up() } else { high };
            out.push((
                format!("{above:e}, just above the range"),
                Replacement::Value(number_value(above)),
            ));
            out.push(("1e308".into(), Replacement::Value(number_value(1e308))));
        }
        out.push((
            "1e999, beyond any f64".into(),
            Replacement::Raw("1e999".into()),
        ));
        out.push((
            "-1e999, beyond any f64".into(),
            Replacement::Raw("-1e999".into()),
        ));
    }
    out
}

/// What replaces a property's value in a broken body.
enum Replacement {
    Value(Value),
    /// JSON text put in place verbatim.
    Raw(String),
}

impl Replacement {
    fn place(self, root: &Value, path: &[String]) -> Vec<u8> {
        let (parent, name) = path.split_at(path.len() - 1);
        let mut body = root.clone();
        let placeholder = "__harness_raw_placeholder__";
        let value = match &self {
            Replacement::Value(value) => value.clone(),
            Replacement::Raw(_) => json!(placeholder),
        };
        object_at(&mut body, parent).insert(name[0].clone(), value);
        let text = body.to_string();
        match self {
            Replacement::Value(_) => text.into_bytes(),
            Replacement::Raw(raw) => text
                .replace(&format!("\"{placeholder}\""), &raw)
                .into_bytes(),
        }
    }
}

fn object_at<'a>(value: &'a mut Value, path: &[String]) -> &'a mut Map<String, Value> {
    let mut at = value;
    for name in path {
        at = at
            .get_mut(name)
            .unwrap_or_else(|| panic!("no {name} on the path {path:?}"));
    }
    at.as_object_mut()
        .unwrap_or_else(|| panic!("{path:?} is not an object"))
}

/// Up to 200 characters of a value, for messages.
fn shown(value: &Value) -> String {
    let text = value.to_string();
    if text.len() > 200 {
        format!(
            "{}... ({} bytes)",
            text.chars().take(200).collect::<String>(),
            text.len()
        )
    } else {
        text
    }
}

fn shown_bytes(bytes: &[u8]) -> String {
    let text = String::from_utf8_lossy(bytes);
    if text.len() > 300 {
        format!(
            "{}... ({} bytes)",
            text.chars().take(300).collect::<String>(),
            bytes.len()
        )
    } else {
        text.into_owned()
    }
}

/// Whether every property of `subset` is in `whole` with the same value (numbers
/// compared as numbers), recursively.
fn contained(subset: &Value, whole: &Value) -> bool {
    match (subset, whole) {
        (Value::Object(part), Value::Object(all)) => part
            .iter()
            .all(|(k, v)| all.get(k).is_some_and(|w| contained(v, w))),
        (Value::Number(a), Value::Number(b)) => a.as_f64() == b.as_f64(),
        (a, b) => a == b,
    }
}

// ---------------------------------------------------------------------------------------
// Cases
// ---------------------------------------------------------------------------------------

/// What the case's request should get with a valid token.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Expect {
    /// A 2xx; for a write, visible on the next GET.
    Success,
    Status(u16),
    /// Any status the operation documents.
    Documented,
}

struct BodyCase {
    label: String,
    body: Vec<u8>,
    expect: Expect,
}

impl BodyCase {
    fn new(label: &str, body: Vec<u8>, expect: Expect) -> BodyCase {
        BodyCase {
            label: label.to_owned(),
            body,
            expect,
        }
    }

    fn json(label: &str, value: &Value, expect: Expect) -> BodyCase {
        BodyCase::new(label, value.to_string().into_bytes(), expect)
    }
}

#[derive(Debug, Clone)]
enum IfMatch {
    Absent,
    Any,
    /// The resource's current ETag, read with a GET just before the request.
    Current,
    /// A list holding a stale ETag, a weak one and the current one.
    CurrentAmongOthers,
    /// A revision that is not the current one.
    Stale,
    /// The current ETag, weak (`If-Match` compares strongly, so it never matches).
    WeakCurrent,
    Raw(Vec<u8>),
}

#[derive(Debug, Clone)]
struct Case {
    label: String,
    /// The text (percent-encoded as sent) of each path parameter.
    path_values: BTreeMap<String, String>,
    query: Option<String>,
    if_match: IfMatch,
    /// One `Authorization` value and what it should get, in place of the three standard
    /// variants (valid, none, wrong).
    authorization: Option<(Vec<u8>, Expect)>,
    content_type: Option<Vec<u8>>,
    body: Option<Vec<u8>>,
    /// The body's first bytes arrive, then no more: the server's body read timeout must
    /// answer (shortened for the harness to [`STALLED_BODY_TIMEOUT`]).
    stalls: bool,
    expect: Expect,
}

/// The body read timeout of the stalled-body cases.
const STALLED_BODY_TIMEOUT: std::time::Duration = std::time::Duration::from_millis(100);

/// A request body that gives its first chunk and then never ends.
struct StalledBody(Option<axum::body::Bytes>);

impl hyper::body::Body for StalledBody {
    type Data = axum::body::Bytes;
    type Error = std::convert::Infallible;

    fn poll_frame(
        mut self: std::pin::Pin<&mut Self>,
        _cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<Option<Result<hyper::body::Frame<Self::Data>, Self::Error>>> {
        match self.0.take() {
            Some(chunk) => std::task::Poll::Ready(Some(Ok(hyper::body::Frame::data(chunk)))),
            // Never woken: only the server's timeout ends the wait.
            None => std::task::Poll::Pending,
        }
    }
}

impl Case {
    fn uri(&self, op: &Operation) -> String {
        let mut uri = op.path.clone();
        for (name, value) in &self.path_values {
            uri = uri.replace(&format!("{{{name}}}"), value);
        }
        assert!(
            !uri.contains('{'),
            "{}: a path parameter has no value in {uri}",
            op.id
        );
        if let Some(query) = &self.query {
            uri.push('?');
            uri.push_str(query);
        }
        uri
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Auth {
    Valid,
    Missing,
    Wrong,
    Custom,
}

struct Reply {
    status: u16,
    headers: HeaderMap,
    body: Vec<u8>,
}

impl Reply {
    fn header(&self, name: &str) -> Option<&str> {
        self.headers.get(name).and_then(|v| v.to_str().ok())
    }

    fn json(&self) -> Option<Value> {
        serde_json::from_slice(&self.body).ok()
    }
}

/// The essence of a media type: before any parameter, lower case.
fn essence(media_type: &str) -> String {
    media_type
        .split(';')
        .next()
        .unwrap_or("")
        .trim()
        .to_ascii_lowercase()
}

// ---------------------------------------------------------------------------------------
// The harness
// ---------------------------------------------------------------------------------------

struct Harness {
    fixture: Fixture,
    app: Router,
    doc: Doc,
    ops: Vec<Operation>,
    runner: TestRunner,
    error_codes: BTreeSet<String>,
    /// What the parameterless JSON GETs return: compared after every request that is not
    /// an acknowledged write.
    baseline: Vec<(String, u16, Option<String>, Vec<u8>)>,
    /// Per operation id, each (token variant, status) seen.
    seen: BTreeMap<String, BTreeSet<(Auth, u16)>>,
    cases: usize,
    requests: usize,
    failures: Vec<String>,
}

impl Harness {
    async fn new() -> Harness {
        let fixture = Fixture::new("http-schema");
        for vehicle in VEHICLES {
            fixture.add_vehicle(vehicle);
        }
        let app = router(fixture.state.clone());
        let mut harness = Harness {
            fixture,
            app,
            doc: Doc(Value::Null),
            ops: Vec::new(),
            runner: TestRunner::deterministic(),
            error_codes: BTreeSet::new(),
            baseline: Vec::new(),
            seen: BTreeMap::new(),
            cases: 0,
            requests: 0,
            failures: Vec::new(),
        };
        let reply = harness.get("/openapi.json").await;
        assert_eq!(reply.status, 200, "GET /openapi.json");
        harness.doc = Doc(reply.json().expect("the OpenAPI document is JSON"));
        harness.ops = harness.doc.operations();
        harness.error_codes = harness.doc.error_codes();
        harness.baseline = harness.snapshot().await;
        harness
    }

    async fn send(&mut self, request: Request<Body>) -> Reply {
        self.requests += 1;
        let response = self
            .app
            .clone()
            .oneshot(request)
            .await
            .unwrap_or_else(|never| match never {});
        let status = response.status().as_u16();
        let headers = response.headers().clone();
        let body = response
            .into_body()
            .collect()
            .await
            .expect("the response body")
            .to_bytes()
            .to_vec();
        Reply {
            status,
            headers,
            body,
        }
    }

    /// A GET with the valid token.
    async fn get(&mut self, uri: &str) -> Reply {
        let request = Request::get(uri)
            .header(header::AUTHORIZATION, format!("Bearer {TOKEN}"))
            .body(Body::empty())
            .expect("a GET request");
        self.send(request).await
    }

    /// Every parameterless GET the document lists with a JSON answer, as read with the
    /// valid token: what a client can see of the service's state.
    async fn snapshot(&mut self) -> Vec<(String, u16, Option<String>, Vec<u8>)> {
        let paths: Vec<String> = self
            .ops
            .iter()
            .filter(|op| {
                op.method == Method::GET
                    && op.params_in("path").next().is_none()
                    && !op.params.iter().any(|p| p.required)
            })
            .filter(|op| {
                op.responses
                    .get(&200)
                    .is_some_and(|r| r["content"].get("application/json").is_some())
            })
            .map(|op| op.path.clone())
            .collect();
        let mut views = Vec::new();
        for path in paths {
            let reply = self.get(&path).await;
            let etag = reply.header("etag").map(str::to_owned);
            views.push((path, reply.status, etag, reply.body));
        }
        views
    }

    fn fail(&mut self, message: String) {
        self.failures.push(message);
    }

    fn draw(&mut self, strategy: &BoxedStrategy<Value>) -> Value {
        strategy
            .new_tree(&mut self.runner)
            .expect("a strategy without filters always draws")
            .current()
    }

    fn draw_index(&mut self, len: usize) -> usize {
        (0..len)
            .new_tree(&mut self.runner)
            .expect("an index")
            .current()
    }

    /// The valid values of a path parameter, listed by the GET of its source.
    async fn path_values(&mut self, name: &str) -> Vec<String> {
        let &(_, source, array, field) = PATH_PARAMETER_SOURCES
            .iter()
            .find(|(param, ..)| *param == name)
            .unwrap_or_else(|| {
                panic!("no source of valid values for the path parameter {name:?}; add one to PATH_PARAMETER_SOURCES")
            });
        let listing = self
            .get(source)
            .await
            .json()
            .unwrap_or_else(|| panic!("GET {source} is not JSON"));
        let values: Vec<String> = listing[array]
            .as_array()
            .unwrap_or_else(|| panic!("GET {source} has no {array}"))
            .iter()
            .map(|item| {
                item[field]
                    .as_str()
                    .unwrap_or_else(|| panic!("an item of GET {source} has no {field}"))
                    .to_owned()
            })
            .collect();
        assert!(!values.is_empty(), "GET {source} lists no {name}");
        values
    }

    /// A valid request body for `op`, from what the GET of the same path returns: the
    /// whole body if its schema is the request's, else the property that has the
    /// request's schema. Valid by construction, including cross-field constraints the
    /// schema cannot express.
    async fn seed_body(&mut self, op: &Operation, uri: &str) -> Value {
        let schema = op.body.clone().expect("an operation with a body");
        let get = self
            .get_op(op)
            .unwrap_or_else(|| panic!("{}: no GET on the same path to seed a body from", op.id));
        let reply = self.get(uri).await;
        let value = reply
            .json()
            .unwrap_or_else(|| panic!("GET {uri} is not JSON"));
        let located = locate(&self.doc, &get_schema(&get), &schema, &value).unwrap_or_else(|| {
            panic!(
                "{}: GET {uri} holds no value of the request's schema",
                op.id
            )
        });
        if let Err(err) = self.doc.conforms(&schema, &located) {
            panic!(
                "{}: the seed from GET {uri} does not conform to the request schema: {err}",
                op.id
            );
        }
        located
    }

    fn get_op(&self, op: &Operation) -> Option<Operation> {
        self.ops
            .iter()
            .find(|other| other.path == op.path && other.method == Method::GET)
            .cloned()
    }

    async fn current_etag(&mut self, uri: &str) -> String {
        if let Some(etag) = self.get(uri).await.header("etag") {
            return etag.to_owned();
        }
        // An override that is not there: a conditional write names its state's revision.
        let rule = uri.strip_suffix("/override").unwrap_or(uri);
        self.get(rule)
            .await
            .header("etag")
            .unwrap_or_else(|| panic!("GET {uri} gives no ETag for If-Match"))
            .to_owned()
    }

    async fn build_request(
        &mut self,
        op: &Operation,
        case: &Case,
        authorization: Option<&[u8]>,
    ) -> Request<Body> {
        let uri = case.uri(op);
        let mut builder = Request::builder().method(op.method.clone()).uri(&uri);
        if let Some(value) = authorization {
            builder = builder.header(header::AUTHORIZATION, header_value(value));
        }
        if let Some(content_type) = &case.content_type {
            builder = builder.header(header::CONTENT_TYPE, header_value(content_type));
        }
        let if_match: Option<Vec<u8>> = match &case.if_match {
            IfMatch::Absent => None,
            IfMatch::Any => Some(b"*".to_vec()),
            IfMatch::Current => Some(self.current_etag(&uri).await.into_bytes()),
            IfMatch::CurrentAmongOthers => {
                let current = self.current_etag(&uri).await;
                Some(format!("\"987654\", W/\"1\", {current}").into_bytes())
            }
            IfMatch::Stale => {
                let current = self.current_etag(&uri).await;
                let revision: u64 = current.trim_matches('"').parse().expect("a numeric ETag");
                Some(format!("\"{}\"", revision + 1000).into_bytes())
            }
            IfMatch::WeakCurrent => {
                Some(format!("W/{}", self.current_etag(&uri).await).into_bytes())
            }
            IfMatch::Raw(raw) => Some(raw.clone()),
        };
        if let Some(value) = if_match {
            builder = builder.header(header::IF_MATCH, header_value(&value));
        }
        let body = case.body.clone().unwrap_or_default();
        let body = if case.stalls {
            builder = builder.extension(BodyReadTimeout(STALLED_BODY_TIMEOUT));
            let half = body.len() / 2;
            Body::new(StalledBody(Some(body[..half].to_vec().into())))
        } else {
            Body::from(body)
        };
        builder.body(body).unwrap_or_else(|err| {
            panic!(
                "{}: the harness built a bad request for {uri}: {err}",
                op.id
            )
        })
    }

    /// Sends `case` with each token variant and checks every answer.
    async fn run(&mut self, op: &Operation, case: &Case) {
        self.cases += 1;
        // HTTP_SCHEMA_TRACE=1 lists every case as it runs, to see what was drawn.
        if std::env::var_os("HTTP_SCHEMA_TRACE").is_some() {
            eprintln!(
                "TRACE {} | {} | {}",
                op.id,
                case.label,
                case.body
                    .as_deref()
                    .map(String::from_utf8_lossy)
                    .unwrap_or_default()
            );
        }
        let bearer = |token: &str| format!("Bearer {token}").into_bytes();
        let variants: Vec<(Auth, Option<Vec<u8>>, Expect)> = match &case.authorization {
            Some((value, expect)) => vec![(Auth::Custom, Some(value.clone()), *expect)],
            // Refusals first: they must leave the state as the valid request finds it.
            None if op.secured => vec![
                (Auth::Missing, None, Expect::Status(401)),
                (Auth::Wrong, Some(bearer(WRONG_TOKEN)), Expect::Status(403)),
                (Auth::Valid, Some(bearer(TOKEN)), case.expect),
            ],
            None => vec![
                (Auth::Valid, Some(bearer(TOKEN)), case.expect),
                (Auth::Missing, None, case.expect),
                (Auth::Wrong, Some(bearer(WRONG_TOKEN)), case.expect),
            ],
        };
        let mut statuses = Vec::new();
        for (auth, authorization, expect) in variants {
            let request = self.build_request(op, case, authorization.as_deref()).await;
            let reply = self.send(request).await;
            statuses.push(reply.status);
            self.seen
                .entry(op.id.clone())
                .or_default()
                .insert((auth, reply.status));
            self.check(op, case, auth, expect, &reply).await;
        }
        if !op.secured && case.authorization.is_none() && statuses.windows(2).any(|w| w[0] != w[1])
        {
            self.fail(format!(
                "{} [{}]: an operation without security answers {statuses:?} to a valid, no and a wrong token",
                op.name(),
                case.label
            ));
        }
    }

    async fn check(
        &mut self,
        op: &Operation,
        case: &Case,
        auth: Auth,
        expect: Expect,
        reply: &Reply,
    ) {
        let uri = case.uri(op);
        let context = format!(
            "{} [{}] {auth:?} token -> {} {}",
            op.name(),
            case.label,
            reply.status,
            shown_bytes(&reply.body)
        );
        // A 5xx only where the case asks for it (503 from a service made not ready).
        if reply.status >= 500 && expect != Expect::Status(reply.status) {
            self.fail(format!("server error: {context}"));
        }
        match op.responses.get(&reply.status).cloned() {
            None => self.fail(format!(
                "status {} is not documented (documented: {:?}): {context}",
                reply.status,
                op.responses.keys().collect::<Vec<_>>()
            )),
            Some(response) => self.check_documented_response(&response, reply, &context),
        }
        if reply.status >= 400 {
            let code = reply
                .json()
                .and_then(|body| body["error"].as_str().map(str::to_owned));
            match code {
                Some(code) if self.error_codes.contains(&code) => {}
                other => self.fail(format!(
                    "error code {other:?} is not one ErrorBody documents: {context}"
                )),
            }
        }
        if reply.status == 401 && reply.header("www-authenticate").is_none() {
            self.fail(format!("a 401 without WWW-Authenticate: {context}"));
        }
        let expected = match expect {
            Expect::Success => (200..300).contains(&reply.status),
            Expect::Status(status) => reply.status == status,
            Expect::Documented => true,
        };
        if !expected {
            self.fail(format!("expected {expect:?}: {context}"));
        }
        let acknowledged_write = op.is_write() && (200..300).contains(&reply.status);
        if acknowledged_write {
            self.check_visible(op, case, &uri, reply, &context).await;
            self.baseline = self.snapshot().await;
        } else {
            if reply.status == 412 {
                let current = self.current_etag(&uri).await;
                if reply.header("etag") != Some(current.as_str()) {
                    self.fail(format!(
                        "a 412 whose ETag is not the current {current}: {context}"
                    ));
                }
            }
            let now = self.snapshot().await;
            if now != self.baseline {
                let changed: Vec<&String> = now
                    .iter()
                    .zip(&self.baseline)
                    .filter(|(a, b)| a != b)
                    .map(|(a, _)| &a.0)
                    .collect();
                self.fail(format!("a request that was not an acknowledged write changed GET {changed:?}: {context}"));
                self.baseline = now;
            }
        }
    }

    /// The reply's content type, body schema and headers against the documented response.
    fn check_documented_response(&mut self, response: &Value, reply: &Reply, context: &str) {
        if let Some(content) = response.get("content").and_then(Value::as_object) {
            let actual = reply.header("content-type").map(essence);
            let documented = content
                .iter()
                .find(|(media_type, _)| Some(essence(media_type)) == actual);
            match documented {
                None => self.fail(format!(
                    "content type {actual:?} is not documented ({:?}): {context}",
                    content.keys().collect::<Vec<_>>()
                )),
                Some((media_type, media)) if essence(media_type) == "application/json" => {
                    match (reply.json(), media.get("schema")) {
                        (None, _) => self.fail(format!("the body is not JSON: {context}")),
                        (Some(body), Some(schema)) => {
                            if let Err(err) = self.doc.conforms(schema, &body) {
                                self.fail(format!("the body does not conform to the documented schema ({err}): {context}"));
                            }
                        }
                        (Some(_), None) => {}
                    }
                }
                Some(_) => {}
            }
        }
        if let Some(headers) = response.get("headers").and_then(Value::as_object) {
            for name in headers.keys() {
                if reply.header(name).is_none() {
                    self.fail(format!(
                        "the documented header {name} is missing: {context}"
                    ));
                }
            }
        }
    }

    /// After an acknowledged write: the GET of the same path returns what the write
    /// answered, and a PUT's body is in it.
    async fn check_visible(
        &mut self,
        op: &Operation,
        case: &Case,
        uri: &str,
        reply: &Reply,
        context: &str,
    ) {
        let Some(get) = self.get_op(op) else {
            self.fail(format!(
                "a write without a GET on its path, so it cannot be seen: {context}"
            ));
            return;
        };
        let after = self.get(uri).await;
        if op.method == Method::DELETE && OPTIONAL_RESOURCES.contains(&op.path.as_str()) {
            if after.status != 404 {
                self.fail(format!(
                    "GET {uri} after the delete answered {}: {context}",
                    after.status
                ));
            }
            return;
        }
        if after.status != 200 {
            self.fail(format!(
                "GET {uri} after the write answered {}: {context}",
                after.status
            ));
            return;
        }
        let got = after.json().unwrap_or(Value::Null);
        let write_schema = op.responses.get(&reply.status).map(response_schema);
        if write_schema.is_some() && write_schema == Some(get_schema(&get)) {
            if reply.json().as_ref() != Some(&got) {
                self.fail(format!(
                    "GET {uri} after the write returns {}: {context}",
                    shown(&got)
                ));
            }
            if reply.header("etag").is_some() && reply.header("etag") != after.header("etag") {
                self.fail(format!(
                    "the write's ETag {:?} is not the next GET's {:?}: {context}",
                    reply.header("etag"),
                    after.header("etag")
                ));
            }
        }
        if let (Some(schema), Some(body)) = (&op.body, &case.body) {
            let sent: Value = match serde_json::from_slice(body) {
                Ok(sent) => sent,
                Err(_) => {
                    return self.fail(format!(
                        "an acknowledged write of a body that is not JSON: {context}"
                    ))
                }
            };
            let stored = locate(&self.doc, &get_schema(&get), schema, &got);
            if !stored
                .as_ref()
                .is_some_and(|stored| contained(&sent, stored))
            {
                self.fail(format!(
                    "the written {} is not what GET {uri} returns ({}): {context}",
                    shown(&sent),
                    shown(&got)
                ));
            }
        }
    }
}

fn header_value(bytes: &[u8]) -> HeaderValue {
    HeaderValue::from_bytes(bytes).unwrap_or_else(|err| panic!("header value {bytes:?}: {err}"))
}

/// The JSON schema of a documented response (null if it has none).
fn response_schema(response: &Value) -> Value {
    response["content"]["application/json"]["schema"].clone()
}

fn get_schema(get: &Operation) -> Value {
    get.responses
        .get(&200)
        .map(response_schema)
        .unwrap_or(Value::Null)
}

/// The part of `value` (of schema `outer`) that has schema `inner`: the whole value if
/// the schemas are the same, else the property declared with it.
fn locate(doc: &Doc, outer: &Value, inner: &Value, value: &Value) -> Option<Value> {
    if outer == inner {
        return Some(value.clone());
    }
    let properties = doc.resolve(outer).get("properties")?.as_object()?;
    properties
        .iter()
        .find(|(_, property)| *property == inner)
        .and_then(|(name, _)| value.get(name).cloned())
}

// ---------------------------------------------------------------------------------------
// Case generation
// ---------------------------------------------------------------------------------------

impl Harness {
    /// Every case of `op`: good ones first, then the broken ones.
    async fn cases_of(&mut self, op: &Operation) -> Vec<Case> {
        let mut good_paths: BTreeMap<String, Vec<String>> = BTreeMap::new();
        let path_params: Vec<Param> = op.params_in("path").cloned().collect();
        for param in &path_params {
            let values = self.path_values(&param.name).await;
            good_paths.insert(param.name.clone(), values);
        }
        // One path for the cases that break something else.
        let first_path: BTreeMap<String, String> = good_paths
            .iter()
            .map(|(name, values)| (name.clone(), percent_encoded(&values[0])))
            .collect();
        let base = Case {
            label: String::new(),
            path_values: first_path.clone(),
            query: None,
            if_match: IfMatch::Absent,
            authorization: None,
            content_type: None,
            body: None,
            stalls: false,
            expect: if op.method == Method::GET && OPTIONAL_RESOURCES.contains(&op.path.as_str()) {
                Expect::Documented
            } else {
                Expect::Success
            },
        };
        let seed = match &op.body {
            Some(_) => Some(self.seed_body(op, &base.uri(op)).await),
            None => None,
        };
        let base = Case {
            content_type: seed.as_ref().map(|_| b"application/json".to_vec()),
            body: seed.as_ref().map(|seed| seed.to_string().into_bytes()),
            ..base
        };
        let with = |label: &str| Case {
            label: label.to_owned(),
            ..base.clone()
        };
        let mut cases = vec![with("the seed")];

        // Good path values: every one for a read; a few from a small pool for a write.
        for (name, values) in &good_paths {
            let picks: Vec<String> = if op.is_write() {
                let pool = &values[..values.len().min(WRITE_PATH_POOL)];
                (0..GOOD_WRITE_PATHS)
                    .map(|_| pool[self.draw_index(pool.len())].clone())
                    .collect()
            } else {
                values.clone()
            };
            for value in picks {
                let mut case = with(&format!("{name} = {value}"));
                case.path_values
                    .insert(name.clone(), percent_encoded(&value));
                cases.push(case);
            }
            // The same values, spelled otherwise.
            let value = &values[values.len() - 1];
            for (how, text) in [
                ("in lower case", value.to_lowercase()),
                (
                    "percent-encoded",
                    value.bytes().map(|b| format!("%{b:02X}")).collect(),
                ),
            ] {
                let mut case = with(&format!("{name} = {value} {how}"));
                if value.to_lowercase() != *value && how == "in lower case" {
                    // Accepted where the parameter's description says so.
                    let either_case = path_params
                        .iter()
                        .any(|p| p.name == *name && p.description.contains("either case"));
                    case.expect = if either_case {
                        Expect::Success
                    } else {
                        Expect::Status(404)
                    };
                }
                case.path_values.insert(name.clone(), text);
                cases.push(case);
            }
        }

        // Good bodies drawn from the schema. Those that take other oneOf alternatives
        // than the seed are broken too, below.
        let mut to_break: Vec<Value> = seed.iter().cloned().collect();
        if let (Some(schema), Some(seed)) = (&op.body, &seed) {
            let strategy = self.doc.good(schema, Some(seed));
            let mut signatures = BTreeSet::new();
            let mut signature = Vec::new();
            self.doc.branches(schema, seed, "$", &mut signature);
            signatures.insert(signature);
            for i in 0..GOOD_BODIES {
                let body = self.draw(&strategy);
                let mut signature = Vec::new();
                self.doc.branches(schema, &body, "$", &mut signature);
                if signatures.insert(signature) {
                    to_break.push(body.clone());
                }
                let mut case = with(&format!("drawn body {i}: {}", shown(&body)));
                case.body = Some(body.to_string().into_bytes());
                if op.takes_if_match() {
                    case.if_match = [
                        IfMatch::Absent,
                        IfMatch::Any,
                        IfMatch::Current,
                        IfMatch::CurrentAmongOthers,
                    ][i % 4]
                        .clone();
                }
                for (name, values) in &good_paths {
                    let pool = &values[..values.len().min(WRITE_PATH_POOL)];
                    let pick = pool[self.draw_index(pool.len())].clone();
                    case.path_values
                        .insert(name.clone(), percent_encoded(&pick));
                }
                cases.push(case);
            }
        } else if op.takes_if_match() {
            for (i, if_match) in [
                IfMatch::Absent,
                IfMatch::Any,
                IfMatch::Current,
                IfMatch::CurrentAmongOthers,
            ]
            .into_iter()
            .enumerate()
            {
                let mut case = with(&format!("If-Match {if_match:?}, {i}"));
                case.if_match = if_match;
                cases.push(case);
            }
        }

        // Good query strings drawn from the parameters' schemas.
        let query_params: Vec<Param> = op.params_in("query").cloned().collect();
        if !query_params.is_empty() {
            let strategies: Vec<(String, BoxedStrategy<Value>)> = query_params
                .iter()
                .map(|p| (p.name.clone(), self.doc.good(&p.schema, None)))
                .collect();
            for i in 0..GOOD_QUERIES {
                let mut pairs = Vec::new();
                for (name, strategy) in &strategies {
                    // Each parameter is optional; leave some out.
                    if self.draw_index(3) > 0 {
                        let value = self.draw(strategy);
                        let text = value
                            .as_str()
                            .map_or_else(|| value.to_string(), str::to_owned);
                        pairs.push(format!("{name}={}", percent_encoded(&text)));
                    }
                }
                let mut case = with(&format!("drawn query {i}"));
                case.query = Some(pairs.join("&"));
                cases.push(case);
            }
        }
        // Query parameters the document does not name are ignored.
        let mut case = with("an undocumented query parameter");
        case.query = Some("unexpected=1&%FF=%FF".into());
        cases.push(case);

        // --- Broken requests ---
        for param in op.params_in("path") {
            for (label, text, status) in bad_path_values() {
                let mut case = with(&format!("{}: {label}", param.name));
                case.path_values.insert(param.name.clone(), text);
                case.expect = Expect::Status(status);
                cases.push(case);
            }
        }
        for param in &query_params {
            for text in bad_query_value_candidates() {
                match query_value_validity(&param.schema, &text) {
                    Validity::Valid => {}
                    Validity::Unspecified => {}
                    Validity::Invalid => {
                        let mut case = with(&format!("{} = {}", param.name, shown(&json!(text))));
                        case.query = Some(format!("{}={text}", param.name));
                        case.expect = Expect::Status(400);
                        cases.push(case);
                    }
                }
            }
            let mut case = with(&format!("{} given twice", param.name));
            case.query = Some(format!("{0}=1&{0}=2", param.name));
            case.expect = Expect::Documented;
            cases.push(case);
        }
        if let Some(schema) = &op.body {
            for (i, valid) in to_break.iter().enumerate() {
                for broken in self.doc.broken_bodies(schema, valid) {
                    let mut case = with(&format!("body {i}, {}", broken.label));
                    case.body = Some(broken.body);
                    case.expect = broken.expect;
                    cases.push(case);
                }
            }
        }
        if let (Some(_), Some(seed)) = (&op.body, &seed) {
            for (content_type, expect) in [
                (None, Expect::Status(415)),
                (Some(&b"text/plain"[..]), Expect::Status(415)),
                (
                    Some(b"application/x-www-form-urlencoded"),
                    Expect::Status(415),
                ),
                (
                    Some(b"multipart/form-data; boundary=x"),
                    Expect::Status(415),
                ),
                (Some(b"application/jsonl"), Expect::Status(415)),
                (Some(b"application/\xffjson"), Expect::Status(415)),
                (Some(b"application/json; charset=utf-8"), Expect::Success),
                (Some(b"APPLICATION/JSON"), Expect::Success),
            ] {
                let mut case = with(&format!(
                    "Content-Type {:?}",
                    content_type.map(String::from_utf8_lossy)
                ));
                case.content_type = content_type.map(<[u8]>::to_vec);
                case.expect = expect;
                cases.push(case);
            }
            let mut too_large = seed.to_string().into_bytes();
            too_large.resize(MAX_BODY_BYTES + 1, b' ');
            let mut case = with("a body one byte over the limit");
            case.body = Some(too_large);
            case.expect = Expect::Status(413);
            cases.push(case);
            let mut case = with("a body that stops coming half way");
            case.stalls = true;
            case.expect = Expect::Status(408);
            cases.push(case);
        }
        if op.takes_if_match() {
            let bad: Vec<(&str, IfMatch, u16)> = vec![
                ("a stale ETag", IfMatch::Stale, 412),
                ("the current ETag, weak", IfMatch::WeakCurrent, 412),
                ("an unquoted revision", IfMatch::Raw(b"3".to_vec()), 400),
                ("* in a list", IfMatch::Raw(b"*, \"1\"".to_vec()), 400),
                ("an unterminated quote", IfMatch::Raw(b"\"0".to_vec()), 400),
                (
                    "two tags without a comma",
                    IfMatch::Raw(b"\"0\" \"1\"".to_vec()),
                    400,
                ),
                (
                    "bytes that are not ASCII",
                    IfMatch::Raw(b"\"\xff\"".to_vec()),
                    400,
                ),
                (
                    "a revision beyond u64",
                    IfMatch::Raw(b"\"18446744073709551616\"".to_vec()),
                    412,
                ),
            ];
            for (label, if_match, status) in bad {
                let mut case = with(&format!("If-Match: {label}"));
                case.if_match = if_match;
                case.expect = Expect::Status(status);
                cases.push(case);
            }
        }
        if op.secured {
            let long = "a".repeat(10_000);
            let forms: Vec<(&str, Vec<u8>, Expect)> = vec![
                (
                    "another scheme",
                    b"Basic YWxpY2U6c2VjcmV0".to_vec(),
                    Expect::Status(401),
                ),
                (
                    "a scheme without a token",
                    b"Bearer".to_vec(),
                    Expect::Status(401),
                ),
                (
                    "a scheme and spaces",
                    b"Bearer    ".to_vec(),
                    Expect::Status(401),
                ),
                (
                    "a token without a scheme",
                    TOKEN.as_bytes().to_vec(),
                    Expect::Status(401),
                ),
                (
                    "the token with one more character",
                    format!("Bearer {TOKEN}x").into_bytes(),
                    Expect::Status(403),
                ),
                (
                    "the token cut short",
                    format!("Bearer {}", &TOKEN[..TOKEN.len() - 1]).into_bytes(),
                    Expect::Status(403),
                ),
                (
                    "a token of bytes that are not ASCII",
                    [&b"Bearer "[..], &[0xff; 24]].concat(),
                    Expect::Status(403),
                ),
                (
                    "a 10000-character token",
                    format!("Bearer {long}").into_bytes(),
                    Expect::Status(403),
                ),
                (
                    "the token, scheme in lower case",
                    format!("bearer {TOKEN}").into_bytes(),
                    base.expect,
                ),
                (
                    "the token between extra spaces",
                    format!("Bearer   {TOKEN}  ").into_bytes(),
                    base.expect,
                ),
            ];
            for (label, value, expect) in forms {
                let mut case = with(&format!("Authorization: {label}"));
                case.authorization = Some((value, expect));
                cases.push(case);
            }
        }
        cases
    }
}

/// Every byte but the unreserved ones (RFC 3986) as `%XX`: fit for a path segment or a
/// query value.
fn percent_encoded(text: &str) -> String {
    text.bytes()
        .map(|b| {
            if b.is_ascii_alphanumeric() || b"-._~".contains(&b) {
                char::from(b).to_string()
            } else {
                format!("%{b:02X}")
            }
        })
        .collect()
}

/// Path values no endpoint knows, and what they should get: 404 for a well-formed value
/// that names nothing, 400 for one that does not decode to UTF-8 text.
fn bad_path_values() -> Vec<(&'static str, String, u16)> {
    vec![
        ("an unknown value", "ZZ".into(), 404),
        ("an unknown long value", "no-such-thing-here".into(), 404),
        ("4096 characters", "A".repeat(4096), 404),
        ("a percent-encoded NUL", "%00".into(), 404),
        ("a percent-encoded slash", "C%2FA".into(), 404),
        ("percent-encoded UTF-8", "%C3%A9".into(), 404),
        ("a right-to-left override", "%E2%80%AECA".into(), 404),
        ("dot-dot", "..".into(), 404),
        ("a percent-encoded space", "CA%20".into(), 404),
        ("a percent sign that encodes nothing", "C%".into(), 404),
        (
            "percent-encoded bytes that are not UTF-8",
            "%FF%FE".into(),
            400,
        ),
        ("a truncated UTF-8 sequence", "CA%C3".into(), 400),
    ]
}

fn bad_query_value_candidates() -> Vec<String> {
    let mut values: Vec<String> = [
        "-1",
        "abc",
        "1.5",
        "",
        "1e3",
        "0x10",
        "%FF",
        "1%00",
        "++1",
        "NaN",
        "9223372036854775808",
        "-9223372036854775809",
        "18446744073709551616",
    ]
    .into_iter()
    .map(str::to_owned)
    .collect();
    values.push("9".repeat(10_000));
    values
}

enum Validity {
    Valid,
    Invalid,
    /// An integer beyond int64 for a parameter whose schema names no format: the
    /// document does not say, so the harness does not judge.
    Unspecified,
}

/// Whether a query value (as sent, percent-encoded) conforms to the parameter's schema.
fn query_value_validity(schema: &Value, text: &str) -> Validity {
    let types = types_of(schema).unwrap_or_default();
    if !types.iter().any(|t| t == "integer") {
        panic!("the harness only knows integer query parameters, not {schema}");
    }
    let is_integer = {
        let digits = text.strip_prefix(['-', '+']).unwrap_or(text);
        !digits.is_empty() && digits.bytes().all(|b| b.is_ascii_digit())
    };
    if !is_integer {
        return Validity::Invalid;
    }
    let Ok(n) = text.parse::<i128>() else {
        return if schema.get("format").is_some() {
            Validity::Invalid
        } else {
            Validity::Unspecified
        };
    };
    let (low, high) = integer_range(schema);
    if (i128::from(low)..=i128::from(high)).contains(&n) {
        Validity::Valid
    } else if schema.get("format").is_none() && n > i128::from(i64::MAX) {
        Validity::Unspecified
    } else {
        Validity::Invalid
    }
}

/// The order operations run in: writes first, then the reads of what may be absent
/// (while the writes' overrides are there), deletes next, other reads last, so that
/// the reads (the audit log, overridden rules) see what the writes made.
fn run_order(op: &Operation) -> u8 {
    match op.method {
        Method::GET if OPTIONAL_RESOURCES.contains(&op.path.as_str()) => 1,
        Method::GET => 3,
        Method::DELETE => 2,
        _ => 0,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_documented_operation_keeps_the_documents_promises() {
    let mut harness = Harness::new().await;
    let mut ops = harness.ops.clone();
    ops.sort_by_key(run_order);
    for op in &ops {
        let cases = harness.cases_of(op).await;
        for case in &cases {
            harness.run(op, case).await;
        }
    }
    // Some statuses only a change of the service's environment provokes. 503 (not
    // ready): the harness clears the readiness flag and sends the operation's plain case.
    for op in ops.iter().filter(|op| op.responses.contains_key(&503)) {
        harness.fixture.state.ready.store(false, Ordering::Release);
        harness.baseline = harness.snapshot().await;
        let mut cases = harness.cases_of(op).await;
        cases.truncate(1);
        for case in &mut cases {
            case.label = "the service not ready".into();
            case.expect = Expect::Status(503);
            harness.run(op, case).await;
        }
        harness.fixture.state.ready.store(true, Ordering::Release);
        harness.baseline = harness.snapshot().await;
    }
    // 401 and 403 on the reads: when the service runs with --api-reads-need-token, the
    // operations whose token is optional need one.
    harness.fixture.state.reads_need_token = true;
    harness.app = router(harness.fixture.state.clone());
    for op in ops.iter().filter(|op| op.token_optional) {
        let mut cases = harness.cases_of(op).await;
        cases.truncate(1);
        let secured = Operation {
            secured: true,
            ..op.clone()
        };
        for case in &mut cases {
            case.label = "reads need a token".into();
            harness.run(&secured, case).await;
        }
    }
    harness.fixture.state.reads_need_token = false;
    harness.app = router(harness.fixture.state.clone());

    // Every operation was exercised, every documented status seen.
    for op in &harness.ops {
        let seen = harness.seen.get(&op.id).cloned().unwrap_or_default();
        if !seen
            .iter()
            .any(|(auth, status)| matches!(auth, Auth::Valid) && (200..300).contains(status))
        {
            harness.failures.push(format!(
                "{}: no request with a valid token succeeded",
                op.name()
            ));
        }
        let statuses: BTreeSet<u16> = seen.iter().map(|(_, status)| *status).collect();
        for documented in op.responses.keys().filter(|s| **s < 500) {
            if !statuses.contains(documented) {
                harness.failures.push(format!(
                    "{}: the documented {documented} was never answered (seen: {statuses:?})",
                    op.name()
                ));
            }
        }
    }
    println!(
        "{} operations, {} cases, {} requests",
        harness.ops.len(),
        harness.cases,
        harness.requests
    );
    if !harness.failures.is_empty() {
        let count = harness.failures.len();
        let shown: Vec<&String> = harness.failures.iter().take(60).collect();
        panic!(
            "{count} failures:\n{}",
            shown
                .iter()
                .map(|s| s.as_str())
                .collect::<Vec<_>>()
                .join("\n")
        );
    }
}

#[tokio::test]
async fn every_documented_path_serves_exactly_its_documented_methods() {
    let mut harness = Harness::new().await;
    let mut by_path: BTreeMap<String, Vec<Operation>> = BTreeMap::new();
    for op in harness.ops.clone() {
        by_path.entry(op.path.clone()).or_default().push(op);
    }
    for (path, ops) in by_path {
        let mut uri = path.clone();
        for param in ops[0].params_in("path") {
            let values = harness.path_values(&param.name).await;
            uri = uri.replace(&format!("{{{}}}", param.name), &values[0]);
        }
        let documented: BTreeSet<String> = ops.iter().map(|op| op.method.to_string()).collect();
        let mut allowed = documented.clone();
        if documented.contains("GET") {
            // HTTP serves HEAD wherever it serves GET.
            allowed.insert("HEAD".into());
        }
        for method in [
            Method::GET,
            Method::PUT,
            Method::POST,
            Method::DELETE,
            Method::PATCH,
        ] {
            if allowed.contains(method.as_str()) {
                continue;
            }
            let request = Request::builder()
                .method(method.clone())
                .uri(&uri)
                .header(header::AUTHORIZATION, format!("Bearer {TOKEN}"))
                .body(Body::empty())
                .expect("a request");
            let reply = harness.send(request).await;
            assert_eq!(
                reply.status,
                405,
                "{method} {uri}: {}",
                shown_bytes(&reply.body)
            );
            let body = reply
                .json()
                .unwrap_or_else(|| panic!("{method} {uri}: the 405 is not JSON"));
            assert_eq!(body["error"], "method_not_allowed", "{method} {uri}");
            let allow: BTreeSet<String> = reply
                .header("allow")
                .unwrap_or_else(|| panic!("{method} {uri}: a 405 without Allow"))
                .split(',')
                .map(|m| m.trim().to_owned())
                .collect();
            assert_eq!(
                allow, allowed,
                "{method} {uri}: Allow is not the documented methods"
            );
        }
    }
}
