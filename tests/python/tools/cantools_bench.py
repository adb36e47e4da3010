#!/usr/bin/env python3
"""Time cantools doing what the criterion bench `cargo bench -p can-protocol --bench frames`
times, on the same frame values: encode + protect (cantools encode, alive counter, CRC from the
DBC's E2E profile) and check + decode (length, CRC, counter check, cantools decode).
Prints one JSON object: {bench name: ns per frame}."""

import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from suspension_inject.dbc import e2e_spec, message  # noqa: E402
from suspension_inject.e2echeck import Checker  # noqa: E402


def per_call_ns(fn, min_s=1.0):
    n, t = 0, 0.0
    batch = 1000
    while t < min_s:
        t0 = time.perf_counter()
        for _ in range(batch):
            fn()
        t += time.perf_counter() - t0
        n += batch
    return t / n * 1e9


def main():
    out = {}
    cases = {
        "SprungSensors": {"SprungPosition": 0.012345, "SprungAccel": -1.2345},
        "ActuatorCommand": {"EcuMode": 1, "SensorCounterEcho": 7, "ControlInput": -123.456},
    }
    for name, values in cases.items():
        spec = e2e_spec(name)
        msg = message(name)
        state = {"c": 0}

        def enc():
            state["c"] = (state["c"] + 1) & 0x0F
            return spec.encode(values, state["c"])

        out[f"{name} encode+protect"] = per_call_ns(enc)
        frames = [spec.encode(values, i) for i in range(16)]
        chk = Checker(name)
        idx = {"i": 0}

        def dec():
            data = frames[idx["i"] & 15]
            idx["i"] += 1
            if chk.check(data) != "ok":
                raise AssertionError("bench frame rejected")
            return msg.decode(data, decode_choices=False)

        out[f"{name} check+decode"] = per_call_ns(dec)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
