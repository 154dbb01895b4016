//! Configuration shared across controller instances over Zenoh.
//!
//! A write accepted by one instance's API is published on `<prefix>/config/rules/<STATE>`
//! or `<prefix>/config/params` as JSON (origin instance, origin wall-clock time, the
//! change). Every instance subscribes to `<prefix>/config/**`, writes what it receives
//! into its own store (actor `peer:<origin>`) and then into its settings, without
//! publishing it again. Concurrent writes on two instances are ordered by last writer
//! wins on `(origin time, origin instance)`, so all instances converge on the same value.
//! Each key's publisher caches its last sample, so an instance that starts later learns
//! the changes made while it was away.
//!
//! Revisions (ETags) stay per instance: each store numbers its own writes.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use serde::{Deserialize, Serialize};
use tokio::sync::mpsc;
use tokio::task::JoinHandle;
use zenoh::sample::Sample;
use zenoh::Session;
use zenoh_ext::{
    AdvancedPublisher, AdvancedPublisherBuilderExt, AdvancedSubscriber,
    AdvancedSubscriberBuilderExt, CacheConfig, HistoryConfig, MissDetectionConfig,
};

use crosswalk_bus::KeySpace;

use crate::clock::Clock;
use crate::http::ConfigChange;
use crate::settings::LiveSettings;
use crate::store::{Store, PARAMS_TARGET};

/// What travels on `<prefix>/config/...`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConfigMessage {
    pub origin: String,
    pub origin_wall_ns: u64,
    pub change: ConfigChange,
}

/// Largest config message accepted from the bus, bytes.
const MAX_CONFIG_MESSAGE_BYTES: usize = 64 * 1024;

/// The `(time, instance)` of the write each target's current value came from.
pub type Stamps = Arc<Mutex<HashMap<String, (u64, String)>>>;

fn target(change: &ConfigChange) -> String {
    match change {
        ConfigChange::RuleSet { state_code, .. } | ConfigChange::RuleDeleted { state_code, .. } => {
            crate::store::rule_target(*state_code)
        }
        ConfigChange::ParamsSet { .. } => PARAMS_TARGET.to_owned(),
    }
}

/// Where `change` is shared with the other instances.
fn config_key(keys: &KeySpace, change: &ConfigChange) -> String {
    match change {
        ConfigChange::RuleSet { state_code, .. } | ConfigChange::RuleDeleted { state_code, .. } => {
            keys.config_rule(state_code.as_str())
        }
        ConfigChange::ParamsSet { .. } => keys.config_params(),
    }
}

fn lock<T>(mutex: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    match mutex.lock() {
        Ok(guard) => guard,
        Err(poisoned) => poisoned.into_inner(),
    }
}

/// Seeds the stamps from the audit log, so a restarted instance does not let an older
/// peer change override a newer local one.
pub fn stamps_from_store(store: &Store, instance_id: &str) -> Stamps {
    let mut stamps = HashMap::new();
    if let Ok(entries) = store.audit(crate::store::MAX_AUDIT_PAGE, None) {
        for entry in entries {
            let origin = entry
                .actor
                .strip_prefix("peer:")
                .map_or_else(|| instance_id.to_owned(), str::to_owned);
            stamps.entry(entry.target).or_insert((entry.at_ns, origin));
        }
    }
    Arc::new(Mutex::new(stamps))
}

/// What the sync needs from the instance.
#[derive(Clone)]
pub struct SyncContext {
    pub keys: KeySpace,
    pub instance_id: String,
    pub settings: Arc<LiveSettings>,
    pub store: Arc<Mutex<Store>>,
    pub stamps: Stamps,
    pub clock: Clock,
}

/// The API's `on_change` hook: stamp the local write and queue it for publication.
pub fn local_change_hook(
    context: &SyncContext,
    outbox: mpsc::UnboundedSender<ConfigMessage>,
) -> Arc<dyn Fn(ConfigChange) + Send + Sync> {
    let stamps = Arc::clone(&context.stamps);
    let instance_id = context.instance_id.clone();
    let clock = context.clock;
    Arc::new(move |change: ConfigChange| {
        let now = clock.now().wall_ns;
        lock(&stamps).insert(target(&change), (now, instance_id.clone()));
        let _ = outbox.send(ConfigMessage {
            origin: instance_id.clone(),
            origin_wall_ns: now,
            change,
        });
    })
}

/// The running sync: a publisher task and the subscriber.
pub struct SyncHandle {
    publisher_task: JoinHandle<()>,
    applier_task: JoinHandle<()>,
    subscriber: AdvancedSubscriber<()>,
}

