"""UDS diagnostics of the ECU over ISO-TP, checked by udsoncan (issue 14, first part).

The ECU runs alone on vcan0 (real-time shell, no plant: it stays INIT/SAFE, which the
diagnostics report). The client is udsoncan over two independent ISO-TP stacks: the kernel's
can-isotp socket (`IsoTPSocketConnection`) and can-isotp's user-space stack over python-can
(`PythonIsoTpV2Connection`). Ids, sessions, timing and DIDs come from dbc/diagnostics.toml,
read here as in the ECU. Every served service is tested positive and with each negative
response it defines for its misuse (`test_negative_responses`: one case per row).
"""

from __future__ import annotations

import contextlib
import importlib.util
import io
import subprocess
import sys
import time
import tomllib
import zlib

import pytest

from canlib.paths import ARTIFACTS
from canlib.uds import codecs
from suspension_inject.dbc import REPO_ROOT
from suspension_inject.paths import binary
from suspension_inject.rig import ECU_IF, ecu_config

isotp = pytest.importorskip("isotp")
udsoncan = pytest.importorskip("udsoncan")
from udsoncan.client import Client  # noqa: E402
from udsoncan.connections import IsoTPSocketConnection, PythonIsoTpV2Connection  # noqa: E402
from udsoncan.exceptions import NegativeResponseException  # noqa: E402

DESC_PATH = REPO_ROOT / "dbc" / "diagnostics.toml"
DESC = tomllib.loads(DESC_PATH.read_text())
IDS = DESC["isotp"]
DIDS = {d["name"]: d for d in DESC["did"]}
TIMEOUT_DTC = f'{next(d["code"] for d in DESC["dtc"] if d["name"] == "sensor_timeout"):06x}'
SELF_TEST = next(r["id"] for r in DESC["routine"] if r["name"] == "actuator_self_test")
OUT = ARTIFACTS / "diagnostics"


def client_config() -> dict:
    cfg = dict(udsoncan.configs.default_client_config)
    cfg["data_identifiers"] = codecs()
    cfg["request_timeout"] = 3.0
    cfg["p2_timeout"] = 2.0
    return cfg


def address(txid: int) -> "isotp.Address":
    return isotp.Address(isotp.AddressingMode.Normal_11bits, txid=txid, rxid=IDS["physical_response"])


@pytest.fixture(scope="module")
def ecu():
    """The ECU on vcan0 until the module's tests are done; its log in tests/artifacts/diagnostics."""
    if binary("ecu") is None:
        pytest.skip("target/*/ecu not built")
    OUT.mkdir(parents=True, exist_ok=True)
    cfg = ecu_config(OUT)
    log = open(OUT / "ecu.log", "wb")
    proc = subprocess.Popen([binary("ecu"), "--can", ECU_IF, "--config", str(cfg)],
                            stdout=log, stderr=subprocess.STDOUT, cwd=REPO_ROOT)
    deadline = time.monotonic() + 30
    while b"diagnostics (UDS over ISO-TP) listening" not in (OUT / "ecu.log").read_bytes():
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            pytest.fail("ecu did not start its diagnostics:\n" + (OUT / "ecu.log").read_text()[-3000:])
        time.sleep(0.1)
    yield {"config": cfg}
    proc.terminate()
    rc = proc.wait(20)
    log.close()
    assert rc == 0, (OUT / "ecu.log").read_text()[-3000:]


@pytest.fixture
def kernel_conn(ecu):
    """A raw connection over the kernel socket (udsoncan's context manager does not open it)."""
    conn = IsoTPSocketConnection(ECU_IF, address(IDS["physical_request"]))
    conn.open()
    yield conn
    conn.close()


@pytest.fixture
def client(ecu):
    """A udsoncan client over the kernel socket (the client opens its connection)."""
    with Client(IsoTPSocketConnection(ECU_IF, address(IDS["physical_request"])),
                config=client_config()) as c:
        yield c
        c.change_session(1)


def raw(conn, request: bytes, timeout: float = 1.0) -> bytes | None:
    """Sends `request` and returns the response, or None if none comes within `timeout`. A
    response still in flight to another socket on the same ids is drained first."""
    while True:
        try:
            conn.wait_frame(timeout=0.05, exception=True)
        except udsoncan.exceptions.TimeoutException:
            break
    conn.send(request)
    try:
        return conn.wait_frame(timeout=timeout, exception=True)
    except udsoncan.exceptions.TimeoutException:
        return None


