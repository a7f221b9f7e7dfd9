"""Warp start-up in one place: cache folder and quiet logs.

``WARP_CACHE_PATH`` is read by Warp when it is imported, so warpick modules import Warp only
through :func:`init` (never at module import time).
"""

from __future__ import annotations

import os
from pathlib import Path


def init():
    """Import and initialise Warp (idempotent); return the ``warp`` module.

    The kernel cache is ``$WARP_CACHE_PATH`` or, when unset, ``~/.cache/warpick/warp``: a warm
    cache saves the 40-80 s cold compile of the simulator's kernels.
    """
    os.environ.setdefault("WARP_CACHE_PATH", str(Path.home() / ".cache" / "warpick" / "warp"))
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING  # no banner or per-module load lines
    wp.init()
    return wp
