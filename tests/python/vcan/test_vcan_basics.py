"""The VM's CAN path: can-utils, python-can, kernel delivery, can-gw, forwarder throughput.

Measurements are recorded in tests/artifacts/vcan-measurements.json and printed at the end of
the tier; their assertions check that the path works, not how fast (timing is not asserted).
"""

from __future__ import annotations

import os
import subprocess
import time

import can
import pytest

from suspension_inject.dbc import e2e_spec, message
from canlib.paths import ARTIFACTS
from suspension_inject.capture import Candump
from canlib.gateway import Gateway
from suspension_inject.rig import RT_PRIO, fifo_prefix
from suspension_inject.paths import binary
from canlib.measure import (COMMAND_ID, SENSOR_ID, forwarder_capacity, forwarder_throughput, kernel_one_way,
                            native_echo, paced_senders, record)
from suspension_inject.stats import summary_us


def test_cansend_candump(artifact_dir):
    cap = Candump(artifact_dir / "candump.log", ["vcan0"])
    subprocess.run(["cansend", "vcan0", "123#DEADBEEF"], check=True)
    time.sleep(0.3)
    frames = cap.stop()
    assert [(f.id, f.data) for f in frames] == [(0x123, bytes.fromhex("DEADBEEF"))]


def test_python_can_send_receive_e2e(artifact_dir):
    """python-can sends DBC-encoded, E2E-protected SprungSensors frames; a second socket receives
    them; cantools decodes; the CRC checks; and the send->receive time is recorded."""
    spec = e2e_spec("SprungSensors")
    tx = can.Bus(interface="socketcan", channel="vcan0")
    rx = can.Bus(interface="socketcan", channel="vcan0",
                 can_filters=[{"can_id": spec.frame_id, "can_mask": 0x7FF}])
    lat = []
    try:
        for i in range(200):
            data = spec.encode({"SprungPosition": 0.001 * (i % 50), "SprungAccel": -0.5}, counter=i)
            t0 = time.perf_counter()
            tx.send(can.Message(arbitration_id=spec.frame_id, data=data, is_extended_id=False))
            got = rx.recv(timeout=1.0)
            lat.append(time.perf_counter() - t0)
            assert got is not None and bytes(got.data) == data
            assert spec.crc_ok(bytes(got.data)) and spec.counter(bytes(got.data)) == i % 16
            sig = message("SprungSensors").decode(bytes(got.data))
            assert abs(sig["SprungPosition"] - 0.001 * (i % 50)) <= 1e-6
    finally:
        tx.shutdown()
        rx.shutdown()
    record("python_can_send_plus_receive", summary_us(lat))


def test_kernel_round_trip():
    """Bare kernel path: raw socket A sends, socket B receives (kernel rx timestamp), and an echo:
    B answers at once and A receives (both user-space python, stdlib sockets;
    canlib.measure.kernel_one_way)."""
    one_way, echo = kernel_one_way(2000)
    record("kernel_one_way_send_to_rx_timestamp", summary_us(one_way))
    record("kernel_rx_to_echo_rx_python_raw", summary_us(echo))


def test_native_echo_round_trip():
    """The floor of any user-space reaction on this bus, to set the ECU's beside: `canproto
    echo` (Rust, one blocking socket, no processing; at the ECU's SCHED_FIFO priority when run
    as root with chrt) answers each frame, one every ~1 ms as the ECU's sensor frames come. The
    latency is taken as the ECU's is: an observing socket's kernel timestamps of frame and
    answer (candump's, for the ECU; canlib.measure.native_echo)."""
    exe = binary("canproto")
    if exe is None:
        pytest.skip("target/*/canproto not built (cargo build --release -p can-tools)")
    rt = fifo_prefix(RT_PRIO) if os.geteuid() == 0 else []
    lat = native_echo(exe, rt, 2000)
    record("kernel_rx_to_echo_rx_native", {**summary_us(lat), "sched_fifo": bool(rt)})


def test_cangw_forwards_and_modifies(artifact_dir):
    """can-gw forwards vcan1 -> vcan0 and applies an XOR modification (the corrupt fault)."""
    cap = Candump(artifact_dir / "candump.log", ["vcan0", "vcan1"])
    with Gateway() as gw:
        gw.route("vcan1", "vcan0", SENSOR_ID)
        subprocess.run(["cansend", "vcan1", f"{SENSOR_ID:X}#0102030405"], check=True)
        time.sleep(0.2)
        gw.set_corrupt("vcan1", "vcan0", SENSOR_ID, byte=2, xor=0xFF)
        subprocess.run(["cansend", "vcan1", f"{SENSOR_ID:X}#0102030405"], check=True)
        time.sleep(0.2)
        gw.set_drop("vcan1", "vcan0", SENSOR_ID)
        subprocess.run(["cansend", "vcan1", f"{SENSOR_ID:X}#0102030405"], check=True)
        time.sleep(0.2)
    frames = cap.stop()
    on0 = [f.data.hex() for f in frames if f.channel == "vcan0" and f.id == SENSOR_ID]
    assert on0 == ["0102030405", "0102fc0405"], on0


@pytest.mark.parametrize("impl", ["raw", "python-can"])
def test_forwarder_throughput_2000fps(impl):
    """Does a Python forwarder keep up with 2,000 frames/s inside the VM? Recorded, not asserted
    beyond 'it forwarded something' (the decision it informs is documented in the README)."""
    res = forwarder_throughput(impl)
    record(f"forwarder_{impl}_2000fps", res)
    assert res["vcan1->vcan0"]["forwarded"] > 0 and res["vcan0->vcan1"]["forwarded"] > 0, res


@pytest.mark.parametrize("impl", ["raw", "python-can"])
def test_forwarder_capacity(impl):
    """How many frames/s a Python forwarder moves when flooded (its ceiling in this VM)."""
    res = forwarder_capacity(impl)
    record(f"forwarder_{impl}_capacity", res)
    assert res["forwarded"] > 0, res


def test_cangw_throughput_2000fps(artifact_dir):
    """The same load through can-gw (kernel) for comparison."""
    cap = Candump(artifact_dir / "candump.log", ["vcan0", "vcan1"])
    with Gateway() as gw:
        gw.route("vcan1", "vcan0", SENSOR_ID)
        gw.route("vcan0", "vcan1", COMMAND_ID)
        gens = paced_senders(1000, 2000)
        t0 = time.monotonic()
        for g in gens:
            g.wait(60)
        gen_s = time.monotonic() - t0
        time.sleep(0.3)
    frames = cap.stop()
    out = {"generator_seconds": round(gen_s, 3)}
    for src, dst, fid in (("vcan1", "vcan0", SENSOR_ID), ("vcan0", "vcan1", COMMAND_ID)):
        sent = {f.data: f.t for f in frames if f.id == fid and f.channel == src}
        got = {f.data: f.t for f in frames if f.id == fid and f.channel == dst}
        lat = [got[d] - t for d, t in sent.items() if d in got]
        out[f"{src}->{dst}"] = {"sent": len(sent), "forwarded": len(lat), **summary_us(lat)}
    record("cangw_2000fps", out)
    for k in ("vcan1->vcan0", "vcan0->vcan1"):
        assert out[k]["forwarded"] == out[k]["sent"] == 2000, out


@pytest.fixture
def artifact_dir(request):
    d = ARTIFACTS / "vcan" / request.node.name.replace("/", "_")
    d.mkdir(parents=True, exist_ok=True)
    return d


