"""grasplog.replay: the session reader, info and recover."""

from __future__ import annotations

from grasplog.replay.info import describe_session
from grasplog.replay.reader import Message, SessionAttachment, SessionReader, TopicSummary
from grasplog.replay.recover import RecoverReport, recover_session

__all__ = [
    "Message",
    "RecoverReport",
    "SessionAttachment",
    "SessionReader",
    "TopicSummary",
    "describe_session",
    "recover_session",
]
