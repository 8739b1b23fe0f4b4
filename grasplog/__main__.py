"""``python -m grasplog``: the same as the ``grasplog`` command."""

from __future__ import annotations

import sys

from grasplog.cli import main

if __name__ == "__main__":
    sys.exit(main())
