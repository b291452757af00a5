"""noise: the smooth-sampling noise of one reverse step, drawn as the authors' code draws it (a
Python loop over frames) against the vectorised ``Smooth.sample`` (target: >= 10x at batch 1).

The authors' sampler (``DiffusionNet.sample``), for 1 < t < t0 with ``sigma_a = (t - t0)^2 / t0^2``,
draws a full z it then discards, a shared ``z0 = sigma_a * randn(B, 1, C)`` and then, frame by
frame, ``z_n = sqrt(1 - sigma_a^2) * randn(B, 1, C) + z0``. :func:`authors_loop` does the same.
``Smooth.sample`` makes the same two draws as two tensors and mixes them in one expression.
Both are timed at a step inside the smooth ramp (t = 10, t0 = 25), where both parts are drawn.
"""

from __future__ import annotations

import math

import torch

from diffgesture_lite.clip import N_POSES
from diffgesture_lite.stabilizer import Smooth

from .report import row
from .runner import Options
from .timing import stats, time_interleaved

RATIO_TARGET = 10.0
SHAPES = ((1, N_POSES, 27), (32, N_POSES, 27))  # TED Gesture clips at batch 1 and 32
T_STEP, T0 = 10, 25


def authors_loop(shape, t: int, t0: int = T0, generator: torch.Generator | None = None) -> torch.Tensor:
    """Smooth-sampling noise (B, N, C) with the authors' per-frame loop."""
    B, N, C = shape
    z = torch.randn(B, N, C, generator=generator)               # drawn first, replaced below
    sigma_a = (t - t0) ** 2 / t0 ** 2                           # sigma_a1(t), the quadratic ramp
    z0 = sigma_a * torch.randn(B, 1, C, generator=generator)    # (B, 1, C) shared by all frames
    res = torch.zeros_like(z)
    for n in range(N):                                          # one frame at a time
        zn = math.sqrt(1 - sigma_a * sigma_a) * torch.randn(B, 1, C, generator=generator)
        res[:, n:n + 1, :] = zn + z0
    return res


def run(opts: Options) -> dict:
    repeats = opts.pick(15, 3)
    number = opts.pick(200, 20)                                  # calls per timing
    strategy = Smooth("quadratic", t0=T0, num_steps=500)
    g = torch.Generator().manual_seed(0)
    out, rows = {}, []
    for shape in SHAPES:
        def loop(shape=shape):
            for _ in range(number):
                authors_loop(shape, T_STEP, generator=g)

        def vectorised(shape=shape):
            for _ in range(number):
                strategy.sample(shape, T_STEP, generator=g)

        times = time_interleaved({"loop": loop, "vectorised": vectorised}, repeats, warmup=1)
        s = {k: stats([x / number for x in v]) for k, v in times.items()}
        ratio = s["loop"]["median"] / s["vectorised"]["median"]
        B = shape[0]
        out[B] = {"shape": shape, "seconds_per_call": s, "ratio": ratio}
        rows.append(row(f"per-frame loop / Smooth.sample, batch {B}", ratio, "x",
                        target=(">=", RATIO_TARGET) if B == 1 else None,
                        note=f"{s['loop']['median'] * 1e6:.3g} vs {s['vectorised']['median'] * 1e6:.3g} µs per step"))
    return {
        "settings": {"t": T_STEP, "t0": T0, "ramp": "quadratic", "repeats": repeats, "calls_per_timing": number,
                     "threads": torch.get_num_threads()},
        "measurements": out,
        "rows": rows,
    }
