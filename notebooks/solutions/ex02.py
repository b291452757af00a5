"""Worked solutions of notebook 02's exercises (the audio encoder of Table 1)."""

from diffgesture_lite.clip import AUDIO_LEN

KERNEL, STRIDES, PADDING = 15, (5, 6, 6, 6), 1600     # Table 1: only the first block pads


def conv_out_len(L, k, s, p=0):
    return (L + 2 * p - k) // s + 1


def ex02_1(L):
    """Frames out of the encoder for L input samples."""
    for i, s in enumerate(STRIDES):
        L = conv_out_len(L, KERNEL, s, PADDING if i == 0 else 0)
    return L


def ex02_2(i):
    """(first, last) sample of the 36,267-sample clip that output frame i depends on."""
    rf, jump = 1, 1
    for s in STRIDES:
        rf += (KERNEL - 1) * jump        # each layer widens the field by (k - 1) x the jump before it
        jump *= s                        # 1080 samples between neighbouring output frames
    first = jump * i - PADDING           # frame i starts at padded position jump * i
    return max(first, 0), min(first + rf - 1, AUDIO_LEN - 1)


def ex02_3(n_samples, n_frames):
    """The smallest first-block padding that gives n_frames out of n_samples.

    Invert floor((L - k) / s) + 1 >= n  <=>  L >= (n - 1) s + k, block by block from the output.
    """
    need = n_frames
    for s in reversed(STRIDES[1:]):
        need = (need - 1) * s + KERNEL          # shortest input of this block that gives `need` outputs
    # first block: floor((n_samples + 2p - k) / 5) + 1 >= need
    p = max(0, -(-((need - 1) * STRIDES[0] + KERNEL - n_samples) // 2))   # ceil division
    return p
