"""Zenoh alone: what declaring one more publisher costs as a session holds more of them.

    python3 deploy/local/zenoh_declare_scaling.py [--keys N] [--remote] [--nested] [--json]

A minimal reproduction, with no crosswalk code, of why a fleet on its own keys joins
in a time that grows with the square of the fleet (docs/performance.md): it opens a
Zenoh peer session on loopback (and with --remote a second one, which subscribes to
`demo/vehicle/*/perception` as a controller does) and declares N publishers on
`demo/vehicle/<id>/perception`, the layout integrators publish on, timing each
thousand. A thousand declarations cost about the same whatever came before if a
declaration's cost is constant; they cost more and more if each declaration is matched
against every key already declared, as the routing tables' `Resource::get_matches`
does (zenoh 1.10's `net/routing/dispatcher/resource.rs`: at `vehicle/` it visits every
child, every vehicle id, to find the few that could intersect the new key).
--nested declares the same number of keys a hundred to a level
(`demo/vehicle/<id / 100>/<id>/perception`) as the control: what it saves is the
visit of every sibling; what still grows with the keys declared is another term.

It needs the eclipse-zenoh package (tests/python/requirements.txt). Multicast scouting
is off; the sessions talk only over 127.0.0.1.
"""

import argparse
import importlib.metadata
import json
import socket
import time

import zenoh


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def config(**endpoints):
    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    for kind, endpoint in endpoints.items():
        c.insert_json5(f"{kind}/endpoints", json.dumps([endpoint]))
    return c


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--keys", type=int, default=5000, help="publishers to declare (a multiple of 1000)")
    parser.add_argument("--remote", action="store_true", help="a second session subscribes to the keys")
    parser.add_argument("--nested", action="store_true", help="ids a hundred to a level, the control")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    if args.keys < 1000 or args.keys % 1000:
        parser.error("--keys must be a positive multiple of 1000")

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = zenoh.open(config(listen=endpoint))
    remote = subscriber = None
    if args.remote:
        remote = zenoh.open(config(connect=endpoint))
        pattern = "demo/vehicle/*/*/perception" if args.nested else "demo/vehicle/*/perception"
        subscriber = remote.declare_subscriber(pattern, lambda sample: None)
        # The subscription reaches the first session before the declarations start.
        time.sleep(0.5)

    publishers = []
    per_thousand_ms = []
    started = last = time.perf_counter()
    for i in range(args.keys):
        key = f"demo/vehicle/g{i // 100}/v{i}/perception" if args.nested else f"demo/vehicle/v{i}/perception"
        publishers.append(session.declare_publisher(key))
        if (i + 1) % 1000 == 0:
            now = time.perf_counter()
            per_thousand_ms.append(1000 * (now - last))
            last = now
    total_s = time.perf_counter() - started

    report = {
        "eclipse_zenoh": importlib.metadata.version("eclipse-zenoh"),
        "keys": args.keys,
        "remote_subscriber": args.remote,
        "nested": args.nested,
        "per_thousand_ms": [round(ms, 1) for ms in per_thousand_ms],
        "total_s": round(total_s, 3),
    }
    if args.json:
        print(json.dumps(report))
    else:
        for k, ms in enumerate(per_thousand_ms, start=1):
            print(f"publishers {1000 * (k - 1) + 1:>6} to {1000 * k:>6}: {ms:7.0f} ms")
        print(f"{args.keys} publishers in {total_s:.2f} s")
    for publisher in publishers:
        publisher.undeclare()
    if subscriber is not None:
        subscriber.undeclare()
        remote.close()
    session.close()


if __name__ == "__main__":
    main()
