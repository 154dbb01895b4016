//! `bench`: the live closed loop as a load test, beside a raw Zenoh round trip to the
//! same controller: latency overhead, missing commands, controller memory.

use std::io::Write;
use std::time::Instant;

use clap::Args;
use serde::Serialize;
use zenoh::Wait;

use super::bus::connect;
use super::run::{live_run, LiveArgs};
use super::{print_json, usage, CliError};
use crate::bus::{controller_info, BusArgs, BusError, ControllerInfo};
use crate::live::{perception_size, raw_round_trips, LatencyUs};

#[derive(Debug, Args)]
pub(crate) struct BenchArgs {
    #[command(flatten)]
    live: LiveArgs,
    /// Raw round trips per second, measured during the run.
    #[arg(long, default_value_t = 200.0, allow_negative_numbers = true)]
    ping_rate_hz: f64,
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    bus: BusArgs,
}

#[derive(Serialize)]
struct BenchLatency {
    p50: f64,
    p90: f64,
    p99: f64,
    max: f64,
}

impl From<LatencyUs> for BenchLatency {
    fn from(latency: LatencyUs) -> BenchLatency {
        BenchLatency {
            p50: latency.p50,
            p90: latency.p90,
            p99: latency.p99,
            max: latency.max,
        }
    }
}

/// One line of the text report: `label`, padded to the report's column, then the
/// quantiles.
fn quantiles_line(label: &str, l: &BenchLatency) -> String {
    format!(
        "{label:<15}p50 {:.0} µs  p90 {:.0} µs  p99 {:.0} µs  max {:.0} µs",
        l.p50, l.p90, l.p99, l.max
    )
}

/// `latency_us` split at the command's stamp.
#[derive(Serialize)]
struct BenchLegs {
    to_controller: BenchLatency,
    from_controller: BenchLatency,
}

#[derive(Serialize)]
struct BenchRtt {
    p50: f64,
    p99: f64,
    samples: u64,
}

#[derive(Serialize)]
struct BenchReport {
    vehicles: usize,
    rate_hz: f64,
    duration_s: f64,
    latency_us: BenchLatency,
    /// Of the perceptions sent once the fleet had joined.
    latency_once_joined_us: BenchLatency,
    legs_us: BenchLegs,
    raw_rtt_us: BenchRtt,
    overhead_ratio: f64,
    missing_commands: u64,
    /// Of those, the misses before every vehicle had had its first command: the fleet,
    /// started in one instant, joining.
    missing_while_fleet_joins: u64,
    fleet_joined_after_s: Option<f64>,
    late_commands: u64,
    /// Times a vehicle's command expired with no fresher one, and the steps driven on
    /// fallbacks and on the vehicles' own brake (SPEC section 5.5).
    command_expiries: u64,
    fallback_steps: u64,
    vehicle_fail_safe_steps: u64,
    /// Refusals from an overloaded controller (the vehicle brakes on its own).
    refusals: u64,
    collisions: u64,
    /// Of the collisions, those an escape could have avoided from the pedestrian's
    /// step-off, and those none could.
    contacts_avoidable: u64,
    contacts_unavoidable: u64,
    /// The fleet's speed averaged over every vehicle step, m/s.
    mean_speed_mps: f64,
    messages_per_s: f64,
    controller: String,
    controller_rss_mb: Option<f64>,
    /// The controller's CPU time over the run (join included) per perception it applied
    /// in it, µs: its whole process, transport threads and all.
    controller_cpu_us_per_perception: Option<f64>,
    /// What the controller said after the run of the own-key perceptions it decided
    /// since it started: their wait (bucket bounds), coalesced, stale and refused.
    controller_decisions: Option<crate::bus::DecisionInfo>,
    payload_bytes: usize,
    /// How the perceptions and commands travelled: `per-vehicle`, `batch`, `ros2` or
    /// `mixed`.
    keys: &'static str,
    /// The end-to-end latency of each path, side by side in a mixed run.
    latency_by_keys_us: std::collections::BTreeMap<&'static str, BenchLatency>,
}

/// The controller's CPU time between two of its info answers per perception it applied
/// between them, µs.
fn cpu_per_perception_us(before: &ControllerInfo, after: &ControllerInfo) -> Option<f64> {
    let cpu_s = after.cpu_seconds? - before.cpu_seconds?;
    let applied = after
        .perceptions_applied?
        .checked_sub(before.perceptions_applied?)?;
    (applied > 0).then(|| cpu_s * 1e6 / applied as f64)
}

