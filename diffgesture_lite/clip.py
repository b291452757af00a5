"""The clip of the paper: what one training window and one generated sample hold.

TED Gesture and TED Expressive (and the synthetic talks of :mod:`diffgesture_lite.data`) are
cut into clips of 34 frames at 15 fps, of which the first 4 are the seed ("initial") poses, with
the matching 36,267 samples of 16 kHz audio, the input length of Table 1's encoder. These
numbers are defined here once; the data, the audio encoder, the metrics and long-sequence
generation read them from here (``ModelConfig``'s ``n_poses`` / ``n_pre_poses`` default to the
same values, and a test checks that they agree).
"""

from __future__ import annotations

import math

__all__ = ["FPS", "SR", "N_POSES", "N_PRE_POSES", "AUDIO_LEN"]

FPS = 15                 # motion frame rate (frames / s)
SR = 16000               # audio sample rate (samples / s)
N_POSES = 34             # frames per clip
N_PRE_POSES = 4          # seed ("initial") poses per clip
AUDIO_LEN = 36267        # ceil(34 / 15 * 16000): audio samples per clip (Table 1)

assert AUDIO_LEN == math.ceil(N_POSES / FPS * SR)
