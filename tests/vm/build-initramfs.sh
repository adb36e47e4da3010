#!/usr/bin/env bash
# Build the VM's initramfs: busybox-static, the CAN / 9p / virtio modules of the cached Debian
# kernel (dependencies resolved from each module's `depends=` field, loaded in order) and
# tests/vm/init. Cached in .vm-cache/ under a hash of its inputs and the kernel version, so each
# kernel has its own. Prints the cpio path.
#
#   tests/vm/build-initramfs.sh [--rt]   for the generic kernel, or the PREEMPT_RT one
#                                        (the flag, or VMTEST_KERNEL=rt, is passed to fetch-kernel.sh)
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
CACHE="$ROOT/.vm-cache"
KVER="$("$ROOT/tests/vm/fetch-kernel.sh" "$@")"
MODDIR="$("$ROOT/tests/vm/fetch-kernel.sh" "$@" --dir)/lib/modules/$KVER"
BUSYBOX=/bin/busybox
[[ -x "$BUSYBOX" ]] && "$BUSYBOX" --list >/dev/null 2>&1 || { echo "build-initramfs: need busybox-static at /bin/busybox" >&2; exit 1; }
ldd "$BUSYBOX" >/dev/null 2>&1 && { echo "build-initramfs: /bin/busybox is not static (apt-get install busybox-static)" >&2; exit 1; }

# The modules the tier needs; their dependencies are added below.
WANTED=(virtio_pci 9pnet_virtio 9p can can-raw can-gw can-bcm can-isotp can-dev vcan vxcan sch_prio sch_netem cls_basic em_canid)

key="$(cat "$ROOT/tests/vm/init" "${BASH_SOURCE[0]}" | sha256sum | cut -c1-16)-$KVER"
out="$CACHE/initramfs-$key.cpio.gz"
if [[ -f "$out" ]]; then echo "$out"; exit 0; fi

modpath() { # module name (- and _ are equivalent) -> path relative to $MODDIR
    local n="${1//-/[-_]}"
    (cd "$MODDIR" && find kernel -regex ".*/${n}\.ko\(\.xz\|\.zst\|\.gz\)?" | head -1)
}
moddeps() { # direct dependencies, from the `depends=` field of the module
    local f="$MODDIR/$1"
    if command -v modinfo >/dev/null; then modinfo -F depends "$f"; else strings "$f" | sed -n 's/^depends=//p'; fi | tr ',' ' '
}
declare -A seen=()
order=()
visit() {
    local name="$1" p d
    p="$(modpath "$name")"
    [[ -n "$p" ]] || { echo "build-initramfs: module $name not found in $KVER" >&2; exit 1; }
    [[ -n "${seen[$p]:-}" ]] && return 0
    seen[$p]=1
    for d in $(moddeps "$p"); do visit "$d"; done
    order+=("$p")
}
for m in "${WANTED[@]}"; do visit "$m"; done

stage="$(mktemp -d)"
trap 'rm -rf "$stage"' EXIT
mkdir -p "$stage"/{bin,dev,proc,sys,host,mods,tmp}
cp "$BUSYBOX" "$stage/bin/busybox"
for p in "${order[@]}"; do
    b="$(basename "$p")"
    case "$b" in
        *.ko.xz) xz -dc "$MODDIR/$p" > "$stage/mods/${b%.xz}"; b="${b%.xz}" ;;
        *.ko.zst) zstd -qdc "$MODDIR/$p" > "$stage/mods/${b%.zst}"; b="${b%.zst}" ;;
        *.ko.gz) gzip -dc "$MODDIR/$p" > "$stage/mods/${b%.gz}"; b="${b%.gz}" ;;
        *) cp "$MODDIR/$p" "$stage/mods/$b" ;;
    esac
    echo "$b" >> "$stage/mods/order"
done
install -m 0755 "$ROOT/tests/vm/init" "$stage/init"
(cd "$stage" && find . -print0 | cpio --null -o -H newc --quiet | gzip -1) > "$out.tmp"
mv "$out.tmp" "$out"
echo "build-initramfs: $(wc -l < "$stage/mods/order") modules: $(tr '\n' ' ' < "$stage/mods/order")" >&2
echo "$out"
