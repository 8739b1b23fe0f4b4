"""Fast seeded noise fields for the renderer (all drawn from a caller's generator)."""

from __future__ import annotations

import cv2
import numpy as np
import numpy.typing as npt

__all__ = ["approx_normal", "random_bytes", "smooth_noise", "triangular_noise"]

F32Image = npt.NDArray[np.float32]


def random_bytes(rng: np.random.Generator, n: int) -> npt.NDArray[np.uint8]:
    """``n`` uniform random bytes from the generator's raw 64-bit stream (fast, seeded)."""
    words = rng.bit_generator.random_raw((n + 7) // 8)
    return np.asarray(words, dtype=np.uint64).view(np.uint8)[:n]


def approx_normal(rng: np.random.Generator, shape: tuple[int, ...]) -> F32Image:
    """Zero-mean, unit-variance noise: the sum of three uniform bytes (near-Gaussian, cheap)."""
    n = int(np.prod(shape))
    raw = random_bytes(rng, 3 * n).reshape(3, n)
    total = raw[0].astype(np.int16) + raw[1] + raw[2]
    # Each byte has mean 127.5 and variance (256² - 1) / 12, so the sum has σ ≈ 127.99.
    out = (total.astype(np.float32) - np.float32(382.5)) * np.float32(1.0 / 127.99)
    return np.asarray(out.reshape(shape), dtype=np.float32)


def triangular_noise(rng: np.random.Generator, shape: tuple[int, ...]) -> F32Image:
    """Zero-mean, unit-variance noise with a triangular density (two uniform bytes, cheapest)."""
    n = int(np.prod(shape))
    raw = random_bytes(rng, 2 * n).reshape(2, n)
    total = raw[0].astype(np.int16) + raw[1]
    # Each byte has variance (256² - 1) / 12, so the sum has σ ≈ 104.5.
    out = (total.astype(np.float32) - np.float32(255.0)) * np.float32(1.0 / 104.5)
    return np.asarray(out.reshape(shape), dtype=np.float32)


def smooth_noise(
    rng: np.random.Generator, h: int, w: int, cell_px: float, *, normalize: bool = True
) -> F32Image:
    """Smooth zero-mean noise with features about ``cell_px`` wide (unit σ when ``normalize``)."""
    gh, gw = max(2, int(h / cell_px) + 2), max(2, int(w / cell_px) + 2)
    grid = rng.standard_normal((gh, gw)).astype(np.float32)
    field = np.asarray(cv2.resize(grid, (w, h), interpolation=cv2.INTER_CUBIC), dtype=np.float32)
    if normalize:
        std = float(field[::4, ::4].std()) or 1.0
        field *= np.float32(1.0 / std)
    return field
