#!/usr/bin/env python3
"""The ECU's timed wake-ups under each `[realtime] receive` wait, in one VM run: the ECU alone
on vcan0 (no plant: every wake-up is a deadline, the 1 ms tick), S seconds per wait, the waits
alternated R times, its own `--latency-report` read for the lateness of those wake-ups.

    tests/vm/run.sh [--rt] --steady-clock -- .venv/bin/python tests/python/tools/wake_probe.py [--seconds S] [--rounds R]

Prints one line per run: the wait, and count / p50 / p99 / p99.9 / max of the lateness [us], and
the socket's read backstops (a signalled read the signal did not end; should be 0). The figures
are emulated time: compare them within the run.
"""

from __future__ import annotations

import argparse
import json
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from suspension_inject.paths import binary  # noqa: E402
from suspension_inject.rig import ECU_IF, ecu_config  # noqa: E402

WAITS = ("ppoll", "signalled-read")  # the values of [realtime] receive


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=4.0, help="ECU run per wait and round")
    ap.add_argument("--rounds", type=int, default=2)
    args = ap.parse_args()
    out = Path(tempfile.mkdtemp(prefix="wake-probe-"))
    for _ in range(args.rounds):
        for wait in WAITS:
            cfg = ecu_config(out)
            text, n = re.subn(r'(?m)^receive\s*=.*$', f'receive = "{wait}"', cfg.read_text())
            assert n == 1, f"{cfg} has no single [realtime] receive line"
            cfg.write_text(text)
            rep = out / f"report-{wait}.json"
            p = subprocess.Popen([str(binary("ecu")), "--can", ECU_IF, "--config", str(cfg), "--latency-report", str(rep)],
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            time.sleep(args.seconds)
            p.send_signal(signal.SIGTERM)
            assert p.wait(timeout=30) == 0, f"ecu exited {p.returncode}"
            r = json.loads(rep.read_text())
            w = r["wake_late_us"]
            print(f"{wait:<15} lateness n {w['count']:6d}  p50 {w['p50']:7.1f}  p99 {w['p99']:7.1f}  "
                  f"p99.9 {w['p999']:7.1f}  max {w['max']:8.1f} us;  read backstops {r['socket'].get('read_backstops')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
