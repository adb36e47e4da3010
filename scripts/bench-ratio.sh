#!/usr/bin/env bash
# Rust (criterion, `cargo bench -p can-protocol --bench frames`) vs cantools on the same frames:
# ns per frame for encode+protect and check+decode, and the ratio (goal >= 100x).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
[[ -x .venv/bin/python ]] || scripts/setup.sh --no-vm
log="$(mktemp)"
trap 'rm -f "$log"' EXIT
echo "== criterion: cargo bench -p can-protocol --bench frames" >&2
cargo bench -q -p can-protocol --bench frames -- --warm-up-time 1 --measurement-time 3 --noplot 2>&1 | tee "$log" >&2
echo "== cantools (python $(.venv/bin/python -c 'import sys; print(sys.version.split()[0])'), same frames" >&2
py="$(.venv/bin/python tests/python/tools/cantools_bench.py)"
.venv/bin/python - "$log" "$py" <<'PY'
import json, re, sys
text = open(sys.argv[1]).read()
py = json.loads(sys.argv[2])
unit = {"ps": 1e-3, "ns": 1.0, "µs": 1e3, "us": 1e3, "ms": 1e6}
rust = {}
for m in re.finditer(r"frames/(.+?)\s*\n?\s*time:\s*\[\S+ \S+ (\S+) (\S+) \S+ \S+\]", text):
    rust[m.group(1).strip()] = float(m.group(2)) * unit[m.group(3)]
print(f"{'bench':34} {'Rust ns':>10} {'cantools ns':>12} {'ratio':>8}")
worst = None
for name, ns in py.items():
    r = rust.get(name)
    if r is None:
        print(f"{name:34} {'?':>10} {ns:12.0f}      (not in the criterion output)")
        continue
    ratio = ns / r
    worst = ratio if worst is None else min(worst, ratio)
    print(f"{name:34} {r:10.1f} {ns:12.0f} {ratio:7.0f}x")
if worst is not None:
    print(f"smallest ratio {worst:.0f}x (goal >= 100x): {'met' if worst >= 100 else 'NOT met'}")
PY
