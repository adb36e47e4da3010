"""A stuck control loop is noticed and the ECU restarted: the real ECU binary on vcan0 under the
emulation of systemd's watchdog (canlib/watchdog.py; no systemd runs in the VM), with
deploy/ecu.service's own WatchdogSec=, RestartSec=, TimeoutStopSec=.

The ECU runs alone (no sensor frames: its loop ticks every period anyway). It must send READY=1
and then WATCHDOG=1 every quarter of WATCHDOG_USEC (rt-shell's Notifier) while the loop runs.
With `--stall-control-after-ms N` its control thread stops making progress N ms after the loop
starts (it sleeps; the process and its other threads live on): the pings stop, the watchdog
sends SIGABRT WatchdogSec after the last one, the ECU dies of it, is started again RestartSec
later, and the new process sends READY=1 and pings again. SIGTERM then stops it cleanly (exit 0).
Artifacts: tests/artifacts/vcan/test_watchdog/ (ecu.log of both processes, watchdog-events.json).
"""

from __future__ import annotations

import signal
import statistics
import time

import pytest

from canlib.paths import ARTIFACTS
from suspension_inject.dbc import REPO_ROOT
from canlib.measure import record
from suspension_inject.rig import ECU_IF, Node, binary
from canlib.watchdog import Watchdog

UNIT = REPO_ROOT / "deploy" / "ecu.service"
CONFIG = REPO_ROOT / "ecu" / "config" / "car.toml"
STALL_MS = 3000
START_S = 30.0     # the VM is slow to start processes (TimeoutStartSec= is for an ECU)
MARGIN_S = 0.25    # the guest's and the emulation's scheduling
HEALTHY_S = 1.0    # how long the restarted ECU is watched pinging


@pytest.fixture(autouse=True)
def _needs_ecu():
    if binary("ecu") is None:
        pytest.skip("target/*/ecu not built (cargo build --release -p ecu)")


def _intervals(events) -> list[float]:
    return [b.t - a.t for a, b in zip(events, events[1:])]


def test_stalled_control_loop_is_aborted_and_restarted():
    d = ARTIFACTS / "vcan" / "test_watchdog"
    d.mkdir(parents=True, exist_ok=True)
    for f in d.glob("*"):
        f.unlink()
    nodes: list[Node] = []

    def spawn(argv, n):
        nodes.append(Node(f"ecu-{n}", argv, d / "ecu.log"))
        return nodes[-1].proc

    argv = [binary("ecu"), "--can", ECU_IF, "--config", CONFIG, "--stall-control-after-ms", STALL_MS]
    wd = Watchdog.from_unit(UNIT, argv, spawn=spawn, start_timeout_sec=START_S, max_starts=2)
    ping_every = wd.watchdog_sec / 4
    try:
        wd.start()
        ready1 = wd.wait("READY=1", n=1, timeout=START_S)
        abort = wd.wait("watchdog", n=1, timeout=STALL_MS / 1000 + wd.watchdog_sec + START_S)
        exit1 = wd.wait("exit", n=1, timeout=wd.timeout_abort_sec + 5)
        start2 = wd.wait("start", n=2, timeout=wd.restart_sec + 5)
        ready2 = wd.wait("READY=1", n=2, timeout=START_S)
        time.sleep(max(0.0, ready2.t + HEALTHY_S - time.monotonic()))
        healthy_end = time.monotonic()
    finally:
        wd.stop()
        for node in nodes:
            node.stop()
        wd.write(d / "watchdog-events.json")
    start1 = wd.of("start", 1)[0]
    pings1 = [e for e in wd.of("WATCHDOG=1", 1) if e.t >= ready1.t]
    pings2 = [e for e in wd.of("WATCHDOG=1", 2) if ready2.t <= e.t <= healthy_end]
    gaps1 = _intervals(pings1)
    record("watchdog", {
        "watchdog_sec": wd.watchdog_sec, "stall_after_ms": STALL_MS,
        "start_to_ready_ms": round((ready1.t - start1.t) * 1e3, 1),
        "pings_before_stall": len(pings1),
        "ping_interval_ms": {"p50": round(statistics.median(gaps1) * 1e3, 1) if gaps1 else None,
                             "min": round(min(gaps1) * 1e3, 1) if gaps1 else None,
                             "max": round(max(gaps1) * 1e3, 1) if gaps1 else None},
        "last_ping_to_sigabrt_ms": round((abort.t - pings1[-1].t) * 1e3, 1) if pings1 else None,
        "sigabrt_to_exit_ms": round((exit1.t - abort.t) * 1e3, 1),
        "exit_to_restart_ms": round((start2.t - exit1.t) * 1e3, 1),
        "restart_to_ready_ms": round((ready2.t - start2.t) * 1e3, 1),
        "pings_after_restart": len(pings2),
    })
    summary = wd.summary()
    # only the main process notified, and nothing timed out but the stalled loop
    assert not wd.of("ignored") and not wd.of("start-timeout") and not wd.of("kill"), summary
    # the loop ran and pinged a quarter WatchdogSec apart until it stalled
    assert len(pings1) >= 2, summary
    assert 0.8 * ping_every <= statistics.median(gaps1) <= 1.5 * ping_every, gaps1
    assert max(gaps1) < wd.watchdog_sec, gaps1
    assert pings1[-1].t >= start1.t + STALL_MS / 1000 - ping_every - MARGIN_S, (start1, pings1[-1])
    # the watchdog noticed: SIGABRT WatchdogSec after the last ping, and that signal ended it
    assert abort.detail == "SIGABRT" and abort.t >= start1.t + STALL_MS / 1000, summary
    assert wd.watchdog_sec <= abort.t - pings1[-1].t <= wd.watchdog_sec + MARGIN_S, summary
    assert exit1.detail == -signal.SIGABRT, summary  # alive until then, not crashed, not exited
    # restarted RestartSec later; the new process is ready and pings again
    assert wd.restart_sec <= start2.t - exit1.t <= wd.restart_sec + MARGIN_S, summary
    assert len(pings2) >= HEALTHY_S / ping_every / 2, summary
    assert not wd.of("watchdog", 2), summary
    # stopped like `systemctl stop`: SIGTERM, SAFE, exit 0; nothing started after it
    assert [e.detail for e in wd.of("exit", 2)] == [0], summary
    assert len(wd.of("start")) == 2, summary
