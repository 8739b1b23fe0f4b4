"""Order statistics of small sorted arrays, bit-identical to numpy's and without its overhead.

``np.percentile`` and ``np.median`` cost tens of microseconds of Python per call even on
a dozen values; the classifier and the depth stage call them many times per object.
These functions take a float array already sorted ascending (1-D, no NaN) and return the
same number numpy would, computed the same way (numpy 2's ``linear`` method: the
virtual index ``(n - 1)·q``, then ``a + (b - a)·t``, or ``b - (b - a)·(1 - t)`` for
``t ≥ 0.5``, in the array's own dtype).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = ["median", "sorted_median", "sorted_percentile", "sorted_quantile"]


def sorted_quantile(ordered: npt.NDArray[Any], q: float) -> Any:
    """``np.quantile(ordered, q)`` for an ascending 1-D array and a Python float ``q`` in [0, 1].

    The result is a numpy scalar of the array's dtype (as numpy gives for a Python
    float ``q``). The array must not be empty.
    """
    n = ordered.shape[0]
    virtual = (n - 1) * q
    if virtual >= n - 1:
        prev = nxt = -1  # numpy takes the last value, with the weight computed from index -1
    elif virtual < 0:
        prev = nxt = 0
    else:
        prev = math.floor(virtual)
        nxt = prev + 1
    t = virtual - prev
    a, b = ordered[prev], ordered[nxt]
    diff = b - a
    if t >= 0.5:
        return b - diff * (1 - t)
    return a + diff * t


def sorted_percentile(ordered: npt.NDArray[Any], q: float) -> Any:
    """``np.percentile(ordered, q)`` for an ascending 1-D array and a Python number ``q`` in [0, 100]."""
    return sorted_quantile(ordered, q / 100)


def sorted_median(ordered: npt.NDArray[Any]) -> Any:
    """``np.median(ordered)`` for an ascending 1-D non-empty float array (a numpy scalar of its dtype)."""
    n = ordered.shape[0]
    mid = n // 2
    if n % 2:
        return ordered[mid] + 0.0  # numpy's mean sums from +0.0: -0.0 comes out as 0.0
    return (ordered[mid - 1] + 0.0 + ordered[mid]) / 2


def median(values: npt.NDArray[Any]) -> Any:
    """``np.median(values)`` for a 1-D non-empty float array without NaN, by one partition.

    The middle order statistics are the same whichever partition finds them, and they
    are averaged as numpy averages them, so the result is numpy's to the bit.
    """
    n = values.shape[0]
    mid = n // 2
    if n % 2:
        return np.partition(values, mid)[mid] + 0.0
    part = np.partition(values, (mid - 1, mid))
    return (part[mid - 1] + 0.0 + part[mid]) / 2
