"""The NumPy peer of `crosswalk-fleet-sim study --decision paper`, for benchmarking.

    python3 deploy/local/study_numpy.py --from STUDY_CSV --out OUT_CSV [--json]

It runs the paper's Monte Carlo study (SPEC section 4) as a researcher would write it in
NumPy: the hybrid law of SPEC section 3 with the `paper` decision profile, the
`simulation` table on the four-lane road, California's rule (yield, full roadway), the
point-mass plant and the gap-acceptance pedestrian who walks across. Every crossing is
stepped from its start, every 10 ms, and the crossings advance together as arrays: the
only Python loop is over time steps. A crossing that is over is recorded at once and
leaves the arrays at the next compaction.

STUDY_CSV is the `study.csv` the Rust study writes (`crosswalk-fleet-sim study
--decision paper --crossings N --out DIR`). Only each `paper` crossing's index, lane,
side and accepted gap are read from it: the Rust draws the gaps from a ChaCha8 stream
per crossing, and the peer takes the same draws rather than reproduce the generator.
The file gives them to 4 decimals. The ego, cruising, offers a gap that falls by 0.01 s
a step, so a crossing whose gap lies within 0.00005 s of a step's offer sees its
pedestrian step off a step later than in the Rust study, or earlier: about one
crossing in 200.
OUT_CSV has the same columns and formatting, with the peer's own outcome of each
crossing. With --json it prints the number of crossings, the seconds the simulation
took (reading and writing the files not counted), crossings per second and the number
of time steps.

The simulation table has no brake delay: the law's prediction is then the measured
state, its command history and the plant's delay line are empty, and neither appears
here. The `paper` profile never runs the `guarded` look-ahead. Perception is perfect
and always fresh, so FAIL_SAFE, the pedestrian filter and track hold never act: the
one pedestrian leaves the law's view walking away beyond the zone, not relevant.

It uses NumPy alone and runs on one thread.
"""

import argparse
import csv
import json
import os
import sys
import time

# One core, as the benchmark measures it: set before NumPy loads its thread pools.
os.environ["OMP_NUM_THREADS"] = "1"
os.environ["OPENBLAS_NUM_THREADS"] = "1"

import numpy as np  # noqa: E402

# The `simulation` table (crates/law/src/params.rs) and the four-lane road.
K_S = 2.0
V_LIMIT = 4.5
A_CMF = 2.0
TAU_MAX = 4.0
A_MAX = 9.0
A_THROTTLE = 3.0
DELTA = 5.0
V_WALK_MIN = 0.2
VEHICLE_LENGTH = 4.5
VEHICLE_WIDTH = 1.8
LANES = 4
LANE_WIDTH = 3.5
CROSSWALK_WIDTH = 3.0
ROADWAY = LANES * LANE_WIDTH
WALKING_LINE = DELTA + CROSSWALK_WIDTH / 2.0
CROSSWALK_END = DELTA + CROSSWALK_WIDTH
# California: yield, the whole roadway.
ZONE_LOW, ZONE_HIGH = 0.0, ROADWAY
# The speed below which the vehicle counts as stopped for the time advantage.
STOPPED_SPEED = 1e-3
MIN_BRAKING_DISTANCE = 0.01

# The crossing's set-up (services/fleet-sim/src/trial.rs, TrialConfig::new).
AVAILABLE_GAP = 8.0
PEDESTRIAN_SPEED = 1.2
CURB_WAIT = 1.0
DT = 0.01
MAX_STEPS = int(np.ceil(120.0 / DT))
AT_REST = 1e-6
START_DISTANCE = AVAILABLE_GAP * V_LIMIT - DELTA
TRAVEL_TO_CLEAR = START_DISTANCE + DELTA + CROSSWALK_WIDTH + VEHICLE_LENGTH

DRIVING, YIELDING, HARD_BRAKING, SPEED_UP = 0, 1, 2, 3
MODE_NAMES = ("driving", "yielding", "hard_braking", "speed_up")
WAITING, WALKING, GONE = 0, 1, 2

COLUMNS = [
    "index", "method", "lane", "side", "accepted_gap_s", "modes", "min_distance_m",
    "avg_speed_mps", "peak_accel_mps2", "collision", "legality_violations",
    "legality_violations_speed_up", "stop_distance_m", "peak_decel_mps2", "min_speed_mps",
]


