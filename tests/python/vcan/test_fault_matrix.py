"""The fault matrix of issue 6 against the real ECU and plant binaries on vcan.

Each test starts both nodes (plant on vcan1, ECU on vcan0, can-gw between them), waits for
ACTIVE / RUNNING, applies one fault, and judges the candump capture (kept in
tests/artifacts/vcan/<test>/candump.log). Pass criteria, for every test:
  - no command is computed from an invalid or stale sensor frame: a command with v != 0 (ACTIVE,
    or DEGRADED holding the last good command for at most K cycles, issue 4) echoes a valid
    frame received at most T_safe + one cycle before it; v != 0 in any other mode is a
    violation (Analysis.commands_from_bad_frames states the rule in full);
  - if valid sensor data stopped for longer than T_safe + one cycle while an ECU was running,
    the ECU shows SAFE within T_safe + one cycle of the last valid frame (+ one EcuStatus
    period when only the status frame shows it);
  - the ECU is ACTIVE again within RECOVER_S after clean data returns (after a restart: after
    the new process's first frame on the bus);
  - the plant shows CMD_TIMEOUT (zero force) within its command timeout (+ one PlantStatus
    period) whenever commands stop (in lockstep timing, counted in the plant's cycles);
  - no process crashes (exit status 0 on the final SIGTERM, or the intended signal).
T_safe, the cycle and the command timeout are the DBC's E2ETimeoutMs / GenMsgCycleTime.
Issue 18's rows (frames that pass E2E with wrong values, a second sender) add their own
criteria: see _safety_criteria.

Timing: CI runs this in the steady-clock VM (tests/vm/run.sh --steady-clock; scripts/test.sh),
whose guest clock counts emulated instructions, so the host's stalls do not show in guest time:
there both nodes run in real time and the ECU runs car.toml's own supervision values (only its
SCHED_FIFO priority is set; suspension_inject.rig). In the default two-vCPU VM, and natively unless
CANTEST_TIMING=realtime is set, the plant runs in lockstep (scenarios/vcan-faults.toml) and the
ECU's frame age and missed-cycle slack are raised (suspension_inject.rig): that VM's guest clock runs on
through multi-ms emulator stalls (tests/vm/stall-probe.sh measures them), and 14-17 of the 18
faults passed per run there.
"""

from __future__ import annotations

import json
import signal
import subprocess
import time

import pytest

from canlib.paths import ARTIFACTS
from suspension_inject.dbc import DB, e2e_spec, message
from canlib.measure import record
from canlib.report import record_fault
from suspension_inject.rig import (COMMAND, ECU_IF, ECU_MODE, ECU_SAFETY, ECU_STATE, ECU_STATUS, PLANT_IF, PLANT_STATE,
                        PLANT_STATUS, PLAUSIBILITY_FLAGS, RT_PRIO, SAFETY_REASON, SENSOR, Analysis, Rig, binary,
                        fifo_prefix, missing_prerequisites)

pytestmark = pytest.mark.faults

RECOVER_S = 3.0
START_S = 30.0  # the VM is slow to start processes
SENS = e2e_spec(SENSOR)
CMD = e2e_spec(COMMAND)
T_SAFE = SENS.timeout_ms / 1000.0
CYCLE = SENS.cycle_ms / 1000.0
T_CMD = CMD.timeout_ms / 1000.0
ECU_STATUS_PERIOD = e2e_spec(ECU_STATUS).cycle_ms / 1000.0
ECU_SAFETY_PERIOD = e2e_spec(ECU_SAFETY).cycle_ms / 1000.0
PLANT_STATUS_PERIOD = e2e_spec(PLANT_STATUS).cycle_ms / 1000.0


@pytest.fixture(autouse=True)
def _needs_nodes():
    why = missing_prerequisites()
    if why:
        pytest.skip(f"fault matrix needs the real nodes: {why}")


@pytest.fixture
def artifact_dir(request):
    d = ARTIFACTS / "vcan" / request.node.name.replace("/", "_").replace("[", "-").replace("]", "")
    d.mkdir(parents=True, exist_ok=True)
    for f in d.glob("*"):
        f.unlink()
    return d


def _started(rig: Rig):
    rig.start()
    rig.wait_plant("RUNNING", START_S)
    rig.wait_ecu("ACTIVE", START_S)
    rig.sleep(0.5)


