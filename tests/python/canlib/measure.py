"""Measurements of the VM's CAN path (kernel delivery, python forwarders), kept as artifacts."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

from .capture import ARTIFACTS, Candump
from .dbc import message
from .stats import summary_us

# The two 1 kHz streams use the DBC's sensor and command ids, never literals.
SENSOR_ID = message("SprungSensors").frame_id
COMMAND_ID = message("ActuatorCommand").frame_id

MEASUREMENTS = ARTIFACTS / "vcan-measurements.json"
TOOLS = Path(__file__).resolve().parents[1] / "tools"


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
