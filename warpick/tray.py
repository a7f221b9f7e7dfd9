"""The bin: a flat floor and four walls, its interior centred on the origin.

World frame: the floor's top face at z = 0, z up [m].
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class Tray:
    """A tray with a flat floor and four walls; the interior is centred on the origin [m]."""

    inner_x_m: float = 0.25
    inner_y_m: float = 0.25
    wall_height_m: float = 0.08
    wall_thickness_m: float = 0.01
    floor_thickness_m: float = 0.01

    @property
    def floor_area_m2(self) -> float:
        """Area of the interior floor [m^2]."""
        return self.inner_x_m * self.inner_y_m

    def boxes(self) -> list[tuple[tuple[float, float, float], tuple[float, float, float]]]:
        """The floor and the four walls as (centre [m], half-extents [m]) boxes."""
        hx, hy, t = self.inner_x_m / 2, self.inner_y_m / 2, self.wall_thickness_m
        h = self.wall_height_m
        floor = ((0.0, 0.0, -self.floor_thickness_m / 2), (hx + t, hy + t, self.floor_thickness_m / 2))
        walls = [
            ((hx + t / 2, 0.0, h / 2), (t / 2, hy + t, h / 2)),
            ((-hx - t / 2, 0.0, h / 2), (t / 2, hy + t, h / 2)),
            ((0.0, hy + t / 2, h / 2), (hx, t / 2, h / 2)),
            ((0.0, -hy - t / 2, h / 2), (hx, t / 2, h / 2)),
        ]
        return [floor, *walls]

    def meshes(self):
        """The tray's boxes as trimesh meshes in the world frame (for rendering)."""
        import trimesh

        out = []
        for centre, half in self.boxes():
            transform = np.eye(4)
            transform[:3, 3] = centre
            out.append(trimesh.creation.box(extents=2 * np.asarray(half), transform=transform))
        return out

    def inside_xy(self, points_m: np.ndarray, *, margin_m: float = 0.0) -> np.ndarray:
        """Which points [m] (shape [..., 3]) lie over the interior grown by ``margin_m``."""
        p = np.asarray(points_m)
        return (np.abs(p[..., 0]) <= self.inner_x_m / 2 + margin_m) & (np.abs(p[..., 1]) <= self.inner_y_m / 2 + margin_m)

    def to_dict(self) -> dict:
        return asdict(self)
