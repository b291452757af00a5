"""explorer_latency: how fast the explorer app shows its first page and answers a change of setting
in a real browser, and how long the demo takes (issue 23's targets, on 2 cores: the first page with
its first answer within 8 s, a change of any setting fully answered within 1.5 s with the app's
starting sampler, ``python -m diffgesture_lite demo`` within 20 s).

Starts ``python -m diffgesture_lite explore`` on 127.0.0.1 and drives it with headless Chromium
(Debian's ``chromium`` and ``chromium-driver``, through ``tests/support/browser.py``):

* **first page** (``FIRST_PAGES`` times): with Voila's preheated kernel ready (it has run the
  notebook: imports, model, first answer drawn), a new browser opens the page; timed from the
  request until the whole first answer is on the page (the metrics, the still frames and the
  sigma_a1(t)^2 curve, the animation). The page then closes and the next run waits until Voila has
  preheated the kernel that replaces it. The kernel sampled before the page was asked for, so
  sampling is no part of this wait (the page's "sampled in" is recorded all the same);
* **first page without a preheated kernel** (once, for information): a second page opened while
  the first holds the pool's kernel and its replacement is still starting, as when two visitors
  come at once: it waits for a kernel to start and run the notebook;
* **change of setting** (``ROUND`` twice): one setting at a time as a user changes it (t0 typed
  into its slider's readout, the noise strategy chosen in its list, the seed typed into its box)
  with the app's starting sampler (DPM-Solver++, 20 steps) and the animation on, each timed from
  the keystroke or the choice until the new metrics, then the new still frames and curve, then the
  new animation are on the page; the page's status line gives the kernel's own seconds (sampling,
  and the whole answer with its drawing), so the sampler's share of the wait is known;
* **demo** (``DEMO_RUNS`` times): ``python -m diffgesture_lite demo`` in a fresh process each, its
  wall time, and from its ``demo.json`` the seconds of sampling (DDPM-500 over an 8 s talk) and of
  writing the GIF.

Every figure is the median of its runs. The machine's load is recorded: on a shared 2-core machine
the numbers measure the contention as much as the app. Without Chromium or Selenium the browser
parts are skipped (the row says how to install them) and the demo is still timed.
"""

from __future__ import annotations

import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from tests.support.browser import ExplorerPage, ExplorerServer, browser_missing, chrome

from .report import row
from .runner import ROOT, Options

FIRST_PAGE_TARGET_S = 8.0
CHANGE_TARGET_S = 1.5
DEMO_TARGET_S = 20.0
FIRST_PAGES = 5
DEMO_RUNS = 5
# (control, how, value, what the new summary says): one round visits every kind of change
ROUND = [("t0", "slider", 60, "t0=60"), ("noise", "select", "thresholding", "Thresholding(t0=60"),
         ("t0", "slider", 100, "Thresholding(t0=100"), ("seed", "text", 3, "seed 3;"),
         ("noise", "select", "smooth", "Smooth(ramp='quadratic', t0=100"), ("t0", "slider", 25, "t0=25,"),
         ("seed", "text", 0, "seed 0;"), ("noise", "select", "naive", "Naive(num_steps"),
         ("noise", "select", "smooth", "Smooth(ramp='quadratic', t0=25,")]


def _act(page: ExplorerPage, control: str, how: str, value):
    if how == "slider":
        return lambda: page.type_into_slider(control, value)
    if how == "select":
        return lambda: page.select(control, value)
    return lambda: page.type_into_text(control, value)


def _seconds(pattern: str, text: str) -> float | None:
    m = re.search(pattern + r" ([0-9.]+) s", text)
    return float(m.group(1)) if m else None


def _page(server: ExplorerServer) -> ExplorerPage:
    return ExplorerPage(chrome(width=1280, height=1800, wait_for_load=False), server.url, timeout=300)


def _load() -> float:
    return round(os.getloadavg()[0], 2)


def _median(xs):
    xs = [x for x in xs if x is not None]
    return statistics.median(xs) if xs else None


def browser_parts(opts: Options) -> dict:
    """The first pages, one page without a preheated kernel, and the changes of setting."""
    n_first = opts.pick(FIRST_PAGES, 1)
    changes = opts.pick(ROUND * 2, ROUND[:4])
    first, cold, timings = [], None, []
    with ExplorerServer(timeout=300) as server:
        preheat = server.wait_for_kernels(1, timeout=300)
        load_first = _load()
        for i in range(n_first):
            page = _page(server)
            try:
                t = page.open()
                text = page.state().text
            finally:
                page.close()
            first.append({"seconds": t, "sampled_s": _seconds("sampled in", text), "load_average": _load()})
            server.wait_for_kernels(i + 2, timeout=300)            # the kernel that replaces this page's
        page = _page(server)
        try:
            page.open()
            server.wait_for_kernels(n_first + 2, timeout=300)      # no preheating while the changes are timed
            load_changes = _load()
            for control, how, value, says in changes:
                state, t = page.change(_act(page, control, how, value), lambda s, says=says: says in s.text,
                                       f"{control} = {value}")
                timings.append(t | {"change": f"{control}={value}", "sampled_s": _seconds("sampled in", state.text),
                                    "kernel_s": _seconds("answered in", state.body)})
            # a second visitor while the pool's kernel is taken and its replacement is still starting
            taker, second = _page(server), _page(server)
            try:
                taker.d.get(taker.url)                             # takes the preheated kernel
                time.sleep(0.5)
                cold = second.open()
            finally:
                taker.close()
                second.close()
        finally:
            page.close()
    return {"preheat_s": preheat, "first_pages": first, "changes": timings, "cold_page_s": cold,
            "load_average_first_pages": load_first, "load_average_changes": load_changes}


