"""The audio changes of benchmarks.audio_robustness do what their names say."""

import pytest
import torch

from benchmarks.audio_robustness import (
    CHANGES,
    _envelope,
    envelope_compress,
    power_law,
    smooth_attack,
)
from diffgesture_lite import SyntheticCoSpeech


@pytest.fixture(scope="module")
def audio():
    return SyntheticCoSpeech("val", n_talks=1).audio[:4]


def _rms(y):
    return y.pow(2).mean(1).sqrt()


def _contrast(y, mask):
    """Spread of the 20 ms level (dB) over the frames in ``mask``: loud against soft syllables."""
    db = 20 * torch.log10(_envelope(y, 0.02))
    return torch.stack([db[i][mask[i]].std() for i in range(len(y))])


def test_compression_narrows_the_level_contrast_and_keeps_the_rms(audio):
    env = _envelope(audio, 0.02)
    speech = env > env.amax(1, keepdim=True) * 10 ** (-30 / 20)            # above the threshold
    half, quarter = envelope_compress(audio, 0.5), envelope_compress(audio, 0.25)
    torch.testing.assert_close(_rms(half), _rms(audio), rtol=1e-4, atol=0)
    c, c_half, c_quarter = _contrast(audio, speech), _contrast(half, speech), _contrast(quarter, speech)
    # the excess level over the threshold scales by the exponent (the spread a little less: the
    # 20 ms level of the output is not exactly the input's times the gain)
    assert (c_half < 0.7 * c).all() and (c_quarter < 0.45 * c).all() and (c_quarter < c_half).all()
    pause = env < 0.5 * env.amax(1, keepdim=True) * 10 ** (-30 / 20)         # well under it: no gain change
    ratio = (half[pause].abs().sum() / audio[pause].abs().sum())
    assert 1.0 < ratio < 10.0                                                 # only the RMS make-up gain
    torch.testing.assert_close(envelope_compress(audio, 1.0), audio, rtol=1e-5, atol=1e-7)
    with pytest.raises(ValueError, match=r"exponent must be in \[0, 1\]"):
        envelope_compress(audio, 1.5)


def test_smooth_attack_only_lowers_rises_and_power_law_keeps_the_rms(audio):
    s = smooth_attack(audio)
    assert (s.abs() <= audio.abs() + 1e-7).all()                       # never louder anywhere
    env, env_s = _envelope(audio, 0.01), _envelope(s, 0.01)
    rise, rise_s = env.diff(dim=1).clamp_min(0).amax(1), env_s.diff(dim=1).clamp_min(0).amax(1)
    assert (rise_s < 0.6 * rise).all()                                # the steepest onset is slower
    torch.testing.assert_close(_rms(power_law(audio)), _rms(audio), rtol=1e-4, atol=0)


def test_every_change_keeps_the_shape_and_leaves_its_input(audio):
    before = audio.clone()
    for name, change in CHANGES.items():
        out = change(audio)
        assert out.shape == audio.shape and torch.isfinite(out).all(), name
    torch.testing.assert_close(audio, before, rtol=0, atol=0)
