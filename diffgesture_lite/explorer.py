"""The sampling explorer (notebook 07): an ipywidgets UI over a trained DiffGesture.

Each control is one argument of the sampler of supplementary Section A.1: the noise strategy
z(t) of the Diffusion Gesture Stabilizer (``naive``, ``constant``, ``thresholding``, ``smooth``
with its schedule) and its ``t0``, the classifier-free guidance scale s (Section B), the sampler
(the paper's DDPM over all T steps, or DDIM with ``steps`` steps and ``eta``), the seed, and the
audio: a window of the synthetic test split (with its ground-truth gestures) or an uploaded
audio file. The UI shows the generated skeleton beside the ground truth, an audio player, the
frame-to-frame noise correlation sigma_a1(t)^2 over t (with the measured correlation of sampled
noise), and the clip's BC and jitter.

The work behind each control is a plain function, tested in pytest; the widget only wires them:

* :func:`check_sampling` validates a setting and returns its :class:`NoiseStrategy`;
* :func:`generate_clip` ``(model, audio, seed_poses, ...) -> dict(poses, dirs, seconds)``;
* :func:`clip_metrics` gives one clip's BC (onsets from librosa, normalised by the training
  split's mean angle change, :func:`train_mean_change`) and jitter;
* :func:`noise_correlation` / :func:`noise_correlation_figure`: predicted and measured
  correlation of z_i(t) and z_j(t) over t;
* :func:`render_clip` draws generated beside ground truth (an animation or a still figure);
* :func:`decode_upload` turns uploaded bytes into a 16 kHz waveform, :func:`fit_clip` cuts or
  pads it to one 36,267-sample clip (longer audio goes through ``longseq.generate_long``);
* :class:`Explorer` holds the model, the test split and the cached mean angle change;
  :func:`build_explorer` returns the widget (``widget.explorer`` is the Explorer).

ipywidgets' ``interactive`` catches every exception its callback raises and only shows it in
the output area, so a broken callback would pass a test silently. :meth:`Explorer.callback`
therefore records the exception in ``explorer.last_error`` before re-raising it, and
:meth:`Explorer.check` (called by :meth:`Explorer.set_controls`) raises it again.
"""

from __future__ import annotations

import contextlib
import html
import math
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from .data import AUDIO_LEN, FPS, SR, SyntheticCoSpeech, train_mean_dir
from .metrics import train_mean_change  # re-exported: the explorer's BC normaliser
from .model import SAMPLERS
from .skeleton import Skeleton, dirs_to_joints, get_skeleton, normalize_dirs
from .stabilizer import SCHEDULES, STRATEGIES, NoiseStrategy, Smooth, make_strategy

__all__ = ["DEFAULT_SETTINGS", "check_sampling", "noise_steps", "model_mean_dir", "train_mean_change",
           "generate_clip", "clip_metrics", "noise_correlation", "noise_correlation_figure",
           "render_clip", "animation_html", "fit_clip", "decode_upload", "Explorer", "build_explorer"]

# What the UI starts with. DDIM with eta = 1 draws fresh noise z(t) at every step (through the
# chosen strategy); with eta = 0 DDIM is deterministic and the noise strategy has no effect.
DEFAULT_SETTINGS = dict(strategy="smooth", schedule="quadratic", t0=25, guidance=None, sampler="ddim",
                        steps=50, eta=1.0, seed=0, source="test", window=0, long_audio=False,
                        animate=True, empirical=True)
SOURCES = ("test", "upload")
UPLOAD_MAX_SECONDS = 30.0


# ----------------------------------------------------------------------------------------------
# validation
# ----------------------------------------------------------------------------------------------


def _is_int(x) -> bool:
    return isinstance(x, (int, np.integer)) and not isinstance(x, bool)


