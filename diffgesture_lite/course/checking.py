"""What every checker shares: the registry, ``check``, the refusal of calls, the comparisons.

* **The registry.** A checker is a function ``answer -> confirmation`` registered with
  ``@exercise(id, title, asks, refuses)``; :data:`EXERCISES` holds them in course order, :func:`check`
  runs one on an answer and turns its outcome into "correct", "not attempted yet" or an
  AssertionError that starts with the exercise's id and title.
* **The refusal.** While the answer runs, calling what its exercise ``refuses`` or any code of the
  course package (``diffgesture_lite/course/``) fails the check (:func:`_watched`); a checker's
  callback that must run inside the answer is marked :func:`handed_out`.
* **The comparisons.** :func:`close`, :func:`integer`, :func:`pair`, :func:`variance_agrees` say what
  was expected and what the answer gave; :func:`agree` runs an answer and a reference on a table
  of cases, the one loop most checkers are made of.
"""

from __future__ import annotations

import contextlib
import functools
import importlib
import inspect
import numbers
import os
import sys
import types
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch

__all__ = ["Exercise", "EXERCISES", "NOTEBOOKS", "check", "list_exercises", "get_exercise"]

NOTEBOOKS = {"01": "01_data_and_skeleton.ipynb", "02": "02_audio_encoder.ipynb", "03": "03_transformer.ipynb",
             "04": "04_ddpm.ipynb", "05": "05_stabilizer.ipynb", "06": "06_training_and_evaluation.ipynb",
             "07": "07_sampling_explorer.ipynb", "08": "08_ablations.ipynb"}

_PACKAGE = __name__.split(".")[0]                           # "diffgesture_lite": where refused paths start
_COURSE_DIR = os.path.dirname(__file__)
_COURSE_FILES = frozenset(os.path.join(_COURSE_DIR, f) for f in os.listdir(_COURSE_DIR) if f.endswith(".py"))


# ----------------------------------------------------------------------------------------------
# the registry and check
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Exercise:
    """One exercise: ``id`` "NN.k" (notebook NN, k-th exercise), its title and notebook file.

    ``asks`` says what the answer must do itself ("compute the bone directions yourself");
    ``refuses`` names the package's functions (dotted paths, relative to the package unless they
    start with another top-level module) that do it for you and may not be called by an answer.
    """

    id: str
    title: str
    notebook: str
    asks: str
    refuses: tuple[str, ...] = ()
    checker: Callable = field(default=None, repr=False, compare=False)   # answer -> confirmation


EXERCISES: dict[str, Exercise] = {}


def exercise(ex_id: str, title: str, asks: str, refuses: tuple[str, ...] = ()):
    """Register the decorated checker (``answer -> confirmation``) as exercise ``ex_id``."""
    def register(checker):
        EXERCISES[ex_id] = Exercise(ex_id, title, NOTEBOOKS[ex_id.split(".")[0]], asks, tuple(refuses), checker)
        return checker
    return register


def get_exercise(exercise_id: str) -> Exercise:
    """The registered exercise, or a ValueError that lists the valid ids."""
    if exercise_id not in EXERCISES:
        raise ValueError(f"unknown exercise {exercise_id!r}; the exercises are {', '.join(EXERCISES)}")
    return EXERCISES[exercise_id]


def list_exercises(notebook: str | None = None) -> list[Exercise]:
    """Every exercise in order, or those of one notebook (``"05"`` or its file name)."""
    out = list(EXERCISES.values())
    if notebook is not None:
        out = [e for e in out if notebook in (e.id.split(".")[0], e.notebook)]
    return out


def check(exercise_id: str, answer) -> bool:
    """Check an answer; True if right, False (and a note) if not attempted, AssertionError if wrong."""
    ex = get_exercise(exercise_id)
    name = f"{ex.id} · {ex.title}"
    if not callable(answer):
        raise AssertionError(f"{name}: expected your function, got {type(answer).__name__} {answer!r:.60}")
    try:
        note = ex.checker(_watched(answer, ex))
    except NotImplementedError:
        print(f"{name}: not attempted yet (the template still raises NotImplementedError). "
              "Fill it in and run this cell again.")
        return False
    except AssertionError as err:
        raise AssertionError(f"{name}: {err}") from None
    print(f"{name}: correct. {note}")
    return True


# ----------------------------------------------------------------------------------------------
# the answer computes it itself: calls of the package's version (or of the course's code) are refused
# ----------------------------------------------------------------------------------------------


