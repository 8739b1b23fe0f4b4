"""Chunk compression settings and the per-topic defaults the writer picks.

Defaults were picked from measurements (DESIGN.md §8, benchmarks/record_throughput.py on
this machine): lz4 gains nothing on sensor RGB (ratio 1.00) and zstd-1 only 1.07 for
2.8 ms a 1280×720 frame, so colour stays raw; depth compresses 1.6-2× with zstd-1 at
1.8 ms a frame (zstd-3 costs twice that for 2×); instance masks are mostly zeros;
small topics are cheap at any level, so they get zstd-3.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from importlib import metadata as importlib_metadata
from typing import Final

from grasplog import topics
from grasplog.errors import ConfigError
from grasplog.recorder.mcap_file import Codec

__all__ = [
    "DEFAULT_TOPIC_COMPRESSION",
    "SMALL_TOPIC_COMPRESSION",
    "Compression",
    "default_compression_for",
    "library_id",
]

_LEVELS: Final = {"none": (0, 0), "lz4": (0, 16), "zstd": (-7, 22)}


@dataclass(frozen=True, slots=True)
class Compression:
    """Chunk compression of a topic: ``none``, ``lz4`` or ``zstd`` at ``level``."""

    codec: Codec = "zstd"
    level: int = 1

    def __post_init__(self) -> None:
        if self.codec not in _LEVELS:
            msg = f"compression must be none, lz4 or zstd, got {self.codec!r}"
            raise ConfigError(msg)
        low, high = _LEVELS[self.codec]
        if self.codec == "none":
            object.__setattr__(self, "level", 0)
        elif not low <= self.level <= high:
            msg = f"{self.codec} levels run from {low} to {high}, got {self.level}"
            raise ConfigError(msg)

    @classmethod
    def parse(cls, text: str) -> Compression:
        """``none``, ``lz4``, ``lz4-3``, ``zstd`` (level 1) or ``zstd-5``."""
        name, _, level = text.strip().lower().partition("-")
        try:
            return cls(name, int(level) if level else (0 if name != "zstd" else 1))  # type: ignore[arg-type]
        except ValueError as err:
            msg = f"a compression is none, lz4[-LEVEL] or zstd[-LEVEL], got {text!r}"
            raise ConfigError(msg) from err

    @property
    def key(self) -> str:
        """``zstd-1``, ``lz4-0``, ``none``: the chunk group of topics sharing this setting."""
        return "none" if self.codec == "none" else f"{self.codec}-{self.level}"


#: Per-topic defaults (see the module docstring).
DEFAULT_TOPIC_COMPRESSION: Final[Mapping[str, Compression]] = {
    topics.COLOR_IMAGE: Compression("none"),
    topics.BACKGROUND: Compression("none"),
    topics.COLOR_COMPRESSED: Compression("none"),
    topics.DEPTH_IMAGE: Compression("zstd", 1),
    topics.INSTANCES: Compression("zstd", 1),
    topics.REFINED: Compression("zstd", 1),
}
SMALL_TOPIC_COMPRESSION: Final = Compression("zstd", 3)


def default_compression_for(topic: str) -> Compression:
    """The default of ``topic`` (a ``/ground_truth`` mirror takes its base topic's)."""
    prefix = topics.GROUND_TRUTH_PREFIX + "/"
    base = topic[len(topics.GROUND_TRUTH_PREFIX) :] if topic.startswith(prefix) else topic
    return DEFAULT_TOPIC_COMPRESSION.get(base, SMALL_TOPIC_COMPRESSION)


def library_id() -> str:
    """The MCAP header's library string: grasplog and mcap versions."""
    try:
        mcap_version = importlib_metadata.version("mcap")
    except importlib_metadata.PackageNotFoundError:  # pragma: no cover - mcap is a dependency
        mcap_version = "unknown"
    from grasplog import __version__

    return f"grasplog/{__version__}; mcap-python/{mcap_version}"
