"""The notation page (docs/notation.md) names the package's real code: every code name in its
tables resolves in the installed package, so a rename fails here until the page follows. Its
figure of the whole model (docs/figures/diffgesture_model.svg) labels code by names of those
tables, and the notebooks that use the symbols link to the page.

A code name is written relative to the package: ``diffusion.VarianceSchedule.alpha_bars`` is the
attribute ``alpha_bars`` of ``diffgesture_lite.diffusion.VarianceSchedule`` (a module attribute, a
class attribute or method, a dataclass field, or an attribute a module sets in ``__init__``, such
as a registered buffer), and ``model.DiffGesture.loss:x0_hat`` names an argument or a local
variable of that function (its own or one of a function defined inside it).
"""

from __future__ import annotations

import dataclasses
import importlib
import inspect
import json
import re
import types
import xml.etree.ElementTree as ET
from functools import cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "notation.md"
FIGURE = ROOT / "docs" / "figures" / "diffgesture_model.svg"
HEADER = ("symbol", "meaning", "code name")
# the notebooks that use the notation, and the page link each one carries (relative to notebooks/,
# so that it works on the code host; docs/build.py rewrites it for the site)
LINKING_NOTEBOOKS = ("03_transformer", "04_ddpm", "05_stabilizer", "09_taming_the_tiny_model")
PAGE_LINK = "](../docs/notation.md"
SVG = "{http://www.w3.org/2000/svg}"


def _cells(line: str) -> list[str]:
    return [c.strip() for c in line.strip().strip("|").split("|")]


def notation_rows(text: str) -> list[tuple[str, str, str]]:
    """(symbol, meaning, code) of every row of every table whose header is ``HEADER``."""
    rows, in_table = [], False
    for line in text.splitlines():
        if not line.startswith("|"):
            in_table = False
            continue
        cells = _cells(line)
        if tuple(c.lower() for c in cells) == HEADER:
            in_table = True
        elif in_table and not set(line) <= set("|-: "):
            assert len(cells) == 3, f"a notation row needs 3 cells (no '|' inside one): {line}"
            rows.append(tuple(cells))
    return rows


def code_names(cell: str) -> list[str]:
    return re.findall(r"`([^`]+)`", cell)


# how to build the classes whose attributes the page names on an instance (buffers, submodules,
# settings stored in __init__) and that cannot be built without arguments
def _tiny_model():
    from diffgesture_lite import DiffGesture, preset

    return DiffGesture(preset("tiny"))


FACTORIES = {"DiffGesture": _tiny_model}


@cache
def _instance(cls: type):
    return FACTORIES.get(cls.__name__, cls)()


def _attribute(obj, name: str):
    """``obj.name`` for a module, a class (a class attribute, method, property or dataclass field,
    else what an instance sets in ``__init__``) or an object; raises AttributeError."""
    if not isinstance(obj, type):
        return getattr(obj, name)
    if hasattr(obj, name):
        value = inspect.getattr_static(obj, name)      # the function or property, not its result
        if isinstance(value, (staticmethod, classmethod)):
            return value.__func__
        return value.fget if isinstance(value, property) else value
    if dataclasses.is_dataclass(obj) and name in {f.name for f in dataclasses.fields(obj)}:
        return None                                     # a field without a default
    try:
        return getattr(_instance(obj), name)
    except TypeError:                                   # needs arguments and has no entry in _instances
        raise AttributeError(name) from None


def _local_names(code: types.CodeType) -> set[str]:
    names = set(code.co_varnames) | set(code.co_cellvars) | set(code.co_freevars)
    for const in code.co_consts:
        if isinstance(const, types.CodeType):
            names |= _local_names(const)
    return names


def resolve(name: str):
    """The object a code name names, or an AssertionError saying which part is missing."""
    path, _, local = name.partition(":")
    module_name, *attrs = path.split(".")
    where = f"diffgesture_lite.{module_name}"
    try:
        obj = importlib.import_module(where)
    except ModuleNotFoundError:
        raise AssertionError(f"{name}: no module {where}") from None
    for attr in attrs:
        try:
            obj = _attribute(obj, attr)
        except AttributeError:
            raise AssertionError(f"{name}: {where} has no attribute {attr!r}") from None
        where = f"{where}.{attr}"
    if local:
        code = getattr(inspect.unwrap(obj), "__code__", None) if callable(obj) else None
        if code is None:
            raise AssertionError(f"{name}: {where} is not a function, so it has no local {local!r}")
        if local not in _local_names(code):
            raise AssertionError(f"{name}: {where} has no argument or local variable {local!r}")
    return obj


