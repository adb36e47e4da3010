"""The fault matrix's pass criteria (issues 6 and 18) over one fault window of a capture.

`issue6` computes every common criterion at once (the scenario runner's expectations pick
theirs); `issue18` the criteria of frames that pass E2E with wrong values or come from a second
sender. T_safe, the cycle and the command timeout are the DBC's E2ETimeoutMs / GenMsgCycleTime.

Common criteria (`issue6`), for a fault from t0 to t1 (capture times):
  - bad_commands: no command is computed from an invalid or stale sensor frame
    (Analysis.commands_from_bad_frames states the rule in full);
  - safe: if valid sensor data stopped for longer than T_safe + one cycle while an ECU was
    running, the ECU shows SAFE within T_safe + one cycle of the last valid frame (+ one
    EcuStatus period when only the status frame shows it);
  - detected: the ECU noticed the fault (by t1 + 1 s, or before `detect_before`);
  - recovered: ACTIVE again within `recover_s` after the fault ended;
  - plant_timeout: the plant shows CMD_TIMEOUT (zero force) within its command timeout (+ one
    cycle + one PlantStatus period) after the last command reached it (in lockstep counted in
    the plant's cycles);
  - exits: no process crashed (exit status 0, or an allowed signal).
"""

from __future__ import annotations

import dataclasses

from .dbc import e2e_spec, message
from .rig import (COMMAND, ECU_SAFETY, ECU_STATE, ECU_STATUS, PLANT_STATE, PLANT_STATUS, SAFETY_REASON, SENSOR,
                  Analysis, Rig)

SENS = e2e_spec(SENSOR)
T_SAFE = SENS.timeout_ms / 1000.0
CYCLE = SENS.cycle_ms / 1000.0
T_CMD = e2e_spec(COMMAND).timeout_ms / 1000.0
ECU_STATUS_PERIOD = e2e_spec(ECU_STATUS).cycle_ms / 1000.0
ECU_SAFETY_PERIOD = e2e_spec(ECU_SAFETY).cycle_ms / 1000.0
PLANT_STATUS_PERIOD = e2e_spec(PLANT_STATUS).cycle_ms / 1000.0
DELAYED_S = 0.5e-3  # a sensor frame this much later on the ECU's side than on the plant's is delayed


@dataclasses.dataclass
class Check:
    """One criterion: passed, what was measured (for the report), why it failed."""

    passed: bool
    measured: str
    problem: str = ""


def delay_onset(rig: Rig, on: dict) -> float:
    """When a netem delay took hold, from the capture: the plant-side time of the first sensor
    frame in the `tc` call's window [t_rx, t_rx_by] that reached the ECU's side delayed (frames
    matched by payload; counter and CRC make them distinct). The window's start if none is."""
    sent = {f.data: f.t for f in rig.on(rig.plant_if, SENSOR)}
    lagged = sorted(sent[f.data] for f in rig.on(rig.ecu_if, SENSOR)
                    if f.data in sent and on["t_rx"] <= sent[f.data] <= on["t_rx_by"] + 0.05
                    and f.t - sent[f.data] > DELAYED_S)
    return lagged[0] if lagged else on["t_rx"]


def restarted_on_bus(an: Analysis, t_stop: float) -> float | None:
    """The restarted ECU's first frame on the bus after t_stop (starting a 30 MB binary over the
    VM's 9p share takes seconds: recovery is judged from the moment the new process is on the
    bus), or None."""
    starts = [s for s, _e in an.ecu_alive() if s > t_stop]
    return starts[0] if starts else None


def recovered(rec_ms: float | None, recover_s: float) -> Check:
    """ACTIVE again within recover_s after the fault ended (rec_ms: when it was, None: never)."""
    ok = rec_ms is not None and rec_ms <= recover_s * 1e3
    return Check(ok, f"ACTIVE {rec_ms:.0f} ms after the fault" if rec_ms is not None else "not ACTIVE again",
                 "" if ok else f"ECU not ACTIVE within {recover_s} s after the fault ended")


