"""The splice's layout (suspension_inject.splice.Layout): derived from the DBC in the parent and
passed as JSON, so the splice process never imports cantools. Its encoding, decoding and masks
must be cantools' own, for every signal of every message the splice can carry."""

from __future__ import annotations

import random

import pytest

from suspension_inject.dbc import DB, e2e_spec
from suspension_inject.splice import Layout

MESSAGES = [m for m in DB.messages if m.length <= 8]


@pytest.mark.parametrize("msg", MESSAGES, ids=[m.name for m in MESSAGES])
def test_layout_encodes_decodes_and_masks_as_cantools_does(msg):
    layout = Layout.from_json(Layout.from_dbc(msg.frame_id).to_json())
    rng = random.Random(msg.frame_id)
    zeros = {s.name: 0 for s in msg.signals}
    for sig in msg.signals:
        lo, hi = (-(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1) if sig.is_signed else (0, (1 << sig.length) - 1)
        ones = -1 if sig.is_signed else hi
        mask = bytes(a ^ b for a, b in zip(msg.encode({**zeros, sig.name: ones}, scaling=False, strict=False),
                                           msg.encode(zeros, scaling=False, strict=False)))
        assert layout.mask(sig.name) == mask, sig.name
        for raw in {lo, hi, 0, 1, *(rng.randint(lo, hi) for _ in range(20))}:
            data = layout.encode_raw(sig.name, raw)
            assert data == msg.encode({**zeros, sig.name: raw}, scaling=False, strict=False), (sig.name, raw)
            assert layout.decode_raw(sig.name, data) == raw, (sig.name, raw)


def test_layout_carries_the_e2e_parameters_of_the_dbc():
    spec = e2e_spec("SprungSensors")
    layout = Layout.from_dbc(spec.frame_id)
    assert (layout.dlc, layout.data_id, layout.crc_byte, layout.counter_signal, layout.counter_bits,
            layout.max_delta_counter) == (spec.dlc, spec.data_id, spec.crc_byte, spec.counter_signal,
                                          spec.counter_bits, spec.max_delta_counter)


def test_crc_prefix_continues_to_the_dbc_crc():
    """can-gw starts from the register after the data id and runs over the other bytes: the
    result must be the DBC's E2E CRC of the frame."""
    spec = e2e_spec("SprungSensors")
    layout = Layout.from_dbc(spec.frame_id)
    rng = random.Random(1)
    for _ in range(50):
        data = bytearray(rng.randbytes(spec.dlc))
        crc = layout.crc_prefix
        for b in data[1:]:
            crc ^= b
            for _ in range(8):
                crc = ((crc << 1) ^ layout.crc_poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        assert crc ^ layout.crc_xorout == spec.crc(bytes(data))


def test_unknown_signal_is_an_error_naming_it():
    layout = Layout.from_dbc(e2e_spec("SprungSensors").frame_id)
    with pytest.raises(ValueError, match="NoSuchSignal"):
        layout.mask("NoSuchSignal")
