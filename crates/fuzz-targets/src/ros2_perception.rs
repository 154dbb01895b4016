//! The `ros2_perception` target: ROS 2 samples as they come off the bus.

use crosswalk_controller::fleet::LawClock;
use crosswalk_ros2::rmw::Attachment;
use crosswalk_ros2::types::Perception;
use crosswalk_ros2::{cdr, convert};

use crate::checks::*;
use crate::input::Input;

/// ROS 2 perceptions as the controller takes them: CDR decoding (either byte order,
/// any length, sequences claiming any count), rmw_zenoh's attachment, the translation to
/// the fleet's message, and the law's step. A payload that decodes encodes again to
/// bytes that decode to the same message; whatever decodes is stepped like a protobuf
/// perception, with every command within the limits.
///
/// Input: a byte of settings, then frames of `[vehicle, dt_ms (2), length (2), payload]`;
/// a vehicle byte with its top bit set makes the payload an attachment instead.
pub fn ros2_perception(data: &[u8]) {
    let mut input = Input::new(data);
    let setup = input.u8();
    let mut small = SmallFleet::new(setup, LawClock::Local);
    let mut frames = 0;
    while !input.is_empty() && frames < 64 {
        frames += 1;
        let vehicle = input.u8();
        small.advance(input.u16());
        let length = usize::from(input.u16());
        let payload = input.bytes(length);
        if vehicle & 0x80 != 0 {
            let bytes = zenoh::bytes::ZBytes::from(payload.to_vec());
            if let Ok(attachment) = Attachment::from_bytes(&bytes) {
                let again = Attachment::from_bytes(&attachment.to_bytes());
                assert_eq!(
                    again,
                    Ok(attachment),
                    "an attachment survives its round trip"
                );
            }
            continue;
        }
        let Ok(message) = cdr::decode::<Perception>(payload) else {
            continue;
        };
        let encoded = match cdr::encode(&message) {
            Ok(encoded) => encoded,
            Err(err) => panic!("a decoded perception does not encode: {err}"),
        };
        match cdr::decode::<Perception>(&encoded) {
            // NaN != NaN: compare what the bytes say, not the numbers.
            Ok(again) => assert_eq!(
                cdr::encode(&again).ok().as_deref(),
                Some(encoded.as_slice()),
                "a perception survives its round trip"
            ),
            Err(err) => panic!("a re-encoded perception does not decode: {err}"),
        }
        let vehicle_id = FUZZ_VEHICLES[usize::from(vehicle) % FUZZ_VEHICLES.len()];
        let perception = convert::perception_to_wire(vehicle_id, &message);
        let outcome = small
            .fleet
            .on_batched_perception(&perception, &small.settings, small.now);
        check_outcome(&small.fleet, vehicle_id, outcome, &small.params);
        assert!(small.fleet.len() <= 4, "the fleet outgrew its limit");
    }
}
