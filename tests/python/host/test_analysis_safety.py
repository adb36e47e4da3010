"""Analysis (suspension_inject.rig) on synthetic captures: the issue-18 rules. SAFE commands that ramp
|v| toward 0 are legitimate, growing ones are not; only E2E-accepted frames count as valid;
frames on the ECU's side the plant never sent are foreign, and commands computed from them are
found; the plant trace's true sprung acceleration is matched to the capture by sensor values."""

from __future__ import annotations

import csv

from suspension_inject.capture import Frame
from suspension_inject.dbc import e2e_spec, message
from suspension_inject.rig import COMMAND, ECU_IF, ECU_MODE, PLANT_IF, SENSOR, Analysis, Rig

SENS, CMD = e2e_spec(SENSOR), e2e_spec(COMMAND)
CYCLE = SENS.cycle_ms / 1000.0


class _Rig:
    on = Rig.on
    ecu_if, plant_if = ECU_IF, PLANT_IF

    def __init__(self, frames, d=None):
        self.frames = sorted(frames, key=lambda f: f.t)
        self.dir = d
        self.events = []


def _sensor(k, pos=0.001, acc=0.1, counter=None):
    return SENS.encode({"SprungPosition": pos, "SprungAccel": acc}, counter=k if counter is None else counter)


def _cmd(t, mode, echo, v, k):
    data = CMD.encode({"EcuMode": ECU_MODE[mode], "SensorCounterEcho": echo & SENS.counter_mask, "ControlInput": v},
                      counter=k)
    return Frame(t, ECU_IF, CMD.frame_id, data)


def _clean(n):
    """n sensor frames on both sides, each answered by an ACTIVE command 0.2 ms later."""
    out = []
    for k in range(n):
        t = k * CYCLE
        data = _sensor(k, acc=0.1 + 1e-4 * k)
        out += [Frame(t - 1e-5, PLANT_IF, SENS.frame_id, data), Frame(t, ECU_IF, SENS.frame_id, data),
                _cmd(t + 2e-4, "ACTIVE", k, 10.0, k)]
    return out


def test_safe_commands_ramping_toward_zero_are_not_violations():
    frames = _clean(5)
    t = 5 * CYCLE
    frames += [_cmd(t + i * CYCLE, "SAFE", 4, v, 5 + i) for i, v in enumerate([6.0, 2.0, 0.0, 0.0])]
    assert Analysis(_Rig(frames)).commands_from_bad_frames() == []


def test_safe_command_whose_magnitude_grows_or_flips_sign_is_a_violation():
    t = 5 * CYCLE
    grows = _clean(5) + [_cmd(t, "SAFE", 4, 6.0, 5), _cmd(t + CYCLE, "SAFE", 4, 8.0, 6)]
    bad = Analysis(_Rig(grows)).commands_from_bad_frames()
    assert [b["v"] for b in bad] == [8.0], bad
    flips = _clean(5) + [_cmd(t, "SAFE", 4, -2.0, 5)]
    assert [b["v"] for b in Analysis(_Rig(flips)).commands_from_bad_frames()] == [-2.0]
    from_zero = _clean(5) + [_cmd(t, "SAFE", 4, 0.0, 5), _cmd(t + CYCLE, "SAFE", 4, 1.0, 6)]
    assert [b["v"] for b in Analysis(_Rig(from_zero)).commands_from_bad_frames()] == [1.0]


def test_a_command_from_a_frame_of_verdict_ok_but_not_accepted_is_a_violation():
    # counter stuck for more than E2EMaxCounterErrors frames: the stream is invalid, and the
    # next in-sequence frame is verdict ok but not accepted (recovering)
    assert SENS.ok_frames_to_recover > 1
    frames = _clean(3)
    k = 3
    for i in range(SENS.max_counter_errors + 2):
        t = (k + i) * CYCLE
        frames.append(Frame(t, ECU_IF, SENS.frame_id, _sensor(2, counter=2)))
    t = (k + SENS.max_counter_errors + 2) * CYCLE
    frames += [Frame(t, ECU_IF, SENS.frame_id, _sensor(3)), _cmd(t + 2e-4, "ACTIVE", 3, 10.0, 9)]
    an = Analysis(_Rig(frames))
    assert [r.verdict for _f, r in an.judged][-1] == "ok" and not an.judged[-1][1].accepted
    assert [b["echo"] for b in an.commands_from_bad_frames()] == [3]
    assert t not in an.valid_sensor_times()


def test_foreign_frames_and_the_commands_computed_from_them():
    frames = _clean(4)
    t = 4 * CYCLE
    genuine = _sensor(4)
    forged = _sensor(5, pos=0.0)  # counter + 1, right after the genuine one
    frames += [Frame(t - 1e-5, PLANT_IF, SENS.frame_id, genuine), Frame(t, ECU_IF, SENS.frame_id, genuine),
               Frame(t + 1e-4, ECU_IF, SENS.frame_id, forged), _cmd(t + 3e-4, "ACTIVE", 5, 10.0, 4),
               _cmd(t + 4e-4, "SAFE", 5, 5.0, 5)]
    an = Analysis(_Rig(frames))
    foreign = an.foreign_sensor_frames()
    assert [f.data for f in foreign] == [forged]
    cmds = an.commands_from(foreign, t)
    assert [(c["echo"], c["v"]) for c in cmds] == [(5, 10.0)], "the SAFE ramp command is not counted"
    assert an.commands_from(foreign, t + 3e-4) == []
    assert an.commands_from([], t) == []


def test_true_rms_is_taken_from_the_trace_rows_that_match_the_capture(tmp_path):
    msg = message(SENSOR)
    pos, acc = msg.get_signal_by_name("SprungPosition"), msg.get_signal_by_name("SprungAccel")
    frames = _clean(50)
    lead = 7  # the trace has 7 cycles before the capture's first frame
    with open(tmp_path / "plant-trace.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t_s", "sprung_accel_mps2", "sensor_position_m", "sensor_accel_mps2"])
        for i in range(lead + 50):
            k = i - lead
            true = 1.0 if 10 <= k < 20 else 0.0
            w.writerow([i * CYCLE, true, round(0.001 / pos.scale) * pos.scale,
                        round((0.1 + 1e-4 * k) / acc.scale) * acc.scale])
    an = Analysis(_Rig(frames, tmp_path))
    got = an.true_sprung_rms(10 * CYCLE - 2e-5, 20 * CYCLE - 1e-3)
    assert got["n"] == 10 and abs(got["rms"] - 1.0) < 1e-12, got
    got = an.true_sprung_rms(10 * CYCLE - 2e-5, 30 * CYCLE - 1e-3)
    assert abs(got["rms"] - (0.5 ** 0.5)) < 1e-12, got
    assert "error" in Analysis(_Rig(frames, tmp_path / "none")).true_sprung_rms(0, 1)
