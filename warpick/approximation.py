"""The collision approximation (the paper's Section III): CoACD parts, one box per part.

:func:`approximate` runs CoACD's convex decomposition on a part's exact mesh, fits one
minimum-volume oriented box (:func:`warpick.boxfit.fit_box`) to each convex part — or, with
``method="refined"``, splits the exact mesh greedily by planes and fits a box to each piece, so
that the box budget goes where the phantom volume is — and measures how well the proxy matches
the part: **coverage** (share of the part's volume inside the proxy) and
**excess** (share of the proxy's volume outside the part), both by uniform sampling.

Results are cached on disk, keyed by the mesh's content and every parameter. The JSON written
by :meth:`Approximation.to_dict` (format ``warpick.approximation``, version 1) is documented in
``docs/formats.md``. Quaternions are scalar-last ``[x, y, z, w]``, Warp's and Newton's order.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
import warnings
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from enum import Enum
from importlib.metadata import version as _pkg_version
from pathlib import Path

import numpy as np
import trimesh

from .boxfit import fit_box, quat_xyzw_to_matrix, stack_boxes
from .errors import WarpickError
from .mesh import mesh_contains, mesh_sha256

FORMAT = "warpick.approximation"
FORMAT_VERSION = 1
ALGORITHM_VERSION = 3  # bump when the decomposition or the figures change; invalidates the cache
REFINE_VERSION = 2  # bump when the refined boxes (warpick/refine.py) change: their cache entries only


class Method(str, Enum):
    """How the proxy is made, and so what collides."""

    BOXES = "boxes"
    """One minimum-volume oriented box per CoACD convex part: the paper's approximation."""
    REFINED = "refined"
    """Boxes of a greedy plane split of the exact mesh, the budget spent where the phantom volume
    is (:mod:`warpick.refine`); each box's ``hulls`` entry is its piece's convex hull."""
    HULLS = "hulls"
    """The CoACD convex parts themselves."""

    @classmethod
    def _missing_(cls, value):
        # "paper" names the paper's approximation, one box per convex part: BOXES by another name.
        return cls.BOXES if value == "paper" else None

    @property
    def collides_boxes(self) -> bool:
        return self is not Method.HULLS


