"""Worked solutions of notebook 07's exercises (guidance and samplers)."""

import torch

from diffgesture_lite.diffusion import ddim_timesteps


def ex07_1(t0, sampler, ddim_steps, eta, T=500):
    """Steps with t < t0 at which the sampler draws noise z(t) (where smooth sampling shares it)."""
    if sampler == "ddpm":
        noisy = range(2, T + 1)                           # sigma_1 = 0: no noise at t = 1
    elif eta == 0:
        noisy = []                                        # deterministic DDIM draws none
    else:
        noisy = ddim_timesteps(T, ddim_steps)[:-1]        # every DDIM step but the last (to t = 0)
    return sum(1 for t in noisy if t < t0)


def ex07_2(model, x, t, context, s):
    """eps_u + s (eps_c - eps_u), conditional and unconditional in one batch of 2B."""
    B = x.shape[0]
    both = torch.cat([context, model.null(B).to(context.dtype)])      # (2B, N, ctx_dim)
    tt = torch.full((2 * B,), t)
    e = model.eps(torch.cat([x, x]), tt, both)                       # (2B, N, C): one forward
    e_cond, e_uncond = e[:B], e[B:]
    return e_uncond + s * (e_cond - e_uncond)


def ex07_3(x_t, eps, ab_t, ab_prev, eta, z):
    """One DDIM step from t to t_prev (Song et al. 2021, Eq. 12)."""
    x0_hat = (x_t - (1 - ab_t).sqrt() * eps) / ab_t.sqrt()                        # predicted clean clip
    sigma = eta * ((1 - ab_prev) / (1 - ab_t) * (1 - ab_t / ab_prev)).sqrt()      # 0 when eta = 0
    return ab_prev.sqrt() * x0_hat + (1 - ab_prev - sigma ** 2).sqrt() * eps + sigma * z
