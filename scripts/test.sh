#!/usr/bin/env bash
# THE test command: ./scripts/test.sh [--no-vm] [--vm-only] [--fast]
#   (in the VM, the steady-clock tier runs in the background from the release build on)
#   setup (Debian packages, pinned .venv, cached VM kernel), release build (with the tests),
#   cargo fmt --check, clippy -D warnings, cargo test --release, host python tests (cantools
#   cross-check), the systemd unit check (scripts/check-unit.sh), every fuzz target for
#   FUZZ_TIME s (default 10, scripts/fuzz.sh), the vcan tier (natively with vcan, else in a
#   qemu VM).
#   --no-vm    skip the vcan tier (quick developer loop)
#   --vm-only  only setup, the release build and the vcan tier
#   --fast     cross-check with 1,000 instead of 10,000 signal sets per message
# Every section runs; the exit status is non-zero if any failed.
set -uo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
NO_VM=0; VM_ONLY=0
for a in "$@"; do
    case "$a" in
        --no-vm) NO_VM=1 ;;
        --vm-only) VM_ONLY=1 ;;
        --fast) export CANTEST_CROSSCHECK_N=1000 ;;
        -h|--help) sed -n '2,10p' "${BASH_SOURCE[0]}"; exit 0 ;;
        *) echo "test.sh: unknown option $a" >&2; exit 2 ;;
    esac
done
export CARGO_TERM_COLOR="${CARGO_TERM_COLOR:-never}"

declare -a RESULTS=()
FAILED=0
section() { printf '\n==================== %s ====================\n' "$1"; }
run() { # run NAME CMD...: a section whose failure is recorded, the others still run
    local name="$1"; shift
    section "$name"
    local t0=$SECONDS
    "$@"
    local rc=$?
    local dt=$((SECONDS - t0))
    if [[ $rc -eq 0 ]]; then RESULTS+=("PASS  ${dt}s  $name"); else RESULTS+=("FAIL  ${dt}s  $name (exit $rc)"); FAILED=1; fi
    return $rc
}
summary() {
    section "summary"
    printf '%s\n' "${RESULTS[@]}"
    if [[ $FAILED -eq 0 ]]; then echo "test.sh: all sections passed"; else echo "test.sh: FAILED"; fi
}

# Release binaries for the python tiers (canproto, ecu, plant-emulator, rig-bridge, ...), with
# the test targets: the dependencies are then compiled once, with the features the
# dev-dependencies add, and `cargo test --release` below builds nothing the VM tiers run (after
# a bins-only build it compiled many crates a second time, and relinked binaries a running VM
# uses). Tests run in release: debug assertions and overflow checks are off there,
# on in the fuzz targets (cargo-fuzz's default). It needs nothing setup installs, so it starts
# at once, beside setup's downloads; its section waits for it and shows its output.
mkdir -p "$ROOT/tests/artifacts"
BUILD_LOG="$ROOT/tests/artifacts/cargo-build.log"
cargo build --release --workspace --bins --tests >"$BUILD_LOG" 2>&1 &
BUILD_PID=$!
build_wait() { wait "$BUILD_PID"; local rc=$?; cat "$BUILD_LOG"; return $rc; }

setup_args=()
[[ $NO_VM -eq 1 ]] && setup_args+=(--no-vm)
if ! run "setup" scripts/setup.sh "${setup_args[@]}"; then kill "$BUILD_PID" 2>/dev/null; summary; exit 1; fi
PY="$ROOT/.venv/bin/python"

run "cargo build --release --workspace --bins --tests (started beside setup)" build_wait

if [[ $NO_VM -eq 0 ]]; then
    WHERE="$(tests/vm/run.sh --which 2>/dev/null || echo vm)"
    # The fault matrix and the real-time closed loop (asserted within 10 % of in-process) need
    # real time: in the VM they run in the steady-clock VM (tests/vm/run.sh --steady-clock), whose
    # clock counts emulated instructions, so neither the host's stalls nor its load move it. That
    # is what lets it run in the background, beside the cargo sections and the default VM (CI
    # time). With the kernel round trips first (the reaction's ratio to them, same run); the
    # default tier writes its own measurement files (CANTEST_RUN=default). Natively the host's
    # clock is the clock: there the tiers run one after the other, after the cargo sections.
    # A real-time drive, then the sensors lost: in the default VM the host's stalls can keep the
    # ECU SAFE through the whole drive, and the memory then holds no loss after a drive.
    SENSOR_LOSS_DTC_TEST=tests/python/vcan/test_fault_memory.py::test_sensor_loss_confirms_its_dtc_with_snapshot_and_it_survives_a_restart
    RT_TESTS=(tests/python/vcan/test_vcan_basics.py::test_kernel_round_trip
              tests/python/vcan/test_vcan_basics.py::test_native_echo_round_trip
              tests/python/vcan/test_fault_matrix.py tests/python/vcan/test_bus_errors.py
              tests/python/vcan/test_closed_loop.py::test_realtime_closed_loop tests/python/vcan/test_watchdog.py
              tests/python/vcan/test_xcp.py tests/python/vcan/test_mdf4_record.py
              tests/python/vcan/test_diag_services.py
              "$SENSOR_LOSS_DTC_TEST")
    if [[ "$WHERE" == vm ]]; then
        STEADY_NAME="vcan tier, steady-clock VM (fault matrix, real-time closed loop, watchdog, XCP, MDF4; in the background)"
        STEADY_LOG="$ROOT/tests/artifacts/steady-tier.log"
        mkdir -p "$ROOT/tests/artifacts"
        STEADY_T0=$SECONDS
        tests/vm/run.sh --steady-clock --timeout 3600 -- "$PY" -m pytest "${RT_TESTS[@]}" >"$STEADY_LOG" 2>&1 &
        STEADY_PID=$!
        echo "test.sh: $STEADY_NAME started (pid $STEADY_PID, log $STEADY_LOG)"
        if [[ $VM_ONLY -eq 0 ]]; then
            # The fuzz targets build meanwhile at nice 19, on the cycles the sections and VMs
            # leave (at nice 10 the build slowed the steady-clock VM and the run ended later),
            # then run (bounded in time: under load they make fewer executions, never a longer
            # run); the fuzz section waits for them. A failed build fails it.
            FUZZ_BUILD_LOG="$ROOT/tests/artifacts/fuzz-build.log"
            FUZZ_LOG="$ROOT/tests/artifacts/fuzz.log"
            (nice -n 19 scripts/fuzz.sh --build-only >"$FUZZ_BUILD_LOG" 2>&1 &&
                scripts/fuzz.sh --time "${FUZZ_TIME:-10}" --jobs 2 >"$FUZZ_LOG" 2>&1) &
            FUZZ_PID=$!
        fi
    fi
