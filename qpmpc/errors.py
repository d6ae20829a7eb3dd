"""The project's exception tree.

Every error the library raises on purpose derives from :class:`QpmpcError`. Messages name the
field, the value and what was expected, so a caller (or the file loader in ``sim``) can turn them
into one precise line for the user.
"""

from __future__ import annotations


class QpmpcError(Exception):
    """Root of every deliberate error raised by qpmpc, safety and sim."""


class InvalidModelError(QpmpcError, ValueError):
    """A value object (vehicle, station body, inspection point, ...) was given bad data.

    Attributes:
        field: dotted path of the offending field relative to the object, e.g. ``"inertia"``
            or ``"thrusters[3].f_max"``.
        problem: what is wrong, in words, quoting the value.
    """

    def __init__(self, field: str, problem: str):
        self.field = field
        self.problem = problem
        super().__init__(f"{field}: {problem}")

    def prefixed(self, prefix: str) -> "InvalidModelError":
        """The same error with ``prefix`` put in front of the field path."""
        if not prefix:
            return self
        sep = "" if self.field.startswith("[") else "."
        return InvalidModelError(f"{prefix}{sep}{self.field}" if self.field else prefix, self.problem)


class ShapeError(QpmpcError, ValueError):
    """An array passed to a method had the wrong shape or non-finite entries."""


class SolverError(QpmpcError, RuntimeError):
    """A QP backend could not be set up (not raised for an unsolved QP: see SolveStatus)."""


class InvalidArgumentError(QpmpcError, ValueError):
    """A public function or method of the library was called with a bad argument (wrong type,
    shape, non-finite or out-of-range value, time going backwards, ...).

    Attributes:
        argument: the argument's name, e.g. ``"t"``, ``"x"`` or ``"MPCSettings.horizon"``.
        problem: what is wrong, in words, quoting the value.
    """

    def __init__(self, argument: str, problem: str):
        self.argument = argument
        self.problem = problem
        super().__init__(f"{argument}: {problem}")
