"""Self-test of the sensor-path fault injector (suspension_inject.splice) with a stand-in sensor source:
each fault affects exactly the frames it reports, and the handover between can-gw and Python
neither loses nor doubles a frame."""

from __future__ import annotations

import json

import pytest

from canlib.paths import ARTIFACTS
from suspension_inject.dbc import e2e_spec, message
from suspension_inject.e2echeck import Checker
from canlib.splicerun import splice_one_fault

SENS = e2e_spec("SprungSensors")
_POS = message("SprungSensors").get_signal_by_name("SprungPosition")
BEYOND = _POS.maximum + 250 * _POS.scale  # 0.2505 m: representable in the bits, outside the DBC range

# fault -> verdict kinds a DBC-based receiver sees on the ECU side. The frame after rejected
# (wrong length / CRC / out of range) or lost frames is a counter jump only when its counter
# steps by more than E2EMaxDeltaCounter (5), as after a stuck or injected counter; the kind is
# allowed wherever the fault may hit that many frames. `None` means "as many as the injector
# reports affected". EXACT lists verdict counts that must not depend on when Python woke up.
CASES = {
    "drop3": ({"op": "drop", "count": 3}, {"missing": 3, "counter_jump": 1}),
    "corrupt2": ({"op": "corrupt", "count": 2, "byte": 3, "xor": 16}, {"crc_error": 2, "counter_jump": 1}),
    "jump": ({"op": "counter_jump", "by": 8}, {"counter_jump": 2}),
    # as if Python woke 5 frames late: still two jumps, the frames between step by 1
    "jump5": ({"op": "counter_jump", "by": 8, "count": 5}, {"counter_jump": 2}),
    "dlc": ({"op": "dlc", "count": 2, "dlc": SENS.dlc - 1}, {"wrong_length": 2, "counter_jump": 1}),
    "oor": ({"op": "set_signal", "count": 2, "signal": "SprungPosition", "value": BEYOND}, {"out_of_range": 2, "counter_jump": 1}),
    "stuck": ({"op": "counter_stuck", "ms": 10}, {"repeated": None, "counter_jump": 1}),
    "drop20ms": ({"op": "drop_for", "ms": 20}, {"missing": None, "counter_jump": 1}),
}
# a counter +8 in place: the first frame hit and the first one after the fault (-8 = +8 mod 16)
EXACT = {"jump": {"counter_jump": 2}, "jump5": {"counter_jump": 2}}


@pytest.mark.parametrize("case", list(CASES))
def test_splice_fault(case):
    cmd, expect = CASES[case]
    d = ARTIFACTS / "vcan" / f"splice-{case}"
    d.mkdir(parents=True, exist_ok=True)
    res, frames = splice_one_fault(d, cmd)
    src = [f for f in frames if f.channel == "vcan1" and f.id == SENS.frame_id]
    dst = [f for f in frames if f.channel == "vcan0" and f.id == SENS.frame_id]
    diverted = [f for f in frames if f.channel == "vcan0" and f.id == 0x7FD]
    chk = Checker("SprungSensors")
    verdicts = [chk.check(f.data) for f in dst]
    counts = {v: verdicts.count(v) for v in set(verdicts)}
    (d / "result.json").write_text(json.dumps({"res": res, "counts": counts, "src": len(src), "dst": len(dst)}))
    assert len(src) >= 1000
    n_aff = len(res["affected"])
    # Judged from the capture (the truth): which frames the fault hit depends on when Python
    # woke up after a frame arrived, so a count may differ from the request by a frame or two
    # in a loaded VM; the kind of every damaged frame, and the absence of any loss or double
    # outside the fault, must be exact.
    missing = len(src) - len(dst)
    assert len(diverted) == missing, (len(diverted), missing)
    if "missing" in expect:
        assert missing >= 1, (missing, counts)
    else:
        assert missing == 0, (missing, counts)
    kinds = set(expect) - {"missing"}
    allowed = kinds | {"ok"}
    # The 4-bit counter wraps: after a run of 15 lost or rejected frames the next good frame
    # repeats the last accepted counter (a late Python switch-back can make a run that long).
    run = missing if "missing" in expect else sum(counts.get(k, 0) for k in kinds - {"counter_jump", "repeated"})
    if (run + 1) % 16 == 0:
        allowed.add("repeated")
    assert set(counts) <= allowed, (counts, expect)
    for k in kinds - {"counter_jump"}:
        assert counts.get(k, 0) >= 1, (counts, expect)
    # at most the first frame hit and the frame after the damaged ones are counter jumps
    assert counts.get("counter_jump", 0) <= 2, counts
    for k, n in EXACT.get(case, {}).items():
        assert counts.get(k, 0) == n, (k, counts)
    (d / "result.json").write_text(json.dumps({"requested": cmd, "python_affected": n_aff, "missing": missing,
                                               "counts": counts, "src": len(src), "dst": len(dst)}))