@dataclass(frozen=True, eq=False)
class Approximation:
    """A part's collision proxy in the part's frame (the frame of its mesh) [m].

    Boxes are always fitted (one per convex part, or per piece with ``refined``); ``method``
    says whether the boxes or the convex hulls are the proxy, and ``coverage`` / ``excess`` are
    measured for that proxy.
    """

    method: Method
    centers_m: np.ndarray
    """Box centres [m], shape [box_count, 3]."""
    quats_xyzw: np.ndarray
    """Box orientations, unit quaternions [x, y, z, w], shape [box_count, 4]."""
    half_extents_m: np.ndarray
    """Box half-extents along the box's own axes [m], shape [box_count, 3]."""
    hulls: tuple[tuple[np.ndarray, np.ndarray], ...]
    """CoACD's convex parts: (vertices [V, 3] m, faces [F, 3]) each, one per box."""
    coverage: float
    """Share of points sampled uniformly inside the exact mesh that lie inside the proxy."""
    excess: float
    """Share of points sampled uniformly inside the proxy's union that lie outside the mesh."""
    seconds: float
    """Wall time the approximation took when it was computed [s] (not the cache read)."""
    mesh_sha256: str
    params: dict = field(default_factory=dict)
    from_cache: bool = False

    @property
    def box_count(self) -> int:
        return len(self.centers_m)

    @property
    def shape_count(self) -> int:
        """Number of collision shapes of the proxy (boxes or hulls)."""
        return len(self.hulls) if self.method is Method.HULLS else self.box_count

    def box_rotations(self) -> np.ndarray:
        """Box rotation matrices (columns = box axes in the part frame), shape [box_count, 3, 3]."""
        return quat_xyzw_to_matrix(self.quats_xyzw)

    def box_meshes(self) -> list[trimesh.Trimesh]:
        """The boxes as meshes in the part frame [m] (for drawing and checks)."""
        out = []
        for centre, rot, half in zip(self.centers_m, self.box_rotations(), self.half_extents_m):
            transform = np.eye(4)
            transform[:3, :3], transform[:3, 3] = rot, centre
            out.append(trimesh.creation.box(extents=2.0 * half, transform=transform))
        return out

    def contains(self, points_m: np.ndarray) -> np.ndarray:
        """Which points [m] (shape [N, 3]) lie inside the proxy's union; bool [N]."""
        return _inside_count(self, np.asarray(points_m, dtype=np.float64)) > 0

    def to_dict(self) -> dict:
        """The JSON document of this approximation (``docs/formats.md``)."""
        return {
            "format": FORMAT,
            "version": FORMAT_VERSION,
            "units": "m",
            "quaternion_order": "xyzw",
            "mesh_sha256": self.mesh_sha256,
            "method": self.method.value,
            "params": self.params,
            "coverage": self.coverage,
            "excess": self.excess,
            "seconds": self.seconds,
            "boxes": [
                {"center_m": c.tolist(), "quat_xyzw": q.tolist(), "half_extents_m": h.tolist()}
                for c, q, h in zip(self.centers_m, self.quats_xyzw, self.half_extents_m)
            ],
            "hulls": [{"vertices_m": v.tolist(), "faces": f.tolist()} for v, f in self.hulls],
            "versions": _versions(),
        }

    @classmethod
    def from_dict(cls, doc: dict, *, from_cache: bool = False) -> Approximation:
        """Rebuild an approximation from :meth:`to_dict`'s document; ``ValueError`` if malformed."""
        if doc.get("format") != FORMAT or doc.get("version") != FORMAT_VERSION:
            raise ValueError(f"not a {FORMAT} v{FORMAT_VERSION} document")
        boxes = doc["boxes"]
        centers = np.array([b["center_m"] for b in boxes], dtype=np.float64).reshape(-1, 3)
        quats = np.array([b["quat_xyzw"] for b in boxes], dtype=np.float64).reshape(-1, 4)
        halves = np.array([b["half_extents_m"] for b in boxes], dtype=np.float64).reshape(-1, 3)
        hulls = tuple(
            (np.array(h["vertices_m"], dtype=np.float64).reshape(-1, 3), np.array(h["faces"], dtype=np.int64).reshape(-1, 3))
            for h in doc["hulls"]
        )
        if not (len(centers) == len(hulls) > 0) or not np.isfinite(centers).all() or (halves < 0).any():
            raise ValueError("boxes and hulls do not match")
        return cls(
            method=Method(doc["method"]),
            centers_m=centers,
            quats_xyzw=quats,
            half_extents_m=halves,
            hulls=hulls,
            coverage=float(doc["coverage"]),
            excess=float(doc["excess"]),
            seconds=float(doc["seconds"]),
            mesh_sha256=str(doc["mesh_sha256"]),
            params=dict(doc["params"]),
            from_cache=from_cache,
        )


