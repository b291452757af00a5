"""The work behind the sampling explorer (notebook 07): one clip generated, measured and drawn.

Plain functions, tested in pytest, that the widget of :mod:`diffgesture_lite.explorer` calls:

* :func:`generate_clip` ``(model, audio, seed_poses, sampling) -> dict(poses, dirs, seconds)``;
* :func:`clip_metrics` gives one clip's BC (onsets from librosa, normalised by the training
  split's mean angle change, :func:`~diffgesture_lite.metrics.train_mean_change`) and jitter;
* :func:`noise_correlation` / :func:`noise_correlation_figure`: predicted and measured
  correlation of z_i(t) and z_j(t) over t (Property 1 of supplementary Section A.2);
* :func:`render_clip` draws generated beside ground truth (an animation or a still figure).

Two jobs share this module, generating/measuring and drawing, because they are the two halves of
what the explorer shows for one clip and each is a few short functions; audio uploads are
decoded in :mod:`diffgesture_lite.upload`.
"""

from __future__ import annotations

import math
import time

import numpy as np
import torch

from .clip import AUDIO_LEN, FPS, SR
from .data import train_mean_dir
from .sampling import SamplingConfig
from .skeleton import Skeleton, dirs_to_joints, get_skeleton, normalize_dirs
from .stabilizer import NoiseStrategy, Smooth
from .upload import fit_clip

__all__ = ["model_mean_dir", "generate_clip", "clip_metrics", "noise_correlation", "noise_correlation_figure",
           "render_clip", "animation_html"]


# ----------------------------------------------------------------------------------------------
# generation and metrics
# ----------------------------------------------------------------------------------------------


def model_mean_dir(model) -> torch.Tensor:
    """The mean direction vector (pose_dim,) the model's poses are centred on.

    A loaded checkpoint carries it (``model.mean_dir``); a fresh model uses the training split's.
    """
    m = getattr(model, "mean_dir", None)
    return torch.as_tensor(m, dtype=torch.float32) if m is not None else train_mean_dir(model.cfg.skeleton)


def _seed_block(model, seed_poses) -> torch.Tensor:
    n_pre, C = model.cfg.n_pre_poses, model.cfg.pose_dim
    if seed_poses is None:
        return torch.zeros(n_pre, C)                      # the mean pose, in model space
    s = torch.as_tensor(seed_poses, dtype=torch.float32)
    if s.shape == (C,):
        s = s.expand(n_pre, C)
    if s.shape != (n_pre, C):
        raise ValueError(f"seed_poses must have shape ({n_pre}, {C}) or ({C},), got {tuple(s.shape)}")
    return s


def generate_clip(model, audio, seed_poses=None, sampling: SamplingConfig | None = None, words=None,
                  speaker=None, **overrides) -> dict:
    """Gestures for one waveform: ``dict(poses, dirs, seconds)``.

    ``audio`` (S,) at 16 kHz: at most 36,267 samples give one 34-frame clip (zero-padded),
    longer audio goes through :func:`~diffgesture_lite.longseq.generate_long` (T = S / 16000 * 15
    frames), its windows in the command line's mode for the sampler
    (:func:`~diffgesture_lite.longseq.generate_windows`: denoised together with DDPM, about 2.8x
    faster on a CPU than one window after another with seams no worse; one after another with DDIM,
    whose seams the parallel mode makes worse). ``seed_poses`` (4, C) in model space seed the clip (default: the mean pose).
    ``sampling`` (a :class:`SamplingConfig`) and its fields as keywords choose the sampler, as for
    :meth:`DiffGesture.sample`; the same ``seed`` gives the same clip. ``poses`` (T, C) are
    model-space (mean-subtracted) outputs, ``dirs`` (T, C) unit direction vectors, ``seconds`` the
    wall time of sampling. ``words`` (T,) and ``speaker`` are needed only by models with text /
    speaker context.
    """
    from .longseq import generate_long, generate_windows

    s = model.resolve_sampling(sampling, **overrides)
    a = audio.detach().cpu().numpy() if isinstance(audio, torch.Tensor) else np.asarray(audio)
    if a.ndim != 1 or a.size == 0 or not np.issubdtype(a.dtype, np.floating) or not np.isfinite(a).all():
        raise ValueError(f"audio must be a non-empty, finite 1-D float waveform, got shape {a.shape}, "
                         f"dtype {a.dtype}")
    a = a.astype(np.float32)
    cfg = model.cfg
    seed_block = _seed_block(model, seed_poses)
    device = model.null_context.device
    g = s.generator(device)
    t = time.perf_counter()
    if len(a) <= AUDIO_LEN:
        batch = {"poses": seed_block[None].to(device),                                # (1, 4, C)
                 "audio": torch.from_numpy(fit_clip(a))[None].to(device),              # (1, 36267)
                 "words": None if words is None else torch.as_tensor(words)[None, : cfg.n_poses].to(device),
                 "speaker": None if speaker is None else torch.as_tensor(speaker).reshape(1).to(device)}
        poses = model.sample(batch=batch, sampling=s, generator=g)[0].cpu()                 # (N, C)
    else:
        poses = generate_long(model, a, seed_pose=seed_block, words=words,
                              speaker=None if speaker is None else int(speaker), generator=g,
                              sampling=s, windows=generate_windows(s.sampler))         # (T, C)
    seconds = time.perf_counter() - t
    dirs = normalize_dirs(poses + model_mean_dir(model), cfg.skeleton)           # (T, C) unit
    return {"poses": poses.numpy(), "dirs": dirs.numpy(), "seconds": seconds}


