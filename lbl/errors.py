"""The one error hierarchy of lbl.

Every error a user can cause is an :class:`LblError`. Its message says what went wrong, where
(file and line, record, topic or stamp) and, where it helps, what to do. The command line prints
it as one line and exits with status 1; anything else escaping is a bug.
"""

from __future__ import annotations


class LblError(Exception):
    """Base of every error a user can cause.

    Attributes:
        exit_code: the command line's exit status for it (1; usage mistakes 2).

    Args:
        message: what went wrong, one sentence without a trailing full stop.
        where: the place: ``file:line``, ``file: topic /x, stamp 123``, record number, …
        hint: what to do about it, optional.
    """

    exit_code = 1

    def __init__(self, message: str, *, where: str | None = None, hint: str | None = None) -> None:
        self.message = message
        self.where = where
        self.hint = hint
        super().__init__(self.one_line())

    def one_line(self) -> str:
        """The error as the single line the command line prints.

        >>> LblError("no such sensor 'x'", where="drive.csv:12", hint="check --config").one_line()
        "drive.csv:12: no such sensor 'x' (check --config)"
        """
        text = f"{self.where}: {self.message}" if self.where else self.message
        return f"{text} ({self.hint})" if self.hint else text


class InputError(LblError):
    """A drive log or other input file is malformed or inconsistent."""


class FormatError(LblError):
    """A map or dataset file is not of the format it claims, or is damaged."""


class ConfigError(LblError):
    """The vehicle/algorithm configuration is invalid."""


class MapError(LblError):
    """A map is unusable for the requested operation (empty, wrong frame, …)."""


class LocalisationError(LblError):
    """Localisation cannot run or was given inconsistent inputs."""


class UnknownFormatError(FormatError):
    """A file name whose extension names no format lbl reads or writes (a usage mistake:
    exit status 2)."""

    exit_code = 2


class UsageError(LblError):
    """The command was called wrongly: options that contradict each other, an output that would
    overwrite an input (exit status 2, as click's usage errors)."""

    exit_code = 2
