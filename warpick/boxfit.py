"""Minimum-volume oriented boxes: the one fit every box of a collision proxy comes from.

:func:`fit_box` fits a box to a point set (a CoACD convex part's vertices, a refined piece's);
:func:`stack_boxes` gathers fitted boxes into an :class:`~warpick.approximation.Approximation`'s
arrays; the quaternion helpers convert box axes (scalar-last ``[x, y, z, w]``, Warp's and
Newton's order). Lengths in metres.
"""

from __future__ import annotations

import numpy as np
import trimesh


def stack_boxes(boxes) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Boxes as (centre [m], quaternion xyzw, half-extents [m], ...) tuples -> the three arrays
    [B, 3], [B, 4], [B, 3] of an :class:`Approximation`."""
    return (np.array([b[0] for b in boxes]), np.array([b[1] for b in boxes]), np.array([b[2] for b in boxes]))


def fit_box(points_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Minimum-volume oriented box of points: (centre [m], quaternion xyzw, half-extents [m]),
    half-extents ascending.

    One face of the box lies on a face of the points' convex hull, and its other two axes are those
    of the smallest rectangle around the hull's projection on that face (whose sides lie along the
    projection's outline, the edges between faces turned towards and away from the face's normal).
    Every face direction of the hull is tried, all at once; where that would cost more than
    :data:`BOX_FIT_WORK` products, the directions are thinned as trimesh's ``oriented_bounds`` thins
    them (one per 0.1 rad of spherical angle), whose box this then equals. Flat or degenerate
    point sets go to trimesh's ``oriented_bounds``.
    """
    from scipy.spatial import QhullError

    points = np.asarray(points_m, dtype=np.float64)
    try:
        axes, half, centre = _hull_box(points)
    except (QhullError, ValueError):
        to_origin, extents = trimesh.bounds.oriented_bounds(points)
        transform = np.linalg.inv(to_origin)
        axes, centre, half = transform[:3, :3], transform[:3, 3].copy(), np.asarray(extents, dtype=np.float64) / 2.0
    if np.linalg.det(axes) < 0:  # keep a proper rotation: flip one box axis
        axes = axes * np.array([1.0, 1.0, -1.0])
    return centre, matrix_to_quat_xyzw(axes), half


BOX_FIT_WORK = 250_000
"""Most (outline edge, outline corner) products :func:`fit_box` spends on every face direction
of a hull before thinning the directions (some milliseconds)."""


def _hull_box(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(axes as columns, half-extents ascending, centre) of the box :func:`fit_box` describes."""
    from scipy.spatial import ConvexHull

    hull = ConvexHull(points)
    vertices = points[hull.vertices]
    normals = hull.equations[:, :3]
    simplices, neighbours = hull.simplices, hull.neighbors
    # Each hull edge once, with the two faces it joins.
    face = np.repeat(np.arange(len(simplices)), 3)
    corner = np.tile(np.arange(3), len(simplices))
    other = neighbours[face, corner]
    start, end = simplices[face, (corner + 1) % 3], simplices[face, (corner + 2) % 3]
    keep = face < other
    face, other, start, end = face[keep], other[keep], start[keep], end[keep]

    def outline(directions):
        """(direction, edge) pairs of each direction's outline, grouped by direction."""
        facing = normals @ directions.T > -1e-10  # faces x directions
        return np.nonzero((facing[face] ^ facing[other]).T)

    lead = np.argmax(np.abs(normals) > 1e-9, axis=1)
    hemisphere = normals * np.sign(normals[np.arange(len(normals)), lead])[:, None]
    _, first = np.unique(np.round(hemisphere, 9), axis=0, return_index=True)
    directions = normals[np.sort(first)]
    which, edge = outline(directions)
    if len(directions) * np.bincount(which).max(initial=0) ** 2 > BOX_FIT_WORK:
        from trimesh import grouping, util

        spherical = util.vector_to_spherical(util.vector_hemisphere(normals))
        directions = normals[grouping.unique_rows(spherical, digits=1)[0]]
        which, edge = outline(directions)
    # Per direction: its outline's edges projected on the face (the rectangle's candidate sides)
    # and their ends (the outline's corners, all the rectangle must hold), padded to a block.
    up = directions[which]
    along = points[end[edge]] - points[start[edge]]
    side = along - np.einsum("ij,ij->i", along, up)[:, None] * up
    length = np.linalg.norm(side, axis=1)
    ok = length > 1e-12 * float(np.ptp(points, axis=0).max())
    count = np.bincount(which, minlength=len(directions))
    offset = np.cumsum(count) - count  # each direction's first pair
    width = count.max()
    slot = np.arange(len(which)) - offset[which]
    sides = np.zeros((len(directions), width, 3))
    sides[which[ok], slot[ok]] = side[ok] / length[ok, None]
    corners = np.repeat(points[start[edge[np.minimum(offset, len(edge) - 1)]]][:, None], 2 * width,
                        axis=1)  # padded with a corner of the same direction (or of none: no sides there)
    corners[which, slot] = points[start[edge]]
    corners[which, width + slot] = points[end[edge]]
    valid = np.zeros(sides.shape[:2], dtype=bool)
    valid[which[ok], slot[ok]] = True
    if not valid.any():
        raise ValueError("no outline edge")
    across = np.cross(directions[:, None, :], sides)
    height = np.ptp(vertices @ directions.T, axis=0)
    volume = np.full(valid.shape, np.inf)
    chunk = max(1, BOX_FIT_WORK // (2 * width * width))
    for lo in range(0, len(directions), chunk):
        block = slice(lo, lo + chunk)
        reach = corners[block].transpose(0, 2, 1)
        x = np.ptp(sides[block] @ reach, axis=2)
        y = np.ptp(across[block] @ reach, axis=2)
        volume[block] = np.where(valid[block], x * y * height[block, None], np.inf)
    u, k = np.unravel_index(int(np.argmin(volume)), volume.shape)
    axes = np.stack([sides[u, k], across[u, k], directions[u]], axis=1)  # right-handed: side x across = up
    local = vertices @ axes
    lo, hi = local.min(axis=0), local.max(axis=0)
    order = np.argsort(hi - lo, kind="stable")
    return axes[:, order], (hi - lo)[order] / 2.0, axes @ ((lo + hi) / 2.0)


def matrix_to_quat_xyzw(rot: np.ndarray) -> np.ndarray:
    """A rotation matrix [3, 3] -> its unit quaternion ``[x, y, z, w]`` with ``w >= 0``."""
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(rot).as_quat()  # scipy's order is scalar-last [x, y, z, w]
    return q if q[3] >= 0 else -q


def quat_xyzw_to_matrix(quats: np.ndarray) -> np.ndarray:
    """Quaternions ``[x, y, z, w]`` ([4] or [B, 4]) -> rotation matrices [B, 3, 3]."""
    from scipy.spatial.transform import Rotation

    quats = np.asarray(quats, dtype=np.float64).reshape(-1, 4)
    return Rotation.from_quat(quats).as_matrix().reshape(-1, 3, 3) if len(quats) else np.zeros((0, 3, 3))
