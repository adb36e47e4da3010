#!/usr/bin/env python3
"""Latency as a measured tool (scripts/latency.sh runs it; see tests/python/README.md).

    latency.py measure --raw DIR [--duration S] [--samples N] [--cyclictest-loops N]
        inside the VM (tests/vm/run.sh), one run: two phases, idle and loaded (stress-ng --cpu N
        --vm N --vm-bytes 128M with N the CPUs, and the fault matrix's 95 % unknown-id flood,
        `canproto flood`, on vcan0), each measuring
          1. the kernel one-way send-to-receive time (canlib.measure.kernel_one_way, this process
             at SCHED_FIFO),
          2. the native echo (`canproto echo` at SCHED_FIFO, canlib.measure.native_echo),
          3. the real-time closed loop (ecu + plant-emulator on vcan0, canlib.measure.
             realtime_closed_loop) for S seconds, with `ecu --latency-report` when the ECU has it,
          4. cyclictest (-m -p 90 -i 1000 -S -h, SCHED_FIFO, mlockall) for the kernel's own
             scheduling latency;
        the raw figures and captures go to DIR/<phase>/.
    latency.py report --raw DIR --json FILE --png FILE [--wall-s S]
        on the host: judges DIR (reaction times from the candump stamps, suspension_inject.rig.Analysis),
        prints the table and the ratios, writes FILE.json and the histogram FILE.png.
    latency.py compare --dir tests/artifacts/latency --md docs/LATENCY.md
        the Markdown table of every run's JSON there.

The VM is emulated (TCG): its microseconds are emulated time on a shared host, so the figures
are meant as ratios within one run (ECU against the kernel's own path in the same VM, loaded
against idle), not as what hardware would do.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from suspension_inject.capture import read_log  # noqa: E402
from suspension_inject.dbc import REPO_ROOT  # noqa: E402
from canlib.measure import ECHO_WAITS, Captured, kernel_one_way, native_echo, realtime_closed_loop, sched_fifo  # noqa: E402
from suspension_inject.rig import (COMMAND, ECU_MODE, ECU_STATUS, RT_PRIO, SENSOR, STEADY_CLOCK, Analysis,  # noqa: E402
                        fifo_prefix)
from suspension_inject.stats import percentile  # noqa: E402
from suspension_inject.paths import binary  # noqa: E402

PHASES = ("idle", "loaded")


def phase_duration(args, phase: str) -> float:
    """Seconds of road of a phase's closed loop: `--loaded-duration` for the loaded one if given."""
    if phase == "loaded" and getattr(args, "loaded_duration", None):
        return args.loaded_duration
    return args.duration
FLOOD_ID = 0x7FE  # no node sends or reads it (the fault matrix's unknown id)
FLOOD_LOAD = 0.95
FLOOD_CHUNK_S = 10.0  # `canproto flood` prints its totals at its end: run in chunks, each reports
CYCLICTEST_HIST_US = 20000
# The one-way time is measured in blocks, each with fresh sockets: in the steady-clock VM its
# p50 is bimodal per block (one VM run can show both modes; docs/LATENCY.md), so one block
# alone can land in either mode; the blocks' p50s are kept.
ONE_WAY_BLOCKS = 4
# The driver's own priority while it measures the kernel path and drives the echo: below the
# echo's and the ECU's (RT_PRIO), above the load (SCHED_OTHER), so on one vCPU the echo still
# preempts it at once and stress-ng cannot delay its sends.
DRIVER_PRIO = max(1, RT_PRIO - 10)
# candump of the closed loop: below the nodes, above the load (see realtime_closed_loop)
CAPTURE_PRIO = max(1, RT_PRIO - 20)

ROW_ONE_WAY = "kernel one-way"
ROW_ECHO = "native echo"
ROW_ECU = "ECU reaction (candump)"
ROW_ECU_OWN = "ECU reaction (own)"
ROW_CYCLIC = "cyclictest"


def log(msg: str):
    print(f"latency: {msg}", flush=True)


# -- statistics ---------------------------------------------------------------------------------
def dist_us(values_s) -> dict:
    us = [x * 1e6 for x in values_s]
    return {"n": len(us), "p50_us": percentile(us, 50), "p99_us": percentile(us, 99),
            "p999_us": percentile(us, 99.9), "max_us": max(us) if us else None}


def from_own(p: dict | None) -> dict | None:
    """An `ecu --latency-report` percentile block ({count, p50, p99, p999, max} in us)."""
    if not isinstance(p, dict) or not p.get("count"):
        return None
    return {"n": p.get("count"), "p50_us": p.get("p50"), "p99_us": p.get("p99"), "p999_us": p.get("p999"),
            "max_us": p.get("max")}


