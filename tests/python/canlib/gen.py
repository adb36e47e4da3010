"""Random signal sets within the DBC ranges, and candump -L log helpers."""

from __future__ import annotations

import random

from suspension_inject.dbc import e2e_spec, message


def raw_range(sig):
    """Raw integer range of a signal: its bit width intersected with its [min, max]."""
    if sig.is_signed:
        lo, hi = -(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1
    else:
        lo, hi = 0, (1 << sig.length) - 1
    if sig.minimum is not None:
        lo = max(lo, int(-(-(sig.minimum - sig.offset) // sig.scale)))  # ceil
    if sig.maximum is not None:
        hi = min(hi, int((sig.maximum - sig.offset) // sig.scale))
    return lo, hi


def random_grid_values(name: str, rng: random.Random, counter: int) -> dict:
    """Physical values on the scaling grid (raw * scale + offset), counter set, CRC valid."""
    msg = message(name)
    spec = e2e_spec(name)
    values = {}
    for sig in msg.signals:
        lo, hi = raw_range(sig)
        values[sig.name] = rng.randint(lo, hi) * sig.scale + sig.offset
    if spec.has_counter:
        values[spec.counter_signal] = counter & spec.counter_mask
    if spec.protected:
        values[spec.crc_signal] = 0
        data = msg.encode(values, scaling=True, strict=True)
        values[spec.crc_signal] = spec.crc(data)
    return values


def random_physical_values(name: str, rng: random.Random, counter: int) -> dict:
    """Physical values anywhere in [min, max] (off the grid), counter set, no CRC signal."""
    msg = message(name)
    spec = e2e_spec(name)
    values = {}
    for sig in msg.signals:
        lo, hi = raw_range(sig)
        if sig.scale == 1 and sig.offset == 0:
            values[sig.name] = rng.randint(lo, hi)
        else:
            values[sig.name] = rng.uniform(lo * sig.scale + sig.offset, hi * sig.scale + sig.offset)
    if spec.has_counter:
        values[spec.counter_signal] = counter & spec.counter_mask
    return values


def candump_line(t: float, channel: str, frame_id: int, data: bytes) -> str:
    return f"({t:.6f}) {channel} {frame_id:03X}#{data.hex().upper()}"


def parse_candump_line(line: str):
    """(timestamp, channel, id, data) of one `candump -L` line."""
    ts, channel, frame = line.split()
    ident, _, payload = frame.partition("#")
    return float(ts.strip("()")), channel, int(ident, 16), bytes.fromhex(payload)
