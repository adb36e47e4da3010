"""systemd's side of the sd_notify protocol and the service watchdog, for one service, where no
systemd runs (this machine, the test VM). It emulates what systemd 252 does for a unit with
Type=notify, NotifyAccess=main, WatchdogSec=, Restart=on-failure, RestartSec=:

- NOTIFY_SOCKET is an AF_UNIX datagram socket (a path in a temporary directory) with
  SO_PASSCRED; a message is taken only from the main process (NotifyAccess=main), any other
  sender's is recorded as "ignored";
- the command gets NOTIFY_SOCKET, WATCHDOG_USEC and WATCHDOG_PID (its own pid: a shell sets it
  and execs the command, so the pid stays; sd_watchdog_enabled(3) ignores the variables in a
  process whose pid is not WATCHDOG_PID);
- READY=1 ends the start; without it within TimeoutStartSec: SIGTERM, and it counts as failed;
- READY=1 and each WATCHDOG=1 (re)arm the watchdog; WATCHDOG=trigger fires it at once. When
  WatchdogSec passes without one: WatchdogSignal (SIGABRT), SIGKILL TimeoutAbortSec later;
- Restart=on-failure: after an exit status other than 0, a signal other than SIGHUP, SIGINT,
  SIGTERM, SIGPIPE, a watchdog kill or a start timeout, the command starts again RestartSec
  later (at most `max_starts` starts in all: StartLimitBurst=, counted over the whole run);
- stop() is `systemctl stop`: KillSignal (SIGTERM), SIGKILL after TimeoutStopSec; no restart.

Not emulated: WATCHDOG_USEC= overrides from the service, EXTEND_TIMEOUT_USEC=, the file
descriptor store. A core dump (SIGABRT) is turned off for the command (`ulimit -c 0`): on an
ECU systemd-coredump takes it; here it would be written into the working directory.

    wd = Watchdog.from_unit(UNIT, argv)          # WatchdogSec= etc. as deploy/ecu.service says
    wd.start()
    wd.wait("READY=1", n=1, timeout=30)
    ...
    wd.stop()
    wd.events                                    # [Event(t, n, what, detail)], t: time.monotonic()
"""

from __future__ import annotations

import json
import select
import shutil
import signal
import socket
import struct
import subprocess
import tempfile
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

from .unit import timespan_s, unit_settings

# Exit signals Restart=on-failure treats as clean (systemd.service(5)).
CLEAN_SIGNALS = {signal.SIGHUP, signal.SIGINT, signal.SIGTERM, signal.SIGPIPE}
# exec's the command with the three variables; $$ is the command's own pid after exec.
_WRAPPER = 'ulimit -c 0; s="$1"; u="$2"; shift 2; exec env NOTIFY_SOCKET="$s" WATCHDOG_USEC="$u" WATCHDOG_PID="$$" "$@"'
_UCRED = struct.Struct("3i")  # struct ucred: pid, uid, gid


@dataclass
class Event:
    t: float      # time.monotonic() when seen
    n: int        # which start of the command (1, 2, ...)
    what: str     # "start", "READY=1", "WATCHDOG=1", any other KEY=VALUE, "ignored", "watchdog",
                  # "kill", "start-timeout", "stop", "exit"
    detail: object = None  # start: pid; exit: returncode (negative: signal); watchdog: signal name


def _default_spawn(argv: list[str], n: int) -> subprocess.Popen:
    return subprocess.Popen(argv)


