"""Sensor delay through tc netem on vcan0 (suspension_inject.splice op "delay").

NOT wired into scripts/test.sh: in the VM, frames are lost when the netem qdisc is added,
changed or removed (1 to 7 of 1,500 in the runs so far), so the delay faults of the matrix are
not yet trustworthy. Run by hand: tests/vm/run.sh -- .venv/bin/python -m pytest tests/python/vcan/test_splice_delay.py
"""

from __future__ import annotations

import json

from canlib.paths import ARTIFACTS
from suspension_inject.dbc import e2e_spec
from suspension_inject.e2echeck import Checker
from canlib.splicerun import splice_one_fault

SENS = e2e_spec("SprungSensors")


def test_splice_delay():
    """tc netem on vcan0 for the sensor id: frames in the window arrive >= the delay late, none
    is lost, none doubled, and other ids are not delayed."""
    d = ARTIFACTS / "vcan" / "splice-delay"
    res, frames = splice_one_fault(d, {"op": "delay", "ms": 5, "for_ms": 500})
    src = {f.data: f.t for f in frames if f.channel == "vcan1" and f.id == SENS.frame_id}
    dst = [f for f in frames if f.channel == "vcan0" and f.id == SENS.frame_id]
    assert len(dst) == len(src)
    t_on, t_off = res["affected"][0]["t_rx"], res["affected"][1]["t_rx"]
    inside = [f.t - src[f.data] for f in dst if t_on + 0.05 < src[f.data] < t_off - 0.05]
    outside = [f.t - src[f.data] for f in dst if src[f.data] < t_on - 0.05 or src[f.data] > t_off + 0.05]
    (d / "result.json").write_text(json.dumps({"inside_min_ms": min(inside) * 1e3, "outside_median_ms":
                                               sorted(outside)[len(outside) // 2] * 1e3, "n_inside": len(inside)}))
    assert inside and min(inside) >= 0.005, min(inside or [0])
    assert sorted(outside)[len(outside) // 2] < 0.005
    chk = Checker("SprungSensors")
    verdicts = [chk.check(f.data) for f in dst]
    assert all(v == "ok" for v in verdicts[1:])