def approximate(
    mesh: trimesh.Trimesh,
    *,
    max_boxes: int = 10,
    method: Method | str = Method.BOXES,
    seed: int = 0,
    threshold: float = 0.05,
    target_excess: float | None = None,
    samples: int = 20_000,
    cache: bool = True,
    cache_dir: str | Path | None = None,
    device=None,
) -> Approximation:
    """Approximate a part's exact mesh by at most ``max_boxes`` oriented boxes (or convex hulls).

    Args:
        mesh: the part's exact, closed mesh [m] (from :func:`warpick.load_mesh`).
        max_boxes: most convex parts, hence boxes; CoACD merges parts down to it and, should it
            still return more, the pair whose merged box grows least is merged until it fits.
        method: ``"boxes"`` (one minimum-volume oriented box per convex part, the paper's choice),
            ``"refined"`` (boxes of a greedy plane split of the exact mesh, :class:`Method`) or
            ``"hulls"`` (the convex parts themselves, for comparison runs).
        target_excess: with ``"refined"``, stop splitting once the boxes' excess is at most this
            (0-1; fewer boxes, faster simulation); a target the budget cannot reach gives the best
            found with an :class:`~warpick.errors.ApproximationWarning` naming the excess reached.
        seed: CoACD's random seed and the seed of the quality-figure sampling.
        threshold: CoACD's concavity threshold (smaller: more, tighter parts).
        samples: points sampled for each of coverage and excess.
        cache: read and write the on-disk cache.
        cache_dir: cache folder; default ``$WARPICK_CACHE_DIR`` or ``~/.cache/warpick``.
        device: Warp device for the inside tests; ``None`` is Warp's default.

    Returns:
        The :class:`Approximation`; deterministic for a given mesh, parameters and seed.
    """
    method = _check_method(method)
    if isinstance(max_boxes, bool) or not isinstance(max_boxes, (int, np.integer)) or max_boxes < 1:
        raise WarpickError(f"max_boxes must be a whole number >= 1, got {max_boxes!r}")
    if not 0.0 < threshold <= 1.0:
        raise WarpickError(f"threshold must be in (0, 1], got {threshold!r}")
    if samples < 100:
        raise WarpickError(f"samples must be >= 100, got {samples!r}")
    check_target_excess(target_excess, method)
    sha = mesh_sha256(mesh)
    params = _params(method, max_boxes=max_boxes, seed=seed, threshold=threshold, samples=samples,
                     target_excess=target_excess)
    path, cached = _cache_entry(sha, params, cache=cache, cache_dir=cache_dir)
    if cached is None:
        start = time.perf_counter()
        if method is Method.REFINED:
            from .refine import refined_boxes

            with ThreadPoolExecutor(max_workers=1) as pool:
                paper = _paper_boxes(pool, mesh, sha, max_boxes=max_boxes, seed=seed, threshold=threshold,
                                     samples=samples, cache=cache, cache_dir=cache_dir, device=device)
                hulls, (centers, quats, halves), (coverage, excess) = refined_boxes(
                    mesh, max_boxes=int(max_boxes), target_excess=target_excess, paper=paper, samples=samples,
                    seed=seed, device=device)
            cached = Approximation(method, centers, quats, halves, tuple(hulls), coverage, excess,
                                   time.perf_counter() - start, sha, params)
        else:
            hulls = _decompose(mesh, max_boxes=int(max_boxes), seed=int(seed), threshold=float(threshold))
            cached = _fitted(method, mesh, hulls, sha, params, samples=samples, seed=seed, device=device, start=start)
        if path is not None:
            _write_cache(path, cached)
    if target_excess is not None and cached.excess > target_excess:
        from .errors import ApproximationWarning

        warnings.warn(f"target excess {target_excess:g} not reached with at most {max_boxes} boxes: the best found, "
                      f"{cached.box_count} boxes, has excess {cached.excess:.3f} (allow more boxes with --max-boxes)",
                      ApproximationWarning, stacklevel=2)
    return cached


def _params(method: Method, *, max_boxes: int, seed: int, threshold: float, samples: int,
            target_excess: float | None) -> dict:
    """The parameters an approximation's cache entry is keyed by (and that it records)."""
    params = {"max_boxes": int(max_boxes), "method": method.value, "seed": int(seed), "threshold": float(threshold),
              "samples": int(samples)}
    if method is Method.REFINED:
        params["refine_version"] = REFINE_VERSION
    if target_excess is not None:
        params["target_excess"] = float(target_excess)
    return params


def _fitted(method: Method, mesh: trimesh.Trimesh, hulls: list, sha: str, params: dict, *, samples: int, seed: int,
            device, start: float) -> Approximation:
    """The approximation of one box per convex part of ``hulls`` (CoACD's), measured; ``start``:
    when its computation began (``time.perf_counter()``)."""
    centers, quats, halves = stack_boxes([fit_box(v) for v, _ in hulls])
    draft = Approximation(method, centers, quats, halves, tuple(hulls), 0.0, 0.0, 0.0, sha, params)
    coverage, excess = quality(mesh, draft, samples=samples, seed=seed, device=device)
    return Approximation(method, centers, quats, halves, tuple(hulls), coverage, excess, time.perf_counter() - start,
                         sha, params)


