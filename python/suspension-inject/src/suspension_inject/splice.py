"""Sensor-path fault switcher: owns the can-gw rule that forwards one message SRC -> DST and
applies faults by replacing that rule's modifications in place (a rule with a uid; rtnetlink,
suspension_inject.cgw), atomically between two frames. The kernel forwards every frame; Python only
decides, right after a frame arrived, what happens to the following ones. A dropped frame is
diverted to an id no node listens to (DIVERT_ID), so the capture shows it. (A Python forwarder cannot carry 2,000 frames/s in the emulated VM:
see the forwarder_* figures of tests/artifacts/vcan-measurements.json.)

    python -m suspension_inject.splice --src vcan1 --dst vcan0 --id 0x110

Commands are JSON lines on stdin; the answer is "ok <json>" (what was done, with the kernel
receive times on SRC of the affected frames) or "error <json>".
  {"op": "drop", "count": N}                 drop N consecutive frames
  {"op": "drop_for", "ms": T}                drop every frame for T ms
  {"op": "drop_random", "p": P, "ms": T, "seed": S}
  {"op": "corrupt", "count": N, "byte": B, "xor": X}      data XOR, CRC left stale
  {"op": "counter_stuck", "ms": T}           counter frozen, CRC recomputed by can-gw
  {"op": "set_signal", "count": N, "signal": NAME, "value": V}  signal bits set, CRC recomputed
  {"op": "dlc", "count": N, "dlc": L}        frames cut to L bytes
  {"op": "counter_jump", "by": 8, "count": N}  the next N frames' counters + 8 (half the
                                             range, the only "by": top counter bit flipped, CRC
                                             recomputed by can-gw)
  {"op": "delay", "ms": D, "jitter_ms": J, "for_ms": T}   tc netem on DST for this id
                                             (needs vcan echo=1, as the VM sets up)
"""

from __future__ import annotations

import json
import random
import subprocess
import sys
import time

from . import cgw, rawcan
from .dbc import CRC8, e2e_spec, message


