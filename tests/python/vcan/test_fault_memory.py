"""The ECU's fault memory over UDS, checked by udsoncan (issue 14): a real fault sets its DTC
with the ISO 14229-1 status bits and snapshot, the memory survives a restart and a SIGKILL,
0x14 clears it, a damaged file is detected at start (a DTC of its own), 0x85 freezes it.

Each test starts the ECU (real-time shell) on vcan0 with a state directory of its own. An ECU
alone on the bus goes SAFE on the sensor timeout T_safe after it starts, so C1001 is confirmed
at once; where a test needs the closed loop, the plant emulator runs a short road in real time
and stops, and the ECU, left without sensor frames, goes SAFE on the timeout again.
"""

from __future__ import annotations

import random
import signal
import struct
import time
import tomllib

import pytest

from canlib.measure import scenario_for
from canlib.paths import ARTIFACTS, artifact_dir_with_state
from canlib.uds import wait_until_serving
from suspension_inject.dbc import REPO_ROOT
from suspension_inject.paths import binary
from suspension_inject.rig import ECU_IF, RT_PRIO, Node, ecu_config, fifo_prefix

isotp = pytest.importorskip("isotp")
udsoncan = pytest.importorskip("udsoncan")
from udsoncan.client import Client  # noqa: E402
from udsoncan.connections import IsoTPSocketConnection  # noqa: E402

DESC = tomllib.loads((REPO_ROOT / "dbc" / "diagnostics.toml").read_text())
DTCS = {d["name"]: d["code"] for d in DESC["dtc"]}
DIDS = {d["id"]: d for d in DESC["did"]}
PACK = {"u8": ">B", "u16": ">H", "u32": ">I", "i16": ">h", "i32": ">i"}
TF, TFTOC, PDTC, CDTC, TNCSLC, TFSLC, TNCTOC, WIR = (1 << b for b in range(8))
OUT = ARTIFACTS / "fault-memory"


class Number(udsoncan.DidCodec):
    def __init__(self, did):
        self.fmt = PACK[did["type"]]

    def decode(self, payload):
        return struct.unpack(self.fmt, payload)[0]

    def __len__(self):
        return struct.calcsize(self.fmt)


def config() -> dict:
    cfg = dict(udsoncan.configs.default_client_config)
    cfg["data_identifiers"] = {i: udsoncan.AsciiCodec(d["length"]) if d["type"] == "ascii" else Number(d)
                               for i, d in DIDS.items()}
    cfg["extended_data_size"] = 1
    cfg["request_timeout"] = 3.0
    return cfg


def client() -> Client:
    addr = isotp.Address(isotp.AddressingMode.Normal_11bits, txid=DESC["isotp"]["physical_request"],
                         rxid=DESC["isotp"]["physical_response"])
    return Client(IsoTPSocketConnection(ECU_IF, addr), config=config())


class Ecu:
    """The ECU with the state directory `state`, started and waited for until it serves."""

    def __init__(self, out, state):
        self.out, self.state = out, state
        self.node = Node("ecu", [binary("ecu"), "--can", ECU_IF, "--config", ecu_config(out),
                                 "--state-dir", state], out / "ecu.log")
        wait_until_serving(self.node, client)

    def stop(self, sig=signal.SIGTERM) -> int:
        return self.node.stop(sig)


def status_of(c: Client, name: str) -> int:
    dtcs = c.get_supported_dtc().service_data.dtcs
    return next(d.status.get_byte_as_int() for d in dtcs if d.id == DTCS[name])


def drive_then_lose_sensors(out, ecu_seconds: float = 3.0):
    """The plant in real time for a short road, then gone: the ECU goes SAFE on the timeout."""
    plant = Node("plant", [*fifo_prefix(max(1, RT_PRIO - 5) if RT_PRIO > 0 else 0), binary("plant-emulator"),
                           "--can", ECU_IF, "--scenario", scenario_for(out, ecu_seconds), "--timing", "realtime",
                           "--hold-until-active-ms", "30000"], out / "plant.log")
    plant.proc.wait(timeout=120)
    plant.stop()
    time.sleep(0.5)  # T_safe is 5 ms; the 10 ms live sample and the DTC test follow


@pytest.fixture
def out(request):
    """The test's artifact folder, with `state` a link to a local directory (tmpfs in the VM):
    an fsync on the VM's 9p artifact share is a round trip through qemu that stalls the guest."""
    if binary("ecu") is None or binary("plant-emulator") is None:
        pytest.skip("target/*/ecu and plant-emulator not built")
    with artifact_dir_with_state(OUT, request.node.name) as d:
        yield d


def occurrences_of(c: Client, name: str) -> int:
    """Extended data record 0x01 of a DTC: its occurrence counter."""
    ext = c.get_dtc_extended_data_by_dtc_number(DTCS[name], 0x01).service_data.dtcs[0]
    return ext.extended_data[0].raw_data[0]


def snapshot(c: Client, name: str, record: int) -> dict:
    """Snapshot record `record` of a DTC: {DID: value}."""
    dtc = c.get_dtc_snapshot_by_dtc_number(DTCS[name], record_number=record).service_data.dtcs[0]
    return {s.did: s.data for s in dtc.snapshots if s.record_number == record}


