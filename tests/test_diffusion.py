"""DDPM schedule, forward process, reverse step, DDPM / DDIM samplers, reproducibility."""

import math

import pytest
import torch

from diffgesture_lite.diffusion import (
    VarianceSchedule,
    ddim_sample,
    ddim_timesteps,
    ddpm_sample,
    extract,
    p_sample,
    q_sample,
)
from diffgesture_lite.stabilizer import Thresholding, make_strategy


@pytest.fixture(scope="module")
def sched():
    return VarianceSchedule(500, 1e-4, 0.02)


# ----------------------------------------------------------------------------------------------
# schedule
# ----------------------------------------------------------------------------------------------


def test_schedule_values(sched):
    assert sched.betas.shape == (501,)
    assert sched.betas[0] == 0
    torch.testing.assert_close(sched.betas[1], torch.tensor(1e-4))
    torch.testing.assert_close(sched.betas[500], torch.tensor(0.02))
    d = sched.betas[2:].double() - sched.betas[1:-1].double()  # linear: constant steps
    torch.testing.assert_close(d, torch.full_like(d, (0.02 - 1e-4) / 499), atol=1e-8, rtol=0)
    assert sched.alpha_bars[0] == 1
    assert (sched.alpha_bars[1:] < sched.alpha_bars[:-1]).all()  # strictly decreasing
    assert 0 < sched.alpha_bars[500] < 0.01                      # x_T is nearly pure noise
    assert sched.sigmas[0] == 0 and sched.sigmas[1] == 0


def _float64_tables(T=500, beta_1=1e-4, beta_T=0.02):
    """betas, alpha_bars and sigma^2 recomputed step by step in float64 (index t, beta_0 = 0)."""
    betas = torch.cat([torch.zeros(1, dtype=torch.float64),
                       torch.linspace(beta_1, beta_T, T, dtype=torch.float64)])
    alpha_bars = torch.ones(T + 1, dtype=torch.float64)
    sigma2 = torch.zeros(T + 1, dtype=torch.float64)
    for t in range(1, T + 1):
        alpha_bars[t] = alpha_bars[t - 1] * (1 - betas[t])
        sigma2[t] = (1 - alpha_bars[t - 1]) / (1 - alpha_bars[t]) * betas[t]
    return betas, alpha_bars, sigma2


def test_schedule_recomputed_in_float64(sched):
    betas, alpha_bars, sigma2 = _float64_tables()
    tol = dict(rtol=1e-5, atol=1e-7)
    torch.testing.assert_close(sched.alphas.double(), 1 - betas, **tol)
    torch.testing.assert_close(sched.alpha_bars.double(), alpha_bars, **tol)
    torch.testing.assert_close(sched.sigmas.double(), sigma2.sqrt(), **tol)
    torch.testing.assert_close(sched.sqrt_alpha_bars.double(), alpha_bars.sqrt(), **tol)
    torch.testing.assert_close(sched.sqrt_one_minus_alpha_bars.double(), (1 - alpha_bars).sqrt(), **tol)


@pytest.mark.parametrize("args", [(0, 1e-4, 0.02), (2.5, 1e-4, 0.02), (10, 0.0, 0.02), (10, 0.03, 0.02),
                                  (10, 1e-4, 1.0)])
def test_bad_schedule_raises(args):
    with pytest.raises(ValueError):
        VarianceSchedule(*args)


def test_uniform_sample_t(sched):
    t = sched.uniform_sample_t(20000, generator=torch.Generator().manual_seed(0))
    assert t.min() == 1 and t.max() == 500
    # mean of U{1..500} is 250.5 with standard deviation sqrt((500^2 - 1) / 12)
    se = math.sqrt((500 ** 2 - 1) / 12) / math.sqrt(len(t))
    assert abs(t.double().mean().item() - 250.5) < 4 * se


def test_extract_broadcasts(sched):
    t = torch.tensor([1, 250, 500])
    e = extract(sched.alpha_bars, t, (3, 34, 27))
    assert e.shape == (3, 1, 1)
    torch.testing.assert_close(e.flatten(), sched.alpha_bars[t])


