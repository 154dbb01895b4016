//! The ROS 2 messages checked by an implementation no one here wrote: PyPI's `rosbags`
//! (`deploy/local/install-test-tools.sh` installs it). Every message's type hash equals
//! rosbags' for the same `.msg` text; the controller's CDR decodes in rosbags field for
//! field, and rosbags' CDR decodes here into the same value.

use std::path::{Path, PathBuf};
use std::process::Command;

use serde::de::DeserializeOwned;
use serde::Serialize;

use crosswalk_ros2::cdr;
use crosswalk_ros2::msg::{type_hash, DEFINITIONS};
use crosswalk_ros2::types::*;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// A step on the scratch directory: writing the files for rosbags, or checking its.
type Step = Box<dyn Fn(&Path) -> Result<(), String>>;

struct Sample {
    name: &'static str,
    write: Step,
    check: Step,
}

fn file_stem(name: &str) -> String {
    name.replace('/', ".")
}

/// Writes `value`'s CDR and JSON for rosbags, and later checks rosbags' CDR of it.
fn sample<T>(name: &'static str, value: T) -> Sample
where
    T: Serialize + DeserializeOwned + PartialEq + std::fmt::Debug + Clone + 'static,
{
    let written = value.clone();
    Sample {
        name,
        write: Box::new(move |dir| {
            let stem = file_stem(name);
            let bytes = cdr::encode(&written).map_err(|e| e.to_string())?;
            std::fs::write(dir.join(format!("{stem}.cdr")), bytes).map_err(|e| e.to_string())?;
            let json = serde_json::to_string(&written).map_err(|e| e.to_string())?;
            std::fs::write(dir.join(format!("{stem}.json")), json).map_err(|e| e.to_string())
        }),
        check: Box::new(move |dir| {
            let path = dir.join(format!("{}.rosbags.cdr", file_stem(name)));
            let bytes = std::fs::read(&path).map_err(|e| format!("{}: {e}", path.display()))?;
            let decoded: T = cdr::decode(&bytes).map_err(|e| format!("{name}: {e}"))?;
            if decoded == value {
                Ok(())
            } else {
                Err(format!(
                    "{name}: rosbags' bytes decode to {decoded:?}, not {value:?}"
                ))
            }
        }),
    }
}

fn header(frame_id: &str) -> Header {
    Header {
        stamp: Time {
            sec: 1_767_225_600,
            nanosec: 123_456_789,
        },
        frame_id: frame_id.to_owned(),
    }
}

fn samples() -> Vec<Sample> {
    let reason = Reason {
        cause: "comfortable_stop_possible".to_owned(),
        invalid_field: String::new(),
        has_pedestrian_id: true,
        pedestrian_id: 7,
        state_code: "CA".to_owned(),
        obligation: "yield".to_owned(),
        zone: "half_roadway+lane".to_owned(),
        distance_to_stop_m: 20.0,
        speed_mps: 4.5,
        comfort_stop_distance_m: 5.0625,
        max_stop_distance_m: 1.125,
        time_advantage_s: -3.25,
        speed_up_clearance_m: 0.5,
        brake_clearance_m: 6.5,
        speed_up_accel_mps2: 2.0,
    };
    vec![
        sample(
            "crosswalk_msgs/msg/Perception",
            Perception {
                header: header("base_link"),
                sequence: u64::MAX - 1,
                distance_to_stop_m: 27.35,
                speed_mps: 4.5,
                lane: 1,
                road: RoadGeometry {
                    lanes: 4,
                    lane_width_m: 3.5,
                    crosswalk_width_m: 3.0,
                },
                state_code: "MA".to_owned(),
                pedestrians: vec![
                    PedestrianTrack {
                        id: 7,
                        lateral_position_m: -1.0,
                        lateral_velocity_mps: 1.2,
                    },
                    PedestrianTrack {
                        id: u64::MAX,
                        lateral_position_m: 15.25,
                        lateral_velocity_mps: -0.5,
                    },
                ],
            },
        ),
        sample(
            "crosswalk_msgs/msg/AccelerationCommand",
            AccelerationCommand {
                header: header("base_link"),
                sequence: 12,
                perception_sequence: 11,
                accel_mps2: -2.0,
                mode: Mode {
                    value: Mode::YIELDING,
                },
                valid_until: Time {
                    sec: 1_700_000_000,
                    nanosec: 200_000_000,
                },
                fallback: Fallback {
                    kind: Fallback::CLEAR,
                    accel_mps2: 2.0,
                    until: Time {
                        sec: 1_700_000_003,
                        nanosec: 999_999_999,
                    },
                },
            },
        ),
        sample(
            "crosswalk_msgs/msg/ModeChange",
            ModeChange {
                header: header("Zürich"),
                from_mode: Mode {
                    value: Mode::DRIVING,
                },
                to_mode: Mode {
                    value: Mode::YIELDING,
                },
                reason: reason.clone(),
            },
        ),
        sample("crosswalk_msgs/msg/Reason", reason),
        sample(
            "autoware_control_msgs/msg/Longitudinal",
            Longitudinal {
                stamp: Time {
                    sec: 1_700_000_000,
                    nanosec: 5,
                },
                control_time: Time {
                    sec: 1_700_000_000,
                    nanosec: 6,
                },
                velocity: 4.5,
                acceleration: -2.5,
                jerk: 0.25,
                is_defined_acceleration: true,
                is_defined_jerk: false,
            },
        ),
        sample(
            "autoware_adapi_v1_msgs/msg/VelocityFactorArray",
            VelocityFactorArray {
                header: header(""),
                factors: vec![
                    VelocityFactor {
                        pose: Pose {
                            position: Point {
                                x: 12.5,
                                y: -1.0,
                                z: 0.0,
                            },
                            orientation: Quaternion::default(),
                        },
                        distance: 12.5,
                        status: VelocityFactor::APPROACHING,
                        behavior: VelocityFactor::CROSSWALK.to_owned(),
                        sequence: String::new(),
                        detail: "yielding: comfortable_stop_possible".to_owned(),
                        cooperation: vec![CooperationStatus {
                            uuid: Uuid {
                                uuid: std::array::from_fn(|i| i as u8 * 17),
                            },
                            autonomous: CooperationDecision { decision: 2 },
                            cooperator: CooperationDecision { decision: 4 },
                            cancellable: true,
                        }],
                    },
                    VelocityFactor {
                        status: VelocityFactor::STOPPED,
                        behavior: VelocityFactor::CROSSWALK.to_owned(),
                        ..VelocityFactor::default()
                    },
                ],
            },
        ),
    ]
}

#[test]
fn rosbags_agrees_on_every_hash_and_every_payload() {
    let dir = std::env::temp_dir().join(format!("crosswalk-rosbags-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("a scratch directory");
    let samples = samples();
    for s in &samples {
        (s.write)(&dir).unwrap_or_else(|e| panic!("{}: {e}", s.name));
    }
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/rosbags_check.py");
    let out = Command::new("python3")
        .arg(&script)
        .arg(&dir)
        .arg(repo().join("proto/ros2"))
        .arg(repo().join("proto/ros2/vendor"))
        .output()
        .expect("python3 runs");
    assert!(
        out.status.success(),
        "rosbags refused the controller's messages (python3 with rosbags 0.11.9 is needed: deploy/local/install-test-tools.sh):\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for s in &samples {
        (s.check)(&dir).unwrap_or_else(|e| panic!("{e}"));
    }
    let hashes: std::collections::BTreeMap<String, String> = serde_json::from_str(
        &std::fs::read_to_string(dir.join("hashes.json")).expect("rosbags' hashes"),
    )
    .expect("a JSON map");
    std::fs::remove_dir_all(&dir).ok();
    let ours: Vec<&str> = DEFINITIONS.iter().map(|d| d.name).collect();
    let theirs: Vec<&str> = hashes.keys().map(String::as_str).collect();
    let mut ours_sorted = ours.clone();
    ours_sorted.sort_unstable();
    assert_eq!(
        ours_sorted, theirs,
        "every .msg file under proto/ros2 is a definition the crate hashes"
    );
    for name in ours {
        assert_eq!(
            type_hash(name).expect("a hash"),
            hashes[name],
            "{name}: the hash differs from rosbags'"
        );
    }
}
