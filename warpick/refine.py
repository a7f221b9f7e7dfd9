"""Refined box compounds: the box budget spent where the phantom volume is (``method="refined"``).

A greedy binary split of the part's exact mesh: each step cuts one piece by a plane (each of
its box's three axes at :data:`SPLIT_OFFSETS`), exactly (manifold3d), refits a minimum-volume box
to each half, and takes the split that removes the most box volume of all pieces. Every box holds
its piece and the pieces make up the mesh, so coverage is 1. A part with a through hole (a nut,
a ring, a bushing, a gear) also starts from sectors around the hole's axis (:func:`sector_pieces`):
one plane cut at a time never separates a ring's wall from its hole, and a box per sector does.
:func:`refined_boxes` is what :func:`warpick.approximate` runs; :func:`refined_curve` measures the
plane split's excess against the box count.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
import trimesh

from .approximation import Approximation, Method, quality
from .boxfit import fit_box, quat_xyzw_to_matrix, stack_boxes
from .errors import WarpickError

MIN_SPLIT_GAIN = 0.005
"""A split must remove at least this share of the part's volume from the boxes to be made."""
SPLIT_OFFSETS = (0.15, 0.3, 0.45, 0.5, 0.55, 0.7, 0.85)
"""Where along each box axis a piece may be cut (shares of its extent along the axis)."""
SECTOR_PHASES = 6
"""Rotations of the sectors tried for each sector count (evenly over one sector's angle)."""
SECTOR_STARTS = 1
"""How many of the best sector layouts (by summed box volume) are grown and measured."""


def refined_boxes(mesh: trimesh.Trimesh, *, max_boxes: int, target_excess: float | None,
                  paper: Approximation | Callable[[], Approximation], samples: int, seed: int, device=None):
    """The refined boxes of ``mesh``: (hulls, (centres, quats, half-extents), (coverage, excess)).

    The split stops at ``max_boxes`` pieces, when no split removes :data:`MIN_SPLIT_GAIN` of the
    part's volume, or when the excess the boxes imply (``1 - part volume / their summed volume``,
    never below the true one) reaches ``target_excess``. Two starts are grown: the whole mesh,
    and the mesh inside each of the paper's boxes (``paper``, CoACD's parts); the one with the
    lower measured excess is kept, so the result is never looser than the paper's boxes cut to
    the mesh. A part with a through hole (:func:`hole_axes`) adds its best sector layouts
    (:func:`sector_layouts`) as further starts. ``hulls`` are the kept pieces' convex hulls, one per box.

    ``paper`` may be a callable that gives the paper's boxes: it is called once every other start
    has been grown, so that CoACD can run meanwhile (:func:`warpick.approximate` does so).
    """
    import manifold3d as mf

    whole = as_manifold(mesh)
    starts = [[whole]]
    for hole in hole_axes(mesh):
        starts += sector_layouts(whole, hole, max_boxes=max_boxes)
        starts += layered_sector_layouts(whole, mesh, hole, max_boxes=max_boxes)

    def grow(start: list) -> tuple:
        pieces = _grow_split(list(start), float(mesh.volume), max_boxes=max_boxes, target_excess=target_excess)
        boxes = stack_boxes([piece_box(p) for p in pieces])
        return pieces, boxes, box_quality(mesh, boxes, samples=samples, seed=seed, device=device)

    grown = [grow(start) for start in starts]
    # The paper's start last (CoACD may still be running), but second in the order that breaks ties.
    papers = paper() if callable(paper) else paper
    inside_paper = []
    for centre, rot, half in zip(papers.centers_m, papers.box_rotations(), papers.half_extents_m):
        transform = np.hstack([rot, centre[:, None]])
        piece = whole ^ mf.Manifold.cube((2.0 * half).tolist(), True).transform(transform.tolist())
        if not piece.is_empty():
            inside_paper.append(piece)
    grown.insert(1, grow(inside_paper))
    best = min(grown, key=lambda g: g[2][1])  # the first of equal excesses
    pieces, boxes, figures = best
    hulls = []
    for piece in pieces:
        hull = trimesh.convex.convex_hull(_piece_vertices(piece))
        hulls.append((np.asarray(hull.vertices, dtype=np.float64), np.asarray(hull.faces, dtype=np.int64)))
    return hulls, boxes, figures


