#!/usr/bin/env bash
# Generates docs/RESULTS.md (the whole file) and docs/fig5.png from the repository's own
# commands: every figure in it is printed by a command named beside it, never typed.
#   ./scripts/results.sh            # builds the release binaries first
# Compare two generations with scripts/compare-results.py OLD NEW (0.1 % tolerance).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
T_START=$SECONDS
cargo build --release -q -p suspension -p can-tools --bins
BIN="${CARGO_TARGET_DIR:-target}/release"
S="$BIN/suspension"
W=$(mktemp -d)
trap 'rm -rf "$W"' EXIT

# --- run everything once, outputs kept in $W -------------------------------------------------
t0=$(date +%s.%N)
"$S" tables --out results > "$W/tables.txt" 2>/dev/null
t1=$(date +%s.%N)
echo "$t0 $t1" | awk '{printf "%.2f\n", $2 - $1}' > "$W/tables.secs"
"$S" tables --rig > "$W/rig.txt" 2>/dev/null || echo "(tables --rig failed)" > "$W/rig.txt"
"$S" sweep > "$W/sweep.txt" 2>/dev/null
"$S" sweep --full > "$W/sweep-full.txt" 2>/dev/null
"$S" sweep --full --accel-noise 0 2>/dev/null | tail -1 > "$W/sweep-full-quiet.txt"
"$S" sweep --full --ecu-preset car-production > "$W/sweep-full-production.txt" 2>/dev/null
"$S" sensors > "$W/sensors.txt" 2>/dev/null
"$S" faults > "$W/faults.txt" 2>/dev/null
for d in 0 3e-4 1e-3 2e-3; do "$S" run --accel-noise "$d" --json > "$W/noise-$d.json"; done
for a in dead-zone hysteresis; do
  "$S" run --actuator "$a" --path ideal --json > "$W/ideal-$a.json"
  "$S" run --actuator "$a" --accel-noise 0 --json > "$W/nf-$a.json"
  "$S" run --actuator "$a" --accel-noise 0 --ecu-accel-noise 2.45e-4 --json > "$W/nf25-$a.json"
  "$S" run --road paper-road-2 --actuator "$a" --accel-noise 0 --json > "$W/r2nf-$a.json"
done
"$S" run --road paper-road-2 --controller passive --json > "$W/r2-passive.json"
for c in passive ldo-smc; do
  "$S" run --params rig --road rig-3 --actuator dead-zone --path ideal --controller "$c" --json > "$W/rig-ideal-$c.json"
done
"$BIN/canproto" busload > "$W/busload.txt"
"$S" run > "$W/run.txt"
mkdir -p docs && cp results/fig5.png docs/fig5.png

# --- docs/RESULTS.md ----------------------------------------------------------------------------
OUT=docs/RESULTS.md
python3 - "$W" > "$OUT.tmp" <<'PY'
import json, re, sys
W = sys.argv[1]
rd = lambda f: open(f"{W}/{f}").read()
js = lambda f: json.load(open(f"{W}/{f}"))
rms = lambda f: js(f)["metrics"]["rms_accel"]

def parse_tables(text):
    """{table: {row label: [8 values or None]}}, ratio lines keyed '<row> | ratio stack/paper'."""
    out, table, last = {}, None, None
    for line in text.splitlines():
        if line.startswith("Table "):
            table = line.split(":")[0]; out[table] = {}; continue
        if table is None or not line.strip() or line.strip().startswith(("Peak", "RMS-accel")):
            continue
        label, vals = line[:36].strip(), line[36:].split()
        if len(vals) != 8:
            continue
        nums = [None if v == "-" else float(v) for v in vals]
        if label.startswith("ratio"):
            # "ratio stack/paper" follows the paper, stack and ideal rows of one case
            path = label.split()[1].split("/")[0]
            base = re.sub(r"\s*\([^)]*\)$", "", last)
            out[table][f"{base} ({path}) | {label}"] = nums
        else:
            out[table][label] = nums; last = label
    return out

T = parse_tables(rd("tables.txt"))
t2, t3 = T["Table 2"], T["Table 3"]
COL = ["peak a", "RMS a", "WRMS a", "peak v", "RMS v", "peak RSD", "peak RTF", "RMS RTF"]
cut = lambda rows, a: 100 * (1 - rows[f"{a} LDO-SMC (stack)"][1] / rows["Passive (stack)"][1])
pct = lambda x: f"{100 * (x - 1):+.1f} %"

