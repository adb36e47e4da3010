"""One fault of suspension_inject.splice against a stand-in sensor source (tools/sensor_gen.py), for the
injector's self-tests: vcan1 -> vcan0 through the splice, both captured."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

from suspension_inject import splice
from suspension_inject.capture import Candump, Frame
from suspension_inject.dbc import e2e_spec

from .paths import TOOLS


def splice_one_fault(out_dir: Path, cmd: dict, rate_hz: int = 500, seconds: int = 3) -> tuple[dict, list[Frame]]:
    """Runs the generator for `seconds` at `rate_hz`, applies `cmd` 0.8 s in, and returns the
    splice's answer and the capture of vcan0 and vcan1 (kept in `out_dir`)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    subprocess.run(["cangw", "-F"], capture_output=True)
    cap = Candump(out_dir / "candump.log", ["vcan0", "vcan1"])
    sp = subprocess.Popen(splice.command("vcan1", "vcan0", e2e_spec("SprungSensors").frame_id),
                          stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    assert sp.stdout.readline().strip() == "ready"
    gen = subprocess.Popen([sys.executable, str(TOOLS / "sensor_gen.py"), "vcan1", str(rate_hz), str(seconds)],
                           stdout=subprocess.PIPE, text=True)
    assert gen.stdout.readline().strip() == "ready"
    time.sleep(0.8)
    sp.stdin.write(json.dumps(cmd) + "\n")
    sp.stdin.flush()
    line = sp.stdout.readline()
    assert line.startswith("ok "), line
    res = json.loads(line[3:])
    gen.wait(30)
    time.sleep(0.2)
    sp.stdin.close()
    sp.wait(20)
    return res, cap.stop()
