#!/usr/bin/env bash
# vcan smoke test of the real plant-emulator binary (no ECU): it publishes at the DBC rates,
# writes trace + metrics, and on SIGTERM sends a final PlantStatus with state STOPPED and
# exits 0. Needs vcan0; on a host without CAN run it through the VM tier:
#   cargo build --release -p plant-emulator
#   tests/vm/run.sh -- plant-emulator/scripts/vcan-smoke.sh
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
OUT="${OUT:-$ROOT/tests/artifacts/plant-smoke}"
mkdir -p "$OUT"
cd "$ROOT"
[[ -d /sys/class/net/vcan0 ]] || { echo "SKIP: no vcan0 (run via tests/vm/run.sh)"; exit 77; }
stdbuf -oL candump -r 8388608 -L vcan0 > "$OUT/candump.log" &
CD=$!
sleep 0.3
RUST_BACKTRACE=0 ./target/release/plant-emulator --can vcan0 --scenario scenarios/road1-dead-zone.toml \
    --timing realtime --trace "$OUT/trace.csv" --metrics "$OUT/metrics.json" 2> "$OUT/plant.err" &
P=$!
sleep 2
kill -TERM $P
rc=0; wait $P || rc=$?
# let candump drain its socket (it lags far behind under the TCG VM): up to 15 s for STOPPED
for _ in $(seq 150); do grep -q ' 300#5' "$OUT/candump.log" && break; sleep 0.1; done
sleep 0.2
kill -INT $CD || true; wait $CD || true
fail=0
check() { if eval "$2"; then echo "ok   $1"; else echo "FAIL $1"; fail=1; fi; }
check "exit status 0 after SIGTERM (got $rc)" "[[ $rc -eq 0 ]]"
last=$(grep ' 300#' "$OUT/candump.log" | tail -1 | sed 's/.*#//' || true)
check "last PlantStatus ($last) has PlantState STOPPED (high nibble of byte 0 = 5)" "[[ \${last:0:1} == 5 ]]"
check "SprungSensors frames seen" "[[ \$(grep -c ' 110#' '$OUT/candump.log') -gt 500 ]]"
check "UnsprungMonitor frames seen" "[[ \$(grep -c ' 310#' '$OUT/candump.log') -gt 5 ]]"
check "trace has a header and > 1000 rows" "[[ \$(wc -l < '$OUT/trace.csv') -gt 1000 ]] && head -1 '$OUT/trace.csv' | grep -q '^t_s,x1_m'"
check "metrics JSON written" "grep -q rms_accel_mps2 '$OUT/metrics.json'"
sent=$(grep -o '"frames_sent": [0-9]*' "$OUT/metrics.json" | grep -o '[0-9]*$' || echo 0)
seen=$(grep -c . "$OUT/candump.log" || true)
check "every frame the plant sent is on the bus ($seen seen, $sent sent)" "[[ $seen -eq $sent ]]"
cat "$OUT/plant.err"
exit $fail
