"""Measurement and calibration of the ECU over XCP on CAN, checked by pyxcp (issue 15).

The closed loop runs in real time (plant, ECU, the tier's routes and splice: `Rig`) with the
ECU on the observer whose pole is the calibratable `w` (`observer = "measured-accel-2"`; the
shipped internal-model observer has no such pole). The master is pyxcp 0.29 over python-can
socketcan on vcan0, its error handler off so each negative response is seen as sent. Ids,
events and characteristics come from dbc/calibration.toml, the addresses from the A2L the ECU
generates (`ecu --a2l`, checked against the description).
"""

from __future__ import annotations

import re
import statistics
import subprocess
import struct
import time
import tomllib
import zlib

import pytest

from canlib.measure import record
from canlib.paths import ARTIFACTS
from suspension_inject.capture import Candump
from suspension_inject.dbc import REPO_ROOT, message
from suspension_inject.paths import binary
from suspension_inject.rig import ECU_IF, ECU_STATE, PLANT_IF, STEADY_CLOCK, Rig, missing_prerequisites

pyxcp = pytest.importorskip("pyxcp")
from pyxcp.types import XcpResponseError  # noqa: E402

from canlib.xcpmaster import (  # noqa: E402
    DESC, FMT, BusReader, DtoCollector, a2l_addresses, characteristics, enlarge_rcvbuf, f32, make_master,
    measurements)

OUT = ARTIFACTS / "xcp"
def _from_the_a2l():
    """The addresses pyxcp uses, from the A2L the ECU generates (`ecu --a2l`), checked against
    dbc/calibration.toml's packing rule."""
    exe = binary("ecu")
    if exe is None:
        return measurements(), characteristics()
    OUT.mkdir(parents=True, exist_ok=True)
    a2l = OUT / f"{DESC['xcp']['station']}.a2l"
    subprocess.run([exe, "--a2l", str(a2l)], check=True, capture_output=True)
    meas, chars = a2l_addresses(a2l.read_text())
    assert (meas, chars) == (measurements(), characteristics()), "the A2L and the description disagree"
    return meas, chars


MEAS, CHARS = _from_the_a2l()
ERR = {"cmd_unknown": 0x20, "cmd_syntax": 0x21, "out_of_range": 0x22, "write_protected": 0x23,
       "access_denied": 0x24, "sequence": 0x29, "daq_config": 0x2A, "memory_overflow": 0x30}


def code(e: XcpResponseError) -> int:
    return int(e.get_error_code())


@pytest.fixture(scope="module")
def loop():
    """Plant and ECU in real time on the tier's rig, the ECU ACTIVE."""
    why = missing_prerequisites()
    if why:
        pytest.skip(why)
    OUT.mkdir(parents=True, exist_ok=True)
    base = (REPO_ROOT / "ecu" / "config" / "car.toml").read_text()
    base, n = re.subn(r'(?m)^observer = "internal-model"', 'observer = "measured-accel-2"', base)
    assert n == 1
    (OUT / "ecu-xcp-base.toml").write_text(base)
    with Rig(OUT, timing="realtime", ecu_config=OUT / "ecu-xcp-base.toml") as rig:
        rig.start()
        rig.wait_ecu("ACTIVE", timeout=30)
        yield rig
    assert rig.exits["ecu"] == [0], (OUT / "ecu.log").read_text()[-3000:]


@pytest.fixture
def master(loop):
    policy = DtoCollector()
    m = make_master(ECU_IF, policy=policy, timeout=2.0)  # T1 2 s: the VM's Python reads behind the DAQ stream
    m.transport.connect()
    enlarge_rcvbuf(m)
    m.connect()
    m.collector = policy
    yield m
    try:
        m.startStopSynch(0)
        m.disconnect()
    finally:
        m.close()


def upload_char(m, name: str) -> float:
    return f32(m.shortUpload(4, CHARS[name]))


def download_char(m, name: str, value: float):
    m.setMta(CHARS[name])
    m.download(struct.pack("<f", value))


def config_value(name: str) -> float:
    cfg = tomllib.loads((OUT / "ecu-vm.toml").read_text())  # the file the ECU runs (Rig writes it)
    key = next(c["key"] for c in DESC["characteristic"] if c["name"] == name)
    sec, k = key.split(".")
    return float(cfg[sec][k])


