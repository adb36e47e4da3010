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

import dataclasses
import json
import random
import subprocess
import sys
import time

from . import cgw, rawcan

# This process imports neither cantools nor the DBC module when it is given its layout
# (--layout): in the emulated VM, importing cantools and parsing the DBC made each start take
# longer than the fault-matrix row it serves. The parent, which has the DBC loaded, derives the
# layout (Layout.from_dbc) and passes it as JSON.


@dataclasses.dataclass(frozen=True)
class Layout:
    """What the splice needs of its message, all derived from the DBC through cantools
    (from_dbc): E2E parameters, the CRC algorithm, and for every signal the payload bit that
    each raw bit lands on (so encoding and decoding here need no layout rule of their own)."""

    name: str
    dlc: int
    data_id: int
    crc_byte: int | None
    counter_signal: str | None
    counter_bits: int
    max_delta_counter: int
    crc_prefix: int  # the CRC register after the two data-id bytes: where can-gw continues from
    crc_poly: int
    crc_xorout: int
    signals: dict  # name -> {"bits": [payload bit of raw bit k], "signed", "scale", "offset"}

    @property
    def protected(self) -> bool:
        return self.data_id > 0

    @classmethod
    def from_dbc(cls, frame_id: int) -> "Layout":
        from .dbc import CRC8, e2e_spec, message

        spec, msg = e2e_spec(frame_id), message(frame_id)
        zeros = {s.name: 0 for s in msg.signals}
        base = int.from_bytes(msg.encode(zeros, scaling=False, strict=False), "little")
        signals = {}
        for sig in msg.signals:
            bits = []
            for k in range(sig.length):
                raw = -(1 << k) if sig.is_signed and k == sig.length - 1 else 1 << k
                word = int.from_bytes(msg.encode({**zeros, sig.name: raw}, scaling=False, strict=False), "little")
                diff = word ^ base
                if diff == 0 or diff & (diff - 1):
                    raise ValueError(f"{msg.name}.{sig.name}: raw bit {k} does not map to one payload bit")
                bits.append(diff.bit_length() - 1)
            signals[sig.name] = {"bits": bits, "signed": sig.is_signed, "scale": sig.scale, "offset": sig.offset}
        crc_prefix = CRC8.init
        if spec.protected:
            if CRC8.refin or CRC8.refout:
                raise ValueError("can-gw's CRC8 is not reflected; the DBC's E2ECrcRefIn/RefOut are")
            crc_prefix = CRC8(bytes([spec.data_id & 0xFF, spec.data_id >> 8])) ^ CRC8.xorout
        return cls(name=msg.name, dlc=spec.dlc, data_id=spec.data_id, crc_byte=spec.crc_byte,
                   counter_signal=spec.counter_signal, counter_bits=spec.counter_bits,
                   max_delta_counter=spec.max_delta_counter, crc_prefix=crc_prefix, crc_poly=CRC8.poly,
                   crc_xorout=CRC8.xorout, signals=signals)

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self))

    @classmethod
    def from_json(cls, text: str) -> "Layout":
        return cls(**json.loads(text))

    def signal(self, name: str) -> dict:
        try:
            return self.signals[name]
        except KeyError:
            raise ValueError(f"{self.name} has no signal {name!r}") from None

    def mask(self, name: str) -> bytes:
        """The payload with every bit of one signal set."""
        word = sum(1 << b for b in self.signal(name)["bits"])
        return word.to_bytes(self.dlc, "little")

    def encode_raw(self, name: str, raw: int) -> bytes:
        """The payload holding `raw` in one signal and zero elsewhere (two's complement)."""
        bits = self.signal(name)["bits"]
        raw &= (1 << len(bits)) - 1
        word = sum(1 << b for k, b in enumerate(bits) if raw >> k & 1)
        return word.to_bytes(self.dlc, "little")

    def decode_raw(self, name: str, data: bytes) -> int:
        sig = self.signal(name)
        word = int.from_bytes(bytes(data[: self.dlc]).ljust(self.dlc, b"\0"), "little")
        raw = sum(1 << k for k, b in enumerate(sig["bits"]) if word >> b & 1)
        n = len(sig["bits"])
        return raw - (1 << n) if sig["signed"] and raw >> (n - 1) & 1 else raw


def command(src: str, dst: str, frame_id: int) -> list[str]:
    """The splice's command line, its layout derived here (the caller has the DBC loaded)."""
    return [sys.executable, "-m", "suspension_inject.splice", "--src", src, "--dst", dst, "--id", str(frame_id),
            "--layout", Layout.from_dbc(frame_id).to_json()]


DIVERT_ID = 0x7FD
UID = 0x5EED


def plain_rule(src: str, dst: str, frame_id: int) -> cgw.Rule:
    """The splice's forwarding rule with nothing changed: a no-op modification, since the
    kernel (6.1) keeps a rule's uid only when it has one, and the splice later replaces the
    rule of that uid (can-gw updates a job of the same uid in place)."""
    return cgw.Rule(src, dst, frame_id, uid=UID, mods=[(cgw.CGW_MOD_XOR, cgw.frame_mod(data=bytes(8)))])


class Splice:
    def __init__(self, src, dst, frame_id, layout: Layout):
        self.src, self.dst, self.id = src, dst, frame_id
        self.spec = layout
        self.nl = cgw.Netlink()
        self.rx = rawcan.open_raw(src, filters=[(frame_id, 0x7FF)], timestamps=True)
        self.plain = plain_rule(src, dst, frame_id)
        self.drop_rule = cgw.Rule(src, dst, frame_id, uid=UID, mods=[
            (cgw.CGW_MOD_SET, cgw.frame_mod(frame_id=DIVERT_ID, what=cgw.CGW_MOD_ID))])
        self.active = None
        self.set_rule(self.plain)
        # CRC8 recomputation by can-gw over bytes 1..DLC-1 into byte 0, continuing from the
        # register state after the data id: the same CRC as the DBC's E2E profile.
        if self.spec.protected and self.spec.crc_byte != 0:
            raise ValueError("can-gw recomputes a CRC over one byte range: the CRC must be byte 0")
        self.crc8 = cgw.csum_crc8(1, self.spec.dlc - 1, 0, self.spec.crc_prefix, self.spec.crc_xorout,
                                  self.spec.crc_poly) if self.spec.protected else None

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
            counter = self.spec.decode_raw(self.spec.counter_signal, data)
            cmask = self.spec.mask(self.spec.counter_signal)
            value = self.spec.encode_raw(self.spec.counter_signal, counter)
            rule = self.modded([(cgw.CGW_MOD_AND, cgw.frame_mod(data=bytes(0xFF ^ m for m in cmask))),
                                (cgw.CGW_MOD_OR, cgw.frame_mod(data=value))])
            info["stuck_at"] = counter
            affected = self.for_time(rule, cmd["ms"])
        elif op == "set_signal":
            sig = self.spec.signal(cmd["signal"])
            smask = self.spec.mask(cmd["signal"])
            raw = round((cmd["value"] - sig["offset"]) / sig["scale"])
            value = self.spec.encode_raw(cmd["signal"], raw)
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
            flip = self.spec.encode_raw(self.spec.counter_signal, half)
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
    ap.add_argument("--layout", help="the message's Layout as JSON (default: derived from the DBC here)")
    args = ap.parse_args()
    layout = Layout.from_json(args.layout) if args.layout else Layout.from_dbc(args.id)
    sp = Splice(args.src, args.dst, args.id, layout)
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
