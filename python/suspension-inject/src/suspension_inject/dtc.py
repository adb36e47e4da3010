"""The ECU's fault memory over UDS (ISO 14229-1 on the kernel's ISO-TP): read, clear, judge.

Ids, DTC names and codes, the snapshot DIDs and their types come from dbc/diagnostics.toml
(paths.diagnostics_path()). A run with a `dtc` or `no_dtc` expectation (scenario.py) clears the
memory when its timeline starts and, after its last fault, reads every DTC's status (0x19 0x02,
mask 0xFF) and the snapshot records of the DTCs it checks (0x19 0x04), clears it (0x14 FFFFFF)
and reads it again (`MemoryRead`); `judge` holds the expectations against that read. Reading
needs udsoncan and can-isotp (tests/python/requirements.txt) and the kernel's can-isotp module.
"""

from __future__ import annotations

import dataclasses
import struct
import time
import tomllib
from functools import lru_cache

from .paths import diagnostics_path

# ISO 14229-1 D.2, bit 0 up.
STATUS_BITS = ("testFailed", "testFailedThisOperationCycle", "pendingDTC", "confirmedDTC",
               "testNotCompletedSinceLastClear", "testFailedSinceLastClear", "testNotCompletedThisOperationCycle",
               "warningIndicatorRequested")
BIT = {name: 1 << k for k, name in enumerate(STATUS_BITS)}
# Set after a clear and on a DTC never tested; any other bit is a result of a test.
NOT_TESTED = BIT["testNotCompletedSinceLastClear"] | BIT["testNotCompletedThisOperationCycle"]
TEST_RESULT_BITS = 0xFF & ~NOT_TESTED
# The snapshot records (dbc/diagnostics.toml, [fault_memory] snapshot_dids): first, most recent failure.
SNAPSHOT_RECORDS = {"first": 0x01, "recent": 0x02}
# DIDs whose value may be written as a DBC enumeration label: (message, signal).
DID_LABELS = {"ecu_mode": ("EcuStatus", "EcuState")}
PACK = {"u8": ">B", "u16": ">H", "u32": ">I", "i16": ">h", "i32": ">i"}
ALL_DTCS = 0xFFFFFF  # 0x14 group: every DTC


@lru_cache(maxsize=1)
def description() -> dict:
    return tomllib.loads(diagnostics_path().read_text())


def dtcs() -> dict[str, int]:
    """DTC name -> code."""
    return {d["name"]: d["code"] for d in description()["dtc"]}


def dtc_name(code: int) -> str:
    return next((n for n, c in dtcs().items() if c == code), f"{code:06X}")


def snapshot_dids() -> list[dict]:
    """The snapshot DIDs' [[did]] tables, in record order."""
    by_id = {d["id"]: d for d in description()["did"]}
    return [by_id[i] for i in description()["fault_memory"]["snapshot_dids"]]


def did_labels(name: str) -> dict[str, int]:
    """Enumeration label -> value of a snapshot DID written with labels (DID_LABELS), else {}."""
    if name not in DID_LABELS:
        return {}
    from .dbc import message

    sig = message(DID_LABELS[name][0]).get_signal_by_name(DID_LABELS[name][1])
    return {str(label): int(v) for v, label in sig.choices.items()}


def bits(status: int) -> str:
    names = [n for n in STATUS_BITS if status & BIT[n]]
    return f"{status:#04x}" + (f" ({', '.join(names)})" if names else "")


def decode_did(did: dict, raw: bytes) -> float | str:
    """A DID's physical value (raw * scale) from its bytes."""
    if did["type"] == "ascii":
        return raw.rstrip(b"\0").decode("ascii", "replace")
    (v,) = struct.unpack(PACK[did["type"]], raw)
    return v * did["scale"] if "scale" in did else v