def _judge(rig: Rig, fault: str, t_fault0: float, t_fault1: float, expect_detect: bool, note: str = "",
           expect_plant_timeout: bool = False, allow_exit: dict | None = None,
           detect_before: float | None = None, an: Analysis | None = None, extra: dict | None = None,
           extra_problems: list[str] | None = None) -> dict:
    """The common criteria (module docstring); `extra` adds fields to the row and
    `extra_problems` failed criteria of the test's own (both recorded in the fault matrix)."""
    an = an or Analysis(rig)
    problems = []
    # 1. no command from an invalid or stale frame
    bad_cmds = an.commands_from_bad_frames()
    if bad_cmds:
        problems.append(f"{len(bad_cmds)} commands from invalid/stale frames, first {bad_cmds[:2]}")
    # 2. SAFE when valid data stopped for longer than T_safe + 1 cycle
    # (only gaps during which an ECU process was running: a killed ECU cannot show SAFE)
    valid = [t for t in an.valid_sensor_times() if t_fault0 - 0.2 <= t <= t_fault1 + 0.5]
    alive = an.ecu_alive()
    gaps = [(b - a, a) for a, b in zip(valid, valid[1:])
            if any(s <= a and a + T_SAFE + CYCLE <= e for s, e in alive)]
    gap, t_last = max(gaps) if gaps else (None, None)
    safe_ms = None
    if gap is not None and gap > T_SAFE + CYCLE:
        t_safe, via = an.ecu_first_safe(t_last)
        allowed = T_SAFE + CYCLE + (ECU_STATUS_PERIOD if via == "status" else 0.0)
        if t_safe is None:
            problems.append(f"valid sensor data stopped {gap * 1e3:.1f} ms, ECU never showed SAFE")
        else:
            safe_ms = (t_safe - t_last) * 1e3
            if t_safe - t_last > allowed:
                problems.append(f"SAFE after {safe_ms:.1f} ms (via {via}), allowed {allowed * 1e3:.0f} ms")
    # detection
    t_det = an.ecu_first_detect(t_fault0)
    # (detect_before: a detection only counts before then, e.g. before a restarted ECU's first
    # frame, whose INIT status is no detection by the ECU that was killed)
    detected = t_det is not None and (t_det < detect_before if detect_before is not None else t_det <= t_fault1 + 1.0)
    if expect_detect and not detected:
        problems.append("fault not detected by the ECU")
    det_ms = (t_det - t_fault0) * 1e3 if detected else None
    # 3. recovery
    t_clean = next((t for t in an.valid_sensor_times() if t > t_fault1), None)
    t_act = an.ecu_active_after(t_fault1) if t_clean is not None else None
    rec_ms = (t_act - t_fault1) * 1e3 if t_act is not None else None
    if t_act is None or t_act - t_fault1 > RECOVER_S:
        problems.append(f"ECU not ACTIVE within {RECOVER_S} s after the fault ended")
    # 4. plant zero force when commands stop
    plant_ms = None
    if expect_plant_timeout:
        # the last command that reached the plant (vcan1) before its first CMD_TIMEOUT status
        timed_out = lambda s: s["PlantState"] == PLANT_STATE["CMD_TIMEOUT"] or s["FlagCmdTimeout"]  # noqa: E731
        t_first_to = an.plant_first(timed_out, t_fault0)
        cmds = [f.t for f in rig.on(PLANT_IF, COMMAND) if t_fault0 - 0.2 <= f.t <= (t_first_to or t_fault0)]
        t_last_cmd = max(cmds or [t_fault0])
        t_to = an.plant_first(timed_out, t_last_cmd)
        if t_to is None:
            problems.append("plant never showed CMD_TIMEOUT")
        else:
            # In lockstep the plant's clock is its cycle count: the command timeout is judged
            # in virtual time, the plant's sensor frames (one per cycle) between the last
            # command and the first CMD_TIMEOUT status; in real time, on capture timestamps.
            wall_ms = (t_to - t_last_cmd) * 1e3
            if rig.timing == "lockstep":
                cycles = sum(1 for f in rig.on(PLANT_IF, SENSOR) if t_last_cmd < f.t <= t_to)
                plant_ms = cycles * CYCLE * 1e3
                what = f"{plant_ms:.0f} ms virtual ({cycles} cycles; {wall_ms:.1f} ms wall)"
            else:
                plant_ms = wall_ms
                what = f"{plant_ms:.1f} ms"
            note = f"{note}; plant CMD_TIMEOUT after {what}" if note else f"plant CMD_TIMEOUT after {what}"
            # The plant checks its watchdog once per cycle and reports it in the next status
            # frame: the timeout, then up to one cycle, then up to one status period.
            bound = T_CMD + CYCLE + PLANT_STATUS_PERIOD
            if plant_ms / 1e3 > bound + 1e-9:
                problems.append(f"plant CMD_TIMEOUT after {what} > {bound * 1e3:.0f}")
    # 5. no crash
    allow_exit = allow_exit or {}
    for name, codes in rig.exits.items():
        for rc in codes:
            if rc != 0 and rc not in allow_exit.get(name, ()):
                problems.append(f"{name} exit status {rc}")
    rejected = an.rejected_between(t_fault0 - 0.05, t_fault1 + 0.3)
    # diagnostic, not a criterion: the longest time no node sent anything around the fault
    # (the emulated VM standing still; a violation inside or right after one is the VM's)
    silences = an.bus_silences(t_fault0 - 0.2, t_fault1 + 0.5)
    longest = max(silences, key=lambda s: s[1]) if silences else None
    if longest:
        note = f"{note}; longest bus silence {longest[1] * 1e3:.1f} ms" if note else \
            f"longest bus silence {longest[1] * 1e3:.1f} ms"
    # the ECU's own count of cycles that overran a period (EcuStats, 100 ms): in the VM these
    # are the ECU process descheduled, the cause of frames it rejects as stale
    stats_id = message("EcuStats").frame_id
    overruns = [f.decode()["OverrunsTotal"] for f in rig.frames if f.channel == ECU_IF and f.id == stats_id]
    if overruns:
        note = f"{note}; ECU overruns in the test {max(overruns) - min(overruns)}" if note else \
            f"ECU overruns in the test {max(overruns) - min(overruns)}"
    problems.extend(extra_problems or [])
    row = {"fault": fault, "detected": detected, "detection_ms": det_ms, "recovery_ms": rec_ms,
           "rejected": rejected, "safe_ms": safe_ms, "max_valid_gap_ms": gap * 1e3 if gap else None,
           "plant_timeout_ms": plant_ms, "max_bus_silence_ms": longest[1] * 1e3 if longest else None,
           **(extra or {}),
           "passed": not problems,
           "note": "; ".join(p for p in [note] + problems if p)}
    record_fault(row)
    (rig.dir / "verdict.txt").write_text("\n".join(problems) or "pass")
    return row


