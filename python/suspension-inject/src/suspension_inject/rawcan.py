"""Thin raw SocketCAN helpers (the stdlib socket module), for the hot paths where python-can's
per-message objects cost too much inside the emulated VM (forwarders, floods, timing)."""

from __future__ import annotations

import socket
import struct

CAN_FRAME = struct.Struct("=IB3x8s")  # struct can_frame
SO_TIMESTAMPNS = 35

# Error frames: <linux/can.h>, <linux/can/error.h> (the Rust side: can_protocol::bus_error::linux)
CAN_ERR_FLAG = 0x2000_0000
CAN_ERR_MASK = 0x1FFF_FFFF
CAN_ERR_CRTL = 0x0004
CAN_ERR_BUSOFF = 0x0040
CAN_ERR_RESTARTED = 0x0100
CAN_ERR_CNT = 0x0200
CAN_ERR_CRTL_TX_PASSIVE = 0x20
CAN_ERR_CRTL_ACTIVE = 0x40
CAN_RAW_ERR_FILTER = getattr(socket, "CAN_RAW_ERR_FILTER", 2)


def set_error_mask(s: socket.socket, mask: int) -> None:
    """Receive the error frames of the classes in `mask` (CAN_RAW_ERR_FILTER)."""
    s.setsockopt(socket.SOL_CAN_RAW, CAN_RAW_ERR_FILTER, struct.pack("=I", mask))


def open_raw(iface: str, filters=None, timestamps=False, recv_own=False) -> socket.socket:
    s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    if filters is not None:
        s.setsockopt(socket.SOL_CAN_RAW, socket.CAN_RAW_FILTER,
                     b"".join(struct.pack("=II", fid, mask) for fid, mask in filters))
    if recv_own:
        s.setsockopt(socket.SOL_CAN_RAW, socket.CAN_RAW_RECV_OWN_MSGS, 1)
    if timestamps:
        s.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
    s.bind((iface,))
    return s


def pack(frame_id: int, data: bytes) -> bytes:
    return CAN_FRAME.pack(frame_id, len(data), bytes(data).ljust(8, b"\0"))


def unpack(raw: bytes):
    fid, dlc, data = CAN_FRAME.unpack(raw)
    return fid & socket.CAN_EFF_MASK, data[:dlc]


def recv_ts(s: socket.socket):
    """(id, data, kernel receive time in s) from a socket opened with timestamps=True."""
    raw, anc, _flags, _addr = s.recvmsg(16, 64)
    t = None
    for level, kind, payload in anc:
        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
            sec, nsec = struct.unpack("=qq", payload[:16])
            t = sec + nsec * 1e-9
    fid, data = unpack(raw)
    return fid, data, t
