"""Runs a scenario (scenario.py): starts or attaches to the nodes, plays the timeline of faults,
judges the capture and evaluates the expectations.

Topology: the plant on `plant_can`, the ECU on `ecu_can`, can-gw forwarding between them (the
sensor route owned by suspension_inject.splice, which applies the sensor-path faults), a candump
-L capture of both interfaces in the run's directory (suspension_inject.rig.Rig). The timeline
starts once the plant is RUNNING and the ECU ACTIVE, plus [run] settle_s; faults run one after
the other, each at its time or when the one before it has ended.
"""

from __future__ import annotations

import dataclasses
import json
import signal
import subprocess
import time
from pathlib import Path

from . import criteria, dtc, rawcan
from .capture import read_log
from .dbc import DB, e2e_spec, message
from .paths import binary
from .rig import COMMAND, ECU_STATE, ECU_MODE, PLANT_STATE, RT_PRIO, SENSOR, Analysis, Rig, fifo_prefix
from .scenario import DTC_KINDS, Expect, Fault, Scenario

SPLICE_OPS = ("drop", "drop_for", "drop_random", "corrupt", "counter_stuck", "counter_jump", "dlc", "set_signal",
              "delay")


class RunError(RuntimeError):
    """The run could not be carried out (a node did not start, a tool failed)."""


class SetupError(RuntimeError):
    """This machine cannot run the scenario (no interface, a binary or tool missing)."""


@dataclasses.dataclass
class FaultRun:
    fault: Fault
    t_start: float  # wall clock (= capture clock: candump's kernel stamps)
    t_end: float
    result: dict = dataclasses.field(default_factory=dict)
    t0: float | None = None  # the fault's window in the capture
    t1: float | None = None
    note: str = ""


@dataclasses.dataclass
class Outcome:
    expect: Expect
    passed: bool
    measured: str
    problem: str = ""


@dataclasses.dataclass
class RunResult:
    scenario: Scenario
    out_dir: Path
    faults: list[FaultRun]
    outcomes: list[Outcome]
    row: dict
    error: str | None
    rig: Rig | None = None
    analysis: Analysis | None = None
    memory: dtc.MemoryRead | None = None  # the fault memory, when an expectation reads it

    @property
    def passed(self) -> bool:
        return self.error is None and bool(self.outcomes) and all(o.passed for o in self.outcomes)


def preflight(sc: Scenario, ecu_can: str, plant_can: str):
    """What the run needs on this machine; SetupError names what is missing."""
    for iface in (ecu_can, plant_can):
        if not Path(f"/sys/class/net/{iface}").exists():
            raise SetupError(f"CAN interface {iface} does not exist here (with vcan: ip link add dev {iface} type vcan "
                             f"&& ip link set up {iface}; without: tests/vm/run.sh -- suspension-inject run ...)")
    need = []
    if "ecu" in sc.start:
        need.append("ecu")
    if "plant" in sc.start:
        need.append("plant-emulator")
    if any(f.kind in ("flood", "forge") for f in sc.faults):
        need.append("canproto")
    for b in need:
        if binary(b) is None:
            raise SetupError(f"binary {b} not found (cargo build --release --workspace --bins; or --bin-dir DIR)")
    if any(e.kind in DTC_KINDS for e in sc.expects):
        try:
            import isotp  # noqa: F401
            import udsoncan  # noqa: F401
        except ImportError as e:
            raise SetupError(f"a DTC expectation reads the ECU over UDS: {e} (pip install udsoncan can-isotp)") from None
    import shutil

    tools = ["candump", "cangw"] + (["tc"] if any(f.kind == "delay" for f in sc.faults) else [])
    for tool in tools:
        if shutil.which(tool) is None:
            raise SetupError(f"{tool} not found on PATH (can-utils / iproute2)")


def _bus(rig: Rig, name: str) -> str:
    return rig.ecu_if if name == "ecu" else rig.plant_if


