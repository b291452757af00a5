"""Shared fixtures. Matplotlib is forced onto the headless Agg backend before anything draws."""

import os

import matplotlib

matplotlib.use("Agg")

if os.environ.get("PYTEST_XDIST_WORKER"):
    # two workers share the 2 cores: the notebooks' kernels (children of a worker) take one
    # OpenMP thread each, as the tests do below, unless the user says otherwise
    os.environ.setdefault("OMP_NUM_THREADS", "1")

import pytest  # noqa: E402
import torch  # noqa: E402

from diffgesture_lite import DiffGesture, SyntheticCoSpeech, preset  # noqa: E402

# One intra-op thread: on a shared 2-core machine, two OpenMP threads that spin-wait for each
# other made a small training step ~50x slower (0.9 s against 0.018 s, measured under load).
torch.set_num_threads(1)


@pytest.fixture(scope="session")
def test_split():
    """The default test split: 10 talks, 210 windows (~0.7 s to build)."""
    return SyntheticCoSpeech("test")


@pytest.fixture(scope="session")
def train_split():
    """The default training split: 48 talks, 1008 windows (~2 s to build)."""
    return SyntheticCoSpeech("train")


@pytest.fixture(scope="session")
def small_split():
    """Two validation talks: a cheap source of real-looking batches."""
    return SyntheticCoSpeech("val", n_talks=2)


@pytest.fixture(scope="session")
def tiny50():
    """An untrained tiny DiffGesture with a 50-step schedule (fast sampling), fixed weights."""
    torch.manual_seed(0)
    model = DiffGesture(preset("tiny", diffusion_steps=50))
    return model.eval()


@pytest.fixture
def small_talks(monkeypatch):
    """Train on one synthetic talk per split (the commands' splits, smaller)."""
    from diffgesture_lite import data

    real = data.SyntheticCoSpeech
    monkeypatch.setattr(data, "SyntheticCoSpeech", lambda split, *a, **kw: real(split, *a, **(kw | {"n_talks": 1})))