def clip_metrics(dirs, mean_change, audio=None, onsets=None, skeleton: str | Skeleton = "ted_gesture") -> dict:
    """BC and jitter of one clip. dirs: (T, C) unit direction vectors.

    Give the clip's ``audio`` (S,) to detect onsets with librosa, or its ``onsets`` (s) directly.
    ``bc`` is NaN (``bc_defined`` False) when the clip has no motion beat or no audio beat.
    """
    from .metrics import audio_beats, beat_consistency, jitter, motion_beats

    d = np.asarray(dirs, dtype=np.float64)
    if d.ndim != 2:
        raise ValueError(f"dirs must be one clip (T, pose_dim), got shape {d.shape}")
    if (audio is None) == (onsets is None):
        raise ValueError("give exactly one of audio (S,) or onsets (seconds)")
    on = audio_beats(audio)[0] if audio is not None else np.asarray(onsets, dtype=np.float64).reshape(-1)
    mb = motion_beats(d[None], mean_change, skeleton)[0]
    defined = len(mb) > 0 and len(on) > 0
    bc = beat_consistency(d[None], mean_change, onsets=[on], skeleton=skeleton) if defined else float("nan")
    jit = jitter(d, skeleton)
    return {"bc": bc, "bc_defined": defined, "n_audio_beats": len(on), "n_motion_beats": len(mb),
            "motion_beats": mb, "onsets": on, "acceleration": jit["acceleration"], "jerk": jit["jerk"]}


# ----------------------------------------------------------------------------------------------
# noise correlation
# ----------------------------------------------------------------------------------------------


def noise_correlation(strategy: NoiseStrategy, n_samples: int = 2000, n_channels: int = 27, t=None,
                      generator: torch.Generator | None = None) -> dict:
    """Predicted and measured correlation between two frames' noise z_i(t), z_j(t), over t.

    ``predicted`` (T+1,) is ``strategy.correlation()`` = sigma_a1(t)^2 for t = 0..T (Property 1).
    ``empirical`` is the Pearson correlation of frames 0 and 1 of ``n_samples`` drawn clips x
    ``n_channels`` at the steps ``t_empirical`` (default: 21 steps over 0..T plus 21 over 0..2 t0,
    where the schedules change); ``se`` is its standard error (1 - rho^2) / sqrt(n). Two frames
    suffice: every pair of frames correlates alike by construction. ``n_samples=0`` skips it.
    """
    T = strategy.num_steps
    out = {"t": np.arange(T + 1), "predicted": strategy.correlation()}
    if n_samples == 0:
        return out | {"t_empirical": np.zeros(0, np.int64), "empirical": np.zeros(0), "se": np.zeros(0)}
    if n_samples < 10:
        raise ValueError(f"n_samples must be 0 or >= 10, got {n_samples}")
    if t is None:
        t0 = getattr(strategy, "t0", T)
        t = np.concatenate([np.linspace(0, T, 21), np.linspace(0, min(T, 2 * max(t0, 1)), 21)])
    ts = np.unique(np.asarray(t).round().astype(np.int64))
    emp, se = [], []
    for s in ts:
        z = strategy.sample((n_samples, 2, n_channels), int(s), generator=generator).double()  # (n, 2, C)
        a, b = z[:, 0].reshape(-1).numpy(), z[:, 1].reshape(-1).numpy()
        emp.append(float(np.corrcoef(a, b)[0, 1]))
        rho = strategy.correlation()[s]
        se.append((1 - rho ** 2) / math.sqrt(a.size) + 1e-12)
    return out | {"t_empirical": ts, "empirical": np.array(emp), "se": np.array(se)}


