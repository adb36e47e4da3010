#!/usr/bin/env bash
# An interactive shell with vcan0 (and vcan1, vxcan0<->vxcan1) up: natively where the host
# kernel has vcan, else in the qemu test VM (host root read-only, tests/artifacts/ writable;
# `exit` powers the VM off, ctrl-a x kills it).  Usage: tests/vm/shell.sh [--vm]
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
if [[ "$("$ROOT/tests/vm/run.sh" "$@" --which)" == native ]]; then
    exec "$ROOT/tests/vm/run.sh" "$@" -- "${SHELL:-/bin/bash}" -i
fi
exec "$ROOT/tests/vm/run.sh" "$@" --interactive --timeout 86400
