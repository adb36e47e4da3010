"""Helpers for the UDS tests (udsoncan)."""

from __future__ import annotations

import time


def wait_until_serving(node, make_client, timeout_s: float = 30.0):
    """Waits until the ECU of `node` answers a TesterPresent on a client from `make_client()`
    (its diagnostic thread is up); re-raises the last error if the node died or the time ran
    out."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with make_client() as c:
                c.tester_present()
            return
        except Exception:
            if not node.alive() or time.monotonic() > deadline:
                raise
            time.sleep(0.2)