def test_connect_identify_and_upload_every_characteristic(master):
    m = master
    assert m.slaveProperties.maxCto == 8 and m.slaveProperties.maxDto == 8
    assert m.identifier(1) == DESC["xcp"]["station"]
    page = b""
    for c in DESC["characteristic"]:
        raw = bytes(m.shortUpload(4, CHARS[c["name"]]))[:4]
        assert f32(raw) == pytest.approx(config_value(c["name"]), rel=1e-6), c["name"]
        page += raw
    m.setMta(DESC["memory"]["calibration_base"])
    cs = m.buildChecksum(len(page))
    assert cs.checksum == zlib.crc32(page), "BUILD_CHECKSUM is CRC-32 of the working page"
    assert m.getCalPage(0x01, 0) == 0 and m.getCalPage(0x02, 0) == 0
    info = m.getDaqProcessorInfo()
    assert info.maxDaq == DESC["xcp"]["max_daq"] and info.maxEventChannel == len(DESC["event"])
    ev = m.getDaqEventInfo(0)
    assert (ev.eventChannelTimeCycle, m.fetch(ev.eventChannelNameLength).decode()) == (1, "control")
    status = m.getStatus()
    assert not status.sessionStatus.daqRunning


PLAN = tomllib.loads((REPO_ROOT / "tests" / "python" / "scenarios" / "xcp-daq-1khz.toml").read_text())
EVENTS = {e["name"]: e["channel"] for e in DESC["event"]}
# list 0 carries the cycle counter alone; list 1 one value per ODT (decode() reads them so)
assert PLAN["list"][0]["odts"] == [["cycle"]] and all(len(o) == 1 for o in PLAN["list"][1]["odts"])
LIST1 = tuple(o[0] for o in PLAN["list"][1]["odts"])


def configure_daq(m):
    """The DAQ configuration of tests/python/scenarios/xcp-daq-1khz.toml (its bus load:
    `canproto busload --daq` on that file), set up as a tool does: FREE_DAQ, ALLOC_DAQ,
    ALLOC_ODT per list, ALLOC_ODT_ENTRY per ODT, SET_DAQ_PTR and WRITE_DAQ per ODT,
    SET_DAQ_LIST_MODE per list."""
    lists = PLAN["list"]
    m.freeDaq()
    m.allocDaq(len(lists))
    for i, lst in enumerate(lists):
        m.allocOdt(i, len(lst["odts"]))
    for i, lst in enumerate(lists):
        for k, odt in enumerate(lst["odts"]):
            m.allocOdtEntry(i, k, len(odt))
    for i, lst in enumerate(lists):
        for k, odt in enumerate(lst["odts"]):
            m.setDaqPtr(i, k, 0)
            for name in odt:
                addr, ty = MEAS[name]
                m.writeDaq(0xFF, struct.calcsize(FMT[ty]), 0, addr)
    for i, lst in enumerate(lists):
        mode = 0x10 if lst.get("timestamp", False) else 0x00
        m.setDaqListMode(mode, i, EVENTS[lst["event"]], lst.get("prescaler", 1), 0)


def decode(dtos, first_pid_1: int):
    """(cycles of list 0, [dict of LIST1 values] of list 1)."""
    cycles, rows, cur = [], [], {}
    n = len(LIST1)
    for _, p in dtos:
        pid = p[0]
        if pid == 0:
            cycles.append(struct.unpack("<I", p[1:5])[0])
        elif first_pid_1 <= pid < first_pid_1 + n:
            if pid == first_pid_1:
                cur = {}
            cur[LIST1[pid - first_pid_1]] = f32(p[1:5])
            if pid == first_pid_1 + n - 1 and len(cur) == n:
                rows.append(cur)
    return cycles, rows


def reactions_us(frames, t0: float, t1: float) -> list[float]:
    """Sensor frame in to the next command frame out on vcan0, within [t0, t1) [us]. A pair
    more than a period apart spans a frame the capture missed (candump in the default VM does)
    and is left out."""
    sens, cmd = message("SprungSensors").frame_id, message("ActuatorCommand").frame_id
    out, last = [], None
    for f in frames:
        if not (t0 <= f.t < t1) or f.channel != ECU_IF:
            continue
        if f.id == sens:
            last = f.t
        elif f.id == cmd and last is not None:
            if f.t - last < 0.9e-3:
                out.append((f.t - last) * 1e6)
            last = None
    return out


def pct(xs, q):
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(q * len(xs)))] if xs else float("nan")


