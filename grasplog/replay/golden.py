"""Goldens: accepted replays, with the hash of the input and config they were made from.

A golden is a session (usually a replay) whose stage outputs are accepted as right. On
disk it is either a folder::

    tests/golden/<scenario>/
        golden.mcap        the accepted session: inputs and the accepted stage outputs
        golden.json        its record: input hash, config hash and config, provenance
        tolerances.toml    (optional) the policy it is checked with
        PROVENANCE.md      (optional) how its input was made

or a file ``NAME.mcap`` with ``NAME.golden.json`` (and ``NAME.tolerances.toml``) beside it.

Because a replay copies its inputs, the golden session is also the input its next replay
starts from: ``check_golden`` replays it and diffs the result against it, and
``update_golden`` (``pytest --update-goldens``) replays it and accepts the result
through :func:`accept_golden`, the path ``grasplog golden accept`` takes too: it shows
the diff first and refuses to overwrite a golden whose recorded input hash differs from
the new one unless forced, so a golden is never regenerated from a different input by
accident.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from dataclasses import asdict, dataclass, field
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any, Final

from grasplog.errors import GoldenError, InputError
from grasplog.replay.diff import DiffReport, config_differences, diff_sessions
from grasplog.replay.identity import InputHasher

__all__ = [
    "GOLDEN_COMPRESSION",
    "GOLDEN_RECORD",
    "GOLDEN_SESSION",
    "GOLDEN_TOLERANCES",
    "AcceptResult",
    "GoldenPaths",
    "GoldenRecord",
    "accept_golden",
    "check_golden",
    "golden_name",
    "golden_paths",
    "read_record",
    "session_record",
    "update_golden",
]

GOLDEN_SESSION: Final = "golden.mcap"
GOLDEN_RECORD: Final = "golden.json"
GOLDEN_TOLERANCES: Final = "tolerances.toml"
_RECORD_FORMAT: Final = 1


def _golden_compression() -> Any:
    from grasplog.recorder.writer import Compression

    return Compression("zstd", 19)


#: Chunk compression of golden sessions (small in the repository; messages unchanged).
GOLDEN_COMPRESSION: Final = _golden_compression()
#: Distributions whose versions a golden records (constraints.txt pins them for make test).
_PINNED: Final = ("grasplog", "numpy", "opencv-python-headless", "mcap", "rosbags", "pin", "torch")


@dataclass(frozen=True, slots=True)
class GoldenPaths:
    """Where a golden's files are (``tolerances`` may not exist)."""

    session: Path
    record: Path
    tolerances: Path

    @property
    def exists(self) -> bool:
        return self.session.is_file()

    def policy(self) -> Path | None:
        """The golden's own tolerance policy, when it has one."""
        return self.tolerances if self.tolerances.is_file() else None


def golden_name(paths: GoldenPaths) -> str:
    """A golden's name: its folder's (``tests/golden/NAME/``) or its file's stem (``NAME.mcap``)."""
    return paths.session.parent.name if paths.session.name == GOLDEN_SESSION else paths.session.stem


def golden_paths(golden: str | Path) -> GoldenPaths:
    """The files of a golden named by its folder or by its ``.mcap`` file."""
    p = Path(golden)
    if p.suffix == ".mcap":
        stem = p.with_suffix("")
        return GoldenPaths(p, Path(f"{stem}.golden.json"), Path(f"{stem}.tolerances.toml"))
    return GoldenPaths(p / GOLDEN_SESSION, p / GOLDEN_RECORD, p / GOLDEN_TOLERANCES)


@dataclass(frozen=True, slots=True)
class GoldenRecord:
    """What a golden records about itself (``golden.json``).

    Attributes:
        input_sha256: Hash of its input messages (topic, log time, bytes; total order).
        config_sha256: Hash of the resolved pipeline config its outputs were made with.
        config: That config (canonical form, as a mapping).
        messages: Message count per topic.
        source: File name of the session it was accepted from.
        tool_versions: Versions of the pinned dependencies when it was accepted.
    """

    input_sha256: str
    config_sha256: str
    config: dict[str, Any] | None
    messages: dict[str, int]
    source: str = ""
    tool_versions: dict[str, str] = field(default_factory=dict)
    format: int = _RECORD_FORMAT

    def to_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=True, indent=2) + "\n"


