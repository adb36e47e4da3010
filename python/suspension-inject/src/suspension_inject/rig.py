"""Start the real nodes on vcan, switch faults, and judge what the capture shows.

Topology (every fault test): the plant on vcan1, the ECU on vcan0, can-gw forwarding between
them (the sensor route is the rule of suspension_inject.splice, which applies per-frame faults
and starts with the first of them, or Rig.start_splice()), a candump -L capture of both
interfaces kept as the test's artifact. Extra frames (spoofs, floods) are
injected with raw sockets. The ECU gets a --state-dir of the run's own (its fault memory,
kept across the run's ECU restarts; fault-memory.bin copied to the artifact at the end).

    with Rig(artifact_dir) as rig:
        rig.start()
        rig.wait_ecu("ACTIVE", timeout=10)
        fault = rig.fault({"op": "drop", "count": 3})
        rig.sleep(0.5)
    verdict = rig.analysis()            # after the with-block: capture parsed
"""

from __future__ import annotations

import bisect
import csv
import json
import math
import os
import re
import shutil
import signal
import socket
import subprocess
import tempfile
import threading
import time
from pathlib import Path

from . import cgw, rawcan, splice
from .capture import Candump, Frame, move_out
from .dbc import e2e_spec, message
from .e2echeck import Checker
from .paths import REPO_ROOT, binary
from .stats import summary_us

SENSOR, COMMAND, ECU_STATUS, PLANT_STATUS = "SprungSensors", "ActuatorCommand", "EcuStatus", "PlantStatus"
ECU_SAFETY = "EcuSafety"
PLANT_IF, ECU_IF = "vcan1", "vcan0"


def choices(msg_name: str, sig_name: str) -> dict[str, int]:
    """Label -> value of a DBC enumeration (VAL_ table)."""
    sig = message(msg_name).get_signal_by_name(sig_name)
    return {str(label): int(value) for value, label in sig.choices.items()}


ECU_STATE = choices(ECU_STATUS, "EcuState")
ECU_MODE = choices(COMMAND, "EcuMode")
PLANT_STATE = choices(PLANT_STATUS, "PlantState")
SAFETY_REASON = choices(ECU_SAFETY, "SafetyReason")
# EcuSafety's plausibility-monitor flags (the DBC's comments say what each one means)
PLAUSIBILITY_FLAGS = ("FlagInnovation", "FlagRateOfChange", "FlagFrozen", "FlagSaturationSustained")


def scenario_path() -> Path | None:
    """The test tier's plant scenario: $CANTEST_SCENARIO (relative to the repository), else
    tests/python/scenarios/vcan-faults.toml, else a road-1 file of scenarios/."""
    if REPO_ROOT is None:
        return None
    env = os.environ.get("CANTEST_SCENARIO")
    if env:
        return REPO_ROOT / env
    own = REPO_ROOT / "tests" / "python" / "scenarios" / "vcan-faults.toml"
    if own.exists():  # road 1, dead zone, 600 s, real time: outlives every test
        return own
    files = sorted((REPO_ROOT / "scenarios").glob("*.toml"))
    pref = [f for f in files if "road1" in f.name and "dead" in f.name] or [f for f in files if "road1" in f.name]
    return (pref or files or [None])[0]


def missing_prerequisites() -> str | None:
    for b in ("ecu", "plant-emulator"):
        if binary(b) is None:
            return f"target/*/{b} not built (cargo build --release -p ecu -p plant-emulator)"
    if scenario_path() is None or not scenario_path().exists():
        return "no scenario file in scenarios/"
    if REPO_ROOT is None or not (REPO_ROOT / "ecu" / "config" / "car.toml").exists():
        return "ecu/config/car.toml missing"
    return None


