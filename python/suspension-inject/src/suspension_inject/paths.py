"""Where the DBC, the repository and the project's binaries are.

The DBC: $SUSPENSION_INJECT_DBC (the CLI's --dbc sets it), else dbc/suspension.dbc of the
repository this package or the working directory is in, else the copy shipped in the package
(data/suspension.dbc, a symlink to dbc/suspension.dbc in the source tree; a wheel holds its
content). The diagnostic description: dbc/diagnostics.toml of that repository, else the
packaged copy (data/diagnostics.toml, likewise). Binaries: $SUSPENSION_INJECT_BIN_DIR
(--bin-dir), else the repository's target/{release,debug} ($CARGO_TARGET_DIR honoured), else
PATH."""

from __future__ import annotations

import os
import shutil
from pathlib import Path


def _is_repo(p: Path) -> bool:
    return (p / "dbc" / "suspension.dbc").is_file() and (p / "Cargo.toml").is_file()


def find_repo() -> Path | None:
    """The project checkout: $SUSPENSION_INJECT_REPO, else the first directory above this file
    or the working directory that holds dbc/suspension.dbc and Cargo.toml."""
    env = os.environ.get("SUSPENSION_INJECT_REPO")
    if env:
        return Path(env).resolve()
    for start in (Path(__file__).resolve().parent, Path.cwd().resolve()):
        for p in (start, *start.parents):
            if _is_repo(p):
                return p
    return None


REPO_ROOT = find_repo()
PACKAGED_DBC = Path(__file__).resolve().parent / "data" / "suspension.dbc"
PACKAGED_DIAGNOSTICS = Path(__file__).resolve().parent / "data" / "diagnostics.toml"


def dbc_path() -> Path:
    env = os.environ.get("SUSPENSION_INJECT_DBC")
    if env:
        return Path(env)
    if REPO_ROOT is not None:
        return REPO_ROOT / "dbc" / "suspension.dbc"
    return PACKAGED_DBC


def diagnostics_path() -> Path:
    if REPO_ROOT is not None:
        return REPO_ROOT / "dbc" / "diagnostics.toml"
    return PACKAGED_DIAGNOSTICS


def binary(name: str) -> Path | None:
    """An executable of the project: $SUSPENSION_INJECT_BIN_DIR/<name>, else
    target/release/<name>, else target/debug/<name> of the repository, else on PATH; None if
    none is found."""
    dirs = []
    env = os.environ.get("SUSPENSION_INJECT_BIN_DIR")
    if env:
        dirs.append(Path(env))
    target = os.environ.get("CARGO_TARGET_DIR") or (REPO_ROOT / "target" if REPO_ROOT else None)
    if target:
        dirs += [Path(target) / "release", Path(target) / "debug"]
    for d in dirs:
        p = d / name
        if p.is_file() and os.access(p, os.X_OK):
            return p
    found = shutil.which(name)
    return Path(found) if found else None
