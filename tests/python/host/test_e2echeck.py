"""The capture judge's E2E classification (canlib/e2echeck.py) on known sequences, the same
cases as can-protocol's E2eChecker unit tests."""

from __future__ import annotations

from canlib.dbc import e2e_spec
from canlib.e2echeck import Checker

SENS = e2e_spec("SprungSensors")
TIMEOUT_S = SENS.timeout_ms / 1000.0


def frame(counter: int) -> bytes:
    return SENS.encode({"SprungPosition": 0.01, "SprungAccel": 0.5}, counter)


def test_sequence_verdicts():
    chk = Checker("SprungSensors")
    got = [chk.check(frame(c)) for c in (0, 1, 1, 3, 12, 13)]
    assert got == ["ok", "ok", "repeated", "ok", "counter_jump", "ok"]


def test_new_counter_resynchronises_after_a_timeout():
    chk = Checker("SprungSensors")
    assert chk.check(frame(0), t=0.0) == "ok"
    assert chk.check(frame(9), t=0.001) == "counter_jump"
    assert chk.check(frame(2), t=0.002 + TIMEOUT_S) == "ok"


def test_stuck_counter_stays_repeated_after_a_timeout():
    chk = Checker("SprungSensors")
    assert chk.check(frame(3), t=0.0) == "ok"
    got = {chk.check(frame(3), t=ms / 1000.0) for ms in range(1, 31)}
    assert got == {"repeated"}
    assert chk.check(frame(4), t=0.031) == "ok"
