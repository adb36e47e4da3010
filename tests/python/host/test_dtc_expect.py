"""The fault-memory expectations (`dtc`, `no_dtc`; suspension_inject.scenario and .dtc) on the
host: names resolve from dbc/diagnostics.toml, bad input names file, key, value and what is
allowed, and the judge fails a missing bit, a wrong snapshot, a memory the clear left, and a
run that never read the memory."""

from __future__ import annotations

import tomllib

import pytest

from suspension_inject import dtc, runner
from suspension_inject.paths import REPO_ROOT
from suspension_inject.rig import ECU_STATE
from suspension_inject.scenario import ScenarioError, load

DESC = tomllib.loads((REPO_ROOT / "dbc" / "diagnostics.toml").read_text())
CODE = {d["name"]: d["code"] for d in DESC["dtc"]}
PLANT = REPO_ROOT / "tests" / "python" / "scenarios" / "vcan-faults.toml"
CAR = REPO_ROOT / "ecu" / "config" / "car.toml"
B = dtc.BIT
# a DTC failed and passed again in this cycle; and what a clear leaves
FAILED_THEN_PASSED = B["testFailedThisOperationCycle"] | B["pendingDTC"] | B["confirmedDTC"] | B["testFailedSinceLastClear"]
CLEARED = B["testNotCompletedSinceLastClear"] | B["testNotCompletedThisOperationCycle"]


def _load(tmp_path, expect: str, faults: str = '[[fault]]\nat_s = 0\nkind = "drop_for"\nms = 20\n'):
    p = tmp_path / "s.toml"
    p.write_text(f'[scenario]\nname = "t"\n[nodes]\nplant_scenario = "{PLANT}"\necu_config = "{CAR}"\n'
                 + faults + expect)
    return load(p)


TIMEOUT_EXPECT = '''
[[expect]]
kind = "dtc"
dtc = "sensor_timeout"
status_set = ["confirmedDTC", "testFailedSinceLastClear"]
status_clear = ["testFailed"]
first_snapshot = { ecu_mode = "SAFE", good_frames = { min = 1 } }
[[expect]]
kind = "no_dtc"
except = ["sensor_timeout"]
'''


def _read(status: int, first: dict | None = None, after: int = CLEARED, others: dict | None = None) -> dtc.MemoryRead:
    code = CODE["sensor_timeout"]
    base = {c: CLEARED for c in CODE.values()}
    return dtc.MemoryRead(at_start={code: FAILED_THEN_PASSED}, statuses={**base, **(others or {}), code: status},
                          snapshots={code: {0x01: first} if first else {}},
                          after_clear={c: after if c == code else CLEARED for c in CODE.values()},
                          snapshots_after_clear={code: {}}, done=True)


def test_dtc_names_resolve_to_the_codes_and_labels_to_the_dbc_values(tmp_path):
    sc = _load(tmp_path, TIMEOUT_EXPECT)
    e, n = sc.expects
    assert [dtc.dtcs()[n] for n in e.params["dtc"]] == [CODE["sensor_timeout"]]
    assert e.params["snapshots"] == {"first": {"ecu_mode": ECU_STATE["SAFE"], "good_frames": {"min": 1, "max": None}}}
    assert n.params == {"status": ["confirmedDTC"], "except": ["sensor_timeout"]}
    # every status bit of ISO 14229-1, bit 0 up, and the snapshot DIDs of the description
    assert [dtc.BIT[b] for b in dtc.STATUS_BITS] == [1 << k for k in range(8)]
    assert [d["id"] for d in dtc.snapshot_dids()] == DESC["fault_memory"]["snapshot_dids"]


