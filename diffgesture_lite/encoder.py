"""The raw-waveform audio encoder E_a of Table 1 (supplementary Section B, after Yoon et al.).

Four Conv1d blocks turn a 16 kHz clip of 36,267 samples into one 32-D feature per motion frame::

    (B, 36267) -unsqueeze-> (B, 1, 36267)
    Conv1d(1, 16, 15, stride 5, padding 1600) + BN + LeakyReLU(0.3)  -> (B, 16, 7891)
    Conv1d(16, 32, 15, stride 6)              + BN + LeakyReLU(0.3)  -> (B, 32, 1313)
    Conv1d(32, 64, 15, stride 6)              + BN + LeakyReLU(0.3)  -> (B, 64, 217)
    Conv1d(64, 32, 15, stride 6)                                     -> (B, 32, 34)
    transpose                                                        -> (B, 34, 32)

69,728 parameters. Output length of a conv: floor((L + 2p - k) / s) + 1.
"""

from __future__ import annotations

import torch
from torch import nn

from .clip import AUDIO_LEN, SR

__all__ = ["WavEncoder", "TABLE1_SHAPES"]

TABLE1_SHAPES = ((16, 7891), (32, 1313), (64, 217), (32, 34))

# (in, out, kernel, stride, padding, has BN + LeakyReLU)
_BLOCKS = ((1, 16, 15, 5, 1600, True), (16, 32, 15, 6, 0, True), (32, 64, 15, 6, 0, True),
           (64, 32, 15, 6, 0, False))


class WavEncoder(nn.Module):
    """Table 1: waveform (B, 36267) -> per-frame audio features (B, 34, 32)."""

    def __init__(self, audio_len: int = AUDIO_LEN):
        super().__init__()
        self.audio_len = audio_len
        blocks = []
        for cin, cout, k, s, p, act in _BLOCKS:
            layers = [nn.Conv1d(cin, cout, k, stride=s, padding=p)]
            if act:
                layers += [nn.BatchNorm1d(cout), nn.LeakyReLU(0.3)]
            blocks.append(nn.Sequential(*layers))
        self.blocks = nn.ModuleList(blocks)

    def check_input(self, audio: torch.Tensor) -> None:
        if not isinstance(audio, torch.Tensor):
            raise ValueError(f"audio must be a torch.Tensor of shape (B, {self.audio_len}), got {type(audio).__name__}")
        if audio.ndim != 2 or audio.shape[1] != self.audio_len:
            raise ValueError(f"audio must have shape (B, {self.audio_len}) (16 kHz, 34 frames at 15 fps; "
                             f"cut clips upstream), got {tuple(audio.shape)}")
        if not audio.is_floating_point():
            raise ValueError(f"audio must be a float tensor, got dtype {audio.dtype}")
        if not torch.isfinite(audio).all():
            raise ValueError("audio contains NaN or infinite samples")

    def forward(self, audio: torch.Tensor, return_all: bool = False):
        """audio: (B, 36267) float -> (B, 34, 32); with ``return_all`` also each block's output."""
        self.check_input(audio)
        h = audio.unsqueeze(1)  # (B, 1, 36267)
        outs = []
        for block in self.blocks:
            h = block(h)        # (B, 16, 7891) -> (B, 32, 1313) -> (B, 64, 217) -> (B, 32, 34)
            outs.append(h)
        feat = h.transpose(1, 2)  # (B, 34, 32)
        return (feat, outs) if return_all else feat

    @torch.no_grad()
    def block_shapes(self) -> list[tuple[int, int]]:
        """Each block's (channels, length) for one clip: Table 1's "Shape" column."""
        was = self.training
        self.eval()
        _, outs = self.forward(torch.zeros(1, self.audio_len), return_all=True)
        self.train(was)
        return [tuple(o.shape[1:]) for o in outs]

    @staticmethod
    def receptive_field() -> tuple[int, float]:
        """Samples (and seconds at 16 kHz) of input that one output frame sees."""
        rf, jump = 1, 1
        for _, _, k, s, _, _ in _BLOCKS:
            rf += (k - 1) * jump
            jump *= s
        return rf, rf / SR