def _paper_boxes(pool: ThreadPoolExecutor, mesh: trimesh.Trimesh, sha: str, *, max_boxes: int, seed: int,
                 threshold: float, samples: int, cache: bool, cache_dir, device):
    """A callable that gives the paper's boxes of ``mesh`` (``approximate(method="boxes")``, cached
    as that call caches them). Unless they are cached, CoACD starts now on ``pool``'s thread (its
    C++ core runs without Python's lock), so the refined split's other starts are grown meanwhile;
    the boxes are fitted and measured on the caller's thread when the callable is called."""
    params = _params(Method.BOXES, max_boxes=max_boxes, seed=seed, threshold=threshold, samples=samples,
                     target_excess=None)
    path, cached = _cache_entry(sha, params, cache=cache, cache_dir=cache_dir)
    if cached is not None:
        return lambda: cached

    def timed_decompose():
        start = time.perf_counter()
        hulls = _decompose(mesh, max_boxes=int(max_boxes), seed=int(seed), threshold=float(threshold))
        return hulls, time.perf_counter() - start

    future = pool.submit(timed_decompose)

    def paper() -> Approximation:
        hulls, decompose_s = future.result()
        # Its seconds are CoACD's and the fit's, not those of the refined split's starts it overlapped.
        approx = _fitted(Method.BOXES, mesh, hulls, sha, params, samples=samples, seed=seed, device=device,
                         start=time.perf_counter() - decompose_s)
        if path is not None:
            _write_cache(path, approx)
        return approx

    return paper


def check_target_excess(target_excess: float | None, method: Method | str, *, name: str = "target_excess",
                        method_name: str = "method") -> None:
    """Refuse a target excess outside [0, 1) or for a method other than ``refined``, naming the
    parameters as the caller knows them (``name``, ``method_name``)."""
    if target_excess is None:
        return
    if _check_method(method) is not Method.REFINED:
        raise WarpickError(f"{name} applies to the refined method ({method_name} refined), not {Method(method).value!r}")
    if not 0.0 <= target_excess < 1.0:
        raise WarpickError(f"{name} must be a share in [0, 1), got {target_excess!r}")


def _check_method(method) -> Method:
    try:
        return Method(method)
    except ValueError:
        raise WarpickError(f"unknown method {method!r}; use one of {', '.join(m.value for m in Method)}") from None


def _decompose(mesh: trimesh.Trimesh, *, max_boxes: int, seed: int, threshold: float):
    """CoACD convex parts, at most ``max_boxes`` of them: list of (vertices [m], faces)."""
    import coacd

    coacd.set_log_level("error")
    parts = coacd.run_coacd(
        coacd.Mesh(np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int32)),
        threshold=threshold,
        max_convex_hull=max_boxes,
        seed=seed,
    )
    snap = _VertexSnapper(np.asarray(mesh.vertices, dtype=np.float64))
    hulls = [trimesh.convex.convex_hull(snap(np.asarray(v, dtype=np.float64))) for v, _ in parts if len(v) >= 4]
    hulls = [h for h in hulls if h.volume > 0]
    if not hulls:
        raise WarpickError("CoACD returned no convex part with volume; is the mesh closed?")
    while len(hulls) > max_boxes:
        hulls = _merge_cheapest_pair(hulls)
    # A stable order (by centre) so equal inputs give equal outputs whatever CoACD's order.
    hulls.sort(key=lambda h: tuple(np.round(h.vertices.mean(axis=0), 9)))
    return [(np.asarray(h.vertices, dtype=np.float64), np.asarray(h.faces, dtype=np.int64)) for h in hulls]


