"""The files the package ships, found as package data (``importlib.resources``).

The trained tiny model (``assets/tiny_model/``: ``model.safetensors``, ``model.json``,
``history.json``), the same network trained with the paper's recipe (``assets/tiny_paper_model/``,
for the lessons of notebooks 05 and 09), the FGD pose auto-encoder (``assets/pose_ae.safetensors`` / ``.json``) and the
committed results the course reads (``results/ablations.json``, ``results/eval_tiny.json``) live
inside the package, so a wheel or a non-editable install carries them and ``diffgesture-lite
demo`` runs from any directory. The repository's top-level ``assets/`` keeps what the course only
shows (the demo GIF).

Paths are returned as :class:`pathlib.Path`: the package is always installed as files (a wheel
unpacks), and the checkpoint loaders read folders and several files side by side.
"""

from __future__ import annotations

import json
from importlib.resources import files
from pathlib import Path

__all__ = ["package_path", "asset_path", "results_path", "read_results", "DEFAULT_MODEL_PATH", "DEFAULT_AE_PATH",
           "PAPER_RECIPE_MODEL_PATH"]


def package_path(*parts: str) -> Path:
    """A path inside the installed ``diffgesture_lite`` package."""
    return Path(str(files("diffgesture_lite").joinpath(*parts)))


def asset_path(*parts: str) -> Path:
    """A shipped model file or folder: ``asset_path("tiny_model")``, ``asset_path("pose_ae")``."""
    return package_path("assets", *parts)


def results_path(name: str) -> Path:
    """A committed result file the package reads, e.g. ``results_path("ablations.json")``."""
    return package_path("results", name)


def read_results(path: str | Path, made_by: str) -> dict:
    """A committed results JSON file, or a FileNotFoundError that says which command makes it."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no results at {path}: run `{made_by}`")
    return json.loads(path.read_text())


DEFAULT_MODEL_PATH = asset_path("tiny_model")   # the shipped tiny model (a checkpoint folder)
DEFAULT_AE_PATH = asset_path("pose_ae")         # the FGD auto-encoder (path stem of .safetensors/.json)
PAPER_RECIPE_MODEL_PATH = asset_path("tiny_paper_model")  # the tiny network with the paper's recipe (notebook 05)
