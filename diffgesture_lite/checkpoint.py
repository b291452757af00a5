"""Checkpoints: safetensors weights plus a JSON file. No pickles anywhere.

A checkpoint is a folder holding ``model.safetensors`` (every tensor of the state dict) and
``model.json`` (the ModelConfig, the variance schedule, the mean direction vector used to centre
poses, the package version, the weights' SHA-256 and free-form training info). Loading checks the
file's integrity and that the weights fit the config, and says what is wrong if not.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import torch

from . import __version__
from .config import ModelConfig
from .model import DiffGesture
from .resources import DEFAULT_MODEL_PATH

__all__ = ["save_model", "load_model", "CheckpointError", "DEFAULT_MODEL_PATH", "FORMAT"]

FORMAT = "diffgesture_lite/1"
WEIGHTS, META = "model.safetensors", "model.json"


class CheckpointError(ValueError):
    """A checkpoint that is missing, truncated, corrupt or does not match its config."""


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def save_model(model: DiffGesture, path: str | Path, mean_dir: torch.Tensor | None = None,
               info: dict | None = None, overwrite: bool = False) -> Path:
    """Write ``path/model.safetensors`` and ``path/model.json``; returns the folder.

    The dataset mean and the pose scale travel in the weights (the model's buffers ``mean_dir``
    and ``pose_scale``); ``mean_dir`` (pose_dim,), if given, is stored into the buffer first. A
    model whose mean was never set (all zeros) is refused. An existing checkpoint is never
    replaced unless ``overwrite=True``.
    """
    from safetensors.torch import save_file

    path = Path(path)
    if path.exists() and not path.is_dir():
        raise CheckpointError(f"{path} exists and is not a folder")
    if not overwrite and ((path / WEIGHTS).exists() or (path / META).exists()):
        raise CheckpointError(f"{path} already holds a checkpoint; pass overwrite=True to replace it")
    if mean_dir is not None:
        mean_dir = torch.as_tensor(mean_dir, dtype=torch.float32).flatten()
        if mean_dir.numel() != model.cfg.pose_dim:
            raise CheckpointError(f"mean_dir has {mean_dir.numel()} values, the model's pose_dim is {model.cfg.pose_dim}")
        with torch.no_grad():
            model.mean_dir.copy_(mean_dir)
    if not bool(model.mean_dir.abs().sum() > 0):
        raise CheckpointError("save_model needs the mean direction vector (mean_dir) the poses were centred with: "
                              "set it with model.set_pose_statistics(...) or pass mean_dir=")
    mean_dir = model.mean_dir.detach().cpu()
    path.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    save_file(state, str(path / WEIGHTS), metadata={"format": FORMAT})
    meta = {
        "format": FORMAT,
        "package_version": __version__,
        "config": model.cfg.to_dict(),
        "schedule": {"num_steps": model.schedule.num_steps, "beta_1": model.cfg.beta_1, "beta_T": model.cfg.beta_T,
                     "kind": "linear"},
        "mean_dir": [float(x) for x in mean_dir],
        "n_parameters": model.n_parameters(),
        "weights_sha256": _sha256(path / WEIGHTS),
        "info": info or {},
    }
    (path / META).write_text(json.dumps(meta, indent=2))
    return path


def load_model(path: str | Path | None = None, device: str | torch.device = "cpu") -> DiffGesture:
    """Load a checkpoint folder (default: the shipped tiny model in ``assets/tiny_model``).

    The returned model is in eval mode, with its buffers ``mean_dir`` and ``pose_scale``
    (pose_dim,) and ``model.meta``. A checkpoint written before those buffers existed gets its
    mean from ``model.json`` and unit scale.
    """
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    path = Path(path) if path is not None else DEFAULT_MODEL_PATH
    if not path.is_dir():
        raise CheckpointError(f"no checkpoint folder at {path}")
    for f in (WEIGHTS, META):
        if not (path / f).is_file():
            raise CheckpointError(f"checkpoint {path} is missing {f}")
    try:
        meta = json.loads((path / META).read_text())
    except json.JSONDecodeError as e:
        raise CheckpointError(f"{path / META} is not valid JSON ({e})") from e
    if meta.get("format") != FORMAT:
        raise CheckpointError(f"{path / META}: unknown format {meta.get('format')!r}, expected {FORMAT!r}")
    if meta.get("weights_sha256") and meta["weights_sha256"] != _sha256(path / WEIGHTS):
        raise CheckpointError(f"{path / WEIGHTS} does not match the SHA-256 in {META}: truncated or modified")
    try:
        cfg = ModelConfig.from_dict(meta["config"])
    except (KeyError, TypeError, ValueError) as e:
        raise CheckpointError(f"{path / META}: bad config ({e})") from e
    try:
        state = load_file(str(path / WEIGHTS))
    except (SafetensorError, OSError) as e:
        raise CheckpointError(f"{path / WEIGHTS} cannot be read as safetensors ({e})") from e
    model = DiffGesture(cfg)
    expected = model.state_dict()
    if "mean_dir" not in state and "mean_dir" in meta:  # written before the buffers existed
        state["mean_dir"] = torch.tensor(meta["mean_dir"], dtype=torch.float32)
        state.setdefault("pose_scale", torch.ones(cfg.pose_dim))
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    wrong = sorted(k for k in set(expected) & set(state) if expected[k].shape != state[k].shape)
    if missing or unexpected or wrong:
        raise CheckpointError(
            f"weights in {path} do not fit its config ({cfg.context_code}, {cfg.backbone}, hidden {cfg.hidden}): "
            f"missing {missing[:5]}, unexpected {unexpected[:5]}, wrong shape {wrong[:5]}")
    model.load_state_dict(state)
    model.meta = meta
    return model.to(device).eval()