# ----------------------------------------------------------------------------------------------
# forward process
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("t", [1, 50, 250, 500])
def test_q_sample_statistics(sched, t):
    g = torch.Generator().manual_seed(t)
    n = 200_000
    x0 = torch.full((n, 1, 1), 0.7)
    noise = torch.randn(n, 1, 1, generator=g)
    xt = q_sample(sched, x0, torch.full((n,), t), noise).double().flatten()
    ab = sched.alpha_bars[t].double().item()
    sd = math.sqrt(1 - ab)
    # mean sqrt(ab) x0 (se sd / sqrt(n)); std sqrt(1 - ab) (se of a sample std ~ sd / sqrt(2n))
    assert abs(xt.mean().item() - math.sqrt(ab) * 0.7) < 4 * sd / math.sqrt(n)
    assert abs(xt.std().item() - sd) < 4 * sd / math.sqrt(2 * n)


def test_q_sample_zero_signal_std(sched):
    n = 100_000
    g = torch.Generator().manual_seed(1)
    t = torch.full((n,), 100)
    xt = q_sample(sched, torch.zeros(n, 1, 1), t, torch.randn(n, 1, 1, generator=g)).double()
    sd = math.sqrt(1 - sched.alpha_bars[100].item())
    assert abs(xt.std().item() - sd) < 4 * sd / math.sqrt(2 * n)


# ----------------------------------------------------------------------------------------------
# reverse step
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("t", [2, 30, 250, 500])
def test_p_sample_true_eps_gives_posterior_mean(sched, t):
    """With the true eps, mu_theta(x_t, t) is the posterior mean of q(x_{t-1} | x_t, x_0):
    sqrt(ab_{t-1}) beta_t / (1 - ab_t) x_0 + sqrt(alpha_t) (1 - ab_{t-1}) / (1 - ab_t) x_t."""
    g = torch.Generator().manual_seed(t)
    x0 = torch.randn(3, 34, 27, generator=g, dtype=torch.float64)
    eps = torch.randn(3, 34, 27, generator=g, dtype=torch.float64)
    betas, alpha_bars, _ = _float64_tables()
    ab, ab_prev, beta = alpha_bars[t], alpha_bars[t - 1], betas[t]
    alpha = 1 - beta
    xt = ab.sqrt() * x0 + (1 - ab).sqrt() * eps
    mean = p_sample(sched, xt, t, eps, None)
    posterior = ab_prev.sqrt() * beta / (1 - ab) * x0 + alpha.sqrt() * (1 - ab_prev) / (1 - ab) * xt
    # float32 buffers against exact float64 tables: ~1e-6 relative error is float32 rounding
    torch.testing.assert_close(mean, posterior, rtol=1e-5, atol=1e-6)
    # with noise: the mean plus sigma_t z
    z = torch.randn(3, 34, 27, generator=g, dtype=torch.float64)
    torch.testing.assert_close(p_sample(sched, xt, t, eps, z), mean + sched.sigmas[t].double() * z)


def test_p_sample_ignores_noise_at_t1(sched):
    x, eps, z = torch.randn(3, 2, 2, generator=torch.Generator().manual_seed(0))
    assert torch.equal(p_sample(sched, x, 1, eps, z), p_sample(sched, x, 1, eps, None))


def _oracle(sched, x0):
    """eps_fn that knows x0: eps = (x_t - sqrt(ab_t) x0) / sqrt(1 - ab_t)."""
    def eps_fn(x, t):
        return (x - sched.sqrt_alpha_bars[t] * x0) / sched.sqrt_one_minus_alpha_bars[t]
    return eps_fn


def test_ddpm_with_oracle_returns_x0(sched):
    # (the last step t = 1 has sigma_1 = 0 and lands on x0 whatever the noise strategy did
    # before it: the strategies are told apart by test_ddpm_oracle_steps_sample_the_posterior)
    x0 = torch.randn(2, 34, 27, generator=torch.Generator().manual_seed(0)) * 0.5
    out = ddpm_sample(_oracle(sched, x0), sched, x0.shape, generator=torch.Generator().manual_seed(1))
    torch.testing.assert_close(out, x0, atol=1e-4, rtol=1e-4)


