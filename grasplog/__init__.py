"""grasplog: record, replay and analyse vision-guided robot grasping sessions.

Importing grasplog imports neither torch nor rerun; they load where they are used.
"""

from __future__ import annotations

from grasplog.errors import GrasplogError

__all__ = ["GrasplogError", "__version__"]

__version__ = "0.1.0"