def check_sampling(model, strategy: str | NoiseStrategy = "smooth", t0: int = 25, schedule: str = "quadratic",
                   guidance: float | None = None, sampler: str = "ddim", steps: int = 50,
                   eta: float = 1.0) -> NoiseStrategy:
    """Validate one sampler setting for ``model``; returns the noise strategy it selects.

    Raises a ValueError that names the bad value: unknown strategy / schedule / sampler, t0
    outside 0..T (T = the model's diffusion steps), a negative or non-finite guidance scale, DDIM
    steps outside 1..T, a negative eta.
    """
    T = model.schedule.num_steps
    if isinstance(strategy, NoiseStrategy):
        return make_strategy(strategy, num_steps=T)
    if strategy not in STRATEGIES:
        raise ValueError(f"unknown noise strategy {strategy!r}; expected one of {STRATEGIES}")
    if schedule not in SCHEDULES:
        raise ValueError(f"unknown smooth-sampling schedule {schedule!r}; expected one of {sorted(SCHEDULES)}")
    if not _is_int(t0) or not 0 <= t0 <= T:
        raise ValueError(f"t0 must be an integer in 0..{T} (the model's diffusion steps T), got {t0!r}")
    if strategy == "smooth" and schedule != "step" and t0 < 1:
        raise ValueError(f"smooth sampling with the {schedule} schedule needs t0 >= 1, got {t0}")
    if guidance is not None and (not isinstance(guidance, (int, float, np.number)) or not math.isfinite(guidance)
                                 or guidance < 0):
        raise ValueError(f"guidance scale must be a finite number >= 0, got {guidance!r}")
    if sampler not in SAMPLERS:
        raise ValueError(f"unknown sampler {sampler!r}; expected one of {SAMPLERS}")
    if sampler == "ddim":
        if not _is_int(steps) or not 1 <= steps <= T:
            raise ValueError(f"DDIM steps must be an integer in 1..{T} (the model's T), got {steps!r}")
        if not isinstance(eta, (int, float, np.number)) or not math.isfinite(eta) or eta < 0:
            raise ValueError(f"DDIM eta must be a finite number >= 0, got {eta!r}")
    return make_strategy(strategy, t0=int(t0), schedule=schedule, num_steps=T)


def noise_steps(num_steps: int, sampler: str = "ddpm", steps: int = 50, eta: float = 1.0) -> np.ndarray:
    """The timesteps t at which the sampler draws noise z(t) from the strategy (descending).

    DDPM: t = T..2 (sigma_1 = 0, so z is unused at t = 1). DDIM: its timesteps but the last,
    and none at all when eta = 0 (deterministic DDIM ignores the noise strategy).
    """
    from .diffusion import ddim_timesteps

    if sampler == "ddpm":
        return np.arange(num_steps, 1, -1)
    if sampler != "ddim":
        raise ValueError(f"unknown sampler {sampler!r}; expected one of {SAMPLERS}")
    if eta == 0:
        return np.zeros(0, dtype=np.int64)
    return np.asarray(ddim_timesteps(num_steps, steps)[:-1], dtype=np.int64)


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


