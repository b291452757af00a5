"""Worked solutions of notebook 05's exercises (the Diffusion Gesture Stabilizer)."""

import math

import torch


def ex05_1(t, t0):
    """sigma_a1(t) of thresholding: fully shared noise for t <= t0, independent above."""
    return 1.0 if t <= t0 else 0.0


def ex05_2(shape, sigma_a1, cov, generator):
    """(B, N, C) noise: z0 ~ N(0, s1^2 Sigma) per clip, z_i | z0 ~ N(z0, s2^2 Sigma) per frame.

    With Sigma = L L^T (Cholesky), u ~ N(0, I) gives L u ~ N(0, Sigma). Then
    z_i = L (s1 u + s2 xi_i): Cov(z_i) = (s1^2 + s2^2) Sigma = Sigma, Cov(z_i, z_j) = s1^2 Sigma.
    """
    B, N, C = shape
    L = torch.linalg.cholesky(cov)
    s1 = float(sigma_a1)
    s2 = math.sqrt(max(0.0, 1.0 - s1 ** 2))
    u = torch.randn(B, 1, C, generator=generator, dtype=cov.dtype)       # shared by all frames
    xi = torch.randn(B, N, C, generator=generator, dtype=cov.dtype)      # one per frame
    return (s1 * u + s2 * xi) @ L.T


def ex05_3(sigma_a1, order):
    """Var of the order-k frame difference of z: the shared part cancels, each xi_i enters with a
    binomial weight, sum_j C(k, j)^2 = C(2k, k), times sigma_a2^2."""
    return math.comb(2 * order, order) * (1.0 - sigma_a1 ** 2)


def ex05_4(t0, data_std, schedule):
    """Var of x_0[i+1] - x_0[i] (one channel) after DDPM-T with thresholding t0 and the exact
    denoiser of white Gaussian data (exercise 04.3).

    With eps = k_t x_t the reverse step is linear, x_{t-1} = a_t x_t + sigma_t z, with
    a_t = (1 - beta_t / (alphabar_t s^2 + 1 - alphabar_t)) / sqrt(alpha_t). Frame differences
    follow the same recursion with the noise difference, whose variance is 2 sigma_a2(t)^2
    (exercise 05.3): 2 for t > t0, 0 for t <= t0, none at t = 1.
    """
    ab, al, be, sg = (getattr(schedule, n).double().tolist() for n in ("alpha_bars", "alphas", "betas", "sigmas"))
    V = 2.0                                     # x_T ~ N(0, I), independent frames
    for t in range(schedule.num_steps, 0, -1):
        a = (1 - be[t] / (ab[t] * data_std ** 2 + 1 - ab[t])) / math.sqrt(al[t])
        V = a * a * V + (2 * sg[t] ** 2 if t >= 2 and t > t0 else 0.0)
    return V
