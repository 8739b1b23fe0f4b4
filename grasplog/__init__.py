"""grasplog: record, replay and analyse vision-guided robot grasping sessions.

Importing grasplog imports neither torch nor rerun; they load where they are used.
"""

from __future__ import annotations

import logging

from grasplog.errors import GrasplogError

# A library stays quiet unless its user configures logging (the CLI does).
logging.getLogger("grasplog").addHandler(logging.NullHandler())

__all__ = ["GrasplogError", "__version__"]

__version__ = "0.1.0"
