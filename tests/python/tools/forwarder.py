#!/usr/bin/env python3
"""Man-in-the-middle CAN forwarder between two interfaces, with faults switched at run time.

    forwarder.py --a vcan1 --b vcan0 [--impl raw|python-can] [--duration S] [--stats FILE]

Frames from A go to B and from B to A. Faults are switched by JSON lines on stdin, e.g.
    {"op": "drop", "id": 272, "count": 3}             drop the next 3 frames with id 272
    {"op": "drop_for", "id": 272, "ms": 20}           drop every frame with id 272 for 20 ms
    {"op": "drop_random", "id": 272, "p": 0.1, "ms": 500, "seed": 1}
    {"op": "delay", "id": 272, "ms": 2, "jitter_ms": 0, "for_ms": 200}
    {"op": "corrupt", "id": 272, "count": 1, "byte": 3, "xor": 16}   (CRC left stale)
    {"op": "duplicate", "id": 272, "count": 5}
    {"op": "reorder", "id": 272, "count": 4}          swap each pair of the next 4 frames
    {"op": "replace", "id": 272, "count": 1, "data": "hex"}  send these bytes instead
    {"op": "clear"}
The fault semantics are those of tests/python/canlib/faults.py (the same ops drive can-gw).
Statistics (frames forwarded / dropped / per direction) go to --stats as JSON at exit.
"""

from __future__ import annotations

import argparse
import heapq
import json
import os
import random
import select
import signal
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from suspension_inject import rawcan  # noqa: E402


class Faults:
    def __init__(self):
        self.rules = []  # dicts with op, id, state

    def command(self, cmd: dict, now: float):
        if cmd.get("op") == "clear":
            self.rules.clear()
            return
        rule = dict(cmd)
        rule["t0"] = now
        if rule["op"] == "drop_random":
            rule["rng"] = random.Random(rule.get("seed", 0))
        rule["held"] = None
        self.rules.append(rule)

    def apply(self, fid: int, data: bytes, now: float):
        """-> list of (send_time, data) for this frame (empty list = dropped)."""
        out = [(now, data)]
        for r in list(self.rules):
            if r.get("id") is not None and r["id"] != fid:
                continue
            op = r["op"]
            if op in ("drop_for", "drop_random", "delay"):
                dur = r.get("ms") if op != "delay" else r.get("for_ms")
                if dur is not None and now - r["t0"] > dur / 1000.0:
                    self.rules.remove(r)
                    continue
            if op == "drop":
                out = []
            elif op == "drop_for":
                out = []
            elif op == "drop_random":
                if r["rng"].random() < r["p"]:
                    out = []
            elif op == "delay":
                jit = r.get("jitter_ms", 0) / 1000.0
                d = r["ms"] / 1000.0 + (random.random() * jit if jit else 0.0)
                out = [(t + d, x) for t, x in out]
            elif op == "corrupt":
                b = bytearray(data)
                if r.get("byte", 0) < len(b):
                    b[r.get("byte", 0)] ^= r.get("xor", 0xFF)
                out = [(t, bytes(b)) for t, _ in out]
            elif op == "replace":
                out = [(t, bytes.fromhex(r["data"])) for t, _ in out]
            elif op == "duplicate":
                out = out + out
            elif op == "reorder":
                if r["held"] is None:
                    r["held"] = data
                    out = []
                else:
                    out = [(now, data), (now, r["held"])]
                    r["held"] = None
            if "count" in r:
                r["count"] -= 1
                if r["count"] <= 0 and r.get("held") is None:
                    self.rules.remove(r)
        return out


