#!/usr/bin/env python3
"""What each receive path costs, in one VM run (tests/vm/run.sh): `canproto echo --wait W` for
every W (blocking read, ppoll + read, the ECU's transport), measured as the latency tool measures
the native echo (an observing socket's kernel stamps of frame and answer, the echo at SCHED_FIFO
RT_PRIO, the sender below it). Rounds alternate the paths so a drift of the VM hits them alike.

    tests/vm/run.sh [--rt] --steady-clock -- .venv/bin/python tests/python/tools/echo_paths.py [--samples N] [--rounds R]

Prints the clock source and one line per path: p50 / p99 / p99.9 / max [us] and p99 against the
blocking read's, and writes tests/artifacts/latency/echo-paths-<generic|rt>-<steady|default>-clock.json,
which `scripts/latency.sh --compare` puts in docs/LATENCY.md. The figures are emulated time:
compare them within the run.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from canlib.measure import ECHO_WAITS, native_echo, sched_fifo  # noqa: E402
from latency import git_commit  # noqa: E402  (tools/latency.py, beside this file)
from canlib.paths import ARTIFACTS  # noqa: E402
from suspension_inject.paths import binary  # noqa: E402
from suspension_inject.rig import RT_PRIO, STEADY_CLOCK, fifo_prefix  # noqa: E402
from suspension_inject.stats import percentile  # noqa: E402

DRIVER_PRIO = max(1, RT_PRIO - 10)  # as tools/latency.py: below the echo, above everything else


def clock_source() -> str:
    p = Path("/sys/devices/system/clocksource/clocksource0/current_clocksource")
    return p.read_text().strip() if p.exists() else "unknown"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--samples", type=int, default=1000, help="frames per path and round")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--json", type=Path, help="the JSON's path (default: tests/artifacts/latency/echo-paths-<kernel>-<clock>.json)")
    args = ap.parse_args()
    root = os.geteuid() == 0
    samples: dict[str, list[float]] = {w: [] for w in ECHO_WAITS}
    with sched_fifo(DRIVER_PRIO):
        for _ in range(args.rounds):
            for w in ECHO_WAITS:
                samples[w] += native_echo(binary("canproto"), fifo_prefix(RT_PRIO) if root else [], args.samples, wait=w)
    print(f"clock source: {clock_source()}; {args.rounds} rounds of {args.samples} frames per path")
    out = {}
    base = None
    for w in ECHO_WAITS:
        us = sorted(x * 1e6 for x in samples[w])
        q = {k: percentile(us, p) for k, p in (("p50", 50), ("p99", 99), ("p99.9", 99.9))}
        q["max"] = us[-1]
        base = base or q["p99"]
        out[w] = q
        print(f"{w:<10} {q['p50']:7.1f} / {q['p99']:7.1f} / {q['p99.9']:7.1f} / {q['max']:7.1f} us   p99 x{q['p99'] / base:.3f}")
    rt = Path("/sys/kernel/realtime").exists()
    name = f"echo-paths-{'rt' if rt else 'generic'}-{'steady' if STEADY_CLOCK else 'default'}-clock"
    path = args.json or ARTIFACTS / "latency" / f"{name}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"name": name, "kernel": platform.release(), "preempt_rt": rt, "cpus": os.cpu_count(),
                                "steady_clock": STEADY_CLOCK, "clock_source": clock_source(),
                                "commit": git_commit(),
                                "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="minutes"),
                                "frames_per_path": args.samples * args.rounds, "paths": out}, indent=1))
    print(f"echo paths: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