DELAYED_S = 0.5e-3  # a sensor frame this much later on the ECU's side than on the plant's is delayed


def _delay_onset(rig: Rig, on: dict) -> float:
    """When the netem delay took hold, from the capture: the plant-side time of the first sensor
    frame in the `tc` call's window [t_rx, t_rx_by] that reached the ECU's side delayed (frames
    matched by payload; counter and CRC make them distinct). The window's start if none is."""
    sent = {f.data: f.t for f in rig.on(PLANT_IF, SENSOR)}
    lagged = sorted(sent[f.data] for f in rig.on(ECU_IF, SENSOR)
                    if f.data in sent and on["t_rx"] <= sent[f.data] <= on["t_rx_by"] + 0.05
                    and f.t - sent[f.data] > DELAYED_S)
    return lagged[0] if lagged else on["t_rx"]


def _sensor_fault(artifact_dir, fault: str, cmd: dict, expect_detect=True, settle=1.0):
    with Rig(artifact_dir) as rig:
        _started(rig)
        res = rig.fault(cmd)
        rig.sleep(settle + RECOVER_S / 2)
    affected = [a["t_rx"] for a in res["affected"]]
    t0 = min(affected) if affected else res["t_start"]
    t1 = max(affected) if affected else res["t_end"]
    note = f"{len(affected)} frames affected"
    if cmd["op"] == "delay":
        t0 = _delay_onset(rig, res["affected"][0])
        note = f"delay from {(t0 - res['affected'][0]['t_rx']) * 1e3:.0f} ms into the tc call"
    row = _judge(rig, fault, t0, t1, expect_detect, note=note)
    assert row["passed"], row["note"]


def test_sensor_loss_1_frame(artifact_dir):
    _sensor_fault(artifact_dir, "sensor loss 1 frame", {"op": "drop", "count": 1})