def run_raw(args, faults: Faults, stats: dict):
    a = rawcan.open_raw(args.a)
    b = rawcan.open_raw(args.b)
    peer = {a: (b, "a_to_b"), b: (a, "b_to_a")}
    pending = []  # heap of (t, seq, sock, raw)
    seq = 0
    end = time.monotonic() + args.duration if args.duration else None
    print("ready", flush=True)
    fds = [a, b, sys.stdin]
    stdin_open = True
    while True:
        now = time.monotonic()
        if end is not None and now >= end:
            break
        timeout = 0.05
        if pending:
            timeout = max(0.0, min(timeout, pending[0][0] - now))
        r, _, _ = select.select(fds if stdin_open else fds[:2], [], [], timeout)
        now = time.monotonic()
        for s in r:
            if s is sys.stdin:
                line = sys.stdin.readline()
                if not line:
                    stdin_open = False
                    continue
                if line.strip():
                    faults.command(json.loads(line), now)
                    stats["commands"] += 1
                continue
            raw = s.recv(16)
            fid, data = rawcan.unpack(raw)
            dst, key = peer[s]
            stats[key]["rx"] += 1
            outs = faults.apply(fid, data, now)
            if not outs:
                stats[key]["dropped"] += 1
            for t, d in outs:
                if t <= now:
                    _send(dst, fid, d, stats[key])
                else:
                    seq += 1
                    heapq.heappush(pending, (t, seq, dst, fid, d, key))
        while pending and pending[0][0] <= time.monotonic():
            _, _, dst, fid, d, key = heapq.heappop(pending)
            _send(dst, fid, d, stats[key])


def _send(sock, fid, data, st):
    try:
        sock.send(rawcan.pack(fid, data))
        st["tx"] += 1
    except OSError:
        st["tx_errors"] += 1


def run_python_can(args, faults: Faults, stats: dict):
    # python-can imports asammdf, pandas and numpy for its MF4 logger when they are installed
    # (slow to start in the emulated VM); this forwarder writes no MF4 file.
    sys.modules.setdefault("asammdf", None)
    import can

    a = can.Bus(interface="socketcan", channel=args.a)
    b = can.Bus(interface="socketcan", channel=args.b)
    print("ready", flush=True)
    end = time.monotonic() + args.duration if args.duration else float("inf")
    # One direction per loop turn with a short timeout: the simple forwarder a test engineer
    # would write with python-can.
    buses = [(a, b, "a_to_b"), (b, a, "b_to_a")]
    while time.monotonic() < end:
        for src, dst, key in buses:
            msg = src.recv(timeout=0.0005)
            if msg is None:
                continue
            stats[key]["rx"] += 1
            outs = faults.apply(msg.arbitration_id, bytes(msg.data), time.monotonic())
            if not outs:
                stats[key]["dropped"] += 1
            for _t, d in outs:
                try:
                    dst.send(can.Message(arbitration_id=msg.arbitration_id, data=d, is_extended_id=False))
                    stats[key]["tx"] += 1
                except can.CanError:
                    stats[key]["tx_errors"] += 1
    a.shutdown()
    b.shutdown()


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--a", required=True)
    ap.add_argument("--b", required=True)
    ap.add_argument("--impl", choices=["raw", "python-can"], default="raw")
    ap.add_argument("--duration", type=float, default=0.0)
    ap.add_argument("--stats")
    args = ap.parse_args()
    stats = {"a_to_b": {"rx": 0, "tx": 0, "dropped": 0, "tx_errors": 0},
             "b_to_a": {"rx": 0, "tx": 0, "dropped": 0, "tx_errors": 0}, "commands": 0, "impl": args.impl}

    def on_term(_sig, _frm):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_term)
    faults = Faults()
    try:
        if args.impl == "raw":
            run_raw(args, faults, stats)
        else:
            run_python_can(args, faults, stats)
    except KeyboardInterrupt:
        pass
    finally:
        # The run can end by its --duration just as the test's SIGTERM comes (a loaded host):
        # the stats are written whole, never cut off by the signal, and appear at once.
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        if args.stats:
            tmp = Path(args.stats + ".tmp")
            tmp.write_text(json.dumps(stats))
            tmp.replace(args.stats)
    os._exit(0)


if __name__ == "__main__":
    main()
