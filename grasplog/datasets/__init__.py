"""grasplog.datasets: synthetic scenes with ground truth, augmentation, dataset export."""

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