# corr(z_i(t), z_j(t)) = sigma_a1(t)^2 of each strategy with the default t0 = 25, written out
ORACLE_CORRELATION = {
    "naive": lambda t: 0.0,
    "constant": lambda t: 1.0,
    "thresholding": lambda t: 1.0 if t <= 25 else 0.0,
    "smooth": lambda t: ((25 - t) / 25) ** 4 if t < 25 else 0.0,   # the authors' quadratic ramp
}


@pytest.mark.parametrize("noise", list(ORACLE_CORRELATION))
def test_ddpm_oracle_steps_sample_the_posterior(sched, noise):
    """With an oracle eps, each DDPM step x_t -> x_{t-1} must be a draw from the posterior
    q(x_{t-1} | x_t, x_0) = N(mu~_t(x_t, x_0), beta~_t I), with the strategy's noise shaping it:

        mu~_t   = sqrt(ab_{t-1}) beta_t / (1 - ab_t) x_0 + sqrt(alpha_t) (1 - ab_{t-1}) / (1 - ab_t) x_t
        beta~_t = (1 - ab_{t-1}) / (1 - ab_t) beta_t

    so u = (x_{t-1} - mu~_t) / sqrt(beta~_t) has mean 0 and variance 1 in every frame (Property 1)
    and two frames correlate by sigma_a1(t)^2. 500 clips x 8 channels give n = 4,000 independent
    values per statistic: se 0.016 for the mean, sqrt(2 / n) = 0.022 for the variance and
    (1 - rho^2) / sqrt(n) <= 0.016 for the correlation; each is held to 4 se. Steps above t = 1,
    where the noise enters (sigma_1 = 0), and on both sides of t0 = 25."""
    B, N, C = 500, 2, 8
    x0 = torch.randn(B, N, C, generator=torch.Generator().manual_seed(0)) * 0.5
    _, traj = ddpm_sample(_oracle(sched, x0), sched, (B, N, C), strategy=noise, return_trajectory=True,
                          generator=torch.Generator().manual_seed(1))
    betas, alpha_bars, sigma2 = _float64_tables()
    x0, traj = x0.double(), traj.double()
    n = B * C
    for t in (2, 10, 20, 26, 300):
        ab, ab_prev, beta = alpha_bars[t], alpha_bars[t - 1], betas[t]
        mu = ab_prev.sqrt() * beta / (1 - ab) * x0 + (1 - beta).sqrt() * (1 - ab_prev) / (1 - ab) * traj[t]
        u = (traj[t - 1] - mu) / sigma2[t].sqrt()                         # (B, N, C)
        a, b = u[:, 0].reshape(-1), u[:, 1].reshape(-1)
        assert abs(a.mean().item()) < 4 / math.sqrt(n), (noise, t, a.mean())
        assert abs(a.var().item() - 1) < 4 * math.sqrt(2 / (n - 1)), (noise, t, a.var())
        rho = ORACLE_CORRELATION[noise](t)
        r = torch.corrcoef(torch.stack([a, b]))[0, 1].item()
        # rho = 1: the frames share one draw and only float32 rounding of the chain separates
        # them (measured: 1 - r ~ 1e-11)
        assert abs(r - rho) < max(4 * (1 - rho ** 2) / math.sqrt(n), 1e-6), (noise, t, r, rho)


@pytest.mark.parametrize("steps, eta", [(50, 0.0), (7, 0.0), (50, 1.0)])
def test_ddim_with_oracle_returns_x0(sched, steps, eta):
    x0 = torch.randn(2, 34, 27, generator=torch.Generator().manual_seed(0)) * 0.5
    out = ddim_sample(_oracle(sched, x0), sched, x0.shape, steps=steps, eta=eta,
                      generator=torch.Generator().manual_seed(1))
    torch.testing.assert_close(out, x0, atol=1e-4, rtol=1e-4)


@pytest.mark.parametrize("steps", [2, 7, 50, 499, 500])
def test_ddim_timesteps(steps):
    ts = ddim_timesteps(500, steps)
    assert len(ts) == steps
    assert ts[0] == 500 and ts[-1] == 1
    assert all(a > b for a, b in zip(ts, ts[1:]))


