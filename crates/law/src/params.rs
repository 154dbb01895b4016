//! Controller parameters (the paper's Table "Simulation and Controller Parameters"),
//! validated as a whole before the law ever sees them.

use serde::{Deserialize, Serialize};

/// Which decision rule picks the mode when a pedestrian blocks (SPEC section 5).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum DecisionProfile {
    /// Algorithm 1 of the paper, with the corrections of SPEC section 3.
    Paper,
    /// The paper's rule where it is safe; where it is not (it cannot stop before the
    /// stopping point, or it is already past it), it picks the escape the kinematics show
    /// keeps the footprint clear of the pedestrian's path.
    #[default]
    Guarded,
}

impl DecisionProfile {
    pub fn as_str(self) -> &'static str {
        match self {
            DecisionProfile::Paper => "paper",
            DecisionProfile::Guarded => "guarded",
        }
    }
}

impl std::str::FromStr for DecisionProfile {
    type Err = String;
    fn from_str(text: &str) -> Result<Self, Self::Err> {
        match text {
            "paper" => Ok(DecisionProfile::Paper),
            "guarded" => Ok(DecisionProfile::Guarded),
            other => Err(format!(
                "unknown decision profile {other:?} (expected paper or guarded)"
            )),
        }
    }
}

/// The controller's tunable parameters. Field names carry their units; the paper's
/// symbols are in the doc comments.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerParams {
    /// `k_s`: proportional speed feedback gain, 1/s.
    pub speed_gain_per_s: f64,
    /// `t_delay`: delay between a command and the acceleration it produces, s.
    pub brake_delay_s: f64,
    /// `v_speedlimit`: the speed of traffic the vehicle keeps when nothing blocks it, m/s.
    pub speed_limit_mps: f64,
    /// `a_cmf`: comfortable braking and acceleration magnitude, m/s^2.
    pub comfort_accel_mps2: f64,
    /// `tau_max`: time advantage above which a yield-rule vehicle passes ahead, s.
    pub max_time_advantage_s: f64,
    /// `a_max`: largest acceleration magnitude the tyres allow, m/s^2.
    pub max_accel_mps2: f64,
    /// `a_accel_max`: the largest forward acceleration the powertrain gives (a car's
    /// usable full throttle), in `[a_cmf, a_max]`, m/s^2. The `guarded` profile may speed
    /// up this hard where `a_cmf` would not clear the pedestrian. Optional in JSON
    /// (3 m/s^2), so a stored parameter document without it loads.
    #[serde(default = "default_full_throttle_accel_mps2")]
    pub full_throttle_accel_mps2: f64,
    /// `Delta`: distance from the stopping point to the crosswalk, m.
    pub stop_offset_m: f64,
    /// `v_walk_min`: a pedestrian moving toward the zone faster than this is "beginning
    /// to enter" it, m/s.
    pub min_walking_speed_mps: f64,
    /// How long a relevant pedestrian that vanishes from perception is still held at its
    /// predicted position, s.
    pub track_hold_s: f64,
    /// Ego footprint length behind the front bumper, m.
    pub vehicle_length_m: f64,
    /// Ego footprint width, centred in its lane, m.
    pub vehicle_width_m: f64,
    /// The `guarded` profile speeds up rather than braking into the buffer only when the
    /// speed-up keeps at least this distance from the pedestrian, m.
    pub min_clearance_m: f64,
    /// The standard deviation of the noise on perception's pedestrian lateral
    /// positions, m. With this or `pedestrian_velocity_sigma_mps` above 0 the law
    /// filters each track over the frames seen of it (SPEC section 5.10). Optional in
    /// JSON (0: each frame taken as it came).
    #[serde(default)]
    pub pedestrian_position_sigma_m: f64,
    /// The standard deviation of the noise on perception's pedestrian lateral
    /// velocities, m/s. Optional in JSON (0).
    #[serde(default)]
    pub pedestrian_velocity_sigma_mps: f64,
    /// Decision profile: `paper` or `guarded`.
    pub decision: DecisionProfile,
    /// Which policy drives the vehicles: `hybrid` (this law, with `decision`) or
    /// `pomdp` (SPEC section 6). Absent from a document: `hybrid`.
    #[serde(default)]
    pub policy: crate::policy::PolicyKind,
}

