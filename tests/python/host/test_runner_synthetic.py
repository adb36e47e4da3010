"""The scenario runner's judging (suspension_inject.runner: fault windows, expectations) and the
report on a synthetic capture of a 20 ms sensor loss: the ECU holds, goes SAFE 5 ms after the
last valid frame and recovers; the plant keeps running (so the plant's zero-force expectation
must fail, and say why)."""

from __future__ import annotations

from suspension_inject import report, runner
from suspension_inject.capture import Frame
from suspension_inject.dbc import e2e_spec, message
from suspension_inject.rig import (COMMAND, ECU_IF, ECU_MODE, ECU_STATE, ECU_STATUS, PLANT_IF, PLANT_STATE,
                                   PLANT_STATUS, SENSOR, Analysis, Rig)
from suspension_inject.scenario import load

SENS, CMD = e2e_spec(SENSOR), e2e_spec(COMMAND)
CYCLE = SENS.cycle_ms / 1000.0
T0 = 1000.0  # capture time of the first frame
GAP = (300, 320)  # sensor frames k in [300, 320) never reach the ECU


def _encode(name, counter, **over):
    values = {s.name: 0 for s in message(name).signals if s.name not in (e2e_spec(name).crc_signal,)}
    values.update(over)
    spec = e2e_spec(name)
    values.pop(spec.counter_signal, None)
    return spec.encode(values, counter=counter)


def _capture() -> list[Frame]:
    out = []
    safe_from = GAP[0] - 1 + (SENS.timeout_ms / SENS.cycle_ms)  # T_safe after the last valid frame
    for k in range(800):
        t = T0 + k * CYCLE
        data = SENS.encode({"SprungPosition": 0.001, "SprungAccel": 0.1 + 1e-4 * k}, counter=k)
        out.append(Frame(t, PLANT_IF, SENS.frame_id, data))
        received = not GAP[0] <= k < GAP[1]
        if received:
            out.append(Frame(t + 2e-5, ECU_IF, SENS.frame_id, data))
        if received:
            mode, echo, v = "ACTIVE", k, 10.0
        elif k < safe_from:
            mode, echo, v = ("DEGRADED", GAP[0] - 1, 10.0) if k < GAP[0] + 3 else ("DEGRADED", GAP[0] - 1, 0.0)
        else:
            mode, echo, v = "SAFE", GAP[0] - 1, 0.0
        out.append(Frame(t + 2.2e-4, ECU_IF, CMD.frame_id, CMD.encode(
            {"EcuMode": ECU_MODE[mode], "SensorCounterEcho": echo & SENS.counter_mask, "ControlInput": v}, counter=k)))
        if k % 10 == 5:
            state = "SAFE" if safe_from <= k < GAP[1] + 10 else "ACTIVE"
            out.append(Frame(t + 3e-4, ECU_IF, message(ECU_STATUS).frame_id,
                             _encode(ECU_STATUS, k // 10, EcuState=ECU_STATE[state],
                                     FaultSensorTimeout=int(state == "SAFE"))))
            out.append(Frame(t + 4e-4, PLANT_IF, message(PLANT_STATUS).frame_id,
                             _encode(PLANT_STATUS, k // 10, PlantState=PLANT_STATE["RUNNING"])))
    return sorted(out, key=lambda f: f.t)


class _Rig:
    on = Rig.on
    ecu_if, plant_if, timing = ECU_IF, PLANT_IF, "realtime"

    def __init__(self, frames, d):
        self.frames, self.dir = frames, d
        self.events = [(T0 - 1.0, "ecu started"), (T0 + 10.0, "ecu signal SIGTERM")]
        self.exits = {"ecu": [0], "plant": [0]}


SCENARIO = """
[scenario]
name = "synthetic 20 ms loss"
[nodes]
start = []
[[fault]]
at_s = 0
kind = "drop_for"
ms = 20
[[expect]]
kind = "no_command_from_bad_frame"
[[expect]]
kind = "safe_when_data_stops"
[[expect]]
kind = "detected"
within_ms = 10
[[expect]]
kind = "recovered"
within_s = 3.0
[[expect]]
kind = "state"
state = "SAFE"
within_ms = 6
[[expect]]
kind = "no_crash"
[[expect]]
kind = "plant_zero_force"
"""


def _run(tmp_path):
    path = tmp_path / "loss.toml"
    path.write_text(SCENARIO)
    sc = load(path)
    rig = _Rig(_capture(), tmp_path)
    an = Analysis(rig)
    gap = [{"t_rx": T0 + k * CYCLE, "data": ""} for k in range(*GAP)]
    runs = [runner.FaultRun(sc.faults[0], gap[0]["t_rx"] - 1e-3, gap[-1]["t_rx"] + 1e-3,
                            {"affected": gap, "t_start": gap[0]["t_rx"], "t_end": gap[-1]["t_rx"]})]
    runner._windows(rig, an, runs)
    outcomes, row = runner.evaluate(sc, rig, an, runs, T0)
    return sc, rig, an, runs, outcomes, row


def test_a_handled_sensor_loss_passes_every_ecu_expectation_and_fails_the_plants(tmp_path):
    _sc, _rig, _an, runs, outcomes, row = _run(tmp_path)
    assert (runs[0].t0, runs[0].t1) == (T0 + GAP[0] * CYCLE, T0 + (GAP[1] - 1) * CYCLE)
    got = {o.expect.kind: o for o in outcomes}
    for kind in ("no_command_from_bad_frame", "safe_when_data_stops", "detected", "recovered", "state", "no_crash"):
        assert got[kind].passed, (kind, got[kind])
    assert not got["plant_zero_force"].passed and "never showed CMD_TIMEOUT" in got["plant_zero_force"].problem
    assert row["detected"] and row["safe_ms"] is not None and row["safe_ms"] <= SENS.timeout_ms + SENS.cycle_ms


def test_a_command_from_a_lost_frame_fails_its_expectation(tmp_path):
    sc, rig, _an, runs, _o, _r = _run(tmp_path)
    # an ACTIVE command echoing a frame the ECU never received
    k = GAP[0] + 5
    rig.frames.append(Frame(T0 + k * CYCLE + 2.5e-4, ECU_IF, CMD.frame_id, CMD.encode(
        {"EcuMode": ECU_MODE["ACTIVE"], "SensorCounterEcho": k & SENS.counter_mask, "ControlInput": 10.0}, counter=0)))
    rig.frames.sort(key=lambda f: f.t)
    an = Analysis(rig)
    outcomes, _row = runner.evaluate(sc, rig, an, runs, T0)
    bad = next(o for o in outcomes if o.expect.kind == "no_command_from_bad_frame")
    assert not bad.passed and "1 commands from invalid/stale frames" in bad.problem


def test_the_report_holds_each_expectation_and_a_plot_per_fault(tmp_path):
    sc, rig, an, runs, outcomes, row = _run(tmp_path)
    res = runner.RunResult(sc, tmp_path, runs, outcomes, row, None, rig, an)
    page = report.write(res).read_text()
    assert page.startswith("# synthetic 20 ms loss: FAIL")
    assert page.count("| pass |") == 6 and page.count("| **FAIL** |") == 1
    assert (tmp_path / "fault-1.png").stat().st_size > 10_000 and "![fault 1](fault-1.png)" in page
    assert (tmp_path / "result.json").exists()