def refined_curve(mesh: trimesh.Trimesh, *, max_boxes: int = 32, samples: int = 20_000, seed: int = 0,
                  device=None) -> list[tuple[int, float, float]]:
    """(boxes, coverage, excess) of the refined split of the whole mesh after each split, up to
    ``max_boxes`` boxes (with no minimum gain): where adding boxes stops paying, for a part whose
    goal cannot be met within the usual budget."""
    curve = []

    def measure(pieces):
        boxes = stack_boxes([piece_box(p) for p in pieces])
        curve.append((len(pieces), *box_quality(mesh, boxes, samples=samples, seed=seed, device=device)))

    _grow_split([as_manifold(mesh)], float(mesh.volume), max_boxes=max_boxes, target_excess=None, min_gain=0.0,
                snapshot=measure)
    return curve


def hole_axes(mesh: trimesh.Trimesh) -> list[tuple[np.ndarray, np.ndarray]]:
    """(point [m], unit direction) of each axis of the part's oriented bounding box along which the
    line through the part's centre (its centre of mass, or its box's centre) misses the part while
    the part surrounds it (of rays from the centre across the axis, every 30°, at most two miss
    it: a split ring's gap may): the axis of a through hole. An L or a U, whose centre lies
    outside it too, is not surrounded."""
    transform = mesh.bounding_box_oriented.primitive.transform
    axes = np.asarray(transform[:3, :3])
    reach = 2.0 * float(np.linalg.norm(mesh.extents)) + 1.0
    found = []
    for k in range(3):
        axis, across = axes[:, k], axes[:, (k + 1) % 3]
        other = np.cross(axis, across)
        angles = np.radians(np.arange(0, 360, 30))
        radial = np.outer(np.cos(angles), across) + np.outer(np.sin(angles), other)
        for centre in (np.asarray(mesh.center_mass), np.asarray(transform[:3, 3])):
            origin = centre - reach * axis
            if mesh.contains(centre[None])[0] or mesh.ray.intersects_any(origin[None], axis[None])[0]:
                continue
            if mesh.ray.intersects_any(np.repeat(centre[None], len(radial), axis=0), radial).sum() >= len(radial) - 2:
                found.append((centre, axis.copy()))
                break
    return found


def sector_pieces(whole, point_m: np.ndarray, axis: np.ndarray, count: int, phase_rad: float) -> list:
    """The solid ``whole`` cut into ``count`` equal sectors around the line through ``point_m``
    along ``axis`` (the first starting at ``phase_rad`` from a fixed direction across it); empty
    sectors left out."""
    if count == 1:
        return [whole]
    e1 = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    pieces = []
    for j in range(count):
        lo, hi = phase_rad + 2 * np.pi * j / count, phase_rad + 2 * np.pi * (j + 1) / count
        n_lo = -np.sin(lo) * e1 + np.cos(lo) * e2  # the sector lies on this side of the plane at angle lo ...
        n_hi = np.sin(hi) * e1 - np.cos(hi) * e2  # ... and on this side of the one at angle hi
        piece = whole.trim_by_plane(n_lo.tolist(), float(n_lo @ point_m))
        piece = piece.trim_by_plane(n_hi.tolist(), float(n_hi @ point_m))
        if not piece.is_empty():
            pieces.append(piece)
    return pieces


