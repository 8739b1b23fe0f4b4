"""Progress bars for long work: on stderr, only when it is a terminal."""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from typing import TypeVar

__all__ = ["progress"]

_T = TypeVar("_T")


def progress(
    items: Iterable[_T],
    *,
    total: int | None = None,
    desc: str = "",
    unit: str = "it",
    enabled: bool | None = None,
    initial: int = 0,
) -> Iterator[_T]:
    """Wrap ``items`` in a tqdm bar on stderr (auto-disabled when stderr is not a TTY).

    ``enabled=False`` forces it off (library callers and tests); ``None`` decides by TTY.
    ``initial`` is work already done (a resumed run), counted in the bar and its total.
    """
    from tqdm import tqdm

    disable = None if enabled is None else not enabled
    yield from tqdm(
        items,
        total=total,
        desc=desc,
        unit=unit,
        disable=disable,
        leave=False,
        dynamic_ncols=True,
        initial=initial,
    )