def test_daq_1khz_for_10s_loses_nothing_and_leaves_the_loop_alone(master):
    """10 s without DAQ, then 10 s with the 1 kHz list running: no lost DTO (the cycle counter
    is consecutive, pyxcp received what went on the bus), the ECU ACTIVE except right after the
    plant itself stopped sending (its deadline misses, seen on vcan1), and the ECU's reaction
    time (from the capture of vcan0) with and without DAQ in the same run."""
    m = master
    cap = Candump(OUT / "candump-daq.log", [ECU_IF, PLANT_IF])
    reader = BusReader(ECU_IF, DESC["xcp"]["slave_id"])
    t0 = time.time()
    time.sleep(10)
    t1 = time.time()
    configure_daq(m)
    m.startStopDaqList(2, 0)
    first_pid_1 = m.startStopDaqList(2, 1).firstPid
    m.collector.take()
    m.startStopSynch(1)
    t_start = time.time()
    assert m.getStatus().sessionStatus.daqRunning
    time.sleep(10)
    m.startStopSynch(0)
    t2 = time.time()
    time.sleep(0.1)
    frames = cap.stop()
    bus_dtos = [p for p in reader.stop() if p[:1] == b"\x00" and len(p) == 5]
    cycles, rows = decode(m.collector.take(), first_pid_1)
    bus_cycles = [struct.unpack("<I", p[1:5])[0] for p in bus_dtos]
    on_bus = len(bus_cycles)
    gaps = sum(b - a - 1 for a, b in zip(bus_cycles, bus_cycles[1:]) if b != a + 1)
    pyxcp_gaps = sum(b - a - 1 for a, b in zip(cycles, cycles[1:]) if b != a + 1)
    cmds = sum(1 for f in frames if f.id == message("ActuatorCommand").frame_id and f.channel == ECU_IF
               and t_start <= f.t < t2)
    states = {int(f.decode()["EcuState"]) for f in frames if f.id == message("EcuStatus").frame_id and f.decode()}
    # the ECU may leave ACTIVE only where the plant stopped sending (its own deadline misses):
    # every status frame not ACTIVE lies within 50 ms after a gap of more than 2 ms in the
    # plant's sensor frames on vcan1
    sens = message("SprungSensors").frame_id
    plant_t = [f.t for f in frames if f.id == sens and f.channel == PLANT_IF]
    plant_gaps = [(a, b) for a, b in zip(plant_t, plant_t[1:]) if b - a > 2e-3]
    not_active = [f.t for f in frames if f.id == message("EcuStatus").frame_id and f.channel == ECU_IF
                  and f.decode() and int(f.decode()["EcuState"]) != ECU_STATE["ACTIVE"]]
    unexplained = [t for t in not_active if not any(a <= t <= b + 0.05 for a, b in plant_gaps)]
    r_off, r_on = reactions_us(frames, t0, t1), reactions_us(frames, t_start, t2)
    res = {"dto_list0_pyxcp": len(cycles), "dto_list0_on_bus": on_bus, "cycle_gaps_on_bus": gaps,
           "cycle_gaps_pyxcp": pyxcp_gaps, "reader_kernel_drops": reader.kernel_drops, "commands_in_window": cmds,
           "list1_rows": len(rows), "ecu_states": sorted(states),
           "reaction_us_without_daq": {"n": len(r_off), "p50": round(pct(r_off, 0.5), 1), "p99": round(pct(r_off, 0.99), 1)},
           "reaction_us_with_daq": {"n": len(r_on), "p50": round(pct(r_on, 0.5), 1), "p99": round(pct(r_on, 0.99), 1)},
           "plant_sensor_gaps_over_2ms": [round((b - a) * 1e3, 1) for a, b in plant_gaps],
           "ecu_not_active_status_frames": len(not_active), "not_active_without_a_plant_gap": len(unexplained),
           "steady_clock": STEADY_CLOCK}
    res["p99_ratio_with_without"] = round(res["reaction_us_with_daq"]["p99"] / res["reaction_us_without_daq"]["p99"], 3)
    record("xcp_daq_1khz_10s" + ("_steady_clock" if STEADY_CLOCK else ""), res)
    assert reader.kernel_drops == 0, res  # else the reader, not the ECU, lost frames
    assert gaps == 0 and pyxcp_gaps == 0 and len(cycles) == on_bus, res
    assert on_bus >= 0.98 * cmds and on_bus >= 9000, res
    assert len(rows) >= 900, res  # list 1 at the 10 ms status event
    assert not unexplained, res


