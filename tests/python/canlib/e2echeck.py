"""A receiver-side E2E classification in Python, from the DBC only (for judging captures)."""

from __future__ import annotations

from .dbc import e2e_spec, message


def raw_in_range(msg, data: bytes) -> str | None:
    """Name of the first signal outside its DBC [min, max], or None."""
    phys = msg.decode(data, decode_choices=False, scaling=True)
    for sig in msg.signals:
        v = phys[sig.name]
        if sig.minimum is not None and v < sig.minimum - sig.scale / 2:
            return sig.name
        if sig.maximum is not None and v > sig.maximum + sig.scale / 2:
            return sig.name
    return None


class Checker:
    """Classifies each frame of one message in order: ok, wrong_length, crc, repeated,
    counter_jump, out_of_range. The counter reference is the last frame with a good length and
    CRC (as a receiver resynchronises after a sequence error)."""

    def __init__(self, name_or_id):
        self.spec = e2e_spec(name_or_id)
        self.msg = message(name_or_id)
        self.last_counter = None

    def check(self, data: bytes) -> str:
        if len(data) != self.spec.dlc:
            return "wrong_length"
        if self.spec.protected and not self.spec.crc_ok(data):
            return "crc"
        verdict = "ok"
        if self.spec.has_counter:
            c = self.spec.counter(data)
            if self.last_counter is not None:
                delta = (c - self.last_counter) & 0x0F
                if delta == 0:
                    verdict = "repeated"
                elif delta > self.spec.max_delta_counter:
                    verdict = "counter_jump"
            self.last_counter = c
        if verdict == "ok" and raw_in_range(self.msg, data) is not None:
            verdict = "out_of_range"
        return verdict
