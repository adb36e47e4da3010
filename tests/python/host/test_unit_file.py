"""deploy/ecu.service read as systemd reads it (canlib/unit.py): its system call filter lets
through what the ECU needs (SCHED_FIFO, CPU affinity, mlockall, timerfd, ppoll, sd_notify's
socket) and not what it must not do; the filter's order rules on a made-up unit."""

from __future__ import annotations

import shutil

import pytest

from suspension_inject.dbc import REPO_ROOT
from canlib.unit import allowed_syscalls

UNIT = REPO_ROOT / "deploy" / "ecu.service"

pytestmark = pytest.mark.skipif(shutil.which("systemd-analyze") is None,
                                reason="systemd-analyze missing (scripts/setup.sh installs systemd)")

NEEDED = {"sched_setscheduler", "sched_setaffinity", "mlockall", "timerfd_create", "timerfd_settime", "ppoll",
          "socket", "bind", "sendto", "recvmsg", "ioctl", "setsockopt", "prctl", "clock_nanosleep", "clone3", "futex"}
REFUSED = {"setuid", "chown", "capset", "setpriority", "setrlimit", "sched_setattr", "mount", "reboot", "init_module",
           "ptrace", "settimeofday", "swapon", "iopl", "kexec_load"}


def test_the_ecu_unit_allows_what_the_ecu_needs_and_nothing_it_must_not_do():
    allowed = allowed_syscalls(UNIT)
    assert NEEDED <= allowed, NEEDED - allowed
    assert not REFUSED & allowed, REFUSED & allowed


def test_filter_assignments_apply_in_order(tmp_path):
    unit = tmp_path / "x.service"
    unit.write_text("[Service]\nSystemCallFilter=@system-service\nSystemCallFilter=~@resources\n"
                    "SystemCallFilter=sched_setscheduler\n[Install]\nSystemCallFilter=~sched_setscheduler\n")
    allowed = allowed_syscalls(unit)
    assert "sched_setscheduler" in allowed and "sched_setaffinity" not in allowed and "read" in allowed
    unit.write_text("[Service]\nSystemCallFilter=~@mount\n")
    with pytest.raises(ValueError):
        allowed_syscalls(unit)
