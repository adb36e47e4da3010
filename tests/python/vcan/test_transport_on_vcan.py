"""can-transport's own tests that need a real (v)can interface, run where vcan0 exists: its
library test binary with CAN_TEST_IFACE=vcan0 (on the host those tests print SKIPPED and pass).
They check both deadline waits of the real-time transport (ppoll, and the blocking read that a
per-thread timer signal interrupts): never back before the deadline, never ended by the read
backstop, frames sent from another thread returned with their kernel stamps.

The binary is CANTEST_TRANSPORT_TESTS (scripts/test.sh sets it from `cargo test --no-run`), else
the newest can_transport test binary under target/ (built by `cargo test`).
Artifacts: tests/artifacts/vcan/test_transport_on_vcan/output.txt.
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

from canlib.paths import ARTIFACTS
from suspension_inject.dbc import REPO_ROOT
from suspension_inject.rig import ECU_IF

TESTS = ("each_wait_ends_at_its_deadline_never_before_and_never_by_the_backstop",
         "each_wait_returns_a_frame_sent_before_its_deadline_with_its_kernel_stamp",
         "vcan_round_trip_with_filters")


def transport_test_binary() -> Path:
    given = os.environ.get("CANTEST_TRANSPORT_TESTS")
    if given:
        return Path(given)
    found = [p for p in (REPO_ROOT / "target").glob("*/deps/can_transport-*")
             if p.suffix == "" and os.access(p, os.X_OK)]
    if not found:
        pytest.fail("no can_transport test binary under target/: run `cargo test -p can-transport --no-run`")
    return max(found, key=lambda p: p.stat().st_mtime)


def test_transport_deadline_waits_and_round_trip_pass_on_vcan():
    exe = transport_test_binary()
    out_dir = ARTIFACTS / "vcan" / "test_transport_on_vcan"
    out_dir.mkdir(parents=True, exist_ok=True)
    r = subprocess.run([str(exe), "--exact", "--test-threads=1", "--nocapture",
                        *(f"{m}::tests::{t}" for m, t in
                          (("blocking", TESTS[0]), ("blocking", TESTS[1]), ("socketcan_transport", TESTS[2])))],
                       env={**os.environ, "CAN_TEST_IFACE": ECU_IF}, capture_output=True, text=True, timeout=300)
    text = r.stdout + r.stderr
    (out_dir / "output.txt").write_text(f"{exe}\n{text}")
    assert r.returncode == 0, text
    assert "SKIPPED" not in text, text
    assert "3 passed" in text, text
