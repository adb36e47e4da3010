"""The project's DBC loaded with cantools, plus the E2E profile its attributes define.

Every E2E parameter is a DBC attribute (the network comment only explains them): the CRC
algorithm from the network attributes E2ECrcPoly / E2ECrcInit / E2ECrcXorOut / E2ECrcRefIn /
E2ECrcRefOut (checked against E2ECrcCheck on b"123456789" at import), and per message the CRC
and counter signals (E2ECrcSignal, E2ECounterSignal) and the receiver tolerances."""

from __future__ import annotations

import dataclasses
import functools
import math
import cantools

from .paths import REPO_ROOT, dbc_path  # noqa: F401  (REPO_ROOT re-exported)

DBC_PATH = dbc_path()

DB = cantools.database.load_file(str(DBC_PATH), strict=True)


class DbcError(RuntimeError):
    """The DBC lacks an E2E attribute or states inconsistent ones."""


def message(name_or_id):
    """A cantools message by name or frame id."""
    if isinstance(name_or_id, int):
        return DB.get_message_by_frame_id(name_or_id)
    return DB.get_message_by_name(name_or_id)


def _attr(msg, name):
    """A message attribute of the DBC, or its BA_DEF_DEF_ default."""
    attrs = msg.dbc.attributes if msg.dbc else {}
    if name in attrs:
        return attrs[name].value
    definitions = DB.dbc.attribute_definitions
    if name not in definitions:
        raise DbcError(f"{DBC_PATH}: no attribute definition {name}")
    return definitions[name].default_value


def _network_attr(name: str) -> int:
    """A network attribute that must be set explicitly (defaults are not used)."""
    attrs = DB.dbc.attributes
    if name not in attrs:
        raise DbcError(f'{DBC_PATH}: network attribute {name} is not set (BA_ "{name}" <value>;)')
    return int(attrs[name].value)


def _reflect(value: int, width: int) -> int:
    return int(f"{value:0{width}b}"[::-1], 2)


