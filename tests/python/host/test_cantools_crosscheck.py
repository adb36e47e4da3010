"""cantools <-> Rust cross-check through `canproto decode --json` and `canproto encode`.

For every message of dbc/suspension.dbc, N random signal sets within the DBC ranges (N from
CANTEST_CROSSCHECK_N, default 10,000):
  1. cantools encodes (on the scaling grid, valid counter and CRC) -> candump -L log ->
     `canproto decode --json` -> every signal equal within half a scaling step, E2E "ok";
  2. random physical values (off the grid) -> JSON lines -> `canproto encode` -> candump log
     read by python-can -> identical bytes to cantools' encoding of the same values, and
     cantools decodes them back within half a scaling step.
"""

from __future__ import annotations

import json
import os
import random
import subprocess

import can
import pytest

from suspension_inject.dbc import DB, e2e_spec, message
from canlib.gen import candump_line, random_grid_values, random_physical_values

N = int(os.environ.get("CANTEST_CROSSCHECK_N", "10000"))
MESSAGES = [m.name for m in DB.messages]


def _close(a: float, b: float, sig) -> bool:
    return abs(a - b) <= sig.scale / 2 + 1e-9 * max(1.0, abs(a))


@pytest.mark.parametrize("name", MESSAGES)
def test_cantools_encode_canproto_decode(name, canproto, tmp_path):
    rng = random.Random(f"decode-{name}")
    msg = message(name)
    spec = e2e_spec(name)
    period = max(spec.cycle_ms, 1) / 1000.0
    sets, lines = [], []
    for i in range(N):
        values = random_grid_values(name, rng, counter=i)
        data = msg.encode(values, scaling=True, strict=True)
        sets.append(values)
        lines.append(candump_line(1000.0 + i * period, "vcan0", msg.frame_id, data))
    log = tmp_path / f"{name}.log"
    log.write_text("\n".join(lines) + "\n")
    out = subprocess.run([canproto, "decode", str(log), "--json"], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    rows = [json.loads(line) for line in out.stdout.splitlines() if line.strip()]
    assert len(rows) == N
    bad = []
    for i, (row, values) in enumerate(zip(rows, sets)):
        assert row["id"] == msg.frame_id and row["message"] == name and row["channel"] == "vcan0"
        assert abs(row["timestamp"] - (1000.0 + i * period)) < 2e-6
        if spec.protected or spec.has_counter:
            if row["e2e"] != "ok":
                bad.append((i, "e2e", row["e2e"]))
        assert set(row["signals"]) == set(values), f"signal names differ: {sorted(row['signals'])}"
        for sig in msg.signals:
            if not _close(row["signals"][sig.name], values[sig.name], sig):
                bad.append((i, sig.name, row["signals"][sig.name], values[sig.name]))
    assert not bad, f"{len(bad)} mismatches, first: {bad[:5]}"


@pytest.mark.parametrize("name", MESSAGES)
def test_canproto_encode_cantools_decode(name, canproto, tmp_path):
    rng = random.Random(f"encode-{name}")
    msg = message(name)
    spec = e2e_spec(name)
    sets, expected = [], []
    for i in range(N):
        values = random_physical_values(name, rng, counter=i)
        data = bytearray(msg.encode({**values, **({spec.crc_signal: 0} if spec.protected else {})}, scaling=True,
                                    strict=True))
        if spec.protected:
            data[spec.crc_byte] = spec.crc(data)
            values[spec.crc_signal] = data[spec.crc_byte]
        sets.append(values)
        expected.append(bytes(data))
    src = tmp_path / f"{name}.jsonl"
    src.write_text("".join(json.dumps({"message": name, "signals": v}) + "\n" for v in sets))
    out = subprocess.run([canproto, "encode", str(src)], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    log = tmp_path / f"{name}.log"
    log.write_text(out.stdout)
    frames = list(can.CanutilsLogReader(str(log)))  # our log must play in python-can
    assert len(frames) == N
    bad = []
    for i, (frame, values, want) in enumerate(zip(frames, sets, expected)):
        assert frame.arbitration_id == msg.frame_id and not frame.is_extended_id
        if bytes(frame.data) != want:
            bad.append((i, "bytes", bytes(frame.data).hex(), want.hex()))
            continue
        decoded = msg.decode(bytes(frame.data), decode_choices=False)
        for sig in msg.signals:
            if not _close(decoded[sig.name], values[sig.name], sig):
                bad.append((i, sig.name, decoded[sig.name], values[sig.name]))
    assert not bad, f"{len(bad)} mismatches, first: {bad[:5]}"


def test_e2e_verdicts_on_bad_frames(canproto, tmp_path):
    """canproto's E2E verdicts agree with the DBC's E2E rules on corrupted frames."""
    name = "SprungSensors"
    msg = message(name)
    rng = random.Random(7)
    frames = [msg.encode(random_grid_values(name, rng, counter=i), scaling=True, strict=True) for i in range(16)]
    jump = 2 + e2e_spec(name).max_delta_counter + 1  # one step beyond E2EMaxDeltaCounter after frame 2
    crc_bad = bytearray(frames[3])
    crc_bad[0] ^= 0x01
    lines = [
        candump_line(1.000, "vcan0", msg.frame_id, frames[0]),
        candump_line(1.001, "vcan0", msg.frame_id, frames[1]),
        candump_line(1.002, "vcan0", msg.frame_id, frames[1]),  # repeated
        candump_line(1.003, "vcan0", msg.frame_id, bytes(crc_bad)),  # CRC error
        candump_line(1.004, "vcan0", msg.frame_id, frames[2]),
        candump_line(1.005, "vcan0", msg.frame_id, frames[jump]),  # counter jump
        candump_line(1.006, "vcan0", msg.frame_id, frames[0][:5]),  # wrong length
    ]
    log = tmp_path / "bad.log"
    log.write_text("\n".join(lines) + "\n")
    out = subprocess.run([canproto, "decode", str(log), "--json"], capture_output=True, text=True, timeout=60)
    rows = [json.loads(line) for line in out.stdout.splitlines() if line.strip()]
    verdicts = [r["e2e"].lower() for r in rows]
    assert len(verdicts) == 7, (out.returncode, out.stderr)
    assert verdicts[0] == "ok" and verdicts[1] == "ok" and verdicts[4] == "ok"
    assert "repeat" in verdicts[2]
    assert "crc" in verdicts[3]
    assert "jump" in verdicts[5] or "counter" in verdicts[5]
    assert "length" in verdicts[6] or "dlc" in verdicts[6]
