"""CAN error frames (issue 18, part 3) against the real ECU and plant binaries on vcan.

vcan has no CAN controller, so nothing on it ever goes error-passive or bus-off. The tests send
the error frames a controller's driver would send (can_id = CAN_ERR_FLAG | classes, 8 data
bytes, <linux/can/error.h>) from a raw socket on the node's interface; vcan passes them to the
sockets on that interface whose CAN_RAW_ERR_FILTER mask has one of the classes, and to no other
(the first test checks that; tests/python/README.md). The can-gw routes of the rig are by id,
so a frame injected on vcan0 reaches the ECU only and one on vcan1 the plant only.

Judged on the candump capture (which has no error mask, so it does not see the injected frames;
their times are the `rig.event` wall-clock stamps, on the capture's clock):
  - plant (vcan1): error-passive sets PlantStatus.FlagErrorPassive and counts ErrorFrames,
    error-active clears it; bus-off sets FlagBusOff and CMD_TIMEOUT (zero force) while the ECU's
    commands keep arriving; after CAN_ERR_RESTARTED commands are applied again (RUNNING, no
    FlagBusOff);
  - ECU (vcan0): bus-off -> SAFE (EcuStatus and SAFE commands with v = 0), held while valid
    sensor frames keep coming, and ACTIVE again after the restart (M good frames);
  - ECU EcuSafety (its DBC id and cycle): FlagErrorPassive, FlagBusOff, SafetyReason BUS_OFF,
    BusRestarts.
"""

from __future__ import annotations

import socket
import time

import pytest

from suspension_inject import rawcan
from canlib.paths import ARTIFACTS
from suspension_inject.dbc import e2e_spec, message
from suspension_inject.rig import (COMMAND, ECU_IF, ECU_MODE, ECU_SAFETY, ECU_STATE, PLANT_IF, PLANT_STATE,
                        PLANT_STATUS, SAFETY_REASON, SENSOR, Analysis, Rig, missing_prerequisites)

from suspension_inject.rawcan import (CAN_ERR_BUSOFF, CAN_ERR_CNT, CAN_ERR_CRTL, CAN_ERR_CRTL_ACTIVE,
                           CAN_ERR_CRTL_TX_PASSIVE, CAN_ERR_FLAG, CAN_ERR_MASK, CAN_ERR_RESTARTED,
                           CAN_FRAME, set_error_mask)

START_S = 30.0
RECOVER_S = 3.0
STATUS_PERIOD = e2e_spec(PLANT_STATUS).cycle_ms / 1e3
# The emulated VM takes milliseconds to schedule a woken process: a reaction is judged within
# this of the injection, plus the status period that reports it.
REACT_S = 0.1


def error_frame(classes: int, controller: int = 0, tec: int = 0, rec: int = 0) -> bytes:
    """An error frame as a driver sends it (can_change_state / can_bus_off / can_restart)."""
    data = bytes([0, controller, 0, 0, 0, 0, tec, rec])
    return CAN_FRAME.pack(CAN_ERR_FLAG | classes, 8, data)


PASSIVE = error_frame(CAN_ERR_CRTL | CAN_ERR_CNT, CAN_ERR_CRTL_TX_PASSIVE, tec=128)
ACTIVE = error_frame(CAN_ERR_CRTL | CAN_ERR_CNT, CAN_ERR_CRTL_ACTIVE, tec=0)
BUS_OFF = error_frame(CAN_ERR_BUSOFF | CAN_ERR_CNT, 0, tec=255)
RESTARTED = error_frame(CAN_ERR_RESTARTED)


def inject(rig: Rig, iface: str, frame: bytes, what: str) -> float:
    s = rawcan.open_raw(iface, filters=[])
    try:
        t = time.time()
        s.send(frame)
    finally:
        s.close()
    rig.event(f"error frame {what} on {iface}")
    return t


@pytest.fixture
def artifact_dir(request):
    d = ARTIFACTS / "vcan" / request.node.name
    d.mkdir(parents=True, exist_ok=True)
    for f in d.glob("*"):
        f.unlink()
    return d


def _needs_nodes():
    why = missing_prerequisites()
    if why:
        pytest.skip(f"bus error tests need the real nodes: {why}")


