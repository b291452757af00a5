"""explorer_latency: how fast the explorer app answers a change of setting in a real browser
(target: DDIM-50 answers within 3 s).

Starts ``python -m diffgesture_lite explore`` on 127.0.0.1 and opens it in headless Chromium
(Debian's ``chromium`` and ``chromium-driver``, through :mod:`diffgesture_lite.browser`), then
changes one setting at a time as a user does (t0 typed into its slider's readout, the noise
strategy chosen in its list, the seed typed into its box), with the app's DDIM-50 (eta 1) and
the skeleton animation on. For each change it times, from the keystroke or the choice:

* ``metrics``: the summary and the BC / jitter table of the new clip are on the page;
* ``answer``: the new still frames and sigma_a1(t)^2 curve are there too (the budget's measure);
* ``animation``: the new skeleton animation (``to_jshtml``) is there.

The page's own "sampled in" figure gives the sampling time inside the kernel. Also timed: the
first page load (Voila starts a kernel, loads the model, answers once). The machine's load is
recorded: on the shared 2-core machine the numbers measure the contention as much as the app.
Without Chromium or Selenium the benchmark is skipped and says how to install them.
"""

from __future__ import annotations

import os
import re
import statistics

from diffgesture_lite.browser import ExplorerPage, ExplorerServer, browser_missing, chrome

from .report import row, skipped
from .runner import Options

TARGET_S = 3.0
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


def run(opts: Options) -> dict:
    why = browser_missing()
    if why:
        return skipped(f"no headless Chromium: {why}")
    changes = opts.pick(ROUND * 2, ROUND[:4])
    load_start = os.getloadavg()[0]
    timings = []
    with ExplorerServer(timeout=300) as server:
        driver = chrome(width=1280, height=1800, wait_for_load=False)
        page = ExplorerPage(driver, server.url, timeout=120)
        try:
            first = page.open()
            for control, how, value, says in changes:
                state, t = page.change(_act(page, control, how, value), lambda s, says=says: says in s.text,
                                       f"{control} = {value}")
                sampled = re.search(r"sampled in ([0-9.]+) s", state.text)
                timings.append(t | {"change": f"{control}={value}",
                                    "sampled_s": float(sampled.group(1)) if sampled else None})
        finally:
            page.close()
    med = {k: statistics.median(x[k] for x in timings if x[k] is not None)
           for k in ("metrics_s", "figures_s", "animation_s", "sampled_s")}
    load_end = os.getloadavg()[0]
    note = f"{len(timings)} changes, load average {load_start:.1f} at the start"
    return {
        "settings": {"sampler": "ddim", "ddim_steps": 50, "eta": 1.0, "animate": True, "changes": len(timings),
                     "browser": "headless Chromium (Selenium)", "threads": 1,
                     "load_average_start": load_start, "load_average_end": load_end},
        "measurements": {"first_page_s": first, "median": med, "changes": timings},
        "rows": [
            row("answer to a setting change, DDIM-50 (metrics, still frames, sigma_a1 curve)", med["figures_s"], "s",
                target=("<=", TARGET_S), note=note),
            row("metrics on the page", med["metrics_s"], "s"),
            row("skeleton animation on the page", med["animation_s"], "s"),
            row("sampling inside the kernel (DDIM-50, batch 1, guided)", med["sampled_s"], "s"),
            row("first page load (kernel, model, first answer)", first, "s"),
        ],
    }
