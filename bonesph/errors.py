"""The one exception type users see for bad input.

Every problem a user can fix (a wrong file, a missing voxel size, an impossible geometry)
raises :class:`InputError` with the problem and the fix. The CLI prints both and exits
with code 2; Python callers can catch it.
"""

from __future__ import annotations

__all__ = ["InputError", "SolverError", "EXIT_INPUT_ERROR"]

EXIT_INPUT_ERROR = 2


class InputError(ValueError):
    """Bad input, with a message naming the problem and a hint naming the fix.

    Args:
        problem: what is wrong, naming the file, option or value.
        fix: what the user should do about it.
    """

    def __init__(self, problem: str, fix: str = "") -> None:
        self.problem = problem
        self.fix = fix
        super().__init__(problem if not fix else f"{problem}\n  fix: {fix}")


class SolverError(RuntimeError):
    """The run cannot go on: NaN, escaping particles, an unstable time step, a loading
    phase that cannot end (also importable from bonesph.sph.solver)."""
