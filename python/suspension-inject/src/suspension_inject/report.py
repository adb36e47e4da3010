"""The report of one run: report.md (expectations with measured values, the timeline, a plot of
each fault window) beside the capture (candump.log), the node logs and result.json."""

from __future__ import annotations

import json
from pathlib import Path

from .rig import ECU_STATE, SENSOR
from .runner import RunResult, result_json

VERDICT_ROWS = ("accepted", "ok (recovering)", "repeated", "counter_jump", "crc_error", "wrong_length", "out_of_range")
MARGIN_BEFORE_S, MARGIN_AFTER_S = 0.05, 0.3


def _scheduled(f) -> str:
    """When the scenario file schedules fault f."""
    if f.at_s is not None:
        return f"at {f.at_s:g} s"
    if f.after_previous_s is not None:
        return f"{f.after_previous_s:g} s after fault {f.index - 1}"
    return "-"


def _plot_window(res: RunResult, t0: float, t1: float, title: str, path: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rig, an = res.rig, res.analysis
    lo, hi = t0 - MARGIN_BEFORE_S, t1 + MARGIN_AFTER_S
    ms = lambda t: (t - t0) * 1e3  # noqa: E731
    fig, axes = plt.subplots(4, 1, figsize=(10, 9), sharex=True)
    # sensor position as the plant sent it and as the ECU's bus carried it
    for iface, style, label in ((rig.plant_if, "-", f"sent ({rig.plant_if})"), (rig.ecu_if, ".", f"received ({rig.ecu_if})")):
        pts = [(ms(f.t), f.decode().get("SprungPosition")) for f in rig.on(iface, SENSOR) if lo <= f.t <= hi]
        pts = [(x, y) for x, y in pts if y is not None]
        if pts:
            axes[0].plot(*zip(*pts), style, markersize=2, linewidth=0.8, label=label)
    axes[0].set_ylabel("SprungPosition [m]")
    axes[0].legend(loc="upper right", fontsize=7)
    cmd = [(ms(f.t), s["ControlInput"]) for f, s in an.commands if lo <= f.t <= hi]
    if cmd:
        axes[1].plot(*zip(*cmd), ".-", markersize=2, linewidth=0.6)
    axes[1].set_ylabel("command v [ControlInput]")
    st = [(ms(f.t), s["EcuState"]) for f, s in an.ecu_status if lo <= f.t <= hi]
    mode = [(ms(f.t), s["EcuMode"]) for f, s in an.commands if lo <= f.t <= hi]
    if mode:
        axes[2].plot(*zip(*mode), ".", markersize=2, label="ActuatorCommand.EcuMode")
    if st:
        axes[2].step(*zip(*st), where="post", linewidth=1.2, label="EcuStatus.EcuState")
    axes[2].set_yticks(sorted(ECU_STATE.values()), [k for k, _v in sorted(ECU_STATE.items(), key=lambda kv: kv[1])])
    axes[2].set_ylabel("ECU state")
    axes[2].legend(loc="upper right", fontsize=7)
    rows = {name: i for i, name in enumerate(VERDICT_ROWS)}
    ver = []
    for f, r in an.judged:
        if lo <= f.t <= hi:
            key = "accepted" if r.accepted else ("ok (recovering)" if r.verdict == "ok" else r.verdict)
            ver.append((ms(f.t), rows.get(key, len(rows) - 1), r.accepted))
    for accepted, color in ((True, "tab:green"), (False, "tab:red")):
        pts = [(x, y) for x, y, a in ver if a == accepted]
        if pts:
            axes[3].plot(*zip(*pts), "|", color=color, markersize=6)
    axes[3].set_yticks(range(len(VERDICT_ROWS)), VERDICT_ROWS, fontsize=7)
    axes[3].set_ylabel(f"E2E verdict ({rig.ecu_if})")
    axes[3].set_xlabel("time from the fault window's start [ms]")
    for ax in axes:
        ax.axvspan(0, ms(t1) if t1 > t0 else 0.5, color="tab:orange", alpha=0.15)
        ax.grid(True, alpha=0.3)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _cell(s: str) -> str:
    return str(s).replace("|", "\\|").replace("\n", " ")


def write(res: RunResult, plots: bool = True) -> Path:
    """Write report.md and result.json (and, with plots, a PNG per fault window) into the run's
    directory; returns report.md."""
    d = res.out_dir
    (d / "result.json").write_text(json.dumps(result_json(res), indent=1, default=str))
    sc = res.scenario
    lines = [f"# {sc.name}: {'PASS' if res.passed else 'FAIL'}", "",
             f"Scenario `{sc.path}`" + (f": {sc.description}" if sc.description else ""), "",
             f"ECU on `{res.rig.ecu_if if res.rig else sc.ecu_can}`, plant on `{res.rig.plant_if if res.rig else sc.plant_can}`"
             f"; nodes started by the run: {', '.join(sc.start) or 'none (attached)'}; plant timing "
             f"{res.rig.timing if res.rig else sc.timing}.", ""]
    if res.error:
        lines += [f"**The run broke off:** {_cell(res.error)}", ""]
    lines += ["## Expectations", "", "| | expectation | measured | why it failed |", "| --- | --- | --- | --- |"]
    for o in res.outcomes:
        lines.append(f"| {'pass' if o.passed else '**FAIL**'} | `{_cell(o.expect.label)}` | {_cell(o.measured)} | "
                     f"{_cell(o.problem)} |")
    if not res.outcomes:
        lines.append("| | (not evaluated) | | |")
    lines += ["", "## Timeline", "", "| # | fault | scheduled | started [s from fault 1] | window [ms] | note |",
              "| --- | --- | --- | --- | --- | --- |"]
    t_first = min((r.t_start for r in res.faults), default=None)
    for r in res.faults:
        win = f"{(r.t1 - r.t0) * 1e3:.1f}" if r.t0 is not None and r.t1 is not None else "-"
        f = r.fault
        lines.append(f"| {f.index} | {_cell(f.label)} | {_scheduled(f)} | {r.t_start - t_first:.3f} | {win} | "
                     f"{_cell(r.note)} |")
    if plots and res.analysis is not None and res.faults and all(r.t0 is not None and r.t1 is not None for r in res.faults):
        lines += ["", "## Fault windows", "",
                  "Sensor position (sent and received), command v, ECU state and the E2E verdict of each sensor "
                  f"frame on the ECU's bus; the fault's window shaded, {MARGIN_BEFORE_S * 1e3:.0f} ms before and "
                  f"{MARGIN_AFTER_S * 1e3:.0f} ms after it.", ""]
        for r in res.faults:
            png = d / f"fault-{r.fault.index}.png"
            try:
                _plot_window(res, r.t0, r.t1, f"{sc.name}: {r.fault.label}", png)
                lines += [f"![fault {r.fault.index}]({png.name})", ""]
            except Exception as e:  # a plot is a view of the capture, never the verdict
                lines += [f"(no plot for fault {r.fault.index}: {type(e).__name__}: {e})", ""]
    lines += ["", "## Files", ""]
    for name, what in (("candump.log", "the capture of both interfaces (candump -L)"), ("ecu.log", "the ECU's output"),
                       ("plant.log", "the plant's output"), ("events.json", "what the run did, with wall-clock times"),
                       ("result.json", "this report as data"), ("plant-trace.csv", "the plant's per-cycle trace"),
                       ("dtc.json", "the fault memory as read over UDS: at the start, after the faults, after 0x14"),
                       ("fault-memory.bin", "the ECU's persisted fault memory at its last stop")):
        if (d / name).exists():
            lines.append(f"- [`{name}`]({name}): {what}")
    path = d / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path