def _run_fault(rig: Rig, sc: Scenario, f: Fault) -> FaultRun:
    p = f.params
    t_start = time.time()
    if f.kind in SPLICE_OPS:
        cmd = {"op": f.kind, **{k: v for k, v in p.items()}}
        if f.kind == "counter_jump":
            cmd["by"] = 1 << (e2e_spec(SENSOR).counter_bits - 1)
        res = rig.fault(cmd)
        return FaultRun(f, t_start, time.time(), res)
    if f.kind == "flood":
        bits = 8 * p["dlc"] + 47 + (34 + 8 * p["dlc"] - 1) // 4  # worst-case stuffed standard frame
        rig.event("flood start")
        out = subprocess.run([str(binary("canproto")), "flood", "--iface", _bus(rig, p["bus"]), "--id", f"{p['id']:03X}",
                              "--dlc", str(p["dlc"]), "--load", str(p["load"]), "--bitrate", str(bitrate()),
                              "--duration-s", str(p["duration_s"])], timeout=60 + p["duration_s"], capture_output=True,
                             text=True)
        rig.event("flood end")
        (rig.dir / f"flood-{f.index}.txt").write_text(out.stdout + out.stderr)
        if out.returncode != 0:
            raise RunError(f"fault {f.label}: canproto flood exit {out.returncode}: {out.stderr.strip()}")
        return FaultRun(f, t_start, time.time(), {"bits_per_frame": bits})
    if f.kind == "forge":
        rig.event(f"forge start {p['mode']}")
        argv = [*fifo_prefix(max(1, RT_PRIO - 5) if RT_PRIO > 0 else 0), binary("canproto"), "forge",
                "--iface", rig.ecu_if, "--message", p["message"], "--mode", p["mode"], "--duration-s", str(p["duration_s"])]
        for k, v in p["set"].items():
            argv += ["--set", f"{k}={v}"]
        out = subprocess.run([str(a) for a in argv], timeout=60 + p["duration_s"], capture_output=True, text=True)
        rig.event("forge end")
        (rig.dir / f"forge-{f.index}.txt").write_text(out.stdout + out.stderr)
        if out.returncode != 0:
            raise RunError(f"fault {f.label}: canproto forge exit {out.returncode}: {out.stderr.strip()}")
        summary = json.loads(out.stdout.strip().splitlines()[-1])
        return FaultRun(f, t_start, time.time(), {"forge": summary})
    if f.kind == "frames":
        spec = e2e_spec(p["message"])
        frames = [(spec.frame_id, spec.encode(p["signals"], counter=p["counter_start"] + i * p["counter_step"]))
                  for i in range(p["count"])]
        sent, secs = rig.inject(_bus(rig, p["bus"]), frames, p["rate_hz"])
        return FaultRun(f, t_start, time.time(), {"sent": sent, "seconds": secs})
    if f.kind == "replay":
        frames = read_log(p["file"])
        t_first = frames[0].t
        chosen = [fr for fr in frames if p["from_s"] <= fr.t - t_first <= p["to_s"]
                  and (p["channel"] is None or fr.channel == p["channel"]) and (p["ids"] is None or fr.id in p["ids"])]
        rig.event(f"inject replay of {len(chosen)} frames from {p['file'].name}")
        sent = _replay(_bus(rig, p["bus"]), chosen)
        return FaultRun(f, t_start, time.time(), {"sent": sent, "frames": len(chosen)})
    if f.kind == "command_loss":
        fid = message(COMMAND).frame_id
        rig.route(rig.ecu_if, rig.plant_if, fid, False)
        time.sleep(p["ms"] / 1000.0)
        rig.route(rig.ecu_if, rig.plant_if, fid, True)
        return FaultRun(f, t_start, time.time())
    if f.kind == "restart":
        sig = getattr(signal, p["signal"])
        rc = rig.stop_node(p["node"], sig)
        if p["down_ms"]:
            time.sleep(p["down_ms"] / 1000.0)
        if p["node"] == "ecu":
            rig.start_ecu()
            rig.wait_ecu("ACTIVE", sc.start_timeout_s)
        else:
            rig.start_plant()
            rig.wait_plant("RUNNING", sc.start_timeout_s)
        return FaultRun(f, t_start, time.time(), {"exit": rc})
    raise RunError(f"fault kind {f.kind} has no runner")  # scenario.py lists only kinds handled here


def bitrate() -> int:
    """The bus's bit rate: the DBC's Baudrate attribute."""
    return int(DB.dbc.attributes["Baudrate"].value)