passive_dev = max(abs(r - 1) for k in ("Passive (stack) | ratio stack/paper",) for r in t2[k] if r is not None)
ideal_rr = {a: t2[f"{a} LDO-SMC (ideal) | ratio ideal/paper"] for a in ("Dead-zone", "Hysteresis")}
ideal_other = max(abs(r[i] - 1) for r in ideal_rr.values() for i in range(3, 8))
nf = {a: rms(f"nf-{a}.json") / rms(f"ideal-{a}.json") for a in ("dead-zone", "hysteresis")}
nf25 = {a: rms(f"nf25-{a}.json") / rms(f"ideal-{a}.json") for a in ("dead-zone", "hysteresis")}
sweep = [l for l in rd("sweep.txt").splitlines()[1:] if l.strip()]
# cell label, then: actuator, passive RMS, LDO RMS, cut %, max|RSD|, peak RTF, acceptance...
SWEEP_ROW = re.compile(r"^(.*?)\s+(\S+)\s+([\d.]+)\s+([\d.]+)\s+(-?[\d.]+)\s+([\d.]+)\s+([\d.]+)\s+(.*)$")
sweep_cells = [(m.group(1).strip(), ["", *m.groups()[1:7], m.group(8).split()[-1]])
               for m in (SWEEP_ROW.match(l) for l in sweep) if m]
acc = [float(v[4]) for _, v in sweep_cells if v[-1] != "-"]
def worst_cell(name):
    rows = [(float(m.group(5)), m.group(1).strip(), m.group(2))
            for m in (SWEEP_ROW.match(l) for l in rd(name).splitlines()[1:]) if m]
    return min(rows)
worst_car, worst_prod = worst_cell("sweep-full.txt"), worst_cell("sweep-full-production.txt")
max_rsd = max([abs(r[5]) for t in T.values() for k, r in t.items() if "ratio" not in k and r[5] is not None]
              + [float(v[5]) for _, v in sweep_cells])
max_rtf = max([abs(r[6]) for t in T.values() for k, r in t.items() if "ratio" not in k and r[6] is not None]
              + [float(v[6]) for _, v in sweep_cells])
speed = re.search(r"simulated in ([\d.]+) s wall \((\d+)x real time\)", rd("run.txt"))
rig = {m.group(1).strip(): float(m.group(2)) for m in re.finditer(r"^(\S.*?)\s{2,}.*RMS cut ([\d.]+) %", rd("rig.txt"), re.M)}
bus = re.search(r"= ([\d.]+) % of", rd("busload.txt")).group(1)
r2p = rms("r2-passive.json")
r2nf = {a: 100 * (1 - rms(f"r2nf-{a}.json") / r2p) for a in ("dead-zone", "hysteresis")}
rig_ideal = {c: rms(f"rig-ideal-{c}.json") for c in ("passive", "ldo-smc")}

p = print
p("# Results")
p()
p("Generated by `./scripts/results.sh` (the whole file; do not edit by hand). Every figure is printed by")
p("the command named in its section; the summary table is computed from those outputs.")
p("Compare two generations with `scripts/compare-results.py OLD NEW` (figures equal within 0.1 %).")
p("Wall-clock figures (speed, runtime) depend on the machine.")
p()
p("Road 1 = bump and dip, car (paper-fit preset), 15 s; \"cut\" = RMS sprung acceleration against")
p("passive through the same path. The acceptance values are also asserted by tests that can fail")
p("(`tests/closed_loop.rs`, `tests/ecu_closed_loop.rs`, `tests/table5.rs`, `plant-emulator/tests/`);")
p("the ones not reached are `#[ignore]`d with the threshold unchanged (`cargo test --workspace -- --ignored`).")
p("Figures measured over vcan0 in the VM tier are in `tests/python/README.md`.")
p()
p("## Summary against the floors")
p()
p("| claim | measured | floor / goal | from |")
p("|---|---|---|---|")
p(f"| passive, road 1, every column of Table 2 | within {100 * passive_dev:.2f} % | 1 % | `tables` |")
p(f"| ideal path, LDO-SMC RMS / WRMS vs Table 2 | dead-zone {pct(ideal_rr['Dead-zone'][1])} / {pct(ideal_rr['Dead-zone'][2])}, "
  f"hysteresis {pct(ideal_rr['Hysteresis'][1])} / {pct(ideal_rr['Hysteresis'][2])} | 20 % | `tables` |")
