"""Issue 6, Show: the closed loop over vcan0 (plant-emulator and ecu as separate processes) on
road 1 with the dead zone, against the in-process lockstep run of the same scenario, on every
metric: within 0.5 % in lockstep (deterministic: measured equal) when the plant never timed out
waiting for the ECU, otherwise and in real time within 10 %.

- Lockstep (`test_closed_loop_road1_dead_zone_vcan0_vs_inproc`, any VM): the plant waits for
  the ECU's answer to each sensor frame (at most the scenario's lockstep_timeout_ms), and the
  ECU runs `--timing lockstep`: its supervisor's clock is the plant's, one period per sensor
  frame, as in the in-process lockstep driver.
- Real time (`test_realtime_closed_loop`): both nodes on their clocks. Asserted within 10 % in
  the steady-clock VM (tests/vm/run.sh --steady-clock, which scripts/test.sh runs it in); in the
  default VM, whose guest clock runs on through the emulator's multi-ms stalls, the figures are
  recorded (the plant misses hundreds of deadlines there and the ECU goes SAFE when the VM
  stalls: RMS 11-18x the in-process run).
"""

from __future__ import annotations

import json
import subprocess

import pytest

from canlib.paths import ARTIFACTS

from suspension_inject.capture import Candump
from suspension_inject.dbc import REPO_ROOT, message
from canlib.measure import record
from suspension_inject.rig import ECU_IF, RT_PRIO, STEADY_CLOCK, ecu_config, fifo_prefix, missing_prerequisites
from suspension_inject.paths import binary

SCENARIO = REPO_ROOT / "scenarios" / "road1-dead-zone.toml"
METRICS = ("rms_accel", "wrms_accel", "peak_accel", "rms_rtf", "peak_rsd", "rms_v")
# Relative to the in-process lockstep run. Lockstep over vcan0 is deterministic while the plant
# never times out waiting for an answer (measured: every metric equal, goal equal); a lockstep
# timeout (a VM stall) runs a cycle without the command, and the run is then held to the real-time
# tolerance (measured with one timeout: peak accel +2.7 %, RMS +0.16 %). Real time is not
# deterministic (measured within 0.75 % in the steady-clock VM).
LOCKSTEP_TOLERANCE = 0.005
REALTIME_TOLERANCE = 0.10
HOLD_MS = 30_000


@pytest.fixture(autouse=True)
def _needs_nodes():
    why = missing_prerequisites() or (None if binary("suspension") else "target/*/suspension not built")
    if why:
        pytest.skip(f"closed loop needs the real nodes: {why}")


def run_nodes(out, timing: str):
    """ecu and plant-emulator on vcan0 over the whole scenario, both with `timing`; returns the
    plant's metrics JSON and the capture (kept in `out`)."""
    out.mkdir(parents=True, exist_ok=True)
    for f in out.glob("*"):
        f.unlink()
    cap = Candump(out / "candump.log", [ECU_IF])
    ecu_log = open(out / "ecu.log", "wb")
    ecu_timing = ["--timing", "lockstep"] if timing == "lockstep" else []
    ecu = subprocess.Popen([binary("ecu"), "--can", ECU_IF, "--config", str(ecu_config(out)), *ecu_timing],
                           stdout=ecu_log, stderr=subprocess.STDOUT, cwd=REPO_ROOT)
    rt = fifo_prefix(RT_PRIO - 5)
    # In real time the car stands still until the ECU is ACTIVE (the ECU goes SAFE while no
    # sensor frame comes, then needs M good frames): started together, the road ran its first
    # 30-40 ms with no commands and the ECU took over a moving car, a kick of 0.3 m/s^2.
    hold = ["--hold-until-active-ms", str(HOLD_MS)] if timing == "realtime" else []
    try:
        plant = subprocess.run([*rt, binary("plant-emulator"), "--can", ECU_IF, "--scenario", str(SCENARIO),
                                "--timing", timing, "--metrics", str(out / "plant-metrics.json"), *hold],
                               capture_output=True, text=True, timeout=600, cwd=REPO_ROOT)
    finally:
        ecu.terminate()
        ecu_rc = ecu.wait(20)
        ecu_log.close()
        frames = cap.stop()
    (out / "plant.log").write_text(plant.stdout + plant.stderr)
    assert plant.returncode == 0, plant.stderr[-2000:]
    assert ecu_rc == 0, f"ecu exit status {ecu_rc}"
    return json.loads((out / "plant-metrics.json").read_text()), frames