class Crossings:
    """The crossings still running, one array element each."""

    def __init__(self, lane, same_side, gap):
        n = len(gap)
        self.id = np.arange(n)
        self.gap = gap
        # A pedestrian who wants the starting gap or more waits for the ego to pass, and
        # the crossing ends as the ego clears the crosswalk: she never walks in it.
        self.takes_gaps = gap < AVAILABLE_GAP
        direction = np.where(same_side, 1.0, -1.0)
        self.finish = np.where(same_side, ROADWAY + CURB_WAIT, -CURB_WAIT)
        self.direction = direction
        self.walk_vy = direction * PEDESTRIAN_SPEED
        self.walk_dy = self.walk_vy * DT
        # Along her own path from her entry curb: x_p = direction * y + path_offset, and
        # x_v, the near edge of the ego's lane.
        self.path_offset = np.where(same_side, 0.0, ROADWAY)
        lane_low = lane * LANE_WIDTH
        self.lane_edge = np.where(same_side, lane_low, ROADWAY - (lane_low + LANE_WIDTH))
        self.lane_centre = (lane + 0.5) * LANE_WIDTH

        self.d = np.full(n, START_DISTANCE)
        self.v = np.full(n, V_LIMIT)
        self.y = np.where(same_side, -CURB_WAIT, ROADWAY + CURB_WAIT)
        self.vy = np.zeros(n)
        self.dy = np.zeros(n)
        self.phase = np.full(n, WAITING, dtype=np.int8)

        self.mode = np.full(n, DRIVING, dtype=np.int8)
        # The stopping profile's d_o and v_o, once it has begun braking.
        self.braking = np.zeros(n, dtype=bool)
        self.start_distance = np.zeros(n)
        self.start_speed = np.zeros(n)

        # The modes entered, as base-4 digits, newest last, starting with DRIVING (0):
        # room for 31, where a `paper` crossing has at most three.
        self.modes = np.zeros(n, dtype=np.int64)
        self.mode_count = np.ones(n, dtype=np.int64)
        self.min_distance = np.full(n, np.inf)
        self.collision = np.zeros(n, dtype=bool)
        self.violating = np.zeros(n, dtype=bool)
        self.violations = np.zeros(n, dtype=np.int64)
        self.violations_speed_up = np.zeros(n, dtype=np.int64)
        self.peak_accel = np.zeros(n)
        self.peak_decel = np.zeros(n)
        self.min_speed = np.full(n, V_LIMIT)
        self.stop_distance = np.full(n, np.nan)
        self.done = np.zeros(n, dtype=bool)

    def keep(self, mask):
        for name, array in list(vars(self).items()):
            setattr(self, name, array[mask])


# What a crossing's outcome takes from its state as it ends.
RECORDED = (
    "modes", "mode_count", "min_distance", "peak_accel", "peak_decel", "min_speed",
    "collision", "violations", "violations_speed_up", "stop_distance",
)


def keep_braking(accel, v):
    """A stopping profile that has begun braking brakes at least at a_cmf / 2 until the
    vehicle is at rest (SPEC section 8.9)."""
    return np.where(v > 0.0, np.minimum(accel, -0.5 * A_CMF), accel)