def sector_layouts(whole, hole: tuple[np.ndarray, np.ndarray], *, max_boxes: int) -> list[list]:
    """The :data:`SECTOR_STARTS` sector layouts around a hole (:func:`sector_pieces`: 3 to
    ``max_boxes`` sectors, :data:`SECTOR_PHASES` rotations each) whose boxes' union is the
    smallest (neighbouring sectors' boxes overlap near the hole: their summed volume misleads)."""
    point, axis = hole
    scored = []
    for count in range(3, max_boxes + 1):
        for k in range(SECTOR_PHASES):
            pieces = sector_pieces(whole, point, axis, count, 2 * np.pi * k / (count * SECTOR_PHASES))
            if len(pieces) >= 2:
                scored.append((union_volume([piece_box(p) for p in pieces]), count, k, pieces))
    scored.sort(key=lambda item: item[:3])
    return [pieces for *_, pieces in scored[:SECTOR_STARTS]]


LAYER_SECTOR_COUNTS = (1, 3, 4, 5, 6, 8)
"""Sector counts tried per layer (1: the layer whole) by :func:`layered_sector_layouts`."""
LAYER_SECTOR_PHASES = 3
MAX_LAYER_CUTS = 4


def layered_sector_layouts(whole, mesh: trimesh.Trimesh, hole: tuple[np.ndarray, np.ndarray], *,
                           max_boxes: int) -> list[list]:
    """A part whose profile steps along its hole's axis (a flange on a tube): cut across the axis
    at a step (a height where the mesh has vertices, strictly between its ends; at most
    :data:`MAX_LAYER_CUTS` such heights, else none), each layer cut into its own sectors
    (:data:`LAYER_SECTOR_COUNTS`); the layout with the least summed union of the two layers'
    boxes within the budget, or nothing."""
    point, axis = hole
    heights = np.unique(np.round((np.asarray(mesh.vertices) - point) @ axis, 4))[1:-1]
    if not 0 < len(heights) <= MAX_LAYER_CUTS:
        return []
    best = None
    for height in heights:
        offset = float(point @ axis + height)
        layers = [whole.trim_by_plane(axis.tolist(), offset), whole.trim_by_plane((-axis).tolist(), -offset)]
        if any(layer.is_empty() for layer in layers):
            continue
        options = [_layer_options(layer, point, axis, max_boxes - 1) for layer in layers]
        for n_a, (volume_a, pieces_a) in options[0].items():
            for n_b, (volume_b, pieces_b) in options[1].items():
                if n_a + n_b <= max_boxes and (best is None or volume_a + volume_b < best[0]):
                    best = (volume_a + volume_b, pieces_a + pieces_b)
    return [] if best is None else [best[1]]


def _layer_options(layer, point: np.ndarray, axis: np.ndarray, max_boxes: int) -> dict:
    """Sector count -> (union volume of its boxes [m³], pieces) of a layer's best rotation."""
    options = {}
    for count in (c for c in LAYER_SECTOR_COUNTS if c <= max_boxes):
        for k in range(LAYER_SECTOR_PHASES if count > 1 else 1):
            pieces = sector_pieces(layer, point, axis, count, 2 * np.pi * k / (count * LAYER_SECTOR_PHASES))
            if not pieces:
                continue
            volume = union_volume([piece_box(p) for p in pieces])
            if count not in options or volume < options[count][0]:
                options[count] = (volume, pieces)
    return options


def union_volume(boxes, *, samples: int = 40_000, seed: int = 0) -> float:
    """Volume [m³] of the union of boxes (each (centre [m], quaternion xyzw, half-extents [m], ...)),
    by counting seeded uniform points of their joint bounding box that fall in any."""
    centres = np.array([b[0] for b in boxes])
    rots = quat_xyzw_to_matrix(np.array([b[1] for b in boxes]))
    halves = np.array([b[2] for b in boxes])
    reach = np.abs(rots) @ halves[:, :, None]  # each box's half-size along the world axes
    lo = (centres - reach[:, :, 0]).min(axis=0)
    hi = (centres + reach[:, :, 0]).max(axis=0)
    points = np.random.default_rng(seed).uniform(lo, hi, size=(samples, 3))
    local = np.einsum("bji,bpj->bpi", rots, points[None] - centres[:, None])  # R^T (p - c), per box
    inside = (np.abs(local) <= halves[:, None]).all(axis=2).any(axis=0)
    return float(inside.mean() * np.prod(hi - lo))


