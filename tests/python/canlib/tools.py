"""Paths of the project's binaries."""

from __future__ import annotations

import os
from pathlib import Path

from .dbc import REPO_ROOT


def binary(name: str) -> Path | None:
    """target/release/<name>, else target/debug/<name>, else None (CARGO_TARGET_DIR honoured)."""
    target = Path(os.environ.get("CARGO_TARGET_DIR", REPO_ROOT / "target"))
    for profile in ("release", "debug"):
        p = target / profile / name
        if p.is_file() and os.access(p, os.X_OK):
            return p
    return None
