#!/usr/bin/env bash
# Fetch the stock Debian kernel that `linux-image-amd64` depends on and unpack it into
# .vm-cache/kernel/ (git-ignored). Idempotent: does nothing when the unpacked kernel is there.
# Prints the path of the unpacked tree on stdout.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
CACHE="$ROOT/.vm-cache"
mkdir -p "$CACHE"

if [[ -f "$CACHE/kernel/.complete" ]]; then
    cat "$CACHE/kernel/.complete"
    exit 0
fi

pkg="$(apt-cache depends linux-image-amd64 2>/dev/null | awk '/Depends: linux-image-[0-9]/ {print $2; exit}')"
if [[ -z "$pkg" ]]; then
    echo "fetch-kernel: apt lists are empty, running apt-get update" >&2
    apt-get update -qq >&2
    pkg="$(apt-cache depends linux-image-amd64 | awk '/Depends: linux-image-[0-9]/ {print $2; exit}')"
fi
[[ -n "$pkg" ]] || { echo "fetch-kernel: cannot resolve linux-image-amd64" >&2; exit 1; }

echo "fetch-kernel: downloading $pkg" >&2
dl="$CACHE/deb"
mkdir -p "$dl"
(cd "$dl" && rm -f ./*.deb.partial && apt-get download -q "$pkg" >&2)
deb="$(ls -1 "$dl/${pkg}"_*.deb | head -1)"
rm -rf "$CACHE/kernel.tmp"
mkdir -p "$CACHE/kernel.tmp"
dpkg -x "$deb" "$CACHE/kernel.tmp"
rm -rf "$CACHE/kernel"
mv "$CACHE/kernel.tmp" "$CACHE/kernel"
kver="$(ls -1 "$CACHE/kernel/lib/modules" | head -1)"
[[ -f "$CACHE/kernel/boot/vmlinuz-$kver" ]] || { echo "fetch-kernel: no vmlinuz in $deb" >&2; exit 1; }
echo "$kver" > "$CACHE/kernel/.complete"
echo "$kver"
