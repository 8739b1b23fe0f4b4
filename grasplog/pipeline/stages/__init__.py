"""Importing this package registers every built-in stage implementation.

One module per slot; torch-backed stages import torch only when built.
"""

from __future__ import annotations

from grasplog.pipeline.stages import (  # noqa: F401 - imported for registration
    classify,
    depth,
    grasp,
    locate,
    plan,
    refine,
    segment_classical,
    segment_learned,
    segment_torchscript,
)

__all__: list[str] = []
