"""Differential test: the Python E2E judge (suspension_inject.e2echeck) against can-protocol's
E2eChecker (through `canproto decode --json`) on random frame sequences of both protected
messages: valid, corrupted (bit flips in CRC or payload, random bytes), reordered, lost,
repeated and stuck, counter jumps, wrong lengths, out-of-range values, and receive-time gaps
around and beyond the timeout. Every frame must get the same verdict, the same `accepted`
and the same stream status from both; the sequences must reach every verdict and every
status, Invalid and its recovery included."""

from __future__ import annotations

import collections
import json
import os
import random
import subprocess


from suspension_inject.dbc import DB, bit_range, e2e_spec, message, raw_range
from suspension_inject.e2echeck import Checker

FRAMES_PER_MESSAGE = int(os.environ.get("CANTEST_E2E_DIFF_N", "12000"))
PROTECTED = [m.name for m in DB.messages if e2e_spec(m.name).protected]
CHANNEL = "vcan0"


class Sender:
    """A sender of one message whose output is damaged on purpose; yields (t_us, payload)."""

    def __init__(self, name: str, rng: random.Random):
        self.spec = e2e_spec(name)
        self.msg = message(name)
        self.rng = rng
        self.counter = rng.randrange(self.spec.counter_mask + 1)
        self.t_us = 1_000_000 + rng.randrange(1000)
        self.last = None
        self.cycle_us = max(self.spec.cycle_ms, 1) * 1000
        self.timeout_us = self.spec.timeout_ms * 1000
        # Signals whose DBC range is narrower than their bits (the out-of-range candidates).
        self.narrow = [s for s in self.msg.signals if raw_range(s) != bit_range(s)]

    def payload(self, counter: int, raw: dict | None = None) -> bytes:
        """A frame with random in-range raw values (or `raw` overrides), counter and CRC set."""
        values = {s.name: self.rng.randint(*raw_range(s)) for s in self.msg.signals}
        values.update(raw or {})
        values[self.spec.counter_signal] = counter & self.spec.counter_mask
        values[self.spec.crc_signal] = 0
        data = bytearray(self.msg.encode(values, scaling=False, strict=False))
        data[self.spec.crc_byte] = self.spec.crc(data)
        return bytes(data)

    def tick(self, gap_us: int | None = None) -> int:
        self.t_us += self.cycle_us + self.rng.randint(-200, 200) if gap_us is None else gap_us
        return self.t_us

    def next_good(self) -> bytes:
        self.counter = (self.counter + 1) & self.spec.counter_mask
        self.last = self.payload(self.counter)
        return self.last

    def burst(self):
        """One scenario step: a list of (t_us, payload)."""
        r, rng, spec = self.rng.random(), self.rng, self.spec
        if r < 0.45 or self.last is None:
            return [(self.tick(), self.next_good())]
        if r < 0.52:  # lost frames: the counter moves on unseen
            self.counter = (self.counter + rng.randint(1, spec.max_delta_counter + 3)) & spec.counter_mask
            return [(self.tick(), self.next_good())]
        if r < 0.58:  # repeated frame
            return [(self.tick(), self.last)]
        if r < 0.62:  # stuck sender: enough repeats to make the stream invalid, then recovery
            n = rng.randint(1, spec.max_counter_errors + 3)
            out = [(self.tick(), self.last) for _ in range(n)]
            return out + [(self.tick(), self.next_good()) for _ in range(rng.randint(0, 4))]
        if r < 0.66:  # reordered pair
            a, b = self.next_good(), self.next_good()
            return [(self.tick(), b), (self.tick(), a)]
        if r < 0.72:  # bit flip anywhere, CRC byte included (not recomputed)
            data = bytearray(self.next_good())
            for _ in range(rng.choice((1, 1, 1, 2, 3))):
                data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)
            return [(self.tick(), bytes(data))]
        if r < 0.74:  # random bytes of the right length (rarely a valid CRC)
            return [(self.tick(), bytes(rng.randrange(256) for _ in range(spec.dlc)))]
        if r < 0.77:  # wrong length, 0..8 bytes
            n = rng.choice([k for k in range(9) if k != spec.dlc])
            data = (self.next_good() + bytes(8))[:n]
            return [(self.tick(), data)]
        if r < 0.82 and self.narrow:  # a signal beyond its DBC range, CRC and counter good
            sig = rng.choice(self.narrow)
            (lo, hi), (bmin, bmax) = raw_range(sig), bit_range(sig)
            choices = ([rng.randint(hi + 1, bmax)] if hi < bmax else []) + ([rng.randint(bmin, lo - 1)] if lo > bmin else [])
            self.counter = (self.counter + 1) & spec.counter_mask
            self.last = self.payload(self.counter, {sig.name: rng.choice(choices)})
            return [(self.tick(), self.last)]
        if r < 0.87:  # counter jump, CRC good
            self.counter = (self.counter + rng.randint(2, spec.counter_mask)) & spec.counter_mask
            self.last = self.payload(self.counter)
            return [(self.tick(), self.last)]
        if r < 0.93:  # a receive gap around the timeout (exactly at it, one past, far beyond)
            gap = rng.choice((self.timeout_us, self.timeout_us + 1, self.timeout_us + rng.randint(2, 4 * self.timeout_us)))
            data = self.last if rng.random() < 0.3 else self.next_good()  # a stuck one after a gap too
            return [(self.tick(gap), data)]
        # a gap, then a jumped counter: the first new counter after a timeout resynchronises
        self.counter = (self.counter + rng.randint(1, spec.counter_mask)) & spec.counter_mask
        self.last = self.payload(self.counter)
        return [(self.tick(self.timeout_us + rng.randint(1, 3 * self.timeout_us)), self.last)]


