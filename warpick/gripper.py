"""The parallel-jaw gripper: two rectangular fingers that translate, yaw and open/close."""

from __future__ import annotations

from dataclasses import asdict, dataclass


@dataclass(frozen=True)
class Gripper:
    """Parallel-jaw gripper: two rectangular fingers that translate, yaw and open/close [m]."""

    finger_thickness_m: float = 0.008
    """Finger size along the closing axis."""
    finger_width_m: float = 0.02
    """Finger size across the closing axis."""
    finger_length_m: float = 0.06
    """Finger height."""
    max_opening_m: float = 0.07
    """Largest gap between the fingers' inner faces."""
    friction: float = 1.0

    def to_dict(self) -> dict:
        return asdict(self)