p(f"| ideal path, v, RSD, RTF vs Table 2 | within {100 * ideal_other:.1f} % | 2 % | `tables` |")
p(f"| stack, noise-free accelerometer, RMS / ideal RMS | dead-zone {nf['dead-zone']:.2f}x, hysteresis {nf['hysteresis']:.2f}x "
  "| 1.6x (goal 1.2x) | `run --accel-noise 0`, `run --path ideal` |")
p(f"| the same, the ECU told a 25 ug/sqrt(Hz) part's noise | dead-zone {nf25['dead-zone']:.2f}x, hysteresis {nf25['hysteresis']:.2f}x "
  "| 1.2x | `run --accel-noise 0 --ecu-accel-noise 2.45e-4` |")
p(f"| stack, default sensors, road 1 cut | dead-zone {cut(t2, 'Dead-zone'):.1f} %, hysteresis {cut(t2, 'Hysteresis'):.1f} % "
  "| 90 % (goal 95 %) | `tables` |")
p(f"| stack, paper road 2 cut | dead-zone {cut(t3, 'Dead-zone'):.1f} %, hysteresis {cut(t3, 'Hysteresis'):.1f} % | goal 85 % | `tables` |")
p(f"| largest \\|RSD\\| / peak RTF, every table row and sweep cell | {max_rsd:.4f} / {max_rtf:.4f} | < 1 | `tables`, `sweep` |")
p(f"| sweep, parameters unchanged (acceptance cells) | {min(acc):.1f} % to {max(acc):.1f} % | 85 % | `sweep` |")
p(f"| `sweep --full`, worst cell against passive | `car` {worst_car[0]:.1f} % ({worst_car[1]}, {worst_car[2]}); "
  f"`car-production` {worst_prod[0]:.1f} % ({worst_prod[1]}, {worst_prod[2]}) | goal > 0 % | `sweep --full [--ecu-preset car-production]` |")
p(f"| speed, 15 s road 1, lockstep, in-process bus (wall clock) | {speed.group(2)}x real time ({speed.group(1)} s) | 200x | `run` |")
p(f"| `tables` runtime (wall clock) | {float(rd('tables.secs')):.2f} s | 1 min | `tables` |")
p(f"| Table 5 (simulated bench), hysteresis cut | {rig['Hysteresis LDO-SMC']:.1f} % | 90 % | `tables --rig` |")
p(f"| Table 5 (simulated bench), dead-zone cut, law alone | {rig['Dead-zone LDO-SMC']:.1f} % | 90 % | `tables --rig` |")
p(f"| Table 5 (simulated bench), dead-zone cut with the ECU's dead-zone inverse | {rig['Dead-zone + inverse']:.1f} % | 90 % | `tables --rig` |")
p(f"| worst-case bus load | {bus} % of 500 kbit/s | 50 % | `canproto busload` |")
p()
p("## What limits it (figures from the commands named)")
p()
p(f"- Paper road 2 with a noise-free accelerometer (`run --road paper-road-2 --accel-noise 0`): cut "
  f"{r2nf['dead-zone']:.1f} % (dead-zone), {r2nf['hysteresis']:.1f} % (hysteresis) against passive "
  f"{r2p:.4f} m/s^2; the accelerometer noise entering the d1 estimate is what separates this from")
p("  the default-sensor Table 3 cuts.")
p(f"- Table 5's dead-zone with the paper's law on the ideal path (continuous time, exact states;")
p(f"  `run --params rig --road rig-3 --actuator dead-zone --path ideal`): RMS {rig_ideal['ldo-smc']:.4f} against passive "
  f"{rig_ideal['passive']:.4f} m/s^2, a {100 * (1 - rig_ideal['ldo-smc'] / rig_ideal['passive']):.1f} % cut, so the")
