"""Errors a user can act on.

Every error raised for bad input carries what a TD needs to find the problem: the file, the
prim path and the attribute. The command line prints ``str(error)`` as one line and exits
non-zero, never a traceback.
"""

from __future__ import annotations


class UsdHairError(Exception):
    """Base class: bad input or an environment problem, reported as one line."""

    def __init__(
        self, message: str, *, file: str | None = None, prim: str | None = None, attribute: str | None = None
    ):
        self.message = message
        self.file = file
        self.prim = prim
        self.attribute = attribute
        super().__init__(self.format())

    def format(self) -> str:
        where = [part for part in (self.file, self.prim) if part]
        location = ":".join(where)
        if self.attribute:
            location = f"{location}.{self.attribute}" if location else self.attribute
        return f"{location}: {self.message}" if location else self.message


class StageError(UsdHairError):
    """The stage cannot be opened or is not USD."""


class SceneError(UsdHairError):
    """The stage opened but holds something the renderer cannot use."""


class ValidationFailed(UsdHairError):
    """The stage has validation errors and the render was refused."""

    def __init__(self, message: str, findings=(), **where):
        self.findings = list(findings)
        super().__init__(message, **where)


class OutputError(UsdHairError):
    """An output file could not be written (nothing was replaced)."""


class UsageError(Exception):
    """A bad combination of options (exit code 2); raised by the command line and by the
    render pipeline, which checks its options before rendering."""
