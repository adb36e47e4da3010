"""The capture judge's E2E classification (suspension_inject.e2echeck) on known sequences, the same
cases as can-protocol's E2eChecker unit tests (the differential test compares the two at scale)."""

from __future__ import annotations

from suspension_inject.dbc import e2e_spec
from suspension_inject.e2echeck import Checker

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


def test_too_many_counter_errors_make_the_stream_invalid_until_recovery():
    chk = Checker("SprungSensors")
    assert chk.judge(frame(0), t=0.0).accepted
    tolerated = [chk.judge(frame(0), t=0.0001 * (i + 1)) for i in range(SENS.max_counter_errors)]
    assert all(r.verdict == "repeated" and r.status == "valid" and not r.accepted for r in tolerated)
    r = chk.judge(frame(0), t=0.0005)
    assert (r.verdict, r.status, r.accepted) == ("repeated", "invalid", False)
    recovering = [chk.judge(frame(c), t=0.0006 + 0.0001 * c) for c in range(1, SENS.ok_frames_to_recover + 1)]
    assert [(r.verdict, r.accepted) for r in recovering[:-1]] == [("ok", False)] * (SENS.ok_frames_to_recover - 1)
    assert (recovering[-1].verdict, recovering[-1].status, recovering[-1].accepted) == ("ok", "valid", True)


def test_out_of_range_changes_no_state():
    chk = Checker("SprungSensors")
    assert chk.check(frame(4)) == "ok"
    beyond = SENS.encode({"SprungPosition": 0.01, "SprungAccel": 0.5}, 5)
    msg_sig = next(s for s in chk.msg.signals if s.name == "SprungPosition")
    raw = chk.msg.decode(beyond, decode_choices=False, scaling=False)
    raw["SprungPosition"] = int(round(msg_sig.maximum / msg_sig.scale)) + 1
    data = bytearray(chk.msg.encode(raw, scaling=False, strict=False))
    data[SENS.crc_byte] = SENS.crc(data)
    assert chk.check(bytes(data)) == "out_of_range"
    assert chk.check(frame(5)) == "ok", "the out-of-range frame did not move the counter reference"