def sigma_slope_error(rows, slope: float) -> float:
    """Largest |sigma - (slope x1 + x2)| over `rows`, relative to the sample's size: eq (25)
    with the slope the law runs."""
    return max(abs(r["sigma"] - (slope * r["x1_hat"] + r["x2_hat"]))
               / max(abs(r["sigma"]), abs(slope * r["x1_hat"]), abs(r["x2_hat"]), 1e-6) for r in rows)


def test_calibration_online_changes_the_loop_and_an_unstable_pole_is_refused(master):
    """S (the SMC slope 'c') changed while the loop runs: the DAQ data show the law running with
    it (sigma = S x1 + x2, eq (25), from the same cycle's values); v_max lowered below the
    commands seen: the command stays within it and the ECU ACTIVE; then w beyond the
    discrete-time stability limit and k1 far too large are refused with ERR_OUT_OF_RANGE,
    nothing changed; a SAFE-only value is write protected while ACTIVE; the reference page
    restores the start values."""
    m = master
    configure_daq(m)
    m.startStopDaqList(2, 0)
    first_pid_1 = m.startStopDaqList(2, 1).firstPid
    m.startStopSynch(1)

    def window(s=2.0):
        m.collector.take()
        time.sleep(s)
        return decode(m.collector.take(), first_pid_1)[1]

    def mode() -> int:
        a, t = MEAS["mode"]
        return struct.unpack(FMT[t], bytes(m.shortUpload(1, a))[:1])[0]

    s0 = upload_char(m, "S")
    before = window()
    download_char(m, "S", 4.0)
    assert upload_char(m, "S") == 4.0
    time.sleep(0.05)
    after_s = window()
    rms = lambda rows, k: statistics.fmean(r[k] ** 2 for r in rows) ** 0.5  # noqa: E731
    v_seen = max(abs(r["v_applied"]) for r in after_s)
    v_cap = round(0.8 * v_seen, 1)
    download_char(m, "v_max", v_cap)
    time.sleep(0.05)
    limited = window()
    v_limited = max(abs(r["v_applied"]) for r in limited)
    res = {"S": [s0, 4.0], "rows": [len(before), len(after_s), len(limited)],
           "sigma_slope_error_before_at_S0": sigma_slope_error(before, s0),
           "sigma_slope_error_after_at_4": sigma_slope_error(after_s, 4.0),
           "sigma_slope_error_after_at_S0": sigma_slope_error(after_s, s0),
           "rms_x2_before": rms(before, "x2_hat"), "rms_x2_after_S": rms(after_s, "x2_hat"),
           "rms_v_before": rms(before, "v_applied"), "rms_v_after_S": rms(after_s, "v_applied"),
           "v_max": [config_value("v_max"), v_cap], "max_abs_v_after_S": v_seen, "max_abs_v_limited": v_limited,
           "rms_x2_limited": rms(limited, "x2_hat"), "mode_after_v_max": mode()}
    for name, bad in (("w", 5000.0), ("k1", 1000.0)):  # unstable at 1 ms (ecu --check-config)
        old = upload_char(m, name)
        with pytest.raises(XcpResponseError) as e:
            download_char(m, name, bad)
        assert code(e.value) == ERR["out_of_range"], (name, e.value)
        assert upload_char(m, name) == old
        res[f"refused_{name}"] = bad
    with pytest.raises(XcpResponseError) as e:
        download_char(m, "max_hold_cycles", 5.0)
    assert code(e.value) == ERR["write_protected"]
    # the reference page holds the start values: switching the ECU to it restores them
    m.setCalPage(0x03, 0, 1)
    assert upload_char(m, "v_max") == config_value("v_max") and upload_char(m, "S") == s0
    time.sleep(0.05)
    restored = window()
    m.setCalPage(0x03, 0, 0)
    m.copyCalPage(0, 1, 0, 0)
    assert upload_char(m, "S") == s0
    res["sigma_slope_error_restored_at_S0"] = sigma_slope_error(restored, s0)
    m.startStopSynch(0)
    record("xcp_calibration_online" + ("_steady_clock" if STEADY_CLOCK else ""), res)
    assert min(res["rows"]) >= 150, res
    assert res["sigma_slope_error_before_at_S0"] < 1e-4 and res["sigma_slope_error_after_at_4"] < 1e-4, res
    assert res["sigma_slope_error_after_at_S0"] > 1e-2, res  # the old slope no longer fits
    assert res["sigma_slope_error_restored_at_S0"] < 1e-4, res
    assert v_limited <= v_cap + 1e-3, res
    assert res["mode_after_v_max"] == ECU_STATE["ACTIVE"], res


