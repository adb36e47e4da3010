"""A pyxcp (0.29) master for XCP on CAN over python-can, built without a config file, and the
slave's description (dbc/calibration.toml) as the tests and tools read it."""

from __future__ import annotations

import re
import socket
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


A2L_TYPES = {"FLOAT32_IEEE": "f32", "UBYTE": "u8", "UWORD": "u16", "ULONG": "u32"}


def a2l_addresses(text: str) -> tuple[dict[str, tuple[int, str]], dict[str, int]]:
    """(measurements name -> (ECU_ADDRESS, type), characteristics name -> address) of an A2L
    as `ecu --a2l` writes it (pyxcp has no A2L reader; this reads the two blocks it needs)."""
    meas = {m.group(1): (int(m.group(3), 16), A2L_TYPES[m.group(2)]) for m in re.finditer(
        r"/begin MEASUREMENT (\w+) \"[^\"]*\"\s+(\w+) .*?ECU_ADDRESS (0x[0-9A-Fa-f]+)", text, re.S)}
    chars = {m.group(1): int(m.group(2), 16) for m in re.finditer(
        r"/begin CHARACTERISTIC (\w+) \"[^\"]*\"\s+VALUE (0x[0-9A-Fa-f]+)", text)}
    return meas, chars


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


# Linux socket options python's socket module may not name.
SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)
SO_RXQ_OVFL = getattr(socket, "SO_RXQ_OVFL", 40)
BIG_RCVBUF = 16 << 20  # ~20,000 CAN frames: a reader stalled for seconds loses nothing


def enlarge_rcvbuf(master) -> None:
    """pyxcp's python-can socket gets a 16 MiB receive buffer (root: SO_RCVBUFFORCE), so a
    response queued behind seconds of DTOs while the VM stalls the reader is not dropped."""
    sock = master.transport.can_interface.can_interface.socket
    sock.setsockopt(socket.SOL_SOCKET, SO_RCVBUFFORCE, BIG_RCVBUF)


class BusReader(threading.Thread):
    """Every frame on `can_id`, from a raw socket of its own with a 16 MiB receive buffer and the
    kernel's drop counter (SO_RXQ_OVFL): what the bus carried, and `kernel_drops` frames this
    reader lost (so a loss of the reader is not blamed on the sender)."""

    def __init__(self, channel: str, can_id: int):
        super().__init__(daemon=True)
        s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
        s.setsockopt(socket.SOL_CAN_RAW, socket.CAN_RAW_FILTER, struct.pack("=II", can_id, 0x7FF))
        s.setsockopt(socket.SOL_SOCKET, SO_RCVBUFFORCE, BIG_RCVBUF)
        s.setsockopt(socket.SOL_SOCKET, SO_RXQ_OVFL, 1)
        s.bind((channel,))
        s.settimeout(0.1)
        self.sock, self.frames, self.kernel_drops = s, [], 0
        self._halt = threading.Event()
        self.start()

    def run(self):
        while not self._halt.is_set():
            try:
                data, anc, _, _ = self.sock.recvmsg(16, socket.CMSG_SPACE(4))
            except socket.timeout:
                continue
            _, dlc, payload = struct.unpack("=IB3x8s", data)
            self.frames.append(payload[:dlc])
            for level, kind, value in anc:
                if level == socket.SOL_SOCKET and kind == SO_RXQ_OVFL:
                    self.kernel_drops = struct.unpack("=I", value[:4])[0]

    def stop(self) -> list[bytes]:
        self._halt.set()
        self.join(2)
        self.sock.close()
        return self.frames