def test_ddim_timesteps_single_step():
    assert ddim_timesteps(500, 1) == [500]


@pytest.mark.parametrize("steps", [0, 501, 2.5, -3])
def test_ddim_timesteps_bad_raises(steps):
    with pytest.raises(ValueError, match="steps"):
        ddim_timesteps(500, steps)


def test_sampler_argument_checks(sched):
    eps_fn = _oracle(sched, torch.zeros(1, 3, 2))
    with pytest.raises(ValueError, match="eta"):
        ddim_sample(eps_fn, sched, (1, 3, 2), eta=-0.1)
    with pytest.raises(ValueError, match="x_T"):
        ddpm_sample(eps_fn, sched, (1, 3, 2), x_T=torch.zeros(1, 3, 3))
    with pytest.raises(ValueError, match="steps"):
        ddpm_sample(eps_fn, sched, (1, 3, 2), strategy=Thresholding(25, num_steps=100))


# ----------------------------------------------------------------------------------------------
# trajectories
# ----------------------------------------------------------------------------------------------


def test_ddpm_trajectory(sched):
    x0 = torch.zeros(2, 5, 3)
    xT = torch.randn(2, 5, 3, generator=torch.Generator().manual_seed(0))
    out, traj = ddpm_sample(_oracle(sched, x0), sched, (2, 5, 3), x_T=xT, return_trajectory=True,
                            generator=torch.Generator().manual_seed(1))
    assert traj.shape == (501, 2, 5, 3)
    assert torch.equal(traj[0], out)
    assert torch.equal(traj[500], xT)


def test_ddim_trajectory(sched):
    x0 = torch.zeros(2, 5, 3)
    out, traj = ddim_sample(_oracle(sched, x0), sched, (2, 5, 3), steps=10, return_trajectory=True,
                            generator=torch.Generator().manual_seed(1))
    assert traj.shape == (11, 2, 5, 3)
    assert torch.equal(traj[0], out)


# ----------------------------------------------------------------------------------------------
# reproducibility with a (small, untrained) DiffGesture
# ----------------------------------------------------------------------------------------------

STRATEGIES = [("naive", "quadratic"), ("constant", "quadratic"), ("thresholding", "quadratic"),
              ("smooth", "quadratic"), ("smooth", "linear"), ("smooth", "cosine"), ("smooth", "step")]
SAMPLERS = [dict(sampler="ddpm"), dict(sampler="ddim", ddim_steps=10, eta=0.0),
            dict(sampler="ddim", ddim_steps=10, eta=0.5)]


@pytest.fixture(scope="module")
def clip_inputs(small_split):
    b = small_split.batch(torch.arange(2))
    return b["poses"][:, :4], b["audio"]


@pytest.mark.parametrize("strategy, ramp", STRATEGIES, ids=[f"{n}-{s}" for n, s in STRATEGIES])
@pytest.mark.parametrize("kw", SAMPLERS, ids=["ddpm", "ddim", "ddim-eta"])
def test_same_seed_same_sample(tiny50, clip_inputs, strategy, ramp, kw):
    seed_poses, audio = clip_inputs

    def run(seed):
        return tiny50.sample(seed_poses, audio, strategy=strategy, ramp=ramp, t0=25,
                             generator=torch.Generator().manual_seed(seed), **kw)

    a, b = run(0), run(0)
    assert a.shape == (2, 34, 27) and torch.isfinite(a).all()
    assert torch.equal(a, b)
    assert not torch.equal(a, run(1))


def test_model_trajectory(tiny50, clip_inputs):
    seed_poses, audio = clip_inputs
    out, traj = tiny50.sample(seed_poses, audio, generator=torch.Generator().manual_seed(0),
                              return_trajectory=True)
    T = tiny50.schedule.num_steps
    assert traj.shape == (T + 1, 2, 34, 27)
    assert torch.equal(traj[0], out)


def test_make_strategy_accepts_instances():
    s = Thresholding(10, num_steps=50)
    assert make_strategy(s, num_steps=50) is s
