"""Profile errors: every problem found, each naming its file, line, key path and reason."""

from __future__ import annotations

from dataclasses import dataclass

from coachd.errors import ParameterError


@dataclass(frozen=True)
class Problem:
    file: str  # the profile file, or "--set" for a command-line override
    path: str  # dotted key path, list items as [i]; "" for the whole file
    reason: str
    line: int | None = None

    def __str__(self) -> str:
        where = f"{self.file}:{self.line}" if self.line else self.file
        return f"{where}: {self.path}: {self.reason}" if self.path else f"{where}: {self.reason}"


class ProfileError(ParameterError):
    """A profile could not be loaded: one entry per problem, all of them at once."""

    def __init__(self, problems: list[Problem]):
        self.problems = tuple(problems)
        n = len(problems)
        head = f"{n} problem{'s' if n != 1 else ''} in the profile"
        super().__init__("\n".join([head, *(f"  {p}" for p in problems)]))
