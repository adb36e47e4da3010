"""Reading a systemd unit file as systemd does, for the tests that hold the ECU to
deploy/ecu.service: [Service] settings, time spans, and the system calls SystemCallFilter=
allows (its groups expanded by `systemd-analyze syscall-filter`)."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path


def timespan_s(text: str) -> float:
    """A systemd time span ("500ms", "2", "10s", "1min 30s"; a bare number is seconds) in s."""
    units = {"us": 1e-6, "usec": 1e-6, "ms": 1e-3, "msec": 1e-3, "s": 1.0, "sec": 1.0, "": 1.0,
             "m": 60.0, "min": 60.0, "h": 3600.0, "hr": 3600.0}
    parts = re.findall(r"(\d+(?:\.\d+)?)\s*([a-z]*)", text.strip())
    if not parts or "".join(f"{a}{b}" for a, b in parts) != re.sub(r"\s+", "", text.strip()):
        raise ValueError(f"not a systemd time span: {text!r}")
    return sum(float(v) * units[u] for v, u in parts)


def assignments(path: Path, section: str = "Service") -> list[tuple[str, str]]:
    """(KEY, value) of every assignment in a section, in file order."""
    out, current = [], None
    for line in Path(path).read_text().splitlines():
        line = line.strip()
        if not line or line[0] in "#;":
            continue
        if line.startswith("["):
            current = line.strip("[]")
        elif current == section and "=" in line:
            k, v = line.split("=", 1)
            out.append((k.strip(), v.strip()))
    return out


def unit_settings(path: Path) -> dict[str, str]:
    """KEY -> value of a unit file's [Service] section (the last assignment of each key)."""
    return dict(assignments(path))


def syscall_groups() -> dict[str, list[str]]:
    """@group -> its members (system calls and other groups), from `systemd-analyze syscall-filter`."""
    text = subprocess.run(["systemd-analyze", "syscall-filter"], capture_output=True, text=True, check=True).stdout
    groups, current = {}, None
    for line in text.splitlines():
        if line.startswith("@"):
            current = line.strip()
            groups[current] = []
        elif current and line.strip() and not line.strip().startswith("#"):
            groups[current].append(line.strip())
    return groups


def expand(names, groups: dict[str, list[str]]) -> set[str]:
    out = set()
    for name in names:
        out |= expand(groups[name], groups) if name.startswith("@") else {name}
    return out


def allowed_syscalls(path: Path) -> set[str]:
    """The system calls the unit's SystemCallFilter= allow list lets through (systemd.exec(5):
    the first assignment sets an allow list; later ones add to it, `~` ones take from it, in
    order; an allow list always has @default). Refuses a deny-list filter or none."""
    groups = syscall_groups()
    allowed: set[str] | None = None
    for key, value in assignments(path):
        if key != "SystemCallFilter":
            continue
        if not value:
            allowed = None
            continue
        deny = value.startswith("~")
        names = expand(value.lstrip("~").split(), groups)
        if allowed is None:
            if deny:
                raise ValueError(f"{path}: SystemCallFilter= starts with a deny list")
            allowed = expand(["@default"], groups)
        allowed = allowed - names if deny else allowed | names
    if allowed is None:
        raise ValueError(f"{path}: no SystemCallFilter= allow list")
    return allowed