@dataclasses.dataclass
class MemoryRead:
    """What a run read of the fault memory: statuses by code (a DTC no 0xFF-mask read lists has
    status 0), snapshots by code -> record number -> {DID name: value}."""

    at_start: dict[int, int] | None = None  # before the clear that starts the timeline
    statuses: dict[int, int] = dataclasses.field(default_factory=dict)
    snapshots: dict[int, dict[int, dict]] = dataclasses.field(default_factory=dict)
    after_clear: dict[int, int] = dataclasses.field(default_factory=dict)
    snapshots_after_clear: dict[int, dict[int, dict]] = dataclasses.field(default_factory=dict)
    error: str | None = None  # the read or the clear failed: what and where
    done: bool = False  # read after the faults, cleared and read again
    seconds: dict[str, float] = dataclasses.field(default_factory=dict)  # each UDS step's time

    def to_json(self) -> dict:
        hexed = lambda m: {f"{c:06X} {dtc_name(c)}": bits(s) for c, s in m.items()} if m is not None else None  # noqa: E731
        return {"at_start": hexed(self.at_start), "after_faults": hexed(self.statuses),
                "snapshots": {f"{c:06X}": r for c, r in self.snapshots.items()},
                "after_clear": hexed(self.after_clear),
                "snapshots_after_clear": {f"{c:06X}": r for c, r in self.snapshots_after_clear.items()},
                "error": self.error, "done": self.done, "seconds": self.seconds}


class Tester:
    """A udsoncan client on `iface` with the ids and snapshot DIDs of dbc/diagnostics.toml."""

    def __init__(self, iface: str, timeout_s: float = 3.0):
        import isotp
        import udsoncan
        from udsoncan.client import Client
        from udsoncan.connections import IsoTPSocketConnection

        class Raw(udsoncan.DidCodec):
            def __init__(self, n):
                self.n = n

            def decode(self, payload):
                return bytes(payload)

            def __len__(self):
                return self.n

        desc = description()
        cfg = dict(udsoncan.configs.default_client_config)
        cfg["data_identifiers"] = {d["id"]: Raw(d.get("length") or struct.calcsize(PACK[d["type"]]))
                                   for d in desc["did"]}
        cfg["request_timeout"] = timeout_s
        addr = isotp.Address(isotp.AddressingMode.Normal_11bits, txid=desc["isotp"]["physical_request"],
                             rxid=desc["isotp"]["physical_response"])
        self.iface = iface
        self.client = Client(IsoTPSocketConnection(iface, addr), config=cfg)

    def __enter__(self):
        self.client.open()
        return self

    def __exit__(self, *exc):
        self.client.close()

    def statuses(self) -> dict[int, int]:
        """0x19 0x02 mask 0xFF: code -> status of every DTC with a bit set."""
        r = self.client.get_dtc_by_status_mask(0xFF)
        return {d.id: d.status.get_byte_as_int() for d in r.service_data.dtcs}

    def snapshots(self, code: int) -> dict[int, dict]:
        """0x19 0x04 record 0xFF: record number -> {DID name: physical value}."""
        r = self.client.get_dtc_snapshot_by_dtc_number(code, record_number=0xFF)
        by_id = {d["id"]: d for d in description()["did"]}
        out: dict[int, dict] = {}
        for d in r.service_data.dtcs:
            for s in d.snapshots:
                did = by_id[s.did]
                out.setdefault(s.record_number, {})[did["name"]] = decode_did(did, s.data)
        return out

    def clear(self):
        self.client.clear_dtc(ALL_DTCS)


def _failure(e: Exception, what: str, iface: str) -> str:
    code = getattr(getattr(e, "response", None), "code", None)
    nrc = f" (negative response {code:#04x})" if code is not None else ""
    return f"UDS {what} on {iface}: {type(e).__name__}: {e}{nrc}"


def clear_at_start(iface: str, read: MemoryRead):
    """The statuses before the timeline, then 0x14: the faults' DTCs are then all a run reads."""
    t0 = time.monotonic()
    try:
        with Tester(iface) as t:
            read.at_start = t.statuses()
            t.clear()
        read.seconds["at_start"] = round(time.monotonic() - t0, 3)
    except Exception as e:  # noqa: BLE001 (any failure of the tester is the expectation's verdict)
        read.error = _failure(e, "0x19/0x14 before the timeline", iface)


def read_then_clear(iface: str, codes: list[int], read: MemoryRead):
    """After the faults: statuses, the snapshots of `codes`; 0x14; statuses and snapshots again."""
    if read.error:
        return
    step = "0x19 0x02"
    t0 = time.monotonic()
    try:
        with Tester(iface) as t:
            read.statuses = t.statuses()
            step = "0x19 0x04"
            read.snapshots = {c: t.snapshots(c) for c in codes}
            step = "0x14 FFFFFF"
            t.clear()
            step = "0x19 0x02 after 0x14"
            read.after_clear = t.statuses()
            step = "0x19 0x04 after 0x14"
            read.snapshots_after_clear = {c: t.snapshots(c) for c in codes}
        read.done = True
        read.seconds["after_faults"] = round(time.monotonic() - t0, 3)
    except Exception as e:  # noqa: BLE001
        read.error = _failure(e, step, iface)


