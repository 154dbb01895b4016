//! The command contract (SPEC section 5.5): how long a command may be applied, what the
//! vehicle does once it has expired, and the vehicle's side of it.
//!
//! A command holds for a horizon. Past it, if no fresher command has come, the vehicle
//! applies the command's [`Fallback`], which the law computed for the scene it had just
//! judged: stop at the stopping point where that is still possible, or hold the committed
//! speed-up (or the speed) until the footprint has cleared the crosswalk where it is not.
//! Past the fallback, the vehicle brakes on its own ([`fail_safe_accel`]).
//! [`CommandFollower`] is that rule as a vehicle runs it.

use serde::{Deserialize, Serialize};

use super::history::Kinematics;
use super::mode::Mode;
use super::params::Params;
use super::step::{fail_safe_accel, BUFFER_EDGE_MARGIN_M};

/// What a fallback does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FallbackKind {
    /// Brake to a stop: at the stopping point where the tyres allow it, else as hard as
    /// they allow.
    Stop,
    /// Keep going (at the committed speed-up, or at constant speed) until the footprint
    /// has left the crosswalk: stopping before it is no longer possible.
    Clear,
}

impl FallbackKind {
    pub fn as_str(self) -> &'static str {
        match self {
            FallbackKind::Stop => "stop",
            FallbackKind::Clear => "clear",
        }
    }
}

/// What the vehicle applies once a command has expired, if no fresher command has come.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Fallback {
    pub kind: FallbackKind,
    /// The acceleration to apply, m/s^2 (never beyond `a_max` in magnitude).
    pub accel_mps2: f64,
    /// How long after the command's expiry it holds, ns. Then the vehicle's own fail-safe
    /// brake takes over. 0 when the law knows nothing better than that brake.
    pub duration_ns: u64,
}

impl Fallback {
    /// No fallback beyond the vehicle's own fail-safe brake.
    pub const NONE: Fallback = Fallback {
        kind: FallbackKind::Stop,
        accel_mps2: 0.0,
        duration_ns: 0,
    };
}

/// Where the crosswalk ends for the footprint: the distance past the stopping point at
/// which the rear bumper leaves its far edge (`Delta + W_cw + L`), m.
pub(crate) fn clear_distance_m(crosswalk_width_m: f64, params: &Params) -> f64 {
    let p = params.get();
    p.stop_offset_m + crosswalk_width_m + p.vehicle_length_m
}

/// Below this speed a vehicle that cannot stop before the crosswalk stops anyway: it
/// stops within a few centimetres, and crawling through unsupervised would take long, m/s.
const MIN_CLEAR_SPEED_MPS: f64 = 1.0;

/// The gentlest stop a fallback asks for, m/s^2: a vehicle far from the stopping point
/// stops short of it rather than creep for minutes.
const MIN_STOP_DECEL_MPS2: f64 = 0.05;

/// Longest fallback on the wire, ns: a stop that gentle is a stop very far away, and
/// the vehicle's own brake (or a fresh command) takes over long before.
const MAX_FALLBACK_NS: u64 = 3_600_000_000_000;

fn duration_ns(seconds: f64) -> u64 {
    if seconds.is_nan() || seconds <= 0.0 {
        0
    } else {
        let ns = (seconds * 1e9).ceil();
        if ns >= MAX_FALLBACK_NS as f64 {
            MAX_FALLBACK_NS
        } else {
            ns as u64
        }
    }
}

