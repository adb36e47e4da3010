"""`canproto mdf4` -> asammdf `extract_bus_logging` with dbc/suspension.dbc == `canproto decode`.

A candump log of every DBC message (cantools-encoded on the scaling grid, valid CRC and
counter; timestamps near the Unix epoch of today with odd microseconds; one message also on a
second interface; a few frames of an id the DBC lacks) is converted with `canproto mdf4`, then
decoded by asammdf with the DBC. Every signal sample asammdf gives must equal what
`canproto decode --json` prints for the same log: the same frames per (interface, id), none
lost or added, timestamps within 1 us, values within half the signal's scaling step.
"""

from __future__ import annotations

import json
import random
import re
import subprocess
from collections import defaultdict

import asammdf

from suspension_inject.dbc import DB, e2e_spec, message
from suspension_inject.paths import REPO_ROOT
from canlib.gen import candump_line, random_grid_values

DBC = REPO_ROOT / "dbc" / "suspension.dbc"
T0 = 1_700_000_000.000_007  # s, odd microseconds: a truncation to ms or a float32 would show
SPAN_MS = 200
UNKNOWN_ID = 0x7A0  # not in the DBC: converted, not decoded


def _log() -> list[str]:
    """(t, line) sorted by time: each message every min(cycle, 20) ms over SPAN_MS."""
    rng = random.Random("mdf4")
    frames = []
    for k, m in enumerate(DB.messages):
        period_ms = min(max(e2e_spec(m.name).cycle_ms, 1), 20)
        counter = 0
        for i in range(0, SPAN_MS, period_ms):
            t = T0 + i / 1000 + (37 * k + 1) * 1e-6
            data = m.encode(random_grid_values(m.name, rng, counter=counter), scaling=True, strict=True)
            frames.append((t, candump_line(t, "vcan0", m.frame_id, data)))
            counter += 1
    plant = message("PlantStatus")
    for i in range(12):  # the same message on a second bus
        t = T0 + i * 0.015 + 0.000_411
        data = plant.encode(random_grid_values("PlantStatus", rng, counter=i), scaling=True, strict=True)
        frames.append((t, candump_line(t, "vcan1", plant.frame_id, data)))
    for i in range(5):
        t = T0 + i * 0.03 + 0.000_999
        frames.append((t, candump_line(t, "vcan0", UNKNOWN_ID, bytes([i] * 8))))
    frames.sort()
    return [line for _, line in frames]


def _abs_start_s(mdf) -> float:
    """The file's start time (s since the epoch)."""
    abs_ns = getattr(mdf.header, "abs_time", None)
    if abs_ns is not None:
        return abs_ns / 1e9
    return mdf.header.start_time.timestamp()


def test_asammdf_decodes_the_mdf4_file_as_canproto_decodes_the_log(canproto, tmp_path):
    lines = _log()
    log = tmp_path / "bus.log"
    log.write_text("\n".join(lines) + "\n")
    mf4 = tmp_path / "bus.mf4"

    conv = subprocess.run([canproto, "mdf4", str(log), str(mf4)], capture_output=True, text=True, timeout=120)
    assert conv.returncode == 0, conv.stderr
    m = re.search(r": (\d+) frames \((\d+) data, (\d+) remote\), channels (.*)$", conv.stdout.strip())
    assert m, conv.stdout
    assert int(m.group(1)) == len(lines) and int(m.group(2)) == len(lines) and m.group(3) == "0"
    bus_of = {name: int(n) for name, n in (c.split("=") for c in m.group(4).split())}
    assert bus_of == {"vcan0": 1, "vcan1": 2}
    assert mf4.read_bytes()[:12] == b"MDF     4.10"

    dec = subprocess.run([canproto, "decode", str(log), "--json"], capture_output=True, text=True, timeout=120)
    assert dec.returncode == 0, dec.stderr
    rows = [json.loads(line) for line in dec.stdout.splitlines() if line.strip()]
    assert len(rows) == len(lines)
    want = defaultdict(list)  # (bus, id) -> rows in log order
    for r in rows:
        if r["message"] is not None:
            assert r["e2e"] == "ok", r
            want[(bus_of[r["channel"]], r["id"])].append(r)
    assert sum(1 for r in rows if r["message"] is None) == 5

    src = asammdf.MDF(str(mf4))
    start = _abs_start_s(src)
    assert abs(start - T0) < 1e-6
    out = src.extract_bus_logging({"CAN": [(str(DBC), 0)]})

    got_frames, samples, max_dt, max_rel = defaultdict(int), 0, 0.0, 0.0
    labelled = defaultdict(int)  # signal -> samples with a VAL_ label
    for i, g in enumerate(out.groups):
        acq = g.channel_group.acq_name
        mm = re.match(r"CAN(\d+) message ID=0x([0-9A-F]+) EXT=False", acq)
        assert mm, acq
        key = (int(mm.group(1)), int(mm.group(2), 16))
        assert key in want, f"asammdf decoded {acq}, canproto did not"
        expect = want[key]
        msg = DB.get_message_by_frame_id(key[1])
        names = [ch.name for ch in g.channels if ch.name != "time"]
        assert sorted(names) == sorted(s.name for s in msg.signals), acq
        for name in names:
            sig = out.get(name, group=i)
            assert len(sig.samples) == len(expect), f"{acq} {name}: {len(sig.samples)} samples, decode has {len(expect)}"
            dbc_sig = msg.get_signal_by_name(name)
            scale = dbc_sig.scale
            values = sig.samples
            if values.dtype.kind in "SUO":
                # a VAL_ table: asammdf gives the labels; they must be decode's, and the raw
                # numbers (scale 1, offset 0: physical) its values
                assert (dbc_sig.scale, dbc_sig.offset) == (1, 0), name
                for label, r in zip(values, expect):
                    label = label.decode() if isinstance(label, bytes) else str(label)
                    assert label == r["labels"].get(name, label), f"{acq} {name}: {label} vs {r['labels']}"
                values = out.get(name, group=i, raw=True).samples
                labelled[name] += len(values)
            for t, v, r in zip(sig.timestamps, values, expect):
                dt = abs(start + float(t) - r["timestamp"])
                dv = abs(float(v) - r["signals"][name])
                assert dt <= 1e-6, f"{acq} {name}: t {start + float(t):.6f} vs {r['timestamp']:.6f}"
                assert dv <= scale / 2 + 1e-9 * max(1.0, abs(float(v))), f"{acq} {name}: {v} vs {r['signals'][name]}"
                max_dt, max_rel = max(max_dt, dt), max(max_rel, dv / scale)
                samples += 1
        got_frames[key] = len(expect)
    # no (bus, id) that canproto decodes is missing from asammdf's output
    assert set(got_frames) == set(want), f"missing: {sorted(set(want) - set(got_frames))}"
    frames = sum(got_frames.values())
    assert frames == len(lines) - 5
    print(f"\nmdf4: {len(lines)} frames converted, {frames} decoded by asammdf in {len(got_frames)} "
          f"(bus, id) groups, {samples} signal samples equal to canproto decode; "
          f"max |dt| {max_dt * 1e6:.3f} us, max |dv| {max_rel:.3g} scaling steps; labels checked: "
          f"{dict(labelled)}")