# The emulated VM (qemu TCG) runs the ECU many times slower than a real ECU: kernel receive
# stamp to processing can exceed car.toml's max_frame_age_us (sized for a real ECU) under load,
# which then rejects clean frames as stale. The tier runs car.toml with that key (and the slack below) raised to
# VM_MAX_FRAME_AGE_US: still far below T_safe (5 ms), which, like the plant's 10 ms command
# timeout, is unchanged. CANTEST_ECU_CONFIG=<file> runs another config (e.g. car.toml itself on
# a real machine).
VM_MAX_FRAME_AGE_US = 2000
# Likewise the missed-cycle slack (a cycle counts as missed at period + slack after the last
# good frame): the lockstep plant's frames reach the ECU irregularly in the VM, and with
# car.toml's slack the ECU flaps ACTIVE <-> DEGRADED on a clean stream. Raised to the largest
# value the config accepts,
# one period; T_safe and the K held cycles are unchanged, so SAFE and the hold limit are judged
# as on a car.
VM_DEADLINE_SLACK_US = 1000
# Both nodes run SCHED_FIFO in the tier (the ECU through its own [realtime] key, the plant under
# chrt), as on a deployed ECU: otherwise the tier's Python (capture monitor, fault switcher)
# preempts them for milliseconds inside the slow VM. 0 (CANTEST_RT_PRIO=0) turns it off.
RT_PRIO = int(os.environ.get("CANTEST_RT_PRIO", "50"))


# tests/vm/run.sh --steady-clock: the guest's clock counts emulated instructions, so the host's
# stalls do not show in guest time. There the nodes run in real time and the ECU runs car.toml's
# own supervision values (only the SCHED_FIFO priority is set, as on a deployed ECU).
STEADY_CLOCK = bool(os.environ.get("VMTEST_ICOUNT"))


def fifo_prefix(prio: int) -> list[str]:
    """`chrt -f prio` to put before a command, or nothing when prio is 0 or chrt is missing."""
    return ["chrt", "-f", str(prio)] if prio > 0 and shutil.which("chrt") else []


def ecu_config(out_dir: Path, base: Path | None = None) -> Path:
    """The ECU config of the test tier, written to out_dir/ecu-vm.toml: `base` (default
    ecu/config/car.toml) with the SCHED_FIFO priority set and, outside the steady-clock VM, the
    frame age and missed-cycle slack raised. $CANTEST_ECU_CONFIG (relative to the repository)
    replaces the whole file."""
    env = os.environ.get("CANTEST_ECU_CONFIG")
    if env:
        return REPO_ROOT / env
    base = Path(base) if base is not None else REPO_ROOT / "ecu" / "config" / "car.toml"
    vm = base.read_text()
    if not STEADY_CLOCK:
        vm, n = re.subn(r"(?m)^max_frame_age_us\s*=\s*\d+", f"max_frame_age_us = {VM_MAX_FRAME_AGE_US}", vm)
        assert n == 1, f"{base} has no single [supervisor] max_frame_age_us line to raise for the VM"
        vm, n = re.subn(r"(?m)^deadline_slack_us\s*=\s*\d+", f"deadline_slack_us = {VM_DEADLINE_SLACK_US}", vm)
        assert n == 1, f"{base} has no single [supervisor] deadline_slack_us line to raise for the VM"
    vm, n = re.subn(r"(?m)^sched_fifo_priority\s*=\s*\d+", f"sched_fifo_priority = {RT_PRIO}", vm)
    assert n == 1, f"{base} has no single [realtime] sched_fifo_priority line"
    path = Path(out_dir) / "ecu-vm.toml"
    path.write_text(f"# generated by suspension_inject.rig from {base} (VM tier"
                    + (", steady clock: supervision as shipped" if STEADY_CLOCK else "") + ")\n" + vm)
    return path


class Node:
    """A node process whose stdout/stderr go to a local temporary file (tmpfs in the VM),
    appended to `log` (the artifact) when it stops: a write to the VM's 9p artifact share is a
    synchronous round trip through qemu's main loop, which stalls the whole guest (bus-wide
    silences in the fault tier while the ECU logged transitions there)."""

    def __init__(self, name: str, argv: list[str], log: Path):
        self.name, self.argv = name, [str(a) for a in argv]
        self._final = Path(log)
        fd, tmp = tempfile.mkstemp(prefix=f"{name}-", suffix=".log")
        os.close(fd)
        self._tmp = Path(tmp)
        self._log = open(self._tmp, "ab")
        self._log.write(f"$ {' '.join(self.argv)}\n".encode())
        self._log.flush()
        self.proc = subprocess.Popen(self.argv, stdout=self._log, stderr=subprocess.STDOUT, cwd=REPO_ROOT)
        self.t_start = time.time()

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, sig=signal.SIGTERM, timeout=10.0) -> int:
        if self.alive():
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._log.close()
        with open(self._final, "ab") as out:
            out.write(self._tmp.read_bytes())
        self._tmp.unlink()
        return self.proc.returncode