def _started(rig: Rig):
    rig.start()
    rig.wait_plant("RUNNING", START_S)
    rig.wait_ecu("ACTIVE", START_S)
    rig.sleep(0.5)


def _recv_all(s: socket.socket, wait_s: float = 0.3) -> list[tuple[int, bytes]]:
    out, t_end = [], time.time() + wait_s
    s.settimeout(0.05)
    while time.time() < t_end:
        try:
            raw = s.recv(16)
        except socket.timeout:
            continue
        fid, dlc, data = CAN_FRAME.unpack(raw)  # not rawcan.unpack: it masks CAN_ERR_FLAG off
        out.append((fid, data[:dlc]))
    return out


def test_vcan_delivers_injected_error_frames_only_to_sockets_with_a_matching_error_mask():
    """The finding the other tests rely on (tests/python/README.md, "Error frames on vcan")."""
    with_all = rawcan.open_raw(ECU_IF, filters=[(message(SENSOR).frame_id, 0x7FF)])  # as the ECU's
    set_error_mask(with_all, CAN_ERR_MASK)
    only_busoff = rawcan.open_raw(ECU_IF, filters=[])
    set_error_mask(only_busoff, CAN_ERR_BUSOFF)
    without = rawcan.open_raw(ECU_IF)  # default: all ids, error mask 0
    other_if = rawcan.open_raw(PLANT_IF, filters=[])
    set_error_mask(other_if, CAN_ERR_MASK)
    tx = rawcan.open_raw(ECU_IF)
    try:
        tx.send(PASSIVE)
        tx.send(BUS_OFF)
        got = {name: _recv_all(s) for name, s in
               (("all", with_all), ("busoff", only_busoff), ("without", without), ("other_if", other_if))}
    finally:
        for s in (with_all, only_busoff, without, other_if, tx):
            s.close()
    passive_id, busoff_id = CAN_ERR_FLAG | CAN_ERR_CRTL | CAN_ERR_CNT, CAN_ERR_FLAG | CAN_ERR_BUSOFF | CAN_ERR_CNT
    assert [fid for fid, _ in got["all"]] == [passive_id, busoff_id], got
    assert got["all"][0][1] == PASSIVE[8:], "payload unchanged"
    assert [fid for fid, _ in got["busoff"]] == [busoff_id], "delivered by class: mask & can_id"
    assert got["without"] == [], "no error mask, no error frames (the id filter does not matter)"
    assert got["other_if"] == [], "not to another interface"


def _plant_status(an: Analysis, t0: float, t1: float):
    return [(f.t, s) for f, s in an.plant_status if t0 <= f.t <= t1]


def test_plant_flags_error_passive_and_goes_to_zero_force_at_bus_off_until_restarted(artifact_dir):
    _needs_nodes()
    with Rig(artifact_dir) as rig:
        _started(rig)
        t_passive = inject(rig, PLANT_IF, PASSIVE, "error-passive")
        rig.sleep(0.5)
        t_active = inject(rig, PLANT_IF, ACTIVE, "error-active")
        rig.sleep(0.5)
        t_off = inject(rig, PLANT_IF, BUS_OFF, "bus-off")
        rig.sleep(1.0)
        t_restart = inject(rig, PLANT_IF, RESTARTED, "restarted")
        rig.sleep(RECOVER_S)
    an = Analysis(rig)
    # error-passive: flagged, counted, nothing else changes
    st = _plant_status(an, t_passive + REACT_S + STATUS_PERIOD, t_active)
    assert st and all(s["FlagErrorPassive"] and not s["FlagBusOff"] for _t, s in st), st[:3]
    assert all(s["PlantState"] == PLANT_STATE["RUNNING"] for _t, s in st), "error-passive still drives"
    before = [s["ErrorFrames"] for t, s in _plant_status(an, 0, t_passive)]
    wrap = 2 ** message(PLANT_STATUS).get_signal_by_name("ErrorFrames").length
    assert st[-1][1]["ErrorFrames"] == (before[-1] + 1) % wrap if before else st[-1][1]["ErrorFrames"] == 1
    # back to error-active: the flag clears
    st = _plant_status(an, t_active + REACT_S + STATUS_PERIOD, t_off)
    assert st and not any(s["FlagErrorPassive"] for _t, s in st), st[:3]
    # bus-off: FlagBusOff and zero force (CMD_TIMEOUT) although commands keep arriving
    st = _plant_status(an, t_off + REACT_S + STATUS_PERIOD, t_restart)
    assert st and all(s["FlagBusOff"] and s["PlantState"] == PLANT_STATE["CMD_TIMEOUT"]
                      and s["FlagCmdTimeout"] for _t, s in st), st[:3]
    cmds = [f for f in rig.on(PLANT_IF, COMMAND) if t_off + REACT_S <= f.t <= t_restart]
    assert len(cmds) > 20, f"the ECU kept commanding during bus-off ({len(cmds)} commands)"
    first_off = an.plant_first(lambda s: s["FlagBusOff"], t_off)
    assert first_off is not None and first_off - t_off <= REACT_S + STATUS_PERIOD, (first_off, t_off)
    # restarted: commands are applied again
    t_run = an.plant_first(lambda s: s["PlantState"] == PLANT_STATE["RUNNING"] and not s["FlagBusOff"],
                           t_restart)
    assert t_run is not None and t_run - t_restart <= RECOVER_S, (t_run, t_restart)
    assert rig.exits["plant"] == [0] and rig.exits["ecu"] == [0], rig.exits


