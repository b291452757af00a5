"""Context beyond audio (supplementary Section C.1): text and speaker identity.

Following Yoon et al. (2019, 2020) as the paper does: words go through an embedding and a
temporal convolutional network (Bai et al. 2018); a speaker id is mapped by an embedding and
linear layers to a style vector. Both give per-frame features that are concatenated with the
audio feature before the denoiser.
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["TextEncoder", "SpeakerEncoder"]


class _TemporalBlock(nn.Module):
    """Bai et al.'s residual block: two dilated causal convs (left padding, i.e. chomped)."""

    def __init__(self, cin: int, cout: int, k: int, dilation: int, dropout: float = 0.1):
        super().__init__()
        self.pad = (k - 1) * dilation
        self.conv1 = nn.Conv1d(cin, cout, k, dilation=dilation)
        self.conv2 = nn.Conv1d(cout, cout, k, dilation=dilation)
        self.drop = nn.Dropout(dropout)
        self.act = nn.ReLU()
        self.skip = nn.Conv1d(cin, cout, 1) if cin != cout else nn.Identity()

    def forward(self, x):  # (B, C, N)
        h = self.drop(self.act(self.conv1(nn.functional.pad(x, (self.pad, 0)))))
        h = self.drop(self.act(self.conv2(nn.functional.pad(h, (self.pad, 0)))))
        return self.act(h + self.skip(x))


class TextEncoder(nn.Module):
    """Per-frame word tokens (B, N) -> text features (B, N, out_dim) with a 2-level TCN."""

    def __init__(self, vocab_size: int, out_dim: int = 32, embed_dim: int = 32, kernel: int = 3):
        super().__init__()
        self.vocab_size = vocab_size
        self.embed = nn.Embedding(vocab_size, embed_dim)
        self.tcn = nn.Sequential(_TemporalBlock(embed_dim, out_dim, kernel, 1),
                                 _TemporalBlock(out_dim, out_dim, kernel, 2))

    def forward(self, words: torch.Tensor) -> torch.Tensor:
        if words.ndim != 2 or words.dtype not in (torch.int64, torch.int32):
            raise ValueError(f"words must be an integer tensor (B, N), got {words.dtype} {tuple(words.shape)}")
        if words.numel() and (words.min() < 0 or words.max() >= self.vocab_size):
            raise ValueError(f"word tokens must be in [0, {self.vocab_size}), got {int(words.min())}..{int(words.max())}")
        h = self.embed(words).transpose(1, 2)  # (B, E, N)
        return self.tcn(h).transpose(1, 2)     # (B, N, out_dim)


class SpeakerEncoder(nn.Module):
    """Speaker id (B,) -> a style vector broadcast to every frame (B, N, out_dim)."""

    def __init__(self, n_speakers: int, out_dim: int = 16):
        super().__init__()
        self.n_speakers = n_speakers
        self.embed = nn.Embedding(n_speakers, out_dim)
        self.mlp = nn.Sequential(nn.Linear(out_dim, out_dim), nn.LeakyReLU(0.2), nn.Linear(out_dim, out_dim))

    def forward(self, speaker: torch.Tensor, n_frames: int) -> torch.Tensor:
        if speaker.ndim != 1 or speaker.dtype not in (torch.int64, torch.int32):
            raise ValueError(f"speaker must be an integer tensor (B,), got {speaker.dtype} {tuple(speaker.shape)}")
        if speaker.numel() and (speaker.min() < 0 or speaker.max() >= self.n_speakers):
            raise ValueError(f"speaker ids must be in [0, {self.n_speakers})")
        style = self.mlp(self.embed(speaker))              # (B, out_dim)
        return style[:, None, :].expand(-1, n_frames, -1)  # (B, N, out_dim)