def _value_ok(want, got) -> bool:
    if isinstance(want, dict):
        return (want.get("min") is None or got >= want["min"]) and (want.get("max") is None or got <= want["max"])
    return got == want


def _want(want) -> str:
    if isinstance(want, dict):
        return " and ".join(f"{'>=' if k == 'min' else '<='} {v}" for k, v in want.items() if v is not None)
    return f"== {want}"


def judge(kind: str, p: dict, read: MemoryRead) -> tuple[bool, str, str]:
    """(passed, measured, problem) of a `dtc` or `no_dtc` expectation (scenario.py's params)."""
    if read.error:
        return False, "no read", read.error
    if not read.done:
        return False, "no read", "the fault memory was not read (the run broke off before its end)"
    if kind == "dtc":
        judged = [_judge_one(name, p, read) for name in p["dtc"]]
        if len(judged) == 1:
            return judged[0]
        passed = [j for j in judged if j[0]]
        if passed:
            return True, "; ".join(m for _, m, _ in passed), ""
        return (False, " | ".join(m for _, m, _ in judged),
                "none of " + ", ".join(p["dtc"]) + ": " + " | ".join(f"{n}: {pr}" for n, (_, _, pr) in zip(p["dtc"], judged)))
    return _judge_no_dtc(p, read)


def _judge_one(name: str, p: dict, read: MemoryRead) -> tuple[bool, str, str]:
    """A `dtc` expectation's checks on the DTC `name`."""
    code = dtcs()[name]
    st = read.statuses.get(code, 0)
    measured = [f"{name} {code:06X} status {bits(st)}"]
    problems = [f"{b} not set" for b in p["status_set"] if not st & BIT[b]]
    problems += [f"{b} set" for b in p["status_clear"] if st & BIT[b]]
    for rec_name, checks in p["snapshots"].items():
        rec = read.snapshots.get(code, {}).get(SNAPSHOT_RECORDS[rec_name])
        if rec is None:
            problems.append(f"no {rec_name} snapshot (record {SNAPSHOT_RECORDS[rec_name]:#04x})")
            continue
        measured.append(f"{rec_name} snapshot " + ", ".join(f"{k} {v:g}" if isinstance(v, (int, float)) else f"{k} {v}"
                                                            for k, v in rec.items()))
        for did, want in checks.items():
            if did not in rec:
                problems.append(f"{rec_name} snapshot without {did}")
            elif not _value_ok(want, rec[did]):
                problems.append(f"{rec_name} snapshot {did} = {rec[did]:g}, must be {_want(want)}")
    after = read.after_clear.get(code, 0)
    left = read.snapshots_after_clear.get(code, {})
    measured.append(f"after 0x14 status {bits(after)}" + (f", snapshots {sorted(left)}" if left else ""))
    if after & TEST_RESULT_BITS:
        problems.append(f"after 0x14 FFFFFF status {bits(after)}: not cleared")
    if left:
        problems.append(f"after 0x14 FFFFFF snapshot records {sorted(left)} still stored")
    return not problems, "; ".join(measured), "; ".join(problems)


def _judge_no_dtc(p: dict, read: MemoryRead) -> tuple[bool, str, str]:
    mask = sum(BIT[b] for b in p["status"])
    skip = {dtcs()[n] for n in p["except"]}
    hits = {c: s for c, s in read.statuses.items() if c not in skip and s & mask}
    shown = ", ".join(f"{dtc_name(c)} {bits(s)}" for c, s in read.statuses.items() if s & TEST_RESULT_BITS)
    measured = f"read: {shown or 'no DTC with a test result bit'}"
    problems = [f"{dtc_name(c)} {c:06X} status {bits(s)}" for c, s in hits.items()]
    left = {c: s for c, s in read.after_clear.items() if s & TEST_RESULT_BITS}
    if left:
        problems.append("after 0x14 FFFFFF: " + ", ".join(f"{dtc_name(c)} {bits(s)}" for c, s in left.items()))
    what = " or ".join(p["status"])
    return not problems, measured, (f"a DTC with {what}: " if hits else "") + "; ".join(problems)