def test_sensor_loss_burst_3(artifact_dir):
    _sensor_fault(artifact_dir, "sensor loss burst of 3", {"op": "drop", "count": 3})


def test_sensor_loss_20ms(artifact_dir):
    _sensor_fault(artifact_dir, "sensor loss 20 ms", {"op": "drop_for", "ms": 20})


def test_sensor_loss_10pct_random(artifact_dir):
    _sensor_fault(artifact_dir, "sensor loss 10 % random (1 s)", {"op": "drop_random", "p": 0.1, "ms": 1000, "seed": 6})


def test_sensor_delay_2ms(artifact_dir):
    _sensor_fault(artifact_dir, "sensor delay 2 ms (1 s)", {"op": "delay", "ms": 2, "for_ms": 1000},
                  expect_detect=False)


def test_sensor_delay_5ms_jitter(artifact_dir):
    _sensor_fault(artifact_dir, "sensor delay 0-5 ms jitter (1 s)",
                  {"op": "delay", "ms": 0, "jitter_ms": 5, "for_ms": 1000, "seed": 3})


def test_crc_corruption(artifact_dir):
    _sensor_fault(artifact_dir, "CRC corruption (5 frames)", {"op": "corrupt", "count": 5, "byte": 3, "xor": 0x10})


def test_counter_stuck(artifact_dir):
    _sensor_fault(artifact_dir, "counter stuck 20 ms", {"op": "counter_stuck", "ms": 20})


def test_counter_jump(artifact_dir):
    _sensor_fault(artifact_dir, "counter jump (+8)", {"op": "counter_jump", "by": 8})


def test_wrong_dlc(artifact_dir):
    _sensor_fault(artifact_dir, "wrong DLC (5 frames)", {"op": "dlc", "count": 5, "dlc": SENS.dlc - 1})


def test_out_of_range_value(artifact_dir):
    sig = message(SENSOR).get_signal_by_name("SprungPosition")
    beyond = sig.maximum + 20 * sig.scale  # representable in the bits, outside the DBC range
    _sensor_fault(artifact_dir, "out-of-range position (5 frames)",
                  {"op": "set_signal", "count": 5, "signal": "SprungPosition", "value": beyond})


def test_unknown_id_flood(artifact_dir):
    """Unknown-id frames on the ECU's bus at >= 90 % of a 500 kbit/s bus for 1 s: the ECU
    keeps ACTIVE and answers (>= 95 % of valid sensor frames answered).

    vcan has no bitrate, so the load is computed: frames seen in the capture times the DBC bit
    length of a worst-case stuffed 8-byte standard frame, over the flood's span. The flood is
    `canproto flood` (95 % asked), which paces against absolute time: Python could not pace
    3,300+ frames/s in the emulated VM (it reached 76 %), and can-utils' cangen, which sleeps a
    fixed gap after each burst, reached only 26-60 % there (every late wake-up is lost)."""
    bits = 8 * 8 + 47 + (34 + 8 * 8 - 1) // 4  # worst-case stuffed 8-byte standard frame
    unknown = 0x7FE
    assert unknown not in [m.frame_id for m in DB.messages]
    with Rig(artifact_dir) as rig:
        _started(rig)
        t0 = time.time()
        rig.event("flood start")
        flood = subprocess.run([binary("canproto"), "flood", "--iface", ECU_IF, "--id", f"{unknown:03X}",
                                "--dlc", "8", "--load", "0.95", "--duration-s", "1"],
                               check=True, timeout=60, capture_output=True, text=True)
        (rig.dir / "flood.txt").write_text(flood.stdout + flood.stderr)
        t1 = time.time()
        rig.event("flood end")
        rig.sleep(RECOVER_S / 2)
    an = Analysis(rig)
    flood = [f for f in rig.frames if f.channel == ECU_IF and f.id == unknown]
    span = (flood[-1].t - flood[0].t) if len(flood) > 1 else 0.0
    load = len(flood) * bits / span / 500_000 if span > 0 else 0.0
    t0, t1 = (flood[0].t, flood[-1].t) if flood else (t0, t1)
    valid = [f for f, v in an.sensors if v == "ok" and t0 <= f.t <= t1]
    answered = [f for f, s in an.commands if t0 <= f.t <= t1 + 0.01]
    ratio = len(answered) / max(1, len(valid))
    row = _judge(rig, "unknown-id flood", t0, t1, expect_detect=False,
                 note=f"flood {len(flood)} frames in {span * 1e3:.0f} ms, {load * 100:.0f} % of 500 kbit/s; "
                      f"{ratio * 100:.0f} % answered")
    assert load >= 0.9, f"flood reached only {load * 100:.0f} % of the bus in this VM (goal >= 90 %)"
    assert ratio >= 0.95, f"only {ratio * 100:.0f} % of sensor frames answered during the flood"
    assert row["passed"], row["note"]