class Monitor(threading.Thread):
    """Collects EcuStatus / PlantStatus / ActuatorCommand frames seen on vcan0 (raw socket, kernel
    timestamps) so a test can wait for a state while it runs."""

    def __init__(self, iface=ECU_IF):
        super().__init__(daemon=True)
        self.iface = iface
        ids = [message(n).frame_id for n in (ECU_STATUS, PLANT_STATUS)]
        self.sock = rawcan.open_raw(iface, filters=[(i, 0x7FF) for i in ids], timestamps=True)
        self.sock.settimeout(0.2)
        self.frames: list[Frame] = []
        self.lock = threading.Lock()
        self.running = True

    def run(self):
        while self.running:
            try:
                fid, data, t = rawcan.recv_ts(self.sock)
            except (socket.timeout, OSError):
                continue
            with self.lock:
                self.frames.append(Frame(t, self.iface, fid, data))

    def latest(self, name: str) -> tuple[float, dict] | None:
        fid = message(name).frame_id
        with self.lock:
            for f in reversed(self.frames):
                if f.id == fid:
                    return f.t, f.decode()
        return None

    def stop(self):
        self.running = False
        self.join(2)
        self.sock.close()


class Rig:
    def __init__(self, artifact_dir: Path, timing: str | None = None, plant_trace: bool = False, *,
                 ecu_if: str = ECU_IF, plant_if: str = PLANT_IF, plant_scenario: Path | None = None,
                 ecu_config: Path | None = None, tune_ecu_config: bool = True):
        """plant_trace: the plant writes its per-cycle trace (--trace, ground truth such as the
        true sprung acceleration) to a local temporary file, kept as plant-trace.csv.
        plant_scenario: the plant's scenario file (default: the test tier's, scenario_path()).
        ecu_config: the ECU's config (default ecu/config/car.toml); tune_ecu_config: run it as
        the test tier does (ecu_config(): SCHED_FIFO priority, VM frame age and slack)."""
        self.plant_trace = plant_trace
        self.ecu_if, self.plant_if = ecu_if, plant_if
        self.plant_scenario = plant_scenario
        self.ecu_config_base, self.tune_ecu_config = ecu_config, tune_ecu_config
        self._trace_tmp: list[Path] = []
        self.dir = Path(artifact_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.timing = timing or os.environ.get("CANTEST_TIMING", "realtime" if STEADY_CLOCK else "lockstep")
        self.ecu: Node | None = None
        self.state_dir: Path | None = None  # the ECU's --state-dir (its fault memory)
        self.plant: Node | None = None
        self.exits: dict[str, list[int]] = {"ecu": [], "plant": []}
        self.frames: list[Frame] = []
        self.events: list[tuple[float, str]] = []

    # -- lifecycle ------------------------------------------------------------------------
    def __enter__(self):
        subprocess.run(["cangw", "-F"], capture_output=True)
        ecu_if, plant_if = self.ecu_if, self.plant_if
        self.capture = Candump(self.dir / "candump.log", [ecu_if, plant_if])
        self.routes = []
        for src, dst, name in ((plant_if, ecu_if, PLANT_STATUS), (plant_if, ecu_if, "UnsprungMonitor"),
                               (ecu_if, plant_if, COMMAND), (ecu_if, plant_if, ECU_STATUS),
                               (ecu_if, plant_if, "EcuStats")):
            self.route(src, dst, message(name).frame_id, True)
        # The sensor route is the splice's rule with nothing changed; the splice process (a
        # Python start, seconds in the emulated VM) starts when a fault first needs it.
        self.splice = None
        self._nl = cgw.Netlink()
        self._nl.add(splice.plain_rule(plant_if, ecu_if, message(SENSOR).frame_id))
        self.event(f"route {plant_if}->{ecu_if} {message(SENSOR).frame_id:03X} on (the splice's)")
        self.monitor = Monitor(ecu_if)
        self.monitor.start()
        return self

    def route(self, src, dst, fid, on: bool):
        rule = ["-s", src, "-d", dst, "-e", "-f", f"{fid:03X}:7FF"]
        subprocess.run(["cangw", "-A" if on else "-D", *rule], check=True, capture_output=True)
        self.event(f"route {src}->{dst} {fid:03X} {'on' if on else 'off'}")

    def __exit__(self, *exc):
        for name in ("ecu", "plant"):
            node = getattr(self, name)
            if node is not None:
                self.exits[name].append(node.stop())
        self.monitor.stop()
        if self.splice is not None:
            self.splice.stdin.close()
            self.splice.wait(20)
        self._nl.sock.close()
        subprocess.run(["cangw", "-F"], capture_output=True)
        self.frames = self.capture.stop()
        (self.dir / "events.json").write_text(json.dumps(self.events, indent=0))
        if self.state_dir is not None:
            for f in self.state_dir.glob("fault-memory.bin*"):
                shutil.copy(f, self.dir / f.name)
            shutil.rmtree(self.state_dir, ignore_errors=True)
            self.state_dir = None
        # the trace of the last plant process (a restarted plant's trace starts again at t = 0)
        for i, tmp in enumerate(self._trace_tmp):
            if tmp.exists():
                name = "plant-trace.csv" if i == len(self._trace_tmp) - 1 else f"plant-trace-{i}.csv"
                move_out(tmp, self.dir / name)

    def event(self, what: str):
        self.events.append((time.time(), what))

    def start_plant(self):
        exe = binary("plant-emulator")
        rt = fifo_prefix(max(1, RT_PRIO - 5) if RT_PRIO > 0 else 0)
        trace = []
        if self.plant_trace:
            # a local file (tmpfs in the VM): the plant writes it every cycle, and a write to the
            # VM's 9p artifact share would stall the guest; moved to the artifact dir at the end
            fd, tmp = tempfile.mkstemp(prefix="plant-trace-", suffix=".csv")
            os.close(fd)
            self._trace_tmp.append(Path(tmp))
            trace = ["--trace", tmp]
        self.plant = Node("plant", [*rt, exe, "--can", self.plant_if, "--scenario", self.plant_scenario or scenario_path(),
                                    "--timing", self.timing,
                                    *trace], self.dir / "plant.log")
        self.event("plant started")

    def start_ecu(self):
        exe = binary("ecu")
        if self.ecu_config_base is not None and not self.tune_ecu_config:
            config = self.ecu_config_base
        else:
            config = ecu_config(self.dir, self.ecu_config_base)
        if self.state_dir is None:
            # one per run, kept across ECU restarts; local (tmpfs in the VM): an fsync on the
            # VM's 9p artifact share stalls the guest. Its memory is copied out at the end.
            self.state_dir = Path(tempfile.mkdtemp(prefix="ecu-state-"))
        self.ecu = Node("ecu", [exe, "--can", self.ecu_if, "--config", config, "--state-dir", self.state_dir],
                        self.dir / "ecu.log")
        self.event("ecu started")

    def start(self):
        self.start_ecu()
        self.start_plant()

    def stop_node(self, name: str, sig=signal.SIGTERM) -> int:
        node = getattr(self, name)
        self.event(f"{name} signal {sig.name}")
        rc = node.stop(sig)
        self.exits[name].append(rc)
        setattr(self, name, None)
        return rc

    # -- waiting ------------------------------------------------------------------------------
    def sleep(self, s: float):
        time.sleep(s)

    def wait_ecu(self, state: str, timeout: float = 10.0) -> float:
        """Wait for an EcuStatus with EcuState == state; returns its time."""
        return self._wait(ECU_STATUS, "EcuState", ECU_STATE[state], timeout)

    def wait_plant(self, state: str, timeout: float = 10.0) -> float:
        return self._wait(PLANT_STATUS, "PlantState", PLANT_STATE[state], timeout)

    def _wait(self, msg, sig, value, timeout):
        t_end = time.time() + timeout
        t0 = time.time()
        while time.time() < t_end:
            got = self.monitor.latest(msg)
            if got and got[0] >= t0 - 0.05 and got[1].get(sig) == value:
                return got[0]
            for n in (self.ecu, self.plant):
                if n is not None and not n.alive():
                    raise AssertionError(f"{n.name} exited with {n.proc.returncode} while waiting for {sig}={value}")
            time.sleep(0.02)
        last = self.monitor.latest(msg)
        raise AssertionError(f"timeout waiting for {msg}.{sig} == {value}; last {last}")

    # -- faults -------------------------------------------------------------------------------
    def start_splice(self):
        """Starts the splice process (suspension_inject.splice) unless it runs; it takes over the
        sensor route."""
        if self.splice is not None:
            return
        self.splice = subprocess.Popen(splice.command(self.plant_if, self.ecu_if, message(SENSOR).frame_id),
                                       stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        ready = self.splice.stdout.readline().strip()
        assert ready == "ready", f"splice did not start: {ready!r}"
        self.event("splice started")

    def fault(self, cmd: dict) -> dict:
        """A sensor-path fault (see suspension_inject.splice); returns when can-gw forwards again.
        The first starts the splice (call start_splice() ahead when the fault's time matters)."""
        self.start_splice()
        self.event(f"fault {json.dumps(cmd)}")
        self.splice.stdin.write(json.dumps(cmd) + "\n")
        self.splice.stdin.flush()
        line = self.splice.stdout.readline().strip()
        kind, _, payload = line.partition(" ")
        assert kind == "ok", f"splice: {line}"
        res = json.loads(payload)
        self.event(f"fault done {cmd['op']}")
        return res

    def inject(self, iface: str, frames: list[tuple[int, bytes]], rate_hz: float) -> tuple[int, float]:
        """Send frames paced at rate_hz (schedule-based); returns (sent, seconds)."""
        self.event(f"inject {len(frames)} frames on {iface}")
        s = rawcan.open_raw(iface, filters=[])
        period = 1.0 / rate_hz
        t0 = time.monotonic()
        t_next = t0
        sent = 0
        for fid, data in frames:
            now = time.monotonic()
            if t_next > now:
                time.sleep(t_next - now)
            try:
                s.send(rawcan.pack(fid, data))
                sent += 1
            except OSError:
                pass
            t_next += period
        s.close()
        return sent, time.monotonic() - t0

    # -- judging the capture ------------------------------------------------------------------
    def on(self, iface: str, name: str) -> list[Frame]:
        fid = message(name).frame_id
        return [f for f in self.frames if f.channel == iface and f.id == fid]


class Analysis:
    """What the capture of vcan0 (the ECU's side) and vcan1 (the plant's side) shows."""

    def __init__(self, rig: Rig):
        self.rig = rig
        sens_spec = e2e_spec(SENSOR)
        self.t_safe = sens_spec.timeout_ms / 1000.0
        self.cycle = sens_spec.cycle_ms / 1000.0
        chk = Checker(SENSOR)
        # (frame, the E2E judge's Result): `accepted` is what a receiver may use; a frame of
        # verdict ok is not accepted while the stream recovers from invalid
        self.judged = [(f, chk.judge(f.data, f.t)) for f in rig.on(rig.ecu_if, SENSOR)]
        self.sensors = [(f, r.verdict) for f, r in self.judged]
        self.commands = [(f, f.decode()) for f in rig.on(rig.ecu_if, COMMAND) if len(f.data) == e2e_spec(COMMAND).dlc]
        self.ecu_status = [(f, f.decode()) for f in rig.on(rig.ecu_if, ECU_STATUS) if f.decode()]
        self.ecu_safety = [(f, f.decode()) for f in rig.on(rig.ecu_if, ECU_SAFETY) if f.decode()]
        self.plant_status = [(f, f.decode()) for f in rig.on(rig.plant_if, PLANT_STATUS) if f.decode()]

    def valid_sensor_times(self):
        return [f.t for f, r in self.judged if r.accepted]

    def commands_from_bad_frames(self, max_hold: int = 3) -> list[dict]:
        """Commands computed from an invalid or stale sensor frame. The rule (issues 4, 6, 18):
        - a command with v != 0 in ACTIVE, or in DEGRADED (a held command: issue 4 lets the
          supervisor hold the last good command for at most K = `max_hold` missed cycles), is
          computed from the sensor frame whose counter it echoes. That frame must be valid (the
          DBC's E2E rules, judged on the capture: accepted, not only of verdict ok) and not stale: received on vcan0 at most
          T_safe + one cycle before the command, the instant by which the ECU must be SAFE
          when no valid frame follows (the SAFE criterion's own bound). A held command echoes
          the last good frame: it is computed from that valid frame, not from the missed or
          rejected one; more than K consecutive DEGRADED commands with v != 0 echoing the same
          frame are a violation;
        - in SAFE the ECU ramps the force it had toward zero (issue 18): v != 0 is legitimate
          when |v| does not grow and v keeps the sign of the command before it (computed from no
          frame); a SAFE command whose |v| grows, or that changes sign, is a violation;
        - a command with v == 0 (DEGRADED after K holds, SAFE, INIT, FAULT) is the safe output,
          computed from no frame; any other mode with v != 0 is a violation."""
        bad = []
        live = {ECU_MODE["ACTIVE"], ECU_MODE["DEGRADED"]}
        zero = message(COMMAND).get_signal_by_name("ControlInput").scale / 2
        sensors = [(f.t, sens_counter(f), r.accepted) for f, r in self.judged]
        j = 0
        window = []
        held_echo, held_n = None, 0
        v_prev = 0.0
        for f, sig in self.commands:
            while j < len(sensors) and sensors[j][0] <= f.t:
                window.append(sensors[j])
                j += 1
            window = [w for w in window if w[0] >= f.t - self.t_safe - self.cycle]
            echo, mode, v = sig["SensorCounterEcho"], sig["EcuMode"], sig["ControlInput"]
            last, v_prev = v_prev, v
            if abs(v) <= zero:
                continue
            if mode == ECU_MODE["SAFE"]:
                if abs(v) > abs(last) + zero or v * last <= 0:
                    bad.append({"t": f.t, "echo": echo, "mode": mode, "v": v, "v_before": last,
                                "why": "v != 0 in SAFE not ramping toward 0"})
                continue
            if mode not in live:
                bad.append({"t": f.t, "echo": echo, "mode": mode, "v": v, "why": "v != 0 outside ACTIVE/DEGRADED/SAFE"})
                continue
            if mode == ECU_MODE["DEGRADED"]:
                held_n = held_n + 1 if echo == held_echo else 1
                held_echo = echo
                if held_n > max_hold:
                    bad.append({"t": f.t, "echo": echo, "mode": mode, "v": v, "why": f"held {held_n} > K = {max_hold}"})
                    continue
            else:
                held_echo, held_n = echo, 0
            if not any(c == echo and ok for _t, c, ok in window):
                bad.append({"t": f.t, "echo": echo, "mode": mode, "v": v, "why": "no valid frame within T_safe + 1 cycle",
                            "candidates": [(round(t, 6), c, ok) for t, c, ok in window if c == echo]})
        return bad

    def foreign_sensor_frames(self) -> list[Frame]:
        """Sensor frames on vcan0 (the ECU's side) whose payload the plant never sent on vcan1:
        forged by a second sender, or rewritten on the way (suspension_inject.splice). Counter and CRC
        make the plant's payloads distinct, so a payload match is the same frame."""
        sent = {f.data for f in self.rig.on(self.rig.plant_if, SENSOR)}
        return [f for f, _r in self.judged if f.data not in sent]

    def commands_from(self, frames: list[Frame], after: float) -> list[dict]:
        """Commands after `after` with v != 0 in ACTIVE or DEGRADED computed from one of
        `frames`: the latest sensor frame on vcan0 before the command that carries the
        counter it echoes (within T_safe + one cycle) is one of them."""
        ids = {id(f) for f in frames}
        live = {ECU_MODE["ACTIVE"], ECU_MODE["DEGRADED"]}
        zero = message(COMMAND).get_signal_by_name("ControlInput").scale / 2
        sens = [(f.t, sens_counter(f), f) for f, _r in self.judged]
        out, j, latest = [], 0, {}
        for f, sig in self.commands:
            while j < len(sens) and sens[j][0] <= f.t:
                latest[sens[j][1]] = sens[j]
                j += 1
            if f.t <= after or sig["EcuMode"] not in live or abs(sig["ControlInput"]) <= zero:
                continue
            src = latest.get(sig["SensorCounterEcho"])
            if src is not None and f.t - src[0] <= self.t_safe + self.cycle and id(src[2]) in ids:
                out.append({"t": f.t, "echo": sig["SensorCounterEcho"], "mode": sig["EcuMode"],
                            "v": sig["ControlInput"], "from_t": src[0]})
        return out

    def ecu_first_safety(self, pred, after: float, before: float | None = None):
        """Time of the first EcuSafety frame after `after` (and up to `before`) whose signals
        satisfy `pred`, or None."""
        return self.first(self.ecu_safety, pred, after, before)

    def ecu_alive(self) -> list[tuple[float, float]]:
        """Intervals in which an ECU process was on the bus: from its first frame after each
        start to the signal that stopped it (from the rig's events)."""
        ecu_ids = {message(n).frame_id for n in (COMMAND, ECU_STATUS)}
        ecu_t = [f.t for f in self.rig.frames if f.channel == self.rig.ecu_if and f.id in ecu_ids]
        out, t_start = [], None
        for t, what in self.rig.events + [(float("inf"), "end")]:
            if what == "ecu started":
                t_start = next((x for x in ecu_t if x >= t), None)
            elif (what.startswith("ecu signal") or what == "end") and t_start is not None:
                out.append((t_start, t))
                t_start = None
        return out

    def first(self, seq, pred, after: float, before: float | None = None):
        for f, sig in seq:
            if f.t >= after and (before is None or f.t <= before) and pred(sig):
                return f.t
        return None

    def ecu_first_safe(self, after: float):
        """First indication of SAFE (a command with EcuMode SAFE, or EcuStatus SAFE) after t."""
        a = self.first(self.commands, lambda s: s["EcuMode"] == ECU_MODE["SAFE"], after)
        b = self.first(self.ecu_status, lambda s: s["EcuState"] == ECU_STATE["SAFE"], after)
        cands = [x for x in (a, b) if x is not None]
        return (min(cands), "command" if a is not None and min(cands) == a else "status") if cands else (None, None)

    def ecu_first_detect(self, after: float):
        """First frame showing the ECU noticed something: a fault flag, a state other than ACTIVE,
        or a rejected-frame counter above its value before `after`."""
        before = [s for f, s in self.ecu_status if f.t < after]
        base = before[-1]["RejectedFrames"] if before else 0
        a = self.first(self.ecu_status, lambda s: s["EcuState"] != ECU_STATE["ACTIVE"] or s["FaultSensorInvalid"]
                       or s["FaultSensorTimeout"] or s["FaultDegraded"] or s["RejectedFrames"] != base, after)
        b = self.first(self.commands, lambda s: s["EcuMode"] != ECU_MODE["ACTIVE"], after)
        cands = [x for x in (a, b) if x is not None]
        return min(cands) if cands else None

    def rejected_between(self, t0: float, t1: float) -> int | None:
        """Frames the ECU rejected in [t0, t1], from EcuStatus.RejectedFrames (a count modulo
        256 per process): the steps between consecutive status frames of one ECU process, and
        a restarted process's first value (it counts from 0). None without a status before t0."""
        # which process sent a status: the latest started by then (its final status comes
        # after the signal that ended its interval)
        starts = [a for a, _b in self.ecu_alive()]
        st = [(f.t, bisect.bisect_right(starts, f.t), s["RejectedFrames"]) for f, s in self.ecu_status if f.t <= t1]
        prev = [x for x in st if x[0] < t0]
        if not prev:
            return None
        total, (_, p_last, v_last) = 0, prev[-1]
        for _t, p, v in (x for x in st if x[0] >= t0):
            total += (v - v_last) % 256 if p == p_last else v
            p_last, v_last = p, v
        return total

    def ecu_active_after(self, t: float):
        return self.first(self.ecu_status, lambda s: s["EcuState"] == ECU_STATE["ACTIVE"], t)

    def plant_first(self, pred, after: float):
        return self.first(self.plant_status, pred, after)

    def bus_silences(self, t0: float, t1: float, min_s: float = 0.003) -> list[tuple[float, float]]:
        """(start, length) of the intervals in [t0, t1] in which no frame at all was seen on
        either interface. With the plant sending at about 1 kHz and the ECU answering, such a
        silence means no node ran: in the emulated VM, the whole guest stood still."""
        ts = sorted(f.t for f in self.rig.frames if t0 <= f.t <= t1)
        return [(a, b - a) for a, b in zip(ts, ts[1:]) if b - a >= min_s]

    def reaction_latency(self, t0=None, t1=None) -> dict:
        """Sensor frame in -> command out on vcan0 (candump kernel timestamps), matched by
        SensorCounterEcho to the latest sensor frame with that counter: summary_us of
        reaction_times."""
        return summary_us(self.reaction_times(t0, t1))

    def reaction_times(self, t0=None, t1=None) -> list[float]:
        """The reaction times of reaction_latency, in seconds (tests/python/tools/latency.py's percentiles
        and histogram)."""
        lat = []
        last_by_counter = {}
        events = sorted([(f.t, 0, f) for f, r in self.judged if r.accepted] +
                        [(f.t, 1, (f, s)) for f, s in self.commands], key=lambda e: (e[0], e[1]))
        for t, kind, obj in events:
            if t0 is not None and t < t0 or t1 is not None and t > t1:
                continue
            if kind == 0:
                last_by_counter[sens_counter(obj)] = t
            else:
                f, s = obj
                ts = last_by_counter.pop(s["SensorCounterEcho"], None)
                if ts is not None and 0 <= t - ts < 0.05:
                    lat.append(t - ts)
        return lat


    def true_sprung_rms(self, t0: float, t1: float) -> dict:
        """RMS of the plant's true sprung acceleration (its simulated state, not the sensor)
        over the cycles whose sensor frame reached vcan1 in [t0, t1], from the plant's trace
        (Rig(plant_trace=True)). Trace rows are matched to the capture by the sensor values they
        record (position and acceleration as sent, in DBC raw units): the row offset most frames
        agree on. {"rms", "n", "match"} or {"error": why}."""
        path = self.rig.dir / "plant-trace.csv"
        if not path.exists():
            return {"error": "no plant trace"}
        msg = message(SENSOR)
        pos, acc = msg.get_signal_by_name("SprungPosition"), msg.get_signal_by_name("SprungAccel")
        with open(path, newline="") as fh:
            rows = list(csv.DictReader(fh))
        keys: dict[tuple[int, int], list[int]] = {}
        for i, r in enumerate(rows):
            k = (round(float(r["sensor_position_m"]) / pos.scale), round(float(r["sensor_accel_mps2"]) / acc.scale))
            keys.setdefault(k, []).append(i)
        frames = self.rig.on(self.rig.plant_if, SENSOR)
        idx = [i for i, f in enumerate(frames) if t0 - 0.1 <= f.t <= t1 + 0.1 and len(f.data) == msg.length]
        if not idx:
            return {"error": "no plant sensor frame in the window"}
        votes: dict[int, int] = {}
        for i in idx:
            raw = msg.decode(frames[i].data, decode_choices=False, scaling=False)
            for row in keys.get((raw["SprungPosition"], raw["SprungAccel"]), ()):
                votes[row - i] = votes.get(row - i, 0) + 1
        if not votes:
            return {"error": "no trace row matches the capture"}
        off, n_match = max(votes.items(), key=lambda kv: kv[1])
        match = n_match / len(idx)
        if match < 0.5:
            return {"error": f"trace rows match only {match * 100:.0f} % of the frames"}
        acc_true = [float(rows[i + off]["sprung_accel_mps2"]) for i in idx
                    if t0 <= frames[i].t <= t1 and 0 <= i + off < len(rows)]
        if not acc_true:
            return {"error": "no trace row in the window"}
        return {"rms": math.sqrt(sum(a * a for a in acc_true) / len(acc_true)), "n": len(acc_true),
                "match": round(match, 3)}


def sens_counter(f: Frame) -> int | None:
    return e2e_spec(SENSOR).counter(f.data) if len(f.data) == e2e_spec(SENSOR).dlc else None