@dataclasses.dataclass(frozen=True)
class Crc8:
    """A CRC-8 in the Rocksoft model (as the crc crate's `Algorithm`)."""

    poly: int
    init: int
    xorout: int
    refin: bool
    refout: bool
    check: int

    def __call__(self, data: bytes) -> int:
        crc = self.init
        for b in data:
            crc ^= _reflect(b, 8) if self.refin else b
            for _ in range(8):
                crc = ((crc << 1) ^ self.poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        if self.refout:
            crc = _reflect(crc, 8)
        return crc ^ self.xorout


CRC8 = Crc8(
    poly=_network_attr("E2ECrcPoly"),
    init=_network_attr("E2ECrcInit"),
    xorout=_network_attr("E2ECrcXorOut"),
    refin=_network_attr("E2ECrcRefIn") == 1,
    refout=_network_attr("E2ECrcRefOut") == 1,
    check=_network_attr("E2ECrcCheck"),
)
if CRC8(b"123456789") != CRC8.check:
    raise DbcError(f"{DBC_PATH}: E2ECrcCheck {CRC8.check:#04x} is not the CRC of b'123456789' "
                   f"({CRC8(b'123456789'):#04x}) with the E2ECrc* parameters")
CRC_POLY, CRC_INIT, CRC_XOROUT = CRC8.poly, CRC8.init, CRC8.xorout


def bit_range(sig) -> tuple[int, int]:
    """Raw integers the signal's bits can hold."""
    if sig.is_signed:
        return -(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1
    return 0, (1 << sig.length) - 1


@functools.cache  # the DBC is loaded once; its signals are the keys
def raw_range(sig) -> tuple[int, int]:
    """Raw range allowed by the DBC's physical [min|max], clipped to the bits: the rule of
    can-protocol's build.rs (`raw_range`), so both receivers reject the same raw values."""
    bmin, bmax = bit_range(sig)
    pmin, pmax = sig.minimum or 0.0, sig.maximum or 0.0
    if pmin == 0.0 and pmax == 0.0:
        return bmin, bmax
    a, b = (pmin - sig.offset) / sig.scale, (pmax - sig.offset) / sig.scale
    lo, hi = min(a, b), max(a, b)
    return max(math.ceil(lo - 1e-6), bmin), min(math.floor(hi + 1e-6), bmax)


def _e2e_signal(msg, attr: str):
    """The signal a message attribute names (None if empty), checked as build.rs does."""
    name = _attr(msg, attr)
    if not name:
        return None
    try:
        sig = msg.get_signal_by_name(name)
    except KeyError:
        raise DbcError(f"{msg.name}: {attr} names {name!r}, which is not a signal of it") from None
    if sig.is_signed or sig.byte_order != "little_endian":
        raise DbcError(f"{msg.name}: {attr} signal {name} must be unsigned Intel")
    return sig


@dataclasses.dataclass(frozen=True)
class E2E:
    """Per-message E2E parameters read from the DBC attributes."""

    name: str
    frame_id: int
    dlc: int
    data_id: int
    cycle_ms: int
    timeout_ms: int
    max_delta_counter: int
    max_counter_errors: int
    ok_frames_to_recover: int
    crc_signal: str | None
    counter_signal: str | None
    crc_byte: int | None
    counter_bits: int
    counter_start: int  # the counter's first bit (unsigned Intel, checked); 0 without one

    @property
    def protected(self) -> bool:
        return self.data_id > 0

    @property
    def has_counter(self) -> bool:
        return self.counter_signal is not None

    @property
    def counter_mask(self) -> int:
        """Mask of the counter's bits (it wraps at mask + 1); 0 without a counter."""
        return (1 << self.counter_bits) - 1

    def crc(self, data: bytes) -> int:
        """CRC over [data id lo, data id hi] and every payload byte except the CRC's own."""
        data = bytes(data[: self.dlc])
        rest = data[: self.crc_byte] + data[self.crc_byte + 1 :]
        return CRC8(bytes([self.data_id & 0xFF, self.data_id >> 8]) + rest)

    def counter(self, data: bytes):
        """The alive counter of a frame, None if it has none: its bits read directly (an
        unsigned Intel signal, checked by e2e_spec), as cantools would decode them."""
        if not self.has_counter:
            return None
        return int.from_bytes(bytes(data[: self.dlc]), "little") >> self.counter_start & self.counter_mask

    def encode(self, signals: dict, counter: int) -> bytes:
        """Encode physical signals with cantools, set the alive counter, then the CRC."""
        msg = message(self.name)
        values = dict(signals)
        if self.has_counter:
            values[self.counter_signal] = counter & self.counter_mask
        if self.protected:
            values.setdefault(self.crc_signal, 0)
        data = bytearray(msg.encode(values, scaling=True, strict=True))
        if self.protected:
            data[self.crc_byte] = self.crc(data)
        return bytes(data)

    def crc_ok(self, data: bytes) -> bool:
        return not self.protected or (len(data) == self.dlc and data[self.crc_byte] == self.crc(data))


@functools.cache  # the captures' judges ask per frame; the DBC does not change
def e2e_spec(name_or_id) -> E2E:
    """The E2E parameters of a message (by name or frame id), checked as build.rs checks them."""
    msg = message(name_or_id)
    data_id = int(_attr(msg, "E2EDataId"))
    crc = _e2e_signal(msg, "E2ECrcSignal")
    counter = _e2e_signal(msg, "E2ECounterSignal")
    if (data_id != 0) != (crc is not None):
        raise DbcError(f"{msg.name}: E2EDataId {data_id} but E2ECrcSignal {crc.name if crc else None!r}")
    if crc is not None and (crc.length != 8 or crc.start % 8 != 0):
        raise DbcError(f"{msg.name}: E2ECrcSignal {crc.name} must be 8 bits on a byte boundary")
    if crc is not None and counter is None:
        raise DbcError(f"{msg.name}: E2EDataId set but no E2ECounterSignal")
    if counter is not None and not 1 <= counter.length <= 8:
        raise DbcError(f"{msg.name}: E2ECounterSignal {counter.name} must be 1..8 bits")
    return E2E(
        name=msg.name,
        frame_id=msg.frame_id,
        dlc=msg.length,
        data_id=data_id,
        cycle_ms=int(_attr(msg, "GenMsgCycleTime")),
        timeout_ms=int(_attr(msg, "E2ETimeoutMs")),
        max_delta_counter=int(_attr(msg, "E2EMaxDeltaCounter")),
        max_counter_errors=int(_attr(msg, "E2EMaxCounterErrors")),
        ok_frames_to_recover=int(_attr(msg, "E2EOkFramesToRecover")),
        crc_signal=crc.name if crc else None,
        counter_signal=counter.name if counter else None,
        crc_byte=crc.start // 8 if crc else None,
        counter_bits=counter.length if counter else 0,
        counter_start=counter.start if counter else 0,
    )
