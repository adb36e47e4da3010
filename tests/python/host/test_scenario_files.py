"""Scenario files (suspension_inject.scenario) and the suspension-inject command on the host:
the fault library loads, every kind of bad input is a message naming file, key, value and what
is allowed (never a traceback), and the exit statuses are those documented."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from suspension_inject.paths import REPO_ROOT
from suspension_inject.scenario import EXPECT_KINDS, FAULT_KINDS, ScenarioError, load

FAULTS = REPO_ROOT / "scenarios" / "faults"
PLANT = REPO_ROOT / "tests" / "python" / "scenarios" / "vcan-faults.toml"
CAR = REPO_ROOT / "ecu" / "config" / "car.toml"
CLI = [sys.executable, "-m", "suspension_inject.cli"]


def _file(tmp_path: Path, body: str, name: str = "s.toml") -> Path:
    head = f'[scenario]\nname = "t"\n[nodes]\nplant_scenario = "{PLANT}"\necu_config = "{CAR}"\n'
    p = tmp_path / name
    p.write_text(head + body)
    return p


OK_EXPECT = '\n[[expect]]\nkind = "no_command_from_bad_frame"\n'


def test_every_fault_matrix_file_loads_and_the_library_holds_22_rows():
    files = sorted(FAULTS.glob("*.toml"))
    assert len(files) == 22
    kinds = set()
    for f in files:
        sc = load(f)
        assert sc.expects, f
        kinds |= {x.kind for x in sc.faults}
    # every fault kind of the matrix is used by a row (replay and custom frames are the user's)
    assert kinds >= set(FAULT_KINDS) - {"replay"}


def test_unknown_key_names_file_key_value_and_the_allowed_keys(tmp_path):
    p = _file(tmp_path, '[[fault]]\nat_s = 0\nkind = "drop"\ncout = 3\n' + OK_EXPECT)
    with pytest.raises(ScenarioError) as e:
        load(p)
    msg = str(e.value)
    assert str(p) in msg and "fault[1].cout = 3" in msg and "unknown key" in msg and "count" in msg


def test_value_out_of_range_names_the_range(tmp_path):
    p = _file(tmp_path, '[[fault]]\nat_s = 0\nkind = "drop"\ncount = 0\n' + OK_EXPECT)
    with pytest.raises(ScenarioError, match=r"fault\[1\]\.count = 0: must be an integer >= 1"):
        load(p)


def test_unknown_fault_kind_lists_the_kinds(tmp_path):
    p = _file(tmp_path, '[[fault]]\nat_s = 0\nkind = "explode"\n' + OK_EXPECT)
    with pytest.raises(ScenarioError) as e:
        load(p)
    assert "fault[1].kind = 'explode'" in str(e.value) and all(k in str(e.value) for k in FAULT_KINDS)


def test_signal_names_come_from_the_dbc(tmp_path):
    p = _file(tmp_path, '[[fault]]\nat_s = 0\nkind = "set_signal"\nsignal = "Position"\nvalue = 0.0\n' + OK_EXPECT)
    with pytest.raises(ScenarioError, match=r"fault\[1\]\.signal = 'Position': must be one of .*SprungPosition"):
        load(p)


def test_a_flood_on_an_id_of_the_dbc_is_refused_with_the_message_name(tmp_path):
    from suspension_inject.dbc import message

    fid = message("SprungSensors").frame_id
    p = _file(tmp_path, f'[[fault]]\nat_s = 0\nkind = "flood"\nid = {fid}\nload = 0.5\n' + OK_EXPECT)
    with pytest.raises(ScenarioError, match="SprungSensors"):
        load(p)


def test_a_scenario_without_expectations_is_refused(tmp_path):
    p = _file(tmp_path, '[[fault]]\nat_s = 0\nkind = "drop"\n')
    with pytest.raises(ScenarioError, match="at least one table"):
        load(p)


def test_restarting_an_attached_node_is_refused(tmp_path):
    p = tmp_path / "a.toml"
    p.write_text('[scenario]\nname = "a"\n[nodes]\nstart = []\n[[fault]]\nat_s = 0\nkind = "restart"\nnode = "ecu"\n'
                 + OK_EXPECT)
    with pytest.raises(ScenarioError, match="not ours to stop"):
        load(p)


def test_a_missing_referenced_file_is_named(tmp_path):
    p = _file(tmp_path, '[[fault]]\nat_s = 0\nkind = "replay"\nfile = "nowhere.log"\nto_s = 1\n' + OK_EXPECT)
    with pytest.raises(ScenarioError, match=r"fault\[1\]\.file = 'nowhere.log': must be a file"):
        load(p)


def test_replay_slice_must_hold_frames(tmp_path):
    log = tmp_path / "cap.log"
    log.write_text("(1000.000000) vcan0 110#0102030405060708\n(1000.500000) vcan0 110#0102030405060709\n")
    good = _file(tmp_path, '[[fault]]\nat_s = 0\nkind = "replay"\nfile = "cap.log"\nto_s = 1\n' + OK_EXPECT)
    assert load(good).faults[0].params["to_s"] == 1
    bad = _file(tmp_path, '[[fault]]\nat_s = 0\nkind = "replay"\nfile = "cap.log"\nfrom_s = 0.7\nto_s = 0.9\n'
                + OK_EXPECT, "b.toml")
    with pytest.raises(ScenarioError, match="holding frames"):
        load(bad)


def test_custom_frames_take_enumeration_labels_and_check_ranges(tmp_path):
    body = ('[[fault]]\nat_s = 0\nkind = "frames"\nmessage = "ActuatorCommand"\n'
            'signals = {{ EcuMode = "{mode}", SensorCounterEcho = 0, ControlInput = {v} }}\n' + OK_EXPECT)
    sc = load(_file(tmp_path, body.format(mode="SAFE", v=0.0)))
    from suspension_inject.rig import ECU_MODE

    assert sc.faults[0].params["signals"]["EcuMode"] == ECU_MODE["SAFE"]
    with pytest.raises(ScenarioError, match="EcuMode = 'CALM'"):
        load(_file(tmp_path, body.format(mode="CALM", v=0.0), "b.toml"))
    with pytest.raises(ScenarioError, match=r"signals\.ControlInput = 1000000000\.0: must be a number >= "):
        load(_file(tmp_path, body.format(mode="SAFE", v="1e9"), "c.toml"))


def test_every_expectation_kind_is_accepted(tmp_path):
    extra = {"state": 'state = "SAFE"\nwithin_ms = 6\n', "metric": 'name = "detection_ms"\nmax = 10\n',
             "plant_flag": 'flag = "FlagSpoofDetected"\n', "safety_reason": 'reason = "SECOND_SENDER"\n',
             "dtc": 'dtc = "sensor_timeout"\nstatus_set = ["confirmedDTC"]\n'}
    body = '[[fault]]\nat_s = 0\nkind = "drop"\n' + "".join(
        f'\n[[expect]]\nkind = "{k}"\n{extra.get(k, "")}' for k in EXPECT_KINDS)
    assert [e.kind for e in load(_file(tmp_path, body)).expects] == list(EXPECT_KINDS)


def test_invalid_toml_names_the_file(tmp_path):
    p = tmp_path / "broken.toml"
    p.write_text("[scenario\nname = 1\n")
    with pytest.raises(ScenarioError, match=r"broken\.toml: invalid TOML"):
        load(p)


def test_cli_check_exits_2_with_the_message_and_no_traceback(tmp_path):
    p = _file(tmp_path, '[[fault]]\nat_s = 0\nkind = "drop"\ncout = 3\n' + OK_EXPECT)
    r = subprocess.run([*CLI, "check", str(p)], capture_output=True, text=True)
    assert r.returncode == 2
    assert "fault[1].cout = 3: unknown key" in r.stderr and "Traceback" not in r.stderr


def test_cli_check_exits_0_on_the_fault_library():
    r = subprocess.run([*CLI, "check", *map(str, sorted(FAULTS.glob("*.toml")))], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stdout.count(": ok (") == 22


@pytest.mark.skipif(Path("/sys/class/net/vcan0").exists(), reason="this host has vcan0")
def test_cli_run_without_the_interface_exits_2_saying_why(tmp_path):
    r = subprocess.run([*CLI, "run", str(FAULTS / "crc_corruption.toml"), "--can", "vcan0", "--out", str(tmp_path)],
                       capture_output=True, text=True)
    assert r.returncode == 2
    assert "cannot run here" in r.stderr and "vcan0 does not exist" in r.stderr and "Traceback" not in r.stderr


def test_pytest_plugin_reports_an_invalid_scenario_file_as_a_failed_test(tmp_path):
    _file(tmp_path, '[[fault]]\nat_s = 0\nkind = "drop"\ncount = -1\n' + OK_EXPECT, "scenario_bad.toml")
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(tmp_path)],
                       capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 1, r.stdout
    assert "fault[1].count = -1: must be an integer >= 1" in r.stdout and "1 failed" in r.stdout
