"""The Diffusion Gesture Stabilizer (supplementary Section A): sigma_a1 ramps, Property 1
(with a negative control that must fail it), argument checks, and the draw order."""

import math

import numpy as np
import pytest
import torch

from diffgesture_lite.checks import Registry, SettingError
from diffgesture_lite.stabilizer import (
    RAMPS,
    Constant,
    Naive,
    NoiseStrategy,
    Smooth,
    Thresholding,
    make_strategy,
    property1_check,
)
from diffgesture_lite.stabilizer import STRATEGIES as REGISTRY

T, T0 = 500, 25

STRATEGIES = {
    "naive": lambda: Naive(T),
    "constant": lambda: Constant(T),
    "thresholding": lambda: Thresholding(T0, T),
    "quadratic": lambda: Smooth("quadratic", T0, T),
    "linear": lambda: Smooth("linear", T0, T),
    "cosine": lambda: Smooth("cosine", T0, T),
}

# ----------------------------------------------------------------------------------------------
# sigma_a1 tables
# ----------------------------------------------------------------------------------------------


def test_naive_and_constant_tables():
    assert all(Naive(T).sigma_a1(t) == 0.0 for t in range(T + 1))
    assert all(Constant(T).sigma_a1(t) == 1.0 for t in range(T + 1))


def test_thresholding_table():
    s = Thresholding(T0, T)
    for t in range(T + 1):
        assert s.sigma_a1(t) == (1.0 if t <= T0 else 0.0), t


def test_authors_quadratic_table():
    s = Smooth("quadratic", T0, T)
    for t in range(T + 1):
        want = (t - T0) ** 2 / T0 ** 2 if t < T0 else 0.0
        assert s.sigma_a1(t) == pytest.approx(want, abs=1e-12), t
        assert s.sigma_a2(t) == pytest.approx(math.sqrt(1 - want ** 2), abs=1e-12), t


# correlation(): Property 1's frame-to-frame correlation sigma_a1(t)^2, written out per strategy
CLOSED_FORM_CORRELATION = {
    "naive": lambda t: 0.0,
    "constant": lambda t: 1.0,
    "thresholding": lambda t: 1.0 if t <= T0 else 0.0,
    "quadratic": lambda t: ((T0 - t) / T0) ** 4 if t < T0 else 0.0,            # ((t0 - t)^2 / t0^2)^2
    "linear": lambda t: ((T0 - t) / T0) ** 2 if t < T0 else 0.0,
    "cosine": lambda t: (0.5 * (1 + math.cos(math.pi * t / T0))) ** 2 if t < T0 else 0.0,
}