def noise_correlation_figure(strategy: NoiseStrategy, corr: dict | None = None, used_t=None, ax=None):
    """sigma_a1(t)^2 over t (log axis, t = 1..T) for ``strategy``, with the measured correlation.

    ``corr`` from :func:`noise_correlation` adds its empirical points (+-2 se); ``used_t`` (the
    sampler's :func:`noise_steps`) marks the steps where noise is actually drawn. Returns the figure.
    """
    import matplotlib.pyplot as plt

    corr = noise_correlation(strategy, n_samples=0) if corr is None else corr
    if ax is None:
        fig, ax = plt.subplots(figsize=(6.0, 2.8))
    else:
        fig = ax.figure
    t, pred = corr["t"][1:], corr["predicted"][1:]
    ax.plot(t, pred, color="tab:blue", lw=2, label=r"predicted $\sigma_{a1}(t)^2$")
    te = corr["t_empirical"]
    keep = te >= 1
    if keep.any():
        ax.errorbar(te[keep], corr["empirical"][keep], yerr=2 * corr["se"][keep], fmt="o", ms=3.5,
                    color="tab:orange", label="measured (frames 0, 1)")
    t0 = getattr(strategy, "t0", None)
    if t0 is not None and t0 >= 1:
        ax.axvline(t0, color="0.5", ls="--", lw=1)
        ax.text(t0, 0.5, f" t0={t0}", color="0.35", fontsize=8, va="center")
    if used_t is not None and len(used_t):
        ax.plot(used_t, np.full(len(used_t), -0.08), "|", color="k", ms=6,
                label=f"noise drawn ({len(used_t)} steps)")
    ax.set_xscale("log")
    ax.set_xlim(1, strategy.num_steps)
    ax.set_ylim(-0.15, 1.08)
    ax.set_xlabel("diffusion step t")
    ax.set_ylabel("corr(z_i(t), z_j(t))")
    params = "" if t0 is None else f", t0={t0}"
    if isinstance(strategy, Smooth):
        params = f", {strategy.ramp_name}{params}"
    ax.set_title(f"noise correlation across frames: {strategy.name}{params} (T={strategy.num_steps})",
                 fontsize=9)
    ax.legend(fontsize=7, loc="center right")
    fig.tight_layout()
    return fig


# ----------------------------------------------------------------------------------------------
# rendering
# ----------------------------------------------------------------------------------------------


def render_clip(dirs, skeleton: str | Skeleton = "ted_gesture", truth=None, audio=None, onsets=None,
                kind: str = "animation", mean_change=None, titles=None, n_frames: int = 6):
    """Generated gestures beside the ground truth. dirs, truth: (T, C) unit directions.

    ``kind="animation"``: a FuncAnimation (waveform and onsets under the skeletons, show it with
    :func:`animation_html`). ``kind="still"``: a figure with ``n_frames`` frames of each sequence
    and a timeline: the normalised mean angle change BC looks at (with ``mean_change``; its
    motion beats as dots) or else the waveform, with the audio onsets as vertical lines.
    """
    import matplotlib.pyplot as plt

    from .metrics import angle_change, motion_beats
    from .skeleton import animate, draw_pose

    sk = get_skeleton(skeleton)
    seqs = [np.asarray(dirs)] + ([np.asarray(truth)] if truth is not None else [])
    titles = titles or ["generated", "ground truth"][: len(seqs)]
    joints = [dirs_to_joints(s, sk) for s in seqs]                     # (T, J, 3) each
    if kind == "animation":
        return animate(joints, sk, titles=titles, audio=audio, onsets=onsets)
    if kind != "still":
        raise ValueError(f"kind must be 'animation' or 'still', got {kind!r}")
    T = min(len(j) for j in joints)
    frames = np.linspace(0, T - 1, n_frames).round().astype(int)
    fig = plt.figure(figsize=(1.5 * n_frames, 1.6 * len(seqs) + 1.6))
    grid = fig.add_gridspec(len(seqs) + 1, n_frames, height_ratios=[1.6] * len(seqs) + [1.4])
    colors = ["tab:red", "tab:blue"]
    for r, (j, name) in enumerate(zip(joints, titles)):
        for k, f in enumerate(frames):
            ax = fig.add_subplot(grid[r, k])
            draw_pose(j[f], sk, ax=ax, title=f"{name}\nframe {f}" if k == 0 else f"frame {f}")
    ax = fig.add_subplot(grid[len(seqs), :])
    if mean_change is not None:
        peaks = []
        for s, name, col in zip(seqs, titles, colors):
            c = (angle_change(s, sk) / np.asarray(mean_change)).mean(-1)   # (T-1,): change into frame t
            ax.plot(np.arange(1, len(s)) / FPS, c, color=col, lw=1.2, label=name)
            mb = motion_beats(s[None], mean_change, sk)[0]
            ax.plot(mb, c[np.round(mb * FPS).astype(int) - 1], "o", color=col, ms=4)
            peaks.append(c.max())
        if len(peaks) == 2 and min(peaks) > 0 and max(peaks) / min(peaks) > 10:
            ax.set_yscale("log")                                        # scales far apart: show both
        ax.set_ylabel("norm. angle change", fontsize=8)
        ax.legend(fontsize=7, loc="upper right")
    elif audio is not None:
        a = np.asarray(audio)
        ax.plot(np.arange(len(a)) / SR, a, lw=0.4, color="0.4")
        ax.set_yticks([])
    for o in (onsets if onsets is not None else []):
        ax.axvline(o, color="tab:orange", lw=0.9)
    ax.set_xlim(0, T / FPS)
    ax.set_xlabel("time (s)   (orange: audio onsets; dots: motion beats)", fontsize=8)
    fig.tight_layout()
    return fig


def animation_html(anim, dpi: int = 72) -> str:
    """A FuncAnimation as self-contained HTML/JS (``to_jshtml``), at a modest resolution."""
    import matplotlib

    with matplotlib.rc_context({"savefig.dpi": dpi}):
        return anim.to_jshtml()
