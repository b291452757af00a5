"""Long-sequence generation: gestures for audio of any length (the authors' test script).

The audio is cut into 34-frame windows with stride 30. Each window is generated with the last
4 generated frames of the previous window as its seed poses (the first window is seeded by a
given pose, or the mean pose, i.e. zeros in model space), and the 4 overlapping frames are
cross-faded linearly from the previous window into the new one.

Reading audio files (:func:`load_audio`, :func:`check_audio`) lives here too: long sequences are
where a user's own recording enters the package, and the command line and the explorer's
uploads read files through these two functions only.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import torch

from .clip import AUDIO_LEN, FPS, N_POSES, SR
from .sampling import SamplingConfig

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
        with warnings.catch_warnings():
            # librosa warns (PySoundFile failed, audioread deprecated) before it gives up on a file
            # it cannot read; the error below says all the user needs
            warnings.simplefilter("ignore")
            y, _ = librosa.load(str(path), sr=SR, mono=True)
    except Exception as e:  # soundfile / audioread raise many types for non-audio files
        raise ValueError(f"cannot read {path} as audio ({type(e).__name__}: {e})") from e
    return check_audio(y, f"audio in {path}")


def _n_windows(n_frames: int) -> int:
    return 1 + max(0, int(np.ceil((n_frames - N_POSES) / LONG_STRIDE)))


@torch.no_grad()
def generate_long(model, audio, seed_pose: torch.Tensor | None = None, words: torch.Tensor | None = None,
                  speaker: int | None = None, generator: torch.Generator | None = None,
                  sampling: SamplingConfig | None = None, **overrides) -> torch.Tensor:
    """Gestures (T, pose_dim) in model space (mean-subtracted) for a 16 kHz waveform of any length.

    T = floor(seconds * 15) (at least one 34-frame window). ``seed_pose`` (pose_dim,) or
    (4, pose_dim) seeds the first window; ``words`` (T,) and ``speaker`` are needed only by models
    that use text or speaker context. ``sampling`` (a :class:`SamplingConfig`) and its fields as
    keywords choose the sampler, as for :meth:`DiffGesture.sample`; one generator (``generator``,
    else one seeded with ``sampling.seed``) runs through all windows.
    """
    cfg = model.cfg
    n_pre, N, C = cfg.n_pre_poses, cfg.n_poses, cfg.pose_dim
    s = SamplingConfig.build(sampling, **overrides)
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
    if words is not None:
        words = torch.as_tensor(words)
        if words.ndim != 1 or words.shape[0] < T:
            raise ValueError(f"words must be one token per frame, (T >= {T},), got {tuple(words.shape)}")
        words = torch.nn.functional.pad(words, (0, total - T))
    spk = None if speaker is None else torch.tensor([int(speaker)], device=device)
    g = generator if generator is not None else s.generator(device)
    out = torch.zeros(total, C)
    fade = torch.linspace(0, 1, n_pre + 2)[1:-1, None]  # (4, 1): weights of the new window
    seed = seed.to(device)
    for w in range(n_win):
        f0 = w * LONG_STRIDE                             # the window's first frame
        a0 = int(round(f0 * SR / FPS))
        batch = {"poses": seed[None], "audio": torch.from_numpy(a[a0:a0 + AUDIO_LEN])[None].to(device),
                 "words": None if words is None else words[None, f0:f0 + N].to(device), "speaker": spk}
        x = model.sample(batch=batch, sampling=s, generator=g)[0].cpu()  # (N, C)
        if w == 0:
            out[:N] = x
        else:
            out[f0:f0 + n_pre] = (1 - fade) * out[f0:f0 + n_pre] + fade * x[:n_pre]  # cross-fade the overlap
            out[f0 + n_pre:f0 + N] = x[n_pre:]
        seed = x[-n_pre:].to(device)  # the last 4 generated frames seed the next window
    return out[:T]