@pytest.mark.parametrize("name", list(CLOSED_FORM_CORRELATION))
def test_correlation_is_the_closed_form(name):
    c = STRATEGIES[name]().correlation()
    assert c.shape == (T + 1,)
    np.testing.assert_allclose(c, [CLOSED_FORM_CORRELATION[name](t) for t in range(T + 1)], rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", list(CLOSED_FORM_CORRELATION))
def test_correlation_matches_the_drawn_noise(name):
    """correlation()[t] against the Pearson correlation of frames 0 and 1 of noise the strategy
    draws: n = 20,000 independent pairs (2,000 clips x 10 channels), standard error
    (1 - rho^2) / sqrt(n) <= 0.007, so the 4 se allowed tell rho = 0.13 from 0 eighteen times
    over. Where rho is exactly 1 the strategy must draw identical frames."""
    strategy = STRATEGIES[name]()
    pred = strategy.correlation()
    g = torch.Generator().manual_seed(11)
    for t in (1, 5, 12, 20, 24, 25, 26, 300):
        z = strategy.sample((2000, 2, 10), t, generator=g).double()               # (n_clips, 2, C)
        a, b = z[:, 0].reshape(-1).numpy(), z[:, 1].reshape(-1).numpy()
        if pred[t] == 1.0:
            np.testing.assert_array_equal(a, b)
            continue
        r = np.corrcoef(a, b)[0, 1]
        se = (1 - pred[t] ** 2) / math.sqrt(a.size)
        assert abs(r - pred[t]) < 4 * se, (name, t, r, pred[t], se)


@pytest.mark.parametrize("ramp", sorted(RAMPS))
def test_every_ramp_is_valid(ramp):
    s = Smooth(ramp, T0, T)
    table = np.array([s.sigma_a1(t) for t in range(T + 1)])
    assert table[0] == pytest.approx(1.0) and table[1] > 0.8   # cold near t = 0
    assert np.all(table[T0 + 1:] == 0.0)                        # naive beyond t0
    assert np.all(np.diff(table) <= 1e-12)                      # non-increasing
    assert np.all((table >= 0) & (table <= 1))


@pytest.mark.parametrize("t", [1, 10, 24, 25, 26, 100, 500])
def test_step_ramp_equals_thresholding(t):
    shape = (3, 34, 5)
    a = Smooth("step", T0, T).sample(shape, t, generator=torch.Generator().manual_seed(t))
    b = Thresholding(T0, T).sample(shape, t, generator=torch.Generator().manual_seed(t))
    assert torch.equal(a, b)


# ----------------------------------------------------------------------------------------------
# Property 1: every z_i(t) ~ N(0, I), corr(z_i, z_j) = sigma_a1(t)^2
# ----------------------------------------------------------------------------------------------


def _property1_failures(r: dict) -> list[str]:
    """The checks of Property 1 on one property1_check result; an empty list means it holds."""
    failed = []
    if not abs(r["mean"]) < 4 * r["mean_se"]:
        failed.append("mean")
    if not abs(r["var"] - 1) < 4 * r["var_se"]:
        failed.append("var")
    if not r["ks_pvalue"] > 1e-3:
        failed.append("ks")
    if not abs(r["corr"] - r["corr_pred"]) < 4 * r["corr_se"] + 1e-6:
        failed.append("corr")
    return failed


TS = [1, 5, 12, 20, 24, 30]


@pytest.mark.parametrize("name", list(STRATEGIES))
def test_property1_holds(name):
    strategy = STRATEGIES[name]()
    for t in TS:
        # 4000 clips x 8 channels: 32,000 values per check (only frames 0 and 1 are used)
        r = property1_check(strategy, t, n_samples=4000, n_frames=2, n_channels=8,
                            generator=torch.Generator().manual_seed(1000 * t + 7))
        assert r["corr_pred"] == pytest.approx(CLOSED_FORM_CORRELATION[name](t), abs=1e-12)
        assert _property1_failures(r) == [], (name, t, r)


class WrongMix(NoiseStrategy):
    """A deliberately broken Smooth Sampling: z_i = s1 z0 + (1 - s1) zi, i.e. sigma_a1 +
    sigma_a2 = 1 instead of sigma_a1^2 + sigma_a2^2 = 1, so the variance shrinks below 1."""

    name = "wrong"

    def _sigma_a1(self, t):
        return RAMPS["quadratic"](t, T0)

    def sample(self, shape, t, generator=None, device=None, dtype=torch.float32):
        B, N, C = shape
        s1 = self.sigma_a1(t)
        z0 = torch.randn(B, 1, C, generator=generator, dtype=dtype)
        zi = torch.randn(B, N, C, generator=generator, dtype=dtype)
        return s1 * z0 + (1 - s1) * zi


@pytest.mark.parametrize("t", [5, 12, 20])
def test_property1_negative_control_fails(t):
    wrong = WrongMix(T)
    assert 0 < wrong.sigma_a1(t) < 1
    r = property1_check(wrong, t, n_samples=4000, n_frames=2, n_channels=8,
                        generator=torch.Generator().manual_seed(1000 * t + 7))
    failures = _property1_failures(r)
    s1 = wrong.sigma_a1(t)
    var = s1 ** 2 + (1 - s1) ** 2
    assert var < 0.95
    assert "var" in failures, r    # Var = s1^2 + (1 - s1)^2 < 1
    # corr = s1^2 / Var instead of s1^2: detectable where the gap is many standard errors
    # (t = 5, 12; at t = 20, s1^2 = 0.0016 and the gap is below the resolution)
    if s1 ** 2 / var - s1 ** 2 > 8 * r["corr_se"]:
        assert "corr" in failures, r


def test_property1_check_argument_checks():
    with pytest.raises(ValueError):
        property1_check(Naive(T), 3, n_samples=5)
    with pytest.raises(ValueError):
        property1_check(Naive(T), 3, n_frames=1)


# ----------------------------------------------------------------------------------------------
# argument checks
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("t0", [-1, T + 1, 2.5, "25"])
def test_bad_t0_raises(t0):
    with pytest.raises(ValueError, match="t0"):
        Thresholding(t0, T)
    with pytest.raises(ValueError, match="t0"):
        Smooth("quadratic", t0, T)


def test_bad_ramps_raise():
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        Smooth(lambda t, t0: 2.0, T0, T)
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        Smooth(lambda t, t0: -0.5 if t < 3 else 0.0, T0, T)
    with pytest.raises(ValueError, match="non-increasing"):
        Smooth(lambda t, t0: t / T, T0, T)
    with pytest.raises(ValueError, match="unknown smooth-sampling ramp"):
        Smooth("exponential", T0, T)
    with pytest.raises(ValueError, match="ramp must be a name"):
        Smooth(3, T0, T)
    with pytest.raises(ValueError, match="t0 >= 1"):
        Smooth("quadratic", 0, T)


def test_custom_callable_ramp():
    s = Smooth(lambda t, t0: max(0.0, 1 - t / t0), 10, 50)
    assert s.sigma_a1(0) == 1.0 and s.sigma_a1(5) == 0.5 and s.sigma_a1(10) == 0.0


def test_make_strategy():
    assert isinstance(make_strategy("naive", num_steps=T), Naive)
    assert isinstance(make_strategy("constant", num_steps=T), Constant)
    th = make_strategy("thresholding", t0=10, num_steps=T)
    assert isinstance(th, Thresholding) and th.t0 == 10
    sm = make_strategy("smooth", t0=10, ramp="cosine", num_steps=T)
    assert isinstance(sm, Smooth) and sm.ramp_name == "cosine"
    with pytest.raises(ValueError, match="unknown noise strategy"):
        make_strategy("pink", num_steps=T)
    with pytest.raises(ValueError, match="steps"):
        make_strategy(Naive(100), num_steps=T)


def test_the_strategy_registry_builds_each_name_from_the_settings_it_uses():
    assert isinstance(REGISTRY, Registry) and list(REGISTRY) == ["naive", "constant", "thresholding", "smooth"]
    assert str(REGISTRY) == "('naive', 'constant', 'thresholding', 'smooth')"    # what messages show
    base = dict(t0=10, ramp="linear", num_steps=T)
    for name, cls in REGISTRY.items():
        s = make_strategy(name, **base)
        assert type(s) is cls and cls.name == name and issubclass(cls, NoiseStrategy)
        for setting, other in (("t0", 20), ("ramp", "cosine")):   # uses: exactly the settings that matter
            moved = make_strategy(name, **(base | {setting: other}))
            assert (setting in cls.uses) == (not np.array_equal(moved.correlation(), s.correlation())), (name, setting)
    for bad in ("pink", 3, None):
        with pytest.raises(SettingError, match=r"unknown noise strategy .*expected one of \('naive', 'constant'"):
            make_strategy(bad, num_steps=T)


def test_the_ramp_registry_is_a_registry_of_callables():
    assert isinstance(RAMPS, Registry) and all(callable(f) for f in RAMPS.values())
    assert RAMPS.lookup("quadratic")(0, T0) == 1.0
    with pytest.raises(SettingError, match="unknown smooth-sampling ramp 'exp'; expected one of"):
        RAMPS.lookup("exp")


def test_sample_and_sigma_argument_checks():
    s = Smooth("quadratic", T0, T)
    with pytest.raises(ValueError, match="shape"):
        s.sample((4, 34), 3)
    with pytest.raises(ValueError, match="shape"):
        s.sample((2, 4, 34, 3), 3)
    with pytest.raises(ValueError, match="t must be"):
        s.sigma_a1(T + 1)
    with pytest.raises(ValueError, match="num_steps"):
        Naive(0)


# ----------------------------------------------------------------------------------------------
# the draw: vectorised over frames, in a documented order
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name, t", [("quadratic", 10), ("quadratic", 1), ("quadratic", 40),
                                     ("thresholding", 25), ("thresholding", 26), ("naive", 3),
                                     ("constant", 300)])
