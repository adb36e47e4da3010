"""Scenario files (TOML): the nodes, a timeline of faults and the expectations of one run.

Validated whole when loaded (`load`): every error names the file, the key, the value and what
is allowed, and an unknown key is an error. Paths in a file are relative to that file. Message,
signal and state names are checked against the DBC. The format is described in
python/suspension-inject/FORMAT.md.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path
from typing import Any

NODES = ("ecu", "plant")
TIMINGS = ("auto", "realtime", "lockstep")
TUNINGS = ("none", "test-tier")
SIGNALS = ("SIGTERM", "SIGKILL", "SIGINT")
BUSES = ("ecu", "plant")
FORGE_MODES = ("answer", "own-sequence")
ANCHORS = ("start", "end")
SENSOR = "SprungSensors"

# What each fault kind needs: "splice" (the sensor route), "route" (the command route), "nodes"
# (nodes this run started), or nothing beyond the bus.
FAULT_KINDS = {
    "drop": "splice", "drop_for": "splice", "drop_random": "splice", "corrupt": "splice",
    "counter_stuck": "splice", "counter_jump": "splice", "dlc": "splice", "set_signal": "splice",
    "delay": "splice", "flood": None, "forge": None, "frames": None, "replay": None,
    "command_loss": "route", "restart": "nodes",
}
EXPECT_KINDS = ("no_command_from_bad_frame", "safe_when_data_stops", "detected", "recovered",
                "plant_zero_force", "no_crash", "state", "metric", "plant_flag", "safety_reason",
                "no_command_from_foreign_frame", "safe_latched", "dtc", "no_dtc")
# Judged on the fault memory read over UDS after the run's last fault, not on a fault window.
DTC_KINDS = ("dtc", "no_dtc")
METRICS = ("bus_load", "answered_ratio", "detection_ms", "recovery_ms", "time_to_safe_ms", "rejected_frames",
           "true_rms_mps2", "reaction_p50_us", "reaction_p99_us", "max_bus_silence_ms", "affected_frames")


class ScenarioError(ValueError):
    """A scenario file that cannot run: the message names file, key, value and what is allowed."""


@dataclasses.dataclass
class Fault:
    index: int  # 1-based, in file order
    kind: str
    at_s: float | None  # from the timeline's start (the ECU ACTIVE + [run] settle_s) ...
    name: str
    params: dict
    after_previous_s: float | None = None  # ... or from the previous fault's end

    @property
    def label(self) -> str:
        return self.name or f"{self.kind} #{self.index}"


@dataclasses.dataclass
class Expect:
    index: int
    kind: str
    params: dict
    fault: int | None  # 1-based index of the fault whose window it judges; None: all faults

    @property
    def label(self) -> str:
        p = ", ".join(f"{k}={v}" for k, v in self.params.items())
        on = f" [fault {self.fault}]" if self.fault else ""
        return f"{self.kind}({p}){on}"


@dataclasses.dataclass
class Scenario:
    path: Path
    name: str
    description: str
    start: tuple[str, ...]
    ecu_can: str
    plant_can: str
    ecu_config: Path | None
    ecu_config_tuning: str
    plant_scenario: Path | None
    timing: str
    plant_trace: bool
    start_timeout_s: float
    settle_s: float
    after_s: float
    faults: list[Fault]
    expects: list[Expect]


class _Table:
    """One TOML table being read: typed getters that name the key in errors, and a final check
    that no key was left unread."""

    def __init__(self, file: Path, where: str, data: Any):
        self.file, self.where = file, where
        if not isinstance(data, dict):
            self.fail(None, data, "a table")
        self.data = data
        self.seen: set[str] = set()

    def key(self, k):
        return f"{self.where}.{k}" if self.where else k

    def fail(self, k, value, allowed: str):
        where = self.key(k) if k is not None else (self.where or "(top level)")
        raise ScenarioError(f"{self.file}: {where} = {value!r}: must be {allowed}")

    def _get(self, k, default):
        self.seen.add(k)
        return self.data.get(k, default)

    def has(self, k) -> bool:
        return k in self.data

    def str(self, k, default=None, choices=None, required=False):
        v = self._get(k, default)
        if v is None and required:
            raise ScenarioError(f"{self.file}: {self.key(k)} is missing: "
                                + (f"one of {', '.join(choices)}" if choices else "a string") + " is required")
        if v is None:
            return None
        if not isinstance(v, str):
            self.fail(k, v, f"one of {', '.join(choices)}" if choices else "a string")
        if choices and v not in choices:
            self.fail(k, v, f"one of {', '.join(choices)}")
        return v

    def num(self, k, default=None, lo=None, hi=None, lo_open=False, integer=False, required=False):
        v = self._get(k, default)
        what = "an integer" if integer else "a number"
        rng = ""
        if lo is not None:
            rng += f" {'>' if lo_open else '>='} {lo}"
        if hi is not None:
            rng += f"{' and' if lo is not None else ''} <= {hi}"
        if v is None:
            if required:
                raise ScenarioError(f"{self.file}: {self.key(k)} is missing: {what}{rng} is required")
            return None
        ok_type = isinstance(v, int) if integer else isinstance(v, (int, float))
        if isinstance(v, bool) or not ok_type or (isinstance(v, float) and not math.isfinite(v)):
            self.fail(k, v, what + rng)
        if (lo is not None and (v <= lo if lo_open else v < lo)) or (hi is not None and v > hi):
            self.fail(k, v, what + rng)
        return v

    def bool(self, k, default=False):
        v = self._get(k, default)
        if not isinstance(v, bool):
            self.fail(k, v, "true or false")
        return v

    def path(self, k, default=None, required=False):
        v = self.str(k, None, required=required)
        if v is None:
            return default
        p = (self.file.parent / v).resolve()
        if not p.is_file():
            self.fail(k, v, f"a file (relative to the scenario file, {self.file.parent.resolve()}; {p} does not exist)")
        return p

    def list_of_str(self, k, default=(), choices=None):
        v = self._get(k, list(default))
        allowed = f"a list of {', '.join(repr(c) for c in choices)}" if choices else "a list of strings"
        if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
            self.fail(k, v, allowed)
        if choices and any(x not in choices for x in v):
            self.fail(k, v, allowed)
        return v

    def table(self, k, required=False) -> "_Table | None":
        v = self._get(k, None)
        if v is None:
            if required:
                raise ScenarioError(f"{self.file}: [{self.key(k)}] is missing: a table is required")
            return None
        return _Table(self.file, self.key(k), v)

    def done(self, allowed_extra=()):
        unknown = sorted(set(self.data) - self.seen - set(allowed_extra))
        if unknown:
            allowed = ", ".join(sorted(self.seen | set(allowed_extra)))
            raise ScenarioError(f"{self.file}: {self.key(unknown[0])} = {self.data[unknown[0]]!r}: unknown key "
                                f"(allowed in {self.where or 'the top level'}: {allowed})")


def _dbc():
    from . import dbc  # cantools is slow to import: only when a file is read

    return dbc


def _signal_names(msg_name: str) -> list[str]:
    return [s.name for s in _dbc().message(msg_name).signals]


def _labels(msg_name: str, sig_name: str) -> list[str]:
    sig = _dbc().message(msg_name).get_signal_by_name(sig_name)
    return [str(label) for label in sig.choices.values()]


def _fault(t: _Table, index: int, nodes_started: tuple[str, ...]) -> Fault:
    kind = t.str("kind", choices=tuple(FAULT_KINDS), required=True)
    at_s = t.num("at_s", None, lo=0.0)
    after_prev = t.num("after_previous_s", None, lo=0.0)
    if (at_s is None) == (after_prev is None):
        t.fail("at_s", at_s, "given, or after_previous_s instead (exactly one of them: seconds from the "
               "timeline's start, or from the end of the previous fault)")
    name = t.str("name", "")
    dbc = _dbc()
    sens = dbc.e2e_spec(SENSOR)
    p: dict[str, Any] = {}
    if kind == "drop":
        p["count"] = t.num("count", 1, lo=1, integer=True)
    elif kind in ("drop_for", "counter_stuck"):
        p["ms"] = t.num("ms", required=True, lo=0, lo_open=True)
    elif kind == "drop_random":
        p["p"] = t.num("p", required=True, lo=0, lo_open=True, hi=1)
        p["ms"] = t.num("ms", required=True, lo=0, lo_open=True)
        p["seed"] = t.num("seed", 0, integer=True)
    elif kind == "corrupt":
        p["count"] = t.num("count", 1, lo=1, integer=True)
        p["byte"] = t.num("byte", required=True, lo=0, hi=sens.dlc - 1, integer=True)
        p["xor"] = t.num("xor", required=True, lo=1, hi=255, integer=True)
    elif kind == "counter_jump":
        p["count"] = t.num("count", 1, lo=1, integer=True)
    elif kind == "dlc":
        p["count"] = t.num("count", 1, lo=1, integer=True)
        dlc = t.num("dlc", None, lo=0, hi=8, integer=True)
        shorter = t.num("shorter_by", None, lo=1, hi=sens.dlc, integer=True)
        if (dlc is None) == (shorter is None):
            t.fail("dlc", dlc, f"given (0-8), or shorter_by instead (bytes less than {SENSOR}'s DLC {sens.dlc}): "
                   "exactly one of them")
        p["dlc"] = dlc if dlc is not None else sens.dlc - shorter
        if p["dlc"] == sens.dlc:
            t.fail("dlc", p["dlc"], f"a length other than {SENSOR}'s own DLC {sens.dlc} (0-8)")
    elif kind == "set_signal":
        p["count"] = t.num("count", 1, lo=1, integer=True)
        own = {sens.crc_signal, sens.counter_signal}
        names = [n for n in _signal_names(SENSOR) if n not in own]
        p["signal"] = t.str("signal", required=True, choices=tuple(names))
        sig = dbc.message(SENSOR).get_signal_by_name(p["signal"])
        lo, hi = (x * sig.scale + sig.offset for x in dbc.bit_range(sig))
        value = t.num("value", None, lo=lo, hi=hi)
        steps = t.num("beyond_max_steps", None, lo=1, integer=True)
        if (value is None) == (steps is None):
            t.fail("value", value, f"given ({lo:g}..{hi:g}, what the signal's bits hold), or beyond_max_steps "
                   f"instead (that many scaling steps above the DBC maximum {sig.maximum:g}): exactly one of them")
        if steps is not None:
            value = sig.maximum + steps * sig.scale
            if value > hi:
                t.fail("beyond_max_steps", steps, f"at most {round((hi - sig.maximum) / sig.scale)} (the signal's bits "
                       f"end at {hi:g})")
        p["value"] = value
    elif kind == "delay":
        p["ms"] = t.num("ms", required=True, lo=0)
        p["jitter_ms"] = t.num("jitter_ms", 0, lo=0)
        p["for_ms"] = t.num("for_ms", required=True, lo=0, lo_open=True)
        p["seed"] = t.num("seed", 0, integer=True)
    elif kind == "flood":
        p["bus"] = t.str("bus", "ecu", choices=BUSES)
        p["id"] = t.num("id", required=True, lo=0, hi=0x7FF, integer=True)
        if p["id"] in [m.frame_id for m in dbc.DB.messages]:
            t.fail("id", p["id"], f"an id no message of the DBC uses (0x{p['id']:03X} is "
                   f"{dbc.message(p['id']).name})")
        p["dlc"] = t.num("dlc", 8, lo=0, hi=8, integer=True)
        p["load"] = t.num("load", required=True, lo=0, lo_open=True, hi=1)
        p["duration_s"] = t.num("duration_s", 1.0, lo=0, lo_open=True)
    elif kind == "forge":
        p["mode"] = t.str("mode", "answer", choices=FORGE_MODES)
        p["duration_s"] = t.num("duration_s", 3.0, lo=0, lo_open=True)
        protected = tuple(m.name for m in dbc.DB.messages if dbc.e2e_spec(m.name).protected)
        p["message"] = t.str("message", SENSOR, choices=protected)
        sets = t.table("set")
        p["set"] = {}
        if sets is not None:
            for k in list(sets.data):
                if k not in _signal_names(p["message"]):
                    sets.fail(k, sets.data[k], f"a signal of {p['message']} ({', '.join(_signal_names(p['message']))})")
                p["set"][k] = sets.num(k) if not isinstance(sets.data[k], str) else sets.str(k)
            sets.done()
    elif kind == "frames":
        p["bus"] = t.str("bus", "ecu", choices=BUSES)
        p["message"] = t.str("message", required=True, choices=tuple(m.name for m in dbc.DB.messages))
        p["count"] = t.num("count", 1, lo=1, integer=True)
        p["rate_hz"] = t.num("rate_hz", 1000.0, lo=0, lo_open=True, hi=20000)
        p["counter_start"] = t.num("counter_start", 0, lo=0, integer=True)
        p["counter_step"] = t.num("counter_step", 1, integer=True)
        sigs = t.table("signals", required=True)
        spec = dbc.e2e_spec(p["message"])
        own = {spec.crc_signal, spec.counter_signal}
        names = [n for n in _signal_names(p["message"]) if n not in own]
        values = {}
        for n in names:
            sig = dbc.message(p["message"]).get_signal_by_name(n)
            if sig.choices and isinstance(sigs.data.get(n), str):
                labels = {str(lab): int(v) for v, lab in sig.choices.items()}
                values[n] = labels[sigs.str(n, choices=tuple(labels), required=True)]
            else:
                values[n] = sigs.num(n, required=True, lo=sig.minimum, hi=sig.maximum)
        sigs.done()
        p["signals"] = values
        try:
            spec.encode(values, counter=p["counter_start"])
        except Exception as e:  # cantools' own range and layout checks
            t.fail("signals", sigs.data, f"signals {message_help(p['message'])} that encode ({e})")
    elif kind == "replay":
        p["file"] = t.path("file", required=True)
        p["bus"] = t.str("bus", "ecu", choices=BUSES)
        p["from_s"] = t.num("from_s", 0.0, lo=0)
        p["to_s"] = t.num("to_s", required=True, lo=0, lo_open=True)
        if p["to_s"] <= p["from_s"]:
            t.fail("to_s", p["to_s"], f"a number > from_s ({p['from_s']})")
        p["channel"] = t.str("channel")
        ids = t._get("ids", None)
        if ids is not None and (not isinstance(ids, list) or not all(isinstance(x, int) and 0 <= x <= 0x7FF
                                                                      and not isinstance(x, bool) for x in ids)):
            t.fail("ids", ids, "a list of standard ids (integers 0..0x7FF)")
        if t.has("messages"):
            names = t.list_of_str("messages", (), choices=tuple(m.name for m in dbc.DB.messages))
            ids = (ids or []) + [dbc.message(n).frame_id for n in names]
        p["ids"] = ids
        from .capture import read_log

        frames = read_log(p["file"])
        if not frames:
            t.fail("file", str(p["file"]), "a candump -L log with frames")
        t_first = frames[0].t
        n = sum(1 for f in frames if p["from_s"] <= f.t - t_first <= p["to_s"]
                and (p["channel"] is None or f.channel == p["channel"]) and (ids is None or f.id in ids))
        if n == 0:
            t.fail("to_s", p["to_s"], f"a slice [from_s, to_s] holding frames of {p['file'].name} "
                   f"(log spans {frames[-1].t - t_first:.3f} s; channels {sorted({f.channel for f in frames})})")
    elif kind == "command_loss":
        p["ms"] = t.num("ms", required=True, lo=0, lo_open=True)
    elif kind == "restart":
        p["node"] = t.str("node", required=True, choices=NODES)
        if p["node"] not in nodes_started:
            t.fail("node", p["node"], f"a node this scenario starts ([nodes] start = {list(nodes_started)}): "
                   "an attached node is not ours to stop")
        p["signal"] = t.str("signal", "SIGTERM", choices=SIGNALS)
        p["down_ms"] = t.num("down_ms", 0, lo=0)
    t.done()
    return Fault(index, kind, None if at_s is None else float(at_s), name, p,
                 None if after_prev is None else float(after_prev))


def message_help(name: str) -> str:
    return f"of {name} ({', '.join(_signal_names(name))})"


def _expect(t: _Table, index: int, n_faults: int, has_trace: bool) -> Expect:
    kind = t.str("kind", choices=EXPECT_KINDS, required=True)
    fault = t.num("fault", None, lo=1, hi=max(1, n_faults), integer=True)
    if fault is not None and n_faults == 0:
        t.fail("fault", fault, "absent: the scenario has no [[fault]]")
    p: dict[str, Any] = {}
    if kind == "detected":
        p["within_ms"] = t.num("within_ms", None, lo=0, lo_open=True)
    elif kind == "recovered":
        p["within_s"] = t.num("within_s", 3.0, lo=0, lo_open=True)
    elif kind == "no_crash":
        allow = t.table("allow_exit")
        p["allow_exit"] = {}
        if allow is not None:
            for node in NODES:
                p["allow_exit"][node] = allow.list_of_str(node, (), choices=SIGNALS)
            allow.done()
    elif kind == "state":
        p["node"] = t.str("node", "ecu", choices=NODES)
        msg, sig = ("EcuStatus", "EcuState") if p["node"] == "ecu" else ("PlantStatus", "PlantState")
        p["state"] = t.str("state", required=True, choices=tuple(_labels(msg, sig)))
        p["after"] = t.str("after", "start", choices=ANCHORS)
        p["within_ms"] = t.num("within_ms", required=True, lo=0, lo_open=True)
        flags = [n for n in _signal_names(msg) if n.startswith("Flag") or n.startswith("Fault")]
        p["flags_clear"] = t.list_of_str("flags_clear", (), choices=tuple(flags))
    elif kind == "metric":
        p["name"] = t.str("name", required=True, choices=METRICS)
        p["min"] = t.num("min", None)
        p["max"] = t.num("max", None)
        if p["min"] is None and p["max"] is None:
            t.fail("max", None, "given (min, max or both)")
        if p["name"] == "true_rms_mps2" and not has_trace:
            t.fail("name", p["name"], "a metric this run records: true_rms_mps2 needs [nodes] plant_trace = true")
    elif kind == "plant_flag":
        flags = [n for n in _signal_names("PlantStatus") if n.startswith("Flag")]
        p["flag"] = t.str("flag", required=True, choices=tuple(flags))
        p["by_ms"] = t.num("by_ms", 100.0, lo=0)
    elif kind == "safety_reason":
        p["reason"] = t.str("reason", required=True, choices=tuple(_labels("EcuSafety", "SafetyReason")))
        flags = [n for n in _signal_names("EcuSafety") if n.startswith("Flag")]
        p["flags"] = t.list_of_str("flags", (), choices=tuple(flags))
    elif kind in DTC_KINDS:
        _dtc_expect(t, kind, fault, p)
    t.done()
    return Expect(index, kind, p, fault)


def _dtc_expect(t: _Table, kind: str, fault, p: dict):
    """A fault-memory expectation: DTC names from dbc/diagnostics.toml, status bits by their
    ISO 14229-1 names, snapshot checks by snapshot DID name (dtc.py)."""
    from . import dtc

    if fault is not None:
        t.fail("fault", fault, "absent: a DTC expectation judges the memory read after the run's last fault")
    names = tuple(dtc.dtcs())
    if kind == "no_dtc":
        p["status"] = t.list_of_str("status", ("confirmedDTC",), choices=dtc.STATUS_BITS)
        if not p["status"]:
            t.fail("status", p["status"], "a non-empty list of status bits")
        p["except"] = t.list_of_str("except", (), choices=names)
        return
    # One name, or several when the fault's SAFE may come from either of two monitors (a
    # reordering path: the second-sender detector, or a gap over T_safe first): one must hold.
    if isinstance(t.data.get("dtc"), list):
        p["dtc"] = t.list_of_str("dtc", choices=names)
        if len(p["dtc"]) < 2 or len(set(p["dtc"])) != len(p["dtc"]):
            t.fail("dtc", p["dtc"], "a name or a list of two or more different names")
    else:
        p["dtc"] = [t.str("dtc", required=True, choices=names)]
    p["status_set"] = t.list_of_str("status_set", (), choices=dtc.STATUS_BITS)
    p["status_clear"] = t.list_of_str("status_clear", (), choices=dtc.STATUS_BITS)
    both = set(p["status_set"]) & set(p["status_clear"])
    if both:
        t.fail("status_clear", p["status_clear"], f"bits not also in status_set ({', '.join(sorted(both))})")
    if not p["status_set"] and not p["status_clear"]:
        t.fail("status_set", p["status_set"], "a non-empty list of status bits (or status_clear)")
    dids = {d["name"]: d for d in dtc.snapshot_dids()}
    p["snapshots"] = {}
    for rec in dtc.SNAPSHOT_RECORDS:
        snap = t.table(f"{rec}_snapshot")
        if snap is None:
            continue
        checks = {}
        for k, v in snap.data.items():
            if k not in dids:
                snap.fail(k, v, f"a snapshot DID of dbc/diagnostics.toml ({', '.join(dids)})")
            labels = dtc.did_labels(k)
            if isinstance(v, str) and labels:
                checks[k] = labels[snap.str(k, choices=tuple(labels))]
            elif isinstance(v, dict):
                rng = snap.table(k)
                checks[k] = {"min": rng.num("min"), "max": rng.num("max")}
                if checks[k]["min"] is None and checks[k]["max"] is None:
                    rng.fail("max", None, "given (min, max or both)")
                rng.done()
            else:
                checks[k] = snap.num(k)
        snap.done()
        if not checks:
            t.fail(f"{rec}_snapshot", snap.data, "a table of snapshot DIDs to check")
        p["snapshots"][rec] = checks


def load(path) -> Scenario:
    """Read and validate a scenario file; ScenarioError on anything wrong."""
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ScenarioError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ScenarioError(f"{path}: cannot read: {e}") from None
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"{path}: invalid TOML: {e}") from None
    top = _Table(path, "", raw)
    sc = top.table("scenario", required=True)
    name = sc.str("name", required=True)
    description = sc.str("description", "")
    sc.done()
    nodes = top.table("nodes") or _Table(path, "nodes", {})
    start = tuple(nodes.list_of_str("start", NODES, choices=NODES))
    ecu_can = nodes.str("ecu_can", "vcan0")
    plant_can = nodes.str("plant_can", "vcan1")
    if ecu_can == plant_can:
        nodes.fail("plant_can", plant_can, f"an interface other than ecu_can ({ecu_can}): can-gw joins the two")
    ecu_config = nodes.path("ecu_config")
    tuning = nodes.str("ecu_config_tuning", "none", choices=TUNINGS)
    plant_scenario = nodes.path("plant_scenario")
    if "plant" in start and plant_scenario is None:
        raise ScenarioError(f"{path}: nodes.plant_scenario is missing: the plant's scenario file "
                            "(the plant's own format, e.g. scenarios/road1-dead-zone.toml) is required "
                            "when [nodes] start has \"plant\"")
    if "ecu" in start and ecu_config is None and tuning == "none":
        raise ScenarioError(f"{path}: nodes.ecu_config is missing: the ECU's config file (e.g. "
                            "ecu/config/car.toml) is required when [nodes] start has \"ecu\"")
    timing = nodes.str("timing", "auto", choices=TIMINGS)
    trace = nodes.bool("plant_trace", False)
    if trace and "plant" not in start:
        nodes.fail("plant_trace", trace, "false when the plant is attached (its trace is a file it writes)")
    start_timeout = nodes.num("start_timeout_s", 30.0, lo=0, lo_open=True)
    nodes.done()
    run = top.table("run") or _Table(path, "run", {})
    settle = run.num("settle_s", 0.5, lo=0)
    after = run.num("after_s", 2.5, lo=0)
    run.done()
    faults_raw = top._get("fault", [])
    if not isinstance(faults_raw, list):
        top.fail("fault", faults_raw, "an array of tables ([[fault]])")
    faults = []
    for i, f in enumerate(faults_raw, 1):
        t = _Table(path, f"fault[{i}]", f)
        faults.append(_fault(t, i, start))
    expects_raw = top._get("expect", [])
    if not isinstance(expects_raw, list) or not expects_raw:
        top.fail("expect", expects_raw, "an array of at least one table ([[expect]]): a run without an "
                 "expectation asserts nothing")
    expects = [_expect(_Table(path, f"expect[{i}]", e), i, len(faults), trace) for i, e in enumerate(expects_raw, 1)]
    top.done()
    return Scenario(path, name, description, start, ecu_can, plant_can, ecu_config, tuning, plant_scenario, timing,
                    trace, float(start_timeout), float(settle), float(after), faults, expects)
