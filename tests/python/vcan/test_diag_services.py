"""The UDS services that act on the ECU, checked by udsoncan over the kernel's ISO-TP socket
(issue 14, second part): 0x27 SecurityAccess, 0x2E WriteDataByIdentifier of calibration
values, 0x11 ECUReset and 0x31 RoutineControl (the actuator self-test).

Security: the key is HMAC-SHA256(secret, seed) truncated to the level's key length
(dbc/diagnostics.toml); the secret is a key file made here for the test (never in the
repository). The closed-loop tests run the plant emulator on vcan0 beside the ECU, on the flat
road of scenarios/standstill-dead-zone.toml (the plant reports itself stationary after 1 s),
in real time in the steady-clock VM (scripts/test.sh runs this file there) and in lockstep
elsewhere. The ECU's configuration keeps
SAFE for 100,000 good frames once entered (supervisor.recover_good_frames), so a short stop
of the plant (SIGSTOP: no sensor frame within T_safe) leaves the ECU SAFE with the plant
running, which the self-test and the reset need.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import re
import signal
import struct
import tempfile
import time
import tomllib
from pathlib import Path

import pytest

from canlib.measure import record
from canlib.paths import ARTIFACTS, artifact_dir_with_state
from canlib.uds import codecs, wait_until_serving
from suspension_inject.criteria import T_SAFE
from suspension_inject.dbc import REPO_ROOT
from suspension_inject.paths import binary
from suspension_inject.rig import ECU_IF, ECU_STATE, RT_PRIO, STEADY_CLOCK, Node, ecu_config, fifo_prefix

isotp = pytest.importorskip("isotp")
udsoncan = pytest.importorskip("udsoncan")
from udsoncan.client import Client  # noqa: E402
from udsoncan.connections import IsoTPSocketConnection  # noqa: E402
from udsoncan.exceptions import NegativeResponseException  # noqa: E402
from udsoncan.services import ECUReset  # noqa: E402

DESC = tomllib.loads((REPO_ROOT / "dbc" / "diagnostics.toml").read_text())
LEVEL = next(lv for lv in DESC["security_level"] if lv["name"] == "calibration")
DIDS = {d["name"]: d for d in DESC["did"]}
SELF_TEST = next(r for r in DESC["routine"] if r["name"] == "actuator_self_test")
MODE = ECU_STATE  # the DBC's EcuState labels
# After SAFE is entered: its force ramp over, and the plant stationary again, which takes 1 s of
# still road (PlantStatus.FlagStationary in the DBC).
SETTLE_S = 1.5
# The routine's result record (dbc/diagnostics.toml): status, gain ratio, acceleration step.
PASSED, ABORTED = 2, 4
OUT = ARTIFACTS / "diag-services"


def key_for(secret: bytes, seed: bytes) -> bytes:
    """The documented algorithm (dbc/diagnostics.toml [[security_level]])."""
    return hmac.new(secret, seed, hashlib.sha256).digest()[: LEVEL["key_length"]]


def client(secret: bytes) -> Client:
    cfg = dict(udsoncan.configs.default_client_config)
    cfg["data_identifiers"] = codecs()
    cfg["request_timeout"] = 8.0
    cfg["p2_timeout"] = 2.0
    # The server's P2 (50 ms, from its 0x10 response) is for a car's ECU on a bus; in the
    # emulated VM a multi-frame answer can take longer.
    cfg["use_server_timing"] = False
    cfg["security_algo"] = lambda level, seed, params: key_for(params, bytes(seed))
    cfg["security_algo_params"] = secret
    addr = isotp.Address(isotp.AddressingMode.Normal_11bits, txid=DESC["isotp"]["physical_request"],
                         rxid=DESC["isotp"]["physical_response"])
    return Client(IsoTPSocketConnection(ECU_IF, addr), config=cfg)


def nrc(fn, *args) -> int:
    """The negative response code `fn(*args)` gets (fails if it gets a positive one)."""
    with pytest.raises(NegativeResponseException) as e:
        fn(*args)
    return e.value.response.code


def read(c: Client, name: str):
    return c.read_data_by_identifier([DIDS[name]["id"]]).service_data.values[DIDS[name]["id"]]


def wait_mode(c: Client, mode: str, timeout: float = 30.0) -> float:
    """Waits until the ECU reports `mode` (DID ecu_mode); returns the time it took."""
    t0 = time.monotonic()
    while True:
        if read(c, "ecu_mode") == MODE[mode]:
            return time.monotonic() - t0
        assert time.monotonic() - t0 < timeout, f"the ECU never reported {mode}"
        c.tester_present()
        time.sleep(0.1)


class Ecu:
    """The ECU with its state directory and key file, waited for until it serves."""

    def __init__(self, out: Path, config: Path, key: Path):
        self.node = Node("ecu", [binary("ecu"), "--can", ECU_IF, "--config", config, "--state-dir", out / "state",
                                 "--security-key", key], out / "ecu.log")
        wait_until_serving(self.node, lambda: client(b""))

    def stop(self) -> int:
        return self.node.stop(signal.SIGTERM)


def bring_up(c: Client):
    """Waits for ACTIVE; an ECU that went SAFE before the plant's first frame (alone on the
    bus it times out, and this configuration keeps SAFE) is reset (0x11, allowed in SAFE)."""
    deadline = time.monotonic() + 30
    while (mode := read(c, "ecu_mode")) != MODE["ACTIVE"]:
        assert time.monotonic() < deadline, f"the ECU never reported ACTIVE (mode {mode})"
        if mode == MODE["SAFE"]:
            c.ecu_reset(ECUReset.ResetType.hardReset)
        time.sleep(0.2)


def plant(out: Path, scenario: str) -> Node:
    timing = "realtime" if STEADY_CLOCK else "lockstep"
    return Node("plant", [*fifo_prefix(max(1, RT_PRIO - 5) if RT_PRIO > 0 else 0), binary("plant-emulator"),
                          "--can", ECU_IF, "--scenario", REPO_ROOT / "scenarios" / scenario, "--timing", timing],
                out / "plant.log")


def latched_safe_config(out: Path) -> Path:
    """The test tier's ECU configuration with SAFE kept for 100,000 good frames once entered."""
    path = ecu_config(out)
    text, n = re.subn(r"(?m)^recover_good_frames\s*=\s*\d+", "recover_good_frames = 100000", path.read_text())
    assert n == 1
    path.write_text(text)
    return path