fi

if [[ $VM_ONLY -eq 0 ]]; then
    run "cargo fmt --all --check" cargo fmt --all --check
    run "cargo clippy --workspace --all-targets -- -D warnings" cargo clippy --workspace --all-targets -- -D warnings
    run "cargo test --release --workspace" cargo test --release --workspace
    run "python host tests (cantools cross-check)" "$PY" -m pytest tests/python/host
    run "systemd unit (verify, security <= 2.0)" scripts/check-unit.sh
fi
# Every fuzz target for a bounded time over its seeds and crash regressions; a crash fails. With
# the VM tiers it builds and runs in the background (above) and its section, after the default
# VM tier, waits for it; else it runs here.
FUZZ_NAME="fuzz (every target ${FUZZ_TIME:-10} s, scripts/fuzz.sh)"
FUZZ_PID="${FUZZ_PID:-}"  # set when the targets build and run in the background (VM tiers, above)
fuzz_wait() {
    wait "$FUZZ_PID"
    local rc=$?
    tail -n 20 "$FUZZ_BUILD_LOG"
    [[ -f "$FUZZ_LOG" ]] && cat "$FUZZ_LOG"
    return $rc
}
fuzz_section() {
    if [[ -n "$FUZZ_PID" ]]; then
        run "$FUZZ_NAME, in the background from the release build on" fuzz_wait
    else
        run "$FUZZ_NAME" scripts/fuzz.sh --time "${FUZZ_TIME:-10}" --jobs 2
    fi
}
[[ $VM_ONLY -eq 0 && ( $NO_VM -eq 1 || "${WHERE:-}" != vm ) ]] && fuzz_section

if [[ $NO_VM -eq 0 ]]; then
    # What the vcan tier runs (see tests/python/README.md); the summary is printed at its end.
    VCAN_TESTS=(tests/python/vcan/test_vcan_basics.py tests/python/vcan/test_splice.py tests/python/vcan/test_nodes.py
                tests/python/vcan/test_closed_loop.py tests/python/vcan/test_rig.py
                tests/python/vcan/test_unit_syscalls.py tests/python/vcan/test_diagnostics.py
                tests/python/vcan/test_fault_memory.py tests/python/vcan/test_transport_on_vcan.py)
    # can-transport's vcan tests run from its library test binary (test_transport_on_vcan.py)
    CANTEST_TRANSPORT_TESTS="$(cargo test --release -p can-transport --lib --no-run --message-format=json 2>/dev/null |
        "$PY" -c 'import json, sys
for l in sys.stdin:
    m = json.loads(l)
    if m.get("reason") == "compiler-artifact" and m.get("executable") and m["target"]["name"] == "can_transport":
        print(m["executable"])')"
    export CANTEST_TRANSPORT_TESTS
    if [[ "$WHERE" == vm ]]; then
        # the steady tier runs these (and their artifact directories are per test name)
        DESELECT=(--deselect tests/python/vcan/test_closed_loop.py::test_realtime_closed_loop
                  --deselect tests/python/vcan/test_vcan_basics.py::test_kernel_round_trip
                  --deselect tests/python/vcan/test_vcan_basics.py::test_native_echo_round_trip
                  --deselect "$SENSOR_LOSS_DTC_TEST")
        CANTEST_RUN=default run "vcan tier ($WHERE)" tests/vm/run.sh -- "$PY" -m pytest "${VCAN_TESTS[@]}" "${DESELECT[@]}"
        [[ $VM_ONLY -eq 0 ]] && fuzz_section
        section "$STEADY_NAME"
        wait "$STEADY_PID"
        rc=$?
        cat "$STEADY_LOG"
        dt=$((SECONDS - STEADY_T0))
        if [[ $rc -eq 0 ]]; then RESULTS+=("PASS  ${dt}s  $STEADY_NAME"); else RESULTS+=("FAIL  ${dt}s  $STEADY_NAME (exit $rc)"); FAILED=1; fi
    else
        run "vcan tier ($WHERE)" tests/vm/run.sh -- "$PY" -m pytest "${VCAN_TESTS[@]}" tests/python/vcan/test_watchdog.py
        run "vcan tier (native): fault matrix" tests/vm/run.sh -- "$PY" -m pytest tests/python/vcan/test_fault_matrix.py \
            tests/python/vcan/test_bus_errors.py
    fi
    # False alarms of the safety monitors between the ECU's first ACTIVE and each fault.
    run "fault matrix clean windows (no safety alarm)" "$PY" tests/python/tools/clean_window_alarms.py
fi

summary
exit $FAILED