def crc_prefix_state(data_id: int) -> int:
    """CRC register after the two data-id bytes: the init value can-gw continues from."""
    if CRC8.refin or CRC8.refout:
        raise ValueError("can-gw's CRC8 is not reflected; the DBC's E2ECrcRefIn/RefOut are")
    crc = CRC8.init
    for b in (data_id & 0xFF, data_id >> 8):
        crc ^= b
        for _ in range(8):
            crc = ((crc << 1) ^ CRC8.poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc


def signal_mask(msg, name: str) -> bytes:
    """Bytes with the bits of one signal set, found by encoding through cantools (no layout
    written here): all-ones raw value vs zero."""
    sig = msg.get_signal_by_name(name)
    zeros = {s.name: 0 for s in msg.signals}
    raw_ones = {**zeros, name: -1 if sig.is_signed else (1 << sig.length) - 1}
    a = msg.encode(zeros, scaling=False, strict=False)
    b = msg.encode(raw_ones, scaling=False, strict=False)
    return bytes(x ^ y for x, y in zip(a, b))


DIVERT_ID = 0x7FD
UID = 0x5EED


class Splice:
    def __init__(self, src, dst, frame_id):
        self.src, self.dst, self.id = src, dst, frame_id
        self.spec = e2e_spec(frame_id)
        self.msg = message(frame_id)
        self.nl = cgw.Netlink()
        self.rx = rawcan.open_raw(src, filters=[(frame_id, 0x7FF)], timestamps=True)
        # A no-op modification: the kernel (6.1) keeps a rule's uid only when it has one.
        self.plain = cgw.Rule(src, dst, frame_id, uid=UID, mods=[(cgw.CGW_MOD_XOR, cgw.frame_mod(data=bytes(8)))])
        self.drop_rule = cgw.Rule(src, dst, frame_id, uid=UID, mods=[
            (cgw.CGW_MOD_SET, cgw.frame_mod(frame_id=DIVERT_ID, what=cgw.CGW_MOD_ID))])
        self.active = None
        self.set_rule(self.plain)
        # CRC8 recomputation by can-gw over bytes 1..DLC-1 into byte 0, continuing from the
        # register state after the data id: the same CRC as the DBC's E2E profile.
        if self.spec.protected and self.spec.crc_byte != 0:
            raise ValueError("can-gw recomputes a CRC over one byte range: the CRC must be byte 0")
        self.crc8 = cgw.csum_crc8(1, self.spec.dlc - 1, 0, crc_prefix_state(self.spec.data_id), CRC8.xorout,
                                  CRC8.poly) if self.spec.protected else None

    def set_rule(self, rule):
        """Replace the modifications of the one rule (None = drop, i.e. divert)."""
        rule = self.drop_rule if rule is None else rule
        if rule is self.active:
            return
        self.nl.add(rule)
        self.active = rule

    def arrival(self):
        """Block until the next frame arrives on SRC; (data, kernel time)."""
        _fid, data, t = rawcan.recv_ts(self.rx)
        return data, t

    def fresh_arrival(self):
        self.rx.setblocking(False)
        try:
            while True:
                self.rx.recv(16)
        except BlockingIOError:
            pass
        self.rx.setblocking(True)
        return self.arrival()

    def modded(self, mods, crc=True):
        return cgw.Rule(self.src, self.dst, self.id, mods=mods, crc8=self.crc8 if crc else None, uid=UID)

    def for_count(self, rule, count):
        """`rule` carries exactly the next `count` frames (switched right after an arrival)."""
        affected = []
        self.fresh_arrival()
        self.set_rule(rule)
        t_switch = time.time()
        while len(affected) < count:
            data, t = self.arrival()
            if t > t_switch:  # frames queued before the switch went through the old rule
                affected.append({"t_rx": t, "data": data.hex()})
        self.set_rule(self.plain)
        return affected

    def for_time(self, rule, ms):
        affected = []
        self.fresh_arrival()
        self.set_rule(rule)
        t_switch = time.time()
        t_end = t_switch + ms / 1000.0
        self.rx.settimeout(0.05)
        try:
            while time.time() < t_end:
                try:
                    data, t = self.arrival()
                except TimeoutError:
                    continue
                if t_switch < t < t_end:
                    affected.append({"t_rx": t, "data": data.hex()})
        finally:
            self.rx.settimeout(None)
        self.set_rule(self.plain)
        return affected

    def run_fault(self, cmd):
        op = cmd["op"]
        t_start = time.time()
        dlc = self.spec.dlc
        info = {}
        if op == "drop":
            affected = self.for_count(None, cmd.get("count", 1))
        elif op == "drop_for":
            affected = self.for_time(None, cmd["ms"])
        elif op == "drop_random":
            rng = random.Random(cmd.get("seed", 0))
            affected = []
            self.fresh_arrival()
            t_end = time.time() + cmd["ms"] / 1000.0
            drop_next = rng.random() < cmd["p"]
            self.set_rule(None if drop_next else self.plain)
            while time.time() < t_end:
                data, t = self.arrival()
                if drop_next:
                    affected.append({"t_rx": t, "data": data.hex()})
                drop_next = rng.random() < cmd["p"]
                self.set_rule(None if drop_next else self.plain)
            self.set_rule(self.plain)
        elif op == "corrupt":
            x = bytearray(8)
            x[cmd.get("byte", 2)] = cmd.get("xor", 0x10)
            affected = self.for_count(self.modded([(cgw.CGW_MOD_XOR, cgw.frame_mod(data=bytes(x)))], crc=False),
                                      cmd.get("count", 1))
        elif op == "counter_stuck":
            data, _t = self.fresh_arrival()
            counter = self.spec.counter(data)
            cmask = signal_mask(self.msg, self.spec.counter_signal)
            value = self.msg.encode({**{s.name: 0 for s in self.msg.signals}, self.spec.counter_signal: counter},
                                    scaling=False, strict=False)
            rule = self.modded([(cgw.CGW_MOD_AND, cgw.frame_mod(data=bytes(0xFF ^ m for m in cmask))),
                                (cgw.CGW_MOD_OR, cgw.frame_mod(data=value))])
            info["stuck_at"] = counter
            affected = self.for_time(rule, cmd["ms"])
        elif op == "set_signal":
            sig = self.msg.get_signal_by_name(cmd["signal"])
            smask = signal_mask(self.msg, sig.name)
            raw = round((cmd["value"] - sig.offset) / sig.scale)
            value = self.msg.encode({**{s.name: 0 for s in self.msg.signals}, sig.name: raw},
                                    scaling=False, strict=False)
            rule = self.modded([(cgw.CGW_MOD_AND, cgw.frame_mod(data=bytes(0xFF ^ m for m in smask))),
                                (cgw.CGW_MOD_OR, cgw.frame_mod(data=value))])
            info["raw"] = raw
            affected = self.for_count(rule, cmd.get("count", 1))
        elif op == "dlc":
            rule = self.modded([(cgw.CGW_MOD_SET, cgw.frame_mod(dlc=cmd["dlc"], what=cgw.CGW_MOD_DLC))], crc=False)
            affected = self.for_count(rule, cmd.get("count", 1))
            info["dlc"] = [dlc, cmd["dlc"]]
        elif op == "counter_jump":
            # In place, not an extra frame: the counter's top bit flipped by can-gw (CRC
            # recomputed) is +half its range modulo the range for every counter value, so the
            # jump does not depend on which frame Python woke up after (an injected copy of the
            # last frame did: when Python woke 8 frames late, its "+8" repeated a counter).
            cbits = self.spec.counter_bits
            half = 1 << (cbits - 1)
            if cmd.get("by", half) != half:
                raise ValueError(f"counter_jump: 'by' must be {half} (half the {cbits}-bit counter range)")
            if half <= self.spec.max_delta_counter:
                raise ValueError(f"counter_jump: +{half} is within E2EMaxDeltaCounter ({self.spec.max_delta_counter})")
            flip = self.msg.encode({**{s.name: 0 for s in self.msg.signals}, self.spec.counter_signal: half},
                                   scaling=False, strict=False)
            rule = self.modded([(cgw.CGW_MOD_XOR, cgw.frame_mod(data=bytes(flip)))])
            affected = self.for_count(rule, cmd.get("count", 1))
            info["by"] = half
        elif op == "delay":
            affected = self.delay(cmd)
        else:
            raise ValueError(f"unknown op {op}")
        return {"op": op, "t_start": t_start, "t_end": time.time(), "affected": affected, **info}

    def delay(self, cmd):
        """netem on DST's egress, for this id only (prio qdisc, basic/canid filter)."""
        dev = self.dst
        d = cmd["ms"] + cmd.get("jitter_ms", 0) / 2.0
        j = cmd.get("jitter_ms", 0) / 2.0
        tc = lambda *a: subprocess.run(["tc", *a], check=True, capture_output=True, text=True)  # noqa: E731
        subprocess.run(["tc", "qdisc", "del", "dev", dev, "root"], capture_output=True)
        tc("qdisc", "add", "dev", dev, "root", "handle", "1:", "prio", "bands", "3",
           "priomap", "1", "1", "1", "1", "1", "1", "1", "1", "1", "1", "1", "1", "1", "1", "1", "1")
        netem = ["qdisc", "add", "dev", dev, "parent", "1:1", "handle", "10:", "netem", "limit", "10000", "delay", f"{d}ms"]
        if j:
            netem += [f"{j}ms"]
        tc(*netem)
        # The delay starts when the filter steers the id into netem, somewhere inside the `tc`
        # call (which takes tens of ms in the one-CPU VM); each end is reported as the window
        # [t_rx, t_rx_by], and judges use t_rx, the earlier bound.
        t_on = time.time()
        tc("filter", "add", "dev", dev, "parent", "1:", "prio", "1", "basic", "match",
           f"canid(sff 0x{self.id:X})", "flowid", "1:1")
        t_on_by = time.time()
        time.sleep(cmd["for_ms"] / 1000.0)
        # Deleting a netem qdisc drops what it holds: set the delay to 0 and let it drain first.
        t_off = time.time()
        tc("qdisc", "change", "dev", dev, "parent", "1:1", "handle", "10:", "netem", "limit", "10000", "delay", "0ms")
        t_off_by = time.time()
        time.sleep((d + j) / 1000.0 + 0.02)
        subprocess.run(["tc", "qdisc", "del", "dev", dev, "root"], capture_output=True)
        return [{"t_rx": t_on, "t_rx_by": t_on_by, "data": None, "what": "delay on"},
                {"t_rx": t_off, "t_rx_by": t_off_by, "data": None, "what": "delay off"}]

    def close(self):
        try:
            self.nl.delete(self.active)
        except OSError:
            pass


def main():
    import argparse

    ap = argparse.ArgumentParser()
    ap.add_argument("--src", required=True)
    ap.add_argument("--dst", required=True)
    ap.add_argument("--id", required=True, type=lambda s: int(s, 0))
    args = ap.parse_args()
    sp = Splice(args.src, args.dst, args.id)
    print("ready", flush=True)
    try:
        for line in sys.stdin:
            if not line.strip():
                continue
            try:
                res = sp.run_fault(json.loads(line))
                print("ok " + json.dumps(res), flush=True)
            except Exception as e:  # report, and give the route back to the plain rule
                try:
                    sp.set_rule(sp.plain)
                except OSError:
                    pass
                print("error " + json.dumps({"error": repr(e)}), flush=True)
    finally:
        sp.close()


if __name__ == "__main__":
    main()