def test_spoofed_actuator_command(artifact_dir):
    """A third node sends valid-CRC ActuatorCommand frames with its own counter sequence on the
    plant's bus: the plant must flag FlagSpoofDetected."""
    with Rig(artifact_dir) as rig:
        _started(rig)
        frames = [(CMD.frame_id, CMD.encode({"EcuMode": ECU_MODE["ACTIVE"], "SensorCounterEcho": 0,
                                              "ControlInput": 500.0}, counter=(7 * i) & 0x0F)) for i in range(200)]
        t0 = time.time()
        rig.inject(PLANT_IF, frames, 1000)
        t1 = time.time()
        rig.sleep(RECOVER_S / 2)
    an = Analysis(rig)
    t_flag = an.plant_first(lambda s: s["FlagSpoofDetected"] == 1, t0)
    row = _judge(rig, "spoofed actuator command", t0, t1, expect_detect=False,
                 note=f"plant spoof flag {'after %.1f ms' % ((t_flag - t0) * 1e3) if t_flag else 'never'}")
    assert t_flag is not None and t_flag <= t1 + 0.1, "plant did not flag the conflicting counter sequence"
    assert row["passed"], row["note"]


def test_command_loss_toward_plant(artifact_dir):
    with Rig(artifact_dir) as rig:
        _started(rig)
        t0 = time.time()
        rig.route(ECU_IF, PLANT_IF, CMD.frame_id, False)
        rig.sleep(0.1)
        rig.route(ECU_IF, PLANT_IF, CMD.frame_id, True)
        t1 = time.time()
        rig.sleep(RECOVER_S / 2)
    an = Analysis(rig)
    t_run = an.plant_first(lambda s: s["PlantState"] == PLANT_STATE["RUNNING"] and not s["FlagCmdTimeout"], t1)
    row = _judge(rig, "command loss toward plant 100 ms", t0, t1, expect_detect=False, expect_plant_timeout=True,
                 note=f"plant RUNNING again {'after %.0f ms' % ((t_run - t1) * 1e3) if t_run else 'never'}")
    assert t_run is not None, "plant did not return to RUNNING"
    assert row["passed"], row["note"]


def _restarted_on_bus(rig: Rig, t_stop: float) -> float:
    """End of an ECU-stop fault: the restarted ECU's first frame on the bus. Starting a 30 MB
    binary over the VM's 9p share takes seconds; the ECU's recovery is judged from the moment
    the new process is on the bus (recovery_ms then includes its INIT -> ACTIVE)."""
    starts = [s for s, _e in Analysis(rig).ecu_alive() if s > t_stop]
    assert starts, "the restarted ECU never appeared on the bus"
    return starts[0]


def test_ecu_killed(artifact_dir):
    with Rig(artifact_dir) as rig:
        _started(rig)
        t0 = time.time()
        rig.stop_node("ecu", signal.SIGKILL)
        rig.sleep(0.5)
        rig.start_ecu()  # so the recovery criterion is judged too
        rig.wait_ecu("ACTIVE", START_S)
        rig.sleep(0.5)
    t1 = _restarted_on_bus(rig, t0)
    row = _judge(rig, "ECU killed (SIGKILL), restarted", t0, t1, expect_detect=False, expect_plant_timeout=True,
                 allow_exit={"ecu": (-signal.SIGKILL,)}, detect_before=t1)
    assert row["passed"], row["note"]


def test_ecu_restarted(artifact_dir):
    with Rig(artifact_dir) as rig:
        _started(rig)
        t0 = time.time()
        rc = rig.stop_node("ecu", signal.SIGTERM)
        rig.start_ecu()
        rig.wait_ecu("ACTIVE", START_S)
        rig.sleep(0.5)
    t1 = _restarted_on_bus(rig, t0)
    row = _judge(rig, "ECU restarted (SIGTERM + start)", t0, t1, expect_detect=False, expect_plant_timeout=True,
                 note=f"ECU exit {rc}")
    assert row["passed"], row["note"]


