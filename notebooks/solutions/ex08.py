"""Worked solutions of notebook 08's exercises (the ablations)."""

import numpy as np
import torch

from diffgesture_lite.diffusion import q_sample


def ex08_1(code, pose_dim, audio_dim=32, text_dim=32, speaker_dim=16):
    """Context width per frame of a Table 2 setting ("101": audio and speaker)."""
    audio, text, speaker = (c == "1" for c in code)
    return pose_dim + 1 + audio_dim * audio + text_dim * text + speaker_dim * speaker


def _ranks(x):
    """Ranks 1..n; tied values share the mean of their ranks."""
    ranks = np.empty(len(x))
    ranks[np.argsort(x, kind="stable")] = np.arange(1, len(x) + 1)
    for v in np.unique(x):
        ranks[x == v] = ranks[x == v].mean()
    return ranks


def ex08_2(a, b):
    """Spearman's rho: the Pearson correlation of the ranks."""
    ra, rb = _ranks(np.asarray(a)), _ranks(np.asarray(b))
    ra, rb = ra - ra.mean(), rb - rb.mean()
    return float((ra * rb).sum() / np.sqrt((ra ** 2).sum() * (rb ** 2).sum()))


@torch.no_grad()
def ex08_3(model, batch, t, generator):
    """(eps MSE with the model's context, with the indicator channel zeroed) at step t, same noise."""
    x0 = model.normalize(batch["poses"])                        # the diffusion space
    eps = torch.randn(x0.shape, generator=generator)
    tt = torch.full((len(x0),), t)
    x_t = q_sample(model.schedule, x0, tt, eps)
    ctx = model.context(x0[:, : model.cfg.n_pre_poses], batch["audio"])   # [seed poses, indicator, audio]
    off = ctx.clone()
    off[..., model.cfg.pose_dim] = 0.0                          # the indicator sits right after the poses
    return tuple(float(((model.eps(x_t, tt, c) - eps) ** 2).mean()) for c in (ctx, off))
