"""The low-level MCAP reading helpers: the fast CRC-32 must be zlib's CRC-32 exactly."""

from __future__ import annotations

import zlib

from hypothesis import given
from hypothesis import strategies as st

from grasplog.replay import mcap_scan


@given(
    data=st.binary(max_size=4096),
    start=st.integers(min_value=0, max_value=2**32 - 1),
    cut=st.integers(0, 4096),
)
def test_crc32_is_zlib_crc32(data: bytes, start: int, cut: int) -> None:
    assert mcap_scan._crc32(data, start) == zlib.crc32(data, start)
    view = memoryview(data)[min(cut, len(data)) :]
    assert mcap_scan._crc32(view, 0) == zlib.crc32(view)
    # Continuing from a prefix's CRC gives the whole buffer's CRC (the summary check relies on it).
    head, tail = data[: len(data) // 2], data[len(data) // 2 :]
    assert mcap_scan._crc32(tail, mcap_scan._crc32(head, 0)) == zlib.crc32(data)


def test_crc32_uses_isal_when_installed() -> None:
    from isal import isal_zlib

    assert mcap_scan._crc32 is isal_zlib.crc32
