"""The perception-to-grasp chain of both seed papers, as registered stages."""

from __future__ import annotations

from grasplog.pipeline.config import PipelineConfig, apply_overrides, default_config, resolve_config
from grasplog.pipeline.core import Pipeline
from grasplog.pipeline.registry import SLOTS, StageContext, register

__all__ = [
    "SLOTS",
    "Pipeline",
    "PipelineConfig",
    "StageContext",
    "apply_overrides",
    "default_config",
    "register",
    "resolve_config",
]
