#!/usr/bin/env python3
"""Does a diagnostic tester disturb the control loop? (issue 14, isolation)

Runs the real-time closed loop (ecu + plant-emulator on vcan0, road 1, as
canlib.measure.realtime_closed_loop) alternately quiet and with a tester flooding 0x22
ReadDataByIdentifier (seven DIDs per request: a multi-frame request and response) as fast as
the ECU answers, over the kernel's ISO-TP socket. Each run reads the ECU's own reaction-time
histogram (`--latency-report`). Prints one JSON object: per run p50 / p99 / p99.9 / max [us],
requests answered per second, and the ratio of the flood runs' p99 to the quiet runs'.
Reported, not asserted: timing belongs in reports. In the VM:

    tests/vm/run.sh --steady-clock --timeout 3600 -- .venv/bin/python tests/python/tools/diag_flood.py [--duration S] [--pairs N]
"""

from __future__ import annotations

import argparse
import json
import platform
import socket
import statistics
import subprocess
import sys
import threading
import time
import tomllib
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from canlib.measure import realtime_closed_loop  # noqa: E402
from canlib.paths import ARTIFACTS  # noqa: E402
from suspension_inject.dbc import REPO_ROOT  # noqa: E402
from suspension_inject.paths import binary  # noqa: E402
from suspension_inject.rig import ECU_IF  # noqa: E402

DESC = tomllib.loads((REPO_ROOT / "dbc" / "diagnostics.toml").read_text())
DIDS = [d["id"] for d in DESC["did"] if "default" in d["sessions"]][:7]
REQUEST = bytes([0x22]) + b"".join(i.to_bytes(2, "big") for i in DIDS)


def bus_budget() -> dict:
    """`canproto busload --json`: the DBC's control traffic and the worst-case frame lengths."""
    # Exit status 2 means the control traffic is beyond its 50 % budget: still a budget to report.
    r = subprocess.run([str(binary("canproto")), "busload", "--json"], capture_output=True, text=True)
    if r.returncode not in (0, 2):
        raise RuntimeError(f"canproto busload --json: exit {r.returncode}: {r.stderr.strip()}")
    return json.loads(r.stdout)