def as_manifold(mesh: trimesh.Trimesh):
    """The exact mesh as a manifold3d solid (what the plane cuts work on)."""
    import manifold3d as mf

    whole = mf.Manifold(mf.Mesh(vert_properties=np.asarray(mesh.vertices, dtype=np.float32),
                                tri_verts=np.asarray(mesh.faces, dtype=np.uint32)))
    if whole.status() != mf.Error.NoError or whole.is_empty():
        raise WarpickError(f"the mesh cannot be cut into pieces ({whole.status()}); use the paper's method (boxes)")
    return whole


def box_quality(mesh: trimesh.Trimesh, boxes, *, samples: int, seed: int, device=None) -> tuple[float, float]:
    """(coverage, excess) of boxes (centres, quats, half-extents) against the exact mesh; the
    boxes' hulls play no part in a box proxy's figures, so none are made."""
    centers, quats, halves = boxes
    no_hulls = tuple((np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)) for _ in centers)
    draft = Approximation(Method.REFINED, centers, quats, halves, no_hulls, 0.0, 0.0, 0.0, "", {})
    return quality(mesh, draft, samples=samples, seed=seed, device=device)


def _grow_split(pieces: list, part_volume_m3: float, *, max_boxes: int, target_excess: float | None,
                min_gain: float | None = None, snapshot=None) -> list:
    """Split pieces greedily (module docstring) and return them; ``snapshot(pieces)`` is called
    with the pieces before each split and at the end (for the excess-against-boxes curve).
    ``min_gain``: the least share of the part's volume a split must remove (:data:`MIN_SPLIT_GAIN`)."""
    min_gain = MIN_SPLIT_GAIN if min_gain is None else min_gain
    boxes = [piece_box(p) for p in pieces]
    splits = [_best_split(p, b) for p, b in zip(pieces, boxes)]
    recorded = None  # the piece count last given to snapshot
    while len(pieces) < max_boxes:
        if snapshot is not None:
            snapshot(list(pieces))
            recorded = len(pieces)
        if target_excess is not None and 1.0 - part_volume_m3 / sum(b[3] for b in boxes) <= target_excess:
            break
        i = max(range(len(pieces)), key=lambda k: splits[k][0] if splits[k] else -np.inf)
        if splits[i] is None or splits[i][0] <= min_gain * part_volume_m3:
            break
        _, a, b, box_a, box_b = splits[i]
        pieces[i], boxes[i] = a, box_a
        pieces.append(b)
        boxes.append(box_b)
        splits[i] = _best_split(a, box_a)
        splits.append(_best_split(b, box_b))
    if snapshot is not None and recorded != len(pieces):
        snapshot(list(pieces))  # the final state, unless the loop recorded it
    return pieces


def _piece_vertices(piece) -> np.ndarray:
    return np.asarray(piece.to_mesh().vert_properties, dtype=np.float64)[:, :3]


def piece_box(piece) -> tuple:
    """(centre [m], quaternion xyzw, half-extents [m], volume [m³]) of a piece's minimum-volume box."""
    centre, quat, half = fit_box(_piece_vertices(piece))
    return centre, quat, half, float(np.prod(2.0 * half))


def _best_split(piece, box) -> tuple | None:
    """(box volume removed, half a, half b, box a, box b) of the best plane cut, or None."""
    centre, quat, _, volume = box
    axes = quat_xyzw_to_matrix(quat)[0]
    vertices = _piece_vertices(piece)
    best = None
    for k in range(3):
        normal = axes[:, k]
        along = vertices @ normal
        lo, hi = float(along.min()), float(along.max())
        for share in SPLIT_OFFSETS:
            a, b = piece.split_by_plane(normal.tolist(), lo + share * (hi - lo))
            if a.is_empty() or b.is_empty():
                continue
            box_a, box_b = piece_box(a), piece_box(b)
            gain = volume - box_a[3] - box_b[3]
            if best is None or gain > best[0]:
                best = (gain, a, b, box_a, box_b)
    return best