/// The fallback for a vehicle at `onset` (its state when the fallback would start to
/// act: at the command's expiry plus the brake delay), in `mode`, having been told
/// `accel_mps2`. `beyond_stop_m` is how far past the stopping point a hard stop aims (the
/// buffer the `guarded` profile may brake into); `clear_m` is [`clear_distance_m`].
pub(crate) fn fallback_at(
    onset: Kinematics,
    mode: Mode,
    accel_mps2: f64,
    beyond_stop_m: f64,
    clear_m: f64,
    params: &Params,
) -> Fallback {
    let p = params.get();
    let Kinematics {
        distance_to_stop_m: d,
        speed_mps: v,
    } = onset;
    if !(d.is_finite() && v.is_finite()) {
        return Fallback::NONE;
    }
    if v <= 0.0 {
        // At rest it holds: a brake keeps it there, and stops it if the estimate is wrong.
        return Fallback {
            kind: FallbackKind::Stop,
            accel_mps2: -p.comfort_accel_mps2,
            duration_ns: 0,
        };
    }
    let stop = |decel: f64| {
        let decel = decel.clamp(MIN_STOP_DECEL_MPS2, p.max_accel_mps2);
        Fallback {
            kind: FallbackKind::Stop,
            accel_mps2: -decel,
            duration_ns: duration_ns(v / decel),
        }
    };
    let to_go_m = d + clear_m;
    let clear = |accel: f64| {
        if to_go_m <= 0.0 {
            // Already clear of the crosswalk: a comfortable stop.
            return stop(p.comfort_accel_mps2);
        }
        let accel = accel.clamp(0.0, p.full_throttle_accel_mps2);
        // Time to cover `to_go_m` from `v` at `accel`.
        let seconds = if accel > 0.0 {
            ((v * v + 2.0 * accel * to_go_m).sqrt() - v) / accel
        } else {
            to_go_m / v
        };
        Fallback {
            kind: FallbackKind::Clear,
            accel_mps2: accel,
            duration_ns: duration_ns(seconds),
        }
    };
    let stop_within = |room_m: f64| {
        let needed = v * v / (2.0 * room_m);
        (room_m > 0.0 && needed <= p.max_accel_mps2).then_some(needed)
    };
    // The buffer between the stopping point and the crosswalk, short of its edge.
    let buffer_m = p.stop_offset_m - BUFFER_EDGE_MARGIN_M.min(p.stop_offset_m / 2.0);
    match mode {
        Mode::SpeedUp => clear(accel_mps2),
        // As the controller's own fail-safe brake.
        Mode::FailSafe => stop(-fail_safe_accel(Some(onset), params)),
        Mode::HardBraking => {
            // Where the law aimed, the buffer's edge at most; as hard as the tyres allow
            // when even that is too close: the law chose braking over speeding up.
            let aim_m = d + beyond_stop_m.clamp(0.0, buffer_m);
            stop(stop_within(aim_m).unwrap_or(p.max_accel_mps2))
        }
        _ => match stop_within(d).or_else(|| stop_within(d + buffer_m)) {
            Some(needed) => stop(needed),
            // Slow enough to stop almost where it is: it does, rather than creep on.
            None if v < MIN_CLEAR_SPEED_MPS => stop(p.comfort_accel_mps2),
            // Too late to stop before the crosswalk: through it at constant speed.
            None => clear(0.0),
        },
    }
}

/// A command as the vehicle received it, with the contract's terms on the vehicle's
/// clock (the clock of its perceptions' `stamp_ns`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReceivedCommand {
    /// The command's sequence number: increasing with every command to this vehicle.
    pub sequence: u64,
    pub accel_mps2: f64,
    pub mode: Mode,
    /// Until when `accel_mps2` may be applied, ns. `None` from a controller without the
    /// contract: then the follower's own hold applies from receipt.
    pub valid_until_ns: Option<u64>,
    /// What to apply from `valid_until_ns`, and until when (ns). `None`: nothing but
    /// the vehicle's own fail-safe brake.
    pub fallback: Option<(Fallback, u64)>,
}

/// What became of a command handed to [`CommandFollower::receive`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Receipt {
    /// Fresher than the command held: it is the one followed now.
    Taken,
    /// The command held has the same sequence.
    Duplicate,
    /// Older than the command held (reordered on the way, or a restarted controller's
    /// while the held one is still valid): ignored.
    Older,
}

/// Where the acceleration a vehicle applies comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Source {
    /// A command within its validity.
    Command,
    /// The expired command's fallback.
    Fallback,
    /// The vehicle's own fail-safe brake: no command yet, or the last one and its
    /// fallback are spent.
    FailSafe,
}

/// The acceleration to apply now, and why.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Applied {
    pub accel_mps2: f64,
    /// The command's mode while it is valid; its mode still during a fallback (what the
    /// controller last decided); [`Mode::FailSafe`] on the vehicle's own brake.
    pub mode: Mode,
    pub source: Source,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Held {
    command: ReceivedCommand,
    valid_until_ns: u64,
    /// The fallback's end; at or before `valid_until_ns` when it has none.
    fallback_until_ns: u64,
}

