"""notebooks: wall time of each notebook under nbmake (budget 90 s each) and of the whole test run
(budget 8 minutes on 2 cores).

Each notebook runs as ``python -m pytest notebooks/NN_x.ipynb -n 0 -p no:cacheprovider`` in its
own subprocess (pyproject's addopts add ``--nbmake``; ``-n 0``: one process, the kernel on the
threads a student's has); the time includes starting Python and the kernel, as a CI job pays it.
A full run then times the whole ``python -m pytest`` (tests/ and every notebook, on the two
workers of pyproject's addopts) the same way. On a machine with more than 2 CPUs the subprocesses are pinned to
2 of them (``taskset``) to match the budget's machine. With ``--quick`` only the first notebook
runs and the whole-suite run is skipped.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import time

from .report import COURSE, notebooks_block, row
from .runner import ROOT, Options

README_BLOCKS = {"notebooks": notebooks_block}     # the README's course table, with these run times
NOTEBOOK_BUDGET_S = 90.0
SUITE_BUDGET_S = 8 * 60.0
CORES = 2
_ANSI = re.compile(r"\x1b\[[0-9;]*m")


def _cpus() -> list[int]:
    return sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else list(range(os.cpu_count() or 1))


def _pin() -> list[str]:
    """``taskset -c a,b`` when there are more than 2 CPUs (and taskset), else nothing."""
    if len(_cpus()) > CORES and shutil.which("taskset"):
        return ["taskset", "-c", ",".join(str(c) for c in _cpus()[:CORES])]
    return []


def _cores_used() -> int:
    return CORES if _pin() else len(_cpus())


def _pytest(*args: str, timeout: float) -> dict:
    cmd = [*_pin(), sys.executable, "-m", "pytest", *args, "-p", "no:cacheprovider", "-q", "--color=no"]
    env = dict(os.environ, MPLBACKEND="Agg")
    t = time.perf_counter()
    try:
        done = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"command": " ".join(cmd), "seconds": time.perf_counter() - t, "returncode": None,
                "passed": False, "summary": f"timed out after {timeout:.0f} s", "output_tail": ""}
    seconds = time.perf_counter() - t
    lines = _ANSI.sub("", done.stdout + done.stderr).strip().splitlines() or [""]
    return {"command": " ".join(cmd), "seconds": seconds, "returncode": done.returncode,
            "passed": done.returncode == 0, "summary": lines[-1],   # e.g. "1 failed, 4 passed in 40.1s"
            "output_tail": "" if done.returncode == 0 else "\n".join(lines[-40:])}


def run(opts: Options) -> dict:
    notebooks = sorted((ROOT / "notebooks").glob("*.ipynb"))
    missing = sorted(set(COURSE) - {nb.name for nb in notebooks})
    if missing:
        raise RuntimeError(f"notebooks listed in benchmarks.report.COURSE but not found: {missing}")
    if opts.quick:
        notebooks = notebooks[:1]
    per = {nb.name: _pytest(f"notebooks/{nb.name}", "-n", "0", timeout=600) for nb in notebooks}
    rows = []
    for name, r in per.items():
        rows.append(row(name, r["seconds"], "s", target=("<=", NOTEBOOK_BUDGET_S),
                        note="" if r["passed"] else f"FAILED: {r['summary']}"))
        if not r["passed"]:
            rows[-1]["met"] = False
    total = sum(r["seconds"] for r in per.values())
    rows.append(row(f"all {len(per)} notebooks, one process each", total, "s"))
    suite = None
    if not opts.quick:
        suite = _pytest(timeout=3600)
        rows.append(row("whole `python -m pytest` (tests/ + notebooks)", suite["seconds"], "s",
                        target=("<=", SUITE_BUDGET_S), target_text="<= 8 min",
                        note=f"{_cores_used()} cores" + ("" if suite["passed"] else f"; FAILED: {suite['summary']}")))
        if not suite["passed"]:
            rows[-1]["met"] = False
    return {
        "settings": {"notebooks": [nb.name for nb in notebooks], "budget_per_notebook_s": NOTEBOOK_BUDGET_S,
                     "budget_suite_s": SUITE_BUDGET_S, "pinned_to": _pin() or None,
                     "suite": "measured" if suite else "skipped (--quick)"},
        "measurements": {"per_notebook": per, "notebooks_total_seconds": total, "suite": suite},
        "rows": rows,
    }
