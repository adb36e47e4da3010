"""Issue 7, Show: Table 5 with the simulated bench over vcan0, the ECU and the rig bridge as
separate processes (the real binaries), against the in-process run (`suspension tables --rig`).

Per actuator (dead-zone, hysteresis): `ecu --can vcan0` with the rig config and `rig-bridge
--bench sim --road rig-3 --timing lockstep --duration-s 15` (Table 5's record, road 3) on vcan0,
a `candump -L vcan0` capture kept in tests/artifacts/vcan/test_rig/<case>/. The bridge writes
the simulated bench's ground-truth metrics (`--metrics`, Table 5's columns); the test asserts
RMS sprung acceleration within 1 % of the in-process row of the same actuator, a clean exit
of both nodes, and for hysteresis and for the dead-zone with the ECU's dead-zone inverse
("Dead-zone + inverse": rig.toml's [actuator_compensation] switched on, as the in-process row)
the RMS cut against passive >= 90 % (issue 7's floor). The dead-zone cut of the law alone is
printed and recorded, not asserted (a known shortfall, as in-process).
Passive is the bridge alone on vcan0 (no ECU: motor off), compared the same way. The bridge
starts first and holds its bench at rest until the ECU answers (--lockstep-start-wait-ms).

Timing: real time cannot hold 1 kHz inside the emulated VM (the bridge and plant-emulator
miss their deadlines there; tests/vm/README.md), so
both nodes run in lockstep, as the closed loop of issue 6 does: the bridge sends sensor frame
k+1 once the ECU's answer to frame k arrived (at most LOCKSTEP_TIMEOUT_MS, counted), and the
ECU runs `--timing lockstep`, its supervisor on the bridge's clock (one period per sensor frame).
With the ECU on the wall clock instead, the VM's stalls send it SAFE several times a run (stale
frames past max_frame_age_us, gaps past T_safe) and the RMS ends far from the in-process one; the
ECU's real-time supervision is what the fault matrix tests.

ECU config: ecu/config/rig.toml (Section 6's values) with two keys set for this run, as the
tier does for car.toml (suspension_inject.rig): max_frame_age_us raised to the tier's VM value and
sched_fifo_priority to the tier's. T_safe, the estimator's position_step_m (checked to be the
bench's encoder step, 1 / sprung_counts_per_metre of the calibration, as
suspension::table5::rig_ecu_config tells the in-process ECU) and every controller value are
rig.toml's. CANTEST_RIG_ECU_CONFIG=<file> runs another config and
CANTEST_RIG_LOCKSTEP_TIMEOUT_MS another timeout (diagnostics).
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import time
import tomllib
from pathlib import Path

import pytest

from canlib.paths import ARTIFACTS

from suspension_inject.capture import Candump
from suspension_inject.dbc import REPO_ROOT, message
from canlib.measure import record
from suspension_inject.rig import ECU_IF, ECU_MODE, PLANT_STATE, RT_PRIO, VM_MAX_FRAME_AGE_US, fifo_prefix
from suspension_inject.paths import binary

CALIBRATION = REPO_ROOT / "rig-bridge" / "config" / "sim-bench.toml"
RIG_TOML = REPO_ROOT / "ecu" / "config" / "rig.toml"
ROAD = "rig-3"
DURATION_S = 15.0  # Table 5's record (plant_emulator::passive::PAPER_RECORD_S), as tables --rig
LOCKSTEP_RESENDS = 0  # the ECU in lockstep answers every frame; nothing to re-send
LOCKSTEP_TIMEOUT_MS = int(os.environ.get("CANTEST_RIG_LOCKSTEP_TIMEOUT_MS", "100"))
START_WAIT_S = 120  # the bridge's wait for the ECU's first answer (the VM loads binaries slowly)
# RMS sprung acceleration relative to the in-process lockstep row; both runs are lockstep and
# deterministic (measured: within 0.14 % on every row, goal equal). The in-process row is read
# from `tables --rig`, printed to 4 decimals: up to 0.33 % of the smallest row (0.0152). A run in
# which the bridge timed out waiting for the ECU (a VM stall) is no longer deterministic and is
# held to STALLED_TOLERANCE.
TOLERANCE = 0.01
STALLED_TOLERANCE = 0.10
FLOOR = 0.90  # issue 7: RMS cut against passive
OUT = ARTIFACTS / "vcan" / "test_rig"
# tables --rig row labels (suspension::table5::Case::label) and the bridge's --actuator names
CASES = {"passive": "Passive", "dead-zone": "Dead-zone LDO-SMC", "hysteresis": "Hysteresis LDO-SMC",
         "dead-zone-inverse": "Dead-zone + inverse"}
# tables --rig columns in order (suspension::table5::format_rows) -> RideRow field
COLUMNS = [("peak accel", "peak_accel_mps2"), ("RMS accel", "rms_accel_mps2"), ("peak v", "peak_v"),
           ("RMS v", "rms_v"), ("peak xi", "peak_rsd"), ("peak psi", "peak_rtf"), ("RMS psi", "rms_rtf")]


@pytest.fixture(autouse=True)
def _needs_nodes():
    for b in ("ecu", "rig-bridge", "suspension"):
        if binary(b) is None:
            pytest.skip(f"the rig over vcan0 needs target/*/{b} (cargo build --release --workspace --bins)")


def parse_tables_rig(text: str) -> dict[str, dict[str, float]]:
    """Our values (not the paper's bracketed ones) of each row printed by `tables --rig`."""
    lines = text.splitlines()
    head = next((ln for ln in lines if "RMS accel" in ln), None)
    assert head is not None, f"no header in tables --rig output:\n{text}"
    pos = [head.find(name) for name, _ in COLUMNS]
    assert all(p >= 0 for p in pos) and pos == sorted(pos), f"unexpected columns: {head!r}"
    rows = {}
    for case, label in CASES.items():
        line = next((ln for ln in lines if ln.startswith(label)), None)
        assert line is not None, f"no {label!r} row in tables --rig output:\n{text}"
        pairs = re.findall(r"(\S+) \((\S+)\)", line[len(label):])
        assert len(pairs) == len(COLUMNS), f"{label}: {len(pairs)} columns: {line!r}"
        rows[case] = {f: (float("nan") if ours == "-" else float(ours)) for (_, f), (ours, _) in zip(COLUMNS, pairs)}
    return rows


@pytest.fixture(scope="module")
def inproc() -> dict[str, dict[str, float]]:
    """The in-process Table 5 run, from the real binary."""
    OUT.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    r = subprocess.run([binary("suspension"), "tables", "--rig"], capture_output=True, text=True,
                       timeout=600, cwd=REPO_ROOT)
    (OUT / "tables-rig.txt").write_text(r.stdout + r.stderr)
    assert r.returncode == 0, r.stderr[-2000:]
    rows = parse_tables_rig(r.stdout)
    record("rig_tables_inproc_wall_s", round(time.monotonic() - t0, 2))
    return rows


def rig_ecu_config(out_dir: Path, inverse: bool = False) -> Path:
    """ecu/config/rig.toml with the two keys of the module docstring set (a copy in out_dir)."""
    env = os.environ.get("CANTEST_RIG_ECU_CONFIG")
    if env:
        return REPO_ROOT / env
    cal = tomllib.loads(CALIBRATION.read_text())
    step = 1.0 / cal["encoders"]["sprung_counts_per_metre"]
    text = RIG_TOML.read_text()
    tables = tomllib.loads(text)
    shipped = tables.get("estimator", {}).get("position_step_m")
    assert shipped is not None and abs(shipped - step) <= 1e-12 * step, \
        f"{RIG_TOML} [estimator] position_step_m {shipped} is not the bench's encoder step {step}"
    for table, key in (("supervisor", "max_frame_age_us"),):
        assert key not in tables.get(table, {}), f"{RIG_TOML} sets [{table}] {key}: update this test"
    for table, line in (("supervisor", f"max_frame_age_us = {VM_MAX_FRAME_AGE_US}"),):
        if table in tables:
            text, n = re.subn(rf"(?m)^\[{table}\]\s*$", f"[{table}]\n{line}", text)
            assert n == 1, f"{RIG_TOML} has no single [{table}] table"
        else:  # the file leaves the whole table to car.toml's values
            text = text.rstrip("\n") + f"\n\n[{table}]\n{line}\n"
    text, n = re.subn(r"(?m)^sched_fifo_priority\s*=\s*\d+", f"sched_fifo_priority = {RT_PRIO}", text)
    assert n == 1, f"{RIG_TOML} has no single [realtime] sched_fifo_priority line"
    if inverse:  # the "Dead-zone + inverse" row: rig.toml's own [actuator_compensation], switched on
        text, n = re.subn(r'(?m)^kind = "none"$', 'kind = "dead-zone-inverse"', text)
        assert n == 1, f"{RIG_TOML} has no single [actuator_compensation] kind = \"none\" line"
    path = out_dir / "ecu-rig-vm.toml"
    path.write_text(f"# generated by tests/python/vcan/test_rig.py from {RIG_TOML.relative_to(REPO_ROOT)}\n" + text)
    chk = subprocess.run([binary("ecu"), "--check-config", str(path)], capture_output=True, text=True)
    assert chk.returncode == 0, chk.stdout + chk.stderr
    return path


def wait_for(log: Path, needle: str, proc: subprocess.Popen, timeout: float):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if needle in log.read_text(errors="replace"):
            return
        assert proc.poll() is None, f"exited with {proc.returncode}: {log.read_text()[-2000:]}"
        time.sleep(0.1)
    raise AssertionError(f"{needle!r} not in {log} after {timeout} s")


def bridge_argv(case: str, out: Path, timeout_ms: int) -> list[str]:
    return [*fifo_prefix(RT_PRIO - 5), str(binary("rig-bridge")), "--can", ECU_IF, "--calibration", str(CALIBRATION),
            "--bench", "sim", "--road", ROAD, "--actuator", {"passive": "ideal", "dead-zone-inverse": "dead-zone"}.get(case, case),
            "--timing", "lockstep", "--lockstep-timeout-ms", str(timeout_ms),
            "--lockstep-start-wait-ms", str(0 if case == "passive" else START_WAIT_S * 1000),
            "--lockstep-resends", str(0 if case == "passive" else LOCKSTEP_RESENDS),
            "--duration-s", str(DURATION_S), "--metrics", str(out / "bridge-metrics.json")]


def capture_summary(frames) -> dict:
    """What vcan0 carried: frame counts and the ECU's command modes after its first ACTIVE one."""
    sensor_id, cmd_id, status_id = (message(n).frame_id for n in ("SprungSensors", "ActuatorCommand", "PlantStatus"))
    modes = [f.decode().get("EcuMode") for f in frames if f.id == cmd_id]
    first = next((i for i, m in enumerate(modes) if m == ECU_MODE["ACTIVE"]), None)
    name = {v: k for k, v in ECU_MODE.items()}
    after = {}
    for m in modes[first:] if first is not None else []:
        after[name.get(m, str(m))] = after.get(name.get(m, str(m)), 0) + 1
    status = [f.decode() for f in frames if f.id == status_id]
    state = {v: k for k, v in PLANT_STATE.items()}
    return {"sensor_frames": sum(1 for f in frames if f.id == sensor_id), "command_frames": len(modes),
            "command_modes_after_first_active": after,
            "last_plant_state": state.get(status[-1].get("PlantState")) if status else None}


def ecu_counters(log: Path) -> dict:
    """The ECU's final counters (its `stopped:` log line: frames, good, rejected, overruns...)."""
    line = next((ln for ln in reversed(log.read_text(errors="replace").splitlines()) if "stopped:" in ln), "")
    line = re.sub(r"\x1b\[[0-9;]*m", "", line)
    return {k: float(v) if "." in v else int(v) for k, v in re.findall(r"(\w+)=([0-9.]+)", line)}


def run_case(case: str) -> dict:
    out = OUT / case
    out.mkdir(parents=True, exist_ok=True)
    for f in out.glob("*"):
        f.unlink()
    cap = Candump(out / "candump.log", [ECU_IF])
    ecu = None
    ecu_rc = bridge_rc = bridge = None
    t0 = time.monotonic()
    bridge_log = out / "bridge.log"
    try:
        # The bridge first: cycle 0 waits (START_WAIT_S) for the ECU's first answer, re-sending
        # its sensor frame every lockstep timeout, so the ECU sees frames from its first moment
        # (started first, it would see none for T_safe and begin in SAFE).
        with open(bridge_log, "wb") as lf:
            bridge = subprocess.Popen(bridge_argv(case, out, 0 if case == "passive" else LOCKSTEP_TIMEOUT_MS),
                                      stdout=lf, stderr=subprocess.STDOUT, cwd=REPO_ROOT)
        if case != "passive":
            wait_for(bridge_log, "running on", bridge, 60)
            ecu_log = out / "ecu.log"
            with open(ecu_log, "wb") as lf:
                ecu = subprocess.Popen([binary("ecu"), "--can", ECU_IF, "--config", str(rig_ecu_config(out, case == "dead-zone-inverse")),
                                        "--timing", "lockstep"],
                                       stdout=lf, stderr=subprocess.STDOUT, cwd=REPO_ROOT)
        bridge_rc = bridge.wait(900)
        bridge_wall = time.monotonic() - t0
    finally:
        for p in (bridge, ecu):
            if p is not None and p.poll() is None:
                p.terminate()
                try:
                    p.wait(20)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
        if ecu is not None:
            ecu_rc = ecu.returncode
        frames = cap.stop()
    assert bridge_rc == 0, f"rig-bridge exit status {bridge_rc}: {bridge_log.read_text()[-2000:]}"
    if ecu is not None:
        assert ecu_rc == 0, f"ecu exit status {ecu_rc}: {(out / 'ecu.log').read_text()[-2000:]}"
    m = json.loads((out / "bridge-metrics.json").read_text())
    return {"row": m["summary"]["row"], "shell": m["shell"], "bridge": m["summary"]["bridge"],
            "ecu": ecu_counters(out / "ecu.log") if ecu is not None else None,
            "capture": capture_summary(frames), "bridge_wall_s": round(bridge_wall, 1),
            "case_wall_s": round(time.monotonic() - t0, 1)}


_VCAN: dict[str, dict] = {}


def vcan_run(case: str) -> dict:
    if case not in _VCAN:
        _VCAN[case] = run_case(case)
    return _VCAN[case]


@pytest.mark.parametrize("case", ["passive", "dead-zone", "hysteresis", "dead-zone-inverse"])
def test_rig_table5_vcan0_vs_inproc(case, inproc):
    res = vcan_run(case)
    a, b = res["row"]["rms_accel_mps2"], inproc[case]["rms_accel_mps2"]
    rel = (a - b) / b
    report = {"rms_accel_vcan0": a, "rms_accel_inproc": b, "rel": round(rel, 4),
              **{k: res["row"][k] for k in ("peak_accel_mps2", "rms_v", "peak_v")},
              "inproc": {k: inproc[case][k] for k in ("peak_accel_mps2", "rms_v", "peak_v")},
              "shell": res["shell"], "capture": res["capture"], "bridge_wall_s": res["bridge_wall_s"],
              "case_wall_s": res["case_wall_s"], "rejected_commands": res["bridge"]["rejected_commands"],
              "ecu": res["ecu"]}
    if case != "passive":
        p_v = vcan_run("passive")["row"]["rms_accel_mps2"]
        report["rms_cut_vcan0"] = round(1 - a / p_v, 4)
        report["rms_cut_inproc"] = round(1 - b / inproc["passive"]["rms_accel_mps2"], 4)
    record(f"rig_table5_{case}_vcan0_vs_inproc", report)
    print(f"\nrig {case}: RMS sprung accel vcan0 {a:.4f} m/s^2, in-process {b:.4f} m/s^2 ({rel * 100:+.1f} %)"
          + (f"; RMS cut vs passive vcan0 {report['rms_cut_vcan0'] * 100:.1f} %, in-process "
             f"{report['rms_cut_inproc'] * 100:.1f} %" if case != "passive" else "")
          + f"; {res['shell']['cycles']} cycles, {res['shell']['lockstep_timeouts']} lockstep timeouts, "
          f"bridge {res['bridge_wall_s']} s wall")
    assert res["shell"]["cycles"] == round(DURATION_S * 1000), res["shell"]
    assert res["shell"]["final_status_sent"], res["shell"]
    # candump in the VM drops frames when the run goes fast; judge the capture only when whole.
    if res["capture"]["sensor_frames"] == res["shell"]["cycles"] + res["shell"]["resends"]:
        assert res["capture"]["last_plant_state"] == "STOPPED", res["capture"]
    tol = TOLERANCE if res["shell"]["lockstep_timeouts"] == 0 else STALLED_TOLERANCE
    assert abs(rel) <= tol, f"RMS sprung accel over vcan0 beyond {tol * 100:.1f} % of the in-process run: {report}"
    if case in ("hysteresis", "dead-zone-inverse"):
        assert report["rms_cut_vcan0"] >= FLOOR, f"RMS cut vs passive over vcan0 below {FLOOR * 100:.0f} %: {report}"