def make_safe(p: Node, c: Client):
    """No sensor frame for 10 T_safe (the DBC's E2ETimeoutMs): SAFE on the timeout, then the
    plant runs on."""
    os.kill(p.proc.pid, signal.SIGSTOP)
    time.sleep(10 * T_SAFE)
    os.kill(p.proc.pid, signal.SIGCONT)
    wait_mode(c, "SAFE", 10)


@pytest.fixture
def out(request):
    """The artifact folder; `state` links to a local directory (tmpfs in the VM), `key` is the
    key file (random, made for this test)."""
    if binary("ecu") is None or binary("plant-emulator") is None:
        pytest.skip("target/*/ecu and plant-emulator not built")
    with artifact_dir_with_state(OUT, request.node.name) as d:
        yield d


def secret_file(out: Path) -> tuple[Path, bytes]:
    secret = os.urandom(32).hex().encode()
    path = Path(tempfile.mkdtemp(prefix="ecu-key-")) / "security.key"
    path.write_bytes(secret + b"\n")
    return path, secret


def test_security_access_wrong_keys_engage_the_delay_which_survives_a_restart(out):
    """Wrong keys: 0x35 until the last attempt, 0x36 on it, then 0x37 for the delay, also after
    a restart (the counter is persisted); the right key after the delay unlocks. Also: 0x7F in
    the default session, 0x24 for a key without a seed, 0x13 for a short key."""
    key_path, secret = secret_file(out)
    cfg = ecu_config(out)
    ecu = Ecu(out, cfg, key_path)
    wrong = bytes(LEVEL["key_length"])
    try:
        with client(secret) as c:
            assert nrc(c.request_seed, LEVEL["level"]) == 0x7F
            c.change_session(3)
            assert nrc(c.send_key, LEVEL["level"] + 1, wrong) == 0x24
            codes = []
            for _ in range(LEVEL["max_attempts"]):
                seed = c.request_seed(LEVEL["level"]).service_data.seed
                assert len(seed) == LEVEL["seed_length"] and any(seed)
                codes.append(nrc(c.send_key, LEVEL["level"] + 1, wrong))
            assert codes == [0x35] * (LEVEL["max_attempts"] - 1) + [0x36]
            assert nrc(c.request_seed, LEVEL["level"]) == 0x37
    finally:
        assert ecu.stop() == 0
    t_restart = time.monotonic()
    ecu = Ecu(out, cfg, key_path)
    try:
        with client(secret) as c:
            c.change_session(3)
            assert nrc(c.request_seed, LEVEL["level"]) == 0x37, "the delay survives the restart"
            # the delay runs from the start
            while time.monotonic() - t_restart < LEVEL["delay_ms"] / 1000 + 0.5:
                c.tester_present()
                time.sleep(1.0)
            seed = c.request_seed(LEVEL["level"]).service_data.seed
            assert nrc(c.send_key, LEVEL["level"] + 1, key_for(secret, seed)[:4]) == 0x13
            c.unlock_security_access(LEVEL["level"])
            assert not any(c.request_seed(LEVEL["level"]).service_data.seed), "unlocked: a zero seed"
            c.change_session(1)
            c.change_session(3)
            assert any(c.request_seed(LEVEL["level"]).service_data.seed), "a session change locks"
    finally:
        assert ecu.stop() == 0
    record("diag_security_delay", {"delay_s": LEVEL["delay_ms"] / 1000, "codes": [hex(c) for c in codes],
                                   "after_restart": "0x37"})


