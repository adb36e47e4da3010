"""Analysis.rejected_between (suspension_inject.rig): EcuStatus.RejectedFrames is a count modulo 256
per ECU process; the frames rejected in a window sum its steps and restart at a new process."""

from __future__ import annotations

from types import SimpleNamespace

from suspension_inject.rig import Analysis


class _Capture:
    rejected_between = Analysis.rejected_between

    def __init__(self, status, starts):
        self.ecu_status = [(SimpleNamespace(t=t), {"RejectedFrames": v}) for t, v in status]
        self._starts = starts

    def ecu_alive(self):
        return [(a, a + 1.0) for a in self._starts]


def test_wraps_modulo_256():
    cap = _Capture([(0.0, 250), (0.01, 253), (0.02, 2), (0.03, 2)], starts=[0.0])
    assert cap.rejected_between(0.005, 1.0) == 8


def test_a_restarted_ecu_counts_from_zero():
    # the first process's final status comes after its signal (1.5 s), the second starts at 1.99 s
    cap = _Capture([(0.0, 7), (0.01, 9), (1.5, 9), (2.0, 0), (2.01, 3)], starts=[0.0, 1.99])
    assert cap.rejected_between(0.005, 3.0) == 5


def test_none_without_a_status_before_the_window():
    cap = _Capture([(0.0, 7), (0.01, 9)], starts=[0.0])
    assert cap.rejected_between(-1.0, 3.0) is None
