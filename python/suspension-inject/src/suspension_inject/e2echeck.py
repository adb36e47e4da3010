"""A receiver-side E2E judge in Python, from the DBC only (for judging captures).

The same state machine as can-protocol's `E2eChecker` (can-protocol/src/e2e.rs) with its
default `CheckerConfig` (the DBC attributes); tests/python/host/test_e2e_differential.py
holds the two equal frame by frame."""

from __future__ import annotations

import dataclasses

from .dbc import e2e_spec, message, raw_range

# Verdicts, as `Verdict::kind` in Rust.
OK, WRONG_LENGTH, CRC_ERROR, REPEATED, COUNTER_JUMP, OUT_OF_RANGE = (
    "ok", "wrong_length", "crc_error", "repeated", "counter_jump", "out_of_range")
# Stream states, as `MessageStatus::kind` in Rust.
NO_DATA, VALID, INVALID, TIMED_OUT = "no_data", "valid", "invalid", "timed_out"


def _sat_u8(n: int) -> int:
    return min(n, 255)


def out_of_range_signal(msg, data: bytes) -> str | None:
    """Name of the first signal (DBC order) whose raw value lies outside its DBC range, or None."""
    raw = msg.decode(data, decode_choices=False, scaling=False)
    for sig in msg.signals:
        lo, hi = raw_range(sig)
        if not lo <= raw[sig.name] <= hi:
            return sig.name
    return None


@dataclasses.dataclass(frozen=True)
class Result:
    """What the receiver decided about one frame (Rust `CheckResult`)."""

    verdict: str
    status: str  # the stream after this frame
    accepted: bool  # the data may be used: verdict ok and the stream not recovering
    counter: int | None


class Checker:
    """Judges each frame of one message in order, as can-protocol's E2eChecker does.

    Verdicts in order of precedence: wrong_length, crc_error, out_of_range (rejected whole, no
    state change), repeated, counter_jump (rejected; the checker resynchronises on the jumped
    counter), else ok. More than E2EMaxCounterErrors consecutive counter errors make the stream
    invalid; then E2EOkFramesToRecover in-sequence frames are needed, the earlier ones of them
    verdict ok but not accepted. With receive times, no accepted frame for longer than
    E2ETimeoutMs is timed_out, and the first new counter after that resynchronises (a repeated
    counter never does). Without times (t=None) there is no timeout."""

    def __init__(self, name_or_id):
        self.spec = e2e_spec(name_or_id)
        self.msg = message(name_or_id)
        self.max_counter_errors = self.spec.max_counter_errors
        self.ok_frames_to_recover = self.spec.ok_frames_to_recover
        self.timeout_us = self.spec.timeout_ms * 1000
        self.last_counter = None
        self.had_good = False
        self.last_good_us = None  # None: no accepted frame with a time
        self.consecutive_counter_errors = 0
        self.invalid = False
        self.recover_count = 0

    def status(self, now_us: int | None) -> str:
        if not self.had_good:
            return NO_DATA
        if (now_us is not None and self.last_good_us is not None and self.timeout_us > 0
                and max(0, now_us - self.last_good_us) > self.timeout_us):
            return TIMED_OUT
        return INVALID if self.invalid else VALID

    def _counter_error(self):
        self.consecutive_counter_errors = _sat_u8(self.consecutive_counter_errors + 1)
        if self.consecutive_counter_errors > self.max_counter_errors:
            self.invalid = True
            self.recover_count = 0

    def judge(self, data: bytes, t: float | None = None) -> Result:
        """Judge one frame received at `t` [s] (microsecond resolution, as a candump log)."""
        now = None if t is None else round(t * 1e6)
        data = bytes(data)
        spec = self.spec

        def reject(verdict, counter=None):
            return Result(verdict, self.status(now), False, counter)

        if len(data) != spec.dlc:
            return reject(WRONG_LENGTH)
        if spec.protected and not spec.crc_ok(data):
            return reject(CRC_ERROR)
        counter = spec.counter(data)
        if counter is not None:
            counter &= spec.counter_mask
        if out_of_range_signal(self.msg, data) is not None:
            return reject(OUT_OF_RANGE, counter)
        timed_out = self.status(now) == TIMED_OUT
        verdict = OK
        if counter is not None and self.last_counter is not None:
            by = (counter - self.last_counter) & spec.counter_mask
            if by == 0:
                verdict = REPEATED  # even after a timeout: a stuck sender stays rejected
            elif not timed_out and by > max(spec.max_delta_counter, 1):
                verdict = COUNTER_JUMP
        if verdict == REPEATED:
            self._counter_error()
            return reject(verdict, counter)
        if verdict == COUNTER_JUMP:
            self.last_counter = counter  # resynchronise on the sender's sequence
            self._counter_error()
            return reject(verdict, counter)
        self.last_counter = counter
        self.consecutive_counter_errors = 0
        if self.invalid:
            self.recover_count = _sat_u8(self.recover_count + 1)
            if self.recover_count >= self.ok_frames_to_recover:
                self.invalid = False
            else:
                return Result(OK, INVALID, False, counter)
        self.had_good = True
        self.last_good_us = now
        return Result(OK, self.status(now), True, counter)

    def check(self, data: bytes, t: float | None = None) -> str:
        """The verdict of one frame (see `judge` for whether it was accepted)."""
        return self.judge(data, t).verdict
