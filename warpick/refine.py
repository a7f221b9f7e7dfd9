"""Refined box compounds: the box budget spent where the phantom volume is (``method="refined"``).

A greedy binary split of the part's exact mesh: each step cuts one piece by a plane (each of
its box's three axes at :data:`SPLIT_OFFSETS`), exactly (manifold3d), refits a minimum-volume box
to each half, and takes the split that removes the most box volume of all pieces. Every box holds
its piece and the pieces make up the mesh, so coverage is 1. :func:`refined_boxes` is what
:func:`warpick.approximate` runs; :func:`refined_curve` measures excess against the box count.
"""

from __future__ import annotations

import numpy as np
import trimesh

from .approximation import Approximation, Method, _fit_box, _quat_xyzw_to_matrix, quality, stack_boxes
from .errors import WarpickError

MIN_SPLIT_GAIN = 0.005
"""A split must remove at least this share of the part's volume from the boxes to be made."""
SPLIT_OFFSETS = (0.15, 0.3, 0.45, 0.5, 0.55, 0.7, 0.85)
"""Where along each box axis a piece may be cut (shares of its extent along the axis)."""


def refined_boxes(mesh: trimesh.Trimesh, *, max_boxes: int, target_excess: float | None, paper: Approximation,
                  samples: int, seed: int, device=None):
    """The refined boxes of ``mesh``: (hulls, (centres, quats, half-extents), (coverage, excess)).

    The split stops at ``max_boxes`` pieces, when no split removes :data:`MIN_SPLIT_GAIN` of the
    part's volume, or when the excess the boxes imply (``1 - part volume / their summed volume``,
    never below the true one) reaches ``target_excess``. Two starts are grown: the whole mesh,
    and the mesh inside each of the paper's boxes (``paper``, CoACD's parts); the one with the
    lower measured excess is kept, so the result is never looser than the paper's boxes cut to
    the mesh. ``hulls`` are the kept pieces' convex hulls, one per box.
    """
    import manifold3d as mf

    whole = _manifold(mesh)
    inside_paper = []
    for centre, rot, half in zip(paper.centers_m, paper.box_rotations(), paper.half_extents_m):
        transform = np.hstack([rot, centre[:, None]])
        piece = whole ^ mf.Manifold.cube((2.0 * half).tolist(), True).transform(transform.tolist())
        if not piece.is_empty():
            inside_paper.append(piece)
    best = None
    for start in ([whole], inside_paper):
        pieces = _grow_split(list(start), float(mesh.volume), max_boxes=max_boxes, target_excess=target_excess)
        boxes = stack_boxes([_piece_box(p) for p in pieces])
        figures = _box_quality(mesh, boxes, samples=samples, seed=seed, device=device)
        if best is None or figures[1] < best[2][1]:
            best = (pieces, boxes, figures)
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
        boxes = stack_boxes([_piece_box(p) for p in pieces])
        curve.append((len(pieces), *_box_quality(mesh, boxes, samples=samples, seed=seed, device=device)))

    _grow_split([_manifold(mesh)], float(mesh.volume), max_boxes=max_boxes, target_excess=None, min_gain=0.0,
                snapshot=measure)
    return curve


def _manifold(mesh: trimesh.Trimesh):
    """The exact mesh as a manifold3d solid (what the plane cuts work on)."""
    import manifold3d as mf

    whole = mf.Manifold(mf.Mesh(vert_properties=np.asarray(mesh.vertices, dtype=np.float32),
                                tri_verts=np.asarray(mesh.faces, dtype=np.uint32)))
    if whole.status() != mf.Error.NoError or whole.is_empty():
        raise WarpickError(f"the mesh cannot be cut into pieces ({whole.status()}); use the paper's method (boxes)")
    return whole


def _box_quality(mesh: trimesh.Trimesh, boxes, *, samples: int, seed: int, device=None) -> tuple[float, float]:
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
    boxes = [_piece_box(p) for p in pieces]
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


def _piece_box(piece) -> tuple:
    """(centre [m], quaternion xyzw, half-extents [m], volume [m³]) of a piece's minimum-volume box."""
    centre, quat, half = _fit_box(_piece_vertices(piece))
    return centre, quat, half, float(np.prod(2.0 * half))


def _best_split(piece, box) -> tuple | None:
    """(box volume removed, half a, half b, box a, box b) of the best plane cut, or None."""
    centre, quat, _, volume = box
    axes = _quat_xyzw_to_matrix(quat)[0]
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
            box_a, box_b = _piece_box(a), _piece_box(b)
            gain = volume - box_a[3] - box_b[3]
            if best is None or gain > best[0]:
                best = (gain, a, b, box_a, box_b)
    return best