def generate_clip(model, audio, seed_poses=None, strategy: str | NoiseStrategy = "smooth", t0: int = 25,
                  schedule: str = "quadratic", guidance: float | None = None, sampler: str = "ddim",
                  steps: int = 50, seed: int = 0, eta: float = 1.0, words=None, speaker=None) -> dict:
    """Gestures for one waveform: ``dict(poses, dirs, seconds)``.

    ``audio`` (S,) at 16 kHz: at most 36,267 samples give one 34-frame clip (zero-padded),
    longer audio goes through :func:`~diffgesture_lite.longseq.generate_long` (T = S / 16000 * 15
    frames). ``seed_poses`` (4, C) in model space seed the clip (default: the mean pose).
    ``poses`` (T, C) are model-space (mean-subtracted) outputs, ``dirs`` (T, C) unit direction
    vectors, ``seconds`` the wall time of sampling. The same ``seed`` gives the same clip.
    ``words`` (T,) and ``speaker`` are needed only by models with text / speaker context.
    """
    from .longseq import generate_long

    strat = check_sampling(model, strategy, t0, schedule, guidance, sampler, steps, eta)
    if not _is_int(seed) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    a = audio.detach().cpu().numpy() if isinstance(audio, torch.Tensor) else np.asarray(audio)
    if a.ndim != 1 or a.size == 0 or not np.issubdtype(a.dtype, np.floating) or not np.isfinite(a).all():
        raise ValueError(f"audio must be a non-empty, finite 1-D float waveform, got shape {a.shape}, "
                         f"dtype {a.dtype}")
    a = a.astype(np.float32)
    cfg = model.cfg
    kw = dict(noise=strat, guidance=guidance, sampler=sampler, steps=steps, eta=float(eta))
    seed_block = _seed_block(model, seed_poses)
    g = torch.Generator().manual_seed(int(seed))
    device = model.null_context.device
    t = time.perf_counter()
    if len(a) <= AUDIO_LEN:
        clip = torch.from_numpy(fit_clip(a))[None].to(device)                    # (1, 36267)
        w = s = None
        if cfg.use_text:
            if words is None:
                raise ValueError("this model uses text context: give words (34,)")
            w = torch.as_tensor(words)[None, : cfg.n_poses].to(device)
        if cfg.use_speaker:
            if speaker is None:
                raise ValueError("this model uses speaker context: give speaker")
            s = torch.as_tensor(speaker).reshape(1).to(device)
        poses = model.sample(seed_block[None].to(device), audio=clip if cfg.use_audio else None,
                             words=w, speaker=s, generator=g, **kw)[0].cpu()     # (N, C)
    else:
        poses = generate_long(model, a, seed_pose=seed_block, words=words,
                              speaker=None if speaker is None else int(speaker), generator=g, **kw)  # (T, C)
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
        params = f", {strategy.schedule_name}{params}"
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


# ----------------------------------------------------------------------------------------------
# uploads
# ----------------------------------------------------------------------------------------------


def fit_clip(audio, length: int = AUDIO_LEN) -> np.ndarray:
    """Cut a waveform to its first ``length`` samples, or zero-pad it to ``length``: (length,)."""
    a = np.asarray(audio, dtype=np.float32).reshape(-1)
    if a.size == 0:
        raise ValueError("audio is empty")
    return a[:length] if len(a) >= length else np.pad(a, (0, length - len(a)))


def _upload_entry(data) -> tuple[bytes, str]:
    """(bytes, file name) of bytes / memoryview / one FileUpload entry / FileUpload.value."""
    if isinstance(data, (list, tuple)):
        if len(data) != 1:
            raise ValueError(f"upload one audio file at a time, got {len(data)}")
        data = data[0]
    name = "upload.wav"
    if isinstance(data, dict):
        if "content" not in data:
            raise ValueError("an upload entry must have a 'content' field (ipywidgets FileUpload value)")
        name = str(data.get("name") or name)
        data = data["content"]
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise ValueError(f"upload must be bytes or an ipywidgets FileUpload value, got {type(data).__name__}")
    return bytes(data), name


