"""Timing for the benchmarks: medians of repeats, interleaved runs, thread counts, the machine.

Every figure a benchmark reports is the median of repeats (:func:`stats`); :func:`time_interleaved`
takes turns between several functions so that a change in the machine's load hits all alike.
"""

from __future__ import annotations

import contextlib
import os
import platform
import statistics
import time
from collections.abc import Callable

import torch

__all__ = ["machine_info", "num_threads", "time_once", "time_repeats", "time_interleaved", "stats"]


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


def time_interleaved(fns: dict[str, Callable[[], object]], repeats: int, warmup: int = 1, rotate: bool = False,
                     cpu: dict[str, list[float]] | None = None) -> dict[str, list[float]]:
    """Like :func:`time_repeats` for several functions, taking turns in every repeat, so that a
    change in the machine's load hits all of them alike (for ratios between them).

    ``rotate`` shifts the order by one each repeat (A B, B A, ... for two), so that none always
    goes first. If ``cpu`` is a dict it also receives the process CPU seconds of every call: on a
    busy machine these move less than wall seconds with one thread (with more, they include the
    time threads spin waiting for each other).
    """
    for _ in range(warmup):
        for fn in fns.values():
            fn()
    out = {k: [] for k in fns}
    if cpu is not None:
        cpu.update({k: [] for k in fns})
    keys = list(fns)
    for i in range(repeats):
        order = keys[i % len(keys):] + keys[: i % len(keys)] if rotate else keys
        for k in order:
            c = time.process_time()
            out[k].append(time_once(fns[k]))
            if cpu is not None:
                cpu[k].append(time.process_time() - c)
    return out


def stats(times: list[float]) -> dict:
    """Median (the figure every benchmark reports), min, max and count of a list of seconds."""
    return {"median": statistics.median(times), "min": min(times), "max": max(times), "repeats": len(times)}