def _ecu_run(artifact_dir):
    with Rig(artifact_dir) as rig:
        _started(rig)
        t_passive = inject(rig, ECU_IF, PASSIVE, "error-passive")
        rig.sleep(0.5)
        t_off = inject(rig, ECU_IF, BUS_OFF, "bus-off")
        rig.sleep(1.0)
        t_restart = inject(rig, ECU_IF, RESTARTED, "restarted")
        rig.sleep(RECOVER_S)
    return rig, t_passive, t_off, t_restart


def test_ecu_goes_safe_at_bus_off_holds_it_until_restarted_then_recovers(artifact_dir):
    _needs_nodes()
    rig, _t_passive, t_off, t_restart = _ecu_run(artifact_dir)
    an = Analysis(rig)
    t_safe, via = an.ecu_first_safe(t_off)
    assert t_safe is not None and t_safe - t_off <= REACT_S, (t_safe, via, t_off)
    # SAFE held while bus-off, although valid sensor frames keep coming
    valid = [t for t in an.valid_sensor_times() if t_safe < t < t_restart]
    assert len(valid) > 20, len(valid)
    st = [s for f, s in an.ecu_status if t_safe + STATUS_PERIOD < f.t <= t_restart]
    assert st and all(s["EcuState"] == ECU_STATE["SAFE"] for s in st), st[:3]
    cmds = [s for f, s in an.commands if t_safe <= f.t <= t_restart]
    assert cmds and all(s["EcuMode"] == ECU_MODE["SAFE"] and s["ControlInput"] == 0 for s in cmds), cmds[:3]
    # the restart lets SAFE recover by M good frames
    t_act = an.ecu_active_after(t_restart)
    assert t_act is not None and t_act - t_restart <= RECOVER_S, (t_act, t_restart)
    assert rig.exits["ecu"] == [0], rig.exits




def test_ecu_safety_frame_flags_error_passive_bus_off_and_counts_the_restart(artifact_dir):
    _needs_nodes()
    rig, t_passive, t_off, t_restart = _ecu_run(artifact_dir)
    fid = message(ECU_SAFETY).frame_id
    safety = [(f.t, f.decode()) for f in rig.frames if f.channel == ECU_IF and f.id == fid]
    assert safety, "no EcuSafety frame on vcan0"
    bus_off_value = SAFETY_REASON["BUS_OFF"]
    passive = [s for t, s in safety if t_passive + REACT_S < t < t_off]
    assert passive and all(s["FlagErrorPassive"] for s in passive), passive[:3]
    off = [s for t, s in safety if t_off + REACT_S < t < t_restart]
    assert off and all(s["FlagBusOff"] and s["SafetyReason"] == bus_off_value for s in off), off[:3]
    after = [s for t, s in safety if t > t_restart + RECOVER_S - 0.5]
    assert after and not after[-1]["FlagBusOff"], after[-3:]
    assert after[-1]["BusRestarts"] >= 1 and after[-1]["ErrorFrames"] >= 3, after[-1]