def _replay(iface: str, frames) -> int:
    """Send frames at their recorded spacing (schedule against the monotonic clock)."""
    s = rawcan.open_raw(iface, filters=[])
    sent = 0
    t0_log, t0 = frames[0].t, time.monotonic()
    try:
        for fr in frames:
            delay = (fr.t - t0_log) - (time.monotonic() - t0)
            if delay > 0:
                time.sleep(delay)
            try:
                s.send(rawcan.pack(fr.id, fr.data))
                sent += 1
            except OSError:
                pass
    finally:
        s.close()
    return sent


def _windows(rig: Rig, an: Analysis, runs: list[FaultRun]):
    """Each fault's window [t0, t1] in the capture, from what it did."""
    for r in runs:
        k, res = r.fault.kind, r.result
        if k in SPLICE_OPS:
            affected = [a["t_rx"] for a in res.get("affected", [])]
            r.t0 = min(affected) if affected else res["t_start"]
            r.t1 = max(affected) if affected else res["t_end"]
            r.note = f"{len(affected)} frames affected"
            if k == "delay":
                r.t0 = criteria.delay_onset(rig, res["affected"][0])
                r.note = f"delay from {(r.t0 - res['affected'][0]['t_rx']) * 1e3:.0f} ms into the tc call"
        elif k == "flood":
            p = r.fault.params
            fl = [f for f in rig.frames if f.channel == _bus(rig, p["bus"]) and f.id == p["id"]
                  and r.t_start - 0.01 <= f.t <= r.t_end + 0.05]
            r.t0, r.t1 = (fl[0].t, fl[-1].t) if fl else (r.t_start, r.t_end)
            span = r.t1 - r.t0
            res["load"] = len(fl) * res["bits_per_frame"] / span / bitrate() if span > 0 else 0.0
            valid = [f for f, v in an.sensors if v == "ok" and r.t0 <= f.t <= r.t1]
            answered = [f for f, s in an.commands if r.t0 <= f.t <= r.t1 + 0.01]
            res["answered_ratio"] = len(answered) / max(1, len(valid))
            r.note = (f"flood {len(fl)} frames in {span * 1e3:.0f} ms, {res['load'] * 100:.0f} % of "
                      f"{bitrate() // 1000} kbit/s; {res['answered_ratio'] * 100:.0f} % answered")
        elif k == "forge":
            foreign = [f for f in an.foreign_sensor_frames() if r.t_start - 0.01 <= f.t <= r.t_end + 0.05]
            r.t0, r.t1 = (foreign[0].t, foreign[-1].t) if foreign else (r.t_start, r.t_end)
            r.note = f"forge sent {res['forge'].get('forged_sent')}"
        elif k == "restart" and r.fault.params["node"] == "ecu":
            r.t0 = r.t_start
            r.t1 = criteria.restarted_on_bus(an, r.t_start)
            if r.t1 is None:
                raise RunError(f"fault {r.fault.label}: the restarted ECU never appeared on the bus")
            r.note = f"ECU exit {res['exit']}"
        else:
            r.t0, r.t1 = r.t_start, r.t_end


def _window(runs: list[FaultRun], e: Expect, t_zero: float) -> tuple[float, float, list[FaultRun]]:
    chosen = [runs[e.fault - 1]] if e.fault else runs
    if not chosen:
        return t_zero, t_zero, []
    return min(r.t0 for r in chosen), max(r.t1 for r in chosen), chosen


def _foreign_window(an: Analysis, t0: float, t1: float, chosen: list[FaultRun]):
    """Foreign sensor frames (forged or rewritten) in the window, and their span (the issue-18
    criteria's window); the fault window itself when there are none."""
    lo = min([t0] + [r.t_start for r in chosen]) - 0.01
    foreign = [f for f in an.foreign_sensor_frames() if lo <= f.t <= t1 + 0.05]
    return foreign, (foreign[0].t, foreign[-1].t) if foreign else (t0, t1)


def _ecu_state_first(an: Analysis, label: str, after: float):
    a = an.first(an.commands, lambda s: s["EcuMode"] == ECU_MODE[label], after) if label in ECU_MODE else None
    b = an.first(an.ecu_status, lambda s: s["EcuState"] == ECU_STATE[label], after)
    cands = [x for x in (a, b) if x is not None]
    return min(cands) if cands else None


