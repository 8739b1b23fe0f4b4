"""Packaged robot descriptions (URDFs, licences, provenance notes, small meshes).

Data only: :mod:`grasplog.pipeline.kinematics` loads them through importlib.resources.
Mesh paths inside the URDFs are relative to each URDF's folder.
"""

from __future__ import annotations

__all__: list[str] = []
