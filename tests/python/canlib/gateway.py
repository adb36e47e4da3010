"""The kernel CAN gateway (can-gw) driven through `cangw` of can-utils.

Each route is one rule (source, destination, id). Faults that can-gw can do itself are a rule
swap: drop (rule removed), corrupt (XOR on the data). Frames need the echo flag (-e) on vcan:
without it the vcan driver consumes frames that can-gw sends and no local socket sees them.
"""

from __future__ import annotations

import subprocess


class Gateway:
    def __init__(self):
        self.rules: dict[tuple, list[str]] = {}

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    @staticmethod
    def _cangw(*args):
        r = subprocess.run(["cangw", *args], capture_output=True, text=True)
        if r.returncode != 0:
            raise RuntimeError(f"cangw {' '.join(args)}: {r.stderr.strip() or r.stdout.strip()}")

    def _set(self, key, spec):
        old = self.rules.pop(key, None)
        if old is not None:
            self._cangw("-D", *old)
        if spec is not None:
            self._cangw("-A", *spec)
            self.rules[key] = spec

    def route(self, src: str, dst: str, frame_id: int | None = None):
        """Forward src -> dst (one id, or every frame when frame_id is None)."""
        filt = f"{frame_id:03X}:7FF" if frame_id is not None else "000:000"
        self._set((src, dst, frame_id), ["-s", src, "-d", dst, "-e", "-f", filt])

    def set_drop(self, src, dst, frame_id=None):
        self._set((src, dst, frame_id), None)

    def set_corrupt(self, src, dst, frame_id, byte: int, xor: int):
        data = bytearray(8)
        data[byte] = xor
        filt = f"{frame_id:03X}:7FF"
        self._set((src, dst, frame_id),
                  ["-s", src, "-d", dst, "-e", "-f", filt, "-m", f"XOR:D:000.0.{data.hex().upper()}"])

    def restore(self, src, dst, frame_id=None):
        self.route(src, dst, frame_id)

    def close(self):
        for key in list(self.rules):
            self._set(key, None)
        subprocess.run(["cangw", "-F"], capture_output=True)
