"""Fixtures shared by the host tests."""

from __future__ import annotations

import pytest

from suspension_inject.paths import binary


@pytest.fixture(scope="module")
def canproto():
    """The built `canproto` binary (the Rust decoder and encoder the cross-checks compare with)."""
    exe = binary("canproto")
    if exe is None:
        pytest.fail("canproto binary not built: cargo build --release -p can-tools --bin canproto")
    return exe
