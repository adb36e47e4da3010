"""Differential test on invalid input: can-protocol's decoder and E2E checker (through
`canproto decode --json`) against cantools and the Python judge (suspension_inject.e2echeck), on frames
that are mostly not valid: random bytes at random lengths 0-8 on every id of the DBC, random
unknown standard ids, extended ids (those equal to a DBC id included), frames whose CRC is right
but whose values are random, and valid frames with one bit, byte or length damaged.

Per frame:
- known or unknown id: Rust's `message` against cantools' database (id and extendedness);
- decoded or not: Rust's signals against `Message.decode(allow_excess=False)` (a frame of the
  wrong length decodes in neither), and when decoded, every signal equal within half a scaling
  step;
- accepted or rejected: Rust's `e2e`, `accepted` and stream `status` against the Python judge.
The counts go to tests/artifacts/invalid-input-differential.json."""

from __future__ import annotations

import json
import os
import random
import subprocess

import cantools

from canlib.gen import random_grid_values
from suspension_inject.dbc import DB, REPO_ROOT, e2e_spec
from suspension_inject.e2echeck import Checker

FRAMES = int(os.environ.get("CANTEST_INVALID_DIFF_N", "60000"))
KNOWN = {(m.frame_id, m.is_extended_frame): m for m in DB.messages}
UNKNOWN_IDS = [i for i in range(0x800) if (i, False) not in KNOWN]


def _line(t_us: int, can_id: int, extended: bool, data: bytes) -> str:
    ident = f"{can_id:08X}" if extended else f"{can_id:03X}"
    return f"({t_us // 1_000_000}.{t_us % 1_000_000:06d}) vcan0 {ident}#{data.hex().upper()}"


class Source:
    """Frames of every kind, mostly invalid, with receive times that sometimes time out."""

    def __init__(self, rng: random.Random):
        self.rng = rng
        self.counters = {m.name: 0 for m in DB.messages}

    def valid(self, m) -> bytes:
        self.counters[m.name] += 1 + (self.rng.random() < 0.1)  # now and then a lost frame
        values = random_grid_values(m.name, self.rng, counter=self.counters[m.name])
        return m.encode(values, scaling=True, strict=True)

    def frame(self) -> tuple[int, bool, bytes]:
        r, rng = self.rng.random(), self.rng
        m = rng.choice(DB.messages)
        if r < 0.05:  # an unknown standard id
            return rng.choice(UNKNOWN_IDS), False, rng.randbytes(rng.randint(0, 8))
        if r < 0.10:  # an extended id, half of them equal to a DBC id
            i = m.frame_id if rng.random() < 0.5 else rng.getrandbits(29)
            return i, True, rng.randbytes(rng.randint(0, 8))
        if r < 0.35:  # random bytes, random length
            return m.frame_id, False, rng.randbytes(rng.choice([m.length] * 3 + list(range(9))))
        spec = e2e_spec(m.name)
        if r < 0.55:  # random bytes of the right length with the right CRC: values and counter random
            data = bytearray(rng.randbytes(m.length))
            if spec.protected:
                data[spec.crc_byte] = spec.crc(bytes(data))
            return m.frame_id, False, bytes(data)
        data = bytearray(self.valid(m))
        if r < 0.80:
            return m.frame_id, False, bytes(data)
        k = rng.randrange(3)  # a valid frame, damaged
        if k == 0:
            data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)
        elif k == 1:
            data[rng.randrange(len(data))] = rng.getrandbits(8)
        else:
            length = rng.choice([n for n in range(9) if n != len(data)])
            data = (data + rng.randbytes(8))[:length]
        return m.frame_id, False, bytes(data)


def _close(a: float, b: float, sig) -> bool:
    return abs(a - b) <= sig.scale / 2 + 1e-9 * max(1.0, abs(a))


def test_rust_decoder_and_checker_agree_with_cantools_and_the_judge_on_invalid_frames(canproto, tmp_path):
    rng = random.Random(20261219)
    src = Source(rng)
    frames, lines, t_us = [], [], 1_000_000_000
    for _ in range(FRAMES):
        # Mostly about a period apart; now and then a gap beyond every E2E timeout.
        t_us += rng.randint(50, 2000) if rng.random() > 0.002 else rng.randint(200_000, 2_000_000)
        can_id, ext, data = src.frame()
        frames.append((t_us, can_id, ext, data))
        lines.append(_line(t_us, can_id, ext, data))
    log = tmp_path / "invalid.log"
    log.write_text("\n".join(lines) + "\n")
    out = subprocess.run([canproto, "decode", str(log), "--json"], capture_output=True, text=True, timeout=600)
    rows = [json.loads(line) for line in out.stdout.splitlines() if line.strip()]
    assert len(rows) == FRAMES, (out.returncode, out.stderr[-2000:])

    judges = {m.name: Checker(m.name) for m in DB.messages}
    counts = {"frames": FRAMES, "known_id": 0, "decoded": 0, "accepted": 0, "rejected": 0,
              "agree_id": 0, "agree_decode": 0, "agree_values": 0, "agree_e2e": 0, "verdicts": {}}
    bad = []
    for (t, can_id, ext, data), row in zip(frames, rows):
        m = KNOWN.get((can_id, ext))
        if (row["message"] is None) == (m is None) and (m is None or row["message"] == m.name):
            counts["agree_id"] += 1
        else:
            bad.append((t, "id", can_id, ext, row["message"]))
            continue
        if m is None:
            continue
        counts["known_id"] += 1
        try:
            ref = m.decode(data, decode_choices=False, scaling=True, allow_excess=False)
        except (cantools.database.DecodeError, ValueError):
            ref = None
        if (ref is None) == (not row["signals"]):
            counts["agree_decode"] += 1
        else:
            bad.append((t, "decode", m.name, data.hex(), row["signals"]))
        if ref is not None and row["signals"]:
            counts["decoded"] += 1
            if all(_close(row["signals"][s.name], ref[s.name], s) for s in m.signals):
                counts["agree_values"] += 1
            else:
                bad.append((t, "values", m.name, data.hex(), row["signals"], ref))
        want = judges[m.name].judge(data, t / 1e6)
        counts["verdicts"][want.verdict] = counts["verdicts"].get(want.verdict, 0) + 1
        if (row["e2e"], row["accepted"], row["status"]) == (want.verdict, want.accepted, want.status):
            counts["agree_e2e"] += 1
        else:
            bad.append((t, "e2e", m.name, data.hex(), (row["e2e"], row["accepted"], row["status"]), want))
        counts["accepted" if row["accepted"] else "rejected"] += 1

    art = REPO_ROOT / "tests" / "artifacts"
    art.mkdir(parents=True, exist_ok=True)
    (art / "invalid-input-differential.json").write_text(json.dumps(counts, indent=1) + "\n")
    print(json.dumps(counts))
    assert not bad, f"{len(bad)} disagreements, first: {bad[:5]}"
    # The mix reaches both sides of every decision, and every verdict.
    assert counts["accepted"] > FRAMES // 20 and counts["rejected"] > FRAMES // 4, counts
    assert set(counts["verdicts"]) == {"ok", "wrong_length", "crc_error", "repeated", "counter_jump", "out_of_range"}, counts
