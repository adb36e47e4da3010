"""Scheduling-stall probe: how late does a SCHED_FIFO thread wake on a 1 ms absolute grid?

    stall_probe.py --seconds S --out FILE.json [--cpu N] [--prio P] [--label L]

Sleeps to each 1 ms tick of CLOCK_MONOTONIC and records how late it woke. A wake more than a
period late means nothing at that priority could have run on that CPU for that long: on this
machine that is what decides whether the ECU's SAFE deadline (T_safe + one cycle) can be met.
Run it on the host and inside the VM (tests/vm/stall-probe.sh runs both at once). No
dependencies beyond the standard library, so the host's python3 runs it as well.

Written by hand: cyclictest (rt-tests) measures the same thing but is not in the VM's root on
a fresh machine and reports no per-event times to correlate across CPUs.
"""

from __future__ import annotations

import argparse
import json
import os
import time

PERIOD_S = 0.001
THRESHOLDS_MS = (1, 2, 5, 10)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--cpu", type=int, help="pin to this CPU")
    ap.add_argument("--prio", type=int, default=90, help="SCHED_FIFO priority (0: leave as is)")
    ap.add_argument("--label", default="")
    a = ap.parse_args()
    if a.cpu is not None:
        os.sched_setaffinity(0, {a.cpu})
    fifo = False
    if a.prio > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(a.prio))
            fifo = True
        except PermissionError:
            pass
    clock = time.CLOCK_MONOTONIC
    t0 = time.clock_gettime(clock)
    target, late, stalls = t0, [], []
    while True:
        target += PERIOD_S
        now = time.clock_gettime(clock)
        if target > now:
            time.sleep(target - now)
        now = time.clock_gettime(clock)
        lateness = now - target
        late.append(lateness)
        if lateness > 2 * PERIOD_S:
            stalls.append([round(target, 4), round(lateness * 1e3, 2)])  # [CLOCK_MONOTONIC s, ms late]
            target = now  # one stall is one event, not a train of late ticks
        if now - t0 >= a.seconds:
            break
    late.sort()
    n = len(late)
    res = {
        "label": a.label, "cpu": a.cpu, "sched_fifo": fifo, "seconds": a.seconds, "wakes": n,
        "p50_ms": round(late[n // 2] * 1e3, 3), "p99_ms": round(late[int(n * 0.99)] * 1e3, 3),
        "max_ms": round(late[-1] * 1e3, 2),
        **{f"over_{t}ms": sum(1 for x in late if x > t / 1e3) for t in THRESHOLDS_MS},
        "stalls_over_2ms": stalls,
    }
    with open(a.out, "w") as f:
        json.dump(res, f, indent=1)
    print("stall-probe:", json.dumps({k: v for k, v in res.items() if k != "stalls_over_2ms"}))


if __name__ == "__main__":
    main()