def parse_cyclictest(text: str) -> dict:
    """cyclictest -h output: the histogram (1 us bins, one column per thread) summed over the
    threads; overflows (beyond the histogram) counted at the largest thread maximum."""
    bins: dict[int, int] = {}
    mx, overflows = None, 0
    for line in text.splitlines():
        m = re.match(r"^(\d{6})\s+(.*)$", line)
        if m:
            n = sum(int(c) for c in m.group(2).split())
            if n:
                bins[int(m.group(1))] = bins.get(int(m.group(1)), 0) + n
        elif line.startswith("# Max Latencies:"):
            mx = max(int(x) for x in line.split(":")[1].split())
        elif line.startswith("# Histogram Overflows:"):
            overflows = sum(int(x) for x in line.split(":")[1].split())
    total = sum(bins.values()) + overflows
    if not total:
        return {"n": 0, "p50_us": None, "p99_us": None, "p999_us": None, "max_us": mx, "overflows": overflows}
    cum = sorted(bins.items())

    def q(frac):
        k = max(1, int(round(frac * total + 0.5)))  # nearest rank, as suspension_inject.stats.percentile
        acc = 0
        for v, n in cum:
            acc += n
            if acc >= k:
                return float(v)
        return float(mx if mx is not None else CYCLICTEST_HIST_US)
    return {"n": total, "p50_us": q(0.50), "p99_us": q(0.99), "p999_us": q(0.999),
            "max_us": float(mx) if mx is not None else None, "overflows": overflows}