def simulate(lane, same_side, gap):
    """Runs every crossing to its end; returns the outcomes by crossing and the steps."""
    n = len(gap)
    c = Crossings(lane, same_side, gap)
    out = {name: np.empty_like(getattr(c, name)) for name in RECORDED}
    out["avg_speed"] = np.empty(n)
    done_count = 0
    for step in range(MAX_STEPS):
        d, v, y, vy = c.d, c.v, c.y, c.vy

        # The waiting pedestrian steps off when the gap the ego offers falls to hers, or
        # when the ego stands before the crosswalk (an unbounded gap, SPEC section 8.14).
        i = np.flatnonzero(c.phase == WAITING)
        if len(i):
            ahead = d[i] + DELTA
            moving = v[i] > 0.0
            offered = np.divide(ahead, v[i], out=np.full(len(i), np.inf), where=moving)
            takes = c.takes_gaps[i] & (offered <= c.gap[i])
            i = i[takes | (~moving & (ahead > 0.0))]
            c.phase[i] = WALKING
            c.vy[i] = c.walk_vy[i]
            c.dy[i] = c.walk_dy[i]
        visible = c.phase != GONE

        # Relevance, time advantage and blocking (SPEC sections 2.4 and 3.2), on the
        # measured state, which without delay is also the predicted one. A gone
        # pedestrian stands still beyond the far curb, out of the zone: never relevant,
        # as if unseen.
        in_zone = (y >= ZONE_LOW) & (y <= ZONE_HIGH)
        relevant = in_zone | ((y < ZONE_LOW) & (vy > V_WALK_MIN)) | (
            (y > ZONE_HIGH) & (vy < -V_WALK_MIN)
        )
        speed = np.abs(vy)
        walks = (speed > V_WALK_MIN) & (v > STOPPED_SPEED)
        advantage = (c.lane_edge - (c.direction * y + c.path_offset)) / speed - d / v
        blocks = ~(walks & (advantage > TAU_MAX))

        # The transitions of the `paper` profile.
        mode = c.mode
        vv = v * v
        comfortable = d > vv / (2.0 * A_CMF)
        driving = mode == DRIVING
        decides = driving & relevant & blocks & (d > 0.0)
        leaves = ~driving & (~relevant | ((mode == SPEED_UP) & (d < 0.0)))
        changes = decides | leaves
        if changes.any():
            i = np.flatnonzero(changes)
            di = d[i]
            vvi = vv[i]
            new = np.where(
                leaves[i],
                DRIVING,
                np.where(
                    comfortable[i],
                    YIELDING,
                    np.where(di > vvi / (2.0 * A_MAX), HARD_BRAKING, SPEED_UP),
                ),
            ).astype(np.int8)
            mode[i] = new
            hard = new == HARD_BRAKING
            c.braking[i] = hard
            c.start_distance[i] = np.where(hard, np.maximum(di, MIN_BRAKING_DISTANCE), 0.0)
            c.start_speed[i] = np.where(hard, v[i], 0.0)
            c.modes[i] = c.modes[i] * 4 + new
            c.mode_count[i] += 1

        # The command of the mode it is now in (SPEC section 3.3).
        accel = np.clip(-K_S * (v - V_LIMIT), -A_CMF, A_CMF)
        yielding = mode == YIELDING
        begins = yielding & ~c.braking & ~comfortable
        if begins.any():
            c.braking[begins] = True
            c.start_distance[begins] = d[begins]
            c.start_speed[begins] = v[begins]
        i = np.flatnonzero(yielding & c.braking)
        if len(i):
            d_o, v_o = c.start_distance[i], c.start_speed[i]
            v_des = np.sqrt(np.maximum(2.0 * A_CMF * (d[i] - d_o) + v_o * v_o, 0.0))
            accel[i] = keep_braking(-A_CMF - K_S * (v[i] - v_des), v[i])
        i = np.flatnonzero(mode == HARD_BRAKING)
        if len(i):
            di, vi = d[i], v[i]
            v_des = c.start_speed[i] * np.sqrt(np.maximum(di, 0.0) / c.start_distance[i])
            feedforward = -vi * vi / (2.0 * np.maximum(di, MIN_BRAKING_DISTANCE))
            accel[i] = keep_braking(feedforward - K_S * (vi - v_des), vi)
        speeding_up = mode == SPEED_UP
        accel[speeding_up] = A_CMF
        # Never a negative command at rest; the clamp is also the plant's.
        np.maximum(accel, 0.0, out=accel, where=v <= 0.0)
        np.clip(accel, -A_MAX, A_THROTTLE, out=accel)

        # The metrics of this instant, before the plant moves.
        front = -d
        rear = front - VEHICLE_LENGTH
        dx = np.maximum(np.maximum(rear - WALKING_LINE, WALKING_LINE - front), 0.0)
        dy = np.maximum(np.abs(y - c.lane_centre) - VEHICLE_WIDTH / 2.0, 0.0)
        # hypot(dx, dy) >= max(dx, dy): only where both offsets are below the smallest
        # distance so far can the distance be.
        i = np.flatnonzero(visible & (np.maximum(dx, dy) < c.min_distance))
        if len(i):
            distance = np.hypot(dx[i], dy[i])
            c.min_distance[i] = np.minimum(c.min_distance[i], distance)
            c.collision[i] |= distance <= 0.0
        overlaps = (front > DELTA) & (rear < CROSSWALK_END)
        violating = visible & in_zone & overlaps & blocks
        begun = violating & ~c.violating
        if begun.any():
            c.violations_speed_up += begun & speeding_up
            c.violations += begun & ~speeding_up
        c.violating = violating

        # The plant: a braking vehicle that would pass 0 within the step stops at rest.
        stops = (accel < 0.0) & (v + accel * DT <= 0.0)
        d_next = d - (v * DT + 0.5 * accel * DT * DT)
        v_next = v + accel * DT
        if stops.any():
            i = np.flatnonzero(stops)
            vi, ai = v[i], accel[i]
            moving = vi > 0.0
            travelled = np.where(moving, vi * vi / (-2.0 * ai), 0.0)
            accel[i] = np.where(moving, ai, 0.0)
            d_next[i] = d[i] - travelled
            v_next[i] = 0.0
        c.d, c.v = d_next, v_next
        np.maximum(c.peak_accel, np.abs(accel), out=c.peak_accel)
        np.maximum(c.peak_decel, -accel, out=c.peak_decel)
        np.minimum(c.min_speed, v_next, out=c.min_speed)
        first_rest = (v_next <= AT_REST) & np.isnan(c.stop_distance)
        if first_rest.any():
            c.stop_distance[first_rest] = d_next[first_rest]

        # The pedestrian walks on, and is gone once beyond the far curb.
        y = y + c.dy
        arrived = (c.phase == WALKING) & ((y - c.finish) * c.direction >= 0.0)
        if arrived.any():
            y[arrived] = c.finish[arrived]
            c.phase[arrived] = GONE
            c.vy[arrived] = 0.0
            c.dy[arrived] = 0.0
        c.y = y

        duration = step * DT + DT
        cleared = -d_next - VEHICLE_LENGTH >= CROSSWALK_END
        over = (cleared | (step + 1 >= MAX_STEPS)) & ~c.done
        if over.any():
            i = np.flatnonzero(over)
            k = c.id[i]
            travelled = np.where(cleared[i], TRAVEL_TO_CLEAR, START_DISTANCE - d_next[i])
            out["avg_speed"][k] = travelled / duration
            for name in RECORDED:
                out[name][k] = getattr(c, name)[i]
            c.done[i] = True
            done_count += len(i)
            if done_count == n:
                break
            # Finished crossings are carried along until they are an eighth of the arrays.
            if 8 * np.count_nonzero(c.done) > len(c.done):
                c.keep(~c.done)
    return out, step + 1


