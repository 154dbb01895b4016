"""Compares the Rust study's crossings with the NumPy peer's, crossing by crossing.

    python3 deploy/local/study_numpy_compare.py RUST_CSV NUMPY_CSV [--json]

Both files are per-crossing tables of `crosswalk-fleet-sim study` (the peer,
deploy/local/study_numpy.py, writes the same columns). Crossings are matched by method
and index; one missing from either file counts as a disagreement on every column. For
the modes, the collision flag and the legality violation counts it reports the share of
crossings that agree exactly; for each float column the share within 0.01 and the
largest difference (`stop_distance_m` is empty for a vehicle that never came to rest:
both empty agree; one empty does not, and is counted apart). Exits 1 if fewer than
99 % of the crossings agree on their modes or on their collision flag.
"""

import argparse
import csv
import json
import sys

EXACT = ["modes", "collision", "legality_violations", "legality_violations_speed_up"]
FLOATS = [
    "min_distance_m", "avg_speed_mps", "peak_accel_mps2", "stop_distance_m",
    "peak_decel_mps2", "min_speed_mps",
]
TOLERANCE = 0.01
# The tables print 4 decimals: a difference of 0.0100 as printed is within the tolerance.
SLACK = 1e-9
REQUIRED_SHARE = 0.99


def read(path):
    with open(path, newline="") as f:
        return {(r["method"], int(r["index"])): r for r in csv.DictReader(f)}


def difference(a, b):
    """|a - b|; None where only one of them is empty."""
    if a == "" and b == "":
        return 0.0
    if a == "" or b == "":
        return None
    return abs(float(a) - float(b))


def compare(rust, peer):
    keys = sorted(rust.keys() | peer.keys())
    both = [k for k in keys if k in rust and k in peer]
    total = len(keys)
    report = {"crossings": total, "in_both": len(both), "exact": {}, "within_0_01": {}}
    for column in EXACT:
        agree = sum(rust[k][column] == peer[k][column] for k in both)
        report["exact"][column] = {"agree": agree, "share": agree / total}
    for column in FLOATS:
        diffs = [difference(rust[k][column], peer[k][column]) for k in both]
        numbers = [d for d in diffs if d is not None]
        within = sum(d <= TOLERANCE + SLACK for d in numbers)
        report["within_0_01"][column] = {
            "agree": within,
            "share": within / total,
            "max_difference": max(numbers, default=0.0),
            "one_empty": len(diffs) - len(numbers),
        }
    identical = sum(all(rust[k][c] == peer[k][c] for c in EXACT + FLOATS) for k in both)
    report["identical_rows"] = {"agree": identical, "share": identical / total}
    report["passed"] = all(
        report["exact"][c]["share"] >= REQUIRED_SHARE for c in ("modes", "collision")
    )
    return report


def print_table(report):
    print(f"{report['crossings']} crossings, {report['in_both']} in both files")
    print(f"{'column':<30} {'agree':>7} {'share':>8} {'max diff':>10}")
    for column, row in report["exact"].items():
        print(f"{column:<30} {row['agree']:>7} {100 * row['share']:>7.2f}% {'exact':>10}")
    for column, row in report["within_0_01"].items():
        empty = f"  ({row['one_empty']} empty in one file only)" if row["one_empty"] else ""
        print(
            f"{column + ' (0.01)':<30} {row['agree']:>7} {100 * row['share']:>7.2f}%"
            f" {row['max_difference']:>10.4f}{empty}"
        )
    row = report["identical_rows"]
    print(f"{'every column identical':<30} {row['agree']:>7} {100 * row['share']:>7.2f}%")
    print("passed" if report["passed"] else "FAILED: modes or collision agree on under 99 %")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("rust_csv")
    parser.add_argument("numpy_csv")
    parser.add_argument("--json", action="store_true", help="print the report as JSON")
    args = parser.parse_args()
    report = compare(read(args.rust_csv), read(args.numpy_csv))
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print_table(report)
    sys.exit(0 if report["passed"] else 1)


if __name__ == "__main__":
    main()
