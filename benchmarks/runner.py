"""Running a benchmark: the options every benchmark takes, and its JSON result file.

Every benchmark module defines ``run(opts: Options) -> dict`` returning ``settings``,
``measurements`` and ``rows``; :func:`run_benchmark` adds the machine and wall time and writes the
JSON to ``benchmarks/results/`` (``results/quick/`` with ``--quick``).
"""

from __future__ import annotations

import datetime
import json
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from . import BENCHMARKS
from .timing import machine_info, num_threads

__all__ = ["ROOT", "RESULTS", "Options", "results_dir", "run_benchmark", "load_results"]

ROOT = Path(__file__).resolve().parents[1]
RESULTS = Path(__file__).resolve().parent / "results"


@dataclass(frozen=True)
class Options:
    """What the command line passes to every benchmark."""

    quick: bool = False
    threads: int | None = None      # override torch threads (default: each benchmark's own choice)
    model: str | None = None        # checkpoint folder (default: the package's shipped tiny model)
    ae: str | None = None           # FGD auto-encoder path stem (default: the package's pose_ae)

    def pick(self, full, quick):
        """``full`` normally, ``quick`` with --quick."""
        return quick if self.quick else full


def results_dir(quick: bool) -> Path:
    return RESULTS / "quick" if quick else RESULTS


def run_benchmark(name: str, opts: Options) -> dict:
    """Import ``benchmarks.<name>``, run it, add the machine and timings, write its JSON."""
    import importlib

    module = importlib.import_module(f"benchmarks.{name}")
    started = datetime.datetime.now().astimezone().isoformat(timespec="seconds")
    machine = machine_info()
    t = time.perf_counter()
    with num_threads(opts.threads):
        result = module.run(opts)
    result = {"benchmark": name, "quick": opts.quick, "started": started,
              "wall_seconds": round(time.perf_counter() - t, 2), "machine": machine,
              "load_average_end": machine_info()["load_average"], "options": asdict(opts),
              "command": " ".join([Path(sys.executable).name, "-m", "benchmarks", *sys.argv[1:]]), **result}
    out = results_dir(opts.quick) / f"{name}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2, default=_json_default) + "\n")
    result["path"] = str(out)
    return result


def _json_default(o):
    return o.item() if hasattr(o, "item") else str(o)   # numpy / torch scalars, paths


def load_results(quick: bool = False) -> list[dict]:
    """The saved results, in the order of :data:`BENCHMARKS`."""
    out = []
    for name in BENCHMARKS:
        p = results_dir(quick) / f"{name}.json"
        if p.is_file():
            out.append(json.loads(p.read_text()))
    return out