def test_identification_names_the_build_and_its_files(client, ecu):
    ids = [DIDS[n]["id"] for n in ("software_version", "git_revision", "dbc_crc32",
                                   "diagnostics_crc32", "config_crc32")]
    v = client.read_data_by_identifier(ids).service_data.values
    cargo = tomllib.loads((REPO_ROOT / "ecu" / "Cargo.toml").read_text())["package"]["version"]
    assert v[ids[0]].rstrip("\0") == cargo
    rev = v[ids[1]].rstrip("\0")
    git = subprocess.run(["git", "-C", str(REPO_ROOT), "rev-parse", "--short=12", "HEAD"],
                         capture_output=True, text=True)
    if git.returncode == 0:
        assert rev == git.stdout.strip() or rev == "unknown", rev
    assert v[ids[2]] == zlib.crc32((REPO_ROOT / "dbc" / "suspension.dbc").read_bytes())
    assert v[ids[3]] == zlib.crc32(DESC_PATH.read_bytes())
    assert v[ids[4]] == zlib.crc32(ecu["config"].read_bytes())


def test_live_data_several_dids_per_request(client):
    names = ("ecu_mode", "fault_flags", "d1_hat", "sigma", "command", "good_frames", "rejected_frames")
    v = client.read_data_by_identifier([DIDS[n]["id"] for n in names]).service_data.values
    assert v[DIDS["ecu_mode"]["id"]] in (0, 3), v  # no plant on the bus: INIT or SAFE
    assert v[DIDS["good_frames"]["id"]] == 0
    assert v[DIDS["command"]["id"]] == 0


def test_session_control_reports_timing_and_gates_extended_dids(client):
    p99 = DIDS["reaction_p99"]["id"]
    with pytest.raises(NegativeResponseException) as e:
        client.read_data_by_identifier([p99])
    assert e.value.response.code == 0x31
    r = client.change_session(3)
    assert r.service_data.p2_server_max == DESC["timing"]["p2_server_ms"] / 1000
    assert r.service_data.p2_star_server_max == DESC["timing"]["p2_star_server_ms"] / 1000
    client.read_data_by_identifier([p99])  # allowed now
    client.change_session(1)


def test_tester_present_and_suppressed_positive_response(client, kernel_conn):
    client.tester_present()
    assert raw(kernel_conn, bytes([0x3E, 0x00])).hex() == "7e00"
    assert raw(kernel_conn, bytes([0x3E, 0x80]), timeout=0.5) is None
    with client.suppress_positive_response:
        client.tester_present()


def test_s3_timeout_returns_to_default_session(client):
    p99 = DIDS["reaction_p99"]["id"]
    client.change_session(3)
    time.sleep(DESC["timing"]["s3_server_ms"] / 1000 + 0.5)
    with pytest.raises(NegativeResponseException) as e:
        client.read_data_by_identifier([p99])
    assert e.value.response.code == 0x31


# (request, expected response): each negative response a served service defines for its misuse.
NEGATIVE = [
    ("unknown service", "99", "7f9911"),
    ("routine control in the default session", f"3101{SELF_TEST:04x}", "7f3131"),
    ("routine control, too short", "3101", "7f3113"),
    ("routine control, unknown control type", f"3105{SELF_TEST:04x}", "7f3112"),
    ("security access in the default session", "2701", "7f277f"),
    ("write data in the default session", f"2e{DIDS['cal_k1']['id']:04x}00000001", "7f2e31"),
    ("write data, read-only identifier", f"2e{DIDS['ecu_mode']['id']:04x}03", "7f2e31"),
    ("write data, no identifier", "2e", "7f2e13"),
    ("ECU reset, unknown reset type", "1105", "7f1112"),
    ("ECU reset, too long", "110100", "7f1113"),
    ("read DTC information without sub-function", "19", "7f1913"),
    ("read DTC information, unknown sub-function", "1903", "7f1912"),
    ("read DTC information by mask, no mask", "1902", "7f1913"),
    ("read DTC snapshot, unknown DTC", "1904123456" + "01", "7f1931"),
    ("read DTC snapshot, unknown record", f"1904{TIMEOUT_DTC}07", "7f1931"),
    ("read DTC extended data, unknown record", f"1906{TIMEOUT_DTC}09", "7f1931"),
    ("clear, short group", "14ffff", "7f1413"),
    ("clear, unknown group", "14123456", "7f1431"),
    ("control DTC setting in the default session", "8502", "7f857f"),
    ("session control without sub-function", "10", "7f1013"),
    ("session control, too long", "100300", "7f1013"),
    ("session control, unknown session", "1002", "7f1012"),
    ("tester present, unknown sub-function", "3e01", "7f3e12"),
    ("tester present, too long", "3e0000", "7f3e13"),
    ("read data, no identifier", "22", "7f2213"),
    ("read data, half an identifier", "2201", "7f2213"),
    ("read data, one and a half identifiers", "22010001", "7f2213"),
    ("read data, unknown identifier", "22abcd", "7f2231"),
    ("read data, extended-only identifier in default", f"22{DIDS['reaction_p99']['id']:04x}", "7f2231"),
]


