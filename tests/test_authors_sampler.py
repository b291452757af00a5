"""The authors' sampling loop of ``benchmarks/authors_sampler.py`` (the one paper_scale times beside
ours) gives DiffGesture.sample's sample for the same weights and the same noise, and its
per-frame noise has the stabilizer's statistics."""

import math

import pytest
import torch

from benchmarks.authors_sampler import (  # benchmarks/: pythonpath in pyproject
    authors_noise,
    authors_sample,
    replay,
)
from benchmarks.paper_scale import ratio_stats, with_steps
from diffgesture_lite import DiffGesture, preset
from diffgesture_lite.clip import AUDIO_LEN

T = 30   # covers the per-frame region 1 < t < 25 and steps above it


@pytest.fixture(scope="module")
def paper_model():
    torch.manual_seed(0)
    return DiffGesture(preset("tiny_paper", diffusion_steps=T)).eval()


def _inputs(B, seed=1):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(B, 4, 27, generator=g) * 0.1, torch.randn(B, AUDIO_LEN, generator=g) * 0.1


def _tol(x):   # float32 round-off over T steps, relative to the sample's size
    return 1e-6 * float(x.abs().max()) * T


@pytest.mark.parametrize("B", [1, 3])
def test_same_noise_gives_the_same_sample(paper_model, B):
    seed, audio = _inputs(B)
    rec = {}
    theirs = authors_sample(paper_model, seed, audio, generator=torch.Generator().manual_seed(5), record=rec)
    assert sorted(rec["z"]) == list(range(1, T + 1)) and not rec["z"][1].any()   # z = 0 at t = 1
    ours = paper_model.sample(seed, audio, **replay(rec, T))
    assert theirs.shape == ours.shape == (B, 34, 27)
    torch.testing.assert_close(ours, theirs, rtol=0, atol=_tol(theirs))
    # another guidance scale changes both alike, and the check would see a difference
    other = paper_model.sample(seed, audio, guidance=2.0, **replay(rec, T))
    assert (other - theirs).abs().max() > 100 * _tol(theirs)


def test_same_generator_without_the_per_frame_region(paper_model):
    """t0 = 1 leaves no per-frame region: the draws are the naive strategy's, in the same order."""
    seed, audio = _inputs(2)
    theirs = authors_sample(paper_model, seed, audio, t0=1, generator=torch.Generator().manual_seed(7))
    ours = paper_model.sample(seed, audio, strategy="naive", generator=torch.Generator().manual_seed(7))
    torch.testing.assert_close(ours, theirs, rtol=0, atol=_tol(theirs))
    # with the per-frame region the same generator gives other draws (other order and shapes)
    smooth = authors_sample(paper_model, seed, audio, generator=torch.Generator().manual_seed(7))
    assert (smooth - theirs).abs().max() > 100 * _tol(theirs)


@pytest.mark.parametrize("t", [2, 10, 24, 25, 300])
def test_authors_noise_has_the_stabilizers_statistics(t):
    """Each z_i(t) ~ N(0, 1), two frames correlate by sigma_a1(t)^2 = ((t0 - t) / t0)^4 for t < t0."""
    n = 3000
    z = authors_noise((n, 34, 8), t, generator=torch.Generator().manual_seed(t)).double()
    x = z[:, 0].reshape(-1)
    N = x.numel()
    assert abs(float(x.mean())) < 5 / math.sqrt(N)
    assert abs(float(x.var()) - 1) < 5 * math.sqrt(2 / N)
    rho = ((25 - t) / 25) ** 4 if t < 25 else 0.0
    a, b = z[:, 0].reshape(-1), z[:, 1].reshape(-1)
    corr = float(torch.corrcoef(torch.stack([a, b]))[0, 1])
    assert abs(corr - rho) < 5 * (1 - rho ** 2) / math.sqrt(N) + 1e-9
    assert not authors_noise((2, 34, 8), 1).any()


def test_the_paper_model_only():
    with pytest.raises(ValueError, match="the authors' sampler needs the paper's model"):
        authors_sample(DiffGesture(preset("tiny", diffusion_steps=5)), *_inputs(1))


def test_with_steps_keeps_the_weights(paper_model):
    short = with_steps(paper_model, 10)
    assert short.schedule.num_steps == 10 and with_steps(paper_model, T) is paper_model
    for (k, a), (_, b) in zip(paper_model.state_dict().items(), short.state_dict().items()):
        assert torch.equal(a, b), k


def test_ratio_stats_pairs_the_repeats():
    r = ratio_stats([2.0, 3.0, 9.0], [1.0, 3.0, 3.0])
    assert r["per_repeat"] == [2.0, 1.0, 3.0]
    assert (r["median"], r["min"], r["max"]) == (2.0, 1.0, 3.0)
    assert r["q1"] <= r["median"] <= r["q3"]


def test_turns_rotate_and_keep_cpu_time():
    """paper_scale times ours and theirs in turns whose order rotates, with CPU seconds beside wall."""
    from benchmarks.timing import time_interleaved

    calls = []
    cpu = {}
    times = time_interleaved({"a": lambda: calls.append("a"), "b": lambda: calls.append("b")}, repeats=3,
                             warmup=0, rotate=True, cpu=cpu)
    assert calls == ["a", "b", "b", "a", "a", "b"]
    assert set(cpu) == set(times) == {"a", "b"} and all(len(v) == 3 for v in (*cpu.values(), *times.values()))
    calls.clear()
    time_interleaved({"a": lambda: calls.append("a"), "b": lambda: calls.append("b")}, repeats=2, warmup=0)
    assert calls == ["a", "b", "a", "b"]
