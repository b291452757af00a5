"""Shared pieces of the benchmarks: options, timing with medians, machine info, FLOPs, rows, files.

Every benchmark module defines ``run(opts: Options) -> dict`` returning ``settings``,
``measurements`` and ``rows``; :func:`run_benchmark` adds the machine and wall time and writes
the JSON, and :func:`update_readme` turns the saved (non-quick) results into the README table.
A row is one line of that table: a measure, its value, and optionally a target with met/missed.
"""

from __future__ import annotations

import contextlib
import datetime
import json
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import torch

from . import BENCHMARKS

ROOT = Path(__file__).resolve().parents[1]
RESULTS = Path(__file__).resolve().parent / "results"
README = ROOT / "README.md"
MARKER = "benchmarks"
SECTION = "## Benchmarks"


@dataclass(frozen=True)
class Options:
    """What the command line passes to every benchmark."""

    quick: bool = False
    threads: int | None = None      # override torch threads (default: each benchmark's own choice)
    model: str | None = None        # checkpoint folder (default: assets/tiny_model)
    ae: str | None = None           # FGD auto-encoder path stem (default: assets/pose_ae)

    def pick(self, full, quick):
        """``full`` normally, ``quick`` with --quick."""
        return quick if self.quick else full


# ----------------------------------------------------------------------------------------------
# machine and threads
# ----------------------------------------------------------------------------------------------


