"""The systemd watchdog emulation (canlib/watchdog.py) against a tiny Python service: pings keep
it running, a stall is aborted with SIGABRT and restarted, an ignored SIGABRT ends in SIGKILL,
no READY=1 is a start timeout, the exit status decides the restart, only the main process may
notify, and the settings come from deploy/ecu.service."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest

from suspension_inject.dbc import REPO_ROOT
from canlib.unit import timespan_s, unit_settings
from canlib.watchdog import Watchdog

UNIT = REPO_ROOT / "deploy" / "ecu.service"
# Scheduling slack on a loaded 2-core host: the child's pings and the emulation's own wake-ups.
SLACK = 0.25

# The service: sd_notify over $NOTIFY_SOCKET, as sd_notify(3) sends it.
SERVICE = r"""
import os, signal, socket, sys, time
mode, args = sys.argv[1], [float(a) for a in sys.argv[2:]]
def notify(msg):
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.sendto(msg.encode(), os.environ["NOTIFY_SOCKET"])
    s.close()
signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
notify(f"STATUS=WATCHDOG_PID={os.environ.get('WATCHDOG_PID')} pid={os.getpid()} "
       f"WATCHDOG_USEC={os.environ.get('WATCHDOG_USEC')}")
if mode == "no-ready":
    while True: time.sleep(1)
if mode == "ignore-abort":
    signal.signal(signal.SIGABRT, signal.SIG_IGN)
notify("READY=1")
if mode == "exit":
    time.sleep(0.1); sys.exit(int(args[0]))
if mode == "foreign":  # a child process pings, the main process never does
    if os.fork() == 0:
        while True: notify("WATCHDOG=1"); time.sleep(0.05)
    while True: time.sleep(1)
period, stall_after = (args + [-1.0])[:2] if mode == "ping" else (0.05, 0.0)  # ping PERIOD [STALL_AFTER]
t0 = time.monotonic()
while stall_after < 0 or time.monotonic() - t0 < stall_after:
    notify("WATCHDOG=1"); time.sleep(period)
