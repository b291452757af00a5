"""Checkers of notebook 02, the audio encoder (solutions: ``notebooks/solutions/ex02.py``)."""

import numbers

import torch

from ..clip import AUDIO_LEN, N_POSES
from .checking import agree, exercise, integer, pair, randn, seeded


@exercise("02.1", "The encoder's output length for any input length",
          "count the frames with the output-length formula yourself", refuses=("encoder.WavEncoder",))
def _check_02_1(fn):
    from ..encoder import WavEncoder

    def frames(L: int) -> int:                               # measured: run the encoder on L zeros
        with seeded(0):
            enc = WavEncoder(audio_len=L).eval()
        with torch.no_grad():
            return enc(torch.zeros(1, L)).shape[1]

    cases = {f"frames out of WavEncoder for {L:,} samples": (L,) for L in (AUDIO_LEN, 16000, 21760, 50000, 4001)}
    agree(fn, frames, cases, compare=integer)
    return "Four floor((L + 2p - k) / s) + 1 give WavEncoder's frame count for any clip length."


@exercise("02.2", "Which samples one feature hears", "work the samples out from the kernels and strides yourself",
          refuses=("encoder.WavEncoder",))
def _check_02_2(fn):
    from ..encoder import WavEncoder

    with seeded(0):
        enc = WavEncoder().eval()
    audio = randn(1, AUDIO_LEN, seed=0)
    for i in (0, 1, 17, 25, 32, N_POSES - 1):
        x = audio.clone().requires_grad_(True)
        enc(x)[0, i].sum().backward()                      # which samples can change feature i?
        nz = torch.nonzero(x.grad[0]).squeeze(1)
        want = (int(nz[0]), int(nz[-1]))
        got = pair(fn(i), f"samples heard by frame {i}")
        for g, w, end in zip(got, want, ("first", "last")):
            integer(g, w, f"the {end} sample (0..{AUDIO_LEN - 1}) that output frame {i} depends on (measured by "
                    "backpropagating from it)")
    return "Measured by gradients: 3,025 samples per feature, 1,080 apart, clipped at the clip's ends."


@exercise("02.3", "The padding for another clip length", "find the padding yourself",
          refuses=("encoder.WavEncoder",))
def _check_02_3(fn):
    strides = (5, 6, 6, 6)      # Table 1: every block has kernel 15; only the first pads (1600)

    def frames_out(n_samples: int, padding: int) -> int:
        """Output length of Table 1's four convolutions, measured with torch (one channel)."""
        x, w = torch.zeros(1, 1, n_samples), torch.zeros(1, 1, 15)
        for k, s in enumerate(strides):
            x = torch.nn.functional.conv1d(x, w, stride=s, padding=padding if k == 0 else 0)
        return x.shape[-1]

    for n_samples, n_frames in ((AUDIO_LEN, N_POSES), (21760, 34), (16000, 15), (48000, 45)):
        p = fn(n_samples, n_frames)
        what = f"{n_samples:,} samples -> {n_frames} frames"
        if not isinstance(p, numbers.Integral) or isinstance(p, bool) or p < 0:
            raise AssertionError(f"{what}: expected a padding (an integer >= 0), got {p!r:.40}")
        got = frames_out(n_samples, int(p))
        if got != n_frames:
            raise AssertionError(f"{what}: with padding {p} the four convolutions give {got} frames, expected {n_frames}")
        if p > 0 and frames_out(n_samples, int(p) - 1) == n_frames:
            raise AssertionError(f"{what}: padding {p} works, but so does {p - 1}: expected the smallest")
    return (f"Table 1's 36,267 -> 34 needs only {fn(AUDIO_LEN, N_POSES)}; the paper pads by 1,600 "
            "(the last question of the task asks why).")
