"""Every node records its bus directly as ASAM MDF4 (`--record-mdf4`), read by asammdf.

Each node runs alone in real time on vcan0: the ECU (no plant: INIT, then SAFE; it sends its
status frames), the plant emulator (its sensor and status frames), the rig bridge on the
simulated bench. The test sends frames of an id no node uses beside them; a candump of vcan0
runs throughout. Every frame candump saw between the recording's first and last frame is in
the MDF4 file with its id, bytes and time (both take the kernel's receive stamp), and nothing
else is.
"""

from __future__ import annotations

import subprocess
import time

import pytest

from canlib.paths import ARTIFACTS
from suspension_inject.capture import Candump
from suspension_inject.dbc import REPO_ROOT
from suspension_inject.paths import binary
from suspension_inject.rig import ECU_IF, ecu_config

asammdf = pytest.importorskip("asammdf")
can = pytest.importorskip("can")

OUT = ARTIFACTS / "mdf4-record"


def node_command(node: str, out) -> list[str]:
    if node == "ecu":
        return [binary("ecu"), "--can", ECU_IF, "--config", str(ecu_config(out))]
    if node == "plant-emulator":
        return [binary("plant-emulator"), "--can", ECU_IF, "--scenario", str(REPO_ROOT / "scenarios" / "road1-dead-zone.toml"),
                "--timing", "realtime"]
    return [binary("rig-bridge"), "--can", ECU_IF, "--calibration", str(REPO_ROOT / "rig-bridge" / "config" / "sim-bench.toml"),
            "--bench", "sim", "--timing", "realtime"]


@pytest.mark.parametrize("node", ["ecu", "plant-emulator", "rig-bridge"])
def test_the_node_records_its_bus_as_mdf4_equal_to_candump(node):
    if binary(node) is None:
        pytest.skip(f"target/*/{node} not built")
    out = OUT / node
    out.mkdir(parents=True, exist_ok=True)
    mf4 = out / "bus.mf4"
    mf4.unlink(missing_ok=True)
    cap = Candump(out / "candump.log", [ECU_IF])
    log = open(out / "node.log", "wb")
    proc = subprocess.Popen([*node_command(node, out), "--record-mdf4", str(mf4)], stdout=log,
                            stderr=subprocess.STDOUT, cwd=REPO_ROOT)
    try:
        time.sleep(2.0)  # started and recording (the recorder opens its socket before the loop)
        assert proc.poll() is None, (out / "node.log").read_text()[-2000:]
        with can.Bus(interface="socketcan", channel=ECU_IF) as bus:
            for i in range(300):  # an id of no node and a few lengths
                bus.send(can.Message(arbitration_id=0x555, data=bytes([i & 0xFF] * (i % 9)), is_extended_id=False))
                time.sleep(0.002)
        time.sleep(0.5)
    finally:
        proc.terminate()
        rc = proc.wait(20)
        log.close()
    frames = [f for f in cap.stop() if f.channel == ECU_IF]
    assert rc == 0, (out / "node.log").read_text()[-2000:]
    mdf = asammdf.MDF(str(mf4))
    ids = mdf.get("CAN_DataFrame.ID")
    data = mdf.get("CAN_DataFrame.DataBytes")
    dlc = mdf.get("CAN_DataFrame.DataLength")
    abs_ns = getattr(mdf.header, "abs_time", None)  # the file's start time, as the host test reads it
    start = abs_ns / 1e9 if abs_ns is not None else mdf.header.start_time.timestamp()
    rec = [(start + float(t), int(i), bytes(d)[: int(n)]) for t, i, d, n in
           zip(ids.timestamps, ids.samples, data.samples, dlc.samples)]
    assert len(rec) > 300, len(rec)
    t0, t1 = rec[0][0] - 1e-3, rec[-1][0] + 1e-3
    seen = [(f.t, f.id, bytes(f.data)) for f in frames if t0 <= f.t <= t1]
    assert sorted((i, d) for _, i, d in rec) == sorted((i, d) for _, i, d in seen), \
        f"{len(rec)} recorded, {len(seen)} in candump"
    # same frame, same kernel stamp: pair in order per (id, data)
    by_key: dict = {}
    for t, i, d in seen:
        by_key.setdefault((i, d), []).append(t)
    dts = [abs(t - by_key[(i, d)].pop(0)) for t, i, d in sorted(rec)]
    assert max(dts) < 1e-3, max(dts)
    print(f"\nmdf4 recording of {node}: {len(rec)} frames, equal to candump, max |dt| {max(dts) * 1e6:.1f} us; "
          f"ids {sorted({i for _, i, _ in rec})}")