class _VertexSnapper:
    """Move points that lie within ``1e-4 x extent`` of an exact-mesh vertex onto that vertex.

    CoACD returns its parts' vertices perturbed by about 6e-5 of the mesh's extent (whatever its
    options; it works in normalised coordinates). Snapping restores the exact corners it kept, so
    that a box fits back to itself; vertices CoACD created on its cut planes move by at most the
    tolerance.
    """

    def __init__(self, vertices_m: np.ndarray):
        from scipy.spatial import cKDTree

        self._vertices = vertices_m
        self._tree = cKDTree(vertices_m)
        self._tol = 1e-4 * float(np.ptp(vertices_m, axis=0).max())

    def __call__(self, points_m: np.ndarray) -> np.ndarray:
        dist, nearest = self._tree.query(points_m)
        out = points_m.copy()
        close = dist <= self._tol
        out[close] = self._vertices[nearest[close]]
        return out


def _merge_cheapest_pair(hulls: list[trimesh.Trimesh]) -> list[trimesh.Trimesh]:
    """Merge the two hulls whose merged oriented box adds the least volume."""
    volumes = [np.prod(fit_box(h.vertices)[2] * 2.0) for h in hulls]
    best = None
    for i in range(len(hulls)):
        for j in range(i + 1, len(hulls)):
            points = np.vstack([hulls[i].vertices, hulls[j].vertices])
            growth = np.prod(fit_box(points)[2] * 2.0) - volumes[i] - volumes[j]
            if best is None or growth < best[0]:
                best = (growth, i, j, points)
    _, i, j, points = best
    merged = trimesh.convex.convex_hull(points)
    return [h for k, h in enumerate(hulls) if k not in (i, j)] + [merged]


# --- quality figures ---------------------------------------------------------------------------


def quality(
    mesh: trimesh.Trimesh, approx: Approximation, *, samples: int = 20_000, seed: int = 0, device=None
) -> tuple[float, float]:
    """(coverage, excess) of ``approx``'s proxy against the exact ``mesh``, by uniform sampling.

    Coverage samples the mesh's interior (rejection in its bounding box, Warp inside test) and
    counts points inside the proxy. Excess samples the proxy's union uniformly (points drawn in
    each shape in proportion to its volume, weighted by 1 / number of shapes that contain them)
    and counts the weight outside the mesh.
    """
    rng = np.random.default_rng(seed)
    inner = _sample_inside_mesh(mesh, samples, rng, device=device)
    coverage = float(np.mean(_inside_count(approx, inner) > 0))
    points, weights = _sample_proxy_union(approx, samples, rng)
    outside = ~mesh_contains(mesh, points, device=device)
    excess = float(np.sum(weights * outside) / np.sum(weights))
    return coverage, excess


def phantom_points(mesh: trimesh.Trimesh, approx: Approximation, *, count: int = 4000, seed: int = 0,
                   device=None) -> np.ndarray:
    """The proxy's phantom volume as points [P, 3] [m]: of ``count`` points uniform in the proxy's
    union, those outside the exact mesh (so ``P / count`` estimates the excess)."""
    rng = np.random.default_rng(seed)
    points, weights = _sample_proxy_union(approx, count, rng)
    points = points[rng.random(len(points)) < weights]  # thinned by 1 / cover: uniform in the union
    return points[~mesh_contains(mesh, points, device=device)]


def _sample_inside_mesh(mesh: trimesh.Trimesh, count: int, rng: np.random.Generator, *, device=None) -> np.ndarray:
    lo, hi = mesh.bounds
    return _rejection_sample(lo, hi, count, lambda p: mesh_contains(mesh, p, device=device), rng,
                             fill=mesh.volume / float(np.prod(hi - lo)))


def _rejection_sample(lo, hi, count: int, accept, rng: np.random.Generator, *, fill: float) -> np.ndarray:
    """``count`` points uniform in the region ``accept`` (bool per point) marks within box [lo, hi].

    ``fill`` is the region's expected share of the box: it sizes each batch.
    """
    found, have = [], 0
    while have < count:
        batch = rng.uniform(lo, hi, size=(int((count - have) / max(fill, 1e-3) * 1.2) + 64, 3))
        keep = batch[accept(batch)]
        found.append(keep)
        have += len(keep)
    return np.vstack(found)[:count] if found else np.zeros((0, 3))