# -- measuring (inside the VM) ------------------------------------------------------------------
class Load:
    """stress-ng --cpu N --vm N --vm-bytes 128M and the unknown-id flood on vcan0, until stop()."""

    def __init__(self, out: Path, ncpu: int):
        self.out, self.ncpu = out, ncpu
        self.stress_cmd = ["stress-ng", "--cpu", str(ncpu), "--vm", str(ncpu), "--vm-bytes", "128M",
                           "--temp-path", tempfile.gettempdir(), "--metrics-brief"]
        self.flood_cmd = [str(binary("canproto")), "flood", "--iface", "vcan0", "--id", f"{FLOOD_ID:03X}", "--dlc", "8",
                          "--load", str(FLOOD_LOAD), "--duration-s", str(FLOOD_CHUNK_S)]
        self.flood_lines: list[str] = []
        self._stop = threading.Event()
        self._chunk: subprocess.Popen | None = None

    def start(self):
        self._stress_log = tempfile.TemporaryFile()
        self.stress = subprocess.Popen(self.stress_cmd, stdout=self._stress_log, stderr=subprocess.STDOUT)
        self._flood = threading.Thread(target=self._flood_loop, daemon=True)
        self._flood.start()

    def _flood_loop(self):
        while not self._stop.is_set():
            self._chunk = subprocess.Popen(self.flood_cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
            out = self._chunk.communicate()[0]
            if self._chunk.returncode == 0:
                self.flood_lines += [ln for ln in out.splitlines() if ln.startswith("flood:")]
            elif not self._stop.is_set():
                self.flood_lines.append(f"flood exited {self._chunk.returncode}: {out.strip()[-300:]}")
                time.sleep(1.0)

    def stop(self) -> dict:
        self._stop.set()
        if self._chunk is not None and self._chunk.poll() is None:
            self._chunk.terminate()
        self._flood.join(30)
        self.stress.send_signal(signal.SIGINT)
        try:
            self.stress.wait(30)
        except subprocess.TimeoutExpired:
            self.stress.kill()
            self.stress.wait()
        self._stress_log.seek(0)
        (self.out / "stress-ng.log").write_bytes(self._stress_log.read())
        (self.out / "flood.txt").write_text("\n".join(self.flood_lines) + "\n")
        sent = secs = 0.0
        pct = []
        for ln in self.flood_lines:
            m = re.match(r"flood: (\d+) frames sent \((\d+) dropped.*?in ([\d.]+) s = .*?, ([\d.]+) % of", ln)
            if m:
                sent += int(m.group(1))
                secs += float(m.group(3))
                pct.append((float(m.group(4)), float(m.group(3))))
        return {"stress_ng": " ".join(self.stress_cmd), "flood": " ".join(self.flood_cmd[:-1]) + " (in chunks)",
                "flood_frames": int(sent), "flood_seconds": round(secs, 3),
                "flood_load_percent": round(sum(p * s for p, s in pct) / secs, 1) if secs else None,
                "flood_chunks": len(pct)}


def ecu_has_latency_report() -> bool:
    r = subprocess.run([str(binary("ecu")), "--help"], capture_output=True, text=True)
    return "--latency-report" in r.stdout


def run_phase(raw: Path, phase: str, args, own_report: bool) -> dict:
    d = raw / phase
    shutil.rmtree(d, ignore_errors=True)
    d.mkdir(parents=True)
    ncpu = os.cpu_count() or 1
    load = Load(d, ncpu) if phase == "loaded" else None
    info: dict = {"phase": phase, "t_start": time.time()}
    samples: dict = {}
    try:
        if load:
            log(f"{phase}: starting {' '.join(load.stress_cmd)} and the {FLOOD_LOAD * 100:.0f} % flood on vcan0")
            load.start()
            time.sleep(2.0)
        log(f"{phase}: kernel one-way ({args.samples} frames in {ONE_WAY_BLOCKS} blocks)")
        with sched_fifo(DRIVER_PRIO) as rt:
            samples["one_way_blocks"], samples["python_echo"] = [], []
            for _ in range(ONE_WAY_BLOCKS):
                ow, pe = kernel_one_way(max(1, args.samples // ONE_WAY_BLOCKS))
                samples["one_way_blocks"].append(ow)
                samples["python_echo"] += pe
            samples["one_way"] = [x for b in samples["one_way_blocks"] for x in b]
            info["driver_sched_fifo"] = rt
            log(f"{phase}: native echo ({args.samples} frames)")
            samples["native_echo"] = native_echo(binary("canproto"), fifo_prefix(RT_PRIO) if os.geteuid() == 0 else [],
                                                 args.samples)
        duration = phase_duration(args, phase)
        log(f"{phase}: real-time closed loop, {duration:g} s of road")
        fd, rep_tmp = tempfile.mkstemp(prefix="ecu-latency-", suffix=".json")
        os.close(fd)
        os.unlink(rep_tmp)
        t0 = time.time()
        cl = realtime_closed_loop(d / "closed-loop", duration,
                                  ["--latency-report", rep_tmp] if own_report else [],
                                  capture=[SENSOR, COMMAND, ECU_STATUS], capture_prio=CAPTURE_PRIO)
        info["closed_loop_s"] = round(time.time() - t0, 1)
        info["plant_exit"], info["ecu_exit"] = cl["plant_exit"], cl["ecu_exit"]
        if os.path.exists(rep_tmp):
            shutil.move(rep_tmp, d / "ecu-latency-report.json")
        log(f"{phase}: cyclictest ({args.cyclictest_loops} loops of 1 ms on {ncpu} CPU(s))")
        ct = subprocess.run(["cyclictest", "-m", "-p", "90", "-i", "1000", "-l", str(args.cyclictest_loops), "-q", "-S",
                             "-h", str(CYCLICTEST_HIST_US)], capture_output=True, text=True)
        (d / "cyclictest.txt").write_text(ct.stdout + ct.stderr)
        info["cyclictest_exit"] = ct.returncode
    finally:
        if load:
            info["load"] = load.stop()
        info["t_end"] = time.time()
        (d / "samples.json").write_text(json.dumps(samples))
        (d / "phase.json").write_text(json.dumps(info, indent=1))
    log(f"{phase}: done in {info['t_end'] - info['t_start']:.0f} s")
    return info


def measure(args) -> int:
    for b in ("ecu", "plant-emulator", "canproto"):
        if binary(b) is None:
            print(f"latency: target/*/{b} missing (cargo build --release --workspace --bins)", file=sys.stderr)
            return 2
    for t in ("stress-ng", "cyclictest", "candump"):
        if shutil.which(t) is None:
            print(f"latency: {t} missing (scripts/setup.sh installs stress-ng, rt-tests, can-utils)", file=sys.stderr)
            return 2
    raw = Path(args.raw)
    raw.mkdir(parents=True, exist_ok=True)
    own = ecu_has_latency_report()
    uname = os.uname()
    meta = {"kernel": uname.release, "kernel_version": uname.version,
            "preempt_rt": Path("/sys/kernel/realtime").exists() and Path("/sys/kernel/realtime").read_text().strip() == "1",
            "where": os.environ.get("VMTEST_WHERE", "native"), "flavour": os.environ.get("VMTEST_KERNEL", "generic"),
            "steady_clock": STEADY_CLOCK, "cpus": os.cpu_count(), "duration_s": args.duration,
            "loaded_duration_s": phase_duration(args, "loaded"),
            "samples": args.samples, "cyclictest_loops": args.cyclictest_loops, "ecu_latency_report": own,
            "rt_prio": RT_PRIO, "driver_prio": DRIVER_PRIO, "commit": git_commit(),
            "binaries": {b: {"path": str(binary(b)), "built": datetime.datetime.fromtimestamp(
                binary(b).stat().st_mtime).isoformat(timespec="seconds")} for b in ("ecu", "plant-emulator", "canproto")},
            "started": datetime.datetime.now().isoformat(timespec="seconds")}
    log(f"kernel {meta['kernel']} ({'PREEMPT_RT' if meta['preempt_rt'] else 'not RT'}), {meta['cpus']} CPU(s), "
        f"steady clock {STEADY_CLOCK}, ECU latency report {'yes' if own else 'not available in this ecu'}")
    meta["phases"] = {}
    rc = 0
    for phase in PHASES:
        try:
            meta["phases"][phase] = run_phase(raw, phase, args, own)
        except Exception as e:  # keep the other phase and what was measured
            log(f"{phase}: FAILED: {e!r}")
            meta["phases"][phase] = {"error": repr(e)}
            rc = 1
    meta["finished"] = datetime.datetime.now().isoformat(timespec="seconds")
    (raw / "meta.json").write_text(json.dumps(meta, indent=1))
    return rc


# -- judging (on the host) ----------------------------------------------------------------------
def judge_closed_loop(d: Path) -> tuple[list[float], dict]:
    """Reaction times (s) from the capture between the ECU's first ACTIVE command and the last
    sensor frame (the plant's end of road: the ECU goes SAFE after it), and the loop's counts."""
    frames = read_log(d / "candump.log") if (d / "candump.log").exists() else []
    an = Analysis(Captured(frames, directory=d))
    active, safe = ECU_MODE["ACTIVE"], ECU_MODE["SAFE"]
    t0 = next((f.t for f, s in an.commands if s["EcuMode"] == active), None)
    t1 = an.judged[-1][0].t if an.judged else None
    out: dict = {"sensor_frames": len(an.judged), "commands": len(an.commands)}
    if t0 is None or t1 is None:
        return [], {**out, "error": "the ECU was never ACTIVE in the capture"}
    react = an.reaction_times(t0, t1)
    entries, was_safe, not_active = 0, False, 0
    for f, s in an.commands:
        if t0 <= f.t <= t1:
            is_safe = s["EcuMode"] == safe
            entries += is_safe and not was_safe
            was_safe = is_safe
            not_active += s["EcuMode"] != active
    win = [f for f, _r in an.judged if t0 <= f.t <= t1]
    # A missed deadline shows on the bus as a held (DEGRADED) or zeroed command, or as a sensor
    # frame left unanswered; the ECU's own missed_cycles also counts the cycles after the plant's
    # last frame, before the ECU is stopped.
    out.update({"commands_not_active_in_window": not_active,
                # open-ended: t1's answer comes after t1 (no sensor frame does: t1 is the last)
                "unanswered_in_window": len(win) - len(an.reaction_times(t0))})
    out.update({"window_s": round(t1 - t0, 3), "safe_entries_capture": entries,
                "sensor_frames_in_window": len(win), "answered_in_window": len(react),
                "answered_fraction": round(len(react) / max(1, len(win)), 4)})
    pm = d / "plant-metrics.json"
    if pm.exists():
        shell = json.loads(pm.read_text()).get("shell", {})
        out.update({"plant_cycles": shell.get("cycles"), "plant_deadline_misses": shell.get("deadline_misses"),
                    "plant_max_lateness_us": shell.get("max_lateness_us")})
    return react, out


def ratio(a, b):
    return round(a / b, 3) if a is not None and b not in (None, 0) else None


def report(args) -> int:
    raw = Path(args.raw)
    meta = json.loads((raw / "meta.json").read_text())
    rows: dict[str, dict] = {}
    closed: dict[str, dict] = {}
    own_reports: dict[str, dict | None] = {}
    react_samples: dict[str, list[float]] = {}
    cyclic_text: dict[str, str] = {}

    def put(row, phase, v):
        if v is not None:
            rows.setdefault(row, {})[phase] = v
    for phase in PHASES:
        d = raw / phase
        if not (d / "samples.json").exists():
            continue
        s = json.loads((d / "samples.json").read_text())
        put(ROW_ONE_WAY, phase, dist_us(s["one_way"]) if s.get("one_way") else None)
        if s.get("one_way_blocks") and ROW_ONE_WAY in rows and phase in rows[ROW_ONE_WAY]:
            rows[ROW_ONE_WAY][phase]["block_p50_us"] = [round(dist_us(b)["p50_us"], 1) for b in s["one_way_blocks"] if b]
        put(ROW_ECHO, phase, dist_us(s["native_echo"]) if s.get("native_echo") else None)
        put("Python raw echo", phase, dist_us(s["python_echo"]) if s.get("python_echo") else None)
        react, cl = judge_closed_loop(d / "closed-loop")
        react_samples[phase] = react
        put(ROW_ECU, phase, dist_us(react) if react else None)
        rep_path = d / "ecu-latency-report.json"
        rep = json.loads(rep_path.read_text()) if rep_path.exists() else None
        own_reports[phase] = rep
        if rep:
            put(ROW_ECU_OWN, phase, from_own(rep.get("reaction_us")))
            for stage, p in (rep.get("breakdown_us") or {}).items():
                put(f"  stage {stage} (own)", phase, from_own(p))
            put("ECU timed wake-up lateness (own)", phase, from_own(rep.get("wake_late_us")))
            for k in ("deadline_misses", "safe_entries", "overruns", "events_dropped", "good_frames"):
                if k in rep:
                    cl[f"ecu_{k}"] = rep[k]
        if (d / "cyclictest.txt").exists():
            cyclic_text[phase] = (d / "cyclictest.txt").read_text()
            put(ROW_CYCLIC, phase, parse_cyclictest(cyclic_text[phase]))
        ph = meta.get("phases", {}).get(phase, {})
        if "load" in ph:
            cl["load"] = ph["load"]
        for k in ("plant_exit", "ecu_exit", "closed_loop_s", "error"):
            if k in ph:
                cl[k] = ph[k]
        closed[phase] = cl

    def p(row, phase, key):
        return rows.get(row, {}).get(phase, {}).get(key)
    ratios: dict[str, dict] = {}
    for ecu_row in (ROW_ECU, ROW_ECU_OWN):
        for base in (ROW_ONE_WAY, ROW_ECHO):
            ratios[f"{ecu_row} p99 / {base} p99"] = {ph: ratio(p(ecu_row, ph, "p99_us"), p(base, ph, "p99_us"))
                                                     for ph in PHASES}
    spread = {row: ratio(p(row, "loaded", "p999_us"), p(row, "idle", "p99_us")) for row in rows}
    clock = "steady-clock" if meta.get("steady_clock") else "default-clock"
    config = f"{meta.get('flavour', 'generic')}-{clock}" if meta.get("where") == "vm" else "native"
    result = {"config": config, "meta": meta, "wall_s": args.wall_s, "rows": rows, "ratios": ratios,
              "loaded_p999_over_idle_p99": spread, "closed_loop": closed, "ecu_report": own_reports,
              "generated": datetime.datetime.now().isoformat(timespec="seconds"), "commit": meta.get("commit")}
    print_table(result)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(result, indent=1))
        print(f"latency: figures in {args.json}")
    if args.png:
        plot(args.png, config, meta, react_samples, cyclic_text)
        print(f"latency: histogram in {args.png}")
    return 0


def git_commit() -> str | None:
    """HEAD, with "+changes" when the work tree differs from it (the binaries measured are
    whatever target/release holds: their build times are in meta.json)."""
    try:
        r = subprocess.run(["git", "-C", str(REPO_ROOT), "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
        d = subprocess.run(["git", "-C", str(REPO_ROOT), "status", "--porcelain", "--untracked-files=no"],
                           capture_output=True, text=True)
    except OSError:
        return None
    return (r.stdout.strip() + ("+changes" if d.stdout.strip() else "")) or None


def fmt(v, nd=1):
    if v is None:
        return "-"
    return f"{v:.{nd}f}" if isinstance(v, float) else str(v)


def print_table(res: dict):
    m = res["meta"]
    print(f"\nlatency: {res['config']}: kernel {m['kernel']}{' (PREEMPT_RT)' if m.get('preempt_rt') else ''}, "
          f"{m['cpus']} CPU(s), closed loop {m['duration_s']:g} s idle, {m.get('loaded_duration_s', m['duration_s']):g} s "
          f"loaded; emulated us (VM: compare ratios)")
    w = max(len(r) for r in res["rows"]) if res["rows"] else 10
    head = "".join(f"{c:>9}" for c in ("p50", "p99", "p99.9", "max", "n"))
    print(f"{'':{w}}  {'idle':^45}  {'loaded':^45}")
    print(f"{'':{w}}  {head}  {head}")
    for row, by in res["rows"].items():
        cells = []
        for ph in PHASES:
            v = by.get(ph) or {}
            cells.append("".join(f"{fmt(v.get(k)):>9}" for k in ("p50_us", "p99_us", "p999_us", "max_us")) + f"{fmt(v.get('n')):>9}")
        print(f"{row:{w}}  {cells[0]}  {cells[1]}")
    for ph in PHASES:
        b = res["rows"].get(ROW_ONE_WAY, {}).get(ph, {}).get("block_p50_us")
        if b:
            print(f"  ({ROW_ONE_WAY}, {ph}: p50 per block of {res['meta']['samples'] // ONE_WAY_BLOCKS}: {', '.join(map(str, b))})")
    print("\nratios (same run)" + " " * 44 + f"{'idle':>9}{'loaded':>9}")
    for k, v in res["ratios"].items():
        if any(x is not None for x in v.values()):
            print(f"  {k:59}{fmt(v.get('idle'), 2):>9}{fmt(v.get('loaded'), 2):>9}")
    print("  loaded p99.9 / idle p99:")
    for k, v in res["loaded_p999_over_idle_p99"].items():
        if v is not None:
            print(f"    {k.strip():57}{fmt(v, 2):>9}")
    print("\nclosed loop" + " " * 50 + f"{'idle':>9}{'loaded':>9}")
    for k, label in (("plant_deadline_misses", "plant deadline misses"), ("plant_max_lateness_us", "plant max lateness (us)"),
                     ("commands_not_active_in_window", "ECU commands not ACTIVE (capture, in window)"),
                     ("unanswered_in_window", "sensor frames unanswered (capture, in window)"),
                     ("ecu_deadline_misses", "ECU missed sensor deadlines (own, whole process)"), ("safe_entries_capture", "SAFE entries (capture, after first ACTIVE)"),
                     ("ecu_safe_entries", "SAFE entries (own, whole process)"), ("ecu_overruns", "ECU overruns (own)"),
                     ("answered_fraction", "sensor frames answered"),
                     ("window_s", "window judged (s)")):
        vals = [res["closed_loop"].get(ph, {}).get(k) for ph in PHASES]
        if any(v is not None for v in vals):
            print(f"  {label:59}{fmt(vals[0], 3):>9}{fmt(vals[1], 3):>9}")
    if not any(res["ecu_report"].values()):
        print("  ECU report: not available")
    ld = res["closed_loop"].get("loaded", {}).get("load")
    if ld:
        print(f"  load: {ld['stress_ng']}; flood {ld['flood_load_percent']} % of 500 kbit/s over {ld['flood_seconds']} s")
    if res.get("wall_s"):
        print(f"  wall time of the run: {res['wall_s']:.0f} s")


def plot(path: str, config: str, meta: dict, react: dict[str, list[float]], cyclic: dict[str, str]):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    ax = axes[0]
    hi = max([max(v) * 1e6 for v in react.values() if v] or [1.0])
    bins = [i * max(1.0, hi / 200) for i in range(202)]
    for ph, colour in zip(PHASES, ("tab:blue", "tab:red")):
        if react.get(ph):
            ax.hist([x * 1e6 for x in react[ph]], bins=bins, histtype="step", color=colour, log=True,
                    label=f"{ph} (n={len(react[ph])})")
    ax.set_xlim(0, hi * 1.05 + 1)
    ax.set_xlabel("ECU reaction, sensor frame to command (us, candump stamps)")
    ax.set_ylabel("count (log)")
    ax.set_title("ECU reaction time")
    ax.legend()
    ax = axes[1]
    hist_pts: dict[str, list[tuple[int, int]]] = {}
    for ph in PHASES:
        if ph not in cyclic:
            continue
        pts = []
        for line in cyclic[ph].splitlines():
            m = re.match(r"^(\d{6})\s+(.*)$", line)
            if m:
                n = sum(int(c) for c in m.group(2).split())
                if n:
                    pts.append((int(m.group(1)), n))
        if pts:
            hist_pts[ph] = pts
    top = max([x for pts in hist_pts.values() for x, _ in pts] or [1])
    cbins = [i * max(1.0, top / 200) for i in range(202)]
    for ph, colour in zip(PHASES, ("tab:blue", "tab:red")):
        if ph in hist_pts:
            ax.hist([x for x, _ in hist_pts[ph]], weights=[n for _, n in hist_pts[ph]], bins=cbins, histtype="step",
                    color=colour, log=True, label=f"{ph} (n={sum(n for _, n in hist_pts[ph])})")
    ax.set_xlim(0, top * 1.05 + 1)
    ax.set_xlabel("cyclictest wake-up latency (us)")
    ax.set_title("cyclictest (SCHED_FIFO 90, 1 ms)")
    ax.legend()
    fig.suptitle(f"{config}: {meta['kernel']}, {meta['cpus']} vCPU(s), {meta['duration_s']:g} s per phase "
                 "(emulated time: compare shapes and ratios)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


# -- comparing runs -----------------------------------------------------------------------------
ORDER = ("generic-default-clock", "generic-steady-clock", "rt-default-clock", "rt-steady-clock", "native")


def compare(args) -> int:
    runs = []
    for f in sorted(Path(args.dir).glob("*.json")):
        try:
            r = json.loads(f.read_text())
        except ValueError:
            continue
        if isinstance(r, dict) and "config" in r and "rows" in r:
            runs.append(r)
    runs.sort(key=lambda r: (ORDER.index(r["config"]) if r["config"] in ORDER else len(ORDER), r["meta"]["duration_s"],
                             r["meta"].get("loaded_duration_s", 0)))
    for r in runs:  # a run's label: its configuration and, in the tables, its duration
        m = r["meta"]
        loaded = m.get("loaded_duration_s", m["duration_s"])
        r["label"] = f"{r['config']}, {m['duration_s']:g} s" + (f" (loaded {loaded:g} s)" if loaded != m["duration_s"] else "")
    if not runs:
        print(f"latency: no run's JSON in {args.dir} (scripts/latency.sh [--rt] [--steady-clock] first)", file=sys.stderr)
        return 1
    out = [
        "# Latency: generic vs PREEMPT_RT kernel, idle vs loaded",
        "",
        f"Generated by `{args.cmd}` on {datetime.date.today().isoformat()} from the runs' JSON in "
        "`tests/artifacts/latency/` (each made by `scripts/latency.sh [--rt] [--steady-clock] [--duration S]`; "
        "how to run it: `tests/python/README.md`). Do not edit by hand.",
        "",
        "**What these figures are.** Every run is a qemu VM under TCG (software emulation, no KVM) on a",
        "shared 2-core host: its microseconds are emulated time, stretched by the emulator and by whatever",
        "else the host ran, so an absolute figure says nothing about a real ECU, and absolute figures of",
        "two runs (generic against RT) are not comparable either. What a run can say is relative, inside",
        "that one run: the ECU's reaction against the kernel's own one-way path and against a native",
        "echo (no processing) in the same VM, loaded against idle, and how often the closed loop missed",
        "its deadlines or went SAFE. Comparing the kernels, compare those ratios. A VM cannot say what",
        "either kernel does on hardware: interrupt latency of a real CAN controller, SMIs, cache and",
        "frequency effects, or the bit time of a real 500 kbit/s bus (vcan has none) are not in it; in",
        "the default VM the guest clock also runs on through host stalls of the emulator (the steady-clock",
        "VM counts instructions instead, `tests/vm/README.md`).",
        "",
        "## Runs",
        "",
        "| run | kernel | vCPUs | closed loop per phase | ECU report | commit | date | wall time |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in runs:
        m = r["meta"]
        out.append(f"| {r['label']} | {m['kernel']}{' (PREEMPT_RT)' if m.get('preempt_rt') else ''} | {m['cpus']} | "
                   f"{m['duration_s']:g} s idle, {m.get('loaded_duration_s', m['duration_s']):g} s loaded | "
                   f"{'yes' if m.get('ecu_latency_report') else 'not available'} | "
                   f"{r.get('commit') or '-'} | {m.get('started', '-')[:16]} | "
                   f"{fmt(r.get('wall_s'), 0) + ' s' if r.get('wall_s') else '-'} |")
    out += ["", "## Ratios within each run (the comparable figures)", "",
            "ECU = the reaction from sensor frame to command on vcan0 (candump kernel stamps); (own) = the",
            "ECU's `--latency-report`. Load = `stress-ng --cpu N --vm N --vm-bytes 128M` (N = vCPUs) and the",
            "95 % unknown-id flood on vcan0.", "",
            "| run | phase | ECU p99 / kernel one-way p99 | ECU p99 / native echo p99 | ECU (own) p99 / one-way p99 | "
            "ECU loaded p99.9 / idle p99 | cyclictest loaded p99.9 / idle p99 | plant deadline misses | "
            "ECU commands not ACTIVE, in window | sensor frames unanswered, in window | "
            "ECU missed sensor deadlines (own, whole process) | SAFE entries | flood |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in runs:
        rt = r["ratios"]
        for ph in PHASES:
            cl = r["closed_loop"].get(ph, {})
            ld = cl.get("load") or {}
            spread_ecu = r["loaded_p999_over_idle_p99"].get(ROW_ECU) if ph == "loaded" else None
            spread_ct = r["loaded_p999_over_idle_p99"].get(ROW_CYCLIC) if ph == "loaded" else None
            out.append(f"| {r['label']} | {ph} | {fmt(rt.get(f'{ROW_ECU} p99 / {ROW_ONE_WAY} p99', {}).get(ph), 2)} | "
                       f"{fmt(rt.get(f'{ROW_ECU} p99 / {ROW_ECHO} p99', {}).get(ph), 2)} | "
                       f"{fmt(rt.get(f'{ROW_ECU_OWN} p99 / {ROW_ONE_WAY} p99', {}).get(ph), 2)} | "
                       f"{fmt(spread_ecu, 2)} | {fmt(spread_ct, 2)} | {fmt(cl.get('plant_deadline_misses'))} | "
                       f"{fmt(cl.get('commands_not_active_in_window'))} | {fmt(cl.get('unanswered_in_window'))} | "
                       f"{fmt(cl.get('ecu_deadline_misses'))} | {fmt(cl.get('safe_entries_capture'))} | "
                       f"{(fmt(ld.get('flood_load_percent')) + ' %') if ld else '-'} |")
    out += ["", "## The figures (emulated us: p50 / p99 / p99.9 / max)", "",
            "The ECU's own stages: `wake` from the kernel's receive stamp to the wake-up, `recv` the read, `node`,",
            "`send`. With the signalled read (`[realtime] receive = \"signalled-read\"`, the default since",
            "2026-12-21) the wake-up and the read are one call: `wake` holds both and `recv` is 0. Its timed",
            "wake-ups (a deadline with no frame) come through a signal, which costs more than `ppoll`'s",
            "timeout: see the lateness column.", ""]
    row_names = [n for n in (ROW_ONE_WAY, ROW_ECHO, ROW_ECU, ROW_ECU_OWN) if any(n in r["rows"] for r in runs)]
    stage_names = sorted({n for r in runs for n in r["rows"] if n.strip().startswith("stage ")})
    row_names += stage_names + [n for n in ("ECU timed wake-up lateness (own)", ROW_CYCLIC) if any(n in r["rows"] for r in runs)]
    out += ["| run | phase | " + " | ".join(n.strip() for n in row_names) + " |",
            "| --- | --- | " + " | ".join("---" for _ in row_names) + " |"]
    for r in runs:
        for ph in PHASES:
            cells = []
            for n in row_names:
                v = r["rows"].get(n, {}).get(ph)
                cells.append(" / ".join(fmt(v.get(k), 0 if (v.get(k) or 0) >= 100 else 1)
                                        for k in ("p50_us", "p99_us", "p999_us", "max_us")) if v else "-")
            out.append(f"| {r['label']} | {ph} | " + " | ".join(cells) + " |")
    echo_runs = []
    for f in sorted(Path(args.dir).glob("echo-paths-*.json")):
        try:
            echo_runs.append(json.loads(f.read_text()))
        except ValueError:
            continue
    if echo_runs:
        waits = [w for w in ECHO_WAITS if any(w in e["paths"] for e in echo_runs)]
        out += ["", "## What each receive path costs",
                "",
                "`canproto echo --wait W` answers each frame as the native echo does, through each way of",
                "receiving (`tests/vm/run.sh [--rt] --steady-clock -- .venv/bin/python tests/python/tools/echo_paths.py`):",
                "`blocking` a bare blocking `read(2)`; `ppoll` and `epoll` a wait on the non-blocking socket, then",
                "`read(2)`; `ppoll-stamp` the same reading with `recvmsg(2)` and the kernel stamp; `transport` and",
                "`transport-signal` can-transport's `BlockingSocketCan` (the stamp, the stage clock reads) waiting",
                "with `ppoll` or with the blocking read a timer signal interrupts (the ECU's `[realtime] receive`).",
                "p99 in emulated us, and against the blocking read's, same run.", "",
                "| run | " + " | ".join(waits) + " |",
                "| --- | " + " | ".join("---" for _ in waits) + " |"]
        for e in echo_runs:
            base = e["paths"].get("blocking", {}).get("p99")
            cells = []
            for w in waits:
                q = e["paths"].get(w)
                cells.append(f"{q['p99']:.1f} (x{q['p99'] / base:.2f})" if q and base else "-")
            out.append(f"| {e['name'].removeprefix('echo-paths-')}, {e.get('frames_per_path')} frames, "
                       f"{(e.get('date') or '-')[:10]} | " + " | ".join(cells) + " |")
    out += ["", "Per run: `tests/artifacts/latency/<run>.json` (all figures), `<run>.png` (the reaction-time and",
            "cyclictest distributions, idle vs loaded, log scale), `<run>/` (captures, node logs, cyclictest output).",
            "Each `scripts/latency.sh` run replaces its configuration's files; a run's files copied aside under",
            "another name in that folder (such as a long run's `generic-default-clock-600s.json`) are included too.", ""]
    Path(args.md).write_text("\n".join(out))
    print(f"latency: {len(runs)} run(s) -> {args.md}")
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="action", required=True)
    m = sub.add_parser("measure", help="inside the VM: measure both phases into --raw")
    m.add_argument("--raw", required=True)
    m.add_argument("--duration", type=float, default=20.0, help="closed loop per phase, s of road (default 20)")
    m.add_argument("--loaded-duration", type=float, default=None,
                   help="the loaded phase's closed loop, s of road (default: --duration)")
    m.add_argument("--samples", type=int, default=2000, help="frames for the one-way and echo measurements")
    m.add_argument("--cyclictest-loops", type=int, default=10000, help="cyclictest loops of 1 ms per phase")
    r = sub.add_parser("report", help="on the host: judge --raw, print the table, write JSON and PNG")
    r.add_argument("--raw", required=True)
    r.add_argument("--json")
    r.add_argument("--png")
    r.add_argument("--wall-s", type=float)
    c = sub.add_parser("compare", help="the Markdown table of the runs' JSON")
    c.add_argument("--dir", default=str(REPO_ROOT / "tests" / "artifacts" / "latency"))
    c.add_argument("--md", default=str(REPO_ROOT / "docs" / "LATENCY.md"))
    c.add_argument("--cmd", default="scripts/latency.sh --compare")
    a = ap.parse_args()
    return {"measure": measure, "report": report, "compare": compare}[a.action](a)


if __name__ == "__main__":
    sys.exit(main())
