#!/usr/bin/env python3
"""A small diagnostic tester for the suspension ECU, on udsoncan over the kernel's ISO-TP
socket. Ids and data identifiers come from dbc/diagnostics.toml.

    diag.py [--can vcan0] ident              # software version, revision, file checksums
    diag.py [--can vcan0] read NAME|0xID...  # DIDs by name or id, e.g. read ecu_mode d1_hat
    diag.py [--can vcan0] live               # every live-data DID readable in the session
    diag.py [--can vcan0] --extended read reaction_p99
    diag.py [--can vcan0] dtc [--clear]      # every DTC with its status bits; --clear: 0x14 first
    diag.py --key-file KEY write cal_k1 30   # a calibration value (0x27 unlock, then 0x2E)
    diag.py --key-file KEY self-test         # the actuator self-test (SAFE, plant stationary)
    diag.py reset                            # 0x11 hardReset (in INIT or SAFE)

--key-file: the ECU's 0x27 secret (ecu --security-key); the key is HMAC-SHA256(secret, seed)
truncated to the level's key_length, as dbc/diagnostics.toml documents. It implies the
extended session.

Needs udsoncan and can-isotp (tests/python/requirements.txt) and the can-isotp kernel module.
Exit status 1 on a negative response, naming its code."""

from __future__ import annotations

import argparse
import hashlib
import hmac
import struct
import sys
import tomllib
from pathlib import Path

# python-can (which can-isotp imports) imports asammdf, pandas and numpy for its MF4 logger
# whenever they are installed, which makes each start of this tool slow in the emulated VM. It
# writes no MF4 file; marking asammdf absent makes python-can skip it.
sys.modules.setdefault("asammdf", None)

import isotp  # noqa: E402
import udsoncan  # noqa: E402
from udsoncan.client import Client  # noqa: E402
from udsoncan.connections import IsoTPSocketConnection  # noqa: E402
from udsoncan.exceptions import NegativeResponseException  # noqa: E402

DESC = tomllib.loads((Path(__file__).resolve().parents[3] / "dbc" / "diagnostics.toml").read_text())
BY_NAME = {d["name"]: d for d in DESC["did"]}
PACK = {"u8": ">B", "u16": ">H", "u32": ">I", "i16": ">h", "i32": ">i"}
IDENT = ("software_version", "git_revision", "dbc_crc32", "diagnostics_crc32", "config_crc32")


class Number(udsoncan.DidCodec):
    def __init__(self, did):
        self.did = did

    def decode(self, payload):
        (raw,) = struct.unpack(PACK[self.did["type"]], payload)
        return raw * self.did.get("scale", 1.0)

    def encode(self, value):
        return struct.pack(PACK[self.did["type"]], round(float(value) / self.did.get("scale", 1.0)))

    def __len__(self):
        return struct.calcsize(PACK[self.did["type"]])


def show(did: dict, value) -> str:
    if did["type"] == "ascii":
        return value.rstrip("\0")
    if did["name"].endswith("crc32"):
        return f"{int(value):#010x}"
    return f"{value:g} {did.get('unit', '')}".rstrip()


BITS = ("testFailed", "testFailedThisOperationCycle", "pending", "confirmed",
        "testNotCompletedSinceLastClear", "testFailedSinceLastClear", "testNotCompletedThisOperationCycle",
        "warningIndicator")


def client(can: str) -> Client:
    addr = isotp.Address(isotp.AddressingMode.Normal_11bits, txid=DESC["isotp"]["physical_request"],
                         rxid=DESC["isotp"]["physical_response"])
    return Client(IsoTPSocketConnection(can, addr), request_timeout=2)


def dtc(a) -> int:
    names = {d["code"]: d for d in DESC["dtc"]}
    try:
        with client(a.can) as c:
            if a.clear:
                c.clear_dtc(0xFFFFFF)
            dtcs = c.get_supported_dtc().service_data.dtcs
    except NegativeResponseException as e:
        print(f"diag: negative response {e.response.code:#04x} ({e.response.code_name})", file=sys.stderr)
        return 1
    for d in dtcs:
        st = d.status.get_byte_as_int()
        bits = ", ".join(b for k, b in enumerate(BITS) if st >> k & 1)
        print(f"{d.id:06X} {names.get(d.id, {}).get('name', '?'):<22} status {st:#04x} {bits}")
    return 0


LEVEL = next(lv for lv in DESC["security_level"] if lv["name"] == "calibration")
STATUS = ("never run", "running", "passed", "failed", "aborted")


