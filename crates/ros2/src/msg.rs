//! The `.msg` definitions the controller speaks, and their type hashes.
//!
//! ROS 2 (Jazzy and later) puts a type hash in every rmw_zenoh key expression: REP-2016's
//! `RIHS01_<sha256>`, the SHA-256 of a JSON description of the message's fields and of
//! every type they refer to. The hash is computed here from the `.msg` text itself, so
//! a field added to a message changes its hash with it; the suite checks every hash
//! against an implementation written elsewhere (PyPI's `rosbags`).
//!
//! Only what the hash needs is parsed: field types and names. Constants and default
//! values are part of the text but not of the hash.

use std::collections::BTreeMap;
use std::fmt::Write;

use sha2::{Digest, Sha256};

/// One message definition: its full name (`pkg/msg/Type`) and its `.msg` text.
#[derive(Debug, Clone, Copy)]
pub struct Definition {
    pub name: &'static str,
    pub text: &'static str,
}

macro_rules! definitions {
    ($($name:literal => $path:literal),* $(,)?) => {
        &[$(Definition { name: $name, text: include_str!($path) }),*]
    };
}

/// Every definition the controller's messages use: its own package (`crosswalk_msgs`,
/// in `proto/ros2/`), the standard types they embed, and the Autoware messages it
/// publishes (vendored from upstream, `proto/ros2/vendor/`).
pub const DEFINITIONS: &[Definition] = definitions![
    "crosswalk_msgs/msg/AccelerationCommand" => "../../../proto/ros2/crosswalk_msgs/msg/AccelerationCommand.msg",
    "crosswalk_msgs/msg/Fallback" => "../../../proto/ros2/crosswalk_msgs/msg/Fallback.msg",
    "crosswalk_msgs/msg/Mode" => "../../../proto/ros2/crosswalk_msgs/msg/Mode.msg",
    "crosswalk_msgs/msg/ModeChange" => "../../../proto/ros2/crosswalk_msgs/msg/ModeChange.msg",
    "crosswalk_msgs/msg/PedestrianTrack" => "../../../proto/ros2/crosswalk_msgs/msg/PedestrianTrack.msg",
    "crosswalk_msgs/msg/Perception" => "../../../proto/ros2/crosswalk_msgs/msg/Perception.msg",
    "crosswalk_msgs/msg/Reason" => "../../../proto/ros2/crosswalk_msgs/msg/Reason.msg",
    "crosswalk_msgs/msg/RoadGeometry" => "../../../proto/ros2/crosswalk_msgs/msg/RoadGeometry.msg",
    "builtin_interfaces/msg/Time" => "../../../proto/ros2/vendor/builtin_interfaces/msg/Time.msg",
    "std_msgs/msg/Header" => "../../../proto/ros2/vendor/std_msgs/msg/Header.msg",
    "std_msgs/msg/String" => "../../../proto/ros2/vendor/std_msgs/msg/String.msg",
    "geometry_msgs/msg/Point" => "../../../proto/ros2/vendor/geometry_msgs/msg/Point.msg",
    "geometry_msgs/msg/Pose" => "../../../proto/ros2/vendor/geometry_msgs/msg/Pose.msg",
    "geometry_msgs/msg/Quaternion" => "../../../proto/ros2/vendor/geometry_msgs/msg/Quaternion.msg",
    "unique_identifier_msgs/msg/UUID" => "../../../proto/ros2/vendor/unique_identifier_msgs/msg/UUID.msg",
    "autoware_control_msgs/msg/Longitudinal" => "../../../proto/ros2/vendor/autoware_control_msgs/msg/Longitudinal.msg",
    "autoware_adapi_v1_msgs/msg/CooperationDecision" => "../../../proto/ros2/vendor/autoware_adapi_v1_msgs/msg/CooperationDecision.msg",
    "autoware_adapi_v1_msgs/msg/CooperationStatus" => "../../../proto/ros2/vendor/autoware_adapi_v1_msgs/msg/CooperationStatus.msg",
    "autoware_adapi_v1_msgs/msg/VelocityFactor" => "../../../proto/ros2/vendor/autoware_adapi_v1_msgs/msg/VelocityFactor.msg",
    "autoware_adapi_v1_msgs/msg/VelocityFactorArray" => "../../../proto/ros2/vendor/autoware_adapi_v1_msgs/msg/VelocityFactorArray.msg",
];

/// A definition that cannot be hashed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum MsgError {
    #[error("no definition of {0}")]
    Unknown(String),
    #[error("{message}, line {line}: {text:?}")]
    Syntax {
        message: String,
        line: usize,
        text: String,
    },
}

