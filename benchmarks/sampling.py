"""sampling: clips/s of the tiny model with guidance, and the sampler's own overhead per step.

Clips/s for DDPM-500 and DDIM-50 at batch 1 and 32 (``model.sample`` with classifier-free
guidance 1.15, the default smooth noise). The model is the package's shipped one
(or ``--model``) when it exists, else a fresh tiny DiffGesture: only speed is measured here.

Sampler overhead (target <= 5% of a step): a guided DDPM-500 sample costs the context (audio
encoder, once), 500 denoiser forwards at batch 2B, and the sampler's own work per step (noise
draws, the guidance mix, the update, Python). The overhead per step as a fraction of a step is

    (t_sample - t_context - t_bare) / t_bare

with t_bare the time of 500 bare denoiser forwards at batch 2B on prebuilt inputs. The three are
timed in turns within each repeat so that load changes hit them alike. As a cross-check that does
not rest on the difference of two large times, the same ``model.sample`` call is also timed with
a stand-in denoiser that returns a precomputed eps: what remains is the sampler's own work.
"""

from __future__ import annotations

import contextlib

import torch
from torch import nn

from diffgesture_lite import SyntheticCoSpeech

from .report import row
from .runner import Options
from .shipped import tiny_model
from .timing import stats, time_interleaved, time_repeats

OVERHEAD_TARGET = 5.0  # percent of a step


class _StandIn(nn.Module):
    """A denoiser that costs nothing: returns precomputed eps (2B, N, C) sliced to the batch."""

    def __init__(self, eps: torch.Tensor):
        super().__init__()
        self.eps = eps

    def forward(self, x_t, beta, context):
        return self.eps[: x_t.shape[0]]


@contextlib.contextmanager
def _denoiser_replaced(model, module):
    real = model.denoiser
    model.denoiser = module
    try:
        yield
    finally:
        model.denoiser = real


def measure_batch(model, ds: SyntheticCoSpeech, B: int, repeats: int, stand_in_repeats: int) -> dict:
    """Clips/s of DDPM-500 and DDIM-50 at batch B, and the DDPM sampler's overhead per step."""
    cfg, T = model.cfg, model.schedule.num_steps
    seed_poses, audio = ds.poses[:B, : cfg.n_pre_poses], ds.audio[:B]   # (B, 4, C), (B, 36267)
    gen = torch.Generator()

    def sample(sampler: str, ddim_steps: int = 50):
        gen.manual_seed(0)
        return model.sample(seed_poses, audio, sampler=sampler, ddim_steps=ddim_steps, generator=gen)

    with torch.no_grad():
        ctx = model.context(seed_poses, audio)
        both = torch.cat([ctx, model.null(B)], 0)                    # (2B, N, ctx_dim)
        x2 = torch.randn(2 * B, cfg.n_poses, cfg.pose_dim)           # (2B, N, C)
        beta2 = model.schedule.betas[torch.full((2 * B,), T // 2)]   # (2B,)

        def bare():                                                  # T denoiser forwards, nothing else
            for _ in range(T):
                model.denoiser(x2, beta2, both)

        sample("ddim", ddim_steps=2)                                 # warm-up
        times = {"ddim50": time_repeats(lambda: sample("ddim", 50), repeats, warmup=0)}
        times.update(time_interleaved({"sample": lambda: sample("ddpm"), "bare": bare,
                                       "context": lambda: model.context(seed_poses, audio)}, repeats, warmup=0))
        with _denoiser_replaced(model, _StandIn(torch.randn(2 * B, cfg.n_poses, cfg.pose_dim))):
            times["stand_in"] = time_repeats(lambda: sample("ddpm"), stand_in_repeats, warmup=1)
    s = {k: stats(v) for k, v in times.items()}
    t_sample, t_bare, t_ctx = (s[k]["median"] for k in ("sample", "bare", "context"))
    t_own = s["stand_in"]["median"] - t_ctx
    return {"clips_per_second": {"ddpm500": B / t_sample, "ddim50": B / s["ddim50"]["median"]},
            "overhead_fraction": (t_sample - t_ctx - t_bare) / t_bare,
            "overhead_per_step_ms": (t_sample - t_ctx - t_bare) / T * 1e3,
            "step_ms": t_bare / T * 1e3,
            "stand_in_fraction": t_own / t_bare, "stand_in_per_step_ms": t_own / T * 1e3,
            "seconds": s}


def run(opts: Options) -> dict:
    repeats = opts.pick(5, 1)
    model, which = tiny_model(opts)
    cfg = model.cfg
    ds = SyntheticCoSpeech("test", n_talks=2)              # 42 windows
    res = {B: measure_batch(model, ds, B, repeats, opts.pick(5, 2)) for B in (1, 32)}
    rows = []
    for B in (1, 32):
        rows.append(row(f"DDPM-500, batch {B}", res[B]["clips_per_second"]["ddpm500"], "clips/s"))
        rows.append(row(f"DDIM-50, batch {B}", res[B]["clips_per_second"]["ddim50"], "clips/s"))
    for B in (1, 32):
        o = res[B]
        rows.append(row(f"sampler overhead per step, batch {B}", 100 * o["overhead_fraction"], "%",
                        target=("<=", OVERHEAD_TARGET),
                        note=f"{o['overhead_per_step_ms']:.3g} ms on a {o['step_ms']:.3g} ms forward at batch {2 * B}"))
        rows.append(row(f"sampler's own work per step, batch {B}", 100 * o["stand_in_fraction"], "%",
                        note=f"cross-check with a stand-in denoiser: {o['stand_in_per_step_ms']:.3g} ms"))
    return {
        "settings": {"model": which, "guidance": cfg.guidance, "noise": "smooth (default)", "repeats": repeats,
                     "threads": torch.get_num_threads(), "ddpm_steps": model.schedule.num_steps, "ddim_steps": 50},
        "measurements": {f"batch_{B}": r for B, r in res.items()},
        "rows": rows,
    }
