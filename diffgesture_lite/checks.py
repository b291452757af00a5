"""Checks and error types shared by several modules, in a leaf module that imports nothing of the
package (so that the modules using them need not import each other).

Each error is a ``ValueError``: raised before any work for a setting or a state that cannot be
used, so the command line can report it as the user's mistake (exit status 2, one line).
"""

from __future__ import annotations

__all__ = ["TrainSetupError"]


class TrainSetupError(ValueError):
    """A run that cannot start: a bad argument, or a state that cannot continue this run. Raised
    before the first step (the command line reports it as the user's mistake)."""
