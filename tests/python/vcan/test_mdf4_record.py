"""The ECU records its bus directly as ASAM MDF4 (`ecu --record-mdf4`), read by asammdf.

The ECU runs alone on vcan0 (no plant: INIT, then SAFE; it sends its status frames) while this
test sends sensor frames; a candump of vcan0 runs beside it. Every frame candump saw between
the recording's first and last frame is in the MDF4 file with its id, bytes and time (both
take the kernel's receive stamp), and nothing else is.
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


def test_the_ecu_records_its_bus_as_mdf4_equal_to_candump():
    if binary("ecu") is None:
        pytest.skip("target/*/ecu not built")
    OUT.mkdir(parents=True, exist_ok=True)
    mf4 = OUT / "ecu-bus.mf4"
    mf4.unlink(missing_ok=True)
    cap = Candump(OUT / "candump.log", [ECU_IF])
    log = open(OUT / "ecu.log", "wb")
    proc = subprocess.Popen([binary("ecu"), "--can", ECU_IF, "--config", str(ecu_config(OUT)),
                             "--record-mdf4", str(mf4)], stdout=log, stderr=subprocess.STDOUT, cwd=REPO_ROOT)
    try:
        deadline = time.monotonic() + 30
        while b"recording the bus as MDF4" not in (OUT / "ecu.log").read_bytes():
            assert proc.poll() is None and time.monotonic() < deadline, (OUT / "ecu.log").read_text()[-2000:]
            time.sleep(0.1)
        time.sleep(0.5)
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
    assert rc == 0, (OUT / "ecu.log").read_text()[-2000:]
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
    print(f"\nmdf4 recording: {len(rec)} frames, equal to candump, max |dt| {max(dts) * 1e6:.1f} us; "
          f"ids {sorted({i for _, i, _ in rec})}")