def test_bad_commands_get_their_error_code_and_change_nothing(master):
    m = master
    page = [upload_char(m, c["name"]) for c in DESC["characteristic"]]
    cases = []

    def expect(name, err, fn):
        with pytest.raises(XcpResponseError) as e:
            fn()
        cases.append((name, hex(code(e.value))))
        assert code(e.value) == ERR[err], (name, e.value)

    unmapped = DESC["memory"]["measurement_base"] - 0x100
    expect("upload outside every object", "access_denied", lambda: m.shortUpload(4, unmapped))
    expect("download to a measurement", "write_protected", lambda: (m.setMta(MEAS["cycle"][0]), m.download(b"\0\0\0\0")))
    expect("half a characteristic", "out_of_range", lambda: (m.setMta(CHARS["S"]), m.download(b"\0\0")))
    expect("NaN", "out_of_range", lambda: download_char(m, "S", float("nan")))
    expect("reference page write", "write_protected", lambda: m.copyCalPage(0, 0, 0, 1))
    m.freeDaq()
    expect("ALLOC_ODT before ALLOC_DAQ", "sequence", lambda: m.allocOdt(0, 1))
    expect("ALLOC_DAQ beyond max_daq", "memory_overflow", lambda: m.allocDaq(DESC["xcp"]["max_daq"] + 1))
    m.freeDaq()
    m.allocDaq(1)
    expect("ALLOC_ODT beyond max_odt", "memory_overflow", lambda: m.allocOdt(0, DESC["xcp"]["max_odt"] + 1))
    m.allocOdt(0, DESC["xcp"]["max_odt"])
    expect("ALLOC_ODT_ENTRY beyond max_odt_entries", "memory_overflow",
           lambda: m.allocOdtEntry(0, 0, DESC["xcp"]["max_odt_entries"] + 1))
    for o in range(DESC["xcp"]["max_odt"]):
        m.allocOdtEntry(0, o, 1)
        m.setDaqPtr(0, o, 0)
        m.writeDaq(0xFF, 4, 0, MEAS["cycle"][0])
    m.setDaqListMode(0x00, 0, 0, 1, 0)
    expect("DAQ beyond the bus budget (16 DTOs/ms)", "daq_config", lambda: m.startStopDaqList(1, 0))
    m.freeDaq()
    m.allocDaq(1)
    m.allocOdt(0, 1)
    m.allocOdtEntry(0, 0, 1)
    m.setDaqPtr(0, 0, 0)
    expect("WRITE_DAQ outside the measurements", "access_denied", lambda: m.writeDaq(0xFF, 4, 0, CHARS["S"]))
    # raw frames for what pyxcp's API does not send: an unknown command, a short one
    m.setMta(CHARS["S"])
    for name, err, frame in (("unknown command 0xC0", "cmd_unknown", b"\xc0"), ("SET_MTA 3 bytes", "cmd_syntax", b"\xf6\x00\x00"),
                             ("UPLOAD 8 bytes (more than a CTO)", "out_of_range", b"\xf5\x08")):
        resp = raw(m, frame)
        cases.append((name, hex(resp[1])))
        assert resp[:2] == bytes([0xFE, ERR[err]]), (name, resp)
    assert [upload_char(m, c["name"]) for c in DESC["characteristic"]] == page, "nothing changed"
    assert not m.getStatus().sessionStatus.daqRunning
    record("xcp_bad_commands", {"cases": cases})


def raw(m, frame: bytes) -> bytes:
    """Sends `frame` as a command on the master's id and returns the slave's next frame
    (python-can directly: pyxcp's API builds only well-formed commands)."""
    import can

    with can.Bus(interface="socketcan", channel=ECU_IF,
                 can_filters=[{"can_id": DESC["xcp"]["slave_id"], "can_mask": 0x7FF}]) as bus:
        bus.send(can.Message(arbitration_id=DESC["xcp"]["master_id"], data=frame, is_extended_id=False))
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline:
            msg = bus.recv(0.1)
            if msg is not None and msg.data[:1] in (b"\xff", b"\xfe"):
                m.transport.resQueue.clear()
                return bytes(msg.data)
    raise AssertionError(f"no answer to {frame.hex()}")