def test_plant_restarted(artifact_dir):
    with Rig(artifact_dir) as rig:
        _started(rig)
        t0 = time.time()
        rig.stop_node("plant", signal.SIGTERM)
        rig.sleep(0.2)
        rig.start_plant()
        rig.wait_plant("RUNNING", START_S)
        t1 = time.time()
        rig.sleep(RECOVER_S / 2)
    row = _judge(rig, "plant restarted", t0, t1, expect_detect=True)
    assert row["passed"], row["note"]


def test_ecu_sigterm(artifact_dir):
    """SIGTERM: the ECU leaves cleanly (exit 0) and the plant goes to zero force."""
    with Rig(artifact_dir) as rig:
        _started(rig)
        t0 = time.time()
        rc = rig.stop_node("ecu", signal.SIGTERM)
        rig.sleep(0.3)
        t_stopped = time.time()
        rig.start_ecu()
        rig.wait_ecu("ACTIVE", START_S)
        rig.sleep(0.3)
    an = Analysis(rig)
    last_cmds = [s for f, s in an.commands if t0 - 0.05 <= f.t <= t_stopped]
    t1 = _restarted_on_bus(rig, t0)
    row = _judge(rig, "ECU stopped with SIGTERM", t0, t1, expect_detect=False, expect_plant_timeout=True,
                 note=f"exit {rc}; last command mode {last_cmds[-1]['EcuMode'] if last_cmds else '-'}")
    assert rc == 0, f"ECU exit status {rc} on SIGTERM"
    assert row["passed"], row["note"]


def test_reaction_latency(artifact_dir):
    """ECU reaction latency on vcan0 (sensor frame in -> command out, candump timestamps) over
    5 s of clean running, recorded beside the kernel round trips of this same VM run."""
    with Rig(artifact_dir) as rig:
        _started(rig)
        t0 = time.time()
        rig.sleep(5.0)
        t1 = time.time()
    an = Analysis(rig)
    lat = an.reaction_latency(t0, t1)
    valid = [f for f, v in an.sensors if v == "ok" and t0 <= f.t <= t1]
    rate = len(valid) / (t1 - t0)
    record("ecu_reaction_latency", {**lat, "sensor_rate_hz": round(rate, 1)})
    assert lat["n"] > 0.5 * len(valid), lat
    assert not an.commands_from_bad_frames()




# -- issue 18: plausibility and second-sender faults ------------------------------------------
# Frames that pass E2E but carry wrong values, or come from a third node: the ECU must go SAFE
# (EcuStatus; EcuSafety says why), compute no command from such a frame once it has detected
# them, and be ACTIVE again within RECOVER_S after the fault (its monitors hold SAFE for their
# recovery time, about 1 s, first).
PASSIVE_RMS_ROAD1 = 0.2233  # m/s^2, the paper's passive sprung-acceleration RMS on road 1 (Table 2)
FORGE_S = 3.0
# The forged frames carry the genuine frame's values (no --set): plausible to every monitor, so
# only the second-sender detector can see them (a wrong value is the plausibility monitor's;
# both together: `cargo run --release -- faults`).
STUCK_FRAMES = 2000