impl ControllerParams {
    /// The paper's simulation table (four lanes, no brake delay).
    pub const SIMULATION: ControllerParams = ControllerParams {
        speed_gain_per_s: 2.0,
        brake_delay_s: 0.0,
        speed_limit_mps: 4.5,
        comfort_accel_mps2: 2.0,
        max_time_advantage_s: 4.0,
        max_accel_mps2: 9.0,
        full_throttle_accel_mps2: DEFAULT_FULL_THROTTLE_ACCEL_MPS2,
        stop_offset_m: 5.0,
        min_walking_speed_mps: 0.2,
        track_hold_s: 1.0,
        vehicle_length_m: 4.5,
        vehicle_width_m: 1.8,
        min_clearance_m: 1.0,
        pedestrian_position_sigma_m: 0.0,
        pedestrian_velocity_sigma_mps: 0.0,
        decision: DecisionProfile::Guarded,
        policy: crate::policy::PolicyKind::Hybrid,
    };

    /// The paper's experimental table (the Genesis G80 on a two-lane road, 0.5 s brake delay).
    pub const EXPERIMENTAL: ControllerParams = ControllerParams {
        speed_gain_per_s: 1.0,
        brake_delay_s: 0.5,
        speed_limit_mps: 7.0,
        ..ControllerParams::SIMULATION
    };

    /// Checks every value; the error names the first field out of range.
    pub fn validate(self) -> Result<Params, ParamsError> {
        let p = &self;
        check("speed_gain_per_s", p.speed_gain_per_s, 0.0, false, 20.0)?;
        check(
            "brake_delay_s",
            p.brake_delay_s,
            0.0,
            true,
            MAX_BRAKE_DELAY_S,
        )?;
        check("speed_limit_mps", p.speed_limit_mps, 0.0, false, 40.0)?;
        check("max_accel_mps2", p.max_accel_mps2, 0.0, false, 15.0)?;
        check(
            "comfort_accel_mps2",
            p.comfort_accel_mps2,
            0.0,
            false,
            ("max_accel_mps2", p.max_accel_mps2),
        )?;
        check(
            "full_throttle_accel_mps2",
            p.full_throttle_accel_mps2,
            ("comfort_accel_mps2", p.comfort_accel_mps2),
            true,
            ("max_accel_mps2", p.max_accel_mps2),
        )?;
        check(
            "max_time_advantage_s",
            p.max_time_advantage_s,
            0.0,
            true,
            60.0,
        )?;
        check("stop_offset_m", p.stop_offset_m, 0.0, true, 50.0)?;
        check(
            "min_walking_speed_mps",
            p.min_walking_speed_mps,
            0.0,
            false,
            2.0,
        )?;
        check("track_hold_s", p.track_hold_s, 0.0, true, 10.0)?;
        check("vehicle_length_m", p.vehicle_length_m, 0.0, false, 30.0)?;
        check("vehicle_width_m", p.vehicle_width_m, 0.0, false, 5.0)?;
        check("min_clearance_m", p.min_clearance_m, 0.0, true, 10.0)?;
        check(
            "pedestrian_position_sigma_m",
            p.pedestrian_position_sigma_m,
            0.0,
            true,
            MAX_POSITION_SIGMA_M,
        )?;
        check(
            "pedestrian_velocity_sigma_mps",
            p.pedestrian_velocity_sigma_mps,
            0.0,
            true,
            MAX_VELOCITY_SIGMA_MPS,
        )?;
        Ok(Params(self))
    }
}

impl Default for ControllerParams {
    fn default() -> Self {
        ControllerParams::SIMULATION
    }
}

