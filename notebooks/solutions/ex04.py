"""Worked solutions of notebook 04's exercises (DDPM)."""

import torch


def ex04_1(T, beta_1, beta_T):
    """alphabar_t for t = 0..T (alphabar_0 = 1), from linear betas."""
    betas = torch.cat([torch.zeros(1, dtype=torch.float64),
                       torch.linspace(beta_1, beta_T, T, dtype=torch.float64)])   # beta_0 = 0
    return torch.cumprod(1 - betas, 0)


def ex04_2(x0, x_t, t, schedule):
    """Mean and variance of q(x_{t-1} | x_t, x_0) (Ho et al. 2020, Eq. 6-7)."""
    ab, ab_prev = schedule.alpha_bars[t], schedule.alpha_bars[t - 1]
    beta, alpha = schedule.betas[t], schedule.alphas[t]
    mean = (ab_prev.sqrt() * beta / (1 - ab)) * x0 + (alpha.sqrt() * (1 - ab_prev) / (1 - ab)) * x_t
    var = (1 - ab_prev) / (1 - ab) * beta
    return mean, var


def ex04_3(x_t, t, data_std, schedule):
    """E[eps | x_t] for x0 ~ N(0, data_std^2 I).

    x_t = a x0 + b eps with a = sqrt(alphabar_t), b = sqrt(1 - alphabar_t): eps and x_t are jointly
    Gaussian, so E[eps | x_t] = Cov(eps, x_t) / Var(x_t) x_t = b / (a^2 s^2 + b^2) x_t.
    """
    ab = schedule.alpha_bars[t]
    return (1 - ab).sqrt() * x_t / (ab * data_std ** 2 + 1 - ab)
