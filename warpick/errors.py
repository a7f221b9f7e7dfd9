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


class SimulatorVersionWarning(UserWarning):
    """Newton or Warp installed at a release outside the ones warpick declares (those its figures
    were measured with): another release settles and labels the same seeded piles differently."""


def run_reporting_errors(main, *, prog: str) -> int:
    """Run a command's ``main()`` as a user sees it: its exit status, 0 where it returns ``None``.

    Bad input (a :class:`WarpickError`) prints one line, ``PROG: error: MESSAGE``, on stderr and
    gives 2; Ctrl-C prints ``PROG: interrupted`` and gives 130. Other exceptions are bugs and keep
    their traceback.
    """
    import sys

    try:
        return main() or 0
    except WarpickError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
