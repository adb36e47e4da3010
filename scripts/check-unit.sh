#!/usr/bin/env bash
# scripts/check-unit.sh [UNIT]: the systemd unit (default deploy/ecu.service) passes
# `systemd-analyze verify` without any warning and `systemd-analyze security --offline=yes`
# with an overall exposure <= MAX_EXPOSURE (2.0). Needs systemd-analyze (package systemd) and
# the built ecu binary (target/release or target/debug). Prints the exposure figure.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
UNIT="${1:-$ROOT/deploy/ecu.service}"
MAX_EXPOSURE=2.0
command -v systemd-analyze >/dev/null || { echo "check-unit: systemd-analyze not found (apt-get install systemd; scripts/setup.sh does)" >&2; exit 2; }

# verify warns about every ExecStart= binary that does not exist, and /usr/local/bin/ecu exists
# only on a deployed ECU. So the unchanged unit file is verified inside a throwaway root laid out
# as deploy/README.md installs it: the unit in /etc/systemd/system, the built binary at the path
# ExecStart= names, and this host's own systemd units (sysinit.target, network-online.target).
ecu=""
for p in "${CARGO_TARGET_DIR:-$ROOT/target}"/{release,debug}/ecu; do
    [[ -x "$p" ]] && { ecu="$p"; break; }
done
[[ -n "$ecu" ]] || { echo "check-unit: no built ecu binary (cargo build --release -p ecu)" >&2; exit 2; }
exe="$(sed -n 's/^ExecStart=[-@:+!]*\([^ ]*\).*/\1/p' "$UNIT")"
[[ "$exe" == /* ]] || { echo "check-unit: no absolute ExecStart= path in $UNIT" >&2; exit 1; }
name="$(basename "$UNIT")"
tree="$(mktemp -d)"
trap 'rm -rf "$tree"' EXIT
mkdir -p "$tree/etc/systemd/system" "$tree/usr/lib/systemd" "$tree$(dirname "$exe")"
cp -a /usr/lib/systemd/system "$tree/usr/lib/systemd/"
install -m 0755 "$ecu" "$tree$exe"
cp "$UNIT" "$tree/etc/systemd/system/$name"

# A warning (an unknown or misplaced key, a bad value) leaves verify's exit status at 0: any
# output fails the check.
rc=0
out="$(systemd-analyze verify --root="$tree" "/etc/systemd/system/$name" 2>&1)" || rc=$?
if [[ $rc -ne 0 || -n "$out" ]]; then
    printf '%s\n' "$out"
    echo "check-unit: FAIL: systemd-analyze verify $UNIT (exit $rc, output above)"
    exit 1
fi
echo "check-unit: systemd-analyze verify: no warning"

sec="$(systemd-analyze security --offline=yes "$UNIT" 2>&1)" || { printf '%s\n' "$sec"; echo "check-unit: FAIL: systemd-analyze security"; exit 1; }
printf '%s\n' "$sec" | grep '✗' || true   # what still counts
level="$(printf '%s\n' "$sec" | sed -n 's/.*Overall exposure level for [^:]*: \([0-9.]*\).*/\1/p')"
[[ -n "$level" ]] || { printf '%s\n' "$sec"; echo "check-unit: FAIL: no 'Overall exposure level' line"; exit 1; }
if awk -v l="$level" -v m="$MAX_EXPOSURE" 'BEGIN { exit !(l <= m) }'; then
    echo "check-unit: systemd-analyze security: exposure $level <= $MAX_EXPOSURE"
else
    echo "check-unit: FAIL: systemd-analyze security: exposure $level > $MAX_EXPOSURE"
    exit 1
fi
