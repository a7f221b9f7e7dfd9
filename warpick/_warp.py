"""Warp start-up in one place: cache folder and quiet logs.

``WARP_CACHE_PATH`` is read by Warp when it is imported, so warpick modules import Warp only
through :func:`init` (never at module import time).
"""

from __future__ import annotations

import os
from pathlib import Path

_checked = False


def init():
    """Import and initialise Warp (idempotent); return the ``warp`` module.

    The kernel cache is ``$WARP_CACHE_PATH`` or, when unset, ``~/.cache/warpick/warp``: a warm
    cache saves the 40-80 s cold compile of the simulator's kernels.
    """
    os.environ.setdefault("WARP_CACHE_PATH", str(Path.home() / ".cache" / "warpick" / "warp"))
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING  # no banner or per-module load lines
    wp.init()
    global _checked
    if not _checked:  # once per process
        import warnings

        from .errors import SimulatorVersionWarning

        _checked = True
        for line in unmeasured_versions():
            warnings.warn(line, SimulatorVersionWarning, stacklevel=2)
    return wp


def unmeasured_versions() -> list[str]:
    """One line per simulator package (Newton, Warp) installed at a release outside the range
    warpick's package metadata declares, the releases its figures were measured with; empty when
    they match, or when warpick runs from a source tree it was not installed from."""
    from importlib.metadata import PackageNotFoundError, requires

    from packaging.requirements import Requirement

    from ._runs import run_versions

    try:
        declared = [Requirement(line) for line in requires("warpick") or ()]
    except PackageNotFoundError:
        return []
    installed = run_versions()
    lines = []
    for req in declared:
        have = installed.get(req.name)
        if req.name in ("newton", "warp-lang") and req.marker is None and have and not req.specifier.contains(have):
            lines.append(f"{req.name} {have} is installed; warpick's figures were measured with {req.name}"
                         f"{req.specifier}, and another release settles and labels the same seeded piles "
                         f"differently (README, \"Simulator versions\")")
    return lines
