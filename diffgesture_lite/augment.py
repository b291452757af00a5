"""Audio augmentation for training: so that a model trained on synthetic talks follows other voices.

Beyond the paper (which trains and tests on TED audio). The synthetic talks all come from one
kind of voice, one level and one quiet room; recorded speech differs in all three. Each clip of a
batch gets, independently and with its own probability, transformations that keep the timing of
its onsets (the gesture targets stay valid):

* **gain**: a random level, uniform in dB;
* **tilt**: a first-order filter ``y_n = x_n - a x_{n-1}`` (pre-emphasis, a > 0) or its
  low-pass inverse (a < 0), which changes the spectral balance like another microphone or voice;
* **reverberation**: convolution with an exponentially decaying noise tail (a small room);
* **noise**: white noise at a random signal-to-noise ratio;
* **polarity**: the sign of the waveform flips (inaudible, but the raw-waveform encoder sees it).

Every draw comes from the ``generator`` given, so a training run repeats.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .data import SR

__all__ = ["AudioAugment"]


@dataclass(frozen=True)
class AudioAugment:
    """Random, onset-preserving augmentation of a batch of waveforms (B, S)."""

    gain_db: tuple[float, float] = (-12.0, 6.0)
    p_tilt: float = 0.5
    tilt: tuple[float, float] = (-0.9, 0.95)
    p_reverb: float = 0.3
    reverb_seconds: tuple[float, float] = (0.05, 0.3)
    p_noise: float = 0.5
    snr_db: tuple[float, float] = (10.0, 40.0)
    p_polarity: float = 0.5

    def __post_init__(self):
        for name in ("p_tilt", "p_reverb", "p_noise", "p_polarity"):
            v = getattr(self, name)
            if not 0 <= v <= 1:
                raise ValueError(f"{name} must be a probability in [0, 1], got {v}")
        for name in ("gain_db", "tilt", "reverb_seconds", "snr_db"):
            lo, hi = getattr(self, name)
            if not lo <= hi:
                raise ValueError(f"{name} must be a (low, high) range, got {(lo, hi)}")
        if not (-1 < self.tilt[0] and self.tilt[1] < 1):
            raise ValueError(f"tilt coefficients must lie in (-1, 1), got {self.tilt}")

    def __call__(self, audio: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """(B, S) float waveforms -> (B, S) augmented copies (the input is not changed)."""
        if audio.ndim != 2:
            raise ValueError(f"audio must be (B, S), got {tuple(audio.shape)}")
        B, S = audio.shape
        dev = audio.device

        def u(lo, hi, n=B):
            return lo + (hi - lo) * torch.rand(n, generator=generator, device=dev)

        def coin(p):
            return torch.rand(B, generator=generator, device=dev) < p

        y = audio.float()
        # spectral tilt: y_n = x_n - a x_{n-1} (a > 0 brightens); a < 0 is its low-pass mirror
        on, a = coin(self.p_tilt), u(*self.tilt)
        a = torch.where(on, a, torch.zeros_like(a))[:, None]                       # (B, 1)
        y = torch.cat([y[:, :1], y[:, 1:] - a * y[:, :-1]], dim=1)
        # reverberation: y * h with h = [1, decaying noise tail], through the FFT
        on = coin(self.p_reverb)
        if bool(on.any()):
            L = int(self.reverb_seconds[1] * SR)
            tt = torch.arange(L, device=dev) / SR                                  # (L,)
            rt = u(*self.reverb_seconds)[:, None]                                  # (B, 1) decay time
            h = torch.randn(B, L, generator=generator, device=dev) * torch.exp(-6.9 * tt[None] / rt) * 0.3
            h[:, 0] = 1.0
            n = S + L
            wet = torch.fft.irfft(torch.fft.rfft(y, n) * torch.fft.rfft(h, n), n)[:, :S]
            wet = wet * (y.norm(dim=1, keepdim=True) / wet.norm(dim=1, keepdim=True).clamp_min(1e-8))
            y = torch.where(on[:, None], wet, y)
        # gain, uniform in dB
        y = y * (10 ** (u(*self.gain_db) / 20))[:, None]
        # white noise at a random SNR
        on = coin(self.p_noise)
        rms = y.pow(2).mean(1, keepdim=True).sqrt()
        noise_rms = rms / (10 ** (u(*self.snr_db) / 20))[:, None]
        y = y + on[:, None] * noise_rms * torch.randn(B, S, generator=generator, device=dev)
        # polarity
        sign = torch.where(coin(self.p_polarity), -1.0, 1.0)[:, None]
        return (y * sign).to(audio.dtype)
