"""Long-sequence generation: gestures for audio of any length (the authors' test script).

The audio is cut into 34-frame windows with stride 30. Each window is generated with the last
4 generated frames of the previous window as its seed poses (the first window is seeded by a
given pose, or the mean pose, i.e. zeros in model space), and the 4 overlapping frames are
cross-faded linearly from the previous window into the new one.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from .data import AUDIO_LEN, FPS, SR

__all__ = ["load_audio", "check_audio", "generate_long", "LONG_STRIDE"]

LONG_STRIDE = 30


def check_audio(audio, what: str = "audio") -> np.ndarray:
    """A 1-D, finite, non-empty, not silent float waveform, or a ValueError saying which it is not."""
    a = audio.detach().cpu().numpy() if isinstance(audio, torch.Tensor) else np.asarray(audio)
    if a.ndim != 1:
        raise ValueError(f"{what} must be a 1-D mono waveform, got shape {a.shape}")
    if a.size == 0:
        raise ValueError(f"{what} is empty")
    if not np.issubdtype(a.dtype, np.floating):
        raise ValueError(f"{what} must be floating point, got {a.dtype}")
    if not np.isfinite(a).all():
        raise ValueError(f"{what} contains NaN or infinite samples")
    if np.abs(a).max() < 1e-4:
        raise ValueError(f"{what} is silent (peak amplitude {np.abs(a).max():.1e})")
    return a.astype(np.float32)


def load_audio(path: str | Path) -> np.ndarray:
    """Read any audio file librosa can read, mixed to mono and resampled to 16 kHz."""
    import librosa

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no audio file at {path}")
    try:
        y, _ = librosa.load(str(path), sr=SR, mono=True)
    except Exception as e:  # soundfile / audioread raise many types for non-audio files
        raise ValueError(f"cannot read {path} as audio ({type(e).__name__}: {e})") from e
    return check_audio(y, f"audio in {path}")


def _n_windows(n_frames: int) -> int:
    return 1 + max(0, int(np.ceil((n_frames - 34) / LONG_STRIDE)))


@torch.no_grad()
def generate_long(model, audio, seed_pose: torch.Tensor | None = None, words: torch.Tensor | None = None,
                  speaker: int | None = None, generator: torch.Generator | None = None, **sample_kw) -> torch.Tensor:
    """Gestures (T, pose_dim) in model space (mean-subtracted) for a 16 kHz waveform of any length.

    T = floor(seconds * 15) (at least one 34-frame window). ``seed_pose`` (pose_dim,) or
    (4, pose_dim) seeds the first window; ``words`` (T,) and ``speaker`` are needed only by models
    that use text or speaker context. ``sample_kw`` go to :meth:`DiffGesture.sample` (noise, t0,
    guidance, sampler, steps, ...).
    """
    cfg = model.cfg
    n_pre, N, C = cfg.n_pre_poses, cfg.n_poses, cfg.pose_dim
    if cfg.use_audio:
        a = check_audio(audio)
    else:
        a = np.zeros(int(np.ceil(len(audio) if audio is not None else N / FPS * SR)), np.float32)
    T = max(N, int(len(a) / SR * FPS))
    n_win = _n_windows(T)
    total = (n_win - 1) * LONG_STRIDE + N
    a = np.pad(a, (0, max(0, int(np.ceil(total / FPS * SR)) + AUDIO_LEN - len(a))))
    device = model.null_context.device
    if seed_pose is None:
        seed = torch.zeros(n_pre, C)
    else:
        seed = torch.as_tensor(seed_pose, dtype=torch.float32)
        if seed.shape == (C,):
            seed = seed.expand(n_pre, C)
        if seed.shape != (n_pre, C):
            raise ValueError(f"seed_pose must have shape ({C},) or ({n_pre}, {C}), got {tuple(seed.shape)}")
    if cfg.use_text:
        if words is None or words.shape[0] < T:
            raise ValueError(f"this model uses text: words must be (T >= {T},)")
        words = torch.nn.functional.pad(torch.as_tensor(words), (0, total - T))
    if cfg.use_speaker and speaker is None:
        raise ValueError("this model uses speaker context: give speaker")
    out = torch.zeros(total, C)
    fade = torch.linspace(0, 1, n_pre + 2)[1:-1, None]  # (4, 1): weights of the new window
    seed = seed.to(device)
    for w in range(n_win):
        s = w * LONG_STRIDE
        a0 = int(round(s * SR / FPS))
        clip = torch.from_numpy(a[a0:a0 + AUDIO_LEN])[None].to(device)
        x = model.sample(seed[None], audio=clip if cfg.use_audio else None,
                         words=words[None, s:s + N].to(device) if cfg.use_text else None,
                         speaker=torch.tensor([speaker], device=device) if cfg.use_speaker else None,
                         generator=generator, **sample_kw)[0].cpu()  # (N, C)
        if w == 0:
            out[:N] = x
        else:
            out[s:s + n_pre] = (1 - fade) * out[s:s + n_pre] + fade * x[:n_pre]  # cross-fade the overlap
            out[s + n_pre:s + N] = x[n_pre:]
        seed = x[-n_pre:].to(device)  # the last 4 generated frames seed the next window
    return out[:T]
