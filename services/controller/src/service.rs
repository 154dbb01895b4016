//! `crosswalk-controller serve`: the control law as a Zenoh service.
//!
//! [`run`] takes a validated configuration and a shutdown future, mini-redis style, so
//! tests start the real service in-process and stop it when they are done.

use std::future::Future;
use std::sync::Arc;

use crate::bus::{self, BusError, Controller};
use crate::clock::Clock;
use crate::config::ServiceConfig;
use crate::fleet::{Fleet, FleetLimits};
use crate::law::Params;
use crate::metrics::Metrics;
use crate::rule_table::RuleTable;
use crate::settings::{LiveSettings, Settings};

#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    #[error(transparent)]
    Bus(#[from] BusError),
}

fn duration_ns(d: std::time::Duration) -> u64 {
    u64::try_from(d.as_nanos()).unwrap_or(u64::MAX)
}

/// The shared state of one controller instance.
pub fn controller(config: &ServiceConfig, params: Params) -> Controller {
    Controller {
        settings: Arc::new(LiveSettings::new(Settings::new(
            Arc::new(RuleTable::shipped()),
            params,
        ))),
        fleet: Arc::new(Fleet::new(FleetLimits {
            max_vehicles: config.max_vehicles,
            stale_after_ns: duration_ns(config.stale_after),
            forget_after_ns: duration_ns(config.forget_after),
            ..FleetLimits::default()
        })),
        metrics: Arc::new(Metrics::default()),
        clock: Clock::new(),
    }
}

/// Serves until `shutdown` resolves, then stops cleanly: no new perceptions, the
/// liveliness token withdrawn, queued mode changes published, the session closed.
pub async fn run(
    config: ServiceConfig,
    controller: Controller,
    shutdown: impl Future<Output = ()>,
) -> Result<(), ServiceError> {
    let bus = bus::start(&config, controller).await?;
    shutdown.await;
    tracing::info!("shutting down");
    bus.shutdown().await?;
    Ok(())
}

/// Resolves on SIGINT or SIGTERM.
pub async fn signal() {
    let interrupt = tokio::signal::ctrl_c();
    #[cfg(unix)]
    {
        let mut terminate =
            match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
                Ok(stream) => stream,
                Err(err) => {
                    tracing::warn!(error = %err, "cannot listen for SIGTERM; SIGINT only");
                    let _ = interrupt.await;
                    return;
                }
            };
        tokio::select! {
            _ = interrupt => {}
            _ = terminate.recv() => {}
        }
    }
    #[cfg(not(unix))]
    {
        let _ = interrupt.await;
    }
}