p("  shortfall of the law alone is the law on the Table 4 model, not the bus (`rig-bridge/README.md`).")
p("- The paper's own hysteresis row on road 2 evidently used another random road than its passive row")
p("  (the calibrated road reproduces the passive row), which is why Table 3's hysteresis ratios are far from 1.")
p("- Road 1 against accelerometer noise density: the section *What the sensors cost* below; very smooth")
p("  roads (ISO A) against the controller's noise floor: the ISO A cells of `sweep --full` below.")
PY
{
  echo
  echo '## Tables 2 and 3: `cargo run --release -- tables`'
  echo
  echo '```'
  cat "$W/tables.txt"
  echo '```'
  echo
  echo '![Fig. 5 through the stack](fig5.png)'
  echo
  echo '## Table 5 (simulated bench): `cargo run --release -- tables --rig`'
  echo
  echo '```'
  cat "$W/rig.txt"
  echo '```'
  echo
  echo '## Robustness, parameters unchanged: `cargo run --release -- sweep`'
  echo
  echo '```'
  cat "$W/sweep.txt"
  echo '```'
  echo
  echo '## The full grid: `cargo run --release -- sweep --full`'
  echo
  echo 'ISO A-D at 10-30 m/s, hysteresis shapes, accelerometer noise, 0.5 and 2 ms periods; the'
  echo 'controller is never retuned.'
  echo
  echo '```'
  cat "$W/sweep-full.txt"
  echo '```'
  echo
  echo 'The same grid with noise-free accelerometers (`sweep --full --accel-noise 0`), its last line:'
  echo
  echo '```'
  cat "$W/sweep-full-quiet.txt"
  echo '```'
  echo
  echo '## The production observer: `cargo run --release -- sweep --full --ecu-preset car-production`'
  echo
  echo 'The same grid with `ecu/config/car-production.toml`: the internal-model observer'"'"'s severity'
  echo 'schedule on (`ecu/docs/never-worse-than-passive.md`); the law and its gains unchanged.'
  echo
  echo '```'
  cat "$W/sweep-full-production.txt"
  echo '```'
  echo
  echo '## What each sensor set buys: `cargo run --release -- sensors`'
  echo
  echo 'Three sets: body accelerometer plus encoder (the DBC'"'"'s); plus a wheel (unsprung) accelerometer;'
  echo 'plus a wheel accelerometer and a 12-bit Hall ride-height sensor (48.8 um). Every accelerometer of'
  echo 'one datasheet class, the ECU told its noise. ECU: `car`, `car-production`, and `car-production`'
  echo 'with the actuator gain identified (k0 = k m_s0 / m_s = 1.62). The wheel sensors reach the ECU beside'
  echo 'the bus: the DBC has no room for them (ecu/docs/never-worse-than-passive.md, *Sensor sets*).'
  echo 'Passive with the dead-zone actuator; cuts for the dead-zone / hysteresis actuators.'
  echo
  echo '```'
  cat "$W/sensors.txt"
  echo '```'
  echo
  echo '## Safety fault matrix in process: `cargo run --release -- faults`'
  echo
  echo 'Sensor faults that E2E cannot see and a second sender, injected between the plant and the'
  echo 'ECU; judged on the plant'"'"'s true sprung acceleration (docs/SAFETY.md).'
  echo
  echo '```'
  cat "$W/faults.txt"
  echo '```'
  echo
  echo '## What the sensors cost (road 1, dead-zone, stack): `cargo run --release -- run --accel-noise D --json`'
  echo
  echo 'D in (m/s^2)/sqrt(Hz); the cut is against the paper'"'"'s passive RMS 0.22334 m/s^2 (Table 2).'
  echo
  echo '```'
  for d in 0 3e-4 1e-3 2e-3; do
    printf 'accel noise %-6s ' "$d"
    python3 -c 'import json,sys; m=json.load(open(sys.argv[1]))["metrics"]; print("RMS %.5f  WRMS %.5f  cut vs passive %.1f %%" % (m["rms_accel"], m["wrms_accel"], 100*(1-m["rms_accel"]/0.22334)))' "$W/noise-$d.json"
  done
  echo '```'
  echo
  echo '## Bus load: `cargo run --release -p can-tools --bin canproto -- busload`'
  echo
  echo '```'
  cat "$W/busload.txt"
  echo '```'
  echo
  echo '## The main job: `cargo run --release -- run` (15 s of road 1, dead-zone, lockstep, in-process bus)'
  echo
  echo '```'
  cat "$W/run.txt"
  echo '```'
  echo
  echo "Generator runtime: $((SECONDS - T_START)) s wall (including the build)."
} >> "$OUT.tmp"
mv "$OUT.tmp" "$OUT"
echo "wrote $OUT in $((SECONDS - T_START)) s"
