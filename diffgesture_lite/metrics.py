"""The evaluation metrics of the paper: FGD, BC (beat consistency) and Diversity, plus jitter.

* **FGD** (Yoon et al. 2020): the Frechet distance between Gaussian fits of latent features of
  real and generated clips, ``|mu_r - mu_g|^2 + Tr(S_r + S_g - 2 (S_r S_g)^{1/2})``, the features
  coming from a pose auto-encoder trained on the training split (:class:`PoseAutoEncoder`).
* **BC**: motion beats are frames 2..32 where the mean normalised change of the angle between
  bone pairs has a local minimum that drops by at least the skeleton's threshold to a
  neighbour; audio beats are librosa onsets; ``BC = mean over audio beats a of
  exp(-min_m (a - m)^2 / (2 * 0.1^2))``, weighted by the number of audio beats, clips without
  motion beats skipped. The per-pair normalisation (TED's constants in the authors' code) is the
  mean angle change on *our* training split (:func:`mean_angle_change`).
* **Diversity**: mean L1 distance between the features of randomly paired generated clips.
* **Jitter** (for the stabilizer lesson): mean acceleration and jerk of joint positions.

And where a trained model's tremble comes from (notebooks 05 and 09), measured on held-out windows:

* :func:`error_by_t`: the training objective split by noise level. For each t the clean clip is
  noised with fixed draws, and we report the epsilon error ``|eps_hat - eps|^2`` and the x0 error
  ``|x0_hat - x0|^2`` (the model's diffusion space: standardised if the model standardises;
  mean over frames and channels), plus the x0 error of the estimate's *temporal differences*
  (velocity), which is what the eye reads as tremble.
* :func:`chain_snapshots`: x_t and the model's x0 estimate at chosen t of one DDPM chain
  (``skeleton.draw_filmstrip`` draws them).
* :func:`jitter_along_chain`: the jerk of x_t and of the x0 estimate along that chain. A clean
  estimate at large t that turns jerky as t falls would say the network adds the jitter at small
  t; an estimate that is jerky from the start and stays above the data's says the chain leaves
  the network's error unremoved.
* :func:`jitter_injected`: the final sample's jerk when the chain runs naive noise down to step
  t and noise-free (z = 0) below it: how much of the jitter the per-frame noise z of the last t
  steps injects.
"""

from __future__ import annotations

import functools
import json
from pathlib import Path

import numpy as np
import torch
from scipy import linalg
from torch import nn

from .clip import FPS, N_POSES, SR
from .diffusion import p_sample, q_sample
from .resources import DEFAULT_AE_PATH
from .sampling import SamplingConfig
from .skeleton import Skeleton, dirs_to_joints, get_skeleton, normalize_dirs
from .stabilizer import make_strategy

__all__ = ["PoseAutoEncoder", "train_pose_autoencoder", "save_feature_extractor", "load_feature_extractor",
           "DEFAULT_AE_PATH", "frechet_distance", "fgd", "angle_change", "mean_angle_change",
           "train_mean_change", "motion_beats", "audio_beats", "beat_consistency", "diversity", "jitter",
           "DEFAULT_TS", "error_by_t", "chain_snapshots", "jitter_along_chain", "jitter_injected"]

BC_SIGMA = 0.1


def _np(x) -> np.ndarray:
    return x.detach().cpu().double().numpy() if isinstance(x, torch.Tensor) else np.asarray(x, dtype=np.float64)


# ----------------------------------------------------------------------------------------------
# FGD
# ----------------------------------------------------------------------------------------------


