#!/usr/bin/env python3
"""False alarms of the ECU's safety monitors in the fault matrix's clean windows: per test
artifact directory (tests/artifacts/vcan/<test>/), the EcuSafety frames between the ECU's first
ACTIVE status and the first fault or injection event (the whole run without one) that report a
monitor's detection (PlausibilityTrips above the first frame's, FlagSecondSender, FlagFlapping,
or SafetyReason IMPLAUSIBLE_SENSOR, SECOND_SENDER or STATE_FLAPPING; a shutdown's SAFE is none).

    tests/python/tools/clean_window_alarms.py [tests/artifacts/vcan]

Prints one line per test and the total; exits 1 when any clean window raised an alarm.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from canlib.paths import ARTIFACTS  # noqa: E402
from suspension_inject.capture import read_log  # noqa: E402
from suspension_inject.dbc import message  # noqa: E402
from suspension_inject.rig import (COMMAND, ECU_IF, ECU_SAFETY, ECU_STATE, ECU_STATUS, PLANT_IF,  # noqa: E402
                        SAFETY_REASON, SENSOR)

# Events (Rig.event) that start a fault: a splice fault, a flood, a forger, an injection, a
# node's signal, a route cut (the command toward the plant, the sensors toward the ECU), an
# error frame.
FAULT_EVENTS = ("fault ", "flood start", "forge start", "inject", " signal ",
                f"route {ECU_IF}->{PLANT_IF} {message(COMMAND).frame_id:03X} off",
                f"route {PLANT_IF}->{ECU_IF} {message(SENSOR).frame_id:03X} off", "error-passive", "bus-off")
ALARMS = {SAFETY_REASON[r] for r in ("IMPLAUSIBLE_SENSOR", "SECOND_SENDER", "STATE_FLAPPING")}


def clean_window(d: Path) -> tuple[float, float] | None:
    events = json.loads((d / "events.json").read_text())
    starts = [t for t, e in events if e in ("ecu started",)]
    faults = [t for t, e in events if any(k in e for k in FAULT_EVENTS)
              and t > (starts[0] if starts else 0)]
    if not starts:
        return None
    return starts[0], (faults[0] if faults else float("inf"))  # no fault: the whole run


def alarms(d: Path) -> tuple[int, int] | None:
    win = clean_window(d)
    cap = d / "candump.log"
    if win is None or not cap.exists():
        return None
    safety_id = message(ECU_SAFETY).frame_id
    status_id = message(ECU_STATUS).frame_id
    frames = read_log(cap)
    t_active = next((f.t for f in frames if f.channel == ECU_IF and f.id == status_id
                     and f.decode().get("EcuState") == ECU_STATE["ACTIVE"] and f.t >= win[0]), None)
    if t_active is None:
        return None
    seen = [f.decode() for f in frames if f.channel == ECU_IF and f.id == safety_id and t_active <= f.t < win[1]]
    seen = [s for s in seen if s]
    if not seen:
        return (0, 0)
    trips0 = seen[0]["PlausibilityTrips"]
    bad = [s for s in seen if s["PlausibilityTrips"] != trips0 or s["FlagSecondSender"] or s["FlagFlapping"]
           or s["SafetyReason"] in ALARMS]
    return (len(seen), len(bad))


def main() -> int:
    root = Path(sys.argv[1]) if len(sys.argv) > 1 else ARTIFACTS / "vcan"
    total, frames = 0, 0
    for d in sorted(p for p in root.iterdir() if (p / "events.json").exists()):
        r = alarms(d)
        if r is None:
            continue
        n, bad = r
        frames += n
        total += bad
        print(f"{d.name:<60} {n:>4} EcuSafety frames in the clean window, {bad} with an alarm")
    print(f"clean windows: {frames} EcuSafety frames, {total} with an alarm")
    return 1 if total else 0


if __name__ == "__main__":
    sys.exit(main())
