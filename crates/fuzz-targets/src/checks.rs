//! The promises every target checks, and the fixtures they share.

use std::sync::{Arc, OnceLock};

use crosswalk_controller::fleet::{Decision, Fleet, FleetLimits, LawClock, Now, PerceptionOutcome};
use crosswalk_controller::settings::Settings;
use crosswalk_law::rule_table::{RuleTable, StateCode};
use crosswalk_law::{ControllerParams, DecisionProfile, Params, RightOfWayRule};
use crosswalk_proto as wire;

pub(crate) fn shipped_table() -> &'static Arc<RuleTable> {
    static TABLE: OnceLock<Arc<RuleTable>> = OnceLock::new();
    TABLE.get_or_init(|| Arc::new(RuleTable::shipped()))
}

/// One of the paper's two parameter tables with one of the two decision profiles.
pub(crate) fn preset_params(selector: u8) -> Params {
    let mut raw = if selector & 1 == 0 {
        ControllerParams::SIMULATION
    } else {
        ControllerParams::EXPERIMENTAL
    };
    raw.decision = if selector & 2 == 0 {
        DecisionProfile::Guarded
    } else {
        DecisionProfile::Paper
    };
    match raw.validate() {
        Ok(params) => params,
        Err(err) => panic!("a shipped parameter table is invalid: {err}"),
    }
}

/// The promise every command makes, whatever came in: a finite acceleration that the
/// tyres can give (no harder braking than `a_max`) and the powertrain can give (no more
/// than full throttle), and FAIL_SAFE when the input was refused.
pub(crate) fn check_accel(accel_mps2: f64, params: &Params, command: &dyn std::fmt::Debug) {
    let p = params.get();
    assert!(accel_mps2.is_finite(), "non-finite command {command:?}");
    assert!(
        accel_mps2 >= -p.max_accel_mps2,
        "brakes harder than a_max: {command:?}"
    );
    assert!(
        accel_mps2 <= p.full_throttle_accel_mps2,
        "beyond full throttle: {command:?}"
    );
}

pub(crate) fn check_command(command: &wire::AccelerationCommand, params: &Params, refused: bool) {
    check_accel(command.accel_mps2, params, command);
    if refused {
        assert_eq!(
            command.mode,
            wire::Mode::FailSafe as i32,
            "a refused input did not put the vehicle in FAIL_SAFE: {command:?}"
        );
    }
}

pub(crate) fn check_decision(decision: &Decision, params: &Params, refused: bool) {
    check_command(&decision.command, params, refused);
    if let Some(change) = &decision.mode_change {
        assert_eq!(
            change.to_mode, decision.command.mode,
            "the mode change disagrees with its command: {decision:?}"
        );
    }
}

/// The vehicles the `perception` target's frames name.
pub(crate) const FUZZ_VEHICLES: [&str; 6] = ["v0", "v1", "v2", "v3", "v4", "v5"];

pub(crate) fn check_outcome(
    fleet: &Fleet,
    vehicle_id: &str,
    outcome: PerceptionOutcome,
    params: &Params,
) {
    match outcome {
        PerceptionOutcome::Applied(decision) => {
            assert_eq!(decision.vehicle_id(), vehicle_id);
            check_decision(&decision, params, false);
        }
        PerceptionOutcome::Rejected { decision, .. } => {
            assert_eq!(decision.vehicle_id(), vehicle_id);
            check_decision(&decision, params, true);
        }
        PerceptionOutcome::OutOfOrder {
            last_applied,
            received,
        } => assert!(
            received <= last_applied,
            "dropped as out of order: {received} after {last_applied}"
        ),
        PerceptionOutcome::OverCapacity => {
            assert!(
                fleet.len() >= 4,
                "refused with room: {} vehicles",
                fleet.len()
            );
        }
    }
}

pub(crate) fn shipped_rule(code: &str) -> RightOfWayRule {
    StateCode::parse(code)
        .ok()
        .and_then(|code| shipped_table().get(code))
        .map_or(RightOfWayRule::CONSERVATIVE, |row| row.rule)
}

/// What the perception targets step: a fleet small enough that a fifth vehicle meets its
/// capacity limit, its settings from a preset table, and the time.
pub(crate) struct SmallFleet {
    pub(crate) params: Params,
    pub(crate) settings: Settings,
    pub(crate) fleet: Fleet,
    pub(crate) now: Now,
}

impl SmallFleet {
    pub(crate) fn new(setup: u8, law_clock: LawClock) -> SmallFleet {
        let params = preset_params(setup);
        SmallFleet {
            params,
            settings: Settings::new(Arc::clone(shipped_table()), params),
            fleet: Fleet::new(FleetLimits {
                max_vehicles: 4,
                law_clock,
                ..FleetLimits::default()
            }),
            now: Now {
                mono_ns: 1_000_000_000,
                wall_ns: 1_800_000_000_000_000_000,
            },
        }
    }

    /// Both clocks on by `dt_ms`.
    pub(crate) fn advance(&mut self, dt_ms: u16) {
        let dt_ns = u64::from(dt_ms) * 1_000_000;
        self.now.mono_ns += dt_ns;
        self.now.wall_ns += dt_ns;
    }
}
