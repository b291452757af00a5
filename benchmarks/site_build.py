"""site_build: wall time of ``python docs/build.py`` (target: 6 minutes on 2 cores).

Builds the whole course site into a temporary folder in a subprocess, as a user or CI does:
every notebook executed by myst-nb (two at a time, one thread each), then Sphinx writes the
HTML. On a machine with more than 2 CPUs the build is pinned to 2 of them (``taskset``), as the
notebooks benchmark is. The build's own log gives each notebook's execution time. ``--quick``
builds notebook 00 only. Skipped without the site's extra (``pip install -e ".[site]"``).
"""

from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from .notebooks import _cores_used, _pin
from .report import row, skipped
from .runner import ROOT, Options

TARGET_S = 6 * 60.0


def run(opts: Options) -> dict:
    missing = [m for m in ("sphinx", "myst_nb", "furo") if importlib.util.find_spec(m) is None]
    if missing:
        return skipped(f"the site build needs {', '.join(missing)}: pip install -e \".[site]\"")
    selection = opts.pick([], ["00"])
    load_start = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="diffgesture_site_") as tmp:
        cmd = [*_pin(), sys.executable, "docs/build.py", "--out", str(Path(tmp) / "site"),
               *(["--notebooks", *selection] if selection else [])]
        env = dict(os.environ, OMP_NUM_THREADS="1")
        t = time.perf_counter()
        done = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
        seconds = time.perf_counter() - t
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{(done.stdout + done.stderr)[-3000:]}")
    per_nb = {Path(m[0]).name: float(m[1])
              for m in re.findall(r"(\S+\.ipynb): Executed notebook in ([0-9.]+) seconds", done.stdout + done.stderr)}
    slowest = max(per_nb, key=per_nb.get) if per_nb else None
    note = (f"{len(per_nb)} notebooks executed, 2 at a time, {_cores_used()} cores, "
            f"load average {load_start:.1f} at the start")
    rows = [row("whole site: notebooks executed and HTML written", seconds, "s", target=("<=", TARGET_S), note=note)]
    if slowest:
        rows.append(row(f"slowest notebook to execute ({slowest})", per_nb[slowest], "s"))
        rows.append(row("sum of the notebooks' execution times", sum(per_nb.values()), "s"))
    return {"settings": {"command": " ".join(cmd[len(_pin()):]), "notebooks": selection or "all", "jobs": 2,
                         "cores": _cores_used(), "load_average_start": load_start,
                         "load_average_end": os.getloadavg()[0]},
            "measurements": {"seconds": seconds, "notebook_seconds": per_nb}, "rows": rows}
