//! The controller as a ROS 2 participant: behind a real `zenohd`, a ROS 2 node played by
//! Python (`tests/python/fake_ros2_node.py`: eclipse-zenoh for the bus, rosbags for the
//! messages, both from PyPI) drives a vehicle under its namespace on rmw_zenoh's keys, and
//! a DDS topic comes through zenoh-bridge-ros2dds's keys.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use serde_json::Value;
use zenoh::Wait;

use crosswalk_ros2::{bridge, cdr, types};
use crosswalk_tests::{free_port, temp_dir, zenohd, RunningController};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// A router on a loopback port of its own, killed when dropped.
struct Router {
    child: Child,
    endpoint: String,
}

impl Router {
    fn start() -> Router {
        let endpoint = format!("tcp/127.0.0.1:{}", free_port());
        let child = Command::new(zenohd())
            .args(["--listen", &endpoint, "--no-multicast-scouting"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("zenohd starts");
        // The router accepts connections once it listens.
        let addr = endpoint.trim_start_matches("tcp/").to_owned();
        for _ in 0..200 {
            if std::net::TcpStream::connect(&addr).is_ok() {
                break;
            }
            std::thread::sleep(Duration::from_millis(25));
        }
        Router { child, endpoint }
    }
}

impl Drop for Router {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn field<'a>(value: &'a Value, path: &[&str]) -> &'a Value {
    path.iter().fold(value, |v, name| &v[*name])
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_ros_2_node_on_rmw_zenoh_drives_a_vehicle_and_sees_the_controller() {
    let router = Router::start();
    let controller = RunningController::start(&[
        "--connect",
        &router.endpoint,
        "--ros2",
        "jazzy",
        "--ros2-domain",
        "0",
        "--stale-after-ms",
        "5000",
    ])
    .await;
    let node = repo().join("tests/python/fake_ros2_node.py");
    let endpoint = router.endpoint.clone();
    let out = tokio::task::spawn_blocking(move || {
        Command::new("python3")
            .arg(node)
            .arg(endpoint)
            .arg(repo().join("proto/ros2"))
            .arg(repo().join("proto/ros2/vendor"))
            .output()
            .expect("python3 runs")
    })
    .await
    .expect("the node ran");
    assert!(
        out.status.success(),
        "the fake ROS 2 node failed (python3 with rosbags and eclipse-zenoh: deploy/local/install-test-tools.sh):\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: Value = serde_json::from_slice(&out.stdout).expect("one JSON report");

    // Every perception answered with a command on the key rosbags' hash gives, with
    // rmw_zenoh's attachment: 33 bytes, sequence numbers from 1, one GID.
    let commands = report["command"].as_array().expect("commands");
    assert!(
        commands.len() >= 25,
        "{} commands for 30 perceptions",
        commands.len()
    );
    let mut gids = std::collections::BTreeSet::new();
    for (i, c) in commands.iter().enumerate() {
        assert_eq!(c["attachment"]["len"], 33, "{c}");
        assert_eq!(c["attachment"]["seq"], i as u64 + 1, "{c}");
        gids.insert(c["attachment"]["gid"].as_str().expect("a GID").to_owned());
    }
    assert_eq!(gids.len(), 1, "one publisher, one GID: {gids:?}");
    let last = commands.last().expect("a command");
    assert_eq!(
        field(last, &["message", "mode", "value"]),
        2,
        "yielding: {last}"
    );
    assert!(field(last, &["message", "perception_sequence"]).as_u64() >= Some(25));

    // Autoware's longitudinal command: each decision's acceleration (matched by stamp),
    // defined, headed for rest while yielding.
    let longitudinal = report["longitudinal"].as_array().expect("longitudinal");
    let mut matched = 0;
    for l in longitudinal {
        let l = &l["message"];
        assert_eq!(l["is_defined_acceleration"], true, "{l}");
        assert_eq!(l["velocity"], 0.0, "headed for rest while yielding: {l}");
        let same = commands
            .iter()
            .find(|c| field(c, &["message", "header", "stamp"]) == &l["stamp"]);
        if let Some(c) = same {
            let accel = field(c, &["message", "accel_mps2"])
                .as_f64()
                .expect("a number");
            assert_eq!(
                l["acceleration"].as_f64(),
                Some(f64::from(accel as f32)),
                "{l}"
            );
            matched += 1;
        }
    }
    assert!(
        matched >= 20,
        "{matched} longitudinal commands matched a command"
    );

    // Autoware's "why it slows": one crosswalk factor while yielding, with the reason.
    let factors = report["velocity_factors"].as_array().expect("factors");
    let f = &field(factors.last().expect("one"), &["message", "factors"])[0];
    assert_eq!(f["behavior"], "crosswalk");
    assert_eq!(f["status"], 1, "APPROACHING: {f}");
    let detail = f["detail"].as_str().expect("a detail");
    assert!(
        detail.starts_with("yielding: comfortable_stop_possible; pedestrian 7"),
        "{detail}"
    );

    // Transient local: a subscriber that joined after the change learns the mode.
    let late = &report["late_mode"][0];
    assert_eq!(field(late, &["to_mode", "value"]), 2, "{report}");
    assert_eq!(
        field(late, &["reason", "cause"]),
        "comfortable_stop_possible"
    );

    // The graph: the vehicle's node, its subscription and its publishers, with the
    // hashes rosbags computes and rmw_zenoh's QoS strings.
    let tokens: Vec<&str> = report["tokens"]
        .as_array()
        .expect("tokens")
        .iter()
        .filter_map(Value::as_str)
        .collect();
    let hash = |t: &str| report["hashes"][t].as_str().expect("a hash").to_owned();
    let expect_endpoint = |kind: &str, topic: &str, ty: &str, name: &str, qos: &str| {
        let tail = format!(
            "/{kind}/%/%car_1/crosswalk_controller/%car_1%crosswalk%{topic}/{ty}/{}/{qos}",
            hash(name)
        );
        assert!(
            tokens.iter().any(|t| t.ends_with(&tail)),
            "no token ending {tail} in {tokens:#?}"
        );
    };
    assert!(
        tokens
            .iter()
            .any(|t| t.ends_with("/NN/%/%car_1/crosswalk_controller")),
        "{tokens:#?}"
    );
    expect_endpoint(
        "MS",
        "perception",
        "crosswalk_msgs::msg::dds_::Perception_",
        "crosswalk_msgs/msg/Perception",
        "::,1:,:,:,,",
    );
    expect_endpoint(
        "MP",
        "command",
        "crosswalk_msgs::msg::dds_::AccelerationCommand_",
        "crosswalk_msgs/msg/AccelerationCommand",
        "2::,1:,:,:,,",
    );
    expect_endpoint(
        "MP",
        "mode",
        "crosswalk_msgs::msg::dds_::ModeChange_",
        "crosswalk_msgs/msg/ModeChange",
        ":1:,1:,:,:,,",
    );
    expect_endpoint(
        "MP",
        "longitudinal",
        "autoware_control_msgs::msg::dds_::Longitudinal_",
        "autoware_control_msgs/msg/Longitudinal",
        "2::,1:,:,:,,",
    );
    expect_endpoint(
        "MP",
        "velocity_factors",
        "autoware_adapi_v1_msgs::msg::dds_::VelocityFactorArray_",
        "autoware_adapi_v1_msgs/msg/VelocityFactorArray",
        "::,1:,:,:,,",
    );

    // Bad input is counted by cause and creates no vehicle.
    let metrics = &controller.controller.metrics;
    for (label, vehicle) in [
        ("ros2_attachment", "car_noatt"),
        ("ros2_type_hash", "car_hash"),
        ("ros2_cdr", "car_cdr"),
        ("ros2_namespace", &"c".repeat(129)),
    ] {
        assert_eq!(metrics.rejections(label), 1, "{label}");
        let now = controller.controller.clock.now();
        assert!(
            controller.controller.fleet.status(vehicle, now).is_none(),
            "{vehicle}"
        );
    }

    // Shut down, the controller leaves the graph.
    let observer = crosswalk_tests::peer(&[&router.endpoint]).await;
    controller.stop().await;
    tokio::time::sleep(Duration::from_millis(300)).await;
    let replies = observer
        .liveliness()
        .get("@ros2_lv/0/**")
        .timeout(Duration::from_secs(2))
        .await
        .expect("a liveliness query");
    let mut left = Vec::new();
    while let Ok(reply) = replies.recv_async().await {
        if let Ok(sample) = reply.result() {
            left.push(sample.key_expr().to_string());
        }
    }
    assert!(left.is_empty(), "tokens after shutdown: {left:#?}");
    observer.close().await.ok();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_bridged_dds_topic_drives_a_vehicle_on_plain_keys() {
    let controller = RunningController::start_on(
        &format!("tcp/127.0.0.1:{}", free_port()),
        &temp_dir("ros2-bridge"),
        &[
            "--ros2-bridge-namespace",
            "/robot_a",
            "--stale-after-ms",
            "300",
        ],
    )
    .await;
    let bridge = crosswalk_tests::peer(&[&controller.endpoint]).await;
    let command_key = bridge::topic_key("/robot_a", "/car_2/crosswalk/command");
    assert_eq!(command_key, "robot_a/car_2/crosswalk/command");
    let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel();
    let _sub = bridge
        .declare_subscriber(command_key)
        .callback(move |s: zenoh::sample::Sample| {
            let _ = tx.send((s.attachment().is_some(), s.payload().to_bytes().to_vec()));
        })
        .await
        .expect("subscribe");
    tokio::time::sleep(Duration::from_millis(200)).await;
    let perception = types::Perception {
        header: types::Header {
            stamp: types::Time::from_ns(1_767_225_600_000_000_000),
            frame_id: "base_link".to_owned(),
        },
        sequence: 1,
        distance_to_stop_m: 20.0,
        speed_mps: 4.5,
        lane: 0,
        road: types::RoadGeometry {
            lanes: 4,
            lane_width_m: 3.5,
            crosswalk_width_m: 3.0,
        },
        state_code: "CA".to_owned(),
        pedestrians: vec![],
    };
    bridge
        .put(
            bridge::topic_key("/robot_a", "/car_2/crosswalk/perception"),
            cdr::encode(&perception).expect("CDR"),
        )
        .wait()
        .expect("put");
    let (attached, payload) = tokio::time::timeout(Duration::from_secs(5), rx.recv())
        .await
        .expect("a command within 5 s")
        .expect("a command");
    assert!(!attached, "no attachment behind the bridge");
    let command: types::AccelerationCommand = cdr::decode(&payload).expect("CDR command");
    assert_eq!(command.perception_sequence, 1);
    assert_eq!(command.mode.value, types::Mode::DRIVING);
    // Silent past the stale timeout, the vehicle is put in FAIL_SAFE by the watchdog, and
    // told so on the topic its perception came from.
    let fail_safe = tokio::time::timeout(Duration::from_secs(5), async {
        while let Some((_, payload)) = rx.recv().await {
            let command: types::AccelerationCommand = cdr::decode(&payload).expect("CDR");
            if command.mode.value == types::Mode::FAIL_SAFE {
                return Some(command);
            }
        }
        None
    })
    .await
    .expect("FAIL_SAFE within 5 s")
    .expect("a FAIL_SAFE command");
    assert!(fail_safe.accel_mps2 <= 0.0, "{fail_safe:?}");
    bridge.close().await.ok();
    controller.stop().await;
}