def exits(rig: Rig, allow_exit: dict | None) -> Check:
    """No process crashed: every exit status 0, or one of allow_exit[node]."""
    allow_exit = allow_exit or {}
    bad = [f"{name} exit status {rc}" for name, codes in rig.exits.items() for rc in codes
           if rc != 0 and rc not in allow_exit.get(name, ())]
    seen = ", ".join(f"{n} {codes}" for n, codes in rig.exits.items() if codes) or "none"
    return Check(not bad, f"exit statuses: {seen}", "; ".join(bad))


def issue6(rig: Rig, an: Analysis, t0: float, t1: float, *, recover_s: float = 3.0,
           allow_exit: dict | None = None, detect_before: float | None = None) -> tuple[dict, dict[str, Check]]:
    """The common criteria over the fault window [t0, t1]: (fields for the fault-matrix row,
    {criterion: Check}). Which criteria a run asserts is its own choice (a delay of 2 ms need
    not be detected; only a fault that stops commands needs the plant's timeout)."""
    checks: dict[str, Check] = {}
    bad_cmds = an.commands_from_bad_frames()
    checks["bad_commands"] = Check(not bad_cmds, f"{len(bad_cmds)} commands from invalid/stale frames",
                                   f"{len(bad_cmds)} commands from invalid/stale frames, first {bad_cmds[:2]}"
                                   if bad_cmds else "")
    # SAFE when valid data stopped (only gaps during which an ECU process was running: a killed
    # ECU cannot show SAFE)
    valid = [t for t in an.valid_sensor_times() if t0 - 0.2 <= t <= t1 + 0.5]
    alive = an.ecu_alive()
    gaps = [(b - a, a) for a, b in zip(valid, valid[1:])
            if any(s <= a and a + T_SAFE + CYCLE <= e for s, e in alive)]
    gap, t_last = max(gaps) if gaps else (None, None)
    safe_ms = None
    if gap is not None and gap > T_SAFE + CYCLE:
        t_safe, via = an.ecu_first_safe(t_last)
        allowed = T_SAFE + CYCLE + (ECU_STATUS_PERIOD if via == "status" else 0.0)
        if t_safe is None:
            checks["safe"] = Check(False, f"valid data stopped {gap * 1e3:.1f} ms, no SAFE",
                                   f"valid sensor data stopped {gap * 1e3:.1f} ms, ECU never showed SAFE")
        else:
            safe_ms = (t_safe - t_last) * 1e3
            ok = t_safe - t_last <= allowed
            checks["safe"] = Check(ok, f"SAFE {safe_ms:.1f} ms after the last valid frame (via {via}; "
                                   f"allowed {allowed * 1e3:.0f} ms)",
                                   "" if ok else f"SAFE after {safe_ms:.1f} ms (via {via}), allowed {allowed * 1e3:.0f} ms")
    else:
        longest = f"{gap * 1e3:.1f} ms" if gap is not None else "none"
        checks["safe"] = Check(True, f"no gap in valid data above T_safe + one cycle (longest {longest})")
    # detection (detect_before: a detection only counts before then, e.g. before a restarted
    # ECU's first frame, whose INIT status is no detection by the ECU that was killed)
    t_det = an.ecu_first_detect(t0)
    detected = t_det is not None and (t_det < detect_before if detect_before is not None else t_det <= t1 + 1.0)
    det_ms = (t_det - t0) * 1e3 if detected else None
    checks["detected"] = Check(detected, f"detected after {det_ms:.1f} ms" if detected else "not detected",
                               "" if detected else "fault not detected by the ECU")
    # recovery
    t_clean = next((t for t in an.valid_sensor_times() if t > t1), None)
    t_act = an.ecu_active_after(t1) if t_clean is not None else None
    rec_ms = (t_act - t1) * 1e3 if t_act is not None else None
    checks["recovered"] = recovered(rec_ms, recover_s)
    # the plant's zero force when commands stop: the last command that reached the plant before
    # its first CMD_TIMEOUT status
    timed_out = lambda s: s["PlantState"] == PLANT_STATE["CMD_TIMEOUT"] or s["FlagCmdTimeout"]  # noqa: E731
    t_first_to = an.plant_first(timed_out, t0)
    cmds = [f.t for f in rig.on(rig.plant_if, COMMAND) if t0 - 0.2 <= f.t <= (t_first_to or t0)]
    t_last_cmd = max(cmds or [t0])
    t_to = an.plant_first(timed_out, t_last_cmd)
    plant_ms = None
    if t_to is None:
        checks["plant_timeout"] = Check(False, "no CMD_TIMEOUT", "plant never showed CMD_TIMEOUT")
    else:
        # In lockstep the plant's clock is its cycle count: the timeout is judged in virtual
        # time, the plant's sensor frames (one per cycle) between the last command and the
        # first CMD_TIMEOUT status; in real time, on capture timestamps.
        wall_ms = (t_to - t_last_cmd) * 1e3
        if rig.timing == "lockstep":
            cycles = sum(1 for f in rig.on(rig.plant_if, SENSOR) if t_last_cmd < f.t <= t_to)
            plant_ms = cycles * CYCLE * 1e3
            what = f"{plant_ms:.0f} ms virtual ({cycles} cycles; {wall_ms:.1f} ms wall)"
        else:
            plant_ms = wall_ms
            what = f"{plant_ms:.1f} ms"
        # checked once per cycle and reported in the next status frame
        bound = T_CMD + CYCLE + PLANT_STATUS_PERIOD
        ok = plant_ms / 1e3 <= bound + 1e-9
        checks["plant_timeout"] = Check(ok, f"plant CMD_TIMEOUT after {what}",
                                        "" if ok else f"plant CMD_TIMEOUT after {what} > {bound * 1e3:.0f}")
    checks["exits"] = exits(rig, allow_exit)
    rejected = an.rejected_between(t0 - 0.05, t1 + 0.3)
    # diagnostics: the longest time no node sent anything around the fault (the emulated VM
    # standing still), the ECU's own count of overrun cycles (EcuStats)
    silences = an.bus_silences(t0 - 0.2, t1 + 0.5)
    longest = max(silences, key=lambda s: s[1]) if silences else None
    notes = []
    if t_to is not None:
        notes.append(checks["plant_timeout"].measured)
    if longest:
        notes.append(f"longest bus silence {longest[1] * 1e3:.1f} ms")
    stats_id = message("EcuStats").frame_id
    overruns = [f.decode()["OverrunsTotal"] for f in rig.frames if f.channel == rig.ecu_if and f.id == stats_id]
    if overruns:
        notes.append(f"ECU overruns in the test {max(overruns) - min(overruns)}")
    row = {"detected": detected, "detection_ms": det_ms, "recovery_ms": rec_ms, "rejected": rejected,
           "safe_ms": safe_ms, "max_valid_gap_ms": gap * 1e3 if gap else None, "plant_timeout_ms": plant_ms,
           "max_bus_silence_ms": longest[1] * 1e3 if longest else None, "diagnostics": notes}
    return row, checks


