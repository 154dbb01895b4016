//! The `perception` target: messages as they come off the bus.

use crosswalk_controller::fleet::LawClock;
use crosswalk_proto as wire;

use crate::checks::*;
use crate::input::Input;

/// Perception messages as they come off the bus: protobuf decode, validation, and the
/// law's step, for a few vehicles of a small fleet, with the watchdog's tick between
/// them.
///
/// Input: a byte of settings (parameter table, profile, law clock), then frames of
/// `[vehicle, dt_ms (2), length (2), payload]`; a vehicle byte with its top bit set is a
/// watchdog tick instead, and one with its next bit set (0x40) makes the payload a
/// `PerceptionBatch`, whose perceptions for `v0` to `v5` are stepped as the bus steps
/// them.
pub fn perception(data: &[u8]) {
    let mut input = Input::new(data);
    let setup = input.u8();
    let law_clock = if setup & 4 == 0 {
        LawClock::Local
    } else {
        LawClock::Perception
    };
    let mut small = SmallFleet::new(setup, law_clock);
    let mut frames = 0;
    while !input.is_empty() && frames < 64 {
        frames += 1;
        let vehicle = input.u8();
        small.advance(input.u16());
        let SmallFleet {
            params,
            settings,
            fleet,
            now,
        } = &small;
        let (params, now) = (*params, *now);
        if vehicle & 0x80 != 0 {
            let (decisions, _forgotten) = fleet.on_tick(settings, now);
            for decision in &decisions {
                check_decision(decision, &params, false);
            }
            continue;
        }
        let length = usize::from(input.u16());
        let payload = input.bytes(length);
        if vehicle & 0x40 != 0 {
            let Ok(batch) = crosswalk_bus::wire::decode_batch(payload) else {
                continue;
            };
            assert!(batch.perceptions.len() <= wire::MAX_BATCH_PERCEPTIONS);
            for perception in &batch.perceptions {
                let id = perception.vehicle_id.as_str();
                // This fleet's filter: the bus checks the instance's `--vehicles`.
                if !crosswalk_bus::keys::is_vehicle_id(id) || !FUZZ_VEHICLES.contains(&id) {
                    continue;
                }
                let outcome = fleet.on_batched_perception(perception, settings, now);
                check_outcome(fleet, id, outcome, &params);
            }
        } else {
            let vehicle_id = FUZZ_VEHICLES[usize::from(vehicle) % FUZZ_VEHICLES.len()];
            let outcome = fleet.on_perception(vehicle_id, payload, settings, now);
            check_outcome(fleet, vehicle_id, outcome, &params);
        }
        assert!(fleet.len() <= 4, "the fleet outgrew its limit");
    }
}