@pytest.mark.parametrize("body, match", [
    ('kind = "dtc"\ndtc = "sensor_lost"\nstatus_set = ["confirmedDTC"]', r"expect\[1\]\.dtc = 'sensor_lost': must be one of .*sensor_timeout"),
    ('kind = "dtc"\ndtc = "sensor_timeout"\nstatus_set = ["confirmed"]', r"expect\[1\]\.status_set = \['confirmed'\]: must be a list of .*'confirmedDTC'"),
    ('kind = "dtc"\ndtc = "sensor_timeout"', r"expect\[1\]\.status_set = \[\]: must be a non-empty list"),
    ('kind = "dtc"\ndtc = "sensor_timeout"\nstatus_set = ["testFailed"]\nstatus_clear = ["testFailed"]',
     r"status_clear = \['testFailed'\]: must be bits not also in status_set \(testFailed\)"),
    ('kind = "dtc"\ndtc = "sensor_timeout"\nstatus_set = ["confirmedDTC"]\nfirst_snapshot = { speed = 3 }',
     r"expect\[1\]\.first_snapshot\.speed = 3: must be a snapshot DID of dbc/diagnostics.toml \(ecu_mode, "),
    ('kind = "dtc"\ndtc = "sensor_timeout"\nstatus_set = ["confirmedDTC"]\nfirst_snapshot = { ecu_mode = "CALM" }',
     r"first_snapshot\.ecu_mode = 'CALM': must be one of INIT, ACTIVE, DEGRADED, SAFE"),
    ('kind = "dtc"\ndtc = "sensor_timeout"\nstatus_set = ["confirmedDTC"]\nlast_snapshot = { ecu_mode = 3 }',
     r"expect\[1\]\.last_snapshot = .*unknown key"),
    ('kind = "dtc"\ndtc = "sensor_timeout"\nstatus_set = ["confirmedDTC"]\nfault = 1',
     r"expect\[1\]\.fault = 1: must be absent: a DTC expectation judges the memory read after the run's last fault"),
    ('kind = "no_dtc"\nexcept = ["sensor_timout"]', r"expect\[1\]\.except = \['sensor_timout'\]: must be a list of"),
    ('kind = "no_dtc"\nstatus = []', r"expect\[1\]\.status = \[\]: must be a non-empty list of status bits"),
])
def test_bad_dtc_expectations_name_file_key_value_and_what_is_allowed(tmp_path, body, match):
    with pytest.raises(ScenarioError, match=match) as e:
        _load(tmp_path, "[[expect]]\n" + body + "\n")
    assert str(tmp_path / "s.toml") in str(e.value)


def test_a_confirmed_timeout_with_its_snapshot_passes_and_the_clear_is_checked(tmp_path):
    e, n = _load(tmp_path, TIMEOUT_EXPECT).expects
    read = _read(FAILED_THEN_PASSED, {"ecu_mode": ECU_STATE["SAFE"], "good_frames": 812})
    ok, measured, problem = dtc.judge(e.kind, e.params, read)
    assert ok, problem
    assert "sensor_timeout 500100 status 0x2e (" in measured and "ecu_mode 3" in measured and "after 0x14 status 0x50" in measured
    assert dtc.judge(n.kind, n.params, read)[0]


def test_a_list_of_dtcs_passes_when_one_of_them_holds_and_fails_naming_each_when_none_does(tmp_path):
    e, _n = _load(tmp_path, TIMEOUT_EXPECT.replace('dtc = "sensor_timeout"', 'dtc = ["second_sender", "sensor_timeout"]', 1)).expects
    assert e.params["dtc"] == ["second_sender", "sensor_timeout"]
    ok, measured, problem = dtc.judge(e.kind, e.params, _read(FAILED_THEN_PASSED, {"ecu_mode": ECU_STATE["SAFE"], "good_frames": 812}))
    assert ok, problem
    assert measured.startswith("sensor_timeout 500100"), measured
    ok, measured, problem = dtc.judge(e.kind, e.params, _read(CLEARED))
    assert not ok
    assert problem.startswith("none of second_sender, sensor_timeout: second_sender: confirmedDTC not set"), problem
    assert "| sensor_timeout: confirmedDTC not set" in problem, problem
    for bad in ('["sensor_timeout"]', '["sensor_timeout", "sensor_timeout"]', '["sensor_timeout", "sensor_lost"]'):
        with pytest.raises(ScenarioError, match=r"expect\[1\]\.dtc = "):
            _load(tmp_path, TIMEOUT_EXPECT.replace('dtc = "sensor_timeout"', f"dtc = {bad}", 1))


