"""memory: peak resident memory of a training run and of a sampling run, each in a fresh process.

Each job runs in its own ``python -m benchmarks.memory JOB`` subprocess and reports
``resource.getrusage(RUSAGE_SELF).ru_maxrss`` (KiB on Linux) at its end, so the jobs cannot
inflate each other's peaks. The job is started through ``/bin/sh`` as a forked grandchild: on
Linux a process exec'd straight from this (large) one inherits its peak RSS as its own starting
ru_maxrss, whereas a process forked by a small shell starts from the shell's.

Jobs:

* ``baseline``: importing torch and diffgesture_lite, nothing else;
* ``train``: the train split (1,008 windows with audio) and 100 tiny training steps at batch 32
  through :func:`diffgesture_lite.train.train`;
* ``sample``: DDPM-500 with guidance at batch 32 with the tiny model (the shipped one if present).

With ``--quick``: 4 training talks and 5 steps; sampling unchanged.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys

from .report import row
from .runner import ROOT, Options

JOBS = ("baseline", "train", "sample")


def _peak_mib() -> float:
    kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return kib / 1024 if sys.platform.startswith("linux") else kib / 2 ** 20  # macOS reports bytes


def _child(argv) -> None:
    p = argparse.ArgumentParser()
    p.add_argument("job", choices=JOBS)
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--talks", type=int, default=None)
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--model", default=None)
    a = p.parse_args(argv)
    import torch

    import diffgesture_lite  # noqa: F401  (the baseline is this import)

    if a.threads:
        torch.set_num_threads(a.threads)
    info = {}
    if a.job == "train":
        from diffgesture_lite import DiffGesture, SyntheticCoSpeech, preset
        from diffgesture_lite.train import train

        torch.manual_seed(0)
        ds = SyntheticCoSpeech("train", n_talks=a.talks)
        hist = train(DiffGesture(preset("tiny")), ds, train_steps=a.steps, batch_size=32, progress=False)
        info = {"windows": len(ds), "steps": a.steps, "steps_per_second": hist["steps_per_second"]}
    elif a.job == "sample":
        from diffgesture_lite import SyntheticCoSpeech

        from .shipped import tiny_model

        model, which = tiny_model(Options(model=a.model))
        ds = SyntheticCoSpeech("test", n_talks=2)
        B = 32
        x = model.sample(ds.poses[:B, : model.cfg.n_pre_poses], ds.audio[:B],
                         generator=torch.Generator().manual_seed(0))
        info = {"model": which, "batch": B, "sampler": "ddpm", "steps": model.schedule.num_steps,
                "finite": bool(torch.isfinite(x).all())}
    print(json.dumps({"job": a.job, "peak_rss_mib": _peak_mib(), "threads": torch.get_num_threads(), **info}))


def _spawn(job: str, opts: Options, *args: str) -> dict:
    cmd = [sys.executable, "-m", "benchmarks.memory", job, *args]
    if opts.threads:
        cmd += ["--threads", str(opts.threads)]
    if opts.model:
        cmd += ["--model", str(opts.model)]
    if os.path.exists("/bin/sh"):  # fork from a small shell (not exec in place), see the docstring
        cmd = ["/bin/sh", "-c", '"$0" "$@"; exit $?', *cmd]
    env = dict(os.environ, MPLBACKEND="Agg")
    done = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=1800)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({done.returncode}):\n{done.stderr[-3000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def run(opts: Options) -> dict:
    steps = opts.pick(100, 5)
    train_args = ["--steps", str(steps)] + (["--talks", "4"] if opts.quick else [])
    jobs = {"baseline": _spawn("baseline", opts), "train": _spawn("train", opts, *train_args),
            "sample": _spawn("sample", opts)}
    base = jobs["baseline"]["peak_rss_mib"]
    t, s = jobs["train"], jobs["sample"]
    return {
        "settings": {"threads": t["threads"], "train_steps": steps, "train_windows": t["windows"],
                     "sample_batch": s["batch"],
                     "sample_model": s["model"], "measure": "ru_maxrss of a fresh subprocess per job"},
        "measurements": jobs,
        "rows": [
            row("baseline: import torch + diffgesture_lite", base, "MiB"),
            row(f"training, {steps} tiny steps at batch 32", t["peak_rss_mib"], "MiB",
                note=f"{t['windows']} windows; +{t['peak_rss_mib'] - base:.0f} MiB over baseline"),
            row("sampling, DDPM-500 at batch 32", s["peak_rss_mib"], "MiB",
                note=f"+{s['peak_rss_mib'] - base:.0f} MiB over baseline"),
        ],
    }


if __name__ == "__main__":
    _child(sys.argv[1:])
