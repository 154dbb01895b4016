//! Helpers for the behaviour tests in `tests/tests/`: a controller started in-process on
//! an explicit loopback endpoint, and a test peer that talks to it, with multicast
//! scouting off so parallel tests never see each other.

use std::time::Duration;

use clap::Parser;
use crosswalk_controller::bus::Controller;
use crosswalk_controller::config::{ServeArgs, ServiceConfig};
use crosswalk_law::ControllerParams;
use crosswalk_proto::{self as wire, Message};
use tokio::sync::{mpsc, oneshot};
use tokio::task::JoinHandle;
use zenoh::sample::Sample;
use zenoh::{Config, Session};

/// The zenohd version the workspace's zenoh speaks.
pub const ZENOHD_VERSION: &str = "1.10.2";

/// `zenohd` at [`ZENOHD_VERSION`]: `$ZENOHD`, the PATH, or cargo's bin folder
/// (`deploy/local/install-zenohd.sh` puts it there).
pub fn zenohd() -> std::path::PathBuf {
    let mut candidates: Vec<std::path::PathBuf> = Vec::new();
    if let Some(path) = std::env::var_os("ZENOHD") {
        candidates.push(path.into());
    }
    if let Some(paths) = std::env::var_os("PATH") {
        candidates.extend(std::env::split_paths(&paths).map(|p| p.join("zenohd")));
    }
    if let Some(home) = std::env::var_os("HOME") {
        candidates.push(std::path::PathBuf::from(home).join(".cargo/bin/zenohd"));
    }
    for candidate in candidates {
        let Ok(out) = std::process::Command::new(&candidate)
            .arg("--version")
            .output()
        else {
            continue;
        };
        if String::from_utf8_lossy(&out.stdout).contains(&format!("zenohd v{ZENOHD_VERSION}")) {
            return candidate;
        }
    }
    panic!(
        "no zenohd {ZENOHD_VERSION} found ($ZENOHD, PATH, ~/.cargo/bin): run deploy/local/install-zenohd.sh"
    );
}

/// A free TCP port on 127.0.0.1 (the OS picks it; the listener is closed again).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .unwrap_or_else(|e| panic!("no free port: {e}"))
}

#[derive(Parser)]
struct Flags {
    #[command(flatten)]
    serve: ServeArgs,
}

/// A service configuration listening on `endpoint`, from command-line style flags.
pub fn service_config(endpoint: &str, extra: &[&str]) -> ServiceConfig {
    let mut args = vec![
        "controller",
        "--listen",
        endpoint,
        "--no-multicast-scouting",
    ];
    args.extend_from_slice(extra);
    Flags::try_parse_from(args)
        .unwrap_or_else(|e| panic!("flags: {e}"))
        .serve
        .validate()
        .unwrap_or_else(|e| panic!("config: {e}"))
}

/// A workspace binary: `cargo test --workspace` builds the services' binaries beside
/// the test executables' `deps/` folder.
pub fn workspace_bin(name: &str) -> std::path::PathBuf {
    let dir = match std::env::var_os("CROSSWALK_BIN_DIR") {
        Some(dir) => std::path::PathBuf::from(dir),
        None => std::env::current_exe()
            .ok()
            .and_then(|exe| Some(exe.parent()?.parent()?.to_path_buf()))
            .unwrap_or_else(|| panic!("cannot locate the target directory")),
    };
    let path = dir.join(name);
    assert!(
        path.is_file(),
        "{} is missing: run `cargo test --workspace` (it builds the service binaries) or set CROSSWALK_BIN_DIR",
        path.display()
    );
    path
}

