"""``python -m benchmarks [names...] [--quick]``: run all benchmarks or the named ones."""

from __future__ import annotations

import argparse
import os
import sys
import time
import traceback

from . import BENCHMARKS, DESCRIPTIONS


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python -m benchmarks",
        description="Benchmarks of diffgesture_lite. Results go to benchmarks/results/*.json; a full "
                    "run (not --quick) also regenerates the table in README.md.",
        epilog="benchmarks: " + "; ".join(f"{k}: {v}" for k, v in DESCRIPTIONS.items()))
    p.add_argument("names", nargs="*", metavar="name",
                   help=f"benchmarks to run (default: all): {', '.join(BENCHMARKS)}")
    p.add_argument("--quick", action="store_true",
                   help="small repeats and fewer steps, for a smoke test; JSON to results/quick/, README untouched")
    p.add_argument("--threads", type=int, default=None,
                   help="torch threads for every benchmark, overriding their own choice (default: torch's "
                        "default; data uses 1, paper_scale times 1 and 2)")
    p.add_argument("--model", default=None, help="checkpoint folder (default: the package's shipped tiny model)")
    p.add_argument("--ae", default=None, help="FGD auto-encoder path stem (default: the package's pose_ae)")
    p.add_argument("--no-readme", action="store_true", help="do not regenerate the README table")
    p.add_argument("--list", action="store_true", help="list the benchmarks and exit")
    args = p.parse_args(argv)
    unknown = [n for n in args.names if n not in BENCHMARKS]
    if unknown:
        p.error(f"unknown benchmark(s) {unknown}; choose from {list(BENCHMARKS)}")
    if args.threads is not None and args.threads < 1:
        p.error("--threads must be >= 1")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.list:
        for k, v in DESCRIPTIONS.items():
            print(f"{k:18s} {v}")
        return 0
    os.environ.setdefault("MPLBACKEND", "Agg")
    from .report import update_readme
    from .runner import Options, run_benchmark

    opts = Options(quick=args.quick, threads=args.threads, model=args.model, ae=args.ae)
    names = args.names or list(BENCHMARKS)
    failed = []
    for name in names:
        print(f"== {name}{' (quick)' if opts.quick else ''}: {DESCRIPTIONS[name]}", flush=True)
        t = time.perf_counter()
        try:
            res = run_benchmark(name, opts)
        except Exception:  # report and go on with the others
            traceback.print_exc()
            failed.append(name)
            continue
        if res.get("skipped"):
            print(f"   skipped: {res['skipped']}")
        for r in res["rows"]:
            status = "" if r["met"] is None else ("  [met]" if r["met"] else "  [MISSED]")
            target = f"  (target {r['target']})" if r["target"] else ""
            note = f"  [{r['note']}]" if r.get("note") else ""
            print(f"   {r['measure']}: {r['display']}{target}{status}{note}")
        print(f"   -> {res['path']} ({time.perf_counter() - t:.1f} s)", flush=True)
    if not opts.quick and not args.no_readme:
        update_readme()
        print("README.md benchmarks table regenerated")
    if failed:
        print(f"failed: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