/// The vehicle's side of the command contract, as a pure state machine: commands go in
/// with the vehicle's clock at receipt, and [`CommandFollower::apply`] gives the
/// acceleration for any instant.
///
/// - The freshest command by sequence is followed; duplicates and older ones are
///   ignored. A command older by sequence is taken only once the held command has
///   expired and the new one has not: a restarted controller numbers from 1 again.
/// - Until its `valid_until_ns`, its acceleration; then its fallback until the
///   fallback's end; then the vehicle's own fail-safe brake, computed from the
///   vehicle's own kinematics.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CommandFollower {
    held: Option<Held>,
    legacy_hold_ns: u64,
}

impl CommandFollower {
    /// `legacy_hold_ns`: how long a command without a contract (an older controller's)
    /// is applied from its receipt.
    pub fn new(legacy_hold_ns: u64) -> CommandFollower {
        CommandFollower {
            held: None,
            legacy_hold_ns,
        }
    }

    /// The command followed (the freshest taken), if any.
    pub fn held(&self) -> Option<&ReceivedCommand> {
        self.held.as_ref().map(|held| &held.command)
    }

    /// Hands the follower a command received at `now_ns` (the vehicle's clock).
    pub fn receive(&mut self, command: ReceivedCommand, now_ns: u64) -> Receipt {
        let valid_until_ns = command
            .valid_until_ns
            .unwrap_or_else(|| now_ns.saturating_add(self.legacy_hold_ns));
        if let Some(held) = &self.held {
            if command.sequence == held.command.sequence {
                return Receipt::Duplicate;
            }
            let restarted = now_ns >= held.valid_until_ns && now_ns < valid_until_ns;
            if command.sequence < held.command.sequence && !restarted {
                return Receipt::Older;
            }
        }
        let fallback_until_ns = command
            .fallback
            .map_or(valid_until_ns, |(_, until_ns)| until_ns);
        self.held = Some(Held {
            command,
            valid_until_ns,
            fallback_until_ns,
        });
        Receipt::Taken
    }

