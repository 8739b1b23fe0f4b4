"""The pytest plugin grasplog ships (entry point ``pytest11: grasplog``).

It gives every test suite, grasplog's own included, one way to regression-test a
pipeline against goldens:

- the fixture ``assert_replay_matches(session, *, golden=None, tolerances=None)``
  replays ``session`` (a session file or a golden folder) with its stored config and
  diffs the replay against ``golden`` (default: the session itself, i.e. its own
  recorded outputs). Out of tolerance, missing or extra messages fail the test with the
  per-topic table and the first divergence; a drift within tolerance (bytes differ,
  every field within its rule) passes with a :class:`GoldenDriftWarning`.
- ``pytest --update-goldens`` makes the same call rewrite the golden from its own input
  instead (through :func:`grasplog.replay.golden.accept_golden`, the path
  ``grasplog golden accept`` takes), refusing when the input hash changed unless
  ``--force-goldens`` is given too.

Importing this module imports neither the pipeline nor the recorder; they load when the
fixture is first called.
"""

from __future__ import annotations

import tempfile
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest

if TYPE_CHECKING:
    from grasplog.replay.diff import DiffReport

__all__ = [
    "GoldenDriftWarning",
    "GoldenMismatchError",
    "assert_replay_matches",
    "pytest_addoption",
]


class GoldenDriftWarning(UserWarning):
    """A replay differs from its golden in bytes but stays within tolerance."""


class GoldenMismatchError(AssertionError):
    """A replay is out of tolerance against its golden; ``report`` is the diff."""

    def __init__(self, message: str, report: DiffReport) -> None:
        super().__init__(message)
        self.report = report


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("grasplog", "grasplog goldens")
    group.addoption(
        "--update-goldens",
        action="store_true",
        default=False,
        help="rewrite goldens from their own inputs instead of checking them (shows each diff)",
    )
    group.addoption(
        "--force-goldens",
        action="store_true",
        default=False,
        help="with --update-goldens: accept even when a golden's input hash changed",
    )


def assert_replay_matches(
    session: str | Path,
    *,
    golden: str | Path | None = None,
    tolerances: str | Path | None = None,
    update: bool = False,
    force: bool = False,
) -> DiffReport | None:
    """Replay ``session`` and assert it matches ``golden`` (default: ``session`` itself).

    ``session`` and ``golden`` are session files or golden folders; ``tolerances``
    defaults to the golden's ``tolerances.toml`` (then the documented defaults). With
    ``update`` the golden is rewritten from the replay instead (``force`` accepts a
    changed input) and the diff that was shown is returned. Raises
    :class:`GoldenMismatchError` when out of tolerance; warns :class:`GoldenDriftWarning` on
    drift within tolerance.
    """
    from grasplog.replay.diff import diff_sessions, session_path
    from grasplog.replay.engine import ReplayEngine
    from grasplog.replay.golden import GOLDEN_COMPRESSION, accept_golden, golden_name, golden_paths

    target = Path(golden) if golden is not None else Path(session)
    paths = golden_paths(target)
    policy = tolerances if tolerances is not None else paths.policy()
    source = session_path(session)
    with tempfile.TemporaryDirectory(prefix="grasplog-replay-") as tmp:
        out = Path(tmp) / f"{golden_name(golden_paths(source))}.replay.mcap"
        with ReplayEngine(source, compression=GOLDEN_COMPRESSION if update else None) as engine:
            engine.run(out)
        if update:
            return accept_golden(out, target, force=force, tolerances=policy).diff
        report = diff_sessions(paths.session if paths.exists else target, out, tolerances=policy)
    if not report.ok:
        raise GoldenMismatchError(
            f"replay of {source} does not match golden {target}:\n{report.table()}", report
        )
    if report.drifted:
        drifted = ", ".join(f"{t.topic} ({t.drifted})" for t in report.topics if t.drifted and not t.ignored)
        warnings.warn(
            GoldenDriftWarning(
                f"replay of {source} drifted from golden {target} within tolerance on {drifted}; "
                "accept it with pytest --update-goldens if the change is intended"
            ),
            stacklevel=2,
        )
    return report


@pytest.fixture(name="assert_replay_matches")
def _assert_replay_matches_fixture(request: pytest.FixtureRequest) -> Callable[..., Any]:
    """``assert_replay_matches(session, *, golden=None, tolerances=None)`` honouring --update-goldens."""
    update = bool(request.config.getoption("--update-goldens", default=False))
    force = bool(request.config.getoption("--force-goldens", default=False))

    def check(
        session: str | Path, *, golden: str | Path | None = None, tolerances: str | Path | None = None
    ) -> DiffReport | None:
        return assert_replay_matches(
            session, golden=golden, tolerances=tolerances, update=update, force=force
        )

    return check