pub(crate) fn run(args: BenchArgs, out: &mut dyn Write) -> Result<(), CliError> {
    let bus = args.bus.validate().map_err(|e| usage(e.to_string()))?;
    let (json, ping_rate_hz, args) = (args.json, args.ping_rate_hz, args.live);
    args.precheck()?;
    if !(ping_rate_hz.is_finite() && (1.0..=10_000.0).contains(&ping_rate_hz)) {
        return Err(usage(format!(
            "--ping-rate-hz must be between 1 and 10000, got {ping_rate_hz}"
        )));
    }
    let (session, info) = connect(&bus)?;
    let config = args.config(&info.params)?;
    let payload_bytes = perception_size(&config);
    let until = Instant::now() + config.duration;
    let (report, rtt) = std::thread::scope(|scope| {
        let pinger = scope.spawn(|| {
            raw_round_trips(
                &session,
                &bus.keys,
                &info.instance_id,
                payload_bytes,
                ping_rate_hz,
                until,
            )
        });
        let report = live_run(&session, &bus, &config, args.events.as_deref());
        let rtt = pinger
            .join()
            .unwrap_or_else(|_| Err(BusError::Panicked("round-trip")));
        (report, rtt)
    });
    let report = report?;
    let rtt = LatencyUs::of(&rtt?);
    // An overloaded controller may still be working through its backlog: a few tries,
    // and a run whose controller never answers still reports what it measured.
    let after = (0..3).find_map(|_| controller_info(&session, &bus.keys, &info.instance_id).ok());
    if after.is_none() {
        eprintln!(
            "warning: controller {} did not answer its info query after the run: memory unknown",
            info.instance_id
        );
    }
    let _ = session.close().wait();
    let bench = BenchReport {
        vehicles: report.vehicles,
        rate_hz: report.rate_hz,
        duration_s: report.duration_s,
        latency_us: report.latency_us.into(),
        latency_once_joined_us: report.latency_once_joined_us.into(),
        legs_us: BenchLegs {
            to_controller: report.legs_us.to_controller.into(),
            from_controller: report.legs_us.from_controller.into(),
        },
        raw_rtt_us: BenchRtt {
            p50: rtt.p50,
            p99: rtt.p99,
            samples: rtt.samples,
        },
        overhead_ratio: if rtt.p50 > 0.0 {
            report.latency_us.p50 / rtt.p50
        } else {
            f64::NAN
        },
        missing_commands: report.missing_commands,
        missing_while_fleet_joins: report.missing_while_fleet_joins,
        fleet_joined_after_s: report.fleet_joined_after_s,
        late_commands: report.late_commands,
        command_expiries: report.command_expiries,
        fallback_steps: report.fallback_steps,
        vehicle_fail_safe_steps: report.vehicle_fail_safe_steps,
        refusals: report.refusals,
        collisions: report.collisions,
        contacts_avoidable: report.contacts_avoidable,
        contacts_unavoidable: report.contacts_unavoidable,
        mean_speed_mps: report.mean_speed_mps,
        messages_per_s: report.messages_per_s,
        controller: info.instance_id.clone(),
        controller_decisions: after.as_ref().and_then(|a| a.decisions),
        controller_cpu_us_per_perception: after
            .as_ref()
            .and_then(|a| cpu_per_perception_us(&info, a)),
        controller_rss_mb: after
            .and_then(|a| a.rss_bytes)
            .map(|b| b as f64 / (1024.0 * 1024.0)),
        payload_bytes,
        keys: config.keys.as_str(),
        latency_by_keys_us: report
            .latency_by_keys_us
            .iter()
            .map(|(keys, latency)| (*keys, BenchLatency::from(*latency)))
            .collect(),
    };
    if json {
        print_json(out, &bench)?;
        return Ok(());
    }
    let l = &bench.latency_us;
    let rss = bench
        .controller_rss_mb
        .map_or("unknown".to_owned(), |mb| format!("{mb:.1} MiB"));
    let lines = [
        format!(
            "{} vehicles at {} Hz for {:.1} s against {}, {} keys",
            bench.vehicles, bench.rate_hz, bench.duration_s, bench.controller, bench.keys
        ),
        quantiles_line("end to end", l),
        quantiles_line("once joined", &bench.latency_once_joined_us),
        format!(
            "  to it        p50 {:.0} µs  p99 {:.0} µs; back p50 {:.0} µs  p99 {:.0} µs",
            bench.legs_us.to_controller.p50,
            bench.legs_us.to_controller.p99,
            bench.legs_us.from_controller.p50,
            bench.legs_us.from_controller.p99
        ),
        format!(
            "raw round trip p50 {:.0} µs  p99 {:.0} µs ({} bytes, {} samples)",
            bench.raw_rtt_us.p50, bench.raw_rtt_us.p99, payload_bytes, bench.raw_rtt_us.samples
        ),
        format!("overhead ratio {:.2}", bench.overhead_ratio),
        bench
            .latency_by_keys_us
            .iter()
            .map(|(keys, l)| format!("{keys}: p50 {:.0} µs  p99 {:.0} µs", l.p50, l.p99))
            .collect::<Vec<_>>()
            .join("; "),
        format!(
            "missing        {} ({} late; {} while the fleet joined, {})",
            bench.missing_commands,
            bench.late_commands,
            bench.missing_while_fleet_joins,
            bench
                .fleet_joined_after_s
                .map_or("some vehicle never answered".to_owned(), |s| format!(
                    "joined after {s:.2} s"
                ))
        ),
        format!(
            "contract       {} expiries, {} steps on a fallback, {} on the own brake, {} refusals; {} collisions ({} avoidable, {} unavoidable)",
            bench.command_expiries,
            bench.fallback_steps,
            bench.vehicle_fail_safe_steps,
            bench.refusals,
            bench.collisions,
            bench.contacts_avoidable,
            bench.contacts_unavoidable
        ),
        format!("mean speed     {:.2} m/s", bench.mean_speed_mps),
        format!("messages       {:.0} /s", bench.messages_per_s),
        format!("controller RSS {rss}"),
        format!(
            "controller CPU {} per perception",
            bench
                .controller_cpu_us_per_perception
                .map_or("unknown".to_owned(), |us| format!("{us:.2} µs"))
        ),
        match &bench.controller_decisions {
            Some(d) => format!(
                "controller     {} decided, waited p50 <= {} p99 <= {}; {} coalesced, {} stale, {} refused{}",
                d.decided,
                d.age_p50_le_us.map_or("-".to_owned(), |us| format!("{us} us")),
                d.age_p99_le_us.map_or("-".to_owned(), |us| format!("{us} us")),
                d.coalesced,
                d.stale,
                d.refused,
                if d.overloaded { ", overloaded" } else { "" }
            ),
            None => "controller     no decision figures".to_owned(),
        },
    ];
    for line in lines {
        writeln!(out, "{line}")?;
    }
    Ok(())
}
