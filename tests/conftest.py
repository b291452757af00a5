"""Shared fixtures. Matplotlib is forced onto the headless Agg backend before anything draws."""

import matplotlib

matplotlib.use("Agg")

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
