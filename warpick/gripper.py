"""The parallel-jaw gripper, defined once: fingers, palm, opening rule, closing mode and grip force.

Every stage reads its sizes from one :class:`Gripper`: the simulated trials (``kernels/gripper.py``
drives it), the network's gripper image (:mod:`warpick.features`), the planner and the
graspability baseline. A run records it (``Gripper.to_dict()`` and :meth:`Gripper.sha256`) in its
MCAP metadata, the trained checkpoint and the exported planner.

The simulated gripper is a kinematic **palm** (a box above the fingers, moved by the robot) that
carries two **dynamic fingers** on prismatic joints along its closing axis. A velocity loop closes
them at ``close_speed_m_s`` with a force that never exceeds ``grip_force_n`` per finger, so a grip
holds what friction at that force holds and no more. ``closing = "parallel"`` couples the fingers
(a mimic relation: both always the same distance from the centre), so the first to touch pushes
the part until the other arrives; ``"independent"`` lets each finger stop at its own first touch
(an adaptive gripper) before both squeeze.

A gripper file (YAML or JSON) states every field of :class:`Gripper` (``data/grippers/default.yaml``
is the default gripper), so a run's gripper is never half-implied by defaults that may change.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, fields
from pathlib import Path

from .errors import WarpickError

CLOSING_MODES = ("parallel", "independent")


def fields_sha256(values: dict) -> str:
    """SHA-256 of a gripper's fields as a mapping (:meth:`Gripper.to_dict`, or a shard's record)."""
    return hashlib.sha256(json.dumps(values, sort_keys=True).encode()).hexdigest()


@dataclass(frozen=True)
class Gripper:
    """A parallel-jaw gripper [m, kg, N, m/s]; see the module docstring."""

    finger_thickness_m: float = 0.008
    """Finger size along the closing axis."""
    finger_width_m: float = 0.02
    """Finger size across the closing axis."""
    finger_length_m: float = 0.06
    """Finger height, from the tip to the palm."""
    max_opening_m: float = 0.07
    """Largest gap between the fingers' inner faces."""
    opening_m: float | None = None
    """The gap the fingers open to before a grasp, in training trials and in the planner alike;
    ``None``: the rule ``min(largest extent of the run's parts + opening_margin_m, max_opening_m)``
    (:meth:`opening_for`)."""
    opening_margin_m: float = 0.01
    """Added to the parts' largest extent by the opening rule."""
    close_speed_m_s: float = 0.1
    """Closing speed of each finger until it meets resistance."""
    grip_force_n: float = 20.0
    """Most force each finger presses with (the gripper's force limit)."""
    closing: str = "parallel"
    """``parallel``: fingers coupled, the first to touch pushes the part; ``independent``: each stops
    at its own first touch."""
    finger_mass_kg: float = 0.1
    """Mass of each moving finger (with its carriage)."""
    force_rise_s: float = 0.02
    """How long a stalled finger's drive takes to reach the force limit."""
    palm_size_m: tuple[float, float, float] = (0.1, 0.04, 0.03)
    """Palm (wrist) box: along the closing axis, across it, height."""
    palm_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """The palm box's centre moved from its place centred on the fingers' tops: along the closing
    axis, across it, up (>= 0: a gap between the fingers' tops and the palm)."""
    friction: float = 1.0
    """Coulomb friction of the finger pads (Newton averages it with the part's)."""

    def __post_init__(self) -> None:
        for name in ("palm_size_m", "palm_offset_m"):
            value = getattr(self, name)
            if isinstance(value, (list, tuple)) and all(isinstance(v, (int, float)) for v in value):
                object.__setattr__(self, name, tuple(float(v) for v in value))
        problem = self._problem()
        if problem:
            raise WarpickError(f"gripper: {problem}")

    def _problem(self) -> str | None:
        for name in ("finger_thickness_m", "finger_width_m", "finger_length_m", "max_opening_m", "close_speed_m_s",
                     "grip_force_n", "finger_mass_kg", "force_rise_s"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                return f"{name} must be a number > 0, got {value!r}"
        for name in ("opening_margin_m", "friction"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                return f"{name} must be a number >= 0, got {value!r}"
        if not (isinstance(self.palm_size_m, tuple) and len(self.palm_size_m) == 3
                and all(math.isfinite(v) and v > 0 for v in self.palm_size_m)):
            return f"palm_size_m must be three sizes > 0 [m], got {self.palm_size_m!r}"
        if not (isinstance(self.palm_offset_m, tuple) and len(self.palm_offset_m) == 3
                and all(math.isfinite(v) for v in self.palm_offset_m) and self.palm_offset_m[2] >= 0):
            return f"palm_offset_m must be three numbers [m], the last >= 0, got {self.palm_offset_m!r}"
        if self.max_opening_m < self.finger_thickness_m:
            return (f"max_opening_m ({self.max_opening_m} m) is smaller than the finger thickness "
                    f"({self.finger_thickness_m} m)")
        if self.opening_m is not None and not (
                isinstance(self.opening_m, (int, float)) and self.finger_thickness_m <= self.opening_m <= self.max_opening_m):
            return (f"opening_m must lie between the finger thickness ({self.finger_thickness_m} m) and "
                    f"max_opening_m ({self.max_opening_m} m), got {self.opening_m!r}")
        if self.closing not in CLOSING_MODES:
            return f"closing must be one of {', '.join(CLOSING_MODES)}, got {self.closing!r}"
        return None

    @property
    def palm_rect_m(self) -> tuple[float, float, float, float]:
        """The palm's footprint in the gripper frame [m]: (along lo, along hi, across lo, across hi)."""
        (sx, sy, _), (ox, oy, _) = self.palm_size_m, self.palm_offset_m
        return ox - sx / 2, ox + sx / 2, oy - sy / 2, oy + sy / 2

    @property
    def palm_underside_m(self) -> float:
        """Height of the palm's underside above the finger tips [m]."""
        return self.finger_length_m + self.palm_offset_m[2]

    def opening_for(self, extents_m) -> float:
        """The opening [m] for parts whose largest extents are ``extents_m`` (the opening rule)."""
        if self.opening_m is not None:
            return float(self.opening_m)
        return float(min(max(float(e) for e in extents_m) + self.opening_margin_m, self.max_opening_m))

    def to_dict(self) -> dict:
        d = asdict(self)
        d["palm_size_m"], d["palm_offset_m"] = list(self.palm_size_m), list(self.palm_offset_m)
        return d

    def sha256(self) -> str:
        """Hash of the gripper's fields (recorded beside them, so a run's gripper can be matched)."""
        return fields_sha256(self.to_dict())

    @classmethod
    def from_dict(cls, values: dict, *, source: str = "gripper") -> "Gripper":
        """A gripper from a mapping of its fields; an unknown field or bad value raises naming it."""
        if not isinstance(values, dict):
            raise WarpickError(f"{source}: expected a mapping of gripper fields, got {type(values).__name__}")
        known = [f.name for f in fields(cls)]
        unknown = sorted(set(values) - set(known))
        if unknown:
            raise WarpickError(f"{source}: unknown gripper field {unknown[0]!r} (known: {', '.join(known)})")
        missing = [name for name in known if name not in values]
        if missing:
            raise WarpickError(f"{source}: gripper field {missing[0]!r} is missing (a gripper file states every field: "
                               f"{', '.join(known)})")
        try:
            return cls(**values)
        except WarpickError as e:
            raise WarpickError(f"{source}: {str(e).removeprefix('gripper: ')}") from None
        except TypeError as e:
            raise WarpickError(f"{source}: {e}") from None

    @classmethod
    def from_file(cls, path: str | Path) -> "Gripper":
        """A gripper from a YAML or JSON file (fields as in the module docstring)."""
        from ._files import read_mapping

        return cls.from_dict(read_mapping(path, what="gripper file"), source=str(path))