ISSUE6 = {"no_command_from_bad_frame": "bad_commands", "safe_when_data_stops": "safe", "detected": "detected",
          "recovered": "recovered", "plant_zero_force": "plant_timeout", "no_crash": "exits"}
ISSUE18 = {"safety_reason": "reason", "no_command_from_foreign_frame": "foreign_commands"}


def evaluate(sc: Scenario, rig: Rig, an: Analysis, runs: list[FaultRun], t_zero: float,
             memory: dtc.MemoryRead | None = None) -> tuple[list[Outcome], dict]:
    """The outcome of each expectation; `memory` is what the run read of the fault memory."""
    outcomes, row, cache6, cache18 = [], {}, {}, {}

    def issue6(e: Expect):
        """The common criteria over the expectation's window, computed once per window."""
        t0, t1, chosen = _window(runs, e, t_zero)
        restarts = [r.t1 for r in chosen if r.fault.kind == "restart" and r.fault.params["node"] == "ecu"]
        if (t0, t1) not in cache6:
            cache6[(t0, t1)] = criteria.issue6(rig, an, t0, t1, detect_before=min(restarts) if restarts else None)
        r6, checks = cache6[(t0, t1)]
        checks = dict(checks)
        if e.kind == "recovered":
            checks["recovered"] = criteria.recovered(r6["recovery_ms"], e.params["within_s"])
        if e.kind == "no_crash":
            allow = {n: tuple(-getattr(signal, s) for s in sigs) for n, sigs in e.params["allow_exit"].items()}
            checks["exits"] = criteria.exits(rig, allow)
        return r6, checks

    # issue 18's criteria once per window, with the reason a safety_reason expectation names
    reasons = {}
    for e in sc.expects:
        if e.kind == "safety_reason":
            reasons[_window(runs, e, t_zero)[:2]] = (e.params["reason"], tuple(e.params["flags"]))

    def issue18(e: Expect):
        t0, t1, chosen = _window(runs, e, t_zero)
        foreign, (f0, f1) = _foreign_window(an, t0, t1, chosen)
        if (f0, f1) not in cache18:
            reason, flags = reasons.get((t0, t1), ("NONE", ()))
            cache18[(f0, f1)] = criteria.issue18(an, f0, f1, reason, flags, foreign)
        return cache18[(f0, f1)]

    for e in sc.expects:
        t0, t1, chosen = _window(runs, e, t_zero)
        if e.kind in DTC_KINDS:
            ok, measured, problem = dtc.judge(e.kind, e.params, memory or dtc.MemoryRead())
            outcomes.append(Outcome(e, ok, measured, problem))
        elif e.kind in ISSUE6:
            r6, checks = issue6(e)
            row.update(r6)
            c = checks[ISSUE6[e.kind]]
            ok, measured, problem = c.passed, c.measured, c.problem
            if e.kind == "detected" and ok and e.params.get("within_ms") is not None:
                if r6["detection_ms"] > e.params["within_ms"]:
                    ok, problem = False, f"detected after {r6['detection_ms']:.1f} ms > {e.params['within_ms']} ms"
            outcomes.append(Outcome(e, ok, measured, problem))
        elif e.kind in ISSUE18:
            r18, checks = issue18(e)
            if e.kind == "safety_reason":
                row.update(r18)
            c = checks[ISSUE18[e.kind]]
            outcomes.append(Outcome(e, c.passed, c.measured, c.problem))
        elif e.kind == "safe_latched":
            _foreign, (f0, _f1) = _foreign_window(an, t0, t1, chosen)
            t_safe, _via = an.ecu_first_safe(f0)
            last = chosen[-1].fault.index if chosen else 0
            t_until = runs[last].t_start if last < len(runs) else rig.frames[-1].t if rig.frames else t1
            if t_safe is None:
                outcomes.append(Outcome(e, False, "no SAFE", "the ECU never showed SAFE after the fault's start"))
                continue
            unlatched = [f.t for f, s in an.ecu_status if t_safe < f.t < t_until and s["EcuState"] == ECU_STATE["ACTIVE"]]
            if unlatched:
                outcomes.append(Outcome(e, False, f"ACTIVE again {(unlatched[0] - f0) * 1e3:.0f} ms after the fault's start",
                                        f"ACTIVE again {(unlatched[0] - f0) * 1e3:.0f} ms after the fault's start: "
                                        "the detection did not hold until restart"))
            else:
                outcomes.append(Outcome(e, True, f"SAFE held {(t_until - t_safe) * 1e3:.0f} ms, until the next fault"))
        elif e.kind == "state":
            p = e.params
            anchor = t0 if p["after"] == "start" else t1
            if p["node"] == "ecu":
                t = _ecu_state_first(an, p["state"], anchor)
            else:
                want = PLANT_STATE[p["state"]]
                t = an.plant_first(lambda s: s["PlantState"] == want and not any(s[f] for f in p["flags_clear"]), anchor)
            what = f"{p['node']} {p['state']}"
            if t is None:
                outcomes.append(Outcome(e, False, f"{what} never", f"{what} never seen after the fault's {p['after']}"))
            else:
                ms = (t - anchor) * 1e3
                ok = ms <= p["within_ms"]
                outcomes.append(Outcome(e, ok, f"{what} {ms:.1f} ms after the fault's {p['after']}",
                                        "" if ok else f"{what} after {ms:.1f} ms > {p['within_ms']} ms"))
        elif e.kind == "plant_flag":
            p = e.params
            t = an.plant_first(lambda s: s[p["flag"]] == 1, t0)
            ok = t is not None and t <= t1 + p["by_ms"] / 1000.0
            measured = f"{p['flag']} {(t - t0) * 1e3:.1f} ms after the fault's start" if t is not None else f"{p['flag']} never"
            outcomes.append(Outcome(e, ok, measured, "" if ok else
                                    f"plant did not set {p['flag']} by {p['by_ms']} ms after the fault's end"))
        elif e.kind == "metric":
            outcomes.append(_metric(e, rig, an, runs, chosen, t0, t1, issue6, issue18))
    return outcomes, row