def test_calibration_writes_self_test_and_reset_in_the_closed_loop(out):
    """With the plant standing still beside the ECU:
    - 0x2E: 0x33 while locked; k1 written and read back; a value the validator refuses 0x31
      (nothing changed); a SAFE-only value 0x22 while ACTIVE and accepted in SAFE;
    - 0x31 self-test: 0x22 while ACTIVE, 0x24 for results or stop before a start; in SAFE it
      starts, its results are pending (0x78, handled by udsoncan) until it ends, and it
      passes with a gain ratio inside the controller's stability band;
    - 0x11: 0x22 while ACTIVE; in SAFE the ECU re-initialises (INIT, then ACTIVE again)."""
    key_path, secret = secret_file(out)
    ecu = Ecu(out, latched_safe_config(out), key_path)
    p = plant(out, "standstill-dead-zone.toml")
    rid = SELF_TEST["id"]
    try:
        with client(secret) as c:
            bring_up(c)
            c.change_session(3)
            k1 = DIDS["cal_k1"]["id"]
            hold = DIDS["cal_max_hold_cycles"]["id"]
            assert nrc(c.write_data_by_identifier, k1, 30.0) == 0x33
            c.unlock_security_access(LEVEL["level"])
            c.write_data_by_identifier(k1, 30.0)
            assert read(c, "cal_k1") == pytest.approx(30.0)
            assert nrc(c.write_data_by_identifier, k1, 1000.0) == 0x31, "beyond the stability check"
            assert read(c, "cal_k1") == pytest.approx(30.0), "a refused write changes nothing"
            assert nrc(c.write_data_by_identifier, hold, 5) == 0x22, "SAFE-only while ACTIVE"
            assert nrc(c.start_routine, rid) == 0x22, "self-test while ACTIVE"
            assert nrc(c.get_routine_result, rid) == 0x24, "results before a start"
            assert nrc(c.stop_routine, rid) == 0x24, "stop before a start"
            assert nrc(c.ecu_reset, ECUReset.ResetType.hardReset) == 0x22, "reset while ACTIVE"
            make_safe(p, c)
            time.sleep(SETTLE_S)
            c.write_data_by_identifier(hold, 5)
            assert read(c, "cal_max_hold_cycles") == 5
            started = c.start_routine(rid).service_data.routine_status_record
            assert started[0] == 1, started.hex()
            t0 = time.monotonic()
            rec = c.get_routine_result(rid).service_data.routine_status_record
            took = time.monotonic() - t0
            status, ratio, step = rec[0], struct.unpack(">H", rec[1:3])[0] / 1000, struct.unpack(">h", rec[3:5])[0] / 1000
            (out / "self-test.txt").write_text(f"status {status} gain ratio {ratio} accel step {step} m/s^2\n")
            assert status == PASSED, f"self-test: status {status}, gain ratio {ratio}, step {step} m/s^2"
            record("diag_self_test", {"gain_ratio": ratio, "accel_step_mps2": step, "results_wait_s": took,
                                      "steady_clock": STEADY_CLOCK})
            assert nrc(c.stop_routine, rid) == 0x24, "stop after the end"
            t0 = time.monotonic()
            c.ecu_reset(ECUReset.ResetType.hardReset)
            wait_mode(c, "ACTIVE", 30)
            record("diag_reset_to_active_s", time.monotonic() - t0)
            assert nrc(c.write_data_by_identifier, k1, 20.0) == 0x31, "the reset ended the extended session"
            c.change_session(3)
            c.unlock_security_access(LEVEL["level"])
            assert read(c, "cal_k1") == pytest.approx(30.0), "the reset keeps the calibration"
    finally:
        p.stop()
        assert ecu.stop() == 0
    log = (out / "ecu.log").read_text()
    assert "calibration applied" in log and "ECU reset" in log


def test_self_test_is_refused_on_a_moving_road_and_stopped_on_request(out):
    """On road 1 (never still: its small sines) the self-test is refused (0x22) in SAFE; on the
    flat road a stop request ends it as aborted, and the results say so. A fresh ECU for each
    road (SAFE is kept once entered)."""
    key_path, secret = secret_file(out)
    rid = SELF_TEST["id"]
    for scenario, moving in (("road1-dead-zone.toml", True), ("standstill-dead-zone.toml", False)):
        ecu = Ecu(out, latched_safe_config(out), key_path)
        p = plant(out, scenario)
        try:
            with client(secret) as c:
                bring_up(c)
                c.change_session(3)
                c.unlock_security_access(LEVEL["level"])
                make_safe(p, c)
                time.sleep(SETTLE_S)
                if moving:
                    assert nrc(c.start_routine, rid) == 0x22, "the plant is not stationary"
                    continue
                c.start_routine(rid)
                stopped = c.stop_routine(rid).service_data.routine_status_record
                assert stopped[0] == ABORTED, stopped.hex()
                assert c.get_routine_result(rid).service_data.routine_status_record[0] == ABORTED
        finally:
            p.stop()
            assert ecu.stop() == 0
