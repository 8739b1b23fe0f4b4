"""Shadows: the shadow map darkens what a raised part hides from the lamp, not the rest."""

from __future__ import annotations

import numpy as np

from grasplog.datasets import ObjectSpec, SceneSpec, render_scene
from grasplog.datasets.compose import _in_shadow, _shadow_map
from grasplog.datasets.lighting import Light
from grasplog.datasets.render import build_faces
from grasplog.datasets.shapes import Prism


def _light(direction: tuple[float, float, float]) -> Light:
    d = np.array(direction, dtype=np.float64)
    return Light(d / np.linalg.norm(d), 0.5, 0.5, 1.0, 0.4, 2.0, (0.5, 0.5), 0.1)


def test_shadow_map_hides_points_under_a_raised_plate() -> None:
    plate = Prism(
        np.array([[-0.05, -0.05], [0.05, -0.05], [0.05, 0.05], [-0.05, 0.05]]),
        0.10,
        0.11,
        (0.5, 0.5, 0.5),
        np.eye(4),
    )
    faces = build_faces([(plate, np.eye(4), 1, 0)])
    verts = [np.array([[x, y, z] for x in (-0.05, 0.05) for y in (-0.05, 0.05) for z in (0.0, 0.11)])]
    for direction, hidden_xy in (((0.0, 0.0, 1.0), (0.0, 0.0)), ((1.0, 0.0, 1.0), (-0.06, 0.0))):
        light = _light(direction)
        depth_map, K, T = _shadow_map(faces, light, verts)
        # Under the plate along the light: hidden; far to the side, or on the plate: lit.
        xs = np.array([hidden_xy[0], 0.3, 0.0], dtype=np.float32)
        ys = np.array([hidden_xy[1], 0.0, 0.0], dtype=np.float32)
        zs = np.array([0.0, 0.0, 0.11], dtype=np.float32)
        s = _in_shadow((xs, ys, zs), depth_map, K, T)
        assert s[0] == 1.0, direction
        assert s[1] == 0.0, direction
        assert s[2] == 0.0, direction  # no self-shadowing acne on the lit top


def test_a_stacked_bottle_shades_the_one_below() -> None:
    below = ObjectSpec("bottle", 0.20, 0.15, 0.0, lying=True, color_rgb=(200, 200, 200))
    above = ObjectSpec("bottle", 0.20, 0.15, np.pi / 2, lying=True, color_rgb=(200, 40, 40))
    spec = SceneSpec(objects=(below, above), noise=0.0, hole_rate=0.0, background="plain", seed=3)
    alone = render_scene(SceneSpec(objects=(below,), noise=0.0, hole_rate=0.0, background="plain", seed=3))
    both = render_scene(spec)
    visible = both.truth[0].mask & alone.truth[0].mask
    a = alone.observation.color.pixels.astype(int)[visible].sum(axis=1)
    b = both.observation.color.pixels.astype(int)[visible].sum(axis=1)
    darker = (b < a - 30).mean()
    assert darker > 0.02  # part of the lower bottle lies in the upper one's shadow
    assert (b > a + 30).mean() < 0.01  # and nothing got brighter
