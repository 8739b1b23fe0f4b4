"""Rerun views of a session or of a diff (rerun is imported only when a view is made)."""

from __future__ import annotations

__all__ = ["save_diff_view", "view_session"]


def __getattr__(name: str) -> object:
    if name == "view_session":
        from grasplog.view.session import view_session

        return view_session
    if name == "save_diff_view":
        from grasplog.view.diffview import save_diff_view

        return save_diff_view
    raise AttributeError(name)
