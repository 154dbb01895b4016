"""A ROS 2 node as rmw_zenoh would be, without ROS 2: eclipse-zenoh for the bus, rosbags
for the messages. Called by tests/tests/suite/ros2.rs with a router's endpoint and the
repository's message directories; prints one JSON object with what it saw.

It connects in client mode (as a node behind rmw_zenohd does), publishes a vehicle's
perceptions under its namespace with rmw_zenoh's attachment, listens to the
controller's answers on the keys rosbags' type hashes give, joins the mode topic late
(transient local), reads the ROS 2 graph's liveliness tokens, and sends the kinds of bad
input the controller must count and drop.
"""

import json
import sys
import threading
import time
from pathlib import Path

import zenoh
from zenoh.ext import HistoryConfig, Int64, declare_advanced_subscriber, z_deserialize, z_serialize
from rosbags.typesys import Stores, get_typestore, get_types_from_msg

DOMAIN = 0
VEHICLE = "car_1"
RATE_HZ = 20
PERCEPTIONS = 30


def typestore(roots):
    store = get_typestore(Stores.EMPTY)
    types = {}
    for root in roots:
        for path in sorted(Path(root).glob("*/msg/*.msg")):
            types.update(get_types_from_msg(path.read_text(), f"{path.parent.parent.name}/msg/{path.stem}"))
    store.register(types)
    return store


def dds_name(typename):
    pkg, _, name = typename.split("/")
    return f"{pkg}::msg::dds_::{name}_"


def main():
    endpoint, roots = sys.argv[1], sys.argv[2:]
    store = typestore(roots)
    T = store.types
    hashes = {t: store.hash_rihs01(t) for t in [
        "crosswalk_msgs/msg/Perception",
        "crosswalk_msgs/msg/AccelerationCommand",
        "crosswalk_msgs/msg/ModeChange",
        "autoware_control_msgs/msg/Longitudinal",
        "autoware_adapi_v1_msgs/msg/VelocityFactorArray",
    ]}

    def key(namespace, topic, typename, hash_=None):
        return f"{DOMAIN}/{namespace}/{topic}/{dds_name(typename)}/{hash_ or hashes[typename]}"

    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)
    seen = {"command": [], "longitudinal": [], "velocity_factors": []}
    lock = threading.Lock()

    def listener(name, typename):
        def on_sample(sample):
            attachment = sample.attachment.to_bytes() if sample.attachment is not None else b""
            decoded = store.deserialize_cdr(sample.payload.to_bytes(), typename)
            try:
                seq, stamp, gid = z_deserialize(tuple[Int64, Int64, bytes], sample.attachment)
                att = {"len": len(attachment), "seq": int(seq), "stamp_ns": int(stamp), "gid": gid.hex()}
            except Exception as err:  # noqa: BLE001 - reported, and the test fails on it
                att = {"len": len(attachment), "error": str(err)}
            with lock:
                seen[name].append({"key": str(sample.key_expr), "attachment": att, "message": as_json(decoded)})
        return on_sample

    subscribers = [
        session.declare_subscriber(key(VEHICLE, "crosswalk/command", "crosswalk_msgs/msg/AccelerationCommand"),
                                   listener("command", "crosswalk_msgs/msg/AccelerationCommand")),
        session.declare_subscriber(key(VEHICLE, "crosswalk/longitudinal", "autoware_control_msgs/msg/Longitudinal"),
                                   listener("longitudinal", "autoware_control_msgs/msg/Longitudinal")),
        session.declare_subscriber(
            key(VEHICLE, "crosswalk/velocity_factors", "autoware_adapi_v1_msgs/msg/VelocityFactorArray"),
            listener("velocity_factors", "autoware_adapi_v1_msgs/msg/VelocityFactorArray")),
    ]
    time.sleep(0.5)

    def perception(sequence, distance):
        now = time.time_ns()
        message = T["crosswalk_msgs/msg/Perception"](
            header=T["std_msgs/msg/Header"](
                stamp=T["builtin_interfaces/msg/Time"](sec=now // 10**9, nanosec=now % 10**9), frame_id="base_link"),
            sequence=sequence,
            distance_to_stop_m=distance,
            speed_mps=4.5,
            lane=0,
            road=T["crosswalk_msgs/msg/RoadGeometry"](lanes=4, lane_width_m=3.5, crosswalk_width_m=3.0),
            state_code="CA",
            pedestrians=[T["crosswalk_msgs/msg/PedestrianTrack"](id=7, lateral_position_m=-1.0,
                                                                 lateral_velocity_mps=1.2)],
        )
        return bytes(store.serialize_cdr(message, "crosswalk_msgs/msg/Perception")), now

    gid = bytes(range(16))
    perception_key = key(VEHICLE, "crosswalk/perception", "crosswalk_msgs/msg/Perception")
    for sequence in range(1, PERCEPTIONS + 1):
        payload, now = perception(sequence, 30.0 - 0.2 * sequence)
        attachment = z_serialize((Int64(sequence), Int64(now), gid))
        session.put(perception_key, payload, attachment=attachment)
        time.sleep(1.0 / RATE_HZ)

    # Bad input: each vehicle's perception must be counted and dropped, never stepped.
    payload, now = perception(1, 25.0)
    session.put(key("car_noatt", "crosswalk/perception", "crosswalk_msgs/msg/Perception"), payload)
    session.put(key("car_hash", "crosswalk/perception", "crosswalk_msgs/msg/Perception", "RIHS01_" + "0" * 64),
                payload, attachment=z_serialize((Int64(1), Int64(now), gid)))
    session.put(key("car_cdr", "crosswalk/perception", "crosswalk_msgs/msg/Perception"),
                b"\x00\x01\x00\x00\x07", attachment=z_serialize((Int64(1), Int64(now), gid)))
    session.put(key("c" * 129, "crosswalk/perception", "crosswalk_msgs/msg/Perception"),
                payload, attachment=z_serialize((Int64(1), Int64(now), gid)))
    time.sleep(0.5)

    # Transient local: a subscriber that joins now still learns the current mode.
    late = []
    mode_sub = declare_advanced_subscriber(
        session, key(VEHICLE, "crosswalk/mode", "crosswalk_msgs/msg/ModeChange"),
        lambda s: late.append(as_json(store.deserialize_cdr(s.payload.to_bytes(), "crosswalk_msgs/msg/ModeChange"))),
        history=HistoryConfig(detect_late_publishers=True))
    deadline = time.time() + 5.0
    while not late and time.time() < deadline:
        time.sleep(0.05)

    tokens = sorted(str(reply.ok.key_expr) for reply in session.liveliness().get(f"@ros2_lv/{DOMAIN}/**",
                                                                                 timeout=2.0) if reply.ok)
    with lock:
        report = {"hashes": hashes, "tokens": tokens, "late_mode": late, **seen}
    print(json.dumps(report))
    mode_sub.undeclare()
    for s in subscribers:
        s.undeclare()
    session.close()


def as_json(message):
    """A rosbags message as plain JSON values."""
    if hasattr(message, "__dataclass_fields__"):
        return {name: as_json(getattr(message, name)) for name in message.__dataclass_fields__}
    if isinstance(message, (list, tuple)):
        return [as_json(m) for m in message]
    if hasattr(message, "tolist"):
        return message.tolist()
    if isinstance(message, float) and message != message:
        return "NaN"
    if isinstance(message, float) and message in (float("inf"), float("-inf")):
        return str(message)
    return message


if __name__ == "__main__":
    main()