/// A fresh, empty directory under the system's temp dir.
pub fn temp_dir(tag: &str) -> std::path::PathBuf {
    use std::sync::atomic::{AtomicU64, Ordering};
    static NEXT: AtomicU64 = AtomicU64::new(0);
    let dir = std::env::temp_dir().join(format!(
        "crosswalk-test-{tag}-{}-{}",
        std::process::id(),
        NEXT.fetch_add(1, Ordering::Relaxed)
    ));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// A controller running in this process, with its HTTP API on 127.0.0.1.
pub struct RunningController {
    pub controller: Controller,
    pub endpoint: String,
    pub http: std::net::SocketAddr,
    pub data_dir: std::path::PathBuf,
    stop: Option<oneshot::Sender<()>>,
    task: Option<JoinHandle<()>>,
}

/// The API token the test controllers accept.
pub const TOKEN: &str = "test-operator-token-0123456789";

impl RunningController {
    /// Starts a controller listening on a fresh loopback port, with a fresh data dir.
    pub async fn start(extra: &[&str]) -> RunningController {
        let endpoint = format!("tcp/127.0.0.1:{}", free_port());
        RunningController::start_on(&endpoint, &temp_dir("controller"), extra).await
    }

    pub async fn start_on(
        endpoint: &str,
        data_dir: &std::path::Path,
        extra: &[&str],
    ) -> RunningController {
        RunningController::start_serving(endpoint, data_dir, extra, "127.0.0.1:0").await
    }

    /// [`RunningController::start_on`] with the HTTP API on `http` (an address with port
    /// 0 picks a free port), for a client that is not on loopback.
    pub async fn start_serving(
        endpoint: &str,
        data_dir: &std::path::Path,
        extra: &[&str],
        http: &str,
    ) -> RunningController {
        let dir = data_dir.to_string_lossy().into_owned();
        let token = format!("ops:{TOKEN}");
        let mut args = vec!["--data-dir", dir.as_str(), "--api-tokens", token.as_str()];
        args.extend_from_slice(extra);
        let config = service_config(endpoint, &args);
        let instance = crosswalk_controller::service::open(&config, ControllerParams::default())
            .unwrap_or_else(|e| panic!("open: {e}"));
        let controller = instance.controller.clone();
        let listener = tokio::net::TcpListener::bind(http)
            .await
            .unwrap_or_else(|e| panic!("bind: {e}"));
        let http = listener.local_addr().unwrap_or_else(|e| panic!("{e}"));
        let ready = std::sync::Arc::clone(&instance.ready);
        let (stop, stopped) = oneshot::channel::<()>();
        let task = tokio::spawn(async move {
            let shutdown = async move {
                let _ = stopped.await;
            };
            if let Err(err) =
                crosswalk_controller::service::run(config, instance, Some(listener), shutdown).await
            {
                panic!("controller failed: {err}");
            }
        });
        for _ in 0..500 {
            if ready.load(std::sync::atomic::Ordering::SeqCst) {
                break;
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        RunningController {
            controller,
            endpoint: endpoint.to_owned(),
            http,
            data_dir: data_dir.to_owned(),
            stop: Some(stop),
            task: Some(task),
        }
    }

    /// Stops the controller and waits until its session is closed.
    pub async fn stop(mut self) {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
        if let Some(task) = self.task.take() {
            let _ = task.await;
        }
    }
}

/// A peer session connected to `endpoints`, listening nowhere, no scouting.
pub async fn peer(endpoints: &[&str]) -> Session {
    let mut config = Config::default();
    let list: Vec<String> = endpoints.iter().map(|e| format!("{e:?}")).collect();
    let set = |config: &mut Config, key: &str, value: &str| {
        config
            .insert_json5(key, value)
            .unwrap_or_else(|e| panic!("{key}: {e}"));
    };
    set(&mut config, "mode", r#""peer""#);
    set(
        &mut config,
        "connect/endpoints",
        &format!("[{}]", list.join(",")),
    );
    set(&mut config, "listen/endpoints", "[]");
    set(&mut config, "scouting/multicast/enabled", "false");
    let session = zenoh::open(config)
        .await
        .unwrap_or_else(|e| panic!("open: {e}"));
    // Wait until connected to every endpoint's peer.
    for _ in 0..250 {
        if session.info().peers_zid().await.count() >= endpoints.len() {
            break;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    session
}

/// Subscribes to `key` and forwards each sample's key and payload.
pub async fn listen(
    session: &Session,
    key: &str,
) -> (
    zenoh::pubsub::Subscriber<()>,
    mpsc::UnboundedReceiver<(String, Vec<u8>)>,
) {
    let (tx, rx) = mpsc::unbounded_channel();
    let subscriber = session
        .declare_subscriber(key.to_owned())
        .callback(move |sample: Sample| {
            let _ = tx.send((
                sample.key_expr().as_str().to_owned(),
                sample.payload().to_bytes().into_owned(),
            ));
        })
        .await
        .unwrap_or_else(|e| panic!("subscribe {key}: {e}"));
    (subscriber, rx)
}

/// Receives until `pick` returns something, or panics after `within`.
pub async fn next_matching<T>(
    rx: &mut mpsc::UnboundedReceiver<(String, Vec<u8>)>,
    within: Duration,
    mut pick: impl FnMut(&str, &[u8]) -> Option<T>,
) -> T {
    let deadline = tokio::time::Instant::now() + within;
    loop {
        match tokio::time::timeout_at(deadline, rx.recv()).await {
            Ok(Some((key, payload))) => {
                if let Some(found) = pick(&key, &payload) {
                    return found;
                }
            }
            Ok(None) => panic!("channel closed"),
            Err(_) => panic!("nothing matching within {within:?}"),
        }
    }
}

/// A perception on the paper's four-lane road, California, ego in lane 0.
pub fn perception(
    vehicle: &str,
    sequence: u64,
    d: f64,
    v: f64,
    pedestrians: &[(f64, f64)],
) -> wire::Perception {
    wire::Perception {
        vehicle_id: vehicle.into(),
        sequence,
        stamp_ns: sequence * 20_000_000,
        distance_to_stop_m: d,
        speed_mps: v,
        lane: 0,
        road: Some(wire::RoadGeometry {
            lanes: 4,
            lane_width_m: 3.5,
            crosswalk_width_m: 3.0,
        }),
        state_code: "CA".into(),
        pedestrians: pedestrians
            .iter()
            .enumerate()
            .map(|(i, &(y, vy))| wire::PedestrianTrack {
                id: i as u64 + 1,
                lateral_position_m: y,
                lateral_velocity_mps: vy,
            })
            .collect(),
    }
}

/// Publishes a perception for `vehicle` under the default prefix.
pub async fn send(session: &Session, perception: &wire::Perception) {
    let key = format!("crosswalk/v1/vehicle/{}/perception", perception.vehicle_id);
    session
        .put(key, perception.encode_to_vec())
        .await
        .unwrap_or_else(|e| panic!("put: {e}"));
}

pub async fn send_raw(session: &Session, vehicle: &str, payload: Vec<u8>) {
    session
        .put(
            format!("crosswalk/v1/vehicle/{vehicle}/perception"),
            payload,
        )
        .await
        .unwrap_or_else(|e| panic!("put: {e}"));
}

pub fn decode_command(payload: &[u8]) -> wire::AccelerationCommand {
    wire::AccelerationCommand::decode(payload).unwrap_or_else(|e| panic!("command: {e}"))
}
