"""A vehicle in Python: perception out at 50 Hz, commands in, the command contract kept.

    protoc --python_out=. -I proto proto/crosswalk/v1/*.proto
    python3 docs/examples/python_client.py tcp/127.0.0.1:7447

Half a second in, it stops listening, as a vehicle whose link has died: it applies the
command it holds until `valid_until_ns`, then that command's fallback (docs/spec.md,
section 5.5), then its own brake.
"""
import sys, threading, time
import zenoh
from crosswalk.v1 import command_pb2, perception_pb2

A_CMF = 2.0  # the controller's comfort_accel_mps2, for the vehicle's own brake


class Follower:
    """The vehicle's side of the contract, as crosswalk_law::CommandFollower."""

    def __init__(self, legacy_hold_ns=200_000_000):
        self.lock, self.legacy_hold_ns = threading.Lock(), legacy_hold_ns
        self.held, self.valid_until, self.fallback_until = None, 0, 0

    def receive(self, cmd, now_ns):
        valid_until = cmd.valid_until_ns or now_ns + self.legacy_hold_ns
        with self.lock:
            if self.held is not None:
                restarted = self.valid_until <= now_ns < valid_until
                if cmd.sequence == self.held.sequence or (
                        cmd.sequence < self.held.sequence and not restarted):
                    return  # a duplicate, or older than the command held
            fallback = cmd.valid_until_ns and cmd.HasField("fallback") and cmd.fallback.kind
            self.held, self.valid_until = cmd, valid_until
            self.fallback_until = cmd.fallback.until_ns if fallback else valid_until

    def apply(self, now_ns, d, v):
        with self.lock:
            if self.held is not None and now_ns < self.valid_until:
                return "command", self.held.accel_mps2
            if self.held is not None and now_ns < self.fallback_until:
                return "fallback", self.held.fallback.accel_mps2
        if v <= 0.0:
            return "own brake", 0.0
        return "own brake", -max(v * v / (2 * d) if d > 0 else 0.0, A_CMF)


conf = zenoh.Config()
conf.insert_json5("connect/endpoints", f'["{sys.argv[1]}"]')
conf.insert_json5("scouting/multicast/enabled", "false")
follower, d, v = Follower(), 20.0, 4.5
with zenoh.open(conf) as session:
    def on_command(sample):
        cmd = command_pb2.AccelerationCommand()
        cmd.ParseFromString(sample.payload.to_bytes())
        follower.receive(cmd, time.time_ns())

    commands = session.declare_subscriber("crosswalk/v1/vehicle/car-1/command", on_command)
    for step in range(60):  # 1.2 s at 50 Hz
        p = perception_pb2.Perception(vehicle_id="car-1", sequence=step + 1,
                                      stamp_ns=time.time_ns(), distance_to_stop_m=d,
                                      speed_mps=v, lane=0, state_code="CA")
        p.road.lanes, p.road.lane_width_m, p.road.crosswalk_width_m = 4, 3.5, 3.0
        p.pedestrians.add(id=7, lateral_position_m=-1.0, lateral_velocity_mps=1.2)
        session.put("crosswalk/v1/vehicle/car-1/perception", p.SerializeToString())
        time.sleep(0.02)
        if step == 25:
            commands.undeclare()  # the link dies
        source, a = follower.apply(time.time_ns(), d, v)
        print(f"{(step + 1) * 20:5d} ms  {source:9s} {a:+.2f} m/s^2  d {d:5.2f} m  v {v:4.2f} m/s")
        v_next = max(v + a * 0.02, 0.0)
        d -= (v + v_next) / 2 * 0.02
        v = v_next
# Yielding to the pedestrian about to cross, 20 m away, the car holds its speed
# ("command +0.00": braking at a_cmf would stop it short). About 200 ms after the link
# dies, "fallback -0.6": the deceleration that stops it at the stopping point.