def test_sample_is_one_shared_and_one_per_frame_draw(name, t):
    """sample() is exactly z0 (B, 1, C) then zi (B, N, C) from the generator, mixed as
    s1 z0 + s2 zi, with a single draw where s1 is 0 or 1: no loop over frames."""
    strategy = {"naive": Naive(T), "constant": Constant(T), "thresholding": Thresholding(T0, T),
                "quadratic": Smooth("quadratic", T0, T)}[name]
    B, N, C = 3, 34, 5
    z = strategy.sample((B, N, C), t, generator=torch.Generator().manual_seed(0))
    g = torch.Generator().manual_seed(0)
    s1, s2 = strategy.sigma_a1(t), strategy.sigma_a2(t)
    if s1 == 0.0:
        want = torch.randn(B, N, C, generator=g)
    elif s2 == 0.0:
        want = torch.randn(B, 1, C, generator=g).expand(B, N, C)
    else:
        z0 = torch.randn(B, 1, C, generator=g)
        zi = torch.randn(B, N, C, generator=g)
        want = s1 * z0 + s2 * zi
    assert z.shape == (B, N, C)
    torch.testing.assert_close(z, want, rtol=0, atol=0)
    if s2 == 0.0:  # fully shared: every frame the same vector
        assert torch.equal(z, z[:, :1].expand_as(z))