def _metric(e, rig, an, runs, chosen, t0, t1, issue6, issue18) -> Outcome:
    p = e.params
    name = p["name"]
    value, why = None, ""
    if name in ("bus_load", "answered_ratio"):
        floods = [r for r in chosen if r.fault.kind == "flood"]
        if floods:
            value = min(r.result[name if name != "bus_load" else "load"] for r in floods)
        else:
            why = "no flood fault in the window"
    elif name in ("detection_ms", "recovery_ms", "rejected_frames", "max_bus_silence_ms"):
        r6, _ = issue6(e)
        value = r6[{"rejected_frames": "rejected"}.get(name, name)]
        why = "" if value is not None else f"no {name.replace('_', ' ')} in this run"
    elif name == "time_to_safe_ms":
        _f, (f0, _f1) = _foreign_window(an, t0, t1, chosen)
        t_safe, _via = an.ecu_first_safe(f0)
        value = (t_safe - f0) * 1e3 if t_safe is not None else None
        why = "" if value is not None else "no SAFE after the fault's start"
    elif name == "true_rms_mps2":
        r18, checks = issue18(e)
        value = r18["true_rms_mps2"]
        why = "" if value is not None else checks["true_rms"].problem
    elif name in ("reaction_p50_us", "reaction_p99_us"):
        lat = an.reaction_latency(t0, t1)
        value = lat[name.split("_")[1] + "_us"]
        why = "" if value is not None else "no reaction in the window"
    elif name == "affected_frames":
        value = sum(len(r.result.get("affected", [])) for r in chosen if r.fault.kind in SPLICE_OPS)
    if value is None:
        return Outcome(e, False, "unknown", f"{name}: {why}")
    lo, hi = p["min"], p["max"]
    ok = (lo is None or value >= lo) and (hi is None or value <= hi)
    bounds = " and ".join(x for x in (f">= {lo}" if lo is not None else "", f"<= {hi}" if hi is not None else "") if x)
    return Outcome(e, ok, f"{name} = {value:.4g}", "" if ok else f"{name} = {value:.4g}, must be {bounds}")