/// REP-2016's field type ids (`type_description_interfaces/msg/FieldType`).
const NESTED_TYPE: u8 = 1;
const BOUNDED_STRING: u8 = 21;
const ARRAY_OFFSET: u8 = 48;
const BOUNDED_SEQUENCE_OFFSET: u8 = 96;
const UNBOUNDED_SEQUENCE_OFFSET: u8 = 144;

fn primitive_id(name: &str) -> Option<u8> {
    Some(match name {
        "int8" => 2,
        "uint8" => 3,
        "int16" => 4,
        "uint16" => 5,
        "int32" => 6,
        "uint32" => 7,
        "int64" => 8,
        "uint64" => 9,
        "float32" => 10,
        "float64" => 11,
        "char" => 13,
        "bool" => 15,
        "byte" => 16,
        "string" => 17,
        _ => return None,
    })
}

/// A field as the hash describes it.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Field {
    name: String,
    type_id: u8,
    capacity: u64,
    string_capacity: u64,
    nested_type_name: String,
}

/// `pkg/msg/Type` for a type written `Type`, `pkg/Type` or `pkg/msg/Type` in `package`.
fn full_name(written: &str, package: &str) -> String {
    match written.split('/').collect::<Vec<_>>()[..] {
        [name] => format!("{package}/msg/{name}"),
        [pkg, name] => format!("{pkg}/msg/{name}"),
        _ => written.to_owned(),
    }
}

fn parse_fields(text: &str, package: &str) -> Result<Vec<Field>, MsgError> {
    let mut fields = Vec::new();
    for (index, raw) in text.lines().enumerate() {
        let line = raw.split('#').next().unwrap_or("").trim();
        // `TYPE NAME=VALUE` is a constant; `<=` is a bound, part of a field's type.
        let constant = line
            .char_indices()
            .any(|(at, c)| c == '=' && !line[..at].ends_with('<'));
        if line.is_empty() || constant {
            // A blank line, a comment, or a constant: no part of the type's fields.
            continue;
        }
        let syntax = |message: &str| MsgError::Syntax {
            message: message.to_owned(),
            line: index + 1,
            text: raw.to_owned(),
        };
        let mut words = line.split_whitespace();
        let (Some(written), Some(name)) = (words.next(), words.next()) else {
            return Err(syntax("a field is a type and a name"));
        };
        // Anything after the name is a default value, which the hash leaves out.
        let (base, array) = match written.find('[') {
            Some(at) => (&written[..at], Some(&written[at + 1..])),
            None => (written, None),
        };
        let (increment, capacity) = match array {
            None => (0, 0),
            Some("]") => (UNBOUNDED_SEQUENCE_OFFSET, 0),
            Some(bound) => {
                let bound = bound
                    .strip_suffix(']')
                    .ok_or_else(|| syntax("an array bound ends with ]"))?;
                match bound.strip_prefix("<=") {
                    Some(max) => (
                        BOUNDED_SEQUENCE_OFFSET,
                        max.parse()
                            .map_err(|_| syntax("a sequence bound is a number"))?,
                    ),
                    None => (
                        ARRAY_OFFSET,
                        bound
                            .parse()
                            .map_err(|_| syntax("an array size is a number"))?,
                    ),
                }
            }
        };
        let (base_id, string_capacity, nested_type_name) = match base.split_once("<=") {
            Some(("string", max)) => (
                BOUNDED_STRING,
                max.parse()
                    .map_err(|_| syntax("a string bound is a number"))?,
                String::new(),
            ),
            Some(_) => return Err(syntax("only strings take a <= bound")),
            None => match primitive_id(base) {
                Some(id) => (id, 0, String::new()),
                None => (NESTED_TYPE, 0, full_name(base, package)),
            },
        };
        fields.push(Field {
            name: name.to_owned(),
            type_id: base_id + increment,
            capacity,
            string_capacity,
            nested_type_name,
        });
    }
    if fields.is_empty() {
        // As rosidl does for an empty message.
        fields.push(Field {
            name: "structure_needs_at_least_one_member".to_owned(),
            type_id: 3,
            capacity: 0,
            string_capacity: 0,
            nested_type_name: String::new(),
        });
    }
    Ok(fields)
}

fn definition(name: &str) -> Result<&'static Definition, MsgError> {
    DEFINITIONS
        .iter()
        .find(|d| d.name == name)
        .ok_or_else(|| MsgError::Unknown(name.to_owned()))
}

/// The fields of `name` and of every type it refers to, by full name.
fn collect(name: &str, into: &mut BTreeMap<String, Vec<Field>>) -> Result<(), MsgError> {
    if into.contains_key(name) {
        return Ok(());
    }
    let package = name.split('/').next().unwrap_or("");
    let fields = parse_fields(definition(name)?.text, package)?;
    into.insert(name.to_owned(), fields.clone());
    for field in fields.iter().filter(|f| !f.nested_type_name.is_empty()) {
        collect(&field.nested_type_name, into)?;
    }
    Ok(())
}

