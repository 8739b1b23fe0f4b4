"""Stages registered by stable name, each with a frozen, validated config dataclass.

A stage *slot* is one step of the chain (``segment``, ``classify``, ``refine``,
``depth``, ``grasp``, ``locate``, ``plan``); an *implementation* is a registered
class for a slot (``segment.classical``, ``segment.learned``, ...). The pipeline
config names one implementation per slot and its parameters.

Register with::

    @dataclass(frozen=True)
    class ClassicalSegmentConfig:
        min_area_px: int = 200
        '''Smallest instance kept (px).'''

    @register("segment", "classical", ClassicalSegmentConfig)
    class ClassicalSegmenter:
        def __init__(self, config: ClassicalSegmentConfig, context: StageContext) -> None: ...

Field docs are the attribute docstrings (or ``field(metadata={"help": ...})``); they
become the comments of ``grasplog config``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Final, TypeVar

from grasplog.errors import ConfigError

__all__ = [
    "ABSENT",
    "SLOTS",
    "StageContext",
    "StageInfo",
    "get_stage",
    "implementations",
    "register",
]

#: Field metadata key: the value a parameter takes in a config recorded before the
#: parameter existed (what the stage did then), when that is not its default.
#: :func:`grasplog.pipeline.config.complete_recorded` fills it in, so that a session
#: replays as it was recorded.
ABSENT: Final = "absent"

#: The slots of the chain, in execution order.
SLOTS: Final = ("segment", "classify", "refine", "depth", "grasp", "locate", "plan")


@dataclass(frozen=True, slots=True)
class StageContext:
    """What every stage may know besides its own config: run-wide settings.

    Attributes:
        seed: The pipeline's seed; a stage that needs randomness derives its own
            ``np.random.default_rng((seed, stage_index))``.
        threads: Thread count for OpenCV and torch (pinned; outputs depend on it).
        deterministic: Ask torch for deterministic algorithms.
        robot: Name of the arm model (``tm5_900``, ``open_manipulator_p``...).
    """

    seed: int = 0
    threads: int = 1
    deterministic: bool = True
    robot: str = "tm5_900"


@dataclass(frozen=True, slots=True)
class StageInfo:
    """A registered implementation of a slot."""

    slot: str
    name: str
    config_cls: type[Any]
    factory: Callable[..., Any]
    summary: str
    linked: Mapping[str, Callable[[Any], Mapping[str, Any]]] = dataclasses.field(default_factory=dict)
    """Per parameter, the values of other parameters that go with a new value of it
    (``segment.learned``'s ``weights`` → the decoding those weights were tuned with)."""


_REGISTRY: dict[tuple[str, str], StageInfo] = {}

_T = TypeVar("_T", bound=Callable[..., Any])


def register(
    slot: str,
    name: str,
    config_cls: type[Any],
    *,
    linked: Mapping[str, Callable[[Any], Mapping[str, Any]]] | None = None,
) -> Callable[[_T], _T]:
    """Class decorator: register ``cls(config, context)`` as ``slot.name``.

    ``linked`` maps a parameter to a function giving the parameters that go with each of
    its values: when a config layer changes that parameter, those values replace what the
    lower layers gave (the layer's own values still win). See
    :func:`grasplog.pipeline.config.resolve_config`.
    """
    if slot not in SLOTS:
        msg = f"unknown stage slot {slot!r}; slots are {', '.join(SLOTS)}"
        raise ConfigError(msg)
    if not dataclasses.is_dataclass(config_cls):
        msg = f"the config of {slot}.{name} must be a frozen dataclass, got {config_cls!r}"
        raise ConfigError(msg)

    def deco(cls: _T) -> _T:
        key = (slot, name)
        if key in _REGISTRY and _REGISTRY[key].factory is not cls:
            msg = f"{slot}.{name} is registered twice ({_REGISTRY[key].factory!r} and {cls!r})"
            raise ConfigError(msg)
        doc = (getattr(cls, "__doc__", "") or "").strip().splitlines()
        _REGISTRY[key] = StageInfo(
            slot=slot,
            name=name,
            config_cls=config_cls,
            factory=cls,
            summary=doc[0] if doc else "",
            linked=dict(linked or {}),
        )
        return cls

    return deco


def _ensure_loaded() -> None:
    # Importing the stage modules registers them; torch-backed stages register
    # lightweight shells that import torch only when built.
    from grasplog.pipeline import stages  # noqa: F401


def get_stage(slot: str, name: str) -> StageInfo:
    """The registered implementation ``slot.name``."""
    _ensure_loaded()
    info = _REGISTRY.get((slot, name))
    if info is None:
        known = ", ".join(sorted(n for s, n in _REGISTRY if s == slot)) or "none"
        msg = f"no {slot} stage named {name!r}; registered {slot} stages: {known}"
        raise ConfigError(msg)
    return info


def implementations(slot: str) -> tuple[StageInfo, ...]:
    """Every implementation registered for ``slot``, sorted by name."""
    _ensure_loaded()
    return tuple(sorted((i for (s, _), i in _REGISTRY.items() if s == slot), key=lambda i: i.name))