def test_a_missing_bit_a_set_bit_and_a_wrong_snapshot_each_fail_naming_it(tmp_path):
    e, _n = _load(tmp_path, TIMEOUT_EXPECT).expects
    still_failed = FAILED_THEN_PASSED | B["testFailed"]
    ok, _m, problem = dtc.judge(e.kind, e.params, _read(still_failed, {"ecu_mode": ECU_STATE["SAFE"], "good_frames": 9}))
    assert not ok and problem == "testFailed set"
    ok, _m, problem = dtc.judge(e.kind, e.params, _read(CLEARED, {"ecu_mode": ECU_STATE["SAFE"], "good_frames": 9}))
    assert not ok and "confirmedDTC not set" in problem and "testFailedSinceLastClear not set" in problem
    ok, _m, problem = dtc.judge(e.kind, e.params, _read(FAILED_THEN_PASSED, {"ecu_mode": ECU_STATE["ACTIVE"], "good_frames": 0}))
    assert not ok and "first snapshot ecu_mode = 1, must be == 3" in problem and "good_frames = 0, must be >= 1" in problem
    ok, _m, problem = dtc.judge(e.kind, e.params, _read(FAILED_THEN_PASSED, None))
    assert not ok and problem == "no first snapshot (record 0x01)"


def test_a_memory_the_clear_did_not_empty_fails(tmp_path):
    e, n = _load(tmp_path, TIMEOUT_EXPECT).expects
    read = _read(FAILED_THEN_PASSED, {"ecu_mode": ECU_STATE["SAFE"], "good_frames": 9}, after=FAILED_THEN_PASSED)
    ok, _m, problem = dtc.judge(e.kind, e.params, read)
    assert not ok and "after 0x14 FFFFFF status 0x2e" in problem and "not cleared" in problem
    ok, _m, problem = dtc.judge(n.kind, n.params, read)
    assert not ok and problem.startswith("after 0x14 FFFFFF: sensor_timeout 0x2e")


def test_no_dtc_names_each_confirmed_dtc_it_did_not_except(tmp_path):
    _e, n = _load(tmp_path, TIMEOUT_EXPECT).expects
    other = {CODE["sensor_frames_invalid"]: FAILED_THEN_PASSED}
    ok, measured, problem = dtc.judge(n.kind, n.params, _read(FAILED_THEN_PASSED, others=other))
    assert not ok
    assert problem == f"a DTC with confirmedDTC: sensor_frames_invalid {CODE['sensor_frames_invalid']:06X} status 0x2e " \
                      "(testFailedThisOperationCycle, pendingDTC, confirmedDTC, testFailedSinceLastClear)"
    assert "sensor_timeout 0x2e" in measured  # the excepted one is shown, not judged
    # a DTC tested and failed (pending) but not confirmed passes a confirmedDTC-only check
    pending = {CODE["sensor_frames_invalid"]: B["pendingDTC"]}
    assert dtc.judge(n.kind, n.params, _read(FAILED_THEN_PASSED, others=pending))[0]


def test_a_read_that_failed_or_never_happened_fails_every_dtc_expectation(tmp_path):
    e, n = _load(tmp_path, TIMEOUT_EXPECT).expects
    failed = dtc.MemoryRead(error="UDS 0x19 0x02 on vcan0: TimeoutException: no response")
    never = dtc.MemoryRead()
    for exp in (e, n):
        assert dtc.judge(exp.kind, exp.params, failed) == (False, "no read", failed.error)
        ok, _m, problem = dtc.judge(exp.kind, exp.params, never)
        assert not ok and "not read" in problem


def test_the_runner_judges_dtc_expectations_on_the_runs_memory_read(tmp_path):
    sc = _load(tmp_path, TIMEOUT_EXPECT)
    read = _read(FAILED_THEN_PASSED, {"ecu_mode": ECU_STATE["SAFE"], "good_frames": 9})
    outcomes, _row = runner.evaluate(sc, None, None, [], 0.0, read)
    assert [(o.expect.kind, o.passed) for o in outcomes] == [("dtc", True), ("no_dtc", True)]
    outcomes, _row = runner.evaluate(sc, None, None, [], 0.0, None)
    assert [o.passed for o in outcomes] == [False, False]


def test_every_fault_matrix_row_reads_the_fault_memory():
    """Each row states what its fault sets, or that it sets none (issue 14)."""
    for f in sorted((REPO_ROOT / "scenarios" / "faults").glob("*.toml")):
        kinds = [e.kind for e in load(f).expects]
        assert "no_dtc" in kinds, f"{f.name}: no no_dtc expectation"
