"""The exception hierarchy: one base class, one subclass per part.

Every error says what was expected, what was received and how to fix it, in one
sentence built into a variable and raised. Data that a caller may act on is kept as
attributes.
"""

from __future__ import annotations

__all__ = [
    "ArmLinkError",
    "CalibrationError",
    "ConfigError",
    "DatasetError",
    "FormatVersionError",
    "GoldenError",
    "GrasplogError",
    "InputError",
    "ModelError",
    "PipelineError",
    "ReplayError",
    "SafetyError",
    "SessionReadError",
    "SessionWriteError",
    "SourceError",
    "TopicError",
]


class GrasplogError(Exception):
    """Base class of every error grasplog raises on purpose."""

    #: Exit code the CLI uses for this error (DESIGN.md §3: 2 = unusable input).
    exit_code: int = 2


class InputError(GrasplogError):
    """A file, argument or value given by the user is unusable."""


class ConfigError(GrasplogError):
    """A pipeline config is invalid: unknown key, wrong type, out of range."""


class TopicError(GrasplogError):
    """A message cannot be encoded or decoded for its topic."""


class SessionWriteError(GrasplogError):
    """The session writer could not write; the file holds what was kept.

    Attributes:
        path: The session file.
        kept_messages: How many messages the file holds (recoverable).
    """

    def __init__(self, message: str, *, path: str = "", kept_messages: int = 0) -> None:
        super().__init__(message)
        self.path = path
        self.kept_messages = kept_messages


class SessionReadError(GrasplogError):
    """A session file is corrupt, truncated beyond use, or not a session."""


class FormatVersionError(SessionReadError):
    """A session was written by a newer major format version."""


class PipelineError(GrasplogError):
    """A pipeline stage failed on its input."""


class CalibrationError(GrasplogError):
    """A calibration cannot be solved or is missing what a stage needs."""


class SafetyError(GrasplogError):
    """An arm command was refused by the safety envelope."""


class ArmLinkError(GrasplogError):
    """The arm link failed: timeout, rejected datagram, protocol mismatch."""


class SourceError(GrasplogError):
    """A frame source cannot deliver: no camera, unreadable folder."""


class ReplayError(GrasplogError):
    """A replay cannot run on the given session."""


class GoldenError(GrasplogError):
    """A golden cannot be accepted or updated (input hash mismatch, ...)."""


class ModelError(GrasplogError):
    """A model file is missing, corrupt or does not match its recorded hash."""


class DatasetError(GrasplogError):
    """A dataset cannot be generated, read or exported."""
