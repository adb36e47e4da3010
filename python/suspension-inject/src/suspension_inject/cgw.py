"""can-gw rules over rtnetlink, from Python (what `cangw` of can-utils does, without a process
start per switch: adding or removing a rule takes well under a millisecond, so a fault can be
switched between two 1 ms frames). Layouts are those of <linux/can/gw.h>.
"""

from __future__ import annotations

import os
import socket
import struct

AF_CAN = 29
RTM_NEWROUTE, RTM_DELROUTE = 24, 25
NLM_F_REQUEST, NLM_F_ACK = 0x1, 0x4
NLMSG_ERROR = 2
CGW_TYPE_CAN_CAN = 1
CGW_FLAGS_CAN_ECHO = 0x01
CGW_MOD_AND, CGW_MOD_OR, CGW_MOD_XOR, CGW_MOD_SET = 1, 2, 3, 4
CGW_CS_CRC8 = 6
CGW_SRC_IF, CGW_DST_IF, CGW_FILTER = 9, 10, 11
CGW_MOD_UID = 14
CGW_MOD_ID, CGW_MOD_DLC, CGW_MOD_DATA = 1, 2, 4


def _attr(kind: int, payload: bytes) -> bytes:
    a = struct.pack("=HH", 4 + len(payload), kind) + payload
    return a + b"\0" * ((4 - len(a) % 4) % 4)


def frame_mod(frame_id: int = 0, dlc: int = 0, data: bytes = b"", what: int = CGW_MOD_DATA) -> bytes:
    """struct cgw_frame_mod { struct can_frame cf; __u8 modtype; } (packed)."""
    return struct.pack("=IB3x8sB", frame_id, dlc, bytes(data).ljust(8, b"\0"), what)


def crc8_table(poly: int) -> bytes:
    tab = bytearray(256)
    for i in range(256):
        c = i
        for _ in range(8):
            c = ((c << 1) ^ poly) & 0xFF if c & 0x80 else (c << 1) & 0xFF
        tab[i] = c
    return bytes(tab)


def csum_crc8(from_idx: int, to_idx: int, result_idx: int, init: int, final_xor: int, poly: int) -> bytes:
    """struct cgw_csum_crc8 (profile none): crc = tab[crc ^ data[i]] for i in from..to."""
    return struct.pack("=bbbBB256sB20s", from_idx, to_idx, result_idx, init, final_xor, crc8_table(poly), 0, b"")


class Rule:
    def __init__(self, src: str, dst: str, frame_id: int | None, mods: list[tuple[int, bytes]] = (),
                 crc8: bytes | None = None, echo: bool = True, uid: int = 0):
        """A rule; with a uid, adding a rule of the same uid, interfaces and filter replaces the
        modifications of the existing rule in place, atomically for the frames (no gap, no double)."""
        self.src, self.dst, self.id = src, dst, frame_id
        body = struct.pack("=BBH", AF_CAN, CGW_TYPE_CAN_CAN, CGW_FLAGS_CAN_ECHO if echo else 0)
        for kind, payload in mods:
            body += _attr(kind, payload)
        if crc8 is not None:
            body += _attr(CGW_CS_CRC8, crc8)
        if uid:
            body += _attr(CGW_MOD_UID, struct.pack("=I", uid))
        body += _attr(CGW_SRC_IF, struct.pack("=I", socket.if_nametoindex(src)))
        body += _attr(CGW_DST_IF, struct.pack("=I", socket.if_nametoindex(dst)))
        if frame_id is not None:
            body += _attr(CGW_FILTER, struct.pack("=II", frame_id, 0x7FF))
        else:
            body += _attr(CGW_FILTER, struct.pack("=II", 0, 0))
        self.body = body


class Netlink:
    def __init__(self):
        self.sock = socket.socket(socket.AF_NETLINK, socket.SOCK_RAW, socket.NETLINK_ROUTE)
        self.sock.bind((0, 0))
        self.seq = 0

    def _request(self, kind: int, body: bytes):
        self.seq += 1
        msg = struct.pack("=IHHII", 16 + len(body), kind, NLM_F_REQUEST | NLM_F_ACK, self.seq, 0) + body
        self.sock.send(msg)
        while True:
            reply = self.sock.recv(65536)
            _ln, rtype, _fl, seq, _pid = struct.unpack("=IHHII", reply[:16])
            if seq != self.seq:
                continue
            if rtype == NLMSG_ERROR:
                err = struct.unpack("=i", reply[16:20])[0]
                if err != 0:
                    raise OSError(-err, f"can-gw netlink: {os.strerror(-err)}")
            return

    def add(self, rule: Rule):
        self._request(RTM_NEWROUTE, rule.body)

    def delete(self, rule: Rule):
        self._request(RTM_DELROUTE, rule.body)

    def flush(self):
        """Remove every can-gw rule (an RTM_DELROUTE with ifindex 0 on both sides)."""
        body = struct.pack("=BBH", AF_CAN, CGW_TYPE_CAN_CAN, 0)
        body += _attr(CGW_SRC_IF, struct.pack("=I", 0)) + _attr(CGW_DST_IF, struct.pack("=I", 0))
        self._request(RTM_DELROUTE, body)
