"""The speed-ups of the classical chain give the bytes of the straightforward computations.

Each fast path (crops instead of frames, look-up tables instead of float copies, outline
pixels instead of whole grids, shared per-frame values) is checked against the plain
formula it replaces, written out here, on random inputs and on a synthetic scene.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scene_drawing import Prism, disc, draw_scene, rect

from grasplog.pipeline import frame_cache
from grasplog.pipeline.masks import label_boxes, tight_box_within, upsample_label_box, upsample_label_crop
from grasplog.pipeline.pieces import drop_small, plate_foreground, propagate, table_color_rare
from grasplog.pipeline.registry import StageContext
from grasplog.pipeline.stages.classify import ClassifyConfig, ShapeClassifier, classify_features
from grasplog.pipeline.stages.refine import background_alpha
from grasplog.pipeline.stages.segment_classical import ClassicalSegmentConfig, ClassicalSegmenter, work_step
from grasplog.pipeline.tableplane import fit_table_plane, pixel_rays


def _labels(seed: int, shape: tuple[int, int] = (60, 80), pieces: int = 12) -> np.ndarray:
    rng = np.random.default_rng(seed)
    out = np.zeros(shape, np.int32)
    for k in range(1, pieces + 1):
        y, x = int(rng.integers(0, shape[0])), int(rng.integers(0, shape[1]))
        out[y : y + int(rng.integers(1, 15)), x : x + int(rng.integers(1, 20))] = k
    return out


def _plate_foreground_reference(
    color: np.ndarray, plate: np.ndarray, threshold: float, *, near: list[np.ndarray] | None = None
) -> np.ndarray:
    """The formula in float32 numpy arithmetic, on the whole image.

    ``near`` (when given) receives the pixels whose chromatic distortion lies within
    0.01 levels of its threshold, where the expanded formula may round the other way.
    """
    img, bg = color.astype(np.float32), plate.astype(np.float32)
    ones = np.ones((1, 3), np.float32)
    diff = img - bg
    dist = cv2.blur(cv2.sqrt(cv2.transform(diff * diff, ones)), (3, 3))
    ratio = cv2.transform(img * bg, ones) / (cv2.transform(bg * bg, ones) + np.float32(1.0))
    resid = img - ratio[:, :, None] * bg
    distortion = cv2.blur(cv2.sqrt(cv2.transform(resid * resid, ones)), (3, 3))
    shadow = (ratio > 0.2) & (ratio < 0.95) & (distortion < np.float32(threshold / 4.0))
    if near is not None:
        near.append(np.abs(distortion - np.float32(threshold / 4.0)) < 0.01)
    return np.asarray((dist > np.float32(threshold)) & ~shadow)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**16), h=st.integers(1, 40), w=st.integers(1, 40), dark=st.booleans())
def test_plate_foreground_equals_the_float_formula(seed: int, h: int, w: int, dark: bool) -> None:
    rng = np.random.default_rng(seed)
    color = rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8)
    if dark:  # shadows: the plate's colour, darker
        plate = np.clip(color.astype(np.float64) / rng.uniform(0.3, 1.0), 0, 255).astype(np.uint8)
    else:
        plate = np.clip(color.astype(int) + rng.integers(-80, 80, size=color.shape), 0, 255).astype(np.uint8)
    for threshold in (20.0, 50.0):
        near: list[np.ndarray] = []
        expected = _plate_foreground_reference(color, plate, threshold, near=near)
        got = plate_foreground(color, plate, threshold=threshold)
        # Equal everywhere but at a distortion within 0.01 levels of its threshold.
        assert not np.any((got != expected) & ~near[0])


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**16))
def test_background_alpha_equals_the_float_formula(seed: int) -> None:
    rng = np.random.default_rng(seed)
    a, b = (rng.integers(0, 256, size=(17, 23, 3), dtype=np.uint8) for _ in range(2))
    diff = a.astype(np.float32) - b.astype(np.float32)
    expected = np.minimum(np.sqrt((diff * diff).sum(axis=2)) / np.float32(40.0), np.float32(1.0))
    assert background_alpha(a, b, full_difference=40.0).tobytes() == expected.astype(np.float32).tobytes()


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**16), iterations=st.integers(0, 6))
def test_propagate_in_the_labels_box_equals_the_whole_grid(seed: int, iterations: int) -> None:
    labels = _labels(seed, pieces=4)
    allowed = np.random.default_rng(seed + 1).random(labels.shape) < 0.8
    # The plain version: every iteration over the whole grid.
    lab16 = labels.astype(np.uint16)
    for _ in range(iterations):
        grown = cv2.dilate(lab16, np.ones((3, 3), np.uint8))
        take = allowed & (lab16 == 0) & (grown > 0)
        lab16[take] = grown[take]
    np.testing.assert_array_equal(propagate(labels, allowed, iterations), lab16.astype(np.int32))


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**16), min_area=st.integers(1, 40))
def test_label_boxes_and_drop_small_equal_the_plain_passes(seed: int, min_area: int) -> None:
    labels = _labels(seed)
    expected = {}
    for k in range(1, int(labels.max()) + 1):
        ys, xs = np.nonzero(labels == k)
        if ys.size:
            expected[k] = (int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1)
    assert label_boxes(labels) == expected
    counts = np.bincount(labels.ravel(), minlength=int(labels.max()) + 1)
    kept = [k for k in range(1, counts.size) if counts[k] >= min_area]
    remap = np.zeros(counts.size, np.int32)
    remap[kept] = np.arange(1, len(kept) + 1)
    np.testing.assert_array_equal(drop_small(labels, min_area), remap[labels])


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**16))
def test_table_colour_bins_equal_the_integer_formula(seed: int) -> None:
    rng = np.random.default_rng(seed)
    lab = rng.integers(0, 256, size=(30, 40, 3), dtype=np.uint8)
    lab[:20] = lab[0, 0]  # a dominant table colour
    table = rng.random((30, 40)) < 0.8
    idx = (lab[:, :, 0].astype(np.int32) >> 5) * 256 + (lab[:, :, 1] >> 4) * 16 + (lab[:, :, 2] >> 4)
    counts = np.bincount(idx[table], minlength=2048).astype(np.float64).reshape(8, 16, 16)
    padded = np.pad(counts, 1)
    smooth = sum(
        padded[a : a + 8, b : b + 16, c : c + 16] for a in range(3) for b in range(3) for c in range(3)
    )
    expected = (smooth / (27.0 * counts.sum()) < 0.01).reshape(-1)[idx]
    np.testing.assert_array_equal(table_color_rare(lab, table, 0.01), expected)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**16), step=st.integers(1, 4))
def test_upsampled_crops_and_tight_boxes_match_the_full_frame(seed: int, step: int) -> None:
    labels = _labels(seed, shape=(30, 40), pieces=5)
    height, width = 29 * step + 1, 39 * step + 1  # the last work pixel is inside the frame
    for label, box in label_boxes(labels).items():
        full = upsample_label_crop(labels, label, box_work=box, step=step, width=width, height=height)
        crop, (x0, y0) = upsample_label_box(
            labels, label, box_work=box, step=step, width=width, height=height
        )
        pasted = np.zeros_like(full)
        pasted[y0 : y0 + crop.shape[0], x0 : x0 + crop.shape[1]] = crop
        np.testing.assert_array_equal(pasted, full)
        rows, cols = np.flatnonzero(full.any(axis=1)), np.flatnonzero(full.any(axis=0))
        tight = (
            (int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1) if rows.size else (0, 0, 0, 0)
        )
        assert tight_box_within(full, (0, 0, width, height)) == tight
        assert tight_box_within(full, (0, 0, 1, 1)) == tight  # a box that misses the mask is ignored


def _scene() -> object:
    return draw_scene(
        [
            Prism(rect(220, 240, 160, 14, 20), 0.012, (40, 80, 170)),  # a pen: thin, flat
            Prism(disc(420, 240, 33), 0.205, (40, 150, 70)),  # a bottle: tall
            Prism(disc(320, 360, 20, hole=9), 0.004, (175, 178, 182)),  # a washer
        ]
    )


def test_the_segmenter_shares_its_plane_and_grid_depth_bit_for_bit() -> None:
    obs, _ = _scene()  # type: ignore[misc]
    cfg = ClassicalSegmentConfig()
    frame_cache.clear()
    step = work_step(obs.color.width, cfg)
    grid = frame_cache.grid_depth_m(obs, step=step)
    assert not grid.flags.writeable
    intr = obs.calibration.color
    ray_x, ray_y = pixel_rays(intr, height=obs.color.height, width=obs.color.width, step=step)
    plane = fit_table_plane(
        np.ascontiguousarray(obs.depth.depth_m()[::step, ::step]),
        ray_x,
        ray_y,
        rng=np.random.default_rng((0, 0)),
        iterations=cfg.ransac_iterations,
        inlier_m=cfg.plane_inlier_mm / 1000.0,
        max_samples=cfg.ransac_samples,
        max_refine_points=cfg.plane_refine_points,
    )
    shared = frame_cache.work_grid_plane(
        obs,
        step=step,
        seed=0,
        stage_index=0,
        iterations=cfg.ransac_iterations,
        inlier_m=cfg.plane_inlier_mm / 1000.0,
        max_samples=cfg.ransac_samples,
        max_refine_points=cfg.plane_refine_points,
    )
    assert shared == plane
    # The segmenter's output does not depend on whether the plane was cached.
    seg = ClassicalSegmenter(cfg, StageContext())
    warm = seg.segment(obs)
    frame_cache.clear()
    cold = seg.segment(obs)
    assert [d.bbox_px for d in warm] == [d.bbox_px for d in cold]
    assert all(np.array_equal(a.mask, b.mask) for a, b in zip(warm, cold, strict=True))


def test_lazy_profiles_give_the_classes_of_full_features() -> None:
    obs, _ = _scene()  # type: ignore[misc]
    frame_cache.clear()
    dets = ClassicalSegmenter(ClassicalSegmentConfig(), StageContext()).segment(obs)
    assert len(dets) == 3
    clf = ShapeClassifier(ClassifyConfig(), StageContext())
    full = clf.features(obs, dets)
    lazy = clf.features(obs, dets, lazy=True)
    config = ClassifyConfig()
    assert [classify_features(f, config) for f in full] == [classify_features(f, config) for f in lazy]
    assert [(d.category, d.subcategory) for d in clf(obs, dets)] == [
        classify_features(f, config) for f in full
    ]
    # The profiles are skipped for the objects decided without them (the bottle, the washer) only.
    skipped = [f.tone_split == 0.0 and f.width_ratio == 1.0 for f in lazy]
    assert skipped.count(True) >= 1
    for f_full, f_lazy, skip in zip(full, lazy, skipped, strict=True):
        if not skip:
            assert f_full == f_lazy


@pytest.mark.parametrize("step", [2, 4])
def test_work_grid_sampling_by_resize_equals_slicing(step: int) -> None:
    from grasplog.pipeline.stages.segment_classical import _every_step_px

    rng = np.random.default_rng(step)
    for h, w in ((48, 64), (47, 64), (48, 62)):
        image = rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8)
        np.testing.assert_array_equal(_every_step_px(image, step), image[::step, ::step])


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**16))
def test_split_by_cores_skips_only_boxes_too_narrow_for_a_core(seed: int) -> None:
    # split_by_cores skips a piece off the grid's edge whose box's short side s gives
    # (s + 1) / 2 < the core distance: its distance transform never reaches that far.
    from grasplog.pipeline.masks import label_boxes

    labels = np.pad(_labels(seed, shape=(40, 50), pieces=8), 1)
    for label, (x0, y0, x1, y1) in label_boxes(labels).items():
        sub = (labels[y0 - 1 : y1 + 1, x0 - 1 : x1 + 1] == label).astype(np.uint8)
        peak = float(cv2.distanceTransform(sub, cv2.DIST_L2, 3).max())
        assert peak <= (min(x1 - x0, y1 - y0) + 1) / 2.0


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_merge_passes_sharing_the_labelled_pixels_equal_passes_from_scratch(seed: int) -> None:
    from grasplog.pipeline.pieces import _merge_once, merge_pieces

    # A grid of 8×8 px pieces, some at the same height and colour as a neighbour (they join).
    rng = np.random.default_rng(seed)
    labels = np.zeros((70, 90), dtype=np.int32)
    heights = np.full(labels.shape, np.nan, dtype=np.float32)
    lab = np.zeros((*labels.shape, 3), dtype=np.uint8)
    label = 0
    for y in range(3, 60, 8):
        for x in range(5, 80, 8):
            label += 1
            labels[y : y + 8, x : x + 8] = label
            heights[y : y + 8, x : x + 8] = np.float32(rng.choice([0.03, 0.05, 0.09]))
            lab[y : y + 8, x : x + 8] = rng.choice([60, 120, 200], size=3)
    labels[rng.random(labels.shape) < 0.03] = 0  # depth holes inside pieces
    fg = labels > 0
    kwargs: dict[str, float] = {
        "step_m": 0.012,
        "enclosed_fraction": 0.7,
        "fragment_fraction": 0.35,
        "color_delta": 8.0,
        "end_contact": 1.3,
    }
    scratch = labels
    for _ in range(3):
        scratch, joined, _ = _merge_once(scratch, heights, fg, lab=lab, one_home=True, **kwargs)  # type: ignore[arg-type]
        if not joined:
            break
    shared = merge_pieces(labels, heights, fg, lab=lab, one_home=True, passes=3, **kwargs)  # type: ignore[arg-type]
    assert int(scratch.max()) > 0
    assert np.array_equal(shared, scratch)
    assert len(np.unique(shared)) < len(np.unique(labels))
