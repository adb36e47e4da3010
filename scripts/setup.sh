#!/usr/bin/env bash
# Install what the test command needs when it is missing; idempotent and fast when set up.
#   Debian packages: can-utils, qemu-system-x86 (no recommends), busybox-static, kmod, cpio,
#                    iproute2, python3-venv, fonts-dejavu-core (plots), systemd (systemd-analyze)
#   .venv/ with the pinned tests/python/requirements.txt (reinstalled when that file changes)
#   and python/suspension-inject installed editable (pip install -e)
#   the Debian kernel for the VM tier (.vm-cache/, see tests/vm/fetch-kernel.sh), unless --no-vm
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
NO_VM=0
[[ "${1:-}" == "--no-vm" ]] && NO_VM=1

APT_PKGS=(can-utils iproute2 python3-venv fonts-dejavu-core systemd)  # systemd: systemd-analyze (scripts/check-unit.sh)
[[ $NO_VM -eq 0 ]] && APT_PKGS+=(qemu-system-x86 busybox-static kmod cpio procps stress-ng rt-tests strace)  # procps: pgrep in tests/vm/run.sh; stress-ng, rt-tests (cyclictest): scripts/latency.sh; strace: test_unit_syscalls.py
missing=()
for p in "${APT_PKGS[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q 'install ok installed' || missing+=("$p")
done
if [[ ${#missing[@]} -gt 0 ]]; then
    if [[ $EUID -ne 0 ]]; then
        echo "setup: missing Debian packages: ${missing[*]}" >&2
        echo "setup: run as root, or: sudo apt-get install --no-install-recommends ${missing[*]}" >&2
        exit 1
    fi
    echo "setup: installing ${missing[*]}"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

for c in cargo rustfmt cargo-clippy; do
    command -v "$c" >/dev/null || { echo "setup: $c not found (rustup component add rustfmt clippy)" >&2; exit 1; }
done

REQ="tests/python/requirements.txt"
want="$(sha256sum "$REQ" | cut -d' ' -f1)"
if [[ "$(cat .venv/.requirements.sha256 2>/dev/null)" != "$want" ]] || ! .venv/bin/python -c 'import can, cantools, pytest' 2>/dev/null; then
    PY="$(command -v python3)"
    if [[ ! -x .venv/bin/python ]]; then
        echo "setup: creating .venv with $PY ($("$PY" --version))"
        "$PY" -m venv .venv 2>/dev/null || { rm -rf .venv; /usr/bin/python3 -m venv .venv; }
    fi
    echo "setup: installing $REQ into .venv"
    .venv/bin/python -m pip install -q --disable-pip-version-check -r "$REQ"
    echo "$want" > .venv/.requirements.sha256
fi
# The scenario-injection package (python/suspension-inject: the tests' library and the
# suspension-inject command), editable; reinstalled when its pyproject.toml changes.
PKG="python/suspension-inject"
pkg_want="$(sha256sum "$PKG/pyproject.toml" | cut -d' ' -f1)"
if [[ "$(cat .venv/.suspension-inject.sha256 2>/dev/null)" != "$pkg_want" ]] || ! .venv/bin/python -c 'import suspension_inject.paths' 2>/dev/null; then
    echo "setup: installing $PKG into .venv (editable)"
    .venv/bin/python -m pip install -q --disable-pip-version-check --no-deps -e "$PKG"
    echo "$pkg_want" > .venv/.suspension-inject.sha256
fi

if [[ $NO_VM -eq 0 ]]; then
    kver="$(tests/vm/fetch-kernel.sh)"
    tests/vm/build-initramfs.sh >/dev/null
    echo "setup: VM kernel $kver cached in .vm-cache/"
fi
echo "setup: ok ($(.venv/bin/python -c 'import can, cantools, pytest, suspension_inject; print("python-can", can.__version__, "cantools", cantools.__version__, "pytest", pytest.__version__, "suspension-inject", suspension_inject.__version__)'))"
