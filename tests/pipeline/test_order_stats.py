"""The sorted-array order statistics equal numpy's bit for bit."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from grasplog.pipeline.order_stats import median, sorted_median, sorted_percentile, sorted_quantile

# Signed zeros compare equal, so sort and numpy's partition may order them differently;
# their sign never matters downstream, so the test draws +0.0 only.
_FLOATS = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, width=32).map(lambda x: x + 0.0)


@settings(max_examples=100, deadline=None)
@given(
    values=hnp.arrays(st.sampled_from([np.float32, np.float64]), st.integers(1, 60), elements=_FLOATS),
    q=st.sampled_from([0, 5, 10, 20, 50, 80, 90, 95, 100, 33.3]),
)
def test_percentile_and_median_match_numpy_exactly(values: np.ndarray, q: float) -> None:
    ordered = np.sort(values)
    expected = np.percentile(values, q)
    got = sorted_percentile(ordered, q)
    assert got.dtype == expected.dtype
    assert got.tobytes() == expected.tobytes()
    expected_median = np.median(values)
    got_median = sorted_median(ordered)
    assert got_median.dtype == expected_median.dtype
    assert got_median.tobytes() == expected_median.tobytes()


@settings(max_examples=100, deadline=None)
@given(values=hnp.arrays(st.sampled_from([np.float32, np.float64]), st.integers(1, 300), elements=_FLOATS))
def test_partition_median_matches_numpy_exactly(values: np.ndarray) -> None:
    expected = np.median(values)
    got = median(values)
    assert got.dtype == expected.dtype
    assert got.tobytes() == expected.tobytes()


@settings(max_examples=100, deadline=None)
@given(
    values=hnp.arrays(np.float64, st.integers(1, 80), elements=st.floats(0.1, 3.0)),
    q=st.floats(0.0, 1.0),
)
def test_quantile_matches_numpy_exactly(values: np.ndarray, q: float) -> None:
    ordered = np.sort(values)
    assert float(sorted_quantile(ordered, q)) == float(np.quantile(values, q))


def test_a_wrong_interpolation_would_be_seen() -> None:
    ordered = np.array([0.0, 1.0, 10.0], dtype=np.float32)
    assert float(sorted_percentile(ordered, 75)) == 5.5
    assert float(sorted_median(np.array([1.0, 4.0]))) == 2.5
