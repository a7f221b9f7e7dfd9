"""From a real depth sensor to the planner's height map: sensor units, noise, reprojection, holes.

- :func:`sensor_depth_m`: a sensor's depth image (16-bit units or float metres) as float32 metres,
  NaN where the sensor has no depth, refused when its size or its units cannot be the camera's.
- :class:`DepthNoise`: a structured-light / active-stereo noise model (noise growing with range,
  dropouts at depth edges, holes, missing pixels) for simulated images.
- :func:`reproject`: a pinhole depth image, seen from any pose, as the orthographic top-down
  height map over the bin that the planner reads. The image becomes a surface (each pixel a
  point in the bin frame, neighbouring pixels joined by triangles except across depth steps),
  drawn top-down: each cell of the map gets the nearest surface at its centre. Cells the surface
  does not cover (occluded, outside the view, missing depth: *holes*) take the depth of the
  nearest seen cell, and are marked: :class:`HeightMap` says how much was filled.
  Simulated piles seen through a sensor (``SimulateConfig.sensor``) go through the same function,
  so a planner trained on them has seen the same filling.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from .camera import BinPose, OrthoCamera, PinholeCamera, quat_matrix
from .errors import WarpickError

MAX_DEPTH_M = 20.0
"""Depth beyond this cannot be a bin-picking sensor's metres (likely millimetres or sensor units)."""
MIN_DEPTH_M = 0.02