while True: time.sleep(1)  # stuck: alive, no progress
"""


def service(mode: str, *args) -> list[str]:
    return [sys.executable, "-c", SERVICE, mode, *map(str, args)]


def quiet(argv, n):
    return subprocess.Popen(argv, stdout=subprocess.DEVNULL)


@pytest.fixture
def run():
    made = []

    def make(argv, **kw):
        wd = Watchdog(argv, **{"restart_sec": 0.2, "spawn": quiet, **kw})
        made.append(wd)
        return wd.start()

    yield make
    for wd in made:
        wd.stop()


def test_pings_keep_a_healthy_service_running_and_it_gets_its_own_pid(run):
    wd = run(service("ping", 0.05), watchdog_sec=0.4)
    ready = wd.wait("READY=1", n=1, timeout=10)
    time.sleep(1.5)
    pings = [e.t for e in wd.of("WATCHDOG=1") if e.t > ready.t]
    assert wd.of("watchdog") == [] and len(wd.of("start")) == 1, wd.summary()
    assert len(pings) >= 10, wd.summary()
    status = wd.of("STATUS=" + f"WATCHDOG_PID={wd.of('start')[0].detail} pid={wd.of('start')[0].detail} "
                   "WATCHDOG_USEC=400000")
    assert status, wd.summary()
    wd.stop()
    assert [e.detail for e in wd.of("exit")] == [0] and len(wd.of("start")) == 1, wd.summary()


def test_a_stalled_service_is_aborted_within_watchdogsec_and_restarted(run):
    wd = run(service("ping", 0.05, 0.5), watchdog_sec=0.4, max_starts=2)
    abort = wd.wait("watchdog", n=1, timeout=10)
    last_ping = wd.of("WATCHDOG=1", n=1)[-1]
    assert abort.detail == "SIGABRT"
    assert 0.4 <= abort.t - last_ping.t <= 0.4 + SLACK, wd.summary()
    exit1 = wd.wait("exit", n=1, timeout=5)
    assert exit1.detail == -signal.SIGABRT and exit1.t >= abort.t
    start2 = wd.wait("start", n=2, timeout=5)
    assert 0.2 <= start2.t - exit1.t <= 0.2 + SLACK, wd.summary()
    wd.wait("READY=1", n=2, timeout=10)
    wd.wait("WATCHDOG=1", n=2, timeout=5)
    wd.wait("watchdog", n=2, timeout=10)  # the same command stalls again ...
    wd.wait("exit", n=2, timeout=5)
    time.sleep(0.2 + SLACK * 2)
    assert len(wd.of("start")) == 2, wd.summary()  # ... and max_starts is reached


def test_an_ignored_sigabrt_ends_in_sigkill_after_the_abort_timeout(run):
    wd = run(service("ignore-abort"), watchdog_sec=0.3, timeout_abort_sec=0.3, max_starts=1)
    abort = wd.wait("watchdog", n=1, timeout=10)
    kill = wd.wait("kill", n=1, timeout=5)
    assert 0.3 <= kill.t - abort.t <= 0.3 + SLACK, wd.summary()
    assert wd.wait("exit", n=1, timeout=5).detail == -signal.SIGKILL


def test_no_ready_is_a_start_timeout_and_restarted(run):
    wd = run(service("no-ready"), watchdog_sec=0.3, start_timeout_sec=0.8, max_starts=2)
    start = wd.wait("start", n=1)
    timeout = wd.wait("start-timeout", n=1, timeout=10)
    assert 0.8 <= timeout.t - start.t <= 0.8 + SLACK
    # it exited 0 on SIGTERM, and is restarted anyway: the start failed
    assert wd.wait("exit", n=1, timeout=5).detail == 0
    wd.wait("start", n=2, timeout=5)
    assert wd.of("watchdog") == [], wd.summary()  # the watchdog is armed by READY=1 only


@pytest.mark.parametrize("status,starts", [(0, 1), (3, 2)])
def test_the_exit_status_decides_the_restart(run, status, starts):
    wd = run(service("exit", status), watchdog_sec=2.0, max_starts=2)
    wd.wait("exit", n=starts, timeout=10)
    time.sleep(0.2 + SLACK * 2)
    assert len(wd.of("start")) == starts and {e.detail for e in wd.of("exit")} == {status}, wd.summary()


def test_only_the_main_process_may_notify(run):
    wd = run(service("foreign"), watchdog_sec=0.4, max_starts=1)
    ready = wd.wait("READY=1", n=1, timeout=10)
    abort = wd.wait("watchdog", n=1, timeout=10)
    assert 0.4 <= abort.t - ready.t <= 0.4 + SLACK, wd.summary()
    assert wd.of("WATCHDOG=1") == [] and any("WATCHDOG=1" in e.detail for e in wd.of("ignored")), wd.summary()


def test_settings_come_from_the_unit():
    wd = Watchdog.from_unit(UNIT, ["true"])
    s = unit_settings(UNIT)
    try:
        assert wd.watchdog_sec == timespan_s(s["WatchdogSec"]) > 0
        assert wd.restart_sec == timespan_s(s["RestartSec"])
        assert wd.timeout_abort_sec == wd.timeout_stop_sec == timespan_s(s["TimeoutStopSec"])
        assert wd.start_timeout_sec == timespan_s(s["TimeoutStartSec"])
    finally:
        wd.stop()


@pytest.mark.parametrize("text,s", [("500ms", 0.5), ("2", 2.0), ("10s", 10.0), ("1min 30s", 90.0), ("250us", 250e-6)])
def test_timespan(text, s):
    assert timespan_s(text) == pytest.approx(s)


@pytest.mark.parametrize("text", ["", "5 parsecs", "ms", "1.5.2s"])
def test_timespan_refuses(text):
    with pytest.raises((ValueError, KeyError)):
        timespan_s(text)