def decode_upload(data, max_seconds: float | None = UPLOAD_MAX_SECONDS) -> np.ndarray:
    """Uploaded audio bytes -> a mono 16 kHz float32 waveform (S,), cut to ``max_seconds``.

    ``data``: bytes, a memoryview, one ipywidgets ``FileUpload`` entry (a dict with ``content``
    and ``name``) or the widget's whole ``value``. The bytes go through a temporary file (its
    suffix from the file name) to :func:`~diffgesture_lite.longseq.load_audio`. Anything librosa
    cannot read, empty and silent uploads raise a ValueError.
    """
    import warnings

    from .longseq import load_audio

    raw, name = _upload_entry(data)
    if not raw:
        raise ValueError(f"upload {name!r} is empty")
    suffix = Path(name).suffix.lower() or ".wav"
    fd, path = tempfile.mkstemp(suffix=suffix, prefix="diffgesture_upload_")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(raw)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")         # librosa warns before falling back to audioread
            try:
                audio = load_audio(path)
            except ValueError as e:
                cause = e.__cause__ or e
                why = str(cause).replace(path, name) or "no decoder for this format"
                raise ValueError(f"upload {name!r} is not audio that can be decoded ({type(cause).__name__}: "
                                 f"{why}); WAV, FLAC and OGG files always work") from e
    finally:
        os.unlink(path)
    if max_seconds is not None:
        audio = audio[: int(max_seconds * SR)]
    return audio


# ----------------------------------------------------------------------------------------------
# the explorer
# ----------------------------------------------------------------------------------------------