@pytest.fixture(scope="module")
def rows():
    return notation_rows(PAGE.read_text(encoding="utf-8"))


def test_the_page_has_the_tables(rows):
    assert len(rows) >= 60, f"only {len(rows)} notation rows found: is the header still {' | '.join(HEADER)}?"
    symbols = " ".join(r[0] for r in rows)
    for symbol in (r"\bar\alpha_t", r"\beta_t", r"\sigma_t", r"\sigma_{a1}", r"z_i(t)", "t_0", r"\hat x_0",
                   r"\epsilon_\theta", r"\varnothing", "N_\\text{pre}", r"\text{dim}_\text{input}"):
        assert symbol in symbols, f"the notation page has no row for ${symbol}$"
    for symbol, meaning, code in rows:
        assert symbol and meaning, f"a row without a symbol or a meaning: {symbol} | {meaning} | {code}"
        assert code_names(code), f"the row of {symbol} names no code (`module.Name.attribute`)"


def test_every_code_name_resolves_in_the_package(rows):
    bad = []
    for symbol, _, code in rows:
        for name in code_names(code):
            try:
                resolve(name)
            except AssertionError as e:
                bad.append(f"{symbol}: {e}")
    assert not bad, "docs/notation.md names code the package does not have:\n" + "\n".join(bad)


def test_the_resolver_catches_a_wrong_name():
    assert resolve("diffusion.VarianceSchedule.alpha_bars").ndim == 1              # a buffer
    resolve("sampling.SamplingConfig.t0")                                          # a field (default None)
    assert callable(resolve("config.ModelConfig.dim_input"))                       # a property's getter
    resolve("model.DiffGesture.loss:x0_hat")                                       # a local
    resolve("model.DiffGesture.guided_eps_fn:e_cond")                              # a local of an inner function
    for wrong in ("diffusion.VarianceSchedule.alphabars", "sampling.SamplingConfig.T0", "model.DiffGesture.predikt",
                  "model.DiffGesture.loss:x0hat", "stabilizer.AUTHORS_T1", "nomodule.x", "config.ModelConfig.n_poses:x"):
        with pytest.raises(AssertionError):
            resolve(wrong)


def test_the_page_types_no_measured_number():
    from test_prose import unexplained_numbers

    bad = unexplained_numbers(PAGE.read_text(encoding="utf-8"))
    assert not bad, ("docs/notation.md: numbers that are neither in docs/paper.md nor a setting of the "
                     "package:\n" + "\n".join(bad))


def test_the_figure_is_embedded_and_its_code_labels_are_names_of_the_page(rows):
    for page in (PAGE, ROOT / "docs" / "paper_to_code.md"):
        assert '<img src="figures/diffgesture_model.svg"' in page.read_text(encoding="utf-8"), \
            f"{page.name} does not show the figure of the whole model"
    svg = ET.parse(FIGURE).getroot()                                  # well-formed XML
    assert svg.tag == f"{SVG}svg" and svg.get("viewBox")
    names = {n.partition(":")[0] for _, _, code in rows for n in code_names(code)}
    tails = {".".join(n.split(".")[i:]) for n in names for i in range(len(n.split(".")))}
    labels = ["".join(el.itertext()).strip() for el in svg.iter()
              if el.tag in (f"{SVG}text", f"{SVG}tspan") and "code" in (el.get("class") or "").split()]
    assert len(labels) >= 15, f"the figure labels only {len(labels)} pieces of code"
    stray = sorted({lb for lb in labels if lb not in tails})
    assert not stray, f"code labels of the figure that name no code of the notation page: {stray}"


@pytest.mark.parametrize("name", LINKING_NOTEBOOKS)
def test_the_notebooks_that_use_the_notation_link_to_it(name):
    cells = json.loads((ROOT / "notebooks" / f"{name}.ipynb").read_text(encoding="utf-8"))["cells"]
    links = [i for i, c in enumerate(cells) if c["cell_type"] == "markdown" and PAGE_LINK in "".join(c["source"])]
    assert links, f"{name}.ipynb has no markdown link to the notation page ({PAGE_LINK}...)"
