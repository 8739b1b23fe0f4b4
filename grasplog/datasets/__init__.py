"""grasplog.datasets: synthetic scenes with ground truth, augmentation, dataset export.

Modules: ``spec`` (ObjectSpec, SceneSpec, default poses), ``camera`` (L515/D435 presets,
colour → depth affine), ``shapes`` (object geometry, classes, grasps), ``render``
(z-buffer), ``compose`` (light, shadows, table), ``backgrounds``, ``lighting``,
``sensor`` (depth and colour sensor models), ``noise``, ``scene`` (Scene and its truth),
``synthetic`` (render_scene, make_scene), ``presets`` (named scene mixes, bench-v1),
``augment`` (seed 000 §II.A), ``export`` (folder layout and COCO JSON).
"""

from __future__ import annotations

from grasplog.datasets.camera import CAMERA_PRESETS, CameraPreset
from grasplog.datasets.export import export_dataset
from grasplog.datasets.shapes import KIND_CLASSES
from grasplog.datasets.spec import ObjectSpec, SceneSpec
from grasplog.datasets.synthetic import (
    SCENE_PRESETS,
    GraspRect,
    MarkerTruth,
    ObjectTruth,
    Scene,
    make_scene,
    render_scene,
)

__all__ = [
    "CAMERA_PRESETS",
    "KIND_CLASSES",
    "SCENE_PRESETS",
    "CameraPreset",
    "GraspRect",
    "MarkerTruth",
    "ObjectSpec",
    "ObjectTruth",
    "Scene",
    "SceneSpec",
    "export_dataset",
    "make_scene",
    "render_scene",
]
