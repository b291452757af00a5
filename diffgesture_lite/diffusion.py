"""DDPM (Ho et al. 2020) as DiffGesture uses it, plus DDIM (Song et al. 2021) and DPM-Solver++
(Lu et al. 2022) samplers.

Forward process, with linear betas from beta_1 = 1e-4 to beta_T = 0.02 over T = 500 steps and
beta_0 = 0 padded at index 0 (so tables are indexed by t directly)::

    alpha_t    = 1 - beta_t
    alphabar_t = prod_{s <= t} alpha_s                               (alphabar_0 = 1)
    q(x_t | x_0) = N(sqrt(alphabar_t) x_0, (1 - alphabar_t) I)        -> q_sample

Training minimises || eps - eps_theta(x_t, t, c) ||^2 with t ~ U{1..T} (epsilon prediction).
Reverse step (the supplementary's Eq. in Section A.1)::

    x_{t-1} = 1/sqrt(alpha_t) (x_t - (1 - alpha_t)/sqrt(1 - alphabar_t) eps) + sigma_t z
    sigma_t^2 = (1 - alphabar_{t-1}) / (1 - alphabar_t) beta_t        (so sigma_1 = 0: z unused at t = 1)

where z comes from a noise strategy of :mod:`diffgesture_lite.stabilizer`.

Beyond the paper, two samplers skip steps: DDIM (:func:`ddim_sample`) and DPM-Solver++(2M)
(:func:`dpmpp_sample`). With eta = 0 DDIM is a first-order solver of the probability-flow ODE,
DPM-Solver++(2M) a second-order one of the same ODE written for the data prediction x0_hat, in
lambda_t = log(sqrt(alphabar_t) / sqrt(1 - alphabar_t)) (half the log signal-to-noise ratio).
All three take the network as ``eps_fn(x_t, t)``; the x0 estimate is computed from it, so a model
that predicts x0 (converted to eps by :meth:`DiffGesture.predict`) is converted back exactly.

All three also take ``on_step(x_t, t) -> x_t`` (:data:`OnStep`), a hook applied to the state
before every network call: the sampler calls ``eps_fn`` on what the hook returns and takes its step
from that same state, so a hook can constrain the chain (long talks tie overlapping windows with
it, :mod:`~diffgesture_lite.longseq`) without ``eps_fn`` touching the sampler's ``x``. The hook may
return ``x_t`` itself or a new tensor of the same shape; the trajectory records each step's result
before the next call of the hook.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import nn

from .checks import check_ddim_steps, check_dpmpp_steps, check_eta
from .stabilizer import NoiseStrategy, make_strategy

__all__ = ["extract", "VarianceSchedule", "q_sample", "p_sample", "ddpm_sample", "ddim_sample", "ddim_timesteps",
           "dpmpp_sample", "EpsFn", "OnStep"]

EpsFn = Callable[[torch.Tensor, int], torch.Tensor]  # (x_t (B, N, C), t) -> eps (B, N, C)
OnStep = Callable[[torch.Tensor, int], torch.Tensor]  # (x_t (B, N, C), t) -> the x_t to step from (B, N, C)


def extract(a: torch.Tensor, t: torch.Tensor, shape) -> torch.Tensor:
    """a[t] reshaped to broadcast against ``shape``: (T+1,), (B,) -> (B, 1, ..., 1)."""
    return a.gather(0, t).reshape(t.shape[0], *([1] * (len(shape) - 1)))


class VarianceSchedule(nn.Module):
    """Linear betas and everything derived from them, precomputed once as buffers (index = t)."""

    def __init__(self, num_steps: int = 500, beta_1: float = 1e-4, beta_T: float = 0.02):
        super().__init__()
        if int(num_steps) != num_steps or num_steps < 1:
            raise ValueError(f"num_steps must be a positive integer, got {num_steps!r}")
        if not 0 < beta_1 <= beta_T < 1:
            raise ValueError(f"need 0 < beta_1 <= beta_T < 1, got {beta_1}, {beta_T}")
        self.num_steps = int(num_steps)
        betas = torch.cat([torch.zeros(1), torch.linspace(beta_1, beta_T, self.num_steps)]).double()  # beta_0 = 0
        alphas = 1 - betas                                           # alpha_t
        alpha_bars = torch.cumprod(alphas, 0)                        # alphabar_t, alphabar_0 = 1
        sigmas = torch.zeros_like(betas)
        sigmas[1:] = ((1 - alpha_bars[:-1]) / (1 - alpha_bars[1:]) * betas[1:]).sqrt()  # sigma_t, sigma_1 = 0
        lambdas = 0.5 * (alpha_bars.log() - (1 - alpha_bars).log())  # lambda_t = log(alpha_t / sigma_t), lambda_0 = inf
        for name, v in dict(betas=betas, alphas=alphas, alpha_bars=alpha_bars, sigmas=sigmas,
                            sqrt_alpha_bars=alpha_bars.sqrt(),
                            sqrt_one_minus_alpha_bars=(1 - alpha_bars).sqrt(), lambdas=lambdas).items():
            self.register_buffer(name, v.float(), persistent=False)

    def uniform_sample_t(self, batch_size: int, generator: torch.Generator | None = None, device=None) -> torch.Tensor:
        """t ~ U{1, ..., T}, shape (B,)."""
        return torch.randint(1, self.num_steps + 1, (batch_size,), generator=generator, device=device)


def q_sample(schedule: VarianceSchedule, x0: torch.Tensor, t: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
    """x_t = sqrt(alphabar_t) x_0 + sqrt(1 - alphabar_t) eps. x0, noise: (B, N, C); t: (B,)."""
    return (extract(schedule.sqrt_alpha_bars, t, x0.shape) * x0
            + extract(schedule.sqrt_one_minus_alpha_bars, t, x0.shape) * noise)


def p_sample(schedule: VarianceSchedule, x_t: torch.Tensor, t: int, eps: torch.Tensor,
             z: torch.Tensor | None) -> torch.Tensor:
    """One reverse step x_t -> x_{t-1} given the predicted eps and the noise z (unused at t = 1)."""
    alpha, beta, sigma = schedule.alphas[t], schedule.betas[t], schedule.sigmas[t]
    # 1 - alpha_t = beta_t and sqrt(1 - alphabar_t) come from the buffers: recomputing them from
    # float32 alpha's near 1 loses ~3 digits at small t
    mean = (x_t - beta / schedule.sqrt_one_minus_alpha_bars[t] * eps) / alpha.sqrt()  # mu_theta(x_t, t)
    if t == 1 or z is None:
        return mean
    return mean + sigma * z


def _start(shape, generator, device, x_T):
    if x_T is not None:
        if tuple(x_T.shape) != tuple(shape):
            raise ValueError(f"x_T must have shape {tuple(shape)}, got {tuple(x_T.shape)}")
        return x_T
    return torch.randn(*shape, generator=generator, device=device)  # x_T ~ N(0, I)


def _hooked(on_step: OnStep | None, x: torch.Tensor, t: int) -> torch.Tensor:
    """``on_step(x, t)`` (checked to keep x's shape), or x itself without a hook."""
    if on_step is None:
        return x
    out = on_step(x, t)
    if not isinstance(out, torch.Tensor) or out.shape != x.shape:
        raise ValueError(f"on_step must return the state x_t with shape {tuple(x.shape)}, got "
                         f"{tuple(out.shape) if isinstance(out, torch.Tensor) else type(out).__name__}")
    return out


@torch.no_grad()
def ddpm_sample(eps_fn: EpsFn, schedule: VarianceSchedule, shape, strategy: str | NoiseStrategy = "naive",
                generator: torch.Generator | None = None, device=None, x_T: torch.Tensor | None = None,
                return_trajectory: bool = False, on_step: OnStep | None = None):
    """Run the whole reverse chain t = T..1 with the given noise ``strategy``. shape = (B, N, C).

    ``on_step(x_t, t)``, if given, replaces x_t before each of the T network calls (see the
    module docstring). Returns x_0 (B, N, C), or (x_0, trajectory) with the trajectory
    (T+1, B, N, C) on the CPU, index t holding x_t.
    """
    strategy = make_strategy(strategy, num_steps=schedule.num_steps)
    x = _start(shape, generator, device, x_T)
    traj = [x.cpu()] if return_trajectory else None
    for t in range(schedule.num_steps, 0, -1):
        x = _hooked(on_step, x, t)
        eps = eps_fn(x, t)
        z = strategy.sample(shape, t, generator=generator, device=x.device, dtype=x.dtype) if t > 1 else None
        x = p_sample(schedule, x, t, eps, z)
        if traj is not None:
            traj.append(x.cpu())
    if traj is not None:
        return x, torch.stack(traj[::-1])
    return x


def ddim_timesteps(num_steps: int, steps: int) -> list[int]:
    """``steps`` evenly spaced timesteps from T down to 1 (strictly decreasing)."""
    steps = check_ddim_steps(steps, num_steps)
    ts = torch.linspace(num_steps, 1, steps).round().long().tolist()
    return sorted(set(ts), reverse=True)


@torch.no_grad()
def ddim_sample(eps_fn: EpsFn, schedule: VarianceSchedule, shape, steps: int = 50, eta: float = 0.0,
                strategy: str | NoiseStrategy = "naive", generator: torch.Generator | None = None, device=None,
                x_T: torch.Tensor | None = None, return_trajectory: bool = False, on_step: OnStep | None = None):
    """DDIM (beyond the paper): a deterministic (eta = 0) or stochastic (eta > 0) sampler that
    skips steps. With eta > 0 the noise is drawn through the same strategy interface.
    ``on_step(x_t, t)``, if given, replaces x_t before each network call (module docstring).

        x0_hat  = (x_t - sqrt(1 - ab_t) eps) / sqrt(ab_t)
        sigma   = eta sqrt((1 - ab_prev) / (1 - ab_t)) sqrt(1 - ab_t / ab_prev)
        x_prev  = sqrt(ab_prev) x0_hat + sqrt(1 - ab_prev - sigma^2) eps + sigma z
    """
    eta = check_eta(eta)
    strategy = make_strategy(strategy, num_steps=schedule.num_steps)
    ts = ddim_timesteps(schedule.num_steps, steps)
    x = _start(shape, generator, device, x_T)
    traj = [x.cpu()] if return_trajectory else None
    ab = schedule.alpha_bars
    for i, t in enumerate(ts):
        t_prev = ts[i + 1] if i + 1 < len(ts) else 0
        x = _hooked(on_step, x, t)
        eps = eps_fn(x, t)
        ab_t, ab_prev = ab[t], ab[t_prev]
        x0_hat = (x - (1 - ab_t).sqrt() * eps) / ab_t.sqrt()
        sigma = eta * ((1 - ab_prev) / (1 - ab_t) * (1 - ab_t / ab_prev)).clamp_min(0).sqrt()
        x = ab_prev.sqrt() * x0_hat + (1 - ab_prev - sigma ** 2).clamp_min(0).sqrt() * eps
        if eta > 0 and t_prev > 0:
            x = x + sigma * strategy.sample(shape, t, generator=generator, device=x.device, dtype=x.dtype)
        if traj is not None:
            traj.append(x.cpu())
    if traj is not None:
        return x, torch.stack(traj[::-1])
    return x


@torch.no_grad()
def dpmpp_sample(eps_fn: EpsFn, schedule: VarianceSchedule, shape, steps: int = 20,
                 generator: torch.Generator | None = None, device=None, x_T: torch.Tensor | None = None,
                 return_trajectory: bool = False, timesteps: list[int] | None = None,
                 on_step: OnStep | None = None):
    """DPM-Solver++(2M) (beyond the paper; Lu et al. 2022, "DPM-Solver++: Fast Solver for Guided
    Sampling of Diffusion Probabilistic Models", Algorithm 2): a deterministic, second-order
    multistep solver of the probability-flow ODE, written for the data prediction
    x_theta(x_t, t) = x0_hat. shape = (B, N, C).

    In the paper's notation, with alpha_t = sqrt(ab_t), sigma_t = sqrt(1 - ab_t) and timesteps
    t_0 = T > t_1 > ... > t_{M-1} = 1 (DDIM's, ``steps`` = M of them, one network call each) and
    t_M = 0::

        lambda_t    = log(alpha_t / sigma_t)                         (lambda_0 = inf: ab_0 = 1)
        x_theta_i   = (x_{t_i} - sigma_{t_i} eps(x_{t_i}, t_i)) / alpha_{t_i}
        h_i         = lambda_{t_i} - lambda_{t_{i-1}},   r_i = h_{i-1} / h_i
        D_i         = (1 + 1 / (2 r_i)) x_theta_{i-1} - 1 / (2 r_i) x_theta_{i-2}
        x_{t_i}     = sigma_{t_i} / sigma_{t_{i-1}} x_{t_{i-1}} - alpha_{t_i} (e^{-h_i} - 1) D_i

    The first step (no earlier x_theta yet) and the last (to t_M = 0, where sigma = 0 and h = inf)
    are first order, D_i = x_theta_{i-1}; the last one returns x_0 = x_theta_{M-1}, the data
    prediction at t = 1 (diffusers' ``final_sigmas_type="zero"``). A first-order step is DDIM's
    with eta = 0, so ``steps`` <= 2 gives DDIM's numbers. ``timesteps`` (descending, in 1..T)
    replaces DDIM's spacing, e.g. to follow another library's.

    Deterministic: no noise enters, so there is no noise strategy for the stabilizer to shape;
    ``generator`` draws only x_T. ``on_step(x_t, t)``, if given, replaces x_{t_{i-1}} before each
    network call (module docstring). Returns x_0 (B, N, C), or (x_0, trajectory) with the trajectory
    (M+1, B, N, C) on the CPU, index 0 holding x_0 and index M holding x_T.
    """
    T = schedule.num_steps
    if timesteps is None:
        ts = ddim_timesteps(T, check_dpmpp_steps(steps, T))
    else:
        ts = [int(t) for t in timesteps]
        if not ts or any(not 1 <= t <= T for t in ts) or any(a <= b for a, b in zip(ts, ts[1:])):
            raise ValueError(f"timesteps must be strictly decreasing integers in 1..{T}, got {timesteps!r}")
    ts = ts + [0]                                            # t_0 = T > ... > t_{M-1} > t_M = 0
    x = _start(shape, generator, device, x_T)
    traj = [x.cpu()] if return_trajectory else None
    alpha, sigma, lam = schedule.sqrt_alpha_bars, schedule.sqrt_one_minus_alpha_bars, schedule.lambdas
    x_theta_prev, h_prev = None, None                       # x_theta_{i-2} and h_{i-1}
    for i in range(1, len(ts)):
        s, t = ts[i - 1], ts[i]                              # one step t_{i-1} -> t_i
        x = _hooked(on_step, x, s)
        eps = eps_fn(x, s)                                   # (B, N, C)
        x_theta = (x - sigma[s] * eps) / alpha[s]            # x_theta_{i-1}: the data prediction
        h = lam[t] - lam[s]                                  # h_i (inf at t_M = 0)
        if x_theta_prev is None or t == 0:
            D = x_theta                                      # first order
        else:
            r = h_prev / h                                   # r_i
            D = (1 + 1 / (2 * r)) * x_theta - 1 / (2 * r) * x_theta_prev
        # x_{t_i} = sigma_{t_i} / sigma_{t_{i-1}} x_{t_{i-1}} - alpha_{t_i} (e^{-h_i} - 1) D_i
        # (at t_M = 0: sigma = 0, alpha = 1, e^{-h} = 0, so x_0 = D = x_theta_{M-1})
        x = sigma[t] / sigma[s] * x - alpha[t] * torch.expm1(-h) * D
        x_theta_prev, h_prev = x_theta, h
        if traj is not None:
            traj.append(x.cpu())
    if traj is not None:
        return x, torch.stack(traj[::-1])
    return x