    /// The acceleration to apply at `now_ns`. `own` is the vehicle's own estimate of its
    /// distance to the stopping point and speed, for its fail-safe brake (`None`: brake
    /// at `a_cmf`).
    pub fn apply(&self, now_ns: u64, own: Option<Kinematics>, params: &Params) -> Applied {
        match &self.held {
            Some(held) if now_ns < held.valid_until_ns => Applied {
                accel_mps2: held.command.accel_mps2,
                mode: held.command.mode,
                source: Source::Command,
            },
            Some(Held {
                command:
                    ReceivedCommand {
                        fallback: Some((fallback, _)),
                        mode,
                        ..
                    },
                fallback_until_ns,
                ..
            }) if now_ns < *fallback_until_ns => Applied {
                accel_mps2: fallback.accel_mps2,
                mode: *mode,
                source: Source::Fallback,
            },
            _ => Applied {
                accel_mps2: fail_safe_accel(own, params),
                mode: Mode::FailSafe,
                source: Source::FailSafe,
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::ControllerParams;

    fn params() -> Params {
        ControllerParams::SIMULATION.validate().unwrap()
    }

    const MS: u64 = 1_000_000;

    fn command(sequence: u64, accel_mps2: f64, valid_until_ns: u64) -> ReceivedCommand {
        ReceivedCommand {
            sequence,
            accel_mps2,
            mode: Mode::Driving,
            valid_until_ns: Some(valid_until_ns),
            fallback: Some((
                Fallback {
                    kind: FallbackKind::Stop,
                    accel_mps2: -0.5,
                    duration_ns: 1000 * MS,
                },
                valid_until_ns + 1000 * MS,
            )),
        }
    }

    fn own() -> Option<Kinematics> {
        Some(Kinematics {
            distance_to_stop_m: 40.0,
            speed_mps: 4.0,
        })
    }

    #[test]
    fn a_vehicle_with_no_command_brakes_on_its_own() {
        let f = CommandFollower::new(200 * MS);
        let applied = f.apply(0, own(), &params());
        assert_eq!(applied.source, Source::FailSafe);
        assert_eq!(applied.mode, Mode::FailSafe);
        assert_eq!(applied.accel_mps2, -2.0);
    }

    #[test]
    fn a_command_holds_until_its_validity_then_its_fallback_then_the_own_brake() {
        let mut f = CommandFollower::new(200 * MS);
        assert_eq!(
            f.receive(command(1, 0.7, 100 * MS), 10 * MS),
            Receipt::Taken
        );
        let at = |t| f.apply(t, own(), &params());
        assert_eq!(
            (at(10 * MS).source, at(10 * MS).accel_mps2),
            (Source::Command, 0.7)
        );
        assert_eq!(at(100 * MS - 1).source, Source::Command);
        assert_eq!(
            (at(100 * MS).source, at(100 * MS).accel_mps2),
            (Source::Fallback, -0.5)
        );
        assert_eq!(at(100 * MS).mode, Mode::Driving);
        assert_eq!(at(1100 * MS - 1).source, Source::Fallback);
        assert_eq!(
            (at(1100 * MS).source, at(1100 * MS).accel_mps2),
            (Source::FailSafe, -2.0)
        );
    }

    #[test]
    fn a_late_command_is_followed_when_it_is_the_freshest() {
        // It answers an older perception than the vehicle's last, but no fresher
        // command has come: the vehicle follows it (and its fallback once it expires).
        let mut f = CommandFollower::new(200 * MS);
        f.receive(command(1, 0.7, 100 * MS), 10 * MS);
        assert_eq!(
            f.receive(command(2, -1.0, 150 * MS), 120 * MS),
            Receipt::Taken
        );
        let applied = f.apply(120 * MS, own(), &params());
        assert_eq!(
            (applied.source, applied.accel_mps2),
            (Source::Command, -1.0)
        );
    }

    #[test]
    fn a_command_that_arrives_expired_still_brings_its_fallback() {
        let mut f = CommandFollower::new(200 * MS);
        f.receive(command(1, 0.7, 100 * MS), 10 * MS);
        let mut late = command(2, 1.0, 150 * MS);
        late.fallback = Some((
            Fallback {
                kind: FallbackKind::Clear,
                accel_mps2: 2.0,
                duration_ns: 500 * MS,
            },
            650 * MS,
        ));
        assert_eq!(f.receive(late, 400 * MS), Receipt::Taken);
        let applied = f.apply(400 * MS, own(), &params());
        assert_eq!(
            (applied.source, applied.accel_mps2),
            (Source::Fallback, 2.0)
        );
        assert_eq!(f.apply(650 * MS, own(), &params()).source, Source::FailSafe);
    }

    #[test]
    fn duplicates_and_older_commands_are_ignored() {
        let mut f = CommandFollower::new(200 * MS);
        f.receive(command(5, 0.7, 100 * MS), 10 * MS);
        assert_eq!(
            f.receive(command(5, -9.0, 100 * MS), 20 * MS),
            Receipt::Duplicate
        );
        // Reordered on the way: sequence 4 arrives after 5, while 5 is valid.
        assert_eq!(
            f.receive(command(4, -9.0, 90 * MS), 30 * MS),
            Receipt::Older
        );
        assert_eq!(f.apply(40 * MS, own(), &params()).accel_mps2, 0.7);
        assert_eq!(f.held().map(|c| c.sequence), Some(5));
    }

    #[test]
    fn an_older_command_that_arrives_after_the_held_one_expired_and_is_itself_expired_is_ignored() {
        let mut f = CommandFollower::new(200 * MS);
        f.receive(command(5, 0.7, 100 * MS), 10 * MS);
        assert_eq!(
            f.receive(command(4, -9.0, 90 * MS), 300 * MS),
            Receipt::Older
        );
        assert_eq!(f.apply(300 * MS, own(), &params()).source, Source::Fallback);
    }

    #[test]
    fn a_restarted_controller_is_followed_once_the_held_command_has_expired() {
        let mut f = CommandFollower::new(200 * MS);
        f.receive(command(900, 0.7, 100 * MS), 10 * MS);
        // Numbering from 1 again while 900 still holds: ignored.
        assert_eq!(f.receive(command(1, 0.2, 95 * MS), 90 * MS), Receipt::Older);
        // Once 900 has expired, a valid command is fresher than anything held.
        assert_eq!(
            f.receive(command(2, 0.3, 400 * MS), 300 * MS),
            Receipt::Taken
        );
        assert_eq!(f.apply(300 * MS, own(), &params()).accel_mps2, 0.3);
        assert_eq!(
            f.receive(command(3, 0.4, 420 * MS), 320 * MS),
            Receipt::Taken
        );
    }

    #[test]
    fn a_command_without_a_contract_holds_for_the_followers_own_time_from_receipt() {
        let mut f = CommandFollower::new(200 * MS);
        let legacy = ReceivedCommand {
            valid_until_ns: None,
            fallback: None,
            ..command(1, 0.7, 0)
        };
        f.receive(legacy, 50 * MS);
        assert_eq!(f.apply(249 * MS, own(), &params()).source, Source::Command);
        let applied = f.apply(250 * MS, own(), &params());
        assert_eq!(
            (applied.source, applied.accel_mps2),
            (Source::FailSafe, -2.0)
        );
    }

    #[test]
    fn the_own_brake_stops_before_the_stopping_point_when_a_cmf_would_not() {
        let f = CommandFollower::new(200 * MS);
        let close = Some(Kinematics {
            distance_to_stop_m: 2.0,
            speed_mps: 4.0,
        });
        assert_eq!(f.apply(0, close, &params()).accel_mps2, -4.0);
    }

    fn onset(d: f64, v: f64) -> Kinematics {
        Kinematics {
            distance_to_stop_m: d,
            speed_mps: v,
        }
    }

    const CLEAR_M: f64 = 5.0 + 3.0 + 4.5;

    #[test]
    fn far_from_the_stopping_point_the_fallback_stops_there_gently() {
        let f = fallback_at(
            onset(40.0, 4.0),
            Mode::Driving,
            0.0,
            0.0,
            CLEAR_M,
            &params(),
        );
        assert_eq!(f.kind, FallbackKind::Stop);
        assert!((f.accel_mps2 + 0.2).abs() < 1e-12, "{f:?}");
        // 4 m/s at 0.2 m/s^2: 20 s, and 40 m travelled.
        assert_eq!(f.duration_ns, 20_000_000_000);
    }

    #[test]
    fn near_the_stopping_point_the_fallback_brakes_as_hard_as_it_takes_up_to_a_max() {
        let f = fallback_at(
            onset(2.0, 4.0),
            Mode::Yielding,
            -2.0,
            0.0,
            CLEAR_M,
            &params(),
        );
        assert_eq!((f.kind, f.accel_mps2), (FallbackKind::Stop, -4.0));
        let f = fallback_at(
            onset(0.9, 4.0),
            Mode::Yielding,
            -2.0,
            0.0,
            CLEAR_M,
            &params(),
        );
        assert!((f.accel_mps2 + 8.0 / 0.9).abs() < 1e-12, "{f:?}");
    }

    #[test]
    fn past_the_stopping_point_the_fallback_stops_in_the_buffer_if_it_can() {
        // 4 m/s, 0.5 m to the stopping point: 16 m/s^2 to stop there, but the buffer
        // (5 m, short of its edge by 0.3 m) makes it 16 / (2 * 5.2).
        let f = fallback_at(onset(0.5, 4.0), Mode::Driving, 0.3, 0.0, CLEAR_M, &params());
        assert_eq!(f.kind, FallbackKind::Stop);
        assert!((f.accel_mps2 + 16.0 / 10.4).abs() < 1e-12, "{f:?}");
    }

    #[test]
    fn past_the_point_of_no_stop_a_driving_vehicle_holds_its_speed_through() {
        let f = fallback_at(
            onset(0.5, 10.0),
            Mode::Driving,
            0.3,
            0.0,
            CLEAR_M,
            &params(),
        );
        assert_eq!((f.kind, f.accel_mps2), (FallbackKind::Clear, 0.0));
        // 0.5 + 12.5 m at 10 m/s.
        assert_eq!(f.duration_ns, (13.0 / 10.0 * 1e9f64).ceil() as u64);
        let f = fallback_at(
            onset(-4.0, 8.0),
            Mode::Yielding,
            0.0,
            0.0,
            CLEAR_M,
            &params(),
        );
        assert_eq!(
            (f.kind, f.duration_ns),
            (FallbackKind::Clear, 1_062_500_000)
        );
    }

    #[test]
    fn a_vehicle_creeping_into_the_crosswalk_stops_rather_than_crawl_through() {
        let f = fallback_at(
            onset(-6.0, 0.5),
            Mode::Driving,
            0.0,
            0.0,
            CLEAR_M,
            &params(),
        );
        assert_eq!((f.kind, f.accel_mps2), (FallbackKind::Stop, -2.0));
    }

    #[test]
    fn a_committed_speed_up_holds_its_acceleration_until_the_footprint_clears() {
        let f = fallback_at(onset(1.0, 4.0), Mode::SpeedUp, 2.0, 0.0, CLEAR_M, &params());
        assert_eq!((f.kind, f.accel_mps2), (FallbackKind::Clear, 2.0));
        // 13.5 m from 4 m/s at 2 m/s^2: t = (sqrt(16 + 54) - 4) / 2.
        let t = ((70.0f64).sqrt() - 4.0) / 2.0;
        assert_eq!(f.duration_ns, (t * 1e9).ceil() as u64);
    }

    #[test]
    fn a_vehicle_past_the_crosswalk_gets_a_comfortable_stop() {
        let f = fallback_at(
            onset(-20.0, 4.0),
            Mode::SpeedUp,
            2.0,
            0.0,
            CLEAR_M,
            &params(),
        );
        assert_eq!((f.kind, f.accel_mps2), (FallbackKind::Stop, -2.0));
    }

    #[test]
    fn a_hard_stop_into_the_buffer_aims_where_the_law_aimed() {
        // Stopping at the stopping point would take more than a_max; the buffer
        // (2 m past it) does not.
        let f = fallback_at(
            onset(0.5, 6.0),
            Mode::HardBraking,
            -9.0,
            2.0,
            CLEAR_M,
            &params(),
        );
        assert!((f.accel_mps2 + 36.0 / 5.0).abs() < 1e-12, "{f:?}");
        // Even the buffer is too close: it still brakes, at a_max.
        let f = fallback_at(
            onset(-1.0, 8.0),
            Mode::HardBraking,
            -9.0,
            2.0,
            CLEAR_M,
            &params(),
        );
        assert_eq!((f.kind, f.accel_mps2), (FallbackKind::Stop, -9.0));
    }

    #[test]
    fn a_fail_safe_fallback_is_the_fail_safe_brake() {
        let f = fallback_at(
            onset(40.0, 4.0),
            Mode::FailSafe,
            -2.0,
            0.0,
            CLEAR_M,
            &params(),
        );
        assert_eq!(
            (f.kind, f.accel_mps2, f.duration_ns),
            (FallbackKind::Stop, -2.0, 2_000_000_000)
        );
        let f = fallback_at(
            onset(1.0, 4.0),
            Mode::FailSafe,
            -2.0,
            0.0,
            CLEAR_M,
            &params(),
        );
        assert_eq!(f.accel_mps2, -8.0);
        let f = fallback_at(
            onset(-1.0, 4.0),
            Mode::FailSafe,
            -2.0,
            0.0,
            CLEAR_M,
            &params(),
        );
        assert_eq!(f.accel_mps2, -2.0);
    }

    #[test]
    fn at_rest_or_unknown_the_fallback_leaves_it_to_the_vehicles_own_brake() {
        let f = fallback_at(
            onset(3.0, 0.0),
            Mode::Yielding,
            0.0,
            0.0,
            CLEAR_M,
            &params(),
        );
        assert_eq!(f.duration_ns, 0);
        let f = fallback_at(
            onset(f64::NAN, 4.0),
            Mode::Driving,
            0.0,
            0.0,
            CLEAR_M,
            &params(),
        );
        assert_eq!(f, Fallback::NONE);
    }
}
