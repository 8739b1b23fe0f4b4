"""grasplog.replay: the session reader, info and recover."""

from __future__ import annotations

from grasplog.replay.info import describe_session
from grasplog.replay.reader import Message, SessionAttachment, SessionReader, TopicSummary
from grasplog.replay.recover import RecoverReport, recover_session

__all__ = [
    "Message",
    "RecoverReport",
    "ReplayEngine",
    "SessionAttachment",
    "SessionReader",
    "TopicSummary",
    "accept_golden",
    "describe_session",
    "diff_sessions",
    "recover_session",
    "replay_session",
]

# The replay engine, the diff and goldens load on first use (they import the pipeline;
# this package is imported by grasplog's pytest plugin in every pytest run).
_LAZY = {
    "ReplayEngine": "grasplog.replay.engine",
    "replay_session": "grasplog.replay.engine",
    "diff_sessions": "grasplog.replay.diff",
    "accept_golden": "grasplog.replay.golden",
}


def __getattr__(name: str) -> object:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(name)
    import importlib

    return getattr(importlib.import_module(module), name)