def isotp_dlcs(n: int) -> list[int]:
    """The data lengths of the classic-CAN ISO-TP frames (no padding) of an n-byte message and
    the flow control it needs from the receiver."""
    if n <= 7:
        return [n + 1]
    rest = n - 6
    cfs = [8] * (rest // 7) + ([rest % 7 + 1] if rest % 7 else [])
    return [8, 3, *cfs]  # first frame, flow control, consecutive frames


def bus_limited_rate(budget: dict, request: int, response: int) -> float:
    """Requests per second that fill the bus beside the control traffic, worst case."""
    bits = budget["frame_bits_worst_case_by_dlc"]
    per_exchange = sum(bits[d] for d in isotp_dlcs(request) + isotp_dlcs(response))
    return (budget["bitrate"] - budget["control_bits_per_s"]) / per_exchange


class Tester(threading.Thread):
    """0x22 requests on the kernel ISO-TP socket until stopped: back to back (rate 0), or
    `rate` per second (vcan0 has no bit rate: unpaced, the tester sends more frames than a
    500 kbit/s bus carries), or, with `budget` (`bus_budget()`), at the rate that fills what
    a real bus leaves beside the control traffic (set from the first answer's length)."""

    def __init__(self, rate: float = 0.0, budget: dict | None = None):
        super().__init__(daemon=True)
        self.rate = rate
        self.budget = budget
        self.stop_flag = threading.Event()
        self.answered = self.negative = 0  # positive answers; negative responses (0x7F)
        # The tester starts before the ECU and stops after it: requests unanswered before the
        # first answer are the ECU starting up, those after the last one the ECU stopped;
        # those between are the ECU's misses.
        self.startup_timeouts = self.timeouts = self.shutdown_timeouts = 0
        self.seconds = 0.0  # from the first answer to the last

    def run(self):
        s = socket.socket(socket.AF_CAN, socket.SOCK_DGRAM, socket.CAN_ISOTP)
        s.bind((ECU_IF, DESC["isotp"]["physical_response"], DESC["isotp"]["physical_request"]))
        s.settimeout(1.0)
        t0 = time.monotonic()
        first = last = None
        k = 0
        while not self.stop_flag.is_set():
            if self.rate > 0:
                k += 1
                delay = t0 + k / self.rate - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            try:
                s.send(REQUEST)
                r = s.recv(4095)
            except (TimeoutError, OSError):
                if first is None:
                    self.startup_timeouts += 1
                else:
                    self.shutdown_timeouts += 1  # until an answer follows
                continue
            if r[:1] != b"\x62":
                self.negative += r[:1] == b"\x7f"
                continue
            last = time.monotonic()
            self.timeouts += self.shutdown_timeouts
            self.shutdown_timeouts = 0
            if first is None:
                first = last
                if self.budget is not None and self.rate <= 0:
                    self.rate = bus_limited_rate(self.budget, len(REQUEST), len(r))
                t0, k = last, 0
            else:
                self.answered += 1
        if first is not None and last is not None:
            self.seconds = last - first
        s.close()


def one_run(out: Path, duration: float, flood: bool, rate: float, budget: dict | None) -> dict:
    rep = out / "ecu-latency-report.json"
    tester = Tester(rate, budget) if flood else None
    if tester:
        tester.start()
    try:
        cl = realtime_closed_loop(out, duration, ["--latency-report", str(rep)])
    finally:
        if tester:
            tester.stop_flag.set()
            tester.join(10)
    r = json.loads(rep.read_text())["reaction_us"]
    row = {k: r[k] for k in ("count", "p50", "p99", "p999", "max")}
    row["ecu_exit"], row["plant_exit"] = cl["ecu_exit"], cl["plant_exit"]
    if tester:
        row["requests_answered"] = tester.answered
        row["negative_responses"] = tester.negative
        row["requests_per_s"] = round(tester.answered / tester.seconds, 1) if tester.seconds else 0
        row["tester_timeouts"] = tester.timeouts
        row["tester_startup_timeouts"] = tester.startup_timeouts
        row["tester_shutdown_timeouts"] = tester.shutdown_timeouts
        row["rate_set_per_s"] = round(tester.rate, 1)
    return row


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=20.0, help="seconds of road per run")
    ap.add_argument("--pairs", type=int, default=2, help="quiet/flood pairs, alternated")
    pacing = ap.add_mutually_exclusive_group()
    pacing.add_argument("--rate", type=float, default=0.0,
                    help="requests per second (0: back to back); 80 is about 30 %% of 500 kbit/s "
                         "(14 frames per request and response)")
    pacing.add_argument("--bus-limited", action="store_true",
                    help="pace the tester to fill what a real bus leaves beside the DBC's control "
                         "traffic, worst case (`canproto busload --json`): the maximum rate on the bus")
    a = ap.parse_args()
    budget = bus_budget() if a.bus_limited else None
    pace = "bus-limited" if a.bus_limited else ("back-to-back" if a.rate <= 0 else f"{a.rate:g}")
    kernel = platform.release()
    realtime = Path("/sys/kernel/realtime")  # 1 on a PREEMPT_RT kernel
    rt = (realtime.exists() and realtime.read_text().strip() == "1") or "PREEMPT_RT" in platform.version()
    flavour = "rt" if rt else "generic"
    base = ARTIFACTS / f"diag-flood-{flavour}-{pace}"  # one directory per kernel and pace
    runs = []
    for k in range(a.pairs):
        for flood in (False, True):
            name = f"{k}-{'flood' if flood else 'quiet'}"
            print(f"diag_flood: run {name}", file=sys.stderr, flush=True)
            runs.append({"run": name, **one_run(base / name, a.duration, flood, a.rate, budget)})
    quiet = [r["p99"] for r in runs if r["run"].endswith("quiet")]
    flood = [r["p99"] for r in runs if r["run"].endswith("flood")]
    result = {"request": REQUEST.hex(), "kernel": kernel, "duration_s": a.duration, "pace": pace, "bus": budget,
              "runs": runs,
              "p99_quiet_us": statistics.mean(quiet), "p99_flood_us": statistics.mean(flood),
              "p99_ratio_flood_over_quiet": round(statistics.mean(flood) / statistics.mean(quiet), 4)}
    (base / "result.json").write_text(json.dumps(result, indent=1))
    print(json.dumps(result, indent=1))
    return 0 if all(r["ecu_exit"] == 0 for r in runs) else 1


if __name__ == "__main__":
    sys.exit(main())
