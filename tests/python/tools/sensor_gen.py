#!/usr/bin/env python3
"""A stand-in PLANT for testing the test tools: valid E2E SprungSensors frames (encoded by
cantools from the DBC before sending starts) at RATE Hz on IFACE for SECONDS.

    sensor_gen.py IFACE RATE SECONDS
"""

import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
# cantools imports python-can, which imports asammdf, pandas and numpy for its MF4 logger when
# they are installed (slow to start in the emulated VM); this tool writes no MF4 file.
sys.modules.setdefault("asammdf", None)
from suspension_inject import rawcan  # noqa: E402
from suspension_inject.dbc import e2e_spec  # noqa: E402


def main():
    iface, rate, seconds = sys.argv[1], float(sys.argv[2]), float(sys.argv[3])
    spec = e2e_spec("SprungSensors")
    n = int(rate * seconds)
    frames = [rawcan.pack(spec.frame_id, spec.encode(
        {"SprungPosition": 0.01 * math.sin(i / 50.0), "SprungAccel": 0.1 * math.cos(i / 50.0)}, counter=i))
        for i in range(n)]
    s = rawcan.open_raw(iface, filters=[])
    print("ready", flush=True)
    period = 1.0 / rate
    t_next = time.monotonic()
    for raw in frames:
        now = time.monotonic()
        if t_next > now:
            time.sleep(t_next - now)
        try:
            s.send(raw)
        except OSError:
            pass
        t_next += period


if __name__ == "__main__":
    main()