def read_record(path: str | Path) -> GoldenRecord:
    """Parse a ``golden.json`` (GoldenError when it is malformed)."""
    p = Path(path)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
        return GoldenRecord(
            input_sha256=str(data["input_sha256"]),
            config_sha256=str(data["config_sha256"]),
            config=data.get("config"),
            messages={str(k): int(v) for k, v in data.get("messages", {}).items()},
            source=str(data.get("source", "")),
            tool_versions={str(k): str(v) for k, v in data.get("tool_versions", {}).items()},
            format=int(data.get("format", _RECORD_FORMAT)),
        )
    except FileNotFoundError as err:
        msg = f"golden record {p} does not exist; accept the golden with `grasplog golden accept`"
        raise GoldenError(msg) from err
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as err:
        msg = f"golden record {p} is malformed ({type(err).__name__}: {err}); re-accept the golden"
        raise GoldenError(msg) from err


def _tool_versions() -> dict[str, str]:
    out = {}
    for name in _PINNED:
        try:
            out[name] = importlib_metadata.version(name)
        except importlib_metadata.PackageNotFoundError:
            continue
    return out


def session_record(session: str | Path) -> GoldenRecord:
    """The record a golden made from ``session`` would carry (reads the whole session)."""
    from grasplog.replay.reader import SessionReader

    p = Path(session)
    if not p.is_file():
        msg = f"session {p} does not exist; pass a replay written by `grasplog replay -o`"
        raise InputError(msg)
    hasher = InputHasher()
    counts: dict[str, int] = {}
    with SessionReader(p) as reader:
        for m in reader.messages(decode=False):
            hasher.update(m.topic, m.log_time_ns, m.data)
            counts[m.topic] = counts.get(m.topic, 0) + 1
        config = reader.pipeline_config()
        sha = reader.config_sha256() or ""
    return GoldenRecord(
        input_sha256=hasher.hexdigest(),
        config_sha256=sha,
        config=config,
        messages=dict(sorted(counts.items())),
        source=p.name,
        tool_versions=_tool_versions(),
    )


@dataclass(frozen=True)
class AcceptResult:
    """What :func:`accept_golden` did: the diff it showed, the record it wrote."""

    golden: GoldenPaths
    record: GoldenRecord
    previous: GoldenRecord | None
    diff: DiffReport | None
    forced: bool = False
    #: True when the golden already held these messages, input and config (nothing written).
    unchanged: bool = False

    @property
    def replaced(self) -> bool:
        return self.previous is not None

    def summary(self) -> str:
        lines = []
        if self.diff is not None:
            lines.append(f"diff of the old golden against {self.record.source}:")
            lines.append(self.diff.table())
            lines.append("")
        elif self.previous is None:
            lines.append(f"new golden (nothing to diff against): {self.golden.session}")
        if self.previous is not None:
            changes = config_differences(self.previous.config, self.record.config)
            if changes:
                lines.append("config changes: " + "; ".join(d.describe() for d in changes))
            if self.previous.input_sha256 != self.record.input_sha256:
                lines.append(
                    f"input changed ({self.previous.input_sha256[:12]} -> {self.record.input_sha256[:12]}), accepted with --force"
                )
        total = sum(self.record.messages.values())
        if self.unchanged:
            lines.append(
                f"golden {self.golden.session} already holds these outputs ({total} messages); left unchanged"
            )
            return "\n".join(lines)
        lines.append(
            f"accepted {self.record.source} as {self.golden.session} ({total} messages; "
            f"input {self.record.input_sha256[:12]}, config {self.record.config_sha256[:12] or 'none'}); "
            f"record {self.golden.record}"
        )
        return "\n".join(lines)


def _previous(paths: GoldenPaths) -> GoldenRecord | None:
    if not paths.exists:
        return None
    if paths.record.is_file():
        return read_record(paths.record)
    return session_record(paths.session)