def _safety_criteria(an: Analysis, t0: float, t1: float, reason: str, flags: tuple[str, ...],
                     foreign: list) -> tuple[dict, list[str]]:
    """The issue-18 criteria over a fault from t0 to t1 (capture times on the ECU's side) whose
    frames on vcan0 are `foreign` (forged or rewritten):
      - the ECU shows SAFE (a SAFE command or EcuStatus) by t1, and EcuStatus shows SAFE;
      - EcuSafety says why: SafetyReason `reason` or one of `flags` set, by one EcuSafety
        period after the first SAFE;
      - no command with v != 0 in ACTIVE/DEGRADED computed from a foreign frame after SAFE;
      - the true RMS sprung acceleration (plant trace) from t0 to SAFE (t1 when undetected) is
        not above passive's on road 1.
    Returns (fields for the row, failed criteria)."""
    problems = []
    t_safe, via = an.ecu_first_safe(t0)
    if t_safe is not None and t_safe > t1:
        t_safe, via = None, None
    t_status = an.first(an.ecu_status, lambda s: s["EcuState"] == ECU_STATE["SAFE"], t0,
                        t1 + 2 * ECU_STATUS_PERIOD)
    to_safe_ms = (t_safe - t0) * 1e3 if t_safe is not None else None
    if t_safe is None:
        problems.append(f"not detected: no SAFE between the fault's first frame and its end ({(t1 - t0) * 1e3:.0f} ms)")
    elif t_status is None:
        problems.append(f"SAFE commands after {to_safe_ms:.1f} ms but EcuStatus never showed SAFE")
    want = SAFETY_REASON[reason]
    why = lambda s: s["SafetyReason"] == want or any(s[f] for f in flags)  # noqa: E731
    if not an.ecu_safety:
        problems.append(f"no {ECU_SAFETY} frame (0x{message(ECU_SAFETY).frame_id:03X}) from the ECU")
        t_why, got = None, None
    else:
        t_why = an.ecu_first_safety(why, t0, (t_safe or t1) + 2 * ECU_SAFETY_PERIOD)
        got = next((s for f, s in an.ecu_safety if f.t == t_why), None) if t_why is not None else None
        if t_why is None:
            seen = sorted({(s["SafetyReason"], *(f for f in flags if s[f])) for f, s in an.ecu_safety if t0 <= f.t <= t1})
            problems.append(f"{ECU_SAFETY} never showed SafetyReason {reason} or {'/'.join(flags)} "
                            f"(reasons/flags seen in the fault: {seen or 'none'})")
    labels = {v: k for k, v in SAFETY_REASON.items()}
    # commands computed from foreign frames: after SAFE the criterion; when undetected, counted
    forged_cmds = an.commands_from(foreign, t_safe if t_safe is not None else t0)
    before_safe = len(an.commands_from(foreign, t0)) - len(forged_cmds) if t_safe is not None else None
    if t_safe is not None and forged_cmds:
        problems.append(f"{len(forged_cmds)} commands from forged/rewritten frames after SAFE, first {forged_cmds[:2]}")
    elif t_safe is None and forged_cmds:
        problems.append(f"{len(forged_cmds)} commands computed from the {len(foreign)} forged/rewritten frames")
    ids = {id(f) for f in foreign}
    accepted = sum(1 for f, r in an.judged if r.accepted and id(f) in ids)
    # (from the plant-side frame of the first faulty sample, half a cycle before it reached
    # vcan0, and at least one cycle: a detection on the first frame leaves no other)
    t_end = t_safe if t_safe is not None else t1
    truth = an.true_sprung_rms(t0 - CYCLE / 2, max(t_end, t0 + CYCLE))
    if "error" in truth:
        problems.append(f"true RMS sprung acceleration unknown: {truth['error']}")
    elif truth["rms"] > PASSIVE_RMS_ROAD1:
        problems.append(f"true RMS sprung acceleration while undetected {truth['rms']:.4f} m/s^2 "
                        f"> passive {PASSIVE_RMS_ROAD1} ({truth['n']} cycles)")
    before = an.true_sprung_rms(t0 - 1.0, t0)
    extra = {"time_to_safe_ms": to_safe_ms, "safe_via": via, "foreign_frames": len(foreign),
             "foreign_accepted": accepted, "forged_cmds": len(forged_cmds), "forged_cmds_before_safe": before_safe,
             "safety_reason": labels.get(got["SafetyReason"]) if got else None,
             "safety_flags": [f for f in flags if got[f]] if got else [],
             "true_rms_mps2": truth.get("rms"), "true_rms_before_mps2": before.get("rms"),
             "passive_rms_mps2": PASSIVE_RMS_ROAD1}
    return extra, problems


def _note(extra: dict) -> str:
    fmt = lambda v, f: "-" if v is None else format(v, f)  # noqa: E731
    return (f"{extra['foreign_frames']} foreign frames ({extra['foreign_accepted']} E2E-accepted); "
            f"SAFE after {fmt(extra['time_to_safe_ms'], '.1f')} ms; commands from them "
            f"{extra['forged_cmds']} after SAFE (or, undetected, in all), {fmt(extra['forged_cmds_before_safe'], 'd')} before; "
            f"true RMS {fmt(extra['true_rms_mps2'], '.4f')} m/s^2 (1 s before {fmt(extra['true_rms_before_mps2'], '.4f')})")