def _resolve(path: str):
    """The object a dotted path names: ``"metrics.frechet_distance"`` in the package, else absolute
    (``"scipy.stats.spearmanr"``)."""
    parts = path.split(".")
    for prefix in (f"{_PACKAGE}.", ""):
        for k in range(len(parts), 0, -1):
            try:
                obj = importlib.import_module(prefix + ".".join(parts[:k]))
            except ImportError:
                continue
            for name in parts[k:]:
                obj = getattr(obj, name)
            return obj
    raise ImportError(f"cannot resolve {path!r}")


def _code_objects(obj) -> list:
    """The code objects that run when ``obj`` is called: a function's (its innermost, beneath any
    decorator), a property's getter, every method a class defines itself."""
    if isinstance(obj, property):
        return _code_objects(obj.fget)
    if isinstance(obj, (staticmethod, classmethod, types.MethodType)):
        return _code_objects(obj.__func__)
    if isinstance(obj, type):
        return [c for v in vars(obj).values() if callable(v) or isinstance(v, (property, staticmethod, classmethod))
                for c in _code_objects(v)]
    obj = inspect.unwrap(obj)
    return [obj.__code__] if hasattr(obj, "__code__") else []


@functools.cache
def _refused(paths: tuple[str, ...]) -> tuple[dict, dict]:
    """({code object: path}, {id of a builtin: path}) of the functions an exercise refuses."""
    codes, builtins = {}, {}
    for path in paths:
        obj = _resolve(path)
        found = _code_objects(obj)
        if found:
            codes.update(dict.fromkeys(found, path))
        elif isinstance(obj, types.BuiltinFunctionType):
            builtins[id(obj)] = path
        else:
            raise TypeError(f"{path}: cannot watch calls of a {type(obj).__name__}")
    return codes, builtins


_HANDED_OUT: set = set()     # code of the course package that may run while an answer runs


def handed_out(fn):
    """Mark a checker's callback that runs while the answer runs (a forward hook that counts the
    answer's denoiser calls): :func:`_watched` lets it through."""
    _HANDED_OUT.add(fn.__code__)
    return fn


def _course_code(code) -> str | None:
    """``"course.ex04._check_04_3.<locals>.exact"`` for code of the course package (any file of
    ``diffgesture_lite/course/``: the checkers' own code), else None."""
    if code.co_filename not in _COURSE_FILES:
        return None
    module = os.path.splitext(os.path.basename(code.co_filename))[0]
    where = "course" if module == "__init__" else f"course.{module}"
    return f"{where}.{getattr(code, 'co_qualname', code.co_name)}"


def _watched(answer, ex: Exercise):
    """``answer``, run so that calling what ``ex`` refuses, or any code of the course package, fails.

    A profile function (``sys.setprofile``, installed only while the answer runs and restored
    afterwards) sees every Python and builtin call made inside it. A refused one is noted and
    stopped (the profile function raises, which also removes it), and the answer fails with "the
    exercise asks you to ..., not to call ...", even if it caught that error and went on. The
    answer's own errors pass through unchanged.
    """
    codes, builtins = _refused(ex.refuses)

    def run(*args, **kwargs):
        called: list[str] = []

        def refusal():
            return AssertionError(f"the exercise asks you to {ex.asks}, not to call {', '.join(dict.fromkeys(called))}")

        def profile(frame, event, arg):
            if event == "call":
                code = frame.f_code
                if code in codes:
                    called.append(codes[code])
                elif code not in _HANDED_OUT and (own := _course_code(code)):
                    called.append(f"the checker's own code ({own})")
                else:
                    return
            elif event == "c_call" and id(arg) in builtins:
                called.append(builtins[id(arg)])
            else:
                return
            raise refusal()

        before = sys.getprofile()
        sys.setprofile(profile)
        try:
            out = answer(*args, **kwargs)
        except BaseException:
            sys.setprofile(before)
            if called:
                raise refusal() from None
            raise
        sys.setprofile(before)
        if called:
            raise refusal()
        return out

    return functools.wraps(answer)(run)


# ----------------------------------------------------------------------------------------------
# inputs: seeded, leaving the caller's global RNG alone
# ----------------------------------------------------------------------------------------------