/// One type's description as REP-2016 hashes it, written as Python's `json.dumps` writes
/// it (`", "` and `": "` separators), which is what the reference implementations hash.
fn describe(name: &str, fields: &[Field], out: &mut String) {
    let _ = write!(out, "{{\"type_name\": \"{name}\", \"fields\": [");
    for (i, f) in fields.iter().enumerate() {
        if i > 0 {
            out.push_str(", ");
        }
        let _ = write!(
            out,
            "{{\"name\": \"{}\", \"type\": {{\"type_id\": {}, \"capacity\": {}, \"string_capacity\": {}, \"nested_type_name\": \"{}\"}}}}",
            f.name, f.type_id, f.capacity, f.string_capacity, f.nested_type_name
        );
    }
    out.push_str("]}");
}

/// REP-2016's type hash of `name` (`pkg/msg/Type`): `RIHS01_` and 64 lower-case hex.
pub fn type_hash(name: &str) -> Result<String, MsgError> {
    let mut all = BTreeMap::new();
    collect(name, &mut all)?;
    let mut json = String::from("{\"type_description\": ");
    describe(name, &all[name], &mut json);
    json.push_str(", \"referenced_type_descriptions\": [");
    let mut first = true;
    for (other, fields) in all.iter().filter(|(n, _)| n.as_str() != name) {
        if !first {
            json.push_str(", ");
        }
        first = false;
        describe(other, fields, &mut json);
    }
    json.push_str("]}");
    let digest = Sha256::digest(json.as_bytes());
    let mut hash = String::with_capacity(7 + 64);
    hash.push_str("RIHS01_");
    for byte in digest {
        let _ = write!(hash, "{byte:02x}");
    }
    Ok(hash)
}

/// The name rmw_zenoh gives a type in keys and tokens: `pkg::msg::dds_::Type_`.
pub fn dds_type_name(name: &str) -> String {
    match name.split('/').collect::<Vec<_>>()[..] {
        [pkg, "msg", ty] => format!("{pkg}::msg::dds_::{ty}_"),
        _ => name.replace('/', "::"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_standard_types_hash_as_ros_2_jazzy_publishes_them() {
        // The hashes ROS 2 Jazzy's own packages carry (and rmw_zenoh's design document
        // and other implementations quote).
        assert_eq!(
            type_hash("builtin_interfaces/msg/Time").unwrap(),
            "RIHS01_b106235e25a4c5ed35098aa0a61a3ee9c9b18d197f398b0e4206cea9acf9c197"
        );
        assert_eq!(
            type_hash("std_msgs/msg/Header").unwrap(),
            "RIHS01_f49fb3ae2cf070f793645ff749683ac6b06203e41c891e17701b1cb597ce6a01"
        );
        assert_eq!(
            type_hash("autoware_control_msgs/msg/Longitudinal").unwrap(),
            "RIHS01_4ac4a6b5085ee6bb12067b763568abbf68ec3f2baf64b49e1da360aa6413edc1"
        );
        assert_eq!(
            type_hash("autoware_adapi_v1_msgs/msg/VelocityFactorArray").unwrap(),
            "RIHS01_f746f8f6d562ddc993d49ca5dd32857ef19a621fa62342d515bbbf0e84bd6133"
        );
    }

    #[test]
    fn fields_arrays_bounds_constants_and_defaults_parse() {
        let fields = parse_fields(
            "uint8 A = 1 # a constant\nfloat64 w 1\nT[] t\nuint8[16] u\npkg/U[<=1] v\nstring<=8 s\n",
            "p",
        )
        .unwrap();
        let ids: Vec<(u8, u64, u64, &str)> = fields
            .iter()
            .map(|f| {
                (
                    f.type_id,
                    f.capacity,
                    f.string_capacity,
                    f.nested_type_name.as_str(),
                )
            })
            .collect();
        assert_eq!(
            ids,
            [
                (11, 0, 0, ""),
                (145, 0, 0, "p/msg/T"),
                (51, 16, 0, ""),
                (97, 1, 0, "pkg/msg/U"),
                (21, 0, 8, ""),
            ]
        );
        assert!(parse_fields("float64\n", "p").is_err());
        assert!(parse_fields("uint8[x] a\n", "p").is_err());
        assert!(matches!(
            type_hash("nope/msg/Nope"),
            Err(MsgError::Unknown(_))
        ));
    }

    #[test]
    fn dds_names_are_rmw_zenohs() {
        assert_eq!(
            dds_type_name("crosswalk_msgs/msg/AccelerationCommand"),
            "crosswalk_msgs::msg::dds_::AccelerationCommand_"
        );
    }
}
