"""A pyxcp (0.29) master for XCP on CAN over python-can, built without a config file, and the
slave's description (dbc/calibration.toml) as the tests and tools read it."""

from __future__ import annotations

import struct
import threading
import tomllib

from pyxcp.config import General, PyXCP, Transport
from pyxcp.master import Master
from pyxcp.transport import FrameAcquisitionPolicy, FrameCategory
from traitlets.config import Config

from suspension_inject.dbc import REPO_ROOT

DESC = tomllib.loads((REPO_ROOT / "dbc" / "calibration.toml").read_text())
SIZE = {"f32": 4, "u8": 1, "u16": 2, "u32": 4}
FMT = {"f32": "<f", "u8": "<B", "u16": "<H", "u32": "<I"}


def measurements() -> dict[str, tuple[int, str]]:
    """name -> (address, type): packed from measurement_base in file order, each aligned to its
    size (the rule dbc/calibration.toml states)."""
    a, out = DESC["memory"]["measurement_base"], {}
    for m in DESC["measurement"]:
        s = SIZE[m["type"]]
        a = (a + s - 1) // s * s
        out[m["name"]] = (a, m["type"])
        a += s
    return out


def characteristics() -> dict[str, int]:
    """name -> address (f32 each, from calibration_base in file order)."""
    base = DESC["memory"]["calibration_base"]
    return {c["name"]: base + 4 * i for i, c in enumerate(DESC["characteristic"])}


class DtoCollector(FrameAcquisitionPolicy):
    """Keeps every DAQ packet (PID first) with pyxcp's receive time [ns]."""

    def __init__(self):
        super().__init__(filtered_out=None)
        self.lock = threading.Lock()
        self.dtos: list[tuple[int, bytes]] = []

    def feed(self, category, counter, timestamp, payload):
        if category == FrameCategory.DAQ:
            with self.lock:
                self.dtos.append((timestamp, bytes(payload)))

    def finalize(self):
        pass

    def take(self) -> list[tuple[int, bytes]]:
        with self.lock:
            out, self.dtos = self.dtos, []
        return out


def make_master(channel: str, policy=None, timeout: float = 0.5, interface: str = "socketcan") -> Master:
    """A master on `channel` with the ids of dbc/calibration.toml; pyxcp's error handler off, so
    a negative response raises XcpResponseError at once (no retries, no SYNCH)."""
    c = Config()
    c.Transport.layer = "CAN"
    c.Transport.timeout = timeout
    c.Transport.Can.interface = interface
    c.Transport.Can.channel = channel
    c.Transport.Can.can_id_master = DESC["xcp"]["master_id"]
    c.Transport.Can.can_id_slave = DESC["xcp"]["slave_id"]
    c.Transport.Can.max_dlc_required = False
    c.General.disable_error_handling = True
    c.General.connect_retries = 0
    c.General.diagnostics_on_failure = False
    app = PyXCP(config=c)
    app.general = General(config=c, parent=app)
    app.transport = Transport(config=c, parent=app)
    return Master("can", config=app, policy=policy)


def f32(b: bytes) -> float:
    return struct.unpack("<f", bytes(b[:4]))[0]
