#!/usr/bin/env bash
# Measure scheduling stalls on the host and inside the test VM, at the same time.
#
#   tests/vm/stall-probe.sh [--seconds S] [--load none|closed-loop] [--steady-clock]
#
# A SCHED_FIFO 90 probe (tests/python/tools/stall_probe.py) sleeps to a 1 ms grid on the host
# and on each of the VM's vCPUs and reports how late it woke: p50/p99/max and counts over
# 1/2/5/10 ms, plus how many guest stalls hit every vCPU at once (the whole VM stood still).
# --load closed-loop runs the real-time closed loop over vcan0 (ecu + plant-emulator, 15 s)
# beside the guest probes, like the fault tier does; --steady-clock probes the one-vCPU
# instruction-counted VM of tests/vm/run.sh --steady-clock. Results: tests/artifacts/stall-probe/.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
OUT="$ROOT/tests/artifacts/stall-probe"
PROBE="$ROOT/tests/python/tools/stall_probe.py"
SECONDS_=20
LOAD=none
GUEST=0
VMFLAGS=()
while [[ $# -gt 0 ]]; do
    case "$1" in
        --seconds) SECONDS_="$2"; shift 2 ;;
        --load) LOAD="$2"; shift 2 ;;
        --guest) GUEST=1; shift ;;
        --steady-clock) VMFLAGS+=(--steady-clock); shift ;;
        -h|--help) sed -n '2,11p' "${BASH_SOURCE[0]}"; exit 0 ;;
        *) echo "stall-probe: unknown argument $1" >&2; exit 2 ;;
    esac
done
case "$LOAD" in none|closed-loop) ;; *) echo "stall-probe: --load none|closed-loop, not $LOAD" >&2; exit 2 ;; esac

if [[ $GUEST -eq 1 ]]; then
    # Inside the VM (or natively): one probe per CPU, the optional load beside them.
    PY="$ROOT/.venv/bin/python"
    pids=()
    for cpu in $(seq 0 $(($(nproc) - 1))); do
        "$PY" "$PROBE" --seconds "$SECONDS_" --cpu "$cpu" --label "guest cpu$cpu" --out "$OUT/guest-cpu$cpu.json" &
        pids+=($!)
    done
    if [[ "$LOAD" == closed-loop ]]; then
        sleep 1
        "$PY" -m pytest -q -p no:cacheprovider "$ROOT/tests/python/vcan/test_closed_loop.py" -k realtime >"$OUT/load.log" 2>&1 \
            || echo "stall-probe: the closed-loop load failed (see $OUT/load.log)" >&2
    fi
    wait "${pids[@]}"
    exit 0
fi

mkdir -p "$OUT"
rm -f "$OUT"/*.json
# The host probe covers the VM's boot as well (about 10 s); only its stalls are compared.
python3 "$PROBE" --seconds "$((SECONDS_ + 15))" --label host --out "$OUT/host.json" &
host_pid=$!
"$ROOT/tests/vm/run.sh" "${VMFLAGS[@]}" -- "$ROOT/tests/vm/stall-probe.sh" --guest --seconds "$SECONDS_" --load "$LOAD" \
    2>&1 | grep -E "stall-probe|^vm:" || true
wait "$host_pid" || true
python3 - "$OUT" <<'EOF'
import json, pathlib, sys
out = pathlib.Path(sys.argv[1])
rows = [json.loads(p.read_text()) for p in sorted(out.glob("*.json")) if p.name != "summary.json"]
print(f"{'where':12} {'wakes':>7} {'p50 ms':>7} {'p99 ms':>7} {'max ms':>7} {'>2 ms':>6} {'>5 ms':>6} {'>10 ms':>6}")
for r in rows:
    print(f"{r['label']:12} {r['wakes']:7d} {r['p50_ms']:7.3f} {r['p99_ms']:7.3f} {r['max_ms']:7.2f} "
          f"{r['over_2ms']:6d} {r['over_5ms']:6d} {r['over_10ms']:6d}")
guests = [r for r in rows if r["label"].startswith("guest")]
summary = {"rows": rows}
if len(guests) > 1:
    # A guest stall over 5 ms that every other vCPU's probe also saw (a stall over 2 ms there
    # whose tick is within 10 ms; the probes share the guest's CLOCK_MONOTONIC): the whole VM.
    base, others = guests[0], guests[1:]
    big = [s for s in base["stalls_over_2ms"] if s[1] > 5]
    both = [s for s in big if all(any(abs(o[0] - s[0]) < 0.01 and o[1] > 2 for o in g["stalls_over_2ms"]) for g in others)]
    print(f"guest stalls over 5 ms on {base['label']}: {len(big)}; seen by every vCPU at once: {len(both)}")
    summary["whole_vm_stalls_over_5ms"] = len(both)
(out / "summary.json").write_text(json.dumps(summary, indent=1))
EOF
