"""suspension-inject: run scenario files against the ECU and the plant on CAN.

    suspension-inject check FILE...                 validate only (exit 0, or 2 with the errors)
    suspension-inject run FILE... --can vcan0 [--plant-can vcan1] [--out DIR]

Exit status: 0 every expectation of every file held; 1 an expectation failed or a run broke off
(see its report); 2 a file is invalid, an option is wrong, or this machine cannot run it.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="suspension-inject", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="Exit status: 0 all expectations held, 1 one failed or a run broke off, "
                                        "2 invalid file/options or this machine cannot run it.")
    ap.add_argument("--dbc", type=Path, help="the DBC (default: dbc/suspension.dbc of the checkout, else the "
                                             "packaged copy)")
    sub = ap.add_subparsers(dest="command", required=True)
    ck = sub.add_parser("check", help="validate scenario files")
    ck.add_argument("files", nargs="+", type=Path)
    rn = sub.add_parser("run", help="run scenario files and write a report per run")
    rn.add_argument("files", nargs="+", type=Path)
    rn.add_argument("--can", help="the ECU's interface (default: the file's [nodes] ecu_can, else vcan0)")
    rn.add_argument("--plant-can", help="the plant's interface (default: the file's [nodes] plant_can, else vcan1)")
    rn.add_argument("--out", type=Path, default=Path("inject-runs"),
                    help="reports go to OUT/<file name>/ (default: ./inject-runs)")
    rn.add_argument("--bin-dir", type=Path, help="where ecu, plant-emulator and canproto are (default: the "
                                                 "checkout's target/release, else PATH)")
    return ap


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    # before the first import of the DBC module, which loads the DBC
    if args.dbc is not None:
        if not args.dbc.is_file():
            print(f"suspension-inject: --dbc {args.dbc}: no such file", file=sys.stderr)
            return 2
        os.environ["SUSPENSION_INJECT_DBC"] = str(args.dbc.resolve())
    if getattr(args, "bin_dir", None) is not None:
        if not args.bin_dir.is_dir():
            print(f"suspension-inject: --bin-dir {args.bin_dir}: no such directory", file=sys.stderr)
            return 2
        os.environ["SUSPENSION_INJECT_BIN_DIR"] = str(args.bin_dir.resolve())
    try:
        from .scenario import ScenarioError, load

        scenarios = []
        errors = []
        for f in args.files:
            try:
                scenarios.append(load(f))
            except ScenarioError as e:
                errors.append(str(e))
    except Exception as e:  # the DBC itself (missing, or inconsistent E2E attributes)
        print(f"suspension-inject: {type(e).__name__}: {e}", file=sys.stderr)
        return 2
    for e in errors:
        print(f"suspension-inject: {e}", file=sys.stderr)
    if errors:
        return 2
    if args.command == "check":
        for sc in scenarios:
            print(f"{sc.path}: ok ({sc.name}: {len(sc.faults)} faults, {len(sc.expects)} expectations)")
        return 0
    from . import report, runner

    names = [sc.path.stem for sc in scenarios]
    worst = 0
    for sc, name in zip(scenarios, names):
        out = args.out / (name if names.count(name) == 1 else f"{sc.path.parent.name}-{name}")
        try:
            res = runner.run(sc, out, ecu_can=args.can, plant_can=args.plant_can,
                             log=lambda m: print(m, flush=True))
        except runner.SetupError as e:
            print(f"suspension-inject: {sc.path}: cannot run here: {e}", file=sys.stderr)
            return 2
        page = report.write(res)
        for o in res.outcomes:
            print(f"  {'pass' if o.passed else 'FAIL'}  {o.expect.label}: {o.measured}"
                  + (f" ({o.problem})" if o.problem else ""))
        if res.error:
            print(f"  run broke off: {res.error}")
        print(f"{sc.path}: {'PASS' if res.passed else 'FAIL'}; report {page}", flush=True)
        if not res.passed:
            worst = 1
    return worst


if __name__ == "__main__":
    sys.exit(main())
