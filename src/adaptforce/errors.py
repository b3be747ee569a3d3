"""The project's exceptions.

A :class:`InputError` means the user gave us something we cannot use (a file, a key, a value).
The CLI turns it into a one-line message and exit status 2, with no traceback.
"""

from __future__ import annotations


class AdaptforceError(Exception):
    """Base class of every error this package raises on purpose."""


class InputError(AdaptforceError, ValueError):
    """Bad user input: a file that is missing or malformed, a key or value out of range.

    The message must name the offending file, key or value, on one line.
    """


class ArtifactError(InputError):
    """An artifact (CSV, JSON, NPZ) is missing fields, has the wrong schema, or is corrupt."""


class RobotError(AdaptforceError):
    """A robot backend failed: lost connection, protective stop, refused command."""


class ProtocolViolation(AdaptforceError):
    """A robot backend does not honour the robot protocol (raised by the protocol checker)."""


class OutputError(AdaptforceError):
    """An output file could not be written (folder gone, disk full, permissions changed).

    Attributes
    ----------
    path : str
        Where the file should have gone.
    rescued : str or None
        Where its content was kept instead, or None when no place could take it.
    """

    def __init__(self, message: str, *, path: str, rescued: str | None) -> None:
        super().__init__(message)
        self.path = path
        self.rescued = rescued


class Interrupted(AdaptforceError):
    """The user stopped a command (Ctrl-C); the message says what of the finished work was kept.

    The CLI prints it as one line and exits with status 130, as for SIGINT.
    """