def demo_runs(opts: Options) -> list[dict]:
    """``python -m diffgesture_lite demo`` in fresh processes: wall time and demo.json's timings."""
    runs = []
    with tempfile.TemporaryDirectory(prefix="diffgesture_demo_") as tmp:
        for _ in range(opts.pick(DEMO_RUNS, 1)):
            load = _load()
            t = time.perf_counter()
            subprocess.run([sys.executable, "-m", "diffgesture_lite", "demo", "--out-dir", tmp, "--overwrite"],
                           check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
            wall = time.perf_counter() - t
            report = json.loads((Path(tmp) / "demo.json").read_text())
            runs.append({"wall_s": wall, "load_average": load, **report["timings_s"],
                         "sampling": report["sampling"], "windows": report.get("windows")})
    return runs


def run(opts: Options) -> dict:
    why = browser_missing()
    load_start = _load()
    browser = None if why else browser_parts(opts)
    demos = demo_runs(opts)
    rows = []
    med = {}
    if browser is None:
        rows.append(row("app: first page and changes of setting (skipped)", None, display="skipped",
                        note=f"no headless Chromium: {why}"))
    else:
        ch, first = browser["changes"], browser["first_pages"]
        med = {k: _median(x[k] for x in ch) for k in ("metrics_s", "figures_s", "animation_s", "sampled_s", "kernel_s")}
        med["first_page_s"] = _median(x["seconds"] for x in first)
        share = med["sampled_s"] / med["animation_s"] if med["sampled_s"] and med["animation_s"] else None
        kernel_share = med["kernel_s"] / med["animation_s"] if med["kernel_s"] and med["animation_s"] else None
        fs = [x["seconds"] for x in first]
        rows += [
            row("app: first page with a preheated kernel, from the request to the whole first answer (metrics, "
                "still frames, curve, animation)", med["first_page_s"], "s", target=("<=", FIRST_PAGE_TARGET_S),
                note=f"median of {len(fs)} pages, {min(fs):.3g}-{max(fs):.3g} s; sampled before the page was asked "
                     f"for; load average {browser['load_average_first_pages']:.1f} at the start"),
            row("app: first page without a preheated kernel (a second visitor at once: a kernel starts and runs "
                "the notebook)", browser["cold_page_s"], "s", note="1 page"),
            row("app: change of a setting fully answered, DPM-Solver++ 20 (metrics, still frames, curve, "
                "animation)", med["animation_s"], "s", target=("<=", CHANGE_TARGET_S),
                note=f"median of {len(ch)} changes of t0, strategy and seed; load average "
                     f"{browser['load_average_changes']:.1f} at the start"),
            row("app: the change's metrics on the page", med["metrics_s"], "s"),
            row("app: the change's still frames and curve on the page", med["figures_s"], "s"),
            row("app: the change's sampling in the kernel (DPM-Solver++ 20, batch 1, guided)", med["sampled_s"], "s",
                note=None if share is None else f"{share:.0%} of the answer; the kernel's whole answer "
                                                f"{med['kernel_s']:.2f} s ({kernel_share:.0%}), the rest is the page"),
        ]
    walls = [d["wall_s"] for d in demos]
    demo = {k: _median(d[k] for d in demos) for k in ("wall_s", "generation", "gif")}
    rows.append(row("demo: python -m diffgesture_lite demo, a fresh process (8 s talk, DDPM-500, GIF)",
                    demo["wall_s"], "s", target=("<=", DEMO_TARGET_S),
                    note=f"median of {len(walls)} runs, {min(walls):.3g}-{max(walls):.3g} s; sampling "
                         f"{demo['generation']:.3g} s ({demo['generation'] / demo['wall_s']:.0%}), GIF "
                         f"{demo['gif']:.3g} s; load average {demos[0]['load_average']:.1f} at the start"))
    return {
        "settings": {"app_sampler": "dpmpp", "dpmpp_steps": 20, "animate": True, "first_pages": len(browser["first_pages"])
                     if browser else 0, "changes": len(browser["changes"]) if browser else 0, "demo_runs": len(demos),
                     "browser": "headless Chromium (Selenium)" if browser else f"skipped: {why}",
                     "threads": 1, "threads_note": "the app's kernels and the demo take one torch thread (the demo "
                     "unless OMP_NUM_THREADS is set)", "load_average_start": load_start, "load_average_end": _load()},
        "measurements": {"median": med, "demo_median": demo, "browser": browser, "demo_runs": demos},
        "rows": rows,
    }
