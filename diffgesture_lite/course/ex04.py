"""Checkers of notebook 04, DDPM (solutions: ``notebooks/solutions/ex04.py``)."""

import math

import torch

from ..clip import N_POSES
from .checking import agree, close, exercise, pair, randn, tensor


@exercise("04.1", "alpha_bar from the betas", "compute the cumulative product yourself",
          refuses=("diffusion.VarianceSchedule",))
def _check_04_1(fn):
    from ..diffusion import VarianceSchedule

    cases = {f"alphabar_t, t = 0..{T}, for betas {b1:g}..{bT:g}": (T, b1, bT)
             for T, b1, bT in ((500, 1e-4, 0.02), (50, 1e-3, 0.05), (1000, 1e-4, 0.02), (8, 0.05, 0.6))}
    agree(fn, lambda T, b1, bT: VarianceSchedule(T, b1, bT).alpha_bars, cases, rtol=1e-5, atol=1e-8)
    return "Your table is VarianceSchedule.alpha_bars, alphabar_0 = 1 included."


@exercise("04.2", "The posterior q(x_{t-1} | x_t, x_0)",
          "derive the posterior yourself from betas, alphas and alpha_bars",
          refuses=("diffusion.p_sample", "diffusion.ddpm_sample", "diffusion.VarianceSchedule"))
def _check_04_2(fn):
    from ..diffusion import VarianceSchedule, p_sample

    derived = ("sigmas", "sqrt_alpha_bars", "sqrt_one_minus_alpha_bars")    # what the answer derives

    def schedules(T, b1, bT):
        """(the whole schedule, the one handed to the answer): the package's betas with every table
        recomputed in float64, so that no float32 rounding blurs a mistake; the answer's has only
        betas, alphas and alpha_bars."""
        full, given = VarianceSchedule(T, b1, bT), VarianceSchedule(T, b1, bT)
        betas = full.betas.double()                       # float32 linspace, as the package's
        alphas = 1 - betas
        alpha_bars = torch.cumprod(alphas, 0)
        sigmas = torch.zeros_like(betas)
        sigmas[1:] = ((1 - alpha_bars[:-1]) / (1 - alpha_bars[1:]) * betas[1:]).sqrt()
        for name, v in dict(betas=betas, alphas=alphas, alpha_bars=alpha_bars, sigmas=sigmas,
                            sqrt_alpha_bars=alpha_bars.sqrt(), sqrt_one_minus_alpha_bars=(1 - alpha_bars).sqrt()).items():
            setattr(full, name, v)
            if name not in derived:
                setattr(given, name, v.clone())
        for name in derived:
            delattr(given, name)
        return full, given

    # the paper's schedule, and one with large betas: there sqrt(alphabar_t) in place of
    # sqrt(alphabar_{t-1}) moves the mean by percents, at the paper's by 5e-5 at t = 1 (float64 sees both)
    for (T, b1, bT), ts in (((500, 1e-4, 0.02), (1, 2, 3, 10, 250, 500)), ((10, 0.05, 0.5), (1, 2, 3, 5, 10))):
        full, given = schedules(T, b1, bT)
        for t in ts:
            g = torch.Generator().manual_seed(t)
            x0 = torch.randn(3, N_POSES, 27, generator=g, dtype=torch.float64)
            x_t = torch.randn(3, N_POSES, 27, generator=g, dtype=torch.float64)
            eps = (x_t - full.sqrt_alpha_bars[t] * x0) / full.sqrt_one_minus_alpha_bars[t]   # x_t = q_sample(x0, eps)
            want = p_sample(full, x_t, t, eps, None)
            where = f"at t = {t} of {T} steps (betas {b1:g}..{bT:g})"
            try:
                mean, var = pair(fn(x0.clone(), x_t.clone(), t, given), f"the posterior {where}")
            except AttributeError as err:
                hidden = [n for n in derived if f"'{n}'" in str(err)]
                if not hidden:
                    raise
                raise AssertionError(f"{where}: the exercise asks you to derive the posterior from betas, alphas "
                                     f"and alpha_bars; this check hands you a schedule without {hidden[0]}") from None
            scale = float(torch.maximum(x0.abs(), x_t.abs()).max())
            close(mean, want, f"posterior mean {where} (p_sample's mean for the true eps)", rtol=1e-6,
                  atol=1e-6 * scale)
            v = tensor(var, f"posterior variance {where}")
            close(v, torch.full_like(v, float(full.sigmas[t]) ** 2), f"posterior variance {where} (sigma_t^2)",
                  rtol=1e-6, atol=1e-12)
    return "Mean and variance are p_sample's: the reverse step is this posterior with x0 estimated."


@exercise("04.3", "The exact denoiser of Gaussian data", "write the denoiser yourself")
def _check_04_3(fn):
    from ..diffusion import VarianceSchedule, ddpm_sample

    def exact(x_t, t, s, schedule):
        # x_t = a x0 + b eps, x0 ~ N(0, s^2): E[eps | x_t] = Cov(eps, x_t) / Var(x_t) x_t = b / (a^2 s^2 + b^2) x_t
        ab = schedule.alpha_bars[t].double()
        return (1 - ab).sqrt() / (ab * s * s + 1 - ab) * x_t.double()

    cases = {}
    for sch, ts in ((VarianceSchedule(500), (1, 2, 25, 100, 500)), (VarianceSchedule(10, 0.05, 0.5), (1, 2, 5, 10))):
        for s in (0.2, 1.0, 3.0):
            for t in ts:
                ab = float(sch.alpha_bars[t])
                x_t = randn(4, N_POSES, 3, seed=t) * math.sqrt(ab * s * s + 1 - ab)     # x_t's own scale
                cases[f"E[eps | x_t] at t = {t} of {sch.num_steps} steps for data std {s}"] = (x_t, t, s, sch)
    agree(fn, exact, cases, rtol=1e-4, atol=1e-6)
    sch = VarianceSchedule(500)
    x = ddpm_sample(lambda x, t: fn(x, t, 0.2, sch), sch, (64, N_POSES, 4), "naive",
                    generator=torch.Generator().manual_seed(0))
    ratio = float(tensor(x, "DDPM samples").std()) / 0.2
    if not 0.9 < ratio < 1.1:   # near 1, not 1: 500 discrete steps are close to exact, not exact
        raise AssertionError(f"DDPM-500 with your eps draws samples of std {0.2 * ratio:.3f}, expected about 0.2")
    return (f"Plain DDPM with it samples the data: std {0.2 * ratio:.3f} for data std 0.2 (an exact denoiser "
            "needs no stabilizer; exercise 05.4 builds on this).")