def run(sc: Scenario, out_dir: Path, ecu_can: str | None = None, plant_can: str | None = None, log=None) -> RunResult:
    """Run one scenario into out_dir (capture, node logs, events); SetupError when this machine
    cannot run it. The report is report.write(result)."""
    log = log or (lambda _msg: None)
    ecu_can, plant_can = ecu_can or sc.ecu_can, plant_can or sc.plant_can
    preflight(sc, ecu_can, plant_can)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    for f in out_dir.glob("*"):
        if f.is_file():
            f.unlink()
    timing = None if sc.timing == "auto" else sc.timing
    rig = Rig(out_dir, timing=timing, plant_trace=sc.plant_trace, ecu_if=ecu_can, plant_if=plant_can,
              plant_scenario=sc.plant_scenario, ecu_config=sc.ecu_config,
              tune_ecu_config=sc.ecu_config_tuning == "test-tier")
    runs: list[FaultRun] = []
    error = None
    t_zero = time.time()
    reads_memory = any(e.kind in DTC_KINDS for e in sc.expects)
    memory = dtc.MemoryRead() if reads_memory else None
    # the snapshots of the DTCs an expectation checks
    codes = sorted({dtc.dtcs()[n] for e in sc.expects if e.kind == "dtc" for n in e.params["dtc"]})
    try:
        with rig:
            if "ecu" in sc.start:
                rig.start_ecu()
            if "plant" in sc.start:
                rig.start_plant()
            if any(f.kind in SPLICE_OPS for f in sc.faults):
                rig.start_splice()  # before the timeline: its start takes seconds in the VM
            rig.wait_plant("RUNNING", sc.start_timeout_s)
            rig.wait_ecu("ACTIVE", sc.start_timeout_s)
            log(f"{sc.name}: plant RUNNING, ECU ACTIVE")
            if memory is not None:
                # the read after the faults then holds only what they set (an attached ECU's
                # memory, or what a start set, is cleared)
                dtc.clear_at_start(ecu_can, memory)
                rig.event("uds: DTC statuses read, memory cleared (0x19 0x02, 0x14)")
            time.sleep(sc.settle_s)
            t_zero = time.time()
            rig.event("timeline start")
            t_prev = t_zero
            for f in sc.faults:
                t_at = t_zero + f.at_s if f.at_s is not None else t_prev + f.after_previous_s
                wait = t_at - time.time()
                if wait > 0:
                    time.sleep(wait)
                log(f"{sc.name}: fault {f.index} {f.label} at {time.time() - t_zero:.3f} s")
                runs.append(_run_fault(rig, sc, f))
                t_prev = runs[-1].t_end
            time.sleep(sc.after_s)
            if memory is not None:
                dtc.read_then_clear(ecu_can, codes, memory)
                rig.event("uds: DTCs read, memory cleared, read again (0x19 0x02/0x04, 0x14)")
    except (AssertionError, RunError, OSError, subprocess.SubprocessError, ValueError) as e:
        error = f"{type(e).__name__}: {e}" if not isinstance(e, (AssertionError, RunError)) else str(e)
    an = None
    outcomes, row = [], {}
    if rig.frames:
        an = Analysis(rig)
        if error is None:
            try:
                _windows(rig, an, runs)
                outcomes, row = evaluate(sc, rig, an, runs, t_zero, memory)
            except RunError as e:
                error = str(e)
    elif error is None:
        error = "the capture is empty"
    notes = [r.note for r in runs if r.note] + row.pop("diagnostics", [])
    problems = [f"{o.expect.kind}: {o.problem}" for o in outcomes if not o.passed] + ([error] if error else [])
    row = {"fault": sc.name, **row, "passed": error is None and all(o.passed for o in outcomes),
           "note": "; ".join(notes + problems)}
    if memory is not None:
        (out_dir / "dtc.json").write_text(json.dumps(memory.to_json(), indent=1))
    return RunResult(sc, out_dir, runs, outcomes, row, error, rig, an, memory)


def result_json(res: RunResult) -> dict:
    return {"scenario": str(res.scenario.path), "name": res.scenario.name, "passed": res.passed, "error": res.error,
            "expectations": [{"expect": o.expect.label, "passed": o.passed, "measured": o.measured,
                              "problem": o.problem} for o in res.outcomes],
            "faults": [{"fault": r.fault.label, "kind": r.fault.kind, "t0": r.t0, "t1": r.t1, "note": r.note}
                       for r in res.faults], "row": res.row,
            "fault_memory": res.memory.to_json() if res.memory is not None else None}