@contextlib.contextmanager
def seeded(seed: int):
    """Build modules with seeded weights without touching the caller's global RNG."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        yield


def randn(*shape: int, seed: int, dtype: torch.dtype | None = None) -> torch.Tensor:
    """``torch.randn(*shape)`` from its own generator seeded with ``seed``."""
    return torch.randn(*shape, generator=torch.Generator().manual_seed(seed), dtype=dtype)


@functools.lru_cache(maxsize=1)
def one_test_talk():
    """One synthetic test talk cut into its 21 windows (~0.1 s; cached, never handed out)."""
    from ..data import SyntheticCoSpeech

    return SyntheticCoSpeech("test", n_talks=1)


# ----------------------------------------------------------------------------------------------
# comparing an answer with what was expected, in words
# ----------------------------------------------------------------------------------------------


def tensor(x, what: str, shape: tuple | None = None) -> torch.Tensor:
    """``x`` as a float64 CPU tensor (of ``shape``, if given), or an AssertionError saying why not."""
    if isinstance(x, torch.Tensor):
        out = x.detach().cpu().to(torch.float64)
    elif isinstance(x, (np.ndarray, numbers.Real, list, tuple)) and not isinstance(x, bool):
        try:
            out = torch.as_tensor(np.asarray(x, dtype=np.float64))
        except (TypeError, ValueError):
            out = None
    else:
        out = None
    if out is None:
        raise AssertionError(f"{what}: expected a tensor or an array of numbers, got {type(x).__name__}")
    if shape is not None and tuple(out.shape) != tuple(shape):
        raise AssertionError(f"{what}: expected shape {tuple(shape)}, got {tuple(out.shape)}")
    return out


def close(got, want, what: str, rtol: float = 1e-5, atol: float = 1e-6) -> None:
    """``got`` equals ``want`` within ``atol + rtol |want|``, elementwise and finite."""
    w = tensor(want, what)
    g = tensor(got, what, shape=w.shape)
    if not torch.isfinite(g).all():
        raise AssertionError(f"{what}: your answer has NaN or infinite values")
    err, tol = (g - w).abs(), atol + rtol * w.abs()
    if (err > tol).any():
        k = int(torch.argmax(err - tol))
        at = f" at index {tuple(int(i) for i in np.unravel_index(k, tuple(w.shape)))}" if w.ndim else ""
        raise AssertionError(f"{what}: expected {w.flatten()[k].item():.6g}, got {g.flatten()[k].item():.6g}{at} "
                             f"(largest difference {err.max().item():.3g}; allowed {atol:g} + {rtol:g} |expected|)")


def integer(got, want: int, what: str) -> None:
    """``got`` is an integer (a Python or a one-element integer tensor) equal to ``want``."""
    ok = isinstance(got, numbers.Integral) or (isinstance(got, torch.Tensor) and got.numel() == 1
                                               and not got.is_floating_point())
    if not ok or isinstance(got, bool):
        raise AssertionError(f"{what}: expected an integer ({want}), got {type(got).__name__} {got!r:.40}")
    if int(got) != want:
        raise AssertionError(f"{what}: expected {want}, got {int(got)}")


def pair(got, what: str) -> tuple:
    """``got`` as a tuple of two values, or an AssertionError."""
    if not isinstance(got, (tuple, list)) or len(got) != 2:
        raise AssertionError(f"{what}: expected a pair (two values), got {type(got).__name__}")
    return tuple(got)


def variance_agrees(measured: float, predicted: float, n: int, where: str, expected: str) -> None:
    """A variance measured on ``n`` independent normal values agrees with the answer's prediction
    within 5 standard errors (the standard error of a sample variance is ``predicted sqrt(2 / n)``)."""
    if abs(measured - predicted) > 5 * (predicted * (2 / n) ** 0.5 + 1e-12):
        raise AssertionError(f"{where}: expected {expected}, measured {measured:.4f}; your prediction is "
                             f"{predicted:.4f}")


def _copy(x):
    """A copy of a tensor or array argument, so that an answer that changes its input changes only its own."""
    return x.clone() if isinstance(x, torch.Tensor) else x.copy() if isinstance(x, np.ndarray) else x


def agree(answer, reference, cases: dict, compare=close, **tol) -> None:
    """The answer agrees with the reference on every case: ``{what: arguments}``.

    The reference runs first (the answer may not call it), the answer on copies of the arguments;
    ``compare(got, want, what, **tol)`` is :func:`close` or :func:`integer`.
    """
    for what, args in cases.items():
        want = reference(*args)
        compare(answer(*map(_copy, args)), want, what, **tol)