class PoseAutoEncoder(nn.Module):
    """A small conv auto-encoder of 34-frame clips; its 32-D bottleneck gives FGD's features.

    Input: mean-subtracted direction vectors (B, 34, pose_dim). Encoder: three Conv1d + BN +
    LeakyReLU blocks (two halve time: 34 -> 17 -> 9), then Linear to ``latent``.
    """

    def __init__(self, pose_dim: int = 27, n_frames: int = N_POSES, latent: int = 32, width: int = 64):
        super().__init__()
        self.pose_dim, self.n_frames, self.latent, self.width = pose_dim, n_frames, latent, width

        def block(cin, cout, s):
            return nn.Sequential(nn.Conv1d(cin, cout, 3, stride=s, padding=1), nn.BatchNorm1d(cout), nn.LeakyReLU(0.2))

        self.enc = nn.Sequential(block(pose_dim, width, 1), block(width, width, 2), block(width, width, 2))
        self.t_lat = (((n_frames - 1) // 2 + 1) - 1) // 2 + 1  # 34 -> 17 -> 9
        self.to_z = nn.Linear(width * self.t_lat, latent)
        self.from_z = nn.Linear(latent, width * self.t_lat)
        self.dec = nn.Sequential(block(width, width, 1), block(width, width, 1), nn.Conv1d(width, pose_dim, 3, padding=1))

    def encode(self, poses: torch.Tensor) -> torch.Tensor:
        """(B, 34, C) -> (B, latent)."""
        if poses.ndim != 3 or poses.shape[1:] != (self.n_frames, self.pose_dim):
            raise ValueError(f"poses must be (B, {self.n_frames}, {self.pose_dim}), got {tuple(poses.shape)}")
        h = self.enc(poses.transpose(1, 2))          # (B, width, 9)
        return self.to_z(h.flatten(1))               # (B, latent)

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        h = self.from_z(z).view(-1, self.width, self.t_lat)
        h = nn.functional.interpolate(h, size=self.n_frames, mode="linear", align_corners=False)
        return self.dec(h).transpose(1, 2)           # (B, 34, C)

    def forward(self, poses):
        return self.decode(self.encode(poses))

    @torch.no_grad()
    def features(self, poses: torch.Tensor, batch_size: int = 512) -> torch.Tensor:
        """Latent features in eval mode, in batches: (B, 34, C) -> (B, latent)."""
        was = self.training
        self.eval()
        out = torch.cat([self.encode(poses[i:i + batch_size].float()) for i in range(0, len(poses), batch_size)])
        self.train(was)
        return out


def train_pose_autoencoder(train_poses: torch.Tensor, steps: int = 3000, batch_size: int = 64,
                           lr: float = 1e-3, seed: int = 0, progress: bool = False) -> tuple[PoseAutoEncoder, list]:
    """Fit the FGD feature extractor on (W, 34, C) training poses; returns (model, losses)."""
    from tqdm.auto import tqdm

    g = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    ae = PoseAutoEncoder(train_poses.shape[-1], train_poses.shape[1])
    opt = torch.optim.Adam(ae.parameters(), lr=lr)
    losses = []
    for _ in tqdm(range(steps), disable=not progress, desc="pose AE"):
        idx = torch.randint(len(train_poses), (batch_size,), generator=g)
        x = train_poses[idx]
        loss = nn.functional.mse_loss(ae(x), x)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    ae.eval()
    return ae, losses


def save_feature_extractor(ae: PoseAutoEncoder, path: str | Path, info: dict | None = None) -> Path:
    """Write ``path.safetensors`` + ``path.json``."""
    from safetensors.torch import save_file

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_file({k: v.contiguous() for k, v in ae.state_dict().items()}, str(path.with_suffix(".safetensors")))
    meta = dict(pose_dim=ae.pose_dim, n_frames=ae.n_frames, latent=ae.latent, width=ae.width, **(info or {}))
    path.with_suffix(".json").write_text(json.dumps(meta, indent=2))
    return path


def load_feature_extractor(path: str | Path | None = None) -> PoseAutoEncoder:
    """The FGD auto-encoder shipped as package data ``assets/pose_ae.*`` (or at ``path``)."""
    from safetensors.torch import load_file

    path = Path(path) if path is not None else DEFAULT_AE_PATH
    wfile, jfile = path.with_suffix(".safetensors"), path.with_suffix(".json")
    for f in (wfile, jfile):
        if not f.is_file():
            raise FileNotFoundError(f"FGD feature extractor file missing: {f} "
                                    "(make it with `python -m diffgesture_lite train-ae`)")
    meta = json.loads(jfile.read_text())
    ae = PoseAutoEncoder(meta["pose_dim"], meta["n_frames"], meta["latent"], meta["width"])
    ae.load_state_dict(load_file(str(wfile)))
    return ae.eval()


def frechet_distance(mu1, sigma1, mu2, sigma2, eps: float = 1e-6) -> float:
    """|mu1 - mu2|^2 + Tr(S1 + S2 - 2 sqrtm(S1 S2)), as FID implementations compute it.

    scipy's sqrtm may return a tiny imaginary residue (dropped if negligible) or fail on
    near-singular products (then eps * I is added to both covariances).
    """
    mu1, mu2, s1, s2 = _np(mu1), _np(mu2), np.atleast_2d(_np(sigma1)), np.atleast_2d(_np(sigma2))
    if mu1.shape != mu2.shape or s1.shape != s2.shape:
        raise ValueError(f"mismatched shapes: mu {mu1.shape} vs {mu2.shape}, sigma {s1.shape} vs {s2.shape}")
    diff = mu1 - mu2
    covmean = linalg.sqrtm(s1 @ s2)
    if not np.isfinite(covmean).all():
        offset = np.eye(s1.shape[0]) * eps
        covmean = linalg.sqrtm((s1 + offset) @ (s2 + offset))
    if np.iscomplexobj(covmean):
        if not np.allclose(np.diagonal(covmean).imag, 0, atol=1e-3):
            raise ValueError(f"sqrtm has a large imaginary component {np.max(np.abs(covmean.imag)):.3g}")
        covmean = covmean.real
    return float(diff @ diff + np.trace(s1) + np.trace(s2) - 2 * np.trace(covmean))


def fgd(real_features, generated_features) -> float:
    """FGD between two sets of features (n, d) via Gaussian fits (mean, covariance)."""
    r, g = _np(real_features), _np(generated_features)
    if r.ndim != 2 or g.ndim != 2 or r.shape[1] != g.shape[1]:
        raise ValueError(f"features must be (n, d) with the same d, got {r.shape} and {g.shape}")
    if len(r) < 2 or len(g) < 2:
        raise ValueError("need at least 2 clips on each side to fit a covariance")
    return frechet_distance(r.mean(0), np.cov(r, rowvar=False), g.mean(0), np.cov(g, rowvar=False))


# ----------------------------------------------------------------------------------------------
# BC
# ----------------------------------------------------------------------------------------------


def angle_change(dirs, skeleton: Skeleton | str = "ted_gesture") -> np.ndarray:
    """|delta angle| / pi between consecutive frames for each BC bone pair.

    dirs: (..., T, pose_dim) direction vectors (mean added back) -> (..., T-1, n_pairs).
    """
    sk = get_skeleton(skeleton)
    d = _np(dirs)
    sk.check_pose_dim(d, "dirs")
    v = d.reshape(*d.shape[:-1], sk.n_bones, 3)
    v = v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-8)
    a = np.stack([v[..., i, :] for i, _ in sk.bc_bone_pairs], -2)
    b = np.stack([v[..., j, :] for _, j in sk.bc_bone_pairs], -2)
    ang = np.arccos(np.clip((a * b).sum(-1), -1.0, 1.0))   # (..., T, P)
    return np.abs(np.diff(ang, axis=-2)) / np.pi           # (..., T-1, P)


def mean_angle_change(dirs, skeleton: Skeleton | str = "ted_gesture") -> np.ndarray:
    """Per-pair mean angle change over a set of clips (W, T, pose_dim) -> (n_pairs,): BC's normaliser."""
    c = angle_change(dirs, skeleton)
    return c.reshape(-1, c.shape[-1]).mean(0)


@functools.lru_cache(maxsize=4)
def _train_mean_change(skeleton_name: str, seed: int) -> np.ndarray:
    from .data import DEFAULT_TALKS, STRIDE, make_talk, train_mean_dir

    # the windows of SyntheticCoSpeech("train") as its .dirs(.poses) gives them, without their
    # audio (the motion of a talk does not depend on it), which is the slow part of building the split
    sk = get_skeleton(skeleton_name)
    mean = train_mean_dir(sk, seed)                                              # (C,)
    windows = []
    for i in range(DEFAULT_TALKS["train"]):
        d = make_talk(i, "train", sk, seed=seed, with_audio=False).dirs          # (T, C)
        windows += [d[s:s + N_POSES] for s in range(0, len(d) - N_POSES + 1, STRIDE)]
    poses = torch.from_numpy(np.stack(windows)) - mean                           # (W, 34, C) model space
    return mean_angle_change(normalize_dirs(poses + mean, sk).numpy(), skeleton_name)


def train_mean_change(skeleton: Skeleton | str = "ted_gesture", seed: int = 0) -> np.ndarray:
    """BC's normaliser for the synthetic talks: the mean angle change per bone pair on the
    training split (n_pairs,), computed once per (skeleton, seed) and cached (~0.1 s)."""
    return _train_mean_change(get_skeleton(skeleton).name, int(seed)).copy()


def motion_beats(dirs, mean_change, skeleton: Skeleton | str = "ted_gesture", threshold: float | None = None) -> list:
    """Motion beat times (s) of each clip. dirs: (W, T, pose_dim) -> list of W arrays.

    A beat is a frame t in 2..T-2 where the mean normalised angle change (from frame t-1 to t)
    has a strict local
    minimum that drops by at least ``threshold`` (the skeleton's, 0.03 for TED Gesture) to a
    neighbour; its time is t / 15.
    """
    sk = get_skeleton(skeleton)
    thr = sk.bc_threshold if threshold is None else threshold
    d = _np(dirs)
    if d.ndim == 2:
        d = d[None]
    # c[:, t - 1] is the change from frame t-1 to frame t, so frame t = 2..T-2 compares
    # c[t-2], c[t-1], c[t] (frames 2..32 of a 34-frame clip, as in docs/paper.md)
    c = (angle_change(d, sk) / np.asarray(mean_change)[None, None, :]).mean(-1)  # (W, T-1)
    prev, mid, nxt = c[:, :-2], c[:, 1:-1], c[:, 2:]
    is_beat = (mid < prev) & (mid < nxt) & ((prev - mid >= thr) | (nxt - mid >= thr))
    return [(np.nonzero(row)[0] + 2) / FPS for row in is_beat]


def audio_beats(audio, sr: int = SR) -> list:
    """librosa's onset times (s) of each clip: (W, S) or (S,) -> list of arrays.

    The onsets of ``librosa.onset.onset_detect(y=clip, sr=sr, units="time")``, computed by
    :func:`~diffgesture_lite.onsets.onset_detect` (the same detector in numpy, without librosa's
    numba compilation; tests/test_onsets.py checks them equal).
    """
    from .onsets import onset_detect

    a = _np(audio).astype(np.float32)
    if a.ndim == 1:
        a = a[None]
    return [onset_detect(row, sr) for row in a]


def beat_consistency(dirs, mean_change, audio=None, onsets=None, skeleton: Skeleton | str = "ted_gesture",
                     sigma: float = BC_SIGMA) -> float:
    """BC of generated clips against their audio. dirs: (W, T, pose_dim) unit directions.

    Give ``audio`` (W, S) to detect onsets with librosa, or ``onsets`` (a list of W arrays of
    seconds) directly. Clips without motion beats are skipped; the mean is over audio beats.
    """
    if (audio is None) == (onsets is None):
        raise ValueError("give exactly one of audio (W, S) or onsets (list of W arrays)")
    mb = motion_beats(dirs, mean_change, skeleton)
    ab = audio_beats(audio) if audio is not None else [np.asarray(o, dtype=np.float64) for o in onsets]
    if len(ab) != len(mb):
        raise ValueError(f"{len(mb)} motion clips but {len(ab)} audio clips")
    total, n = 0.0, 0
    for m, a in zip(mb, ab):
        if len(m) == 0 or len(a) == 0:
            continue
        dist = np.min(np.abs(a[:, None] - m[None, :]), axis=1)  # each audio beat to its nearest motion beat
        total += np.exp(-dist ** 2 / (2 * sigma ** 2)).sum()
        n += len(a)
    if n == 0:
        raise ValueError("no clip has both audio and motion beats: BC is undefined")
    return float(total / n)


# ----------------------------------------------------------------------------------------------
# Diversity and jitter
# ----------------------------------------------------------------------------------------------


def diversity(features, n_pairs: int = 500, generator: torch.Generator | None = None) -> float:
    """Mean L1 distance (summed over feature dims) between randomly paired clips' features."""
    f = torch.as_tensor(_np(features))
    if f.ndim != 2 or len(f) < 2:
        raise ValueError(f"features must be (n >= 2, d), got {tuple(f.shape)}")
    n = len(f)
    i = torch.randint(n, (n_pairs,), generator=generator)
    j = (i + torch.randint(1, n, (n_pairs,), generator=generator)) % n  # j != i
    return float((f[i] - f[j]).abs().sum(1).mean())


def jitter(dirs, skeleton: Skeleton | str = "ted_gesture", fps: int = FPS) -> dict:
    """Mean acceleration (units/s^2) and jerk (units/s^3) of joint positions over frames.

    dirs: (..., T, pose_dim) unit direction vectors (mean added back).
    """
    sk = get_skeleton(skeleton)
    j = dirs_to_joints(_np(dirs), sk)                     # (..., T, J, 3)
    if j.shape[-3] < 4:
        raise ValueError("jitter needs at least 4 frames")
    acc = np.diff(j, n=2, axis=-3) * fps ** 2
    jerk = np.diff(j, n=3, axis=-3) * fps ** 3
    return {"acceleration": float(np.linalg.norm(acc, axis=-1).mean()),
            "jerk": float(np.linalg.norm(jerk, axis=-1).mean())}


# ----------------------------------------------------------------------------------------------
# where the tremble comes from: the denoising error by t, and jitter along the reverse chain

DEFAULT_TS = (1, 2, 5, 10, 25, 50, 100, 200, 300, 400, 500)


def _inputs(model, ds, n: int, audio=None):
    n = min(n, len(ds))
    cfg = model.cfg
    audio = ds.audio if audio is None else audio
    seed = ds.poses[:n, : cfg.n_pre_poses]
    kw = dict(audio=audio[:n] if cfg.use_audio else None, words=ds.words[:n] if cfg.use_text else None,
              speaker=ds.speaker[:n] if cfg.use_speaker else None)
    return ds.poses[:n], seed, kw


@torch.no_grad()
def error_by_t(model, ds, ts=DEFAULT_TS, n: int = 128, seed: int = 0, audio=None) -> dict:
    """Per-t errors of the conditional prediction on the first ``n`` windows of ``ds``.

    Returns ``{"t": [...], "eps_mse": [...], "x0_mse": [...], "x0_vel_mse": [...]}``; ``audio``
    replaces the windows' own audio (a control: another window's audio).
    """
    model.eval()
    x0, seed_poses, kw = _inputs(model, ds, n, audio)
    x0, seed_poses = model.normalize(x0), model.normalize(seed_poses)   # errors in the diffusion space
    ctx = model.context(seed_poses, **kw)
    g = torch.Generator().manual_seed(seed)
    out = {"t": [], "eps_mse": [], "x0_mse": [], "x0_vel_mse": []}
    sch = model.schedule
    for t in ts:
        if not 1 <= t <= sch.num_steps:
            raise ValueError(f"t must be in 1..{sch.num_steps}, got {t}")
        tt = torch.full((len(x0),), int(t), dtype=torch.long)
        noise = torch.randn(x0.shape, generator=g)
        x_t = q_sample(sch, x0, tt, noise)
        eps, x0_hat = model.predict(x_t, tt, ctx)                 # whichever the network predicts
        out["t"].append(int(t))
        out["eps_mse"].append(float(((eps - noise) ** 2).mean()))
        out["x0_mse"].append(float(((x0_hat - x0) ** 2).mean()))
        out["x0_vel_mse"].append(float(((x0_hat.diff(dim=1) - x0.diff(dim=1)) ** 2).mean()))
    return out


@torch.no_grad()
def jitter_along_chain(model, ds, ts=DEFAULT_TS, n: int = 32, sampling: SamplingConfig | None = None) -> dict:
    """Jerk of x_t and of the x0 estimate along one DDPM chain (``sampling``, default the paper's
    sampler; it must be DDPM, so that the trajectory holds every t).

    Returns ``{"t": [...], "jerk_x_t": [...], "jerk_x0_hat": [...], "jerk_final": float,
    "jerk_truth": float}``; jerk of joint positions in units/s^3.
    """
    model.eval()
    x0, _, kw = _inputs(model, ds, n)
    snap = chain_snapshots(model, dict(kw, poses=x0), ts, sampling=sampling)   # the clips' first frames seed them
    sk = model.cfg.skeleton
    out = {"t": snap["t"],
           "jerk_x_t": [jitter(model.to_directions(x).numpy(), sk)["jerk"] for x in snap["x_t"]],
           "jerk_x0_hat": [jitter(model.to_directions(x).numpy(), sk)["jerk"] for x in snap["x0_hat"]]}
    out["jerk_final"] = jitter(model.to_directions(snap["sample"]).numpy(), sk)["jerk"]
    out["jerk_truth"] = jitter(model.to_directions(x0).numpy(), sk)["jerk"]
    return out


@torch.no_grad()
def jitter_injected(model, ds, quiet_below=(0, 5, 10, 25, 50, 100), n: int = 32, guidance: float | None = None,
                    seed: int = 0) -> dict:
    """Final jerk when the per-frame noise z is switched off for every step t <= ``q``.

    ``q = 0`` is the plain naive chain. Every run starts from the same x_T and uses the same
    noise draws above ``q``. Returns ``{"quiet_below": [...], "jerk": [...]}``.
    """
    model.eval()
    _, seed_poses, kw = _inputs(model, ds, n)
    ctx = model.context(model.normalize(seed_poses), **kw)
    eps_fn = model.guided_eps_fn(ctx, model.cfg.guidance if guidance is None else guidance)
    sch = model.schedule
    T = sch.num_steps
    shape = (seed_poses.shape[0], model.cfg.n_poses, model.cfg.pose_dim)
    naive = make_strategy("naive", num_steps=T)
    out = {"quiet_below": [], "jerk": []}
    for q in quiet_below:
        g = torch.Generator().manual_seed(seed)
        x = torch.randn(shape, generator=g)
        for t in range(T, 0, -1):
            z = naive.sample(shape, t, generator=g) if t > 1 else None   # same draws in every run
            x = p_sample(sch, x, t, eps_fn(x, t), z if t > q else None)
        out["quiet_below"].append(int(q))
        out["jerk"].append(jitter(model.to_directions(model.denormalize(x)).numpy(), model.cfg.skeleton)["jerk"])
    return out


@torch.no_grad()
def chain_snapshots(model, batch, ts, generator: torch.Generator | None = None,
                    sampling: SamplingConfig | None = None, **overrides) -> dict:
    """x_t and the model's x0 estimate at the steps ``ts`` of one DDPM chain, for a filmstrip.

    The chain is ``model.sample(batch=batch, sampling=sampling, generator=generator,
    return_trajectory=True, **overrides)``: the paper's sampler unless told otherwise (DDPM-500,
    smooth sampling t0 = 25, the config's guidance; ``strategy="naive"`` etc. as keywords), and it
    must be DDPM so that the trajectory holds every t. At each t the estimate is formed from x_t
    with the same guided epsilon the sampler used, in the model's diffusion space,

        x0_hat(t) = (x_t - sqrt(1 - alphabar_t) eps_hat(x_t, t)) / sqrt(alphabar_t),

    and scaled back to poses. ``t = 0`` is allowed: x_0 is the sample and so is its estimate.

    batch: a dict as :meth:`DiffGesture.sample` takes it (``poses`` (B, >= n_pre, C) whose first
    ``n_pre_poses`` frames seed the clip, and ``audio`` (B, 36267) / ``words`` / ``speaker`` as
    the config needs). ts: steps in 0..T, in any order. generator: the chain's randomness
    (default: the sampling config's seed), so that a call repeats.

    Returns ``{"t": [S ints], "x_t": (S, B, N, C), "x0_hat": (S, B, N, C), "sample": (B, N, C)}``,
    all mean-subtracted poses (``model.to_directions`` turns them into unit bones).
    """
    s = model.resolve_sampling(sampling, **overrides)
    if s.sampler != "ddpm":
        raise ValueError(f"chain_snapshots needs the DDPM sampler (every t on the trajectory), got {s.sampler!r}")
    sch = model.schedule
    ts = [int(t) for t in ts]
    if not ts or any(not 0 <= t <= sch.num_steps for t in ts):
        raise ValueError(f"ts must be steps in 0..{sch.num_steps}, got {ts}")
    final, traj = model.sample(batch=batch, sampling=s, generator=generator, return_trajectory=True)
    model.eval()
    seed = model.normalize(batch["poses"][:, : model.cfg.n_pre_poses])        # (B, n_pre, C) diffusion space
    eps_fn = model.guided_eps_fn(model.batch_context(dict(batch, poses=seed)), s.guidance)   # the sampler's eps_hat
    x_t, x0_hat = [], []
    for t in ts:
        x = model.normalize(traj[t])                                          # (B, N, C) diffusion space
        if t == 0:
            est = x                                                           # the sample is its own estimate
        else:
            est = (x - sch.sqrt_one_minus_alpha_bars[t] * eps_fn(x, t)) / sch.sqrt_alpha_bars[t]
        x_t.append(traj[t])
        x0_hat.append(model.denormalize(est))
    return {"t": ts, "x_t": torch.stack(x_t), "x0_hat": torch.stack(x0_hat), "sample": final}
