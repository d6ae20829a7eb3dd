"""The input errors (light: no YAML, no pydantic, so that every command can catch them cheaply)."""

from __future__ import annotations

from dataclasses import dataclass

from qpmpc.errors import QpmpcError


@dataclass(frozen=True)
class Problem:
    """One thing wrong with an input file.

    Attributes:
        file: the file as the user named it (or ``builtin:<name>``).
        field: path of the field, e.g. ``thrusters[2].f_max``; ``(file)`` for problems with the
            file itself (unreadable, not YAML), ``(top level)`` for its overall structure.
        message: what is wrong.
    """

    file: str
    field: str
    message: str

    def format(self) -> str:
        return f"error: {clean(self.file, 300)}: {clean(self.field, 200)}: {clean(self.message, 500)}"


class InputError(QpmpcError):
    """Invalid input: one or more :class:`Problem` (exit status 2 at the command line)."""

    def __init__(self, problems):
        self.problems = list(problems)
        super().__init__(self.format())

    def format(self) -> str:
        """One ``error: <file>: <field path>: <what is wrong>`` line per problem."""
        return "\n".join(p.format() for p in self.problems)


def clean(text, limit: int) -> str:
    """One printable line: control characters escaped, long texts shortened, never empty."""
    s = "".join(c if c.isprintable() else c.encode("unicode_escape").decode("ascii") for c in str(text))
    if len(s) > limit:
        s = s[: limit - 3] + "..."
    return s or "''"