def read_inputs(path):
    """The `paper` rows of the Rust study: index, lane, side, gap (as written)."""
    with open(path, newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["method"] == "paper"]
    if not rows:
        sys.exit(f"{path}: no crossing of method paper")
    return rows


def mode_text(code, count):
    names = []
    for _ in range(count):
        names.append(MODE_NAMES[code % 4])
        code //= 4
    return ">".join(reversed(names))


def write_outcomes(path, rows, out):
    with open(path, "w", newline="") as f:
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow(COLUMNS)
        for k, row in enumerate(rows):
            stop = out["stop_distance"][k]
            writer.writerow([
                row["index"],
                "paper",
                row["lane"],
                row["side"],
                f"{float(row['accepted_gap_s']):.4f}",
                mode_text(int(out["modes"][k]), int(out["mode_count"][k])),
                f"{out['min_distance'][k]:.4f}",
                f"{out['avg_speed'][k]:.4f}",
                f"{out['peak_accel'][k]:.4f}",
                "true" if out["collision"][k] else "false",
                int(out["violations"][k]),
                int(out["violations_speed_up"][k]),
                "" if np.isnan(stop) else f"{stop:.4f}",
                f"{out['peak_decel'][k]:.4f}",
                f"{out['min_speed'][k]:.4f}",
            ])


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--from", dest="source", required=True, help="the Rust study.csv")
    parser.add_argument("--out", required=True, help="the peer's study.csv")
    parser.add_argument("--json", action="store_true", help="print the timing as JSON")
    args = parser.parse_args()

    rows = read_inputs(args.source)
    lane = np.array([{"A": 0, "B": 1}[r["lane"]] for r in rows], dtype=float)
    same_side = np.array([r["side"] == "same" for r in rows])
    gap = np.array([float(r["accepted_gap_s"]) for r in rows])

    started = time.perf_counter()
    # The time advantage divides by the speed of a standing pedestrian, or of a vehicle
    # at rest: the inf or nan it gets there is never used.
    with np.errstate(divide="ignore", invalid="ignore"):
        out, steps = simulate(lane, same_side, gap)
    seconds = time.perf_counter() - started

    write_outcomes(args.out, rows, out)
    if args.json:
        print(json.dumps({
            "crossings": len(rows),
            "seconds": seconds,
            "crossings_per_s": len(rows) / seconds,
            "steps": steps,
        }))


if __name__ == "__main__":
    main()
