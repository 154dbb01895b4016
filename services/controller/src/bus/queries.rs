//! What the bus answers besides commands: a vehicle's status, the instance's info, and
//! the ping echo a load test measures the raw round trip with.

use crosswalk_proto::Message;
use zenoh::key_expr::KeyExpr;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::query::Query;
use zenoh::sample::Sample;
use zenoh::Wait;

use super::Shared;

impl Shared {
    /// The raw round trip: the payload back, untouched, with the commands' QoS.
    pub(super) fn on_ping(&self, sample: &Sample) {
        let sent = self
            .session
            .put(
                self.config.keys.pong(&self.config.instance_id),
                sample.payload().clone(),
            )
            .priority(Priority::RealTime)
            .congestion_control(CongestionControl::Drop)
            .wait();
        if let Err(err) = sent {
            tracing::debug!(error = %err, "pong not published");
        }
    }

    pub(super) fn on_info(&self, query: &Query) {
        let settings = self.controller.settings.snapshot();
        let metrics = &self.controller.metrics;
        let load = |c: &std::sync::atomic::AtomicU64| c.load(std::sync::atomic::Ordering::Relaxed);
        let age_us = |q: f64| {
            metrics
                .perception_age
                .quantile_bound_ns(q)
                .map(|ns| ns / 1_000)
        };
        let info = serde_json::json!({
            "instance_id": self.config.instance_id,
            "version": env!("CARGO_PKG_VERSION"),
            "law_clock": self.config.law_clock.as_str(),
            "vehicles": self.controller.fleet.len(),
            "rss_bytes": resident_set_bytes(),
            // A load test divides the one's growth by the other's over its run.
            "cpu_seconds": process_cpu_seconds(),
            "perceptions_applied": load(&metrics.perceptions_applied),
            // Own-key perceptions since the start; ages as the histogram's bucket bounds.
            "decisions": {
                "decided": metrics.perception_age.count(),
                "age_p50_le_us": age_us(0.5),
                "age_p99_le_us": age_us(0.99),
                "coalesced": load(&metrics.perceptions_coalesced),
                "stale": load(&metrics.perceptions_stale),
                "refused": load(&metrics.vehicles_refused),
                "shed": load(&metrics.perceptions_shed),
                "overloaded": metrics.overloaded.load(std::sync::atomic::Ordering::Relaxed),
            },
            "params_revision": settings.params_revision(),
            "params": settings.params().get(),
            "overridden_states": settings
                .overridden_states()
                .iter()
                .map(|code| code.as_str())
                .collect::<Vec<_>>(),
        });
        if let Err(err) = query
            .reply(
                self.config.keys.info(&self.config.instance_id),
                info.to_string(),
            )
            .wait()
        {
            tracing::debug!(error = %err, "info reply failed");
        }
    }

    pub(super) fn on_query(&self, query: &Query) {
        let now = self.controller.clock.now();
        let fleet = &self.controller.fleet;
        let asked = query.key_expr();
        let ids: Vec<String> = match self.config.keys.vehicle_of(asked.as_str()) {
            Some(id) if !id.contains('*') && !id.contains('$') => vec![id.to_owned()],
            _ => fleet
                .summaries(now)
                .into_iter()
                .map(|v| v.vehicle_id)
                .collect(),
        };
        for id in ids {
            let Ok(key) = KeyExpr::try_from(self.config.keys.status(&id)) else {
                continue;
            };
            if !asked.intersects(&key) {
                continue;
            }
            if let Some(status) = fleet.status(&id, now) {
                if let Err(err) = query.reply(key, status.encode_to_vec()).wait() {
                    tracing::debug!(vehicle = %id, error = %err, "status reply failed");
                }
            }
        }
    }
}

/// User and system time of every thread of the process so far, s (at the kernel's
/// clock-tick resolution, 10 ms; `None` where there is no `/proc`).
fn process_cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // The command name, in parentheses, may hold spaces: the fields follow its end.
    let fields: Vec<&str> = stat
        .get(stat.rfind(')')? + 1..)?
        .split_whitespace()
        .collect();
    // utime and stime, fields 14 and 15 of proc(5), counted after the name (field 2).
    let ticks = |field: usize| fields.get(field - 3)?.parse::<u64>().ok();
    // proc(5)'s clock ticks are USER_HZ, 100 on every Linux ABI.
    Some((ticks(14)? + ticks(15)?) as f64 / 100.0)
}

/// This process's resident memory, from `/proc` (`None` where there is no `/proc`).
fn resident_set_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmRSS:"))?;
    let kib: u64 = line
        .trim_start_matches("VmRSS:")
        .trim()
        .trim_end_matches("kB")
        .trim()
        .parse()
        .ok()?;
    Some(kib * 1024)
}
