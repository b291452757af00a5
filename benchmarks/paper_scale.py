"""paper_scale: the paper's TED Gesture model (preset ``ted_gesture``, 6.46 M parameters) on a CPU.

Seconds per clip for DDPM-500 with classifier-free guidance (1.15) at batch 1 and 2 threads,
beside its ceiling: the FLOPs of one guided step (one denoiser forward at batch 2, counted with
FlopCounterMode) divided by the machine's measured 1024 x 1024 float32 matmul rate, times 500.
Reference: the authors' implementation, timed the same way on these machines, takes 7.8 s per
clip; the ceiling is near 2.5 s. Weights are random (speed only). With ``--quick`` a model
with a 50-step schedule is timed (the same network, so the same work per step) and the time
is multiplied by 10; the JSON says so.
"""

from __future__ import annotations

import torch

from diffgesture_lite import DiffGesture, preset
from diffgesture_lite.clip import AUDIO_LEN

from .flops import count_flops, matmul_gflops
from .report import row
from .runner import Options
from .timing import num_threads, stats, time_repeats

THREADS = 2
STEPS = 500
AUTHORS_S = 7.8  # s per clip, the authors' code on these machines


def run(opts: Options) -> dict:
    threads = opts.threads or THREADS
    steps = opts.pick(STEPS, 50)
    repeats = opts.pick(3, 1)
    torch.manual_seed(0)
    model = DiffGesture(preset("ted_gesture", diffusion_steps=steps)).eval()
    cfg = model.cfg
    g = torch.Generator().manual_seed(0)
    seed = torch.randn(1, cfg.n_pre_poses, cfg.pose_dim, generator=g) * 0.1      # (1, 4, C)
    audio = torch.randn(1, AUDIO_LEN, generator=g) * 0.1                        # (1, 36267)
    with num_threads(threads):
        with torch.no_grad():
            ctx = model.context(seed, audio)
            both = torch.cat([ctx, model.null(1)], 0)                          # (2, N, ctx_dim)
            x2 = torch.randn(2, cfg.n_poses, cfg.pose_dim, generator=g)
            beta2 = model.schedule.betas[torch.full((2,), steps // 2)]
            flops_step = count_flops(lambda: model.denoiser(x2, beta2, both))
            model.sample(seed, audio, sampler="ddim", ddim_steps=3, generator=g)  # warm-up
        times = time_repeats(lambda: model.sample(seed, audio, generator=g), repeats, warmup=0)
        ceiling = matmul_gflops(repeats=opts.pick(20, 5))
    s = stats(times)
    scale = STEPS / steps
    per_clip = s["median"] * scale
    ceiling_s = flops_step["total"] * STEPS / (ceiling["gflops"] * 1e9)
    note = f"{threads} thread{'s' if threads != 1 else ''}, batch 1, guidance {cfg.guidance}"
    if scale != 1:
        note += f"; {steps} steps timed, x{scale:g}"
    return {
        "settings": {"preset": "ted_gesture", "n_parameters": model.n_parameters(), "threads": threads,
                     "batch": 1, "guidance": cfg.guidance, "noise": "smooth (default)", "steps_timed": steps,
                     "extrapolated_x": scale, "repeats": repeats,
                     "extrapolation": f"timed {steps} steps, multiplied by {scale:g}" if scale != 1 else None},
        "measurements": {"sample_seconds": s, "seconds_per_clip": per_clip, "flops_per_guided_step": flops_step,
                         "matmul": ceiling, "ceiling_seconds_per_clip": ceiling_s,
                         "fraction_of_ceiling": ceiling_s / per_clip, "authors_seconds_per_clip": AUTHORS_S},
        "rows": [
            row("DDPM-500 seconds per clip", per_clip, "s", target=("<", AUTHORS_S),
                target_text=f"< {AUTHORS_S} s (authors' code)", note=note),
            row("ceiling: FLOPs of 500 guided steps / matmul rate", ceiling_s, "s",
                note=f"{flops_step['total'] / 1e6:.0f} MFLOP per step, {ceiling['gflops']:.3g} GFLOP/s"),
            row("time per clip / ceiling", per_clip / ceiling_s, "x"),
        ],
    }