def issue18(an: Analysis, t0: float, t1: float, reason: str, flags: tuple[str, ...], foreign: list,
            passive_rms: float | None = None) -> tuple[dict, dict[str, Check]]:
    """The criteria over a fault from t0 to t1 (capture times on the ECU's side) whose frames on
    the ECU's bus are `foreign` (forged or rewritten):
      - reason: the ECU shows SAFE (a SAFE command or EcuStatus) by t1, EcuStatus shows SAFE,
        and EcuSafety says why (SafetyReason `reason` or one of `flags`) by one EcuSafety
        period after the first SAFE;
      - foreign_commands: no command with v != 0 in ACTIVE/DEGRADED computed from a foreign
        frame after SAFE (undetected: none at all);
      - true_rms: the plant's true RMS sprung acceleration from t0 to SAFE (t1 when undetected),
        from its trace, not above `passive_rms` when given.
    Returns (fields for the row, {criterion: Check})."""
    checks: dict[str, Check] = {}
    problems = []
    t_safe, via = an.ecu_first_safe(t0)
    if t_safe is not None and t_safe > t1:
        t_safe, via = None, None
    t_status = an.first(an.ecu_status, lambda s: s["EcuState"] == ECU_STATE["SAFE"], t0, t1 + 2 * ECU_STATUS_PERIOD)
    to_safe_ms = (t_safe - t0) * 1e3 if t_safe is not None else None
    if t_safe is None:
        problems.append(f"not detected: no SAFE between the fault's first frame and its end ({(t1 - t0) * 1e3:.0f} ms)")
    elif t_status is None:
        problems.append(f"SAFE commands after {to_safe_ms:.1f} ms but EcuStatus never showed SAFE")
    want = SAFETY_REASON[reason]
    why = lambda s: s["SafetyReason"] == want or any(s[f] for f in flags)  # noqa: E731
    if not an.ecu_safety:
        problems.append(f"no {ECU_SAFETY} frame (0x{message(ECU_SAFETY).frame_id:03X}) from the ECU")
        got = None
    else:
        t_why = an.ecu_first_safety(why, t0, (t_safe or t1) + 2 * ECU_SAFETY_PERIOD)
        got = next((s for f, s in an.ecu_safety if f.t == t_why), None) if t_why is not None else None
        if t_why is None:
            seen = sorted({(s["SafetyReason"], *(f for f in flags if s[f])) for f, s in an.ecu_safety if t0 <= f.t <= t1})
            problems.append(f"{ECU_SAFETY} never showed SafetyReason {reason} or {'/'.join(flags) or '-'} "
                            f"(reasons/flags seen in the fault: {seen or 'none'})")
    labels = {v: k for k, v in SAFETY_REASON.items()}
    shown = labels.get(got["SafetyReason"]) if got else None
    checks["reason"] = Check(not problems, f"SAFE after {to_safe_ms:.1f} ms (via {via}), reason {shown}"
                             if to_safe_ms is not None else "no SAFE in the fault", "; ".join(problems))
    forged_cmds = an.commands_from(foreign, t_safe if t_safe is not None else t0)
    before_safe = len(an.commands_from(foreign, t0)) - len(forged_cmds) if t_safe is not None else None
    if t_safe is not None and forged_cmds:
        fc = f"{len(forged_cmds)} commands from forged/rewritten frames after SAFE, first {forged_cmds[:2]}"
    elif t_safe is None and forged_cmds:
        fc = f"{len(forged_cmds)} commands computed from the {len(foreign)} forged/rewritten frames"
    else:
        fc = ""
    checks["foreign_commands"] = Check(not fc, f"{len(forged_cmds)} commands from {len(foreign)} foreign frames "
                                       f"{'after SAFE' if t_safe is not None else 'in all'}", fc)
    ids = {id(f) for f in foreign}
    accepted = sum(1 for f, r in an.judged if r.accepted and id(f) in ids)
    # (from the plant-side frame of the first faulty sample, half a cycle before it reached the
    # ECU's bus, and at least one cycle: a detection on the first frame leaves no other)
    t_end = t_safe if t_safe is not None else t1
    truth = an.true_sprung_rms(t0 - CYCLE / 2, max(t_end, t0 + CYCLE))
    if "error" in truth:
        checks["true_rms"] = Check(False, "unknown", f"true RMS sprung acceleration unknown: {truth['error']}")
    else:
        ok = passive_rms is None or truth["rms"] <= passive_rms
        checks["true_rms"] = Check(ok, f"{truth['rms']:.4f} m/s^2 over {truth['n']} cycles",
                                   "" if ok else f"true RMS sprung acceleration while undetected {truth['rms']:.4f} "
                                   f"m/s^2 > {passive_rms} ({truth['n']} cycles)")
    before = an.true_sprung_rms(t0 - 1.0, t0)
    row = {"time_to_safe_ms": to_safe_ms, "safe_via": via, "foreign_frames": len(foreign),
           "foreign_accepted": accepted, "forged_cmds": len(forged_cmds), "forged_cmds_before_safe": before_safe,
           "safety_reason": shown, "safety_flags": [f for f in flags if got[f]] if got else [],
           "true_rms_mps2": truth.get("rms"), "true_rms_before_mps2": before.get("rms")}
    return row, checks