pub async fn start(
    session: &Session,
    context: SyncContext,
    outbox: mpsc::UnboundedReceiver<ConfigMessage>,
) -> Result<SyncHandle, zenoh::Error> {
    let publisher_task = tokio::spawn(publish(session.clone(), context.keys.clone(), outbox));
    let (inbox_tx, inbox_rx) = mpsc::unbounded_channel::<ConfigMessage>();
    let own = context.instance_id.clone();
    let subscriber = session
        .declare_subscriber(context.keys.config_changes())
        .history(HistoryConfig::default().detect_late_publishers())
        .callback(move |sample: Sample| {
            let bytes = sample.payload().to_bytes();
            if bytes.len() > MAX_CONFIG_MESSAGE_BYTES {
                tracing::warn!(key = %sample.key_expr(), "config message too large: ignored");
                return;
            }
            match serde_json::from_slice::<ConfigMessage>(&bytes) {
                Ok(message) if message.origin == own => {}
                Ok(message) => {
                    let _ = inbox_tx.send(message);
                }
                Err(err) => {
                    tracing::warn!(key = %sample.key_expr(), error = %err, "config message refused")
                }
            }
        })
        .await?;
    let applier_task = tokio::spawn(apply_remote(context, inbox_rx));
    Ok(SyncHandle {
        publisher_task,
        applier_task,
        subscriber,
    })
}

impl SyncHandle {
    pub async fn shutdown(self) {
        let SyncHandle {
            publisher_task,
            applier_task,
            subscriber,
        } = self;
        let _ = subscriber.undeclare().await;
        applier_task.abort();
        // The publisher task ends when the API (the last sender) is gone.
        let _ = tokio::time::timeout(std::time::Duration::from_secs(2), publisher_task).await;
    }
}

async fn publish(
    session: Session,
    keys: KeySpace,
    mut outbox: mpsc::UnboundedReceiver<ConfigMessage>,
) {
    let mut publishers: HashMap<String, AdvancedPublisher<'static>> = HashMap::new();
    while let Some(message) = outbox.recv().await {
        let key = config_key(&keys, &message.change);
        let Ok(payload) = serde_json::to_vec(&message) else {
            continue;
        };
        if !publishers.contains_key(&key) {
            match session
                .declare_publisher(key.clone())
                .cache(CacheConfig::default().max_samples(1))
                .sample_miss_detection(MissDetectionConfig::default())
                .publisher_detection()
                .congestion_control(zenoh::qos::CongestionControl::Block)
                .await
            {
                Ok(publisher) => {
                    publishers.insert(key.clone(), publisher);
                }
                Err(err) => {
                    tracing::warn!(%key, error = %err, "config publisher not declared");
                    continue;
                }
            }
        }
        if let Some(publisher) = publishers.get(&key) {
            match publisher.put(payload).await {
                Ok(()) => tracing::info!(%key, "configuration change published"),
                Err(err) => {
                    tracing::warn!(%key, error = %err, "configuration change not published")
                }
            }
        }
    }
}

async fn apply_remote(context: SyncContext, mut inbox: mpsc::UnboundedReceiver<ConfigMessage>) {
    while let Some(message) = inbox.recv().await {
        let context = context.clone();
        let applied = tokio::task::spawn_blocking(move || apply_one(&context, &message)).await;
        if let Ok(Err(err)) = applied {
            tracing::warn!(error = %err, "configuration change from a peer not applied");
        }
    }
}

/// Writes a peer's change into the store and the settings if it is newer than what
/// this instance has for that target.
pub fn apply_one(context: &SyncContext, message: &ConfigMessage) -> Result<bool, String> {
    let key = target(&message.change);
    let incoming = (message.origin_wall_ns, message.origin.clone());
    let mut store = lock(&context.store);
    {
        let stamps = lock(&context.stamps);
        if stamps.get(&key).is_some_and(|current| *current >= incoming) {
            return Ok(false);
        }
    }
    // Validate against the current settings before touching the store.
    let check = message
        .change
        .apply_to(&context.settings.snapshot())
        .map_err(|e| e.to_string())?;
    drop(check);
    let actor = format!("peer:{}", message.origin);
    let at = message.origin_wall_ns;
    let revision = match &message.change {
        ConfigChange::RuleSet {
            state_code, rule, ..
        } => store.put_rule(*state_code, rule, None, &actor, at),
        ConfigChange::RuleDeleted { state_code, .. } => {
            store.delete_rule(*state_code, None, &actor, at)
        }
        ConfigChange::ParamsSet { params, .. } => store.put_params(params, None, &actor, at),
    }
    .map_err(|e| e.to_string())?;
    let local = match &message.change {
        ConfigChange::RuleSet {
            state_code, rule, ..
        } => ConfigChange::RuleSet {
            state_code: *state_code,
            rule: *rule,
            revision,
        },
        ConfigChange::RuleDeleted { state_code, .. } => ConfigChange::RuleDeleted {
            state_code: *state_code,
            revision,
        },
        ConfigChange::ParamsSet { params, .. } => ConfigChange::ParamsSet {
            params: *params,
            revision,
        },
    };
    let mut failed = None;
    context
        .settings
        .update(|settings| match local.apply_to(settings) {
            Ok(next) => next,
            Err(err) => {
                failed = Some(err.to_string());
                settings.clone()
            }
        });
    if let Some(err) = failed {
        return Err(err);
    }
    lock(&context.stamps).insert(key.clone(), incoming);
    tracing::info!(target = %key, origin = %message.origin, "configuration change from a peer applied");
    Ok(true)
}
