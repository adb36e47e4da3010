#!/usr/bin/env bash
# Latency as a measured report (not part of CI): in one VM run per configuration, the kernel's
# one-way CAN path, a native echo, the ECU's reaction in the real-time closed loop (idle, and
# loaded with stress-ng and a 95 % unknown-id flood) and cyclictest; then the table, the ratios,
# tests/artifacts/latency/<flavour>-<clock>.json and .png. See tests/python/README.md.
#
#   scripts/latency.sh [--rt] [--steady-clock] [--duration S] [--samples N] [--cyclictest-loops N]
#       --rt            the PREEMPT_RT kernel (fetched into .vm-cache/kernel-rt/ on first use)
#       --steady-clock  the one-vCPU VM whose clock counts instructions (tests/vm/README.md)
#       --duration S    closed loop per phase, seconds of road (default 20; 600 works)
#       --loaded-duration S   the loaded phase's closed loop alone (default: --duration), e.g.
#                       --steady-clock --loaded-duration 600: the 10-minute loaded run
#       --samples N     frames for the one-way and echo measurements (default 2000)
#       --cyclictest-loops N   1 ms loops per phase (default 10000)
#   scripts/latency.sh --compare
#       docs/LATENCY.md from the JSON of the runs that exist in tests/artifacts/latency/
#
# Needs the release binaries (cargo build --release --workspace --bins) and scripts/setup.sh
# (.venv with matplotlib, stress-ng, rt-tests). VMTEST_TIMEOUT overrides the VM's time limit
# (default 900 s + 8 x the duration).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
PY="$ROOT/.venv/bin/python"
DRIVER=tests/python/tools/latency.py
OUT=tests/artifacts/latency
RUN_ARGS=()
MEASURE_ARGS=()
DURATION=20
LOADED_DURATION=""
COMPARE=0
RT=0
STEADY=0
while [[ $# -gt 0 ]]; do
    case "$1" in
        --rt) RT=1; RUN_ARGS+=(--rt); shift ;;
        --steady-clock) STEADY=1; RUN_ARGS+=(--steady-clock); shift ;;
        --duration) DURATION="$2"; shift 2 ;;
        --loaded-duration) LOADED_DURATION="$2"; MEASURE_ARGS+=("$1" "$2"); shift 2 ;;
        --samples|--cyclictest-loops) MEASURE_ARGS+=("$1" "$2"); shift 2 ;;
        --compare) COMPARE=1; shift ;;
        -h|--help) sed -n '2,20p' "${BASH_SOURCE[0]}"; exit 0 ;;
        *) echo "latency: unknown argument $1 (--help)" >&2; exit 2 ;;
    esac
done
[[ -x "$PY" ]] || { echo "latency: .venv missing (scripts/setup.sh)" >&2; exit 1; }
if [[ $COMPARE -eq 1 ]]; then
    exec "$PY" "$DRIVER" compare --dir "$OUT" --md docs/LATENCY.md --cmd "scripts/latency.sh --compare"
fi
"$PY" -c 'import matplotlib' 2>/dev/null || { echo "latency: matplotlib missing in .venv (scripts/setup.sh installs tests/python/requirements.txt)" >&2; exit 1; }
for b in ecu plant-emulator canproto; do
    [[ -x "target/release/$b" ]] || { echo "latency: target/release/$b missing (cargo build --release --workspace --bins)" >&2; exit 1; }
done
for t in stress-ng cyclictest candump; do
    command -v "$t" >/dev/null || { echo "latency: $t missing (scripts/setup.sh installs stress-ng, rt-tests, can-utils)" >&2; exit 1; }
done

if [[ "$(tests/vm/run.sh --which)" == native ]]; then
    name=native
else
    [[ $RT -eq 1 ]] && tests/vm/fetch-kernel.sh --rt >/dev/null
    name="$([[ $RT -eq 1 ]] && echo rt || echo generic)-$([[ $STEADY -eq 1 ]] && echo steady || echo default)-clock"
fi
# A run with non-default durations keeps its own files beside the 20-second runs.
[[ "$DURATION" == 20 ]] || name+="-${DURATION}s"
[[ -z "$LOADED_DURATION" ]] || name+="-loaded-${LOADED_DURATION}s"
RAW="$OUT/$name"
mkdir -p "$OUT"
rm -rf "$RAW"
timeout_s="${VMTEST_TIMEOUT:-$(awk -v d="$DURATION" -v l="${LOADED_DURATION:-$DURATION}" 'BEGIN { printf "%d", 900 + 4 * (d + l) }')}"
echo "latency: $name, closed loop ${DURATION} s per phase, VM time limit ${timeout_s} s"
t0=$EPOCHREALTIME
set +e
tests/vm/run.sh "${RUN_ARGS[@]}" --timeout "$timeout_s" -- \
    "$PY" "$DRIVER" measure --raw "$RAW" --duration "$DURATION" "${MEASURE_ARGS[@]}"
rc=$?
set -e
wall="$(awk -v a="$t0" -v b="$EPOCHREALTIME" 'BEGIN { printf "%.1f", b - a }')"
[[ -f "$RAW/meta.json" ]] || { echo "latency: the VM run produced no $RAW/meta.json (exit $rc)" >&2; exit "$(( rc == 0 ? 1 : rc ))"; }
"$PY" "$DRIVER" report --raw "$RAW" --json "$OUT/$name.json" --png "$OUT/$name.png" --wall-s "$wall"
[[ $rc -eq 0 ]] || echo "latency: the measuring run exited $rc (a phase failed: see $RAW/meta.json)" >&2
exit "$rc"
