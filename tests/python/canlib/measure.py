"""Measurements of the VM's CAN path (kernel delivery, python forwarders), kept as artifacts."""

from __future__ import annotations

import contextlib
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

from suspension_inject import rawcan
from suspension_inject.capture import Candump
from suspension_inject.dbc import REPO_ROOT, message
from suspension_inject.rig import ECU_IF, PLANT_IF, RT_PRIO, Node, ecu_config, fifo_prefix
from suspension_inject.paths import binary
from suspension_inject.stats import summary_us

from .paths import ARTIFACTS, TOOLS

# The two 1 kHz streams use the DBC's sensor and command ids, never literals.
SENSOR_ID = message("SprungSensors").frame_id
COMMAND_ID = message("ActuatorCommand").frame_id

# One file per concurrent VM run: scripts/test.sh runs the default tier (CANTEST_RUN=default)
# beside the steady-clock one, whose files keep the plain names.
RUN_SUFFIX = f"-{os.environ['CANTEST_RUN']}" if os.environ.get("CANTEST_RUN") else ""
MEASUREMENTS = ARTIFACTS / f"vcan-measurements{RUN_SUFFIX}.json"


def record(key: str, value):
    data = json.loads(MEASUREMENTS.read_text()) if MEASUREMENTS.exists() else {}
    data[key] = value
    MEASUREMENTS.parent.mkdir(parents=True, exist_ok=True)
    MEASUREMENTS.write_text(json.dumps(data, indent=1))


def paced_senders(rate_hz: int, n: int):
    """The two 1 kHz streams: vcan1 with the sensor id and vcan0 with the command id."""
    return [subprocess.Popen([sys.executable, str(TOOLS / "paced_send.py"), src, f"{fid:X}", str(rate_hz), str(n)])
            for src, fid in (("vcan1", SENSOR_ID), ("vcan0", COMMAND_ID))]