@pytest.fixture(scope="module")
def inproc() -> dict:
    """The in-process lockstep run of the scenario (the root binary's `run --json`)."""
    r = subprocess.run([binary("suspension"), "run", "--scenario", str(SCENARIO), "--json"],
                       capture_output=True, text=True, check=True, cwd=REPO_ROOT)
    return json.loads(r.stdout)


def compare(row_v: dict, row_i: dict) -> dict:
    """Per metric: the vcan0 value (plant-emulator's RideRow names), the in-process one and
    the relative difference."""
    cmp = {}
    for m in METRICS:
        a, b = row_v[m + ("_mps2" if m.endswith("accel") else "")], row_i[m]
        cmp[m] = {"vcan0": a, "inproc": b, "rel": (a - b) / b}
    return cmp


def assert_within_tolerance(cmp: dict, res: dict, tolerance: float):
    worst = {m: round(c["rel"] * 100, 2) for m, c in cmp.items() if abs(c["rel"]) > tolerance}
    assert not worst, f"metrics beyond {tolerance * 100:.1f} % of the in-process run (%): {worst}; {res}"


def test_closed_loop_road1_dead_zone_vcan0_vs_inproc(inproc):
    out = ARTIFACTS / "vcan" / "test_closed_loop"
    vcan, _frames = run_nodes(out, "lockstep")
    (out / "inproc.json").write_text(json.dumps(inproc, indent=1))
    cmp = compare(vcan["summary"]["row"], inproc["metrics"])
    node, shell = vcan["summary"]["node"], vcan["shell"]
    res = {"metrics": cmp, "cycles": shell["cycles"], "lockstep_timeouts": shell["lockstep_timeouts"],
           "plant_timeout_cycles": node["timeout_cycles"], "plant_inactive_cycles": node["inactive_cycles"],
           "commands_accepted": node["commands_accepted"]}
    record("closed_loop_road1_dead_zone_vcan0_lockstep_vs_inproc", res)
    assert_within_tolerance(cmp, res, LOCKSTEP_TOLERANCE if res["lockstep_timeouts"] == 0 else REALTIME_TOLERANCE)


def test_realtime_closed_loop(inproc):
    """The same closed loop in real time: both nodes on the clock (the plant's 1 kHz deadlines,
    the ECU's real-time supervision), nothing waiting for anything; the car stands still until
    the ECU is ACTIVE. Records the plant's deadline misses, the ECU's and plant's counters and
    the metrics against the in-process lockstep run. In the steady-clock VM (and only there:
    measured) the metrics are asserted within 10 %; in the default VM, whose guest clock runs
    on through the emulator's multi-ms stalls, it asserts that both ran the whole road and the
    ECU answered. The figures go to the tier's summary."""
    where = "_steady_clock" if STEADY_CLOCK else ""
    rep, frames = run_nodes(ARTIFACTS / "vcan" / f"test_closed_loop_realtime{where}", "realtime")
    shell, node, row_v = rep["shell"], rep["summary"]["node"], rep["summary"]["row"]
    cmp = compare(row_v, inproc["metrics"])
    rel = {m: round(c["rel"], 4) for m, c in cmp.items()}
    cmd_id = message("ActuatorCommand").frame_id
    res = {"cycles": shell["cycles"], "hold_cycles": shell["hold_cycles"], "deadline_misses": shell["deadline_misses"],
           "max_lateness_us": shell["max_lateness_us"], "mean_lateness_us": round(shell["mean_lateness_us"]),
           "commands_accepted": node["commands_accepted"], "commands_on_bus": sum(1 for f in frames if f.id == cmd_id),
           "plant_timeout_cycles": node["timeout_cycles"], "plant_inactive_cycles": node["inactive_cycles"],
           "rms_accel_vcan0": row_v["rms_accel_mps2"], "rms_accel_inproc": inproc["metrics"]["rms_accel"],
           "rel_to_inproc": rel}
    record(f"closed_loop_road1_dead_zone_vcan0_realtime{where}_vs_inproc", res)
    assert shell["cycles"] == 15000 and node["commands_accepted"] > 0, res
    if STEADY_CLOCK:
        assert_within_tolerance(cmp, res, REALTIME_TOLERANCE)
