"""The course's exercises and their checkers: ``check("05.1", answer)``.

Each notebook 01-08 ends with a section "Exercises": a task, a template to fill in (a function
whose body is ``raise NotImplementedError``) and a cell that checks it::

    from diffgesture_lite.course import check
    check("05.1", step_ramp)

A checker runs the answer on several inputs and seeds and compares what it does with the package
(or with the package's sampler run on the answer), within float round-off or within a few
standard errors of a Monte Carlo estimate. The inputs are chosen so that a plausible small mistake
moves the result far beyond the tolerance: a schedule with large betas beside the paper's, small
t as well as large, clip lengths and strides of every kind. ``check`` then

* prints a short confirmation and returns True when the answer is right;
* raises an AssertionError saying what was expected and what the answer gave when it is wrong;
* prints "not attempted yet" and returns False, without raising, while the answer still raises
  NotImplementedError (the template), so that the committed notebooks run top to bottom in CI.

An answer must compute what its exercise asks. While it runs, a call of the package's own version
of it (the exercise's ``refuses``: ``metrics.frechet_distance`` for 06.1, the attention module's
forward for 03.3, ...) or of any code of this package (``diffgesture_lite/course/``) fails the
check: "the exercise asks you to compute the Frechet distance yourself, not to call
metrics.frechet_distance". The calls are watched with ``sys.setprofile``, so a name imported before
the check (``from diffgesture_lite.metrics import frechet_distance``) is caught as well as an
attribute; the checkers' own references are built inside the checkers, out of an answer's reach.
An error the answer raises itself (a TypeError, say) reaches the student unchanged: it is theirs.
Checkers draw their random inputs from their own seeded generators and leave torch's global RNG
alone.

The files: ``checking.py`` holds what every checker shares (the registry :data:`EXERCISES`,
:func:`check`, the watch, the comparisons that say what was expected); ``ex01.py`` ... ``ex08.py``
hold one notebook's checkers each, beside its worked solutions in ``notebooks/solutions/exNN.py``.
"""

from . import ex01, ex02, ex03, ex04, ex05, ex06, ex07, ex08  # noqa: F401  (each registers its checkers)
from .checking import EXERCISES, NOTEBOOKS, Exercise, check, get_exercise, list_exercises

__all__ = ["Exercise", "EXERCISES", "NOTEBOOKS", "check", "list_exercises", "get_exercise"]
