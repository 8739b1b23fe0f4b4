"""refine.morphology: seed 000 eq. 1 matting, binarisation and eqs. 4-7 morphology."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scene_drawing import Prism, disc, draw_scene, iou, rect

from grasplog.errors import ConfigError
from grasplog.pipeline.config import resolve_config
from grasplog.pipeline.masks import bbox_of_mask
from grasplog.pipeline.registry import StageContext
from grasplog.pipeline.stages.refine import (
    MorphologyRefineConfig,
    MorphologyRefiner,
    background_alpha,
    refine_mask,
)
from grasplog.types import Detection, DetectionArray, Observation


def _dets(obs: Observation, masks: list[np.ndarray]) -> DetectionArray:
    return DetectionArray(
        stamp_ns=obs.stamp_ns,
        width=640,
        height=480,
        detections=tuple(
            Detection(
                instance_id=10 + i,
                bbox_px=bbox_of_mask(m),
                category="circle",
                subcategory="solid",
                score=0.7,
                mask=m,
                class_name="x",
            )
            for i, m in enumerate(masks)
        ),
    )


def _refiner(**kw: object) -> MorphologyRefiner:
    return MorphologyRefiner(MorphologyRefineConfig(**kw), StageContext())  # type: ignore[arg-type]


@settings(max_examples=30, deadline=None)
@given(
    background=st.tuples(*[st.integers(0, 255)] * 3),
    foreground=st.tuples(*[st.integers(0, 255)] * 3),
    alpha=st.floats(0.0, 1.0),
)
def test_alpha_follows_eq1(
    background: tuple[int, int, int], foreground: tuple[int, int, int], alpha: float
) -> None:
    b = np.array(background, dtype=np.float64)
    f = np.array(foreground, dtype=np.float64)
    image = np.round(alpha * f + (1 - alpha) * b).clip(0, 255).astype(np.uint8)[None, None, :]
    full = 40.0
    got = float(background_alpha(image, b.astype(np.uint8)[None, None, :], full_difference=full)[0, 0])
    expected = min(1.0, alpha * float(np.linalg.norm(f - b)) / full)
    assert 0.0 <= got <= 1.0
    assert got == pytest.approx(expected, abs=1.0 / full)  # rounding of I to 8 bits


def test_opening_removes_specks_and_closing_fills_pinholes() -> None:
    mask = np.zeros((60, 60), np.uint8)
    mask[10:50, 10:50] = 1
    mask[30, 30] = 0  # pinhole
    mask[2, 2] = 1  # speck
    out = refine_mask(mask, MorphologyRefineConfig())
    assert out[30, 30] == 1
    assert out[2, 2] == 0
    assert out[20, 20] == 1


@pytest.mark.parametrize(("op", "size", "delta"), [("erode_px", 5, -2), ("dilate_px", 5, 2)])
def test_erosion_and_dilation_move_the_edge_by_half_the_kernel(op: str, size: int, delta: int) -> None:
    mask = np.zeros((60, 60), np.uint8)
    mask[20:40, 20:40] = 1
    cfg = MorphologyRefineConfig(kernel_px=0, kernel_shape="rect", **{op: size})  # type: ignore[arg-type]
    out = refine_mask(mask, cfg)
    rows = np.flatnonzero(out.any(axis=1))
    assert rows[0] == 20 - delta
    assert rows[-1] == 39 + delta


def test_matting_recovers_the_object_edge_from_a_rough_mask() -> None:
    obs, truth = draw_scene([Prism(disc(320, 240, 50), 0.03, (40, 80, 170))])
    rough = np.zeros_like(truth[0])
    rough[200:280, 280:360] = True  # a box, not the disc
    out = _refiner()(obs, _dets(obs, [rough]))
    assert iou(out.detections[0].mask, truth[0]) > 0.9 > iou(rough, truth[0])


def test_without_plate_only_morphology_runs() -> None:
    obs, truth = draw_scene([Prism(disc(320, 240, 50), 0.03, (40, 80, 170))], background=False)
    noisy = truth[0].copy()
    noisy[240, 320] = False
    out = _refiner()(obs, _dets(obs, [noisy]))
    assert out.detections[0].mask[240, 320]
    assert iou(out.detections[0].mask, truth[0]) > 0.97


def test_ids_classes_scores_kept_masks_disjoint_boxes_follow() -> None:
    obs, truth = draw_scene(
        [
            Prism(rect(300, 240, 80, 80, 0), 0.03, (40, 80, 170)),
            Prism(rect(380, 240, 80, 80, 0), 0.03, (200, 40, 40)),
        ]
    )
    dets = _dets(obs, truth)
    out = _refiner(dilate_px=9)(obs, dets)
    for a, b in zip(dets, out, strict=True):
        assert (a.instance_id, a.category, a.subcategory, a.score, a.class_name) == (
            b.instance_id,
            b.category,
            b.subcategory,
            b.score,
            b.class_name,
        )
        assert b.bbox_px == bbox_of_mask(b.mask)
    assert not np.any(out.detections[0].mask & out.detections[1].mask)


def test_a_mask_refinement_would_empty_is_kept() -> None:
    obs, _ = draw_scene([], background=False)
    tiny = np.zeros((480, 640), dtype=bool)
    tiny[100, 100] = True
    out = _refiner()(obs, _dets(obs, [tiny]))
    assert np.array_equal(out.detections[0].mask, tiny)


def test_bad_parameters_are_refused() -> None:
    with pytest.raises(ConfigError, match="alpha_threshold"):
        resolve_config([{"refine": {"alpha_threshold": 1.5}}])
    with pytest.raises(ConfigError, match="kernel_shape"):
        resolve_config([{"refine": {"kernel_shape": "star"}}])
