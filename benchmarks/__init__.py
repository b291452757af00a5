"""Benchmarks of diffgesture_lite: speed, memory, the notebooks' run time and the stabilizer's effect.

Run all with ``python -m benchmarks`` or some by name (``python -m benchmarks noise sampling``);
``--quick`` makes every benchmark small enough for a smoke test. Each writes a JSON file under
``benchmarks/results/`` (``results/quick/`` with ``--quick``) holding the machine it ran on and
its figures, which are medians of repeats; a full run also regenerates the table in README.md.
This module stays free of heavy imports, so the memory benchmark's subprocesses start clean.
"""

BENCHMARKS = ("data", "train_speed", "sampling", "noise", "paper_scale", "stabilizer_effect", "dpmpp",
              "memory", "notebooks", "site_build", "explorer_latency")

DESCRIPTIONS = {
    "data": "generating SyntheticCoSpeech windows on one core",
    "train_speed": "tiny-preset training steps/s at batch 32, encoder vs denoiser, GFLOP/s",
    "sampling": "clips/s for DDPM-500 and DDIM-50, and the sampler's overhead per step",
    "noise": "smooth-sampling noise: the authors' per-frame loop vs the vectorised Smooth.sample",
    "paper_scale": "ted_gesture DDPM-500: ours vs the authors' sampling loop timed in turns (batch 1/32, "
                   "1/2 threads), where a step's time goes, inference_mode, torch.compile",
    "stabilizer_effect": "jitter / FGD / BC of naive, thresholding, smooth; DDIM-50 vs DDPM-500",
    "dpmpp": "DPM-Solver++ at 5-25 steps vs DDPM-500 and the probability-flow ODE (DDIM-500): FGD, BC own - other, "
             "Diversity, jerk, acceleration, wall time, two seeds",
    "memory": "peak RSS of a training run and of a sampling run, each in a fresh process",
    "notebooks": "wall time of each notebook under nbmake and of the whole pytest run",
    "site_build": "wall time of python docs/build.py (every notebook executed, HTML written)",
    "explorer_latency": "seconds the explorer app takes in headless Chromium to show its first page and to answer "
                        "a setting change, and the demo's run time",
}