def act(a, cfg: dict) -> int:
    """write / reset / self-test."""
    if a.key_file:
        secret = Path(a.key_file).read_bytes().strip()
        cfg["security_algo"] = lambda level, seed, params: hmac.new(params, bytes(seed), hashlib.sha256).digest()[
            : LEVEL["key_length"]]
        cfg["security_algo_params"] = secret
    elif a.cmd != "reset":
        print("diag: needs --key-file (security access)", file=sys.stderr)
        return 2
    addr = isotp.Address(isotp.AddressingMode.Normal_11bits, txid=DESC["isotp"]["physical_request"],
                         rxid=DESC["isotp"]["physical_response"])
    with Client(IsoTPSocketConnection(a.can, addr), config=cfg, request_timeout=8) as c:
        if a.key_file:
            c.change_session(3)
            c.unlock_security_access(LEVEL["level"])
        if a.cmd == "reset":
            c.ecu_reset(udsoncan.services.ECUReset.ResetType.hardReset)
            print("reset: the ECU re-initialises (INIT)")
        elif a.cmd == "write":
            d = BY_NAME[a.did]
            c.write_data_by_identifier(d["id"], a.value)
            v = c.read_data_by_identifier([d["id"]]).service_data.values[d["id"]]
            print(f"{d['id']:#06x} {d['name']:<20} {show(d, v)}")
        else:
            rid = next(r["id"] for r in DESC["routine"] if r["name"] == "actuator_self_test")
            c.start_routine(rid)
            rec = c.get_routine_result(rid).service_data.routine_status_record
            ratio, step = struct.unpack(">H", rec[1:3])[0] / 1000, struct.unpack(">h", rec[3:5])[0] / 1000
            print(f"self-test {STATUS[rec[0]] if rec[0] < len(STATUS) else rec[0]}: gain ratio {ratio:.3f}, "
                  f"acceleration step {step:.3f} m/s^2")
            return 0 if rec[0] == 2 else 1
    return 0


def main(argv: list[str] | None = None) -> int:
    """The command line `argv` (default sys.argv[1:]); the exit status."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--can", default="vcan0")
    ap.add_argument("--extended", action="store_true", help="switch to the extended session first")
    sub = ap.add_subparsers(dest="cmd", required=True)
    sub.add_parser("ident")
    sub.add_parser("live")
    rd = sub.add_parser("read")
    rd.add_argument("dids", nargs="+")
    dt = sub.add_parser("dtc")
    dt.add_argument("--clear", action="store_true")
    wr = sub.add_parser("write")
    wr.add_argument("did", choices=[d["name"] for d in DESC["did"] if "write" in d])
    wr.add_argument("value", type=float)
    sub.add_parser("reset")
    sub.add_parser("self-test")
    ap.add_argument("--key-file", help="the ECU's security key file (0x27)")
    a = ap.parse_args(argv)
    if a.cmd == "dtc":
        return dtc(a)
    if a.cmd in ("write", "reset", "self-test"):
        cfg = dict(udsoncan.configs.default_client_config)
        cfg["use_server_timing"] = False  # P2 of 50 ms is tight for a multi-frame seed off a car
        cfg["data_identifiers"] = {d["id"]: udsoncan.AsciiCodec(d["length"]) if d["type"] == "ascii" else Number(d)
                                   for d in DESC["did"]}
        try:
            return act(a, cfg)
        except NegativeResponseException as e:
            print(f"diag: negative response {e.response.code:#04x} ({e.response.code_name})", file=sys.stderr)
            return 1
    if a.cmd == "ident":
        dids = [BY_NAME[n] for n in IDENT]
    elif a.cmd == "live":
        session = "extended" if a.extended else "default"
        dids = [d for d in DESC["did"] if d["id"] < 0xF000 and session in d["sessions"]]
    else:
        dids = []
        for x in a.dids:
            d = BY_NAME.get(x) or next((d for d in DESC["did"] if x.lower().startswith("0x") and d["id"] == int(x, 16)), None)
            if d is None:
                ap.error(f"unknown DID {x!r} (known: {', '.join(BY_NAME)})")
            dids.append(d)
    cfg = dict(udsoncan.configs.default_client_config)
    cfg["data_identifiers"] = {d["id"]: udsoncan.AsciiCodec(d["length"]) if d["type"] == "ascii" else Number(d)
                               for d in DESC["did"]}
    addr = isotp.Address(isotp.AddressingMode.Normal_11bits, txid=DESC["isotp"]["physical_request"],
                         rxid=DESC["isotp"]["physical_response"])
    try:
        with Client(IsoTPSocketConnection(a.can, addr), config=cfg, request_timeout=2) as c:
            if a.extended:
                c.change_session(3)
            values = c.read_data_by_identifier([d["id"] for d in dids]).service_data.values
    except NegativeResponseException as e:
        print(f"diag: negative response {e.response.code:#04x} ({e.response.code_name})", file=sys.stderr)
        return 1
    for d in dids:
        print(f"{d['id']:#06x} {d['name']:<20} {show(d, values[d['id']])}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
