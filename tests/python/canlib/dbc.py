"""The project's DBC loaded with cantools, plus the E2E profile described in its top comment."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import cantools

REPO_ROOT = Path(__file__).resolve().parents[3]
DBC_PATH = REPO_ROOT / "dbc" / "suspension.dbc"

DB = cantools.database.load_file(str(DBC_PATH), strict=True)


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
    definition = DB.dbc.attribute_definitions[name]
    return definition.default_value


def _network_comment() -> str:
    """The DBC's network comment (`CM_ "...";` without an object); cantools drops it."""
    m = re.search(r'^CM_\s+"((?:[^"\\]|\\.)*)"\s*;', DBC_PATH.read_text(encoding="latin-1"), re.M)
    return m.group(1) if m else ""


def _crc_parameters():
    """CRC polynomial / init / xorout as stated in the DBC's network comment."""
    comment = _network_comment()
    poly = re.search(r"poly 0x([0-9A-Fa-f]+)", comment)
    init = re.search(r"init 0x([0-9A-Fa-f]+)", comment)
    xorout = re.search(r"xorout 0x([0-9A-Fa-f]+)", comment)
    if not (poly and init and xorout):
        raise RuntimeError(f"{DBC_PATH}: network comment does not state the CRC parameters")
    return int(poly.group(1), 16), int(init.group(1), 16), int(xorout.group(1), 16)


CRC_POLY, CRC_INIT, CRC_XOROUT = _crc_parameters()


def crc8_j1850(data: bytes) -> int:
    """CRC-8 (poly/init/xorout from the DBC comment: SAE-J1850, check 0x4B on b"123456789")."""
    crc = CRC_INIT
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = ((crc << 1) ^ CRC_POLY) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ CRC_XOROUT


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

    @property
    def protected(self) -> bool:
        return self.data_id > 0

    def crc(self, data: bytes) -> int:
        """CRC over [data id lo, data id hi, bytes 1..DLC-1]."""
        return crc8_j1850(bytes([self.data_id & 0xFF, self.data_id >> 8]) + bytes(data[1 : self.dlc]))

    @property
    def has_counter(self) -> bool:
        return any(s.name == "AliveCounter" for s in message(self.name).signals)

    def counter(self, data: bytes):
        """The alive counter of a frame (decoded through the DBC), None if it has none."""
        if not self.has_counter:
            return None
        return message(self.name).decode(data, decode_choices=False)["AliveCounter"]

    def encode(self, signals: dict, counter: int) -> bytes:
        """Encode physical signals with cantools, set the alive counter, then the CRC."""
        msg = message(self.name)
        values = dict(signals)
        if self.has_counter:
            values["AliveCounter"] = counter & 0x0F
        if self.protected:
            values.setdefault("Crc", 0)
        data = bytearray(msg.encode(values, scaling=True, strict=True))
        if self.protected:
            data[0] = self.crc(data)
        return bytes(data)

    def crc_ok(self, data: bytes) -> bool:
        return not self.protected or (len(data) == self.dlc and data[0] == self.crc(data))


def e2e_spec(name_or_id) -> E2E:
    msg = message(name_or_id)
    return E2E(
        name=msg.name,
        frame_id=msg.frame_id,
        dlc=msg.length,
        data_id=int(_attr(msg, "E2EDataId")),
        cycle_ms=int(_attr(msg, "GenMsgCycleTime")),
        timeout_ms=int(_attr(msg, "E2ETimeoutMs")),
        max_delta_counter=int(_attr(msg, "E2EMaxDeltaCounter")),
    )