def machine_info() -> dict:
    """The machine a result was measured on."""
    affinity = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
    return {
        "cpu_count": os.cpu_count(),
        "cpus_available": affinity,
        "processor": platform.processor() or platform.machine(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "load_average": [round(x, 2) for x in os.getloadavg()] if hasattr(os, "getloadavg") else None,
    }


@contextlib.contextmanager
def num_threads(n: int | None):
    """Run the block with ``n`` torch threads (and n BLAS/OpenMP threads where threadpoolctl is
    installed); ``None`` leaves the current setting. The previous setting is restored."""
    if n is None:
        yield torch.get_num_threads()
        return
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        try:
            from threadpoolctl import threadpool_limits
        except ImportError:
            limits = contextlib.nullcontext()
        else:
            limits = threadpool_limits(n)
        with limits:
            yield n
    finally:
        torch.set_num_threads(before)


# ----------------------------------------------------------------------------------------------
# timing
# ----------------------------------------------------------------------------------------------


def time_once(fn: Callable[[], object]) -> float:
    """Wall seconds of one call."""
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def time_repeats(fn: Callable[[], object], repeats: int, warmup: int = 1, number: int = 1) -> list[float]:
    """Seconds per call of ``fn``: ``repeats`` timings, each the mean over ``number`` calls,
    after ``warmup`` untimed calls."""
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(repeats):
        t = time.perf_counter()
        for _ in range(number):
            fn()
        out.append((time.perf_counter() - t) / number)
    return out


def time_interleaved(fns: dict[str, Callable[[], object]], repeats: int, warmup: int = 1) -> dict[str, list[float]]:
    """Like :func:`time_repeats` for several functions, taking turns in every repeat, so that a
    change in the machine's load hits all of them alike (for ratios between them)."""
    for _ in range(warmup):
        for fn in fns.values():
            fn()
    out = {k: [] for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            out[k].append(time_once(fn))
    return out


def stats(times: list[float]) -> dict:
    """Median (the figure every benchmark reports), min, max and count of a list of seconds."""
    return {"median": statistics.median(times), "min": min(times), "max": max(times), "repeats": len(times)}


def median(xs) -> float:
    return statistics.median(list(xs))


# ----------------------------------------------------------------------------------------------
# the shipped model
# ----------------------------------------------------------------------------------------------


def checkpoint_path(opts: Options) -> Path:
    from diffgesture_lite.checkpoint import DEFAULT_MODEL_PATH

    return Path(opts.model) if opts.model else DEFAULT_MODEL_PATH


def tiny_model(opts: Options, fresh_ok: bool = True):
    """(model, description): the shipped (or --model) checkpoint if there is one, else (with
    ``fresh_ok``) a fresh tiny DiffGesture with random weights, fine for speed and memory."""
    from diffgesture_lite import DiffGesture, preset
    from diffgesture_lite.checkpoint import load_model

    path = checkpoint_path(opts)
    if path.is_dir() or not fresh_ok:
        return load_model(path).eval(), str(path)
    torch.manual_seed(0)
    return DiffGesture(preset("tiny")).eval(), "fresh tiny DiffGesture (random weights; speed only)"


# ----------------------------------------------------------------------------------------------
# FLOPs and the matmul ceiling
# ----------------------------------------------------------------------------------------------


def _sdpa_fwd(query, key, value, *args, out_shape=None, **kwargs) -> int:
    b, h, s_q, d = query
    s_k, d_v = key[-2], value[-1]
    return 2 * b * h * s_q * s_k * d + 2 * b * h * s_q * s_k * d_v      # q k^T, then (scores) v


def _sdpa_bwd(grad_out, query, key, value, *args, out_shape=None, **kwargs) -> int:
    b, h, s_q, d = query
    s_k, d_v = key[-2], value[-1]
    # recompute scores; grad wrt scores and v; grad wrt q and k: five matmuls
    return 2 * b * h * s_q * s_k * (d + d_v + d_v + d + d)


def _flop_mapping() -> dict:
    """FlopCounterMode has no formula for the CPU flash-attention kernels that timm's Block calls
    through scaled_dot_product_attention; count them as the two (forward) and five (backward)
    matmuls they are, like torch's formulas for the GPU kernels."""
    aten = torch.ops.aten
    mapping = {}
    for name, f in (("_scaled_dot_product_flash_attention_for_cpu", _sdpa_fwd),
                    ("_scaled_dot_product_flash_attention_for_cpu_backward", _sdpa_bwd)):
        if hasattr(aten, name):
            mapping[getattr(aten, name)] = f
    return mapping


def count_flops(fn: Callable[[], object]) -> dict:
    """FLOPs of one call of ``fn`` (matmuls, convolutions, attention), total and per operator."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False, custom_mapping=_flop_mapping()) as fc:
        fn()
    per_op = {str(k): int(v) for k, v in fc.get_flop_counts().get("Global", {}).items()}
    return {"total": int(fc.get_total_flops()), "per_op": per_op}


def matmul_gflops(n: int = 1024, repeats: int = 20) -> dict:
    """The machine's float32 matmul rate (n x n @ n x n, 2 n^3 FLOPs), median over repeats, at
    the current thread count: the ceiling a dense model's FLOP rate can be compared with."""
    g = torch.Generator().manual_seed(0)
    a, b = torch.randn(n, n, generator=g), torch.randn(n, n, generator=g)
    times = time_repeats(lambda: a @ b, repeats, warmup=3)
    s = stats(times)
    return {"n": n, "gflops": 2 * n ** 3 / s["median"] / 1e9, "seconds": s, "threads": torch.get_num_threads()}


# ----------------------------------------------------------------------------------------------
# rows of the README table
# ----------------------------------------------------------------------------------------------

_OPS = {"<": lambda v, b: v < b, "<=": lambda v, b: v <= b, ">": lambda v, b: v > b, ">=": lambda v, b: v >= b}


def fmt(value: float, unit: str = "", digits: int = 3) -> str:
    """A number with ``digits`` significant digits (no exponent for ordinary magnitudes) and its unit."""
    if value is None:
        return "—"
    v = float(value)
    if abs(v) < 10.0 ** -(digits + 3):   # round-off (an FGD of a set with itself), not a value
        v = 0.0
    text = f"{v:,.0f}" if abs(v) >= 10 ** digits else f"{v:.{digits}g}"
    sep = "" if unit in ("x", "%") else " "
    return f"{text}{sep}{unit}" if unit else text


def row(measure: str, value: float | None, unit: str = "", digits: int = 3,
        target: tuple[str, float] | None = None, note: str = "", target_text: str | None = None,
        display: str | None = None) -> dict:
    """One table row. ``target`` is ``(op, bound)`` with op in < <= > >=; met is decided here.
    ``display`` replaces the formatted value (for a row that shows several numbers)."""
    r = {"measure": measure, "value": None if value is None else float(value), "unit": unit,
         "display": display or fmt(value, unit, digits), "target": None, "met": None, "note": note}
    if target is not None:
        op, bound = target
        r["target"] = target_text or f"{op} {fmt(bound, unit, digits)}"
        r["met"] = None if value is None else bool(_OPS[op](float(value), bound))
    return r


def skipped(reason: str) -> dict:
    """The result of a benchmark that could not run here (it says why)."""
    return {"skipped": reason, "settings": {}, "measurements": {},
            "rows": [{"measure": "(skipped)", "value": None, "unit": "", "display": "skipped", "target": None,
                      "met": None, "note": reason}]}


# ----------------------------------------------------------------------------------------------
# running and saving
# ----------------------------------------------------------------------------------------------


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


def _status(r: dict) -> str:
    if r.get("met") is None:
        return "—"
    return "met" if r["met"] else "**missed**"


def _cell(text: str) -> str:
    return " ".join(str(text).split()).replace("|", "\\|")


def _machine_line(m: dict) -> str:
    threads = m.get("torch_threads")
    return (f"{m.get('platform')}, {m.get('processor')}, {m.get('cpus_available') or m.get('cpu_count')} CPUs, "
            f"Python {m.get('python')}, torch {m.get('torch')} (default {threads} threads), "
            f"load average {(m.get('load_average') or ['?'])[0]} at the start")


def results_table(results: list[dict]) -> str:
    """The Markdown table of saved results, with the machines they were measured on."""
    lines = ["| benchmark | measure | result | target | status |", "|---|---|---|---|---|"]
    machines: dict[str, list[str]] = {}
    for res in results:
        name = res["benchmark"]
        for r in res["rows"]:
            measure = r["measure"] + (f" ({r['note']})" if r.get("note") else "")
            cells = (name, measure, r["display"], r["target"] or "—", _status(r))
            lines.append("| " + " | ".join(_cell(c) for c in cells) + " |")
        threads = res.get("settings", {}).get("threads")
        when = (f"{threads} thread{'s' if threads != 1 else ''}, " if threads else "") + res["started"][:10]
        machines.setdefault(_machine_line(res["machine"]), []).append(f"{name} ({when})")
    lines.append("")
    lines.append("Figures are medians of repeats (settings and every repeat in `benchmarks/results/*.json`).")
    for line, names in machines.items():
        lines.append(f"Measured on {line}: {', '.join(names)}.")
    return "\n".join(lines)


def ensure_readme_section(path: Path = README) -> None:
    """Add a "## Benchmarks" section with the markers just before "## Cite" if it is missing."""
    src = path.read_text()
    if f"<!-- {MARKER}:start -->" in src:
        return
    section = (f"{SECTION}\n\n"
               "Speed, memory and run-time budgets, measured by `python -m benchmarks` (all; or name some,\n"
               "e.g. `python -m benchmarks sampling noise`; `--quick` for a smoke test that leaves this table\n"
               "alone). Every figure is a median of repeats; the JSON files in `benchmarks/results/` hold the\n"
               "settings, every repeat and the machine. Where a target is missed the table says so.\n\n"
               f"<!-- {MARKER}:start -->\n(not yet generated)\n<!-- {MARKER}:end -->\n\n")
    if "## Cite" in src:
        src = src.replace("## Cite", section + "## Cite", 1)
    else:
        src = src.rstrip("\n") + "\n\n" + section
    path.write_text(src)


def update_readme(path: Path = README) -> None:
    """Regenerate the README table from the saved full (non-quick) results."""
    from diffgesture_lite.evaluate import write_between_markers

    ensure_readme_section(path)
    results = load_results(quick=False)
    text = results_table(results) if results else "(not yet generated)"
    write_between_markers(path, MARKER, text)
    timed = next((r for r in results if r["benchmark"] == "notebooks"), None)
    if timed is not None:
        from .notebooks import course_table

        write_between_markers(path, "notebooks", course_table(timed))