def _shape_volumes(approx: Approximation) -> np.ndarray:
    if approx.method.collides_boxes:
        return np.prod(2.0 * approx.half_extents_m, axis=1)
    return np.array([trimesh.Trimesh(v, f).volume for v, f in approx.hulls])


def _sample_proxy_union(approx: Approximation, count: int, rng: np.random.Generator):
    """Points uniform in each proxy shape (count in proportion to volume) and their 1/cover weight."""
    volumes = _shape_volumes(approx)
    per_shape = rng.multinomial(count, volumes / volumes.sum())
    points = []
    if approx.method.collides_boxes:
        rots = approx.box_rotations()
        for n, centre, rot, half in zip(per_shape, approx.centers_m, rots, approx.half_extents_m):
            local = rng.uniform(-half, half, size=(n, 3))
            points.append(local @ rot.T + centre)
    else:
        for n, (vertices, _) in zip(per_shape, approx.hulls):
            points.append(_sample_in_hull(vertices, n, rng))
    points = np.vstack(points)
    return points, 1.0 / np.maximum(_inside_count(approx, points), 1)


def _sample_in_hull(vertices: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    normals, offsets = _hull_halfspaces(vertices)
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    fill = trimesh.convex.convex_hull(vertices).volume / float(np.prod(hi - lo))
    return _rejection_sample(lo, hi, count, lambda p: (p @ normals.T + offsets <= 0).all(axis=1), rng, fill=fill)


def _hull_halfspaces(vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    from scipy.spatial import ConvexHull

    eq = ConvexHull(vertices).equations  # n . x + d <= 0 inside
    return eq[:, :3], eq[:, 3]


def _inside_count(approx: Approximation, points: np.ndarray) -> np.ndarray:
    """How many proxy shapes contain each point [N, 3] (int [N])."""
    count = np.zeros(len(points), dtype=np.int64)
    tol = 1e-9
    if approx.method.collides_boxes:
        for centre, rot, half in zip(approx.centers_m, approx.box_rotations(), approx.half_extents_m):
            local = (points - centre) @ rot
            count += (np.abs(local) <= half + tol).all(axis=1)
    else:
        for vertices, _ in approx.hulls:
            normals, offsets = _hull_halfspaces(vertices)
            count += (points @ normals.T + offsets <= tol).all(axis=1)
    return count


# --- cache ---------------------------------------------------------------------------------------


def default_cache_dir() -> Path:
    """``$WARPICK_CACHE_DIR`` or ``~/.cache/warpick``."""
    return Path(os.environ.get("WARPICK_CACHE_DIR") or Path.home() / ".cache" / "warpick")


def _versions() -> dict:
    from . import __version__

    return {"warpick": __version__, "coacd": _pkg_version("coacd"), "trimesh": trimesh.__version__}


def _cache_path(sha: str, params: dict, cache_dir) -> Path:
    key = {"mesh_sha256": sha, "params": params, "algorithm": ALGORITHM_VERSION, "coacd": _pkg_version("coacd")}
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()
    return Path(cache_dir or default_cache_dir()) / "approx" / f"{digest}.json"


def _cache_entry(sha: str, params: dict, *, cache: bool, cache_dir) -> tuple[Path | None, Approximation | None]:
    """(where the cache entry of these parameters goes, the entry if it is there and readable);
    ``(None, None)`` without the cache."""
    path = _cache_path(sha, params, cache_dir) if cache else None
    return path, (_read_cache(path) if path is not None and path.exists() else None)


def _read_cache(path: Path) -> Approximation | None:
    try:
        return Approximation.from_dict(json.loads(path.read_text()), from_cache=True)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        warnings.warn(f"{path}: corrupt approximation cache entry ({exc}); recomputing", stacklevel=3)
        return None


def _write_cache(path: Path, approx: Approximation) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(json.dumps(approx.to_dict()))
        os.replace(tmp, path)  # atomic: a reader never sees half a file
    except OSError as exc:
        warnings.warn(f"{path}: cannot write the approximation cache ({exc}); continuing without it", stacklevel=3)
