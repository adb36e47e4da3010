"""Issue 6, Show: the closed loop over vcan0 (plant-emulator and ecu as separate processes) on
road 1 with the dead zone, against the in-process lockstep run of the same scenario.

Real-time timing cannot hold 1 kHz inside the emulated VM (measured: see
tests/python/scenarios/vcan-faults.toml), so, as the issue allows, the vcan0 run is in lockstep:
the plant waits for the ECU's answer to each sensor frame (at most the scenario's
lockstep_timeout_ms). The ECU runs the tier's VM config (car.toml with max_frame_age_us 2,000
instead of 500, canlib/rig.py), and the test reports the lockstep timeouts, the frames the ECU
rejected and the VM's deadline misses beside the metrics. Metrics: within 10 % of the
in-process run (relative to it).
"""

from __future__ import annotations

import json
import subprocess

import pytest

from canlib.capture import ARTIFACTS, Candump
from canlib.dbc import REPO_ROOT
from canlib.measure import record
from canlib.rig import ECU_IF, RT_PRIO, ecu_config, missing_prerequisites
from canlib.tools import binary

SCENARIO = REPO_ROOT / "scenarios" / "road1-dead-zone.toml"
METRICS = ("rms_accel", "wrms_accel", "peak_accel", "rms_rtf", "peak_rsd", "rms_v")
TOLERANCE = 0.10


@pytest.fixture(autouse=True)
def _needs_nodes():
    why = missing_prerequisites() or (None if binary("suspension") else "target/*/suspension not built")
    if why:
        pytest.skip(f"closed loop needs the real nodes: {why}")


def test_closed_loop_road1_dead_zone_vcan0_vs_inproc():
    out = ARTIFACTS / "vcan" / "test_closed_loop"
    out.mkdir(parents=True, exist_ok=True)
    for f in out.glob("*"):
        f.unlink()
    cap = Candump(out / "candump.log", [ECU_IF])
    ecu_log = open(out / "ecu.log", "wb")
    ecu = subprocess.Popen([binary("ecu"), "--can", ECU_IF, "--config", str(ecu_config(out))],
                           stdout=ecu_log, stderr=subprocess.STDOUT, cwd=REPO_ROOT)
    try:
        plant = subprocess.run([*(["chrt", "-f", str(RT_PRIO - 5)] if RT_PRIO > 5 else []), binary("plant-emulator"), "--can", ECU_IF, "--scenario", str(SCENARIO),
                                "--timing", "lockstep", "--metrics", str(out / "plant-metrics.json")],
                               capture_output=True, text=True, timeout=600, cwd=REPO_ROOT)
    finally:
        ecu.terminate()
        ecu_rc = ecu.wait(20)
        ecu_log.close()
        cap.stop()
    (out / "plant.log").write_text(plant.stdout + plant.stderr)
    assert plant.returncode == 0, plant.stderr[-2000:]
    assert ecu_rc == 0, f"ecu exit status {ecu_rc}"
    vcan = json.loads((out / "plant-metrics.json").read_text())
    inproc = json.loads(subprocess.run([binary("suspension"), "run", "--scenario", str(SCENARIO), "--json"],
                                       capture_output=True, text=True, check=True, cwd=REPO_ROOT).stdout)
    (out / "inproc.json").write_text(json.dumps(inproc, indent=1))
    row_v = vcan["summary"]["row"]
    row_i = inproc["metrics"]
    cmp = {}
    for m in METRICS:
        key = m + ("_mps2" if m.endswith("accel") else "")
        a, b = row_v[key], row_i[m]
        cmp[m] = {"vcan0": a, "inproc": b, "rel": (a - b) / b}
    node, shell = vcan["summary"]["node"], vcan["shell"]
    res = {"metrics": cmp, "cycles": shell["cycles"], "lockstep_timeouts": shell["lockstep_timeouts"],
           "plant_timeout_cycles": node["timeout_cycles"], "plant_inactive_cycles": node["inactive_cycles"],
           "commands_accepted": node["commands_accepted"]}
    record("closed_loop_road1_dead_zone_vcan0_lockstep_vs_inproc", res)
    worst = {m: round(c["rel"] * 100, 2) for m, c in cmp.items() if abs(c["rel"]) > TOLERANCE}
    assert not worst, f"metrics beyond {TOLERANCE * 100:.0f} % of the in-process run (%): {worst}; {res}"