/// `a_accel_max` when the parameters do not give it, m/s^2.
pub const DEFAULT_FULL_THROTTLE_ACCEL_MPS2: f64 = 3.0;

fn default_full_throttle_accel_mps2() -> f64 {
    DEFAULT_FULL_THROTTLE_ACCEL_MPS2
}

/// Largest position noise the parameters may declare, m.
pub const MAX_POSITION_SIGMA_M: f64 = 2.0;
/// Largest velocity noise the parameters may declare, m/s.
pub const MAX_VELOCITY_SIGMA_MPS: f64 = 2.0;

/// Longest brake delay the law accepts: its command history must span it.
pub const MAX_BRAKE_DELAY_S: f64 = 1.0;

/// Parameters that passed [`ControllerParams::validate`]; the only kind `step` accepts.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(transparent)]
pub struct Params(ControllerParams);

impl Params {
    pub fn get(&self) -> &ControllerParams {
        &self.0
    }

    /// The same parameters with another `brake_delay_s`, for a tick whose perception
    /// is already old (the operator's value stays within `MAX_BRAKE_DELAY_S`; the
    /// delay a tick runs with is that plus the perception's age).
    pub(crate) fn with_brake_delay_s(&self, brake_delay_s: f64) -> Params {
        Params(ControllerParams {
            brake_delay_s,
            ..self.0
        })
    }

    /// `d_cmf = v^2 / (2 a_cmf) + t_delay v`: distance needed to stop at `a_cmf`,
    /// including the distance covered before the brake acts.
    pub fn comfort_stop_distance_m(&self, speed_mps: f64) -> f64 {
        let p = &self.0;
        speed_mps * speed_mps / (2.0 * p.comfort_accel_mps2) + p.brake_delay_s * speed_mps
    }

    /// `DRIVING`'s speed control (SPEC section 3.3): towards `v_limit` at `k_s`, never
    /// harder than `a_cmf` either way.
    pub fn driving_accel_mps2(&self, speed_mps: f64) -> f64 {
        let p = &self.0;
        (-p.speed_gain_per_s * (speed_mps - p.speed_limit_mps))
            .clamp(-p.comfort_accel_mps2, p.comfort_accel_mps2)
    }

    /// `d_max = v^2 / (2 a_max) + t_delay v`.
    pub fn max_stop_distance_m(&self, speed_mps: f64) -> f64 {
        let p = &self.0;
        speed_mps * speed_mps / (2.0 * p.max_accel_mps2) + p.brake_delay_s * speed_mps
    }
}

impl std::ops::Deref for Params {
    type Target = ControllerParams;
    fn deref(&self) -> &ControllerParams {
        &self.0
    }
}

impl TryFrom<ControllerParams> for Params {
    type Error = ParamsError;
    fn try_from(raw: ControllerParams) -> Result<Self, ParamsError> {
        raw.validate()
    }
}

/// A parameter outside its range; `field` is the name used in JSON and config.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field} = {} is out of range: {expected}", readable(*.value))]
pub struct ParamsError {
    pub field: &'static str,
    pub value: f64,
    pub expected: String,
}

/// A number as an operator should read it: the shortest text that parses back to the
/// same `f64`, in exponent form where the plain form would run to dozens of zeros
/// (`1e-300`, not 0.000…0001).
pub fn readable(x: f64) -> String {
    let magnitude = x.abs();
    if x.is_finite() && x != 0.0 && !(1e-4..1e16).contains(&magnitude) {
        format!("{x:e}")
    } else {
        format!("{x}")
    }
}

/// One end of a parameter's range: a constant, or another parameter's value (named in
/// the refusal, since the document's schema cannot state a bound between fields).
#[derive(Clone, Copy)]
enum Bound {
    Fixed(f64),
    Field(&'static str, f64),
}

impl Bound {
    fn value(self) -> f64 {
        match self {
            Bound::Fixed(x) | Bound::Field(_, x) => x,
        }
    }

