"""The router's access control seen from outside, for deploy/local/containers.sh.

    python3 deploy/local/acl_probe.py ENDPOINT SECRETS_DIR

A client without credentials must be refused. The simulator's identity (a gateway)
then puts 20 commands on a vehicle's key, which only a controller may put, and 20
perceptions, which it may: the monitor must hear none of the first and all of the
second. The commands are told apart by their payload, since the vehicle's shard may
answer the perceptions with commands of its own. Prints the counts as JSON.
"""

import json
import sys
import threading
import time

import zenoh


def session(endpoint, secrets, user):
    config = {
        "mode": "client",
        "connect": {"endpoints": [endpoint], "timeout_ms": 5000, "exit_on_failure": True},
        "scouting": {"multicast": {"enabled": False}},
    }
    if user:
        with open(f"{secrets}/zenoh-{user}-password") as f:
            password = f.read().strip()
        config["transport"] = {"auth": {"usrpwd": {"user": user, "password": password}}}
    return zenoh.open(zenoh.Config.from_json5(json.dumps(config)))


def main():
    endpoint, secrets = sys.argv[1:]
    try:
        session(endpoint, secrets, None).close()
        anonymous_refused = False
    except zenoh.ZError:
        anonymous_refused = True
    monitor = session(endpoint, secrets, "monitor")
    rogue = session(endpoint, secrets, "simulator")
    probe = "crosswalk/v1/vehicle/a-acl-probe"
    heard = {"command": 0, "perception": 0}
    lock = threading.Lock()

    def counter(kind):
        def count(sample):
            if kind == "command" and sample.payload.to_bytes() != b"rogue":
                return
            with lock:
                heard[kind] += 1

        return count

    subscribers = [monitor.declare_subscriber(f"{probe}/{kind}", counter(kind)) for kind in heard]
    time.sleep(1.0)
    sent = 20
    for _ in range(sent):
        rogue.put(f"{probe}/command", b"rogue")
        rogue.put(f"{probe}/perception", b"probe")
        time.sleep(0.01)
    time.sleep(1.0)
    for subscriber in subscribers:
        subscriber.undeclare()
    rogue.close()
    monitor.close()
    print(
        json.dumps(
            {
                "anonymous_refused": anonymous_refused,
                "rogue_commands_heard": heard["command"],
                "perceptions_heard": heard["perception"],
                "sent": sent,
            }
        )
    )


if __name__ == "__main__":
    main()
