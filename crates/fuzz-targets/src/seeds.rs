//! The seed corpus: hand-made inputs that reach deep into each target.

use crosswalk_law::ControllerParams;
use crosswalk_proto::{self as wire, Message};

/// Hand-made inputs that reach deep into each target: the fuzzers' seed corpus
/// (`fuzz/seeds/<target>/`), which the tests check is in step with this function.
pub fn seeds() -> Vec<(&'static str, String, Vec<u8>)> {
    let mut seeds = Vec::new();
    let seed_perception =
        |vehicle: u8, sequence: u64, distance: f64, pedestrians| wire::Perception {
            vehicle_id: format!("v{vehicle}"),
            sequence,
            stamp_ns: 1_800_000_000_000_000_000 + sequence * 20_000_000,
            distance_to_stop_m: distance,
            speed_mps: 4.5,
            lane: 0,
            road: Some(wire::RoadGeometry {
                lanes: 4,
                lane_width_m: 3.5,
                crosswalk_width_m: 3.0,
            }),
            state_code: "CA".into(),
            pedestrians,
        };
    let perception_frame = |vehicle: u8, sequence: u64, distance: f64, pedestrians| {
        let payload = seed_perception(vehicle, sequence, distance, pedestrians).encode_to_vec();
        let mut frame = vec![vehicle];
        frame.extend_from_slice(&20u16.to_le_bytes());
        frame.extend_from_slice(&(payload.len() as u16).to_le_bytes());
        frame.extend_from_slice(&payload);
        frame
    };
    let walker = wire::PedestrianTrack {
        id: 7,
        lateral_position_m: -6.0,
        lateral_velocity_mps: 1.4,
    };
    let mut approach = vec![0u8];
    for sequence in 1..=20 {
        approach.extend(perception_frame(
            0,
            sequence,
            30.0 - sequence as f64,
            vec![walker],
        ));
    }
    approach.extend([0x80, 0xF4, 0x01]);
    seeds.push(("perception", "approach-with-walker".to_owned(), approach));
    let batch_frame = |sequence: u64| {
        let payload = wire::PerceptionBatch {
            perceptions: (0..3u8)
                .map(|vehicle| {
                    let distance = 25.0 - sequence as f64 - f64::from(vehicle);
                    seed_perception(vehicle, sequence, distance, vec![walker])
                })
                .collect(),
        }
        .encode_to_vec();
        let mut frame = vec![0x40];
        frame.extend_from_slice(&20u16.to_le_bytes());
        frame.extend_from_slice(&(payload.len() as u16).to_le_bytes());
        frame.extend_from_slice(&payload);
        frame
    };
    let mut batched = vec![0u8];
    for sequence in 1..=10 {
        batched.extend(batch_frame(sequence));
    }
    batched.extend([0x80, 0xF4, 0x01]);
    seeds.push(("perception", "batch-of-three".to_owned(), batched));
    let mut fleet = vec![4u8];
    for vehicle in 0..6 {
        fleet.extend(perception_frame(vehicle, 1, 20.0, vec![]));
    }
    fleet.extend(perception_frame(0, 1, 20.0, vec![]));
    seeds.push(("perception", "full-fleet-and-replay".to_owned(), fleet));

    let mut law = vec![0u8, 1, 1, 0];
    for tick in 0..40u16 {
        law.push(50);
        law.push(0);
        law.extend_from_slice(&(40_000u16.saturating_sub(tick * 900)).to_le_bytes());
        law.push(0);
        law.extend_from_slice(&20_000u16.to_le_bytes());
        law.push(1);
        law.push(0);
        law.push(0);
        law.extend_from_slice(&(10_000 + tick * 300).to_le_bytes());
        law.push(0);
        law.extend_from_slice(&48_000u16.to_le_bytes());
    }
    seeds.push(("law_step", "walker-crosses-ahead".to_owned(), law));

    let request = |operation: u8, state: u8, headers: u8, body: &str| {
        let mut bytes = vec![operation, state, headers];
        bytes.extend_from_slice(&(body.len() as u16).to_le_bytes());
        bytes.extend_from_slice(body.as_bytes());
        bytes
    };
    let authorized_json = 2 | (3 << 2);
    let rule = r#"{"obligation":"yield","zone":{"kind":"half_roadway","extra_lane":true,"extra_margin_m":1.5}}"#;
    let params = match serde_json::to_string(&ControllerParams::EXPERIMENTAL) {
        Ok(text) => text,
        Err(err) => panic!("the experimental table does not serialize: {err}"),
    };
    let mut writes = request(0, 4, authorized_json, rule);
    writes.extend(request(2, 4, 0, ""));
    writes.extend(request(3, 0, authorized_json | (4 << 4), &params));
    writes.extend(request(1, 4, authorized_json | (5 << 4), ""));
    writes.extend(request(4, 0, 0, ""));
    seeds.push(("http_write", "rule-params-delete".to_owned(), writes));
    seeds.push((
        "http_write",
        "lanes-rule-unauthorized".to_owned(),
        [
            request(
                0,
                10,
                3 << 2,
                r#"{"obligation":"stop","zone":{"kind":"lanes","adjacent":1}}"#,
            ),
            request(
                0,
                10,
                authorized_json,
                r#"{"obligation":"stop","zone":{"kind":"lanes","adjacent":99}}"#,
            ),
        ]
        .concat(),
    ));

    seeds.push((
        "rule_table",
        "shipped".to_owned(),
        crosswalk_law::rule_table::SHIPPED_CSV.as_bytes().to_vec(),
    ));

    let file = |selector: u8, contents: &[u8]| [&[selector][..], contents].concat();
    seeds.push((
        "config_loaders",
        "params".to_owned(),
        file(0, params.as_bytes()),
    ));
    seeds.push((
        "config_loaders",
        "tokens".to_owned(),
        file(
            1,
            b"# operators\nalice:alice-0123456789abcdef\nbob-fedcba9876543210\n",
        ),
    ));
    seeds.push((
        "config_loaders",
        "rates".to_owned(),
        file(
            2,
            crosswalk_law::policy::pomdp::rates::SHIPPED_RATES_JSON.as_bytes(),
        ),
    ));
    seeds.push((
        "config_loaders",
        "serve-flags".to_owned(),
        file(
            4,
            b"--prefix\0fleet/v1\0--connect\0tcp/127.0.0.1:7447\0--no-multicast-scouting\0--stale-after-ms\x00300",
        ),
    ));
    let ros2_frame = |sequence: u64, distance: f64| {
        let message = crosswalk_ros2::convert::perception_from_wire(&seed_perception(
            0,
            sequence,
            distance,
            vec![walker],
        ));
        let payload = match crosswalk_ros2::cdr::encode(&message) {
            Ok(payload) => payload,
            Err(err) => panic!("a seed perception does not encode: {err}"),
        };
        let mut frame = vec![0];
        frame.extend_from_slice(&20u16.to_le_bytes());
        frame.extend_from_slice(&(payload.len() as u16).to_le_bytes());
        frame.extend_from_slice(&payload);
        frame
    };
    let mut ros2 = vec![0u8];
    for sequence in 1..=20 {
        ros2.extend(ros2_frame(sequence, 30.0 - sequence as f64));
    }
    let attachment = crosswalk_ros2::rmw::Attachment {
        sequence_number: 1,
        source_timestamp_ns: 1_800_000_000_000_000_000,
        source_gid: [7; 16],
    }
    .to_bytes()
    .to_bytes()
    .to_vec();
    ros2.push(0x80);
    ros2.extend_from_slice(&0u16.to_le_bytes());
    ros2.extend_from_slice(&(attachment.len() as u16).to_le_bytes());
    ros2.extend_from_slice(&attachment);
    seeds.push(("ros2_perception", "approach-with-walker".to_owned(), ros2));
    seeds
}
