"""The real plant emulator alone on vcan (through the same rig as the fault matrix): its
frames pass the DBC's E2E rules as cantools reads them, and with no ECU it reports
CMD_TIMEOUT (zero actuator force). Its sensor rate and deadline misses in this VM are recorded."""

from __future__ import annotations

import time

import pytest

from canlib.paths import ARTIFACTS
from canlib.measure import record
from suspension_inject.rig import ECU_IF, PLANT_IF, PLANT_STATE, SENSOR, Analysis, Rig, binary, scenario_path


@pytest.fixture(autouse=True)
def _needs_plant():
    if binary("plant-emulator") is None or scenario_path() is None:
        pytest.skip("plant-emulator not built (cargo build --release -p plant-emulator)")


def test_plant_alone():
    d = ARTIFACTS / "vcan" / "test_plant_alone"
    with Rig(d) as rig:
        rig.start_plant()
        rig.wait_plant("CMD_TIMEOUT", 30)
        t0 = time.time()
        rig.sleep(3.0)
        t1 = time.time()
    an = Analysis(rig)
    sensors_src = [f for f in rig.on(PLANT_IF, SENSOR) if t0 <= f.t <= t1]
    sensors_ecu_side = [(f, v) for f, v in an.sensors if t0 <= f.t <= t1]
    verdicts = {v: sum(1 for _f, x in sensors_ecu_side if x == v) for _f, v in sensors_ecu_side}
    status = [s for f, s in an.plant_status if t0 <= f.t <= t1]
    record("plant_alone", {"sensor_rate_hz": round(len(sensors_src) / (t1 - t0), 1),
                           "verdicts_on_ecu_side": verdicts,
                           "deadline_misses_mod256": status[-1]["DeadlineMisses"] if status else None})
    assert sensors_src and status
    assert set(verdicts) == {"ok"}, verdicts
    # can-gw forwarded every frame: counted over the whole capture (a window cut at t1 can hold
    # a frame on the plant's side whose forwarded copy lands just after it)
    assert len(rig.on(ECU_IF, SENSOR)) == len(rig.on(PLANT_IF, SENSOR))
    assert all(s["PlantState"] == PLANT_STATE["CMD_TIMEOUT"] and s["FlagCmdTimeout"] for s in status), status[-3:]
    assert rig.exits["plant"] == [0], rig.exits


