"""The model a benchmark measures: the shipped checkpoint (or ``--model``), or a fresh tiny one."""

from __future__ import annotations

from pathlib import Path

import torch

from .runner import Options

__all__ = ["checkpoint_path", "tiny_model"]


def checkpoint_path(opts: Options) -> Path:
    """``--model``, else the package's shipped tiny model."""
    from diffgesture_lite.resources import DEFAULT_MODEL_PATH

    return Path(opts.model) if opts.model else DEFAULT_MODEL_PATH


def tiny_model(opts: Options, fresh_ok: bool = True):
    """(model, description): the shipped (or --model) checkpoint if there is one, else (with
    ``fresh_ok``) a fresh tiny DiffGesture with random weights, fine for speed and memory."""
    from diffgesture_lite import DiffGesture, preset
    from diffgesture_lite.checkpoint import load_model

    path = checkpoint_path(opts)
    if path.is_dir() or not fresh_ok:
        return load_model(path).eval(), str(path)
    torch.manual_seed(0)
    return DiffGesture(preset("tiny")).eval(), "fresh tiny DiffGesture (random weights; speed only)"