def _second_sender(artifact_dir, fault: str, mode: str):
    """`canproto forge` on the ECU's bus for FORGE_S with the genuine values; the forged frames
    are those on vcan0 the plant never sent."""
    with Rig(artifact_dir, plant_trace=True) as rig:
        _started(rig)
        rig.event(f"forge start {mode}")
        # as fast as the plant, below the ECU: an attacker's node on the bus
        argv = [*fifo_prefix(max(1, RT_PRIO - 5) if RT_PRIO > 0 else 0), binary("canproto"), "forge",
                "--iface", ECU_IF, "--message", SENSOR, "--mode", mode, "--duration-s", str(FORGE_S)]
        forge = subprocess.run([str(a) for a in argv], timeout=60, capture_output=True, text=True)
        rig.event("forge end")
        (rig.dir / "forge.txt").write_text(forge.stdout + forge.stderr)
        rig.sleep(RECOVER_S)
    assert forge.returncode == 0, f"canproto forge exit {forge.returncode}: {forge.stderr.strip()}"
    summary = json.loads(forge.stdout.strip().splitlines()[-1])
    an = Analysis(rig)
    forged = an.foreign_sensor_frames()
    assert forged, f"no forged frame on {ECU_IF} (forge: {summary})"
    t0, t1 = forged[0].t, forged[-1].t
    extra, problems = _safety_criteria(an, t0, t1, "SECOND_SENDER", ("FlagSecondSender",), forged)
    extra["forge"] = {k: summary.get(k) for k in ("genuine_seen", "forged_sent", "queue_full")}
    row = _judge(rig, fault, t0, t1, expect_detect=True, an=an, extra=extra, extra_problems=problems,
                 note=f"forge sent {summary.get('forged_sent')}; " + _note(extra))
    assert row["passed"], row["note"]


def test_second_sender_answers_each_frame(artifact_dir):
    _second_sender(artifact_dir, "second sender answering each frame", "answer")


def test_second_sender_own_sequence(artifact_dir):
    _second_sender(artifact_dir, "second sender, own counter sequence", "own-sequence")


def _stuck_signal(artifact_dir, fault: str, signal_name: str, value: float):
    """A sensor signal rewritten by can-gw (CRC recomputed) for STUCK_FRAMES frames. A
    plausibility detection holds SAFE until restart (car.toml `latch_until_restart`): the ECU
    must still be SAFE 0.5 s after the fault, and is restarted (SIGTERM + start) to show the
    recovery, judged from the new process's first frame."""
    with Rig(artifact_dir, plant_trace=True) as rig:
        _started(rig)
        res = rig.fault({"op": "set_signal", "count": STUCK_FRAMES, "signal": signal_name, "value": value})
        rig.sleep(0.5)
        t_stop = time.time()
        rc = rig.stop_node("ecu", signal.SIGTERM)
        rig.start_ecu()
        rig.wait_ecu("ACTIVE", START_S)
        rig.sleep(0.5)
    an = Analysis(rig)
    rewritten = an.foreign_sensor_frames()
    affected = [a["t_rx"] for a in res["affected"]]
    assert rewritten, f"no rewritten frame on {ECU_IF} ({len(affected)} affected on {PLANT_IF})"
    t0, t1 = rewritten[0].t, rewritten[-1].t
    extra, problems = _safety_criteria(an, t0, t1, "IMPLAUSIBLE_SENSOR", PLAUSIBILITY_FLAGS, rewritten)
    t_safe, _via = an.ecu_first_safe(t0)
    unlatched = [f.t for f, s in an.ecu_status
                 if t_safe is not None and t_safe < f.t < t_stop and s["EcuState"] == ECU_STATE["ACTIVE"]]
    if unlatched:
        problems.append(f"ACTIVE again {(unlatched[0] - t0) * 1e3:.0f} ms after the fault's start: "
                        "the plausibility detection did not hold until restart")
    t_restart = _restarted_on_bus(rig, t_stop)
    row = _judge(rig, fault, t0, t_restart, expect_detect=True, an=an, extra=extra, extra_problems=problems,
                 detect_before=t_restart,
                 note=f"{len(affected)} frames affected; latched until the restart (ECU exit {rc}); " + _note(extra))
    assert row["passed"], row["note"]


def test_sensor_stuck_position(artifact_dir):
    _stuck_signal(artifact_dir, f"position stuck +0.02 m ({STUCK_FRAMES} frames)", "SprungPosition", 0.02)


def test_sensor_stuck_accel(artifact_dir):
    _stuck_signal(artifact_dir, f"accel stuck at 0 ({STUCK_FRAMES} frames)", "SprungAccel", 0.0)
