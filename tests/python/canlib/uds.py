"""Helpers for the UDS tests (udsoncan)."""

from __future__ import annotations

import struct
import time

import udsoncan

from suspension_inject.dtc import PACK, decode_did, description


class ScaledCodec(udsoncan.DidCodec):
    """A number DID of dbc/diagnostics.toml: a raw big-endian integer times its scale (an
    integer without a scale), both ways; decoding is suspension_inject's."""

    def __init__(self, did: dict):
        self.did, self.fmt = did, PACK[did["type"]]

    def encode(self, value):
        return struct.pack(self.fmt, round(value / self.did.get("scale", 1.0)))

    def decode(self, payload: bytes):
        return decode_did(self.did, bytes(payload))

    def __len__(self):
        return struct.calcsize(self.fmt)


def codecs() -> dict:
    """udsoncan's `data_identifiers`: every DID of the description."""
    return {d["id"]: (udsoncan.AsciiCodec(d["length"]) if d["type"] == "ascii" else ScaledCodec(d))
            for d in description()["did"]}


# A probe's timeouts while waiting: a request sent before the ECU's ISO-TP socket is bound is
# never answered, and with the clients' own P2 (1-2 s) every such probe costs that long.
PROBE_TIMEOUT_S = 0.2
PROBE_INTERVAL_S = 0.05


def wait_until_serving(node, make_client, timeout_s: float = 30.0):
    """Waits until the ECU of `node` answers a TesterPresent on a client from `make_client()`
    (its diagnostic thread is up), probing with short timeouts; re-raises the last error if the
    node died or the time ran out."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with make_client() as c:
                c.set_configs({"request_timeout": PROBE_TIMEOUT_S, "p2_timeout": PROBE_TIMEOUT_S})
                c.tester_present()
            return
        except Exception:
            if not node.alive() or time.monotonic() > deadline:
                raise
            time.sleep(PROBE_INTERVAL_S)
