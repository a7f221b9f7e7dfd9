"""The collision proxy of a part: which geometry collides (the exact mesh is always what the camera sees).

:func:`proxy_approximation` is the one mapping from a :class:`Proxy` kind to the
:func:`~warpick.approximate` call that makes it; the scene, the pile generator and the
experiments all go through it.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np

from .errors import WarpickError

REFERENCE_THRESHOLD = 0.02
"""CoACD concavity threshold of the reference geometry."""
REFERENCE_MAX_PARTS = 32
"""Most convex hulls of the reference geometry."""


class Proxy(str, Enum):
    """Collision geometry of the parts (the exact mesh is always what the camera sees)."""

    BOXES = "boxes"
    """One oriented box per CoACD convex part (at most ``max_boxes``): the paper's approximation."""
    REFINED = "refined"
    """Boxes of a greedy plane split of the exact mesh (at most ``max_boxes``): the budget spent where
    the phantom volume is (:class:`~warpick.approximation.Method`)."""
    HULLS = "hulls"
    """The CoACD convex parts themselves (at most ``max_boxes``)."""
    REFERENCE = "reference"
    """High-fidelity reference: a fine CoACD decomposition (concavity threshold 0.02, up to 32
    convex hulls) collided as convex meshes; the geometry closest to the exact mesh that Newton
    collides robustly and fast on a CPU."""

    @property
    def collides_boxes(self) -> bool:
        """Whether the proxy's collision shapes are boxes."""
        return self in (Proxy.BOXES, Proxy.REFINED)

    @classmethod
    def parse(cls, value: Proxy | str) -> Proxy:
        """The proxy named ``value``, or a clear error listing the choices."""
        try:
            return cls(value)
        except ValueError:
            raise WarpickError(f"unknown proxy {value!r}; use one of {', '.join(p.value for p in cls)}") from None


@dataclass(frozen=True)
class ProxyShapes:
    """A part's collision shapes in the part's frame [m].

    ``kind`` is ``box`` (``centers_m`` [B, 3], ``quats_xyzw`` [B, 4], ``half_extents_m`` [B, 3])
    or ``hull`` (``hulls``: (vertices [V, 3] m, faces [F, 3]) each).
    """

    kind: str
    shape_count: int
    centers_m: np.ndarray | None = None
    quats_xyzw: np.ndarray | None = None
    half_extents_m: np.ndarray | None = None
    hulls: tuple = ()

    def points(self) -> np.ndarray:
        """Every vertex of the collision shapes [P, 3] (box corners or hull vertices) in the part frame [m]."""
        return np.vstack(self.points_by_shape())

    def points_by_shape(self) -> list[np.ndarray]:
        """Each collision shape's vertices [P_i, 3] (box corners or hull vertices) in the part frame [m]."""
        if self.kind == "hull":
            return [np.asarray(v, dtype=float) for v, _ in self.hulls]
        from scipy.spatial.transform import Rotation

        signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)
        rot = Rotation.from_quat(self.quats_xyzw).as_matrix()  # [B, 3, 3]
        corners = np.einsum("bij,bkj->bki", rot, signs[None] * self.half_extents_m[:, None, :])
        return list(corners + self.centers_m[:, None, :])


def proxy_approximation(mesh, proxy: Proxy | str, *, max_boxes: int = 10, seed: int = 0):
    """The :class:`~warpick.approximation.Approximation` behind a proxy kind (cached on disk)."""
    from .approximation import approximate

    proxy = Proxy.parse(proxy)
    if proxy.collides_boxes:
        return approximate(mesh, max_boxes=max_boxes, method=proxy.value, seed=seed)
    if proxy is Proxy.HULLS:
        return approximate(mesh, max_boxes=max_boxes, method="hulls", seed=seed)
    return approximate(mesh, max_boxes=REFERENCE_MAX_PARTS, method="hulls", threshold=REFERENCE_THRESHOLD, seed=seed)


def proxy_shapes(mesh, proxy: Proxy | str, *, max_boxes: int = 10, seed: int = 0) -> ProxyShapes:
    """The collision shapes of a part's ``mesh`` for a proxy kind (see :class:`Proxy`)."""
    proxy = Proxy.parse(proxy)
    a = proxy_approximation(mesh, proxy, max_boxes=max_boxes, seed=seed)
    if proxy.collides_boxes:
        return ProxyShapes("box", a.box_count, centers_m=a.centers_m, quats_xyzw=a.quats_xyzw,
                           half_extents_m=a.half_extents_m)
    return ProxyShapes("hull", len(a.hulls), hulls=tuple(a.hulls))
