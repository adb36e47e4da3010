"""Where the test tier keeps its files (the library is the suspension_inject package)."""

from __future__ import annotations

import contextlib
import shutil
import tempfile
from pathlib import Path

from suspension_inject.paths import REPO_ROOT

ARTIFACTS = REPO_ROOT / "tests" / "artifacts"
TOOLS = REPO_ROOT / "tests" / "python" / "tools"


@contextlib.contextmanager
def artifact_dir_with_state(root: Path, name: str):
    """A fresh artifact folder root/name whose `state` links to a local temporary directory
    (tmpfs in the VM: an fsync on the VM's 9p artifact share is a round trip through qemu that
    stalls the guest); the local directory is removed afterwards."""
    d = Path(root) / name
    shutil.rmtree(d, ignore_errors=True)
    d.mkdir(parents=True)
    local = Path(tempfile.mkdtemp(prefix="ecu-state-"))
    (d / "state").symlink_to(local)
    try:
        yield d
    finally:
        shutil.rmtree(local, ignore_errors=True)
