"""Clocks: monotonic offset to the caller's epoch, virtual clock that never goes back."""

from __future__ import annotations

import pytest

from grasplog.errors import InputError
from grasplog.recorder import Clock, MonotonicClock, SessionInfo, VirtualClock


def test_monotonic_clock_starts_at_the_epoch_and_never_goes_back() -> None:
    clock = MonotonicClock(epoch_ns=1_000_000_000_000)
    first = clock.now_ns()
    assert 1_000_000_000_000 <= first < 1_000_000_000_000 + 1_000_000_000
    assert clock.now_ns() >= first
    assert isinstance(clock, Clock)
    with pytest.raises(InputError):
        MonotonicClock(epoch_ns=-1)


def test_virtual_clock_moves_only_when_told() -> None:
    clock = VirtualClock(5)
    assert clock.now_ns() == 5
    clock.advance(10)
    assert clock.now_ns() == 15
    clock.set(20)
    assert clock.now_ns() == 20
    with pytest.raises(InputError, match="cannot go back"):
        clock.set(19)
    with pytest.raises(InputError):
        clock.advance(-1)
    assert isinstance(clock, Clock)


def test_session_info_round_trips_and_live_gathers_versions() -> None:
    info = SessionInfo(
        start_time_ns=7, host="h", tool_versions=(("a", "1"),), scenario="s", extra=(("k", "v"),)
    )
    assert SessionInfo.from_metadata(info.to_metadata()) == info
    live = SessionInfo.live(scenario="x")
    assert live.start_time_ns > 0
    assert dict(live.tool_versions)["mcap"]