    fn text(self) -> String {
        match self {
            Bound::Fixed(x) => readable(x),
            Bound::Field(name, x) => format!("{name} = {}", readable(x)),
        }
    }
}

fn check(
    field: &'static str,
    value: f64,
    low: impl Into<Bound>,
    low_inclusive: bool,
    high: impl Into<Bound>,
) -> Result<(), ParamsError> {
    let (low, high) = (low.into(), high.into());
    let above_low = if low_inclusive {
        value >= low.value()
    } else {
        value > low.value()
    };
    if value.is_finite() && above_low && value <= high.value() {
        Ok(())
    } else {
        let bracket = if low_inclusive { '[' } else { '(' };
        Err(ParamsError {
            field,
            value,
            expected: format!(
                "a finite number in {bracket}{}, {}]",
                low.text(),
                high.text()
            ),
        })
    }
}

impl From<f64> for Bound {
    fn from(x: f64) -> Bound {
        Bound::Fixed(x)
    }
}

impl From<(&'static str, f64)> for Bound {
    fn from((name, x): (&'static str, f64)) -> Bound {
        Bound::Field(name, x)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_tables_are_valid() {
        assert!(ControllerParams::SIMULATION.validate().is_ok());
        assert!(ControllerParams::EXPERIMENTAL.validate().is_ok());
    }

    #[test]
    fn error_names_the_offending_field() {
        let bad = ControllerParams {
            comfort_accel_mps2: f64::NAN,
            ..ControllerParams::SIMULATION
        };
        assert_eq!(bad.validate().unwrap_err().field, "comfort_accel_mps2");
        let bad = ControllerParams {
            comfort_accel_mps2: 10.0,
            ..ControllerParams::SIMULATION
        };
        assert_eq!(bad.validate().unwrap_err().field, "comfort_accel_mps2");
        let bad = ControllerParams {
            brake_delay_s: -0.1,
            ..ControllerParams::SIMULATION
        };
        assert_eq!(bad.validate().unwrap_err().field, "brake_delay_s");
        let bad = ControllerParams {
            speed_limit_mps: f64::INFINITY,
            ..ControllerParams::SIMULATION
        };
        assert_eq!(bad.validate().unwrap_err().field, "speed_limit_mps");
    }

    #[test]
    fn a_refusal_prints_its_numbers_readably_and_names_a_bound_set_by_another_field() {
        let bad = ControllerParams {
            max_accel_mps2: 1e-300,
            comfort_accel_mps2: 2.0,
            ..ControllerParams::SIMULATION
        };
        assert_eq!(
            bad.validate().unwrap_err().to_string(),
            "comfort_accel_mps2 = 2 is out of range: a finite number in (0, max_accel_mps2 = 1e-300]"
        );
        let bad = ControllerParams {
            speed_limit_mps: 4.5e300,
            ..ControllerParams::SIMULATION
        };
        assert_eq!(
            bad.validate().unwrap_err().to_string(),
            "speed_limit_mps = 4.5e300 is out of range: a finite number in (0, 40]"
        );
        for x in [
            0.1,
            1e-4,
            9.999e15,
            1e16,
            5e-324,
            -2.5e-7,
            123.456,
            f64::MAX,
        ] {
            assert_eq!(
                readable(x).parse::<f64>(),
                Ok(x),
                "{x:e} does not round-trip"
            );
            assert!(readable(x).len() <= 24, "{} is not short", readable(x));
        }
    }

    #[test]
    fn stopping_distances_include_the_brake_delay() {
        let p = ControllerParams::EXPERIMENTAL.validate().unwrap();
        // SPEC section 3.4: at 7 m/s, d_cmf = 12.25 + 3.5 and d_max = 2.72 + 3.5.
        assert!((p.comfort_stop_distance_m(7.0) - 15.75).abs() < 1e-12);
        assert!((p.max_stop_distance_m(7.0) - (49.0 / 18.0 + 3.5)).abs() < 1e-12);
    }
}
