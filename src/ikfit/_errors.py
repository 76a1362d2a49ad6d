"""The one exception type ikfit raises for bad input, and its warning type."""

from __future__ import annotations


class IkfitError(Exception):
    """Bad input a user can act on: a file, a line or field, and what was expected.

    Every reader, the config loader and the pipeline raise this (never a bare ``Exception``);
    the CLI prints ``str(error)`` as one line and exits with code 2.
    """

    def __init__(self, message: str, *, path: object = None, line: int | None = None):
        self.path = None if path is None else str(path)
        self.line = line
        where = ""
        if self.path is not None:
            where = f"{self.path}"
            if line is not None:
                where += f":{line}"
            where += ": "
        super().__init__(where + message)


class IkfitWarning(UserWarning):
    """Something a user should know (missing markers, a frame count off by one), not fatal."""