def test_sensor_loss_confirms_its_dtc_with_snapshot_and_it_survives_a_restart(out):
    ecu = Ecu(out, out / "state")
    try:
        with client() as c:
            # alone on the bus: SAFE on the sensor timeout, at once
            assert status_of(c, "sensor_timeout") == TF | TFTOC | PDTC | CDTC | TFSLC | WIR
            assert snapshot(c, "sensor_timeout", 1)[0x0105] == 0  # no sensor frame ever
        drive_then_lose_sensors(out)
        with client() as c:
            st = status_of(c, "sensor_timeout")
            assert st == TF | TFTOC | PDTC | CDTC | TFSLC | WIR, f"{st:#04x}"
            confirmed = [d.id for d in c.get_dtc_by_status_mask(CDTC).service_data.dtcs]
            # (the default VM's stalls may also confirm frames rejected as stale and overruns)
            assert DTCS["sensor_timeout"] in confirmed, confirmed
            first, recent = snapshot(c, "sensor_timeout", 1), snapshot(c, "sensor_timeout", 2)
            # the most recent record was taken after the loop ran: some frames accepted, and no
            # more than now (it is the final loss's, or, where the default VM's stalls kept the
            # ECU SAFE on a timeout to the end, that timeout's)
            good_now = c.read_data_by_identifier(0x0105).service_data.values[0x0105]
            assert first[0x0105] == 0 < recent[0x0105] <= good_now, (first, recent, good_now)
            assert recent[0x0100] == 3  # SAFE at the failure
            occurrences = occurrences_of(c, "sensor_timeout")
            # at least two occurrences: the start alone, then the loss (the default VM's
            # multi-ms stalls add sensor timeouts of their own while the loop runs)
            assert occurrences >= 2, occurrences
    finally:
        assert ecu.stop() == 0
    ecu = Ecu(out, out / "state")
    try:
        with client() as c:
            st = status_of(c, "sensor_timeout")
            # a new operation cycle, alone on the bus again: failed in this cycle too,
            # confirmed and pending kept, counted on from the stored count (+1 if the first
            # sample of the cycle saw INIT before the timeout, +0 if it already saw SAFE)
            assert st == TF | TFTOC | PDTC | CDTC | TFSLC | WIR, f"{st:#04x}"
            assert occurrences_of(c, "sensor_timeout") in (occurrences, occurrences + 1)
            c.change_session(3)
            c.control_dtc_setting(udsoncan.services.ControlDTCSetting.SettingType.off)
            c.clear_dtc(0xFFFFFF)
            assert c.get_number_of_dtc_by_status_mask(TF | TFTOC | PDTC | CDTC | TFSLC).service_data.dtc_count == 0
    finally:
        assert ecu.stop() == 0
    ecu = Ecu(out, out / "state")
    try:
        with client() as c:
            st = status_of(c, "sensor_timeout")
            assert st & TFSLC, "tested again since the clear (this start, alone on the bus)"
            assert occurrences_of(c, "sensor_timeout") == 1, "the clear was persisted: counting from 0"
    finally:
        ecu.stop()


def test_damaged_memory_is_detected_at_start_and_set_aside(out):
    (out / "state" / "fault-memory.bin").write_bytes(b'{"version":1,"records":[' + bytes(range(40)))
    ecu = Ecu(out, out / "state")
    try:
        time.sleep(0.3)
        with client() as c:
            assert status_of(c, "fault_memory_corrupt") & CDTC
            assert status_of(c, "bus_off") == TNCSLC | TNCTOC or status_of(c, "bus_off") == 0, "started empty"
    finally:
        assert ecu.stop() == 0
    assert (out / "state" / "fault-memory.bin.corrupt").exists()


def test_control_dtc_setting_off_freezes_the_memory(out):
    ecu = Ecu(out, out / "state")
    try:
        with client() as c:
            with pytest.raises(udsoncan.exceptions.NegativeResponseException) as e:
                c.control_dtc_setting(udsoncan.services.ControlDTCSetting.SettingType.off)
            assert e.value.response.code == 0x7F  # not in the default session
            c.change_session(3)
            c.control_dtc_setting(udsoncan.services.ControlDTCSetting.SettingType.off)
            c.clear_dtc(0xFFFFFF)
            time.sleep(0.5)
            c.tester_present()
            # SAFE on the sensor timeout all along, but the memory is frozen
            assert status_of(c, "sensor_timeout") == TNCSLC | TNCTOC, "frozen while off"
            c.control_dtc_setting(udsoncan.services.ControlDTCSetting.SettingType.on)
            time.sleep(0.3)
            assert status_of(c, "sensor_timeout") & CDTC, "the SAFE reason still stands: set once on"
    finally:
        assert ecu.stop() == 0


KILLS = 100


def test_sigkill_while_dtcs_are_written_never_corrupts_or_loses_a_confirmed_dtc(out):
    """SIGKILL at KILLS random moments (0-300 ms after the ECU serves). Every start is a new
    operation cycle, which writes the memory, and the first sample of the cycle changes the
    status of every DTC (tested this cycle; C1001 failed again: alone on the bus), which writes
    it again, so the kills land in writes. Each restart must find a readable memory (no
    fault_memory_corrupt, no file set aside) with C1001 still confirmed, its occurrence
    counter never going back."""
    rng = random.Random(20261219)
    lost = corrupt = went_back = 0
    occurrences = 0
    for k in range(KILLS):
        ecu = Ecu(out, out / "state")
        with client() as c:
            lost += k > 0 and not status_of(c, "sensor_timeout") & CDTC
            corrupt += bool(status_of(c, "fault_memory_corrupt") & CDTC)
            now = occurrences_of(c, "sensor_timeout")
        went_back += now < occurrences
        occurrences = now
        time.sleep(rng.uniform(0.0, 0.3))
        ecu.stop(signal.SIGKILL)
    (out / "kills.txt").write_text(f"{KILLS} kills: {lost} confirmed DTC lost, {corrupt} memory corrupt, "
                                   f"{went_back} occurrence counter went back; last count {occurrences}\n")
    assert (lost, corrupt, went_back) == (0, 0, 0), (out / "kills.txt").read_text()
    assert not (out / "state" / "fault-memory.bin.corrupt").exists()
