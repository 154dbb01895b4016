#!/usr/bin/env python3
"""A link's latency and jitter for the network-fault test, made by the kernel.

Netfilter hands every packet that an `iptables ... -j NFQUEUE --queue-num N` rule
matches to this process and holds it in its queue until the process gives a verdict.
Each packet is accepted DELAY_MS +/- JITTER_MS (uniform) after it was queued, but
never before the packet queued ahead of it: a jittered link that keeps a connection's
packets in order, as a congested switch or a radio link does (Linux's netem would
reorder them). This machine's kernel has no netem; NFQUEUE is part of netfilter.

Runs until SIGTERM or SIGINT, then lets every packet it holds go. Prints "ready" once
bound, so that a caller knows the rule's packets will be delayed, not passed: rules
with `--queue-bypass` pass packets while no process is bound.
"""

import argparse
import heapq
import random
import select
import signal
import sys
import time

from netfilterqueue import NetfilterQueue


def arguments():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--queue", type=int, required=True, help="the NFQUEUE number, 0 to 65535")
    parser.add_argument("--delay-ms", type=float, required=True, help="the mean delay, ms")
    parser.add_argument("--jitter-ms", type=float, default=0.0, help="the delay's half-range, ms")
    parser.add_argument("--seed", type=int, help="seeds the draws, for a repeatable run")
    args = parser.parse_args()
    if not 0 <= args.queue <= 65535:
        parser.error("--queue must be within 0 to 65535")
    if not 0.0 <= args.delay_ms <= 10_000.0:
        parser.error("--delay-ms must be within 0 to 10000")
    if not 0.0 <= args.jitter_ms <= args.delay_ms:
        parser.error("--jitter-ms must be within 0 and --delay-ms")
    return args


def main():
    args = arguments()
    draw = random.Random(args.seed)
    held = []  # (due, arrival order, packet): a heap on the due time
    arrivals = 0
    last_due = 0.0

    def hold(packet):
        nonlocal arrivals, last_due
        delay_s = (args.delay_ms + draw.uniform(-args.jitter_ms, args.jitter_ms)) / 1000.0
        last_due = max(time.monotonic() + delay_s, last_due)
        heapq.heappush(held, (last_due, arrivals, packet))
        arrivals += 1

    stopping = False

    def stop(_signum, _frame):
        nonlocal stopping
        stopping = True

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    queue = NetfilterQueue()
    queue.bind(args.queue, hold, max_len=65536)
    descriptor = queue.get_fd()
    print("ready", flush=True)
    try:
        while not stopping:
            wait_s = max(0.0, held[0][0] - time.monotonic()) if held else 0.5
            try:
                readable, _, _ = select.select([descriptor], [], [], wait_s)
            except InterruptedError:
                continue
            if readable:
                queue.run(block=False)
            now = time.monotonic()
            while held and held[0][0] <= now:
                heapq.heappop(held)[2].accept()
    finally:
        for _, _, packet in held:
            packet.accept()
        queue.unbind()
    return 0


if __name__ == "__main__":
    sys.exit(main())
