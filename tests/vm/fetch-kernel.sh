#!/usr/bin/env bash
# Fetch a stock Debian kernel for the VM and unpack it into .vm-cache/ (git-ignored). Idempotent:
# does nothing when the unpacked kernel is there. Prints the kernel version on stdout; the tree is
# .vm-cache/kernel/ (generic) or .vm-cache/kernel-rt/ (--rt).
#
#   tests/vm/fetch-kernel.sh            the package linux-image-amd64 depends on (generic, PREEMPT_DYNAMIC)
#   tests/vm/fetch-kernel.sh --rt       the package linux-image-rt-amd64 depends on (PREEMPT_RT)
#   tests/vm/fetch-kernel.sh --dir      (after the flavour) prints the unpacked tree instead
#
# VMTEST_KERNEL=rt does the same as --rt (tests/vm/run.sh --rt sets it).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
CACHE="$ROOT/.vm-cache"
FLAVOUR="${VMTEST_KERNEL:-generic}"
PRINT=version
while [[ $# -gt 0 ]]; do
    case "$1" in
        --rt) FLAVOUR=rt; shift ;;
        --generic) FLAVOUR=generic; shift ;;
        --dir) PRINT=dir; shift ;;
        -h|--help) sed -n '2,10p' "${BASH_SOURCE[0]}"; exit 0 ;;
        *) echo "fetch-kernel: unknown argument $1" >&2; exit 2 ;;
    esac
done
case "$FLAVOUR" in
    generic) META=linux-image-amd64; TREE="$CACHE/kernel" ;;
    rt) META=linux-image-rt-amd64; TREE="$CACHE/kernel-rt" ;;
    *) echo "fetch-kernel: unknown flavour $FLAVOUR (generic or rt)" >&2; exit 2 ;;
esac
mkdir -p "$CACHE"

done_print() {
    if [[ $PRINT == dir ]]; then echo "$TREE"; else cat "$TREE/.complete"; fi
}
if [[ -f "$TREE/.complete" ]]; then
    done_print
    exit 0
fi

resolve() { apt-cache depends "$META" 2>/dev/null | awk '/Depends: linux-image-[0-9]/ {print $2; exit}'; }
pkg="$(resolve)"
if [[ -z "$pkg" ]]; then
    echo "fetch-kernel: apt lists do not resolve $META, running apt-get update" >&2
    apt-get update -qq >&2
    pkg="$(resolve)"
fi
[[ -n "$pkg" ]] || { echo "fetch-kernel: cannot resolve $META" >&2; exit 1; }

echo "fetch-kernel: downloading $pkg ($FLAVOUR)" >&2
dl="$CACHE/deb"
mkdir -p "$dl"
(cd "$dl" && rm -f ./*.deb.partial && apt-get download -q "$pkg" >&2)
deb="$(ls -1 "$dl/${pkg}"_*.deb | head -1)"
rm -rf "$TREE.tmp"
mkdir -p "$TREE.tmp"
dpkg -x "$deb" "$TREE.tmp"
rm -rf "$TREE"
mv "$TREE.tmp" "$TREE"
kver="$(ls -1 "$TREE/lib/modules" | head -1)"
[[ -f "$TREE/boot/vmlinuz-$kver" ]] || { echo "fetch-kernel: no vmlinuz in $deb" >&2; exit 1; }
echo "$kver" > "$TREE/.complete"
done_print
