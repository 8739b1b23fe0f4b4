"""Augmentation keeps masks and grasp labels consistent with the pixels."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from grasplog.datasets import augment as aug
from grasplog.datasets import make_scene
from grasplog.errors import DatasetError


@pytest.fixture(scope="module")
def sample() -> aug.LabeledImage:
    return aug.from_scene(make_scene(seed=3, preset="touching"))


def _centers_on_masks(s: aug.LabeledImage, *, min_share: float = 1.0) -> float:
    """Share of grasps whose centre (or finger contacts, across a hole) lies on its instance."""
    grown = {}
    hits = 0
    for g in s.grasps:
        if g.instance_id not in grown:
            grown[g.instance_id] = cv2.dilate(
                s.mask(g.instance_id).astype(np.uint8), np.ones((5, 5), np.uint8)
            )
        m = grown[g.instance_id]
        axis = np.array([math.cos(g.rect.angle_rad), math.sin(g.rect.angle_rad)])
        pts = [np.array(g.rect.center_px)] if g.rect.label not in {"ring_outside", "grip", "flats"} else []
        pts += [np.array(g.rect.center_px) + f * g.rect.width_px * axis for f in (-0.45, 0.45)]
        ok = True
        for p in pts:
            u, v = round(p[0]), round(p[1])
            if 0 <= v < m.shape[0] and 0 <= u < m.shape[1]:  # a contact beyond the frame cannot be checked
                ok &= bool(m[v, u])
        hits += ok
    share = hits / max(len(s.grasps), 1)
    assert share >= min_share
    return share


def test_labels_start_consistent(sample: aug.LabeledImage) -> None:
    assert sample.grasps
    _centers_on_masks(sample)


def test_rotate_90_degrees_moves_centres_with_the_masks(sample: aug.LabeledImage) -> None:
    out = aug.rotate(sample, angle_rad=math.pi / 2)
    _centers_on_masks(out)
    # A quarter turn adds π/2 to every closing axis (modulo π).
    before = {(g.instance_id, g.rect.label): g.rect for g in sample.grasps}
    for g in out.grasps:
        old = before[(g.instance_id, g.rect.label)]
        diff = (g.rect.angle_rad - old.angle_rad - math.pi / 2) % math.pi
        assert min(diff, math.pi - diff) < 1e-9
        assert g.rect.width_px == pytest.approx(old.width_px)


def test_rotation_by_exact_quarter_turn_matches_rot90() -> None:
    img = np.zeros((9, 9, 3), np.uint8)
    img[1, 6] = 255
    ids = np.zeros((9, 9), np.uint16)
    ids[1, 6] = 1
    s = aug.LabeledImage(rgb=img, instance_ids=ids)
    out = aug.rotate(s, angle_rad=math.pi / 2)
    # +u towards +v by 90°: (u, v) = (6, 1) about (4, 4) goes to (7, 6).
    assert out.instance_ids[6, 7] == 1
    assert out.instance_ids.sum() == 1


@pytest.mark.parametrize("horizontal", [True, False])
def test_flip_mirrors_centres_and_angles(sample: aug.LabeledImage, horizontal: bool) -> None:
    out = aug.flip(sample, horizontal=horizontal)
    _centers_on_masks(out)
    assert len(out.grasps) == len(sample.grasps)
    for a, b in zip(sample.grasps, out.grasps, strict=True):
        if horizontal:
            assert b.rect.center_px[0] == pytest.approx(sample.width - 1 - a.rect.center_px[0])
            expected = math.pi - a.rect.angle_rad
        else:
            assert b.rect.center_px[1] == pytest.approx(sample.height - 1 - a.rect.center_px[1])
            expected = -a.rect.angle_rad
        diff = (b.rect.angle_rad - expected) % math.pi
        assert min(diff, math.pi - diff) < 1e-9


def test_flip_twice_is_identity(sample: aug.LabeledImage) -> None:
    out = aug.flip(aug.flip(sample))
    assert np.array_equal(out.rgb, sample.rgb)
    assert np.array_equal(out.instance_ids, sample.instance_ids)


def test_scale_scales_widths(sample: aug.LabeledImage) -> None:
    out = aug.scale(sample, factor=0.8)
    _centers_on_masks(out)
    for a, b in zip(sample.grasps, out.grasps, strict=True):
        assert b.rect.width_px == pytest.approx(0.8 * a.rect.width_px)
        assert b.rect.jaw_px == pytest.approx(0.8 * a.rect.jaw_px)


@settings(
    max_examples=10,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(angle=st.floats(-math.pi, math.pi), factor=st.floats(0.7, 1.3))
def test_any_similarity_keeps_most_centres_on_masks(
    sample: aug.LabeledImage, angle: float, factor: float
) -> None:
    out = aug.rotate(sample, angle_rad=angle, factor=factor)
    # Nearest-pixel resampling of thin parts may shift a contact by a pixel: allow a few misses.
    _centers_on_masks(out, min_share=0.9)
    for g in out.grasps:
        assert -math.pi / 2 <= g.rect.angle_rad < math.pi / 2


def test_photometric_effects_leave_labels_alone(sample: aug.LabeledImage) -> None:
    rng = np.random.default_rng(0)
    for out in (
        aug.adjust_brightness(sample, gain=1.3, offset=-10),
        aug.sharpen(sample, amount=1.0),
        aug.add_noise(sample, sigma=5.0, rng=rng),
    ):
        assert np.array_equal(out.instance_ids, sample.instance_ids)
        assert out.grasps == sample.grasps
        assert not np.array_equal(out.rgb, sample.rgb)
    bright = aug.adjust_brightness(sample, gain=2.0)
    assert bright.rgb.astype(int).mean() > sample.rgb.astype(int).mean()


def test_background_replacement_composites_eq1(sample: aug.LabeledImage) -> None:
    bg = np.full_like(sample.rgb, (10, 200, 30))
    out = aug.replace_background(sample, bg, feather_px=0.0)
    objects = sample.instance_ids > 0
    assert np.array_equal(out.rgb[objects], sample.rgb[objects])
    assert np.array_equal(out.rgb[~objects], bg[~objects])
    half = aug.composite(
        np.full((2, 2, 3), 200, np.uint8), np.zeros((2, 2, 3), np.uint8), np.full((2, 2), 0.25, np.float32)
    )
    assert np.all(half == 50)
    with pytest.raises(DatasetError):
        aug.composite(sample.rgb, bg[:10], objects)


def test_random_augment_is_seeded(sample: aug.LabeledImage) -> None:
    bgs = (np.full_like(sample.rgb, 90),)
    cfg = aug.AugmentConfig(p_background=0.5)
    a = aug.random_augment(sample, rng=np.random.default_rng(5), config=cfg, backgrounds=bgs)
    b = aug.random_augment(sample, rng=np.random.default_rng(5), config=cfg, backgrounds=bgs)
    c = aug.random_augment(sample, rng=np.random.default_rng(6), config=cfg, backgrounds=bgs)
    assert np.array_equal(a.rgb, b.rgb)
    assert a.grasps == b.grasps
    assert not np.array_equal(a.rgb, c.rgb)
    _centers_on_masks(a, min_share=0.9)


def test_depth_follows_geometry() -> None:
    s = aug.from_scene(make_scene(seed=1, preset="isolated"), depth="clean")
    assert s.depth_m is not None
    out = aug.flip(s)
    assert out.depth_m is not None
    assert np.array_equal(out.depth_m[:, ::-1], s.depth_m)
    measured = aug.from_scene(make_scene(seed=1, preset="isolated"), depth="measured")
    assert measured.depth_m is not None
    assert (measured.depth_m > 0).mean() > 0.5
    with pytest.raises(DatasetError):
        aug.from_scene(make_scene(seed=1, preset="isolated"), depth="fancy")
