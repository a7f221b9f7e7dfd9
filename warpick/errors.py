"""Exceptions warpick raises for bad input; the command line prints them as one line."""


class WarpickError(Exception):
    """Base class: the message names the input and the problem, and says what to do."""


class MeshError(WarpickError, ValueError):
    """A mesh file or mesh array that warpick cannot use."""


class MeshRepairWarning(UserWarning):
    """A mesh was changed on load (degenerate faces dropped, holes closed, normals fixed)."""


class ApproximationWarning(UserWarning):
    """An approximation that falls short of what was asked of it (a target excess the box budget cannot reach)."""


class UngraspableWarning(UserWarning):
    """A part whose narrowest side is wider than the gripper opens: no trial can lift it."""
