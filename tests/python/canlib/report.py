"""The end-of-tier summary: measurements and the fault matrix table."""

from __future__ import annotations

import json

from .measure import MEASUREMENTS, RUN_SUFFIX
from .paths import ARTIFACTS

FAULT_RESULTS = ARTIFACTS / f"fault-matrix{RUN_SUFFIX}.jsonl"


def record_fault(row: dict):
    """Append one fault-matrix row (fault, detected, detection_ms, recovery_ms, rejected, passed)."""
    FAULT_RESULTS.parent.mkdir(parents=True, exist_ok=True)
    with open(FAULT_RESULTS, "a") as f:
        f.write(json.dumps(row) + "\n")


def _fmt(v, unit=""):
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.2f}{unit}"
    return f"{v}{unit}"


def print_summary(write):
    if MEASUREMENTS.exists():
        data = json.loads(MEASUREMENTS.read_text())
        write("")
        write(f"==== vcan tier measurements (this VM run; see tests/artifacts/{MEASUREMENTS.name}) ====")
        for key, val in data.items():
            write(f"{key}: {json.dumps(val)}")
        ecu = data.get("ecu_reaction_latency")
        for base in ("kernel_one_way_send_to_rx_timestamp", "kernel_rx_to_echo_rx_python_raw",
                     "kernel_rx_to_echo_rx_native"):
            b = data.get(base)
            if ecu and b and ecu.get("p99_us") and b.get("p99_us"):
                write(f"ECU reaction p99 / {base} p99 = {ecu['p99_us'] / b['p99_us']:.2f} "
                      f"(p50 ratio {ecu['p50_us'] / b['p50_us']:.2f}; goal p99 <= 2x the bare round trip)")
    if FAULT_RESULTS.exists():
        rows = [json.loads(x) for x in FAULT_RESULTS.read_text().splitlines() if x.strip()]
        write("")
        write("==== fault matrix ====")
        # to SAFE ms / forged cmds: the issue-18 rows (time from the fault's first frame to SAFE;
        # commands computed from forged or rewritten frames, after SAFE or, undetected, at all)
        head = (f"{'fault':34} {'detected':8} {'detect ms':>9} {'to SAFE ms':>10} {'forged cmds':>11} "
                f"{'recover ms':>10} {'rejected':>8}  result")
        write(head)
        write("-" * len(head))
        for r in rows:
            write(f"{r['fault'][:34]:34} {_fmt(r.get('detected')):8} {_fmt(r.get('detection_ms')):>9} "
                  f"{_fmt(r.get('time_to_safe_ms')):>10} {_fmt(r.get('forged_cmds')):>11} "
                  f"{_fmt(r.get('recovery_ms')):>10} {_fmt(r.get('rejected')):>8}  {'PASS' if r.get('passed') else 'FAIL'}"
                  + (f"  ({r['note']})" if r.get("note") else ""))
