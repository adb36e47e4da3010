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
    counter_jump, out_of_range, as can-protocol's E2eChecker does. The counter reference is the
    last frame with a good length and CRC (as a receiver resynchronises after a sequence
    error); with receive times `t` [s], the first new counter after E2ETimeoutMs without a good
    frame resynchronises too (a repeated counter never does)."""

    def __init__(self, name_or_id):
        self.spec = e2e_spec(name_or_id)
        self.msg = message(name_or_id)
        self.last_counter = None
        self.last_good_t = None

    def check(self, data: bytes, t: float | None = None) -> str:
        if len(data) != self.spec.dlc:
            return "wrong_length"
        if self.spec.protected and not self.spec.crc_ok(data):
            return "crc"
        if raw_in_range(self.msg, data) is not None:
            return "out_of_range"  # rejected whole, before the counter state changes
        verdict = "ok"
        timed_out = (t is not None and self.last_good_t is not None and self.spec.timeout_ms > 0
                     and t - self.last_good_t > self.spec.timeout_ms / 1000.0)
        if self.spec.has_counter:
            c = self.spec.counter(data)
            if self.last_counter is not None:
                delta = (c - self.last_counter) & 0x0F
                if delta == 0:
                    verdict = "repeated"  # even after a timeout: a stuck sender stays rejected
                elif delta > self.spec.max_delta_counter and not timed_out:
                    verdict = "counter_jump"
            self.last_counter = c
        if verdict == "ok" and t is not None:
            self.last_good_t = t
        return verdict