@dataclass(frozen=True)
class DepthNoise:
    """Depth-sensor noise for simulated images (off by default: ``SimulateConfig.depth_noise``).

    The depth error is Gaussian with a standard deviation growing with range,
    ``sigma_m + sigma_per_m2 * depth**2`` (the square law of triangulating sensors); pixels next
    to a depth step of more than ``edge_jump_m`` are missing with probability ``edge_dropout``
    (the shadows and mixed pixels of structured light and stereo at object edges); discs of
    ``hole_radius_px`` are missing, ``holes_per_mpx`` per million pixels (specular or dark
    patches); and any pixel is missing with probability ``dropout``. Missing pixels are NaN.
    """

    sigma_m: float = 0.0005
    """Standard deviation of the depth noise at zero range [m]."""
    sigma_per_m2: float = 0.0
    """Growth of the standard deviation with the squared depth [1/m]."""
    dropout: float = 0.0
    """Probability that any pixel is missing."""
    edge_jump_m: float = 0.01
    """A depth step larger than this between neighbouring pixels is an edge [m]."""
    edge_dropout: float = 0.0
    """Probability that a pixel at an edge is missing."""
    holes_per_mpx: float = 0.0
    """Missing discs per million pixels."""
    hole_radius_px: float = 4.0

    def __post_init__(self):
        for name in ("sigma_m", "sigma_per_m2", "edge_jump_m", "holes_per_mpx", "hole_radius_px"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise WarpickError(f"DepthNoise.{name} must be >= 0, got {value}")
        for name in ("dropout", "edge_dropout"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise WarpickError(f"DepthNoise.{name} must be a probability in [0, 1], got {value}")

    @classmethod
    def preset(cls, name: str) -> DepthNoise:
        """``stereo``: an active-stereo / structured-light sensor at bin range (about 1.2 mm at 0.5 m,
        half the edge pixels lost, a few holes); ``ideal``: no noise at all."""
        if name == "stereo":
            return cls(sigma_m=0.0002, sigma_per_m2=0.004, dropout=0.002, edge_jump_m=0.01, edge_dropout=0.5,
                       holes_per_mpx=20.0, hole_radius_px=4.0)
        if name == "ideal":
            return cls(sigma_m=0.0)
        raise WarpickError(f"unknown depth-noise preset {name!r} (stereo, ideal)")

    def apply(self, depth_m: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """A noisy copy of a depth image [m] (NaN: no return)."""
        depth = np.asarray(depth_m, dtype=np.float32)
        missing = np.zeros(depth.shape, dtype=bool)
        if self.edge_dropout > 0:
            edges = depth_edges(depth, self.edge_jump_m)
            missing |= edges & (rng.random(depth.shape) < self.edge_dropout)
        if self.holes_per_mpx > 0:
            missing |= _holes(depth.shape, self.holes_per_mpx, self.hole_radius_px, rng)
        if self.dropout > 0:
            missing |= rng.random(depth.shape) < self.dropout
        sigma = self.sigma_m + self.sigma_per_m2 * np.nan_to_num(depth, nan=0.0) ** 2
        out = (depth + rng.normal(0.0, 1.0, size=depth.shape) * sigma).astype(np.float32)
        out[missing] = np.nan
        return out


def depth_edges(depth_m: np.ndarray, jump_m: float) -> np.ndarray:
    """Pixels with depth that have a 4-neighbour more than ``jump_m`` nearer or farther, or one
    without depth (bool)."""
    d = np.where(np.isnan(depth_m), np.inf, depth_m)
    edge = np.zeros(d.shape, dtype=bool)
    with np.errstate(invalid="ignore"):
        dv = ~(np.abs(np.diff(d, axis=0)) <= jump_m)
        dh = ~(np.abs(np.diff(d, axis=1)) <= jump_m)
    edge[1:] |= dv
    edge[:-1] |= dv
    edge[:, 1:] |= dh
    edge[:, :-1] |= dh
    return edge & np.isfinite(d)


def _holes(shape, per_mpx: float, radius_px: float, rng: np.random.Generator) -> np.ndarray:
    mask = np.zeros(shape, dtype=bool)
    h, w = shape
    for _ in range(rng.poisson(per_mpx * h * w / 1e6)):
        r = radius_px * rng.uniform(0.5, 1.5)
        cu, cv = rng.uniform(0, w), rng.uniform(0, h)
        v0, v1 = max(0, int(cv - r)), min(h, int(cv + r) + 1)
        u0, u1 = max(0, int(cu - r)), min(w, int(cu + r) + 1)
        vv, uu = np.mgrid[v0:v1, u0:u1]
        mask[v0:v1, u0:u1] |= (uu - cu) ** 2 + (vv - cv) ** 2 <= r * r
    return mask


def sensor_depth_m(image: np.ndarray, camera: PinholeCamera, *, source: str = "depth image") -> np.ndarray:
    """A sensor's depth image as float32 metres [height_px, width_px], NaN where it has no depth.

    Integer images (16-bit PNGs) are in the camera's units (``depth_scale_m`` metres each), 0
    meaning no depth; float images are metres, with 0, negative or NaN meaning no depth. Refused,
    in one line: an image whose size is not the camera's, no depth at all, or values that cannot
    be metres (their median beyond 20 m or under 2 cm).
    """
    image = np.asarray(image)
    if image.ndim != 2:
        raise WarpickError(f"{source}: a depth image has one channel [rows, columns], got shape {list(image.shape)}")
    _check_image_size(image, camera, source)
    if not (np.issubdtype(image.dtype, np.integer) or np.issubdtype(image.dtype, np.floating)):
        raise WarpickError(f"{source}: depth must be integer sensor units or float metres, got {image.dtype}")
    depth = metres_from_units(image, camera.depth_scale_m)
    units = (f"units of depth_scale_m {camera.depth_scale_m:g} m" if np.issubdtype(image.dtype, np.integer)
             else "metres")
    valid = depth[np.isfinite(depth)]
    if valid.size == 0:
        raise WarpickError(f"{source}: no pixel has depth")
    median = float(np.median(valid))
    if median > MAX_DEPTH_M or median < MIN_DEPTH_M:
        hint = ("millimetres or sensor units? give a 16-bit PNG with the camera's depth_scale_m, or float metres"
                if median > MAX_DEPTH_M else "check the camera's depth_scale_m")
        raise WarpickError(f"{source}: read as {units}, its median depth is {median:.4g} m, which cannot be a bin "
                           f"seen by a depth sensor ({hint})")
    return depth


def metres_from_units(image: np.ndarray, depth_scale_m: float) -> np.ndarray:
    """A depth image as float32 metres, NaN for no depth: integer images (16-bit PNGs) are
    ``depth_scale_m`` metres per unit with 0 for no depth; float images are metres already, 0,
    negative or NaN for no depth."""
    image = np.asarray(image)
    if np.issubdtype(image.dtype, np.integer):
        depth = image.astype(np.float32) * np.float32(depth_scale_m)
        depth[image <= 0] = np.nan
        return depth
    depth = image.astype(np.float32)
    with np.errstate(invalid="ignore"):
        depth[~(depth > 0)] = np.nan
    return depth


def _check_image_size(image: np.ndarray, camera: PinholeCamera, source: str) -> None:
    if image.shape != (camera.height_px, camera.width_px):
        raise WarpickError(f"{source}: the image is {image.shape[1]} x {image.shape[0]} px but the camera's intrinsics "
                           f"are for {camera.width_px} x {camera.height_px} px")


@dataclass(frozen=True)
class HeightMap:
    """A depth image reprojected into an orthographic top-down map over the bin (:func:`reproject`)."""

    depth_m: np.ndarray
    """float32 [H, W]: depth below the map's camera [m], every cell filled."""
    seen: np.ndarray
    """bool [H, W]: cells the sensor's surface covers; the others are holes, filled."""
    view_share: float
    """Share of the map's cells whose floor point is inside the sensor's image."""
    sample_gap_cells: float
    """Largest spacing of the sensor's samples on the bin floor, in map cells."""

    @property
    def filled(self) -> np.ndarray:
        """bool [H, W]: holes, filled from the nearest seen cell."""
        return ~self.seen

    @property
    def filled_share(self) -> float:
        return float(self.filled.mean())


MAX_EDGE_PX = 5.0
"""A triangle between neighbouring pixels whose edge is longer than this many pixel footprints (depth
/ focal length), and than :data:`MIN_STEP_M`, spans a depth step, not a surface, and is left out."""
MIN_STEP_M = 0.004
"""Edges up to this long [m] are always surface: a sensor's noise between neighbours is not a step."""


def reproject(depth_m: np.ndarray, camera: PinholeCamera, grid: OrthoCamera, *,
              bin_pose: BinPose = BinPose(), device=None) -> HeightMap:
    """A pinhole depth image [m] (:func:`sensor_depth_m`) as the height map ``grid`` sees over the bin.

    The image's pixels are points (camera → world → bin frame); neighbouring pixels make two
    triangles per 2 × 2 block, except across depth steps (an edge longer than :data:`MAX_EDGE_PX`
    pixel footprints and than :data:`MIN_STEP_M`) and where a pixel has no depth. The triangles
    are drawn top-down into the map (``kernels/raycast.py``, ``draw_height_triangles``): each
    cell gets the nearest surface at its centre, interpolated between the sensor's samples. Cells
    no triangle covers (occluded, outside the view, no depth) are holes, filled with the depth of
    the nearest seen cell.

    ``grid``: the orthographic top-down camera of the map, in the bin frame (the planner's: its
    metadata's image size and pixel size, centred over the floor at ``floor_depth_m``).
    ``bin_pose``: where the bin is in the camera pose's world.
    """
    depth = np.asarray(depth_m, dtype=np.float32)
    _check_image_size(depth, camera, "the depth image")
    *columns, faces = _surface(depth, camera, grid, bin_pose)
    view_share, gap = _view(camera, grid, bin_pose)
    cells = _draw_top_down(columns, faces, grid, device)
    seen = np.isfinite(cells)
    if not seen.any():
        if view_share > 0.5:  # the bin is in view: the depths put every point elsewhere
            raise WarpickError(f"no depth pixel falls over the bin, though {view_share:.0%} of its floor is in the "
                               f"camera's view: are the depths in the camera's units (depth_scale_m "
                               f"{camera.depth_scale_m:g} m)?")
        raise WarpickError("no depth pixel falls over the bin: is the bin in the camera's view? "
                           "(check camera_to_world and the bin pose)")
    return HeightMap(fill_holes(cells, seen), seen, view_share, gap)


def fill_holes(depth_m: np.ndarray, seen: np.ndarray) -> np.ndarray:
    """``depth_m`` with every cell not ``seen`` given the depth of the nearest seen cell
    (Euclidean; float32). The planner's rule for what a camera did not see (:meth:`Planner.plan`)."""
    if seen.all():
        return np.asarray(depth_m, dtype=np.float32)
    if not seen.any():
        raise WarpickError("the depth image has no valid pixel")
    from scipy.ndimage import distance_transform_edt

    rows, cols = distance_transform_edt(~seen, return_distances=False, return_indices=True)
    return np.asarray(depth_m, dtype=np.float32)[rows, cols]


def _surface(depth_m: np.ndarray, camera: PinholeCamera, grid: OrthoCamera, bin_pose: BinPose) -> tuple:
    """The sensor's surface over the map, in the map's coordinates: the vertices' columns, rows
    [cells] and depths below the map's camera [m] (three float32 [h, w]: the image's window over
    the map) and the triangles (int32 [F, 3]) of its 2 × 2 pixel blocks, but for those with a pixel
    without depth or an edge longer than :data:`MAX_EDGE_PX` pixel footprints and :data:`MIN_STEP_M`."""
    (ru, rv, rd), (c0, r0, b0) = _rays_in_bin(camera, bin_pose, grid)
    h, w = depth_m.shape
    # The image's window over the map: found on every 4th pixel, widened by 4 pixels.
    k = 4
    zs = depth_m[::k, ::k]
    over = np.isfinite(zs) & (zs > 0)
    zs = np.where(over, zs, np.float32(0.0))
    cs = ru.reshape(h, w)[::k, ::k] * zs + c0
    rs = rv.reshape(h, w)[::k, ::k] * zs + r0
    over &= (cs >= -1) & (cs <= grid.width_px) & (rs >= -1) & (rs <= grid.height_px)
    rows, cols = np.flatnonzero(over.any(axis=1)) * k, np.flatnonzero(over.any(axis=0)) * k
    if len(rows) == 0:
        empty = np.zeros((0, 0), np.float32)
        return empty, empty, empty, np.zeros((0, 3), np.int32)
    window = (slice(max(rows[0] - k, 0), min(rows[-1] + k + 1, h)), slice(max(cols[0] - k, 0), min(cols[-1] + k + 1, w)))
    zz = depth_m[window]
    ok = np.isfinite(zz) & (zz > 0)
    zz = np.where(ok, zz, np.float32(0.0))
    cc = ru.reshape(h, w)[window] * zz + c0
    rr = rv.reshape(h, w)[window] * zz + r0
    bb = rd.reshape(h, w)[window] * zz + b0  # depth below the map's camera (the kernel drops <= 0)
    s2 = np.float32(grid.pixel_size_m ** 2)

    def length2(p, q):  # squared edge lengths [m^2] between two pixel slices of the window
        return ((cc[p] - cc[q]) ** 2 + (rr[p] - rr[q]) ** 2) * s2 + (bb[p] - bb[q]) ** 2

    top, bottom, left, right = slice(None, -1), slice(1, None), slice(None, -1), slice(1, None)
    a, b, c, d = (top, left), (top, right), (bottom, left), (bottom, right)
    limit = np.maximum(np.float32(MAX_EDGE_PX / min(camera.fx_px, camera.fy_px)) * zz[a], np.float32(MIN_STEP_M)) ** 2
    ab, ac, bc, bd, cd = length2(a, b), length2(a, c), length2(b, c), length2(b, d), length2(c, d)
    shared = ok[b] & ok[c] & (bc <= limit)
    first = shared & ok[a] & (ab <= limit) & (ac <= limit)
    second = shared & ok[d] & (bd <= limit) & (cd <= limit)
    ww = np.int32(zz.shape[1])
    blocks_first, blocks_second = np.flatnonzero(first).astype(np.int32), np.flatnonzero(second).astype(np.int32)
    ia = (blocks_first // (ww - 1)) * ww + blocks_first % (ww - 1)
    ib = (blocks_second // (ww - 1)) * ww + blocks_second % (ww - 1) + 1
    faces = np.empty((len(ia) + len(ib), 3), dtype=np.int32)
    faces[: len(ia), 0], faces[: len(ia), 1], faces[: len(ia), 2] = ia, ia + 1, ia + ww
    faces[len(ia) :, 0], faces[len(ia) :, 1], faces[len(ia) :, 2] = ib, ib + ww, ib + ww - 1
    return cc, rr, bb, faces


def _draw_top_down(columns, faces: np.ndarray, grid: OrthoCamera, device) -> np.ndarray:
    """Depth [m] of a mesh in the map's coordinates (its vertices' columns, rows and depths below the
    map's camera: :func:`_surface`), NaN where no triangle is."""
    if len(faces) == 0:
        return np.full((grid.height_px, grid.width_px), np.nan, dtype=np.float32)
    from . import _warp
    from .kernels.raycast import draw_height_triangles

    wp = _warp.init()
    with wp.ScopedDevice(wp.get_device(device)):
        depth = wp.full((grid.height_px, grid.width_px), np.inf, dtype=float)
        wp.launch(draw_height_triangles, dim=len(faces),
                  inputs=[*(wp.array(np.ascontiguousarray(c, dtype=np.float32).ravel(), dtype=float) for c in columns),
                          wp.array(faces, dtype=wp.int32, ndim=2)], outputs=[depth])
        cells = depth.numpy()
    return np.where(np.isfinite(cells), cells, np.nan).astype(np.float32)


@lru_cache(maxsize=4)
def _rays_in_bin(camera: PinholeCamera, bin_pose: BinPose, grid: OrthoCamera) -> tuple[tuple, tuple]:
    """Every pixel's ray (z = 1 in the camera) in the map's coordinates: its steps per metre of depth
    in columns, rows and depth below the map's camera (three float32 [N]), and where the optical
    centre is (column, row, depth below the map's camera)."""
    vv, uu = np.mgrid[0 : camera.height_px, 0 : camera.width_px]
    rays = camera.rays(uu.ravel(), vv.ravel()) @ (bin_pose.rotation().T @ quat_matrix(camera.rotation_xyzw)).T
    origin = bin_pose.world_to_bin(camera.position_m)
    s = grid.pixel_size_m
    _, _, cx, cy = grid.intrinsics()
    ox, oy, oz = grid.position_m
    steps = (rays[:, 0] / s, -rays[:, 1] / s, -rays[:, 2])
    start = ((origin[0] - ox) / s + cx, (oy - origin[1]) / s + cy, oz - origin[2])
    return (tuple(np.ascontiguousarray(x, dtype=np.float32) for x in steps),
            tuple(np.float32(x) for x in start))


def bin_view_share(camera: PinholeCamera, grid: OrthoCamera, *, bin_pose: BinPose = BinPose()) -> float:
    """Share of the height map's cells whose point on the bin floor lies inside the camera's image."""
    return _view(camera, grid, bin_pose)[0]


@lru_cache(maxsize=4)
def _view(camera: PinholeCamera, grid: OrthoCamera, bin_pose: BinPose) -> tuple[float, float]:
    """(share of the map's floor cells inside the image, largest sample spacing there in cells)."""
    step = max(1, min(grid.width_px, grid.height_px) // 100)
    vv, uu = np.mgrid[0 : grid.height_px : step, 0 : grid.width_px : step].astype(np.float64)
    floor_depth = grid.position_m[2]  # the floor z = 0 of the bin frame
    def pixels(du, dv):
        points = bin_pose.bin_to_world(grid.pixel_to_world(uu + du, vv + dv, floor_depth))
        in_front = camera.world_to_camera(points)[..., 2] > 0
        return camera.world_to_pixel(points), in_front

    uv, in_front = pixels(0.0, 0.0)
    inside = in_front & (uv[..., 0] >= -0.5) & (uv[..., 0] <= camera.width_px - 0.5) \
        & (uv[..., 1] >= -0.5) & (uv[..., 1] <= camera.height_px - 0.5)
    if not inside.any():
        return 0.0, 1.0
    ju, _ = pixels(1.0, 0.0)
    jv, _ = pixels(0.0, 1.0)
    a, b = ju - uv, jv - uv  # sensor pixels per map cell along the map's two axes
    # The smallest singular value of [a b]: the sensor pixels per cell in the sparsest direction.
    p, q, r = (a * a).sum(-1), (a * b).sum(-1), (b * b).sum(-1)
    smallest = np.sqrt(np.maximum((p + r) / 2 - np.sqrt(((p - r) / 2) ** 2 + q * q), 1e-12))
    return float(inside.mean()), float((1.0 / smallest[inside]).max())
