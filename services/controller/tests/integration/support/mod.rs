//! What `http_refusals.rs` and `http_limits.rs` share: an `ApiState` on a fresh store in its
//! own temp directory, loaded as the service loads it, with two tokens configured.

// Each module of the suite uses a different part of this one.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::{Arc, Mutex};

use crosswalk_controller::fleet::{Fleet, FleetLimits, Now, PerceptionOutcome};
use crosswalk_controller::http::{settings_from_store, ApiState, TokenSource, Tokens};
use crosswalk_controller::metrics::Metrics;
use crosswalk_controller::pomdp_tables::PomdpTables;
use crosswalk_controller::settings::LiveSettings;
use crosswalk_controller::store::Store;
use crosswalk_law::policy::pomdp::PedestrianRates;
use crosswalk_law::rule_table::RuleTable;
use crosswalk_law::ControllerParams;
use crosswalk_proto::{self as wire, Message};

/// A configured token (named `alice`).
pub const TOKEN: &str = "alice-0123456789abcdef";
/// A well-formed token that is not configured.
pub const WRONG_TOKEN: &str = "mallory-0000000000000000";
const OTHER_TOKEN: &str = "bob-fedcba9876543210";
const WALL_NS: u64 = 1_800_000_000_000_000_000;

/// A fresh directory under the system temp dir, removed on drop.
pub struct TempDir(PathBuf);

impl TempDir {
    pub fn new(name: &str) -> TempDir {
        static COUNTER: AtomicU32 = AtomicU32::new(0);
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |elapsed| elapsed.as_nanos());
        TempDir(std::env::temp_dir().join(format!(
            "crosswalk-{name}-{}-{}-{nanos}",
            std::process::id(),
            COUNTER.fetch_add(1, Ordering::Relaxed)
        )))
    }

    pub fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// An API state on its own store. The directory goes when this is dropped.
pub struct Fixture {
    pub state: ApiState,
    // Last, so the store closes before the directory goes.
    _dir: TempDir,
}

impl Fixture {
    pub fn new(name: &str) -> Fixture {
        let dir = TempDir::new(name);
        let store = Store::open(dir.path()).expect("open the store");
        let stored = store.load().expect("load the store");
        let settings = settings_from_store(
            Arc::new(RuleTable::shipped()),
            &stored,
            ControllerParams::SIMULATION,
        )
        .expect("settings from a fresh store")
        .with_pomdp_tables(Arc::new(PomdpTables::new(
            Some(dir.path().join("pomdp")),
            PedestrianRates::shipped().expect("the shipped pedestrian rates"),
        )));
        let tokens = Tokens::parse(&format!("alice:{TOKEN}\n{OTHER_TOKEN}\n")).expect("tokens");
        let state = ApiState {
            settings: Arc::new(LiveSettings::new(settings)),
            store: Arc::new(Mutex::new(store)),
            fleet: Arc::new(Fleet::new(FleetLimits::default())),
            metrics: Arc::new(Metrics::default()),
            tokens: Arc::new(TokenSource::new(tokens)),
            now: Arc::new(|| Now {
                mono_ns: 10_000_000_000,
                wall_ns: WALL_NS,
            }),
            on_change: Arc::new(|_| {}),
            ready: Arc::new(AtomicBool::new(true)),
            reads_need_token: false,
        };
        Fixture { state, _dir: dir }
    }

    /// Makes the fleet control `vehicle_id` by handing it one perception, the only way a
    /// vehicle comes to exist.
    pub fn add_vehicle(&self, vehicle_id: &str) {
        let perception = wire::Perception {
            vehicle_id: vehicle_id.into(),
            sequence: 1,
            stamp_ns: WALL_NS,
            distance_to_stop_m: 25.0,
            speed_mps: 4.5,
            lane: 0,
            road: Some(wire::RoadGeometry {
                lanes: 4,
                lane_width_m: 3.5,
                crosswalk_width_m: 3.0,
            }),
            state_code: "CA".into(),
            pedestrians: vec![],
        }
        .encode_to_vec();
        let settings = self.state.settings.snapshot();
        let now = Now {
            mono_ns: 1_000_000_000,
            wall_ns: WALL_NS,
        };
        match self
            .state
            .fleet
            .on_perception(vehicle_id, &perception, &settings, now)
        {
            PerceptionOutcome::Applied(_) => {}
            other => panic!("the perception of {vehicle_id} was not applied: {other:?}"),
        }
    }
}
