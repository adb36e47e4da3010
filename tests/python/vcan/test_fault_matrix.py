"""The fault matrix of issues 6 and 18 against the real ECU and plant binaries on vcan, run
from the scenario files in scenarios/faults/ (one test per file, suspension_inject.runner).

Each scenario starts both nodes (plant on vcan1, ECU on vcan0, can-gw between them), waits for
RUNNING / ACTIVE, plays its faults, and judges the candump capture (kept with the run's
report.md and result.json in tests/artifacts/vcan/<test>/). Its expectations are issue 6's
criteria (suspension_inject.criteria states them in full): no command computed from an invalid
or stale sensor frame; SAFE within T_safe + one cycle when valid data stops; ACTIVE again within
3 s after the fault; the plant at zero force within its command timeout when commands stop; no
crash; detection where the fault must be detected; and each row's own (the flood's bus load, the
plant's spoof flag, issue 18's SAFE with its reason, no command from a forged or rewritten frame,
the true RMS sprung acceleration not above passive's), and issue 14's: the DTCs the ECU stored
(read over UDS after the faults: code, status bits, snapshot, or none confirmed; then cleared
and read empty). T_safe, the cycle and the command timeout are the DBC's E2ETimeoutMs /
GenMsgCycleTime.

Timing: CI runs this in the steady-clock VM (tests/vm/run.sh --steady-clock; scripts/test.sh),
whose guest clock counts emulated instructions, so the host's stalls do not show in guest time:
there both nodes run in real time and the ECU runs car.toml's own supervision values (only its
SCHED_FIFO priority is set; the scenarios' ecu_config_tuning = "test-tier",
suspension_inject.rig.ecu_config). In the default two-vCPU VM, and natively unless
CANTEST_TIMING=realtime is set, the plant runs in lockstep (tests/python/scenarios/vcan-faults.toml)
and the ECU's frame age and missed-cycle slack are raised: that VM's guest clock runs on through
multi-ms emulator stalls (tests/vm/stall-probe.sh measures them).
"""

from __future__ import annotations

import time

import pytest

from canlib.measure import record
from canlib.paths import ARTIFACTS
from canlib.report import record_fault
from suspension_inject import report, runner
from suspension_inject.paths import REPO_ROOT
from suspension_inject.rig import Analysis, Rig, missing_prerequisites
from suspension_inject.scenario import load

pytestmark = pytest.mark.faults

START_S = 30.0  # the VM is slow to start processes
SCENARIOS = sorted((REPO_ROOT / "scenarios" / "faults").glob("*.toml"))


@pytest.fixture(autouse=True)
def _needs_nodes():
    why = missing_prerequisites()
    if why:
        pytest.skip(f"fault matrix needs the real nodes: {why}")


@pytest.fixture
def artifact_dir(request):
    d = ARTIFACTS / "vcan" / request.node.name.replace("/", "_").replace("[", "-").replace("]", "")
    d.mkdir(parents=True, exist_ok=True)
    for f in d.glob("*"):
        f.unlink()
    return d


def _started(rig: Rig):
    rig.start()
    rig.wait_plant("RUNNING", START_S)
    rig.wait_ecu("ACTIVE", START_S)
    rig.sleep(0.5)


@pytest.mark.parametrize("path", SCENARIOS, ids=[p.stem for p in SCENARIOS])
def test_fault_scenario(artifact_dir, path):
    """Every expectation of the scenario file holds (the row goes to the fault-matrix table;
    the report without plots to the artifact directory: plotting 22 windows in the emulated VM
    would add minutes; suspension-inject run draws them)."""
    sc = load(path)
    res = runner.run(sc, artifact_dir)
    record_fault(res.row)
    report.write(res, plots=False)
    problems = [f"{o.expect.kind}: {o.problem}" for o in res.outcomes if not o.passed]
    if res.error:
        problems.append(res.error)
    (artifact_dir / "verdict.txt").write_text("\n".join(problems) or "pass")
    assert res.passed, res.row["note"]


def test_fault_scenarios_cover_the_matrix():
    """The scenario library holds issue 6's 18 rows and issue 18's 4 (a file lost is a row lost)."""
    assert len(SCENARIOS) == 22, [p.stem for p in SCENARIOS]


def test_reaction_latency(artifact_dir):
    """ECU reaction latency on vcan0 (sensor frame in -> command out, candump timestamps) over
    5 s of clean running, recorded beside the kernel round trips of this same VM run."""
    with Rig(artifact_dir) as rig:
        _started(rig)
        t0 = time.time()
        rig.sleep(5.0)
        t1 = time.time()
    an = Analysis(rig)
    lat = an.reaction_latency(t0, t1)
    valid = [f for f, v in an.sensors if v == "ok" and t0 <= f.t <= t1]
    rate = len(valid) / (t1 - t0)
    record("ecu_reaction_latency", {**lat, "sensor_rate_hz": round(rate, 1)})
    assert lat["n"] > 0.5 * len(valid), lat
    assert not an.commands_from_bad_frames()