def generate(seed: int, n: int):
    """Frames of every protected message, merged in time order: (t_us, name, payload)."""
    rng = random.Random(seed)
    frames = []
    for name in PROTECTED:
        s = Sender(name, rng)
        own = []
        while len(own) < n:
            own.extend((t, name, data) for t, data in s.burst())
        frames.extend(own[:n])
    frames.sort(key=lambda f: f[0])  # stable: each message keeps its own order
    return frames


def candump(t_us: int, frame_id: int, data: bytes) -> str:
    return f"({t_us // 1_000_000}.{t_us % 1_000_000:06d}) {CHANNEL} {frame_id:03X}#{data.hex().upper()}"


def test_python_judge_and_rust_checker_agree_on_every_frame(canproto, tmp_path):
    frames = generate(seed=20240612, n=FRAMES_PER_MESSAGE)
    log = tmp_path / "e2e-diff.log"
    log.write_text("".join(candump(t, message(name).frame_id, data) + "\n" for t, name, data in frames))
    out = subprocess.run([canproto, "decode", str(log), "--json"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    rows = [json.loads(line) for line in out.stdout.splitlines() if line.strip()]
    assert len(rows) == len(frames)

    judges = {name: Checker(name) for name in PROTECTED}
    seen = collections.Counter()
    mismatches = []
    for i, ((t_us, name, data), row) in enumerate(zip(frames, rows)):
        assert row["message"] == name and abs(row["timestamp"] - t_us / 1e6) < 1e-6
        py = judges[name].judge(data, t_us / 1e6)
        rust = (row["e2e"], row["accepted"], row["status"])
        if (py.verdict, py.accepted, py.status) != rust:
            mismatches.append((i, name, t_us, data.hex(), "python", (py.verdict, py.accepted, py.status), "rust", rust))
        seen[rust] += 1
    agree = len(frames) - len(mismatches)
    print(f"e2e differential: {len(frames)} frames, {agree} agree; outcomes {dict(seen)}")
    assert not mismatches, f"{len(mismatches)} of {len(frames)} frames differ, first: {mismatches[:5]}"

    # The sequences exercise the whole state machine, so a judge missing a part of it fails.
    verdicts = {v for v, _, _ in seen}
    assert verdicts == {"ok", "wrong_length", "crc_error", "repeated", "counter_jump", "out_of_range"}, verdicts
    assert {s for _, _, s in seen} == {"valid", "invalid", "timed_out"}, seen
    assert seen[("ok", False, "invalid")] > 0, "no in-sequence frame rejected while recovering"
    assert seen[("ok", True, "valid")] > len(frames) // 3