class Explorer:
    """The state behind the widget: the model, the test split, BC's cached normaliser, the upload.

    ``compute(**settings)`` is the pure work of one update (no state changes), ``update(**changes)``
    runs it and keeps the result, ``callback(**settings)`` is what ``interactive`` calls (records
    any exception in ``last_error``, then re-raises it), ``check()`` raises a recorded error,
    ``build()`` makes the widget and ``set_controls(**values)`` drives it programmatically.
    Settings: see :data:`DEFAULT_SETTINGS`.
    """

    def __init__(self, model=None, test_split: SyntheticCoSpeech | None = None, mean_change=None,
                 n_noise_samples: int = 2000, **settings):
        from .checkpoint import load_model

        self.model = load_model() if model is None else model
        self.model.eval()
        sk = self.model.cfg.skeleton
        self.skeleton = get_skeleton(sk)
        self.test = SyntheticCoSpeech("test", sk, mean_dir=model_mean_dir(self.model)) if test_split is None \
            else test_split
        if self.test.skeleton.name != self.skeleton.name:
            raise ValueError(f"test split skeleton {self.test.skeleton.name} != model's {self.skeleton.name}")
        self.mean_change = train_mean_change(sk) if mean_change is None else np.asarray(mean_change)
        self.n_noise_samples = int(n_noise_samples)
        T = self.model.schedule.num_steps
        self.settings = dict(DEFAULT_SETTINGS, guidance=float(self.model.cfg.guidance), t0=min(25, T),
                             steps=min(50, T))
        self._check_keys(settings)
        self.settings.update(settings)
        self.upload_audio: np.ndarray | None = None
        self.upload_name: str | None = None
        self.result: dict | None = None
        self.last_error: BaseException | None = None
        self.controls: dict = {}
        self.widget = None
        self.interactive = None
        self.upload_widget = None
        self._hold = False

    # -------------------------------------------------------------------------- pure work

    @staticmethod
    def _check_keys(settings: dict) -> None:
        unknown = sorted(set(settings) - set(DEFAULT_SETTINGS))
        if unknown:
            raise ValueError(f"unknown explorer setting(s) {unknown}; expected {sorted(DEFAULT_SETTINGS)}")

    def validate(self, **settings) -> dict:
        """The full settings (current ones updated with ``settings``), checked; returns them."""
        self._check_keys(settings)
        s = self.settings | settings
        check_sampling(self.model, s["strategy"], s["t0"], s["schedule"], s["guidance"], s["sampler"],
                       s["steps"], s["eta"])
        if not _is_int(s["seed"]) or s["seed"] < 0:
            raise ValueError(f"seed must be an integer >= 0, got {s['seed']!r}")
        if s["source"] not in SOURCES:
            raise ValueError(f"audio source must be one of {SOURCES}, got {s['source']!r}")
        if not _is_int(s["window"]) or not 0 <= s["window"] < len(self.test):
            raise ValueError(f"test window must be an integer in 0..{len(self.test) - 1}, got {s['window']!r}")
        return s

    def audio_for(self, settings: dict) -> dict:
        """The audio (S,), seed poses, words/speaker and ground truth the settings select."""
        if settings["source"] == "test":
            i = int(settings["window"])
            item = self.test[i]
            return {"audio": item["audio"].numpy(), "seed_poses": item["poses"][: self.model.cfg.n_pre_poses],
                    "truth": self.test.dirs(item["poses"]).numpy(), "words": item["words"],
                    "speaker": item["speaker"], "label": f"test window {i} (talk {int(item['talk'])}, "
                                                         f"frame {int(item['start'])})"}
        if self.upload_audio is None:
            raise ValueError("no audio uploaded yet: use the upload button or Explorer.load_upload(bytes)")
        a = self.upload_audio if settings["long_audio"] else fit_clip(self.upload_audio)
        return {"audio": a, "seed_poses": None, "truth": None, "words": None, "speaker": None,
                "label": f"upload {self.upload_name!r} ({len(a) / SR:.2f} s)"}

    def compute(self, **settings) -> dict:
        """Generate and measure one clip for the settings; returns everything the UI shows."""
        s = self.validate(**settings)
        src = self.audio_for(s)
        strategy = check_sampling(self.model, s["strategy"], s["t0"], s["schedule"], s["guidance"],
                                  s["sampler"], s["steps"], s["eta"])
        gen = generate_clip(self.model, src["audio"], src["seed_poses"], strategy=strategy,
                            guidance=s["guidance"], sampler=s["sampler"], steps=s["steps"], seed=s["seed"],
                            eta=s["eta"], words=src["words"], speaker=src["speaker"])
        n = len(gen["dirs"])
        audio = np.asarray(src["audio"])[: int(math.ceil(n / FPS * SR))]        # the audio the clip covers
        from .metrics import audio_beats

        onsets = audio_beats(audio)[0] if np.abs(audio).max() > 0 else np.zeros(0)
        metrics = {"generated": clip_metrics(gen["dirs"], self.mean_change, onsets=onsets, skeleton=self.skeleton)}
        if src["truth"] is not None:
            metrics["ground_truth"] = clip_metrics(src["truth"][:n], self.mean_change, onsets=onsets,
                                                   skeleton=self.skeleton)
        g = torch.Generator().manual_seed(int(s["seed"]))
        corr = noise_correlation(strategy, n_samples=self.n_noise_samples if s["empirical"] else 0,
                                 n_channels=self.model.cfg.pose_dim, generator=g)
        return dict(gen, settings=s, strategy=strategy, audio=audio, onsets=onsets, truth=src["truth"],
                    label=src["label"], metrics=metrics, correlation=corr,
                    noise_steps=noise_steps(self.model.schedule.num_steps, s["sampler"], s["steps"], s["eta"]))

    def update(self, **changes) -> dict:
        """Programmatic update without the widget: compute with the changed settings, keep them."""
        result = self.compute(**changes)
        self.settings, self.result = result["settings"], result
        return result

    def load_upload(self, data, name: str | None = None) -> np.ndarray:
        """Decode uploaded bytes (or a FileUpload value) and keep them as the 'upload' source."""
        audio = decode_upload(data)
        if name is None:
            try:
                name = _upload_entry(data)[1]
            except ValueError:
                name = "upload"
        self.upload_audio, self.upload_name = audio, name
        return audio

    # -------------------------------------------------------------------------- display

    def summary_html(self, result: dict) -> str:
        """A small HTML table: settings, noise steps, BC / jitter of generated and ground truth."""
        s, m = result["settings"], result["metrics"]
        used = result["noise_steps"]
        corr = result["strategy"].correlation()
        n_corr = int((corr[used] > 0).sum()) if len(used) else 0
        sampler = "DDPM (all T steps)" if s["sampler"] == "ddpm" else f"DDIM {s['steps']} steps, eta {s['eta']:g}"
        rows = "".join(
            f"<tr><td>{html.escape(k)}</td><td>{v['bc']:.3f}</td><td>{v['n_motion_beats']}</td>"
            f"<td>{v['acceleration']:.2f}</td><td>{v['jerk']:.1f}</td></tr>" for k, v in m.items())
        note = ""
        if s["sampler"] == "ddim" and s["eta"] == 0:
            note = "<br><i>eta = 0: deterministic DDIM draws no noise, so the strategy has no effect.</i>"
        return (f"<b>{html.escape(result['label'])}</b>: {html.escape(repr(result['strategy']))}"
                f", guidance {float(s['guidance']):g}, {sampler}, seed {s['seed']}; "
                f"sampled in {result['seconds']:.2f} s. Noise drawn at {len(used)} steps, "
                f"{n_corr} of them with correlated frames (sigma_a1 > 0).{note}"
                f"<table><tr><th></th><th>BC</th><th>motion beats</th><th>acceleration</th><th>jerk</th></tr>"
                f"{rows}</table>BC over {len(result['onsets'])} audio onsets (librosa).")

    def show(self, result: dict) -> None:
        """Display one result (inside the interactive's output area)."""
        import matplotlib.pyplot as plt
        from IPython.display import HTML, Audio, display

        s = result["settings"]
        display(HTML(self.summary_html(result)))
        display(Audio(result["audio"], rate=SR))
        kw = dict(skeleton=self.skeleton, truth=result["truth"], audio=result["audio"], onsets=result["onsets"])
        if s["animate"]:
            display(HTML(animation_html(render_clip(result["dirs"], kind="animation", **kw))))
        else:
            fig = render_clip(result["dirs"], kind="still", mean_change=self.mean_change, **kw)
            display(fig)
            plt.close(fig)
        fig = noise_correlation_figure(result["strategy"], result["correlation"], used_t=result["noise_steps"])
        display(fig)
        plt.close(fig)

    # -------------------------------------------------------------------------- widget

    def callback(self, **settings):
        """What ``interactive`` calls on every control change: update, then show.

        ``interactive`` swallows exceptions, so any exception is stored in ``last_error`` (and
        shown in the output) before it is re-raised; :meth:`check` raises it again.
        """
        if self._hold:
            return None
        self.result = None
        try:
            result = self.update(**settings)
            self.show(result)
        except Exception as e:
            self.last_error = e
            with contextlib.suppress(Exception):
                from IPython.display import HTML, display
                display(HTML(f"<b style='color:#b00020'>{type(e).__name__}: {html.escape(str(e))}</b>"))
            raise
        return None

    def check(self) -> None:
        """Raise the exception recorded by the last failing callback (and forget it)."""
        err, self.last_error = self.last_error, None
        if err is not None:
            raise err

    def make_controls(self) -> dict:
        """One widget per setting, named as the settings (the keyword arguments of the callback)."""
        import ipywidgets as W

        T = self.model.schedule.num_steps
        s = self.settings
        style = {"description_width": "80px"}
        lay = W.Layout(width="300px")
        slider = dict(continuous_update=False, style=style, layout=lay)
        c = {
            "strategy": W.Dropdown(options=list(STRATEGIES), value=s["strategy"], description="noise", style=style,
                                   layout=lay),
            "schedule": W.Dropdown(options=sorted(SCHEDULES), value=s["schedule"], description="schedule",
                                   style=style, layout=lay),
            "t0": W.IntSlider(value=s["t0"], min=0, max=T, description="t0", **slider),
            "guidance": W.FloatSlider(value=s["guidance"], min=0.0, max=3.0, step=0.05, description="guidance",
                                      **slider),
            "sampler": W.ToggleButtons(options=list(SAMPLERS), value=s["sampler"], description="sampler",
                                       style=style),
            "steps": W.IntSlider(value=s["steps"], min=1, max=T, description="DDIM steps", **slider),
            "eta": W.FloatSlider(value=s["eta"], min=0.0, max=1.0, step=0.1, description="DDIM eta", **slider),
            "seed": W.BoundedIntText(value=s["seed"], min=0, max=2 ** 31 - 1, description="seed", style=style,
                                     layout=lay),
            "source": W.ToggleButtons(options=[("test clip", "test"), ("upload", "upload")], value=s["source"],
                                      description="audio", style=style),
            "window": W.IntSlider(value=s["window"], min=0, max=len(self.test) - 1, description="test window",
                                  **slider),
            "long_audio": W.Checkbox(value=s["long_audio"], description="whole upload (long sequence)"),
            "animate": W.Checkbox(value=s["animate"], description="animate (slower)"),
            "empirical": W.Checkbox(value=s["empirical"], description="measure noise correlation"),
        }

        def enable(_=None):
            strat, ddim = c["strategy"].value, c["sampler"].value == "ddim"
            c["schedule"].disabled = strat != "smooth"
            c["t0"].disabled = strat in ("naive", "constant")
            c["steps"].disabled = c["eta"].disabled = not ddim
            c["window"].disabled = c["source"].value != "test"
            c["long_audio"].disabled = c["source"].value != "upload"

        for k in ("strategy", "sampler", "source"):
            c[k].observe(enable, names="value")
        enable()
        return c

    def _on_upload(self, change) -> None:
        value = change["new"]
        if not value:
            return
        try:
            self.load_upload(value)
        except Exception as e:
            self.last_error = e
            if self.interactive is not None:
                with self.interactive.out:
                    from IPython.display import HTML, display
                    display(HTML(f"<b style='color:#b00020'>upload: {html.escape(str(e))}</b>"))
            raise
        if self.controls["source"].value != "upload":
            self.controls["source"].value = "upload"      # triggers the interactive update
        else:
            self.interactive.update()

    def build(self):
        """The widget: upload button, controls, and the output area wired with ``interactive``."""
        import ipywidgets as W

        self.controls = self.make_controls()
        self.upload_widget = W.FileUpload(accept="audio/*,.wav,.flac,.ogg,.mp3", multiple=False,
                                          description="upload audio")
        self.upload_widget.observe(self._on_upload, names="value")
        self.interactive = W.interactive(self.callback, **self.controls)   # runs the callback once
        grid = W.GridBox(list(self.controls.values()),
                         layout=W.Layout(grid_template_columns="repeat(3, 320px)"))
        self.interactive.children = (self.upload_widget, grid, self.interactive.out)
        self.widget = self.interactive
        self.widget.explorer = self
        return self.widget

    @contextlib.contextmanager
    def _held(self):
        self._hold, was = True, self._hold
        try:
            yield
        finally:
            self._hold = was

    def set_controls(self, **values) -> dict:
        """Set widget values as a user would, then run the callback once; returns the result.

        The values are validated first (a slider would silently clamp an out-of-range value);
        an exception in the callback, swallowed by ``interactive``, is raised here.
        """
        if self.interactive is None:
            raise RuntimeError("build the widget first (build_explorer() or Explorer.build())")
        current = {k: w.value for k, w in self.controls.items()}
        self._check_keys(values)
        self.validate(**(current | values))
        with self._held():
            for k, v in values.items():
                self.controls[k].value = v
        self.interactive.update()
        self.check()
        return self.result


def build_explorer(model=None, explorer: Explorer | None = None, **kwargs):
    """The sampling explorer widget over ``model`` (default: the shipped tiny model).

    ``kwargs`` go to :class:`Explorer` (``test_split``, ``mean_change``, ``n_noise_samples`` and
    initial settings such as ``animate=False``). The returned widget's ``.explorer`` is the
    :class:`Explorer`; drive it with ``widget.explorer.set_controls(...)``.
    """
    ex = Explorer(model, **kwargs) if explorer is None else explorer
    return ex.build()
