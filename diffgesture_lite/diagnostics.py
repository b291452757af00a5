"""Where a trained model's tremble comes from: denoising error and jitter as functions of t.

Three measurements of a trained :class:`~diffgesture_lite.model.DiffGesture` on held-out windows,
the ones the course uses to decide what a training recipe must fix:

* :func:`error_by_t`: the training objective split by noise level. For each t the clean clip is
  noised with fixed draws, and we report the epsilon error ``|eps_hat - eps|^2`` and the x0 error
  ``|x0_hat - x0|^2`` (the model's diffusion space: standardised if the model standardises;
  mean over frames and channels), plus the x0 error of the
  estimate's *temporal differences* (velocity), which is what the eye reads as tremble.
* :func:`jitter_along_chain`: one reverse chain (DDPM, any noise strategy) with the trajectory
  kept; at chosen t we form the model's x0 estimate from x_t,
  ``x0_hat = (x_t - sqrt(1 - alphabar_t) eps_hat) / sqrt(alphabar_t)``, and report the jerk of
  x_t and of x0_hat (joint positions, :func:`~diffgesture_lite.metrics.jitter`). A clean
  estimate at large t that turns jerky as t falls says the network adds the jitter at small t.
* :func:`jitter_injected`: the final sample's jerk when the chain runs naive noise down to step
  t and noise-free (z = 0) below it: how much of the jitter the per-frame noise z of the last t
  steps injects.
"""

from __future__ import annotations

import torch

from .diffusion import p_sample, q_sample
from .metrics import jitter
from .sampling import SamplingConfig
from .stabilizer import make_strategy

__all__ = ["error_by_t", "jitter_along_chain", "jitter_injected", "DEFAULT_TS"]

DEFAULT_TS = (1, 2, 5, 10, 25, 50, 100, 200, 300, 400, 500)


def _inputs(model, ds, n: int, audio=None):
    n = min(n, len(ds))
    cfg = model.cfg
    audio = ds.audio if audio is None else audio
    seed = ds.poses[:n, : cfg.n_pre_poses]
    kw = dict(audio=audio[:n] if cfg.use_audio else None, words=ds.words[:n] if cfg.use_text else None,
              speaker=ds.speaker[:n] if cfg.use_speaker else None)
    return ds.poses[:n], seed, kw


@torch.no_grad()
def error_by_t(model, ds, ts=DEFAULT_TS, n: int = 128, seed: int = 0, audio=None) -> dict:
    """Per-t errors of the conditional prediction on the first ``n`` windows of ``ds``.

    Returns ``{"t": [...], "eps_mse": [...], "x0_mse": [...], "x0_vel_mse": [...]}``; ``audio``
    replaces the windows' own audio (a control: another window's audio).
    """
    model.eval()
    x0, seed_poses, kw = _inputs(model, ds, n, audio)
    x0, seed_poses = model.normalize(x0), model.normalize(seed_poses)   # errors in the diffusion space
    ctx = model.context(seed_poses, **kw)
    g = torch.Generator().manual_seed(seed)
    out = {"t": [], "eps_mse": [], "x0_mse": [], "x0_vel_mse": []}
    sch = model.schedule
    for t in ts:
        if not 1 <= t <= sch.num_steps:
            raise ValueError(f"t must be in 1..{sch.num_steps}, got {t}")
        tt = torch.full((len(x0),), int(t), dtype=torch.long)
        noise = torch.randn(x0.shape, generator=g)
        x_t = q_sample(sch, x0, tt, noise)
        eps, x0_hat = model.predict(x_t, tt, ctx)                 # whichever the network predicts
        out["t"].append(int(t))
        out["eps_mse"].append(float(((eps - noise) ** 2).mean()))
        out["x0_mse"].append(float(((x0_hat - x0) ** 2).mean()))
        out["x0_vel_mse"].append(float(((x0_hat.diff(dim=1) - x0.diff(dim=1)) ** 2).mean()))
    return out


def _dirs(model, poses):
    return model.to_directions(poses)


@torch.no_grad()
def jitter_along_chain(model, ds, ts=DEFAULT_TS, n: int = 32, sampling: SamplingConfig | None = None) -> dict:
    """Jerk of x_t and of the x0 estimate along one DDPM chain (``sampling``, default the paper's
    sampler; it must be DDPM, so that the trajectory holds every t).

    Returns ``{"t": [...], "jerk_x_t": [...], "jerk_x0_hat": [...], "jerk_final": float,
    "jerk_truth": float}``; jerk of joint positions in units/s^3.
    """
    model.eval()
    x0, seed_poses, kw = _inputs(model, ds, n)
    s = model.resolve_sampling(sampling)
    if s.sampler != "ddpm":
        raise ValueError(f"jitter_along_chain needs the DDPM sampler (every t on the trajectory), got {s.sampler!r}")
    final, traj = model.sample(seed_poses, **kw, sampling=s, return_trajectory=True)
    sk = model.cfg.skeleton
    ctx = model.context(model.normalize(seed_poses), **kw)
    eps_fn = model.guided_eps_fn(ctx, s.guidance)
    sch = model.schedule
    out = {"t": [], "jerk_x_t": [], "jerk_x0_hat": []}
    for t in ts:
        x_t = model.normalize(traj[t])                                   # back to the diffusion space
        x0_hat = model.denormalize((x_t - sch.sqrt_one_minus_alpha_bars[t] * eps_fn(x_t, t)) / sch.sqrt_alpha_bars[t])
        x_t = traj[t]
        out["t"].append(int(t))
        out["jerk_x_t"].append(jitter(_dirs(model, x_t).numpy(), sk)["jerk"])
        out["jerk_x0_hat"].append(jitter(_dirs(model, x0_hat).numpy(), sk)["jerk"])
    out["jerk_final"] = jitter(_dirs(model, final).numpy(), sk)["jerk"]
    out["jerk_truth"] = jitter(_dirs(model, x0).numpy(), sk)["jerk"]
    return out


@torch.no_grad()
def jitter_injected(model, ds, quiet_below=(0, 5, 10, 25, 50, 100), n: int = 32, guidance: float | None = None,
                    seed: int = 0) -> dict:
    """Final jerk when the per-frame noise z is switched off for every step t <= ``q``.

    ``q = 0`` is the plain naive chain. Every run starts from the same x_T and uses the same
    noise draws above ``q``. Returns ``{"quiet_below": [...], "jerk": [...]}``.
    """
    model.eval()
    _, seed_poses, kw = _inputs(model, ds, n)
    ctx = model.context(model.normalize(seed_poses), **kw)
    eps_fn = model.guided_eps_fn(ctx, model.cfg.guidance if guidance is None else guidance)
    sch = model.schedule
    T = sch.num_steps
    shape = (seed_poses.shape[0], model.cfg.n_poses, model.cfg.pose_dim)
    naive = make_strategy("naive", num_steps=T)
    out = {"quiet_below": [], "jerk": []}
    for q in quiet_below:
        g = torch.Generator().manual_seed(seed)
        x = torch.randn(shape, generator=g)
        for t in range(T, 0, -1):
            z = naive.sample(shape, t, generator=g) if t > 1 else None   # same draws in every run
            x = p_sample(sch, x, t, eps_fn(x, t), z if t > q else None)
        out["quiet_below"].append(int(q))
        out["jerk"].append(jitter(_dirs(model, model.denormalize(x)).numpy(), model.cfg.skeleton)["jerk"])
    return out
