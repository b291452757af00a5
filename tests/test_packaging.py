"""Packaging and repository hygiene: the two dependency lists agree, notebooks are committed
without outputs, ruff passes, and the public API imports."""

import importlib.util
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10: the same parser as a package
    tomllib = pytest.importorskip("tomli")

ROOT = Path(__file__).resolve().parents[1]
CONDA_TO_PIP = {"pytorch": "torch"}


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _split_requirement(req: str) -> tuple[str, str | None]:
    """'torch>=2.1' -> ('torch', '2.1'); 'pytorch>=2.1=*cpu*' -> ('pytorch', '2.1')."""
    m = re.match(r"\s*([A-Za-z0-9_.\-]+)\s*(?:\[[^\]]*\])?\s*(?:>=\s*([0-9][0-9A-Za-z.]*))?", req)
    assert m, req
    return m.group(1), m.group(2)


def _pyproject() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


def _pyproject_requirements() -> dict[str, str | None]:
    project = _pyproject()["project"]
    reqs = list(project["dependencies"]) + list(project["optional-dependencies"]["dev"])
    return {_norm(n): v for n, v in map(_split_requirement, reqs)}


def _environment_requirements() -> dict[str, str | None]:
    """A tiny parser for environment.yml's ``dependencies:`` list and its ``pip:`` sub-list."""
    out, in_deps = {}, False
    for raw in (ROOT / "environment.yml").read_text().splitlines():
        line = raw.split("#", 1)[0].rstrip()
        if not line.strip():
            continue
        if not raw.startswith((" ", "-")):  # a top-level key
            in_deps = line.startswith("dependencies:")
            continue
        if not in_deps:
            continue
        item = line.strip()
        if not item.startswith("- "):
            continue
        item = item[2:].strip()
        if item.endswith(":") or item.startswith(("-e ", "-r ", ".", "/")):  # 'pip:', editable install
            continue
        name, version = _split_requirement(item)
        if name in ("python", "pip"):
            continue
        out[_norm(CONDA_TO_PIP.get(name, name))] = version
    return out


def test_environment_parser_sees_the_pip_section():
    text = (ROOT / "environment.yml").read_text()
    assert "pip:" in text and "-e .[dev]" in text  # the env installs the package itself


def test_dependency_lists_agree():
    py, env = _pyproject_requirements(), _environment_requirements()
    assert "torch" in py and "torch" in env
    assert sorted(py) == sorted(env), (sorted(set(py) - set(env)), sorted(set(env) - set(py)))
    assert py == env  # the same lower bounds too


def test_project_metadata():
    project = _pyproject()["project"]
    assert project["name"] == "diffgesture_lite"
    import diffgesture_lite

    assert project["version"] == diffgesture_lite.__version__


# ----------------------------------------------------------------------------------------------
# notebooks
# ----------------------------------------------------------------------------------------------

NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))


def test_notebook_folder_is_clean():
    assert (ROOT / "notebooks").is_dir()
    assert not (ROOT / "notebooks" / ".ipynb_checkpoints").exists()
    for nb in NOTEBOOKS:
        assert re.fullmatch(r"\d\d_[a-z0-9_]+\.ipynb", nb.name), nb.name


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_committed_without_outputs(path):
    nb = json.loads(path.read_text())
    assert nb["nbformat"] == 4
    assert "widgets" not in nb.get("metadata", {}), "widget state must not be committed"
    for k, cell in enumerate(nb["cells"]):
        if cell["cell_type"] != "code":
            continue
        assert cell.get("outputs") == [], f"cell {k} has outputs"
        assert cell.get("execution_count") is None, f"cell {k} has an execution count"
        src = "".join(cell["source"]) if isinstance(cell["source"], list) else cell["source"]
        assert "%pip" not in src and "sys.path" not in src, f"cell {k}"


# ----------------------------------------------------------------------------------------------
# lint and public API
# ----------------------------------------------------------------------------------------------


@pytest.mark.skipif(importlib.util.find_spec("ruff") is None, reason="ruff is not installed")
def test_ruff_passes():
    res = subprocess.run([sys.executable, "-m", "ruff", "check", "."], cwd=ROOT, capture_output=True,
                         text=True, timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr


def test_public_api():
    from diffgesture_lite import (  # noqa: F401
        ConvDenoiser,
        GestureTransformer,
        GRUDenoiser,
        ModelConfig,
        WavEncoder,
        preset,
    )

    assert isinstance(preset("ted_gesture"), ModelConfig)
    import diffgesture_lite

    for name in diffgesture_lite.__all__:
        assert hasattr(diffgesture_lite, name), name