def forwarder_throughput(impl: str, rate_hz: int = 1000, seconds: float = 2.0) -> dict:
    """Two 1 kHz streams (vcan1 -> vcan0 sensor id, vcan0 -> vcan1 command id) through a forwarder:
    2,000 frames/s in all, as the sensor and command streams. Returns forwarded fraction and
    forwarding latency (candump kernel timestamps, matched by payload)."""
    cap = Candump(ARTIFACTS / f"forwarder-{impl}.log", ["vcan0", "vcan1"])
    stats_path = ARTIFACTS / f"forwarder-{impl}.json"
    fwd = subprocess.Popen([sys.executable, str(TOOLS / "forwarder.py"), "--a", "vcan1", "--b", "vcan0",
                            "--impl", impl, "--duration", str(seconds + 6), "--stats", str(stats_path)],
                           stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    ready = fwd.stdout.readline()  # `import can` takes seconds in the VM
    assert ready.strip() == "ready", f"forwarder did not start: {ready!r}"
    n = int(rate_hz * seconds)
    gens = paced_senders(rate_hz, n)
    t0 = time.monotonic()
    for g in gens:
        g.wait(60)
    gen_s = time.monotonic() - t0
    time.sleep(0.5)
    fwd.terminate()
    fwd.wait(20)
    out_stats = json.loads(stats_path.read_text()) if stats_path.exists() else None
    frames = cap.stop()
    out = {"impl": impl, "offered_per_stream": n, "generator_seconds": round(gen_s, 3), "forwarder": out_stats}
    for src, dst, fid in (("vcan1", "vcan0", SENSOR_ID), ("vcan0", "vcan1", COMMAND_ID)):
        sent = {f.data: f.t for f in frames if f.id == fid and f.channel == src}
        got = {f.data: f.t for f in frames if f.id == fid and f.channel == dst}
        lat = [got[d] - t for d, t in sent.items() if d in got]
        out[f"{src}->{dst}"] = {"sent": len(sent), "forwarded": len(lat),
                                "fraction": round(len(lat) / max(1, len(sent)), 4), **summary_us(lat)}
    out["offered_rate_fps"] = round(sum(out[k]["sent"] for k in ("vcan1->vcan0", "vcan0->vcan1")) / max(gen_s, 1e-9), 1)
    return out


def forwarder_capacity(impl: str, n: int = 4000) -> dict:
    """Frames/s a forwarder moves when offered a back-to-back flood (one direction)."""
    cap = Candump(ARTIFACTS / f"forwarder-capacity-{impl}.log", ["vcan0"])
    fwd = subprocess.Popen([sys.executable, str(TOOLS / "forwarder.py"), "--a", "vcan1", "--b", "vcan0",
                            "--impl", impl, "--duration", "60"],
                           stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    assert fwd.stdout.readline().strip() == "ready"
    subprocess.run([sys.executable, str(TOOLS / "paced_send.py"), "vcan1", f"{SENSOR_ID:X}", "1000000", str(n)], check=True)
    time.sleep(1.0)
    fwd.terminate()
    fwd.wait(20)
    frames = [f for f in cap.stop() if f.id == SENSOR_ID]
    span = frames[-1].t - frames[0].t if len(frames) > 1 else 0.0
    return {"impl": impl, "offered": n, "forwarded": len(frames),
            "forwarded_fps": round(len(frames) / span, 1) if span > 0 else None}


# -- the bare kernel path and the native floor (test_vcan_basics.py, tools/latency.py) --------
# Ids no node sends or reads (the DBC's are below 0x400).
ONE_WAY_IDS = (0x7F0, 0x7F1)
ECHO_IDS = (0x7F2, 0x7F3)


def kernel_one_way(n: int = 2000, iface: str = "vcan0") -> tuple[list[float], list[float]]:
    """Bare kernel path: raw socket A sends, socket B receives (kernel rx timestamp), and an echo:
    B answers at once and A receives (both user-space Python, stdlib sockets). Returns the
    one-way times (send call to B's receive stamp) and the Python echo times (B's receive stamp
    to A's), in seconds. The caller's scheduling policy applies (tools/latency.py runs it at
    SCHED_FIFO)."""
    tx_id, rx_id = ONE_WAY_IDS
    a = rawcan.open_raw(iface, filters=[(rx_id, 0x7FF)], timestamps=True)
    b = rawcan.open_raw(iface, filters=[(tx_id, 0x7FF)], timestamps=True)
    one_way, echo = [], []
    try:
        for i in range(n):
            t0 = time.time()
            a.send(rawcan.pack(tx_id, i.to_bytes(4, "little")))
            fid, data, t_rx = rawcan.recv_ts(b)
            assert fid == tx_id and int.from_bytes(data, "little") == i
            one_way.append(t_rx - t0)
            b.send(rawcan.pack(rx_id, data))
            fid2, _, t_rx2 = rawcan.recv_ts(a)
            assert fid2 == rx_id
            echo.append(t_rx2 - t_rx)
    finally:
        a.close()
        b.close()
    return one_way, echo


# `canproto echo --wait` values, the order tools/echo_paths.py measures them in
ECHO_WAITS = ("blocking", "ppoll", "epoll", "ppoll-stamp", "transport", "transport-signal")


def native_echo(exe: Path, prefix: list[str], n: int = 2000, iface: str = "vcan0", wait: str = "blocking") -> list[float]:
    """`canproto echo` (Rust, one socket, no processing; run under `prefix`, e.g.
    rig.fifo_prefix; `wait`: its `--wait`, the receive path) answers each frame, one every ~1 ms as the ECU's sensor frames come. The
    latency is taken as the ECU's is: an observing socket's kernel timestamps of frame and answer
    (candump's, for the ECU). Returns the times in seconds; raises AssertionError if the echo
    misses a frame or fails."""
    rx_id, tx_id = ECHO_IDS
    obs = rawcan.open_raw(iface, filters=[(rx_id, 0x7FF), (tx_id, 0x7FF)], timestamps=True)
    a = rawcan.open_raw(iface, filters=[(tx_id, 0x7FF)])
    a.settimeout(2.0)
    obs.settimeout(2.0)
    p = subprocess.Popen(prefix + [str(exe), "echo", "--iface", iface, "--rx-id", f"{rx_id:X}", "--tx-id", f"{tx_id:X}",
                                   "--count", str(n), "--wait", wait], stdout=subprocess.PIPE, text=True)
    lat = []
    try:
        assert p.stdout.readline().strip() == "echo: ready"
        for i in range(n):
            a.send(rawcan.pack(rx_id, i.to_bytes(4, "little")))
            fid, data = rawcan.unpack(a.recv(16))
            assert fid == tx_id and int.from_bytes(data, "little") == i
            # by id: with two CPUs the answer can reach this socket before the frame it answers
            # (delivery to sockets runs on the sender's CPU); the stamps are taken before that
            seen = dict((fid, t) for fid, _, t in (rawcan.recv_ts(obs), rawcan.recv_ts(obs)))
            assert set(seen) == {rx_id, tx_id}, seen
            lat.append(seen[tx_id] - seen[rx_id])
            time.sleep(0.001)
        out = p.communicate(timeout=10)[0]
    finally:
        if p.poll() is None:
            p.kill()
        a.close()
        obs.close()
    assert p.returncode == 0, out
    return lat


# -- the real-time closed loop over one interface (tools/latency.py) --------------------------
ROAD1_DEAD_ZONE = "scenarios/road1-dead-zone.toml"


def scenario_for(out: Path, duration_s: float, base: str = ROAD1_DEAD_ZONE) -> Path:
    """`base` (road 1 with the dead zone, 15 s) with its duration set to duration_s, written to
    out/scenario.toml."""
    text, n = re.subn(r"(?m)^duration_s\s*=.*$", f"duration_s = {float(duration_s)}", (REPO_ROOT / base).read_text())
    assert n == 1, f"{base} has no single duration_s line"
    path = Path(out) / "scenario.toml"
    path.write_text(f"# generated by tests/python/canlib/measure.py from {base}\n" + text)
    return path


@contextlib.contextmanager
def sched_fifo(prio: int):
    """This process at SCHED_FIFO prio for the block, then SCHED_OTHER again (root only; a
    process started inside inherits the policy). Yields whether it is at SCHED_FIFO."""
    if os.geteuid() != 0 or prio <= 0:
        yield False
        return
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
    try:
        yield True
    finally:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def realtime_closed_loop(out: Path, duration_s: float, ecu_args: list[str] | None = None,
                         capture: list[str] | None = None, hold_ms: int = 30_000, capture_prio: int = 0) -> dict:
    """The real-time closed loop as test_closed_loop.py's test_realtime_closed_loop runs it:
    ecu (SCHED_FIFO through its config, suspension_inject.rig.ecu_config) and plant-emulator (`chrt -f`
    5 below) both on vcan0 in real time, road 1 with the dead zone for duration_s, the car
    parked until the ECU is ACTIVE (--hold-until-active-ms). A `candump -L` capture of vcan0
    (`capture`: message names, default all frames) goes to out/candump.log, node logs to
    out/ecu.log and out/plant.log, the plant's metrics to out/plant-metrics.json. Returns
    {"plant": its metrics or None, "plant_exit", "ecu_exit"}; the ECU is stopped with SIGTERM
    once the plant has run the road. capture_prio > 0 runs candump at SCHED_FIFO (below the
    nodes): under a CPU load a normal-priority candump falls seconds behind, and what it has
    not read when it is stopped is lost (its kernel stamps are taken on receipt either way)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    scen = scenario_for(out, duration_s)
    iface = ECU_IF
    if capture:
        iface += "," + ",".join(f"{message(n).frame_id:03X}:7FF" for n in capture)
    with sched_fifo(capture_prio):
        cap = Candump(out / "candump.log", [iface])
    ecu = Node("ecu", [binary("ecu"), "--can", ECU_IF, "--config", ecu_config(out), *(ecu_args or [])], out / "ecu.log")
    metrics = out / "plant-metrics.json"
    plant = Node("plant", [*fifo_prefix(max(1, RT_PRIO - 5) if RT_PRIO > 0 else 0), binary("plant-emulator"),
                           "--can", ECU_IF, "--scenario", scen, "--timing", "realtime", "--metrics", metrics,
                           "--hold-until-active-ms", str(hold_ms)], out / "plant.log")
    try:
        plant.proc.wait(timeout=hold_ms / 1000 + 10 * duration_s + 120)
    finally:
        plant_rc = plant.stop()
        ecu_rc = ecu.stop()
        time.sleep(0.5)  # candump reads what is queued
        cap.stop()
    return {"plant": json.loads(metrics.read_text()) if metrics.exists() else None,
            "plant_exit": plant_rc, "ecu_exit": ecu_rc}


class Captured:
    """A capture judged without a Rig: suspension_inject.rig.Analysis reads `frames`, `on()` and
    the interfaces."""

    ecu_if, plant_if = ECU_IF, PLANT_IF

    def __init__(self, frames, events=None, directory: Path | None = None):
        self.frames = list(frames)
        self.events = list(events or [])
        self.dir = directory

    def on(self, iface: str, name: str):
        fid = message(name).frame_id
        return [f for f in self.frames if f.channel == iface and f.id == fid]