class Watchdog:
    def __init__(self, argv: list, *, watchdog_sec: float, restart_sec: float = 0.1,
                 start_timeout_sec: float = 90.0, timeout_abort_sec: float = 90.0,
                 timeout_stop_sec: float = 90.0, watchdog_signal: signal.Signals = signal.SIGABRT,
                 max_starts: int = 5, spawn: Callable[[list[str], int], subprocess.Popen] = _default_spawn):
        """spawn(argv, n) starts the n-th instance (a Popen; the caller may keep its output)."""
        self.argv = [str(a) for a in argv]
        self.watchdog_sec, self.restart_sec = watchdog_sec, restart_sec
        self.start_timeout_sec, self.timeout_abort_sec = start_timeout_sec, timeout_abort_sec
        self.timeout_stop_sec, self.watchdog_signal = timeout_stop_sec, watchdog_signal
        self.max_starts, self._spawn = max_starts, spawn
        self.events: list[Event] = []
        self._cond = threading.Condition()
        self._dir = Path(tempfile.mkdtemp(prefix="notify-"))
        self.socket_path = str(self._dir / "notify")
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._sock.bind(self.socket_path)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_PASSCRED, 1)
        self._sock.setblocking(False)
        self._proc: subprocess.Popen | None = None
        self.n = 0
        self._stopping = False
        self._quit = False
        self._thread = threading.Thread(target=self._run, name="watchdog-emulation", daemon=True)

    @classmethod
    def from_unit(cls, unit: Path, argv: list, **overrides) -> "Watchdog":
        """The unit's WatchdogSec=, RestartSec=, TimeoutStartSec=, TimeoutStopSec= (also the
        abort timeout, as TimeoutAbortSec= defaults to it) and WatchdogSignal=."""
        s = unit_settings(unit)
        if s.get("Type") != "notify" or s.get("NotifyAccess") != "main" or s.get("Restart") != "on-failure":
            raise ValueError(f"{unit}: emulated for Type=notify, NotifyAccess=main, Restart=on-failure only")
        kw = {"watchdog_sec": timespan_s(s["WatchdogSec"])}
        for key, arg in (("RestartSec", "restart_sec"), ("TimeoutStartSec", "start_timeout_sec"),
                         ("TimeoutStopSec", "timeout_stop_sec"), ("TimeoutStopSec", "timeout_abort_sec"),
                         ("TimeoutAbortSec", "timeout_abort_sec")):
            if key in s:
                kw[arg] = timespan_s(s[key])
        if "WatchdogSignal" in s:
            kw["watchdog_signal"] = signal.Signals[s["WatchdogSignal"]]
        kw.update(overrides)
        return cls(argv, **kw)

    # -- the caller's side --------------------------------------------------------------------
    def start(self) -> "Watchdog":
        with self._cond:
            self._launch()
        self._thread.start()
        return self

    def wait(self, what: str, n: int | None = None, timeout: float = 10.0, after: float = 0.0) -> Event:
        """The first event `what` (of start n, if given; seen after `after`), waiting up to timeout s."""
        t_end = time.monotonic() + timeout
        with self._cond:
            while True:
                for e in self.events:
                    if e.what == what and (n is None or e.n == n) and e.t >= after:
                        return e
                left = t_end - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"no {what} (start {n}) within {timeout} s; events: {self.summary()}")
                self._cond.wait(left)

    def of(self, what: str, n: int | None = None) -> list[Event]:
        with self._cond:
            return [e for e in self.events if e.what == what and (n is None or e.n == n)]

    def stop(self) -> None:
        """systemctl stop: KillSignal (SIGTERM) to the running instance, SIGKILL after
        TimeoutStopSec; no restart after it. Then the emulation ends."""
        with self._cond:
            self._stopping = True
            proc = self._proc
            if proc is not None and proc.poll() is None:
                self._event("stop", signal.SIGTERM.name)
                proc.send_signal(signal.SIGTERM)
        if proc is not None:
            try:
                proc.wait(self.timeout_stop_sec)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        t_end = time.monotonic() + 2.0
        while proc is not None and not self.of("exit", self.n) and time.monotonic() < t_end:
            time.sleep(0.01)
        self._quit = True
        if self._thread.is_alive():
            self._thread.join(5)
        self._sock.close()
        shutil.rmtree(self._dir, ignore_errors=True)

    def summary(self, t0: float | None = None) -> list:
        """The events as JSON-friendly rows, times relative to t0 (default: the first event)."""
        base = t0 if t0 is not None else (self.events[0].t if self.events else 0.0)
        return [{**asdict(e), "t": round(e.t - base, 6)} for e in list(self.events)]

    def write(self, path: Path) -> None:
        Path(path).write_text(json.dumps(self.summary(), indent=0))

    # -- systemd's side -----------------------------------------------------------------------
    def _event(self, what: str, detail=None, t: float | None = None) -> None:
        self.events.append(Event(time.monotonic() if t is None else t, self.n, what, detail))
        self._cond.notify_all()

    def _launch(self) -> None:
        self.n += 1
        argv = ["/bin/sh", "-c", _WRAPPER, "sh", self.socket_path, str(round(self.watchdog_sec * 1e6)), *self.argv]
        self._proc = self._spawn(argv, self.n)
        self._t_start = time.monotonic()
        self._ready = False
        self._wd_deadline: float | None = None
        self._abort_deadline: float | None = None
        self._failed_by: str | None = None  # "watchdog" or "start-timeout": restart whatever the exit
        self._event("start", self._proc.pid, t=self._t_start)

    def _run(self) -> None:
        restart_at: float | None = None
        while not self._quit:
            with self._cond:
                proc = self._proc
                deadlines = [d for d in (restart_at, self._wd_deadline, self._abort_deadline,
                                         None if self._ready or proc is None else self._t_start + self.start_timeout_sec)
                             if d is not None]
            timeout = min([0.01] + [max(0.0, d - time.monotonic()) for d in deadlines])
            readable, _, _ = select.select([self._sock], [], [], timeout)
            now = time.monotonic()
            with self._cond:
                if readable:
                    self._drain(now)
                if proc is not None and proc.poll() is not None:
                    self._drain(time.monotonic())  # what it sent before it died
                    self._event("exit", proc.returncode)
                    restart = self._wants_restart(proc.returncode) and self.n < self.max_starts
                    self._proc, self._wd_deadline, self._abort_deadline = None, None, None
                    restart_at = now + self.restart_sec if restart else None
                    continue
                if proc is None:
                    if restart_at is not None and now >= restart_at and not self._stopping:
                        restart_at = None
                        self._launch()
                    continue
                if self._wd_deadline is not None and now >= self._wd_deadline:
                    self._event("watchdog", self.watchdog_signal.name)
                    self._failed_by = "watchdog"
                    proc.send_signal(self.watchdog_signal)
                    self._wd_deadline, self._abort_deadline = None, now + self.timeout_abort_sec
                elif self._abort_deadline is not None and now >= self._abort_deadline:
                    self._event("kill", signal.SIGKILL.name)
                    proc.kill()
                    self._abort_deadline = None
                elif not self._ready and self._failed_by is None and now >= self._t_start + self.start_timeout_sec:
                    self._event("start-timeout", signal.SIGTERM.name)
                    self._failed_by = "start-timeout"
                    proc.send_signal(signal.SIGTERM)
                    self._abort_deadline = now + self.timeout_stop_sec

    def _wants_restart(self, rc: int) -> bool:
        if self._stopping:
            return False
        if self._failed_by is not None:
            return True
        return rc > 0 or (rc < 0 and signal.Signals(-rc) not in CLEAN_SIGNALS)

    def _drain(self, now: float) -> None:
        while True:
            try:
                data, anc, _flags, _addr = self._sock.recvmsg(4096, socket.CMSG_SPACE(_UCRED.size))
            except (BlockingIOError, OSError):
                return
            pid = next((_UCRED.unpack(d[:_UCRED.size])[0] for lvl, typ, d in anc
                        if lvl == socket.SOL_SOCKET and typ == socket.SCM_CREDENTIALS), None)
            lines = [x for x in data.decode(errors="replace").split("\n") if x]
            if self._proc is None or pid != self._proc.pid:  # NotifyAccess=main
                for x in lines:
                    self._event("ignored", f"pid {pid}: {x}", t=now)
                continue
            for x in lines:
                self._event(x, None, t=now)
                if x == "READY=1" and self._failed_by is None:
                    self._ready = True
                    self._wd_deadline = now + self.watchdog_sec
                elif x == "WATCHDOG=1" and self._failed_by is None:
                    self._wd_deadline = now + self.watchdog_sec
                elif x == "WATCHDOG=trigger" and self._failed_by is None:
                    self._wd_deadline = now