def accept_golden(
    replay: str | Path, golden: str | Path, *, force: bool = False, tolerances: str | Path | None = None
) -> AcceptResult:
    """Make ``replay`` the golden ``golden`` (a folder or an ``.mcap`` path), showing the diff first.

    Refuses (GoldenError) to overwrite a golden made from a different input unless
    ``force``. ``tolerances`` defaults to the golden's own ``tolerances.toml``.
    """
    paths = golden_paths(golden)
    source = Path(replay)
    record = session_record(source)
    previous = _previous(paths)
    diff = None
    if paths.exists:
        if source.resolve() == paths.session.resolve():
            msg = f"{source} already is the golden; replay it (`grasplog replay {source} -o NEW.mcap`) and accept the replay"
            raise GoldenError(msg)
        diff = diff_sessions(paths.session, source, tolerances=tolerances or paths.policy())
    if previous is not None and previous.input_sha256 != record.input_sha256 and not force:
        msg = (
            f"golden {paths.session} was made from input {previous.input_sha256[:12]}, {source} from input "
            f"{record.input_sha256[:12]}: a golden is never regenerated from a different input by accident; "
            "pass --force (pytest --force-goldens) if the new input is intended"
        )
        raise GoldenError(msg)
    if (
        previous is not None
        and diff is not None
        and diff.identical
        and paths.record.is_file()
        and (previous.input_sha256, previous.config_sha256) == (record.input_sha256, record.config_sha256)
    ):
        # Same messages, input and config: keep the files (their bytes differ only in
        # grasplog.timing), so re-accepting never churns a repository.
        return AcceptResult(golden=paths, record=previous, previous=previous, diff=diff, unchanged=True)
    paths.session.parent.mkdir(parents=True, exist_ok=True)
    try:
        _atomic_copy(source, paths.session)
        _atomic_write(paths.record, record.to_json())
    except OSError as err:
        msg = f"cannot write golden {paths.session}: {err.strerror or err}; check the folder is writable"
        raise GoldenError(msg) from err
    return AcceptResult(golden=paths, record=record, previous=previous, diff=diff, forced=force)


def _atomic_copy(source: Path, target: Path) -> None:
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    os.close(fd)
    try:
        shutil.copyfile(source, tmp)
        os.replace(tmp, target)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _atomic_write(target: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.replace(tmp, target)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _verify_record(paths: GoldenPaths) -> GoldenRecord:
    """The golden's record, checked against its session (hashes must describe it)."""
    if not paths.exists:
        msg = f"golden {paths.session} does not exist; make one with `grasplog golden accept REPLAY --as {paths.session.parent}`"
        raise GoldenError(msg)
    recorded = read_record(paths.record)
    actual = session_record(paths.session)
    if recorded.input_sha256 != actual.input_sha256 or recorded.config_sha256 != actual.config_sha256:
        msg = (
            f"{paths.record} does not describe {paths.session} (input {recorded.input_sha256[:12]} vs "
            f"{actual.input_sha256[:12]}, config {recorded.config_sha256[:12]} vs {actual.config_sha256[:12]}): "
            "the session was replaced by hand; re-accept it with `grasplog golden accept`"
        )
        raise GoldenError(msg)
    return recorded


def check_golden(golden: str | Path, *, tolerances: str | Path | None = None) -> DiffReport:
    """Replay a golden's session with its stored config and diff the replay against it."""
    from grasplog.replay.engine import ReplayEngine

    paths = golden_paths(golden)
    _verify_record(paths)
    with tempfile.TemporaryDirectory(prefix="grasplog-golden-") as tmp:
        out = Path(tmp) / "replay.mcap"
        with ReplayEngine(paths.session) as engine:
            engine.run(out)
        return diff_sessions(paths.session, out, tolerances=tolerances or paths.policy())


def update_golden(golden: str | Path, *, force: bool = False) -> AcceptResult:
    """Rewrite a golden from its own input: replay it with its stored config and accept the replay.

    Refuses when the golden's record names another input than its session holds (the
    session was swapped by hand) unless ``force``.
    """
    from grasplog.replay.engine import ReplayEngine

    paths = golden_paths(golden)
    if not paths.exists:
        msg = f"golden {paths.session} does not exist; make one with `grasplog golden accept REPLAY --as {golden}`"
        raise GoldenError(msg)
    with tempfile.TemporaryDirectory(prefix="grasplog-golden-") as tmp:
        out = Path(tmp) / f"{golden_name(paths)}.replay.mcap"
        with ReplayEngine(paths.session, compression=GOLDEN_COMPRESSION) as engine:
            engine.run(out)
        return accept_golden(out, golden, force=force)
