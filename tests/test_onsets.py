"""diffgesture_lite.onsets: librosa's onset detector in numpy gives librosa's onsets, step by step."""

import os
import subprocess
import sys

import librosa
import numpy as np
from scipy.signal import get_window

from diffgesture_lite import onsets as O
from diffgesture_lite.data import SR, make_talk
from diffgesture_lite.metrics import audio_beats


def test_hann_and_mel_filters_are_scipys_and_librosas():
    for n in (2048, 512, 7):
        np.testing.assert_array_equal(O.hann(n), get_window("hann", n, fftbins=True))
    for sr in (SR, 22050):
        np.testing.assert_array_equal(O.mel_filters(sr), librosa.filters.mel(sr=sr, n_fft=2048, fmax=sr / 2))


def test_onset_strength_is_librosas(test_split):
    clips = [test_split.audio[i].numpy() for i in (0, 57, 209)] + [make_talk(1, "val", seconds=12).audio]
    for y in clips:
        y = y.astype(np.float32)
        np.testing.assert_array_equal(O.onset_strength(y, SR), librosa.onset.onset_strength(y=y, sr=SR))


def test_onsets_are_librosas_on_the_test_split_and_on_noise(test_split):
    rng = np.random.default_rng(0)
    clips = [test_split.audio[i].numpy() for i in range(0, len(test_split), 3)]          # 70 windows
    clips += [make_talk(k, "val", seconds=16).audio for k in range(3)]                      # whole talks
    for k in range(30):                                                                     # noise, sparse clicks
        y = rng.standard_normal(int(rng.integers(300, 5 * SR))) * rng.uniform(0.01, 1.0)
        clips.append(y * (rng.uniform(size=len(y)) < 0.01) if k % 2 else y)
    for y in clips:
        y = np.asarray(y, dtype=np.float32)
        want = librosa.onset.onset_detect(y=y, sr=SR, units="time")
        got = O.onset_detect(y, SR)
        np.testing.assert_array_equal(got, want)
    assert O.onset_detect(np.zeros(SR, np.float32), SR).shape == (0,)                        # silence: none
    np.testing.assert_array_equal(audio_beats(test_split.audio[:2])[1],
                                  librosa.onset.onset_detect(y=test_split.audio[1].numpy(), sr=SR, units="time"))


def test_peak_pick_is_librosas_with_ties():
    rng = np.random.default_rng(1)
    for k in range(400):
        x = rng.uniform(size=int(rng.integers(1, 120))).astype(np.float32)
        if k % 2:
            x = np.round(x * 4) / 4                                         # many equal values: ties
        kw = dict(pre_max=int(rng.integers(0, 4)), post_max=int(rng.integers(1, 4)), pre_avg=int(rng.integers(0, 5)),
                  post_avg=int(rng.integers(1, 5)), delta=float(rng.choice([0.0, 0.07, 0.2])),
                  wait=int(rng.integers(0, 4)))
        np.testing.assert_array_equal(O.peak_pick(x, **kw), librosa.util.peak_pick(x, **kw), err_msg=str(kw))


def test_bc_onsets_import_neither_librosa_nor_numba():
    """The point of the module: BC's onsets compile nothing (librosa's numba code takes 16 s or more
    the first time in a fresh environment)."""
    code = ("import sys; import numpy as np; from diffgesture_lite.metrics import audio_beats; "
            "assert len(audio_beats(np.random.default_rng(0).standard_normal(36267))[0]) > 0; "
            "assert not {'librosa', 'numba'} & set(sys.modules), sorted(sys.modules)")
    subprocess.run([sys.executable, "-c", code], check=True, env=dict(os.environ, OMP_NUM_THREADS="1"))