@pytest.mark.parametrize("case,request_hex,expected", NEGATIVE, ids=[c[0] for c in NEGATIVE])
def test_negative_responses(kernel_conn, case, request_hex, expected):
    assert (raw(kernel_conn, bytes.fromhex(request_hex)) or b"").hex() == expected, case
    # nothing changed: still the default session, still serving
    assert raw(kernel_conn, bytes.fromhex("3e00")).hex() == "7e00"


def test_functional_requests_are_answered_but_not_refused(ecu):
    conn = IsoTPSocketConnection(ECU_IF, address(IDS["functional_request"]))
    conn.open()
    try:
        assert raw(conn, bytes.fromhex("3e00")).hex() == "7e00"
        assert raw(conn, bytes.fromhex("99"), timeout=0.5) is None  # 0x11 is suppressed
        assert raw(conn, bytes.fromhex("3e"), timeout=1.0).hex() == "7f3e13"  # not suppressed
    finally:
        conn.close()


def _diag_tool(*argv: str) -> subprocess.CompletedProcess:
    """tests/python/tools/diag.py's main(argv) in this process, its output captured: a Python
    start in the emulated VM costs seconds, and the script's own start is the subprocess run
    of the test below."""
    spec = importlib.util.spec_from_file_location("diag_tool", REPO_ROOT / "tests" / "python" / "tools" / "diag.py")
    tool = importlib.util.module_from_spec(spec)
    had_asammdf = "asammdf" in sys.modules
    spec.loader.exec_module(tool)
    if not had_asammdf and sys.modules.get("asammdf", 0) is None:
        del sys.modules["asammdf"]  # the tool marks it absent for its own start only
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = tool.main(list(argv))
    return subprocess.CompletedProcess(argv, rc, out.getvalue(), err.getvalue())


def test_diag_tool_reads_identification_and_live_data(ecu):
    """The tool as a user runs it (a script), then its other commands in-process."""
    tool = REPO_ROOT / "tests" / "python" / "tools" / "diag.py"
    r = subprocess.run([sys.executable, str(tool), "--can", ECU_IF, "ident"], capture_output=True, text=True, timeout=30)
    assert r.returncode == 0, r.stderr
    assert "software_version" in r.stdout and "dbc_crc32" in r.stdout, r.stdout
    r = _diag_tool("--can", ECU_IF, "read", "reaction_p99")
    assert r.returncode == 1 and "0x31" in r.stderr, (r.stdout, r.stderr)
    r = _diag_tool("--can", ECU_IF, "--extended", "live")
    assert r.returncode == 0 and "reaction_p99" in r.stdout, r.stderr
    r = _diag_tool("--can", ECU_IF, "dtc")
    assert r.returncode == 0 and f"{TIMEOUT_DTC.upper()} sensor_timeout" in r.stdout and "confirmed" in r.stdout, (r.stdout, r.stderr)


def test_multi_frame_request_over_the_user_space_stack(ecu):
    """python-can + can-isotp's own stack: a 0x22 of seven DIDs (15 bytes: first frame,
    flow control, consecutive frames) and its multi-frame response."""
    import can

    bus = can.Bus(interface="socketcan", channel=ECU_IF)
    notifier = can.Notifier(bus, [])
    stack = isotp.NotifierBasedCanStack(bus=bus, notifier=notifier,
                                        address=address(IDS["physical_request"]),
                                        params={"blocking_send": True})
    try:
        with Client(PythonIsoTpV2Connection(stack), config=client_config()) as c:
            ids = [DIDS[n]["id"] for n in ("software_version", "git_revision", "dbc_crc32",
                                           "diagnostics_crc32", "config_crc32", "ecu_mode",
                                           "good_frames")]
            v = c.read_data_by_identifier(ids).service_data.values
            assert v[DIDS["dbc_crc32"]["id"]] == zlib.crc32((REPO_ROOT / "dbc" / "suspension.dbc").read_bytes())
            assert len(v) == 7
    finally:
        notifier.stop()
        bus.shutdown()
