"""Grasps: where the gripper goes, how the paper samples them, and how deep the fingers descend.

A :class:`Grasp` is the gripper's centre and yaw over the tray; :func:`sample_grasps` draws them as
the paper's data collection does; :func:`plan_descent` turns one into the finger tips' start and
target heights from the depth image (and, given the pile, its collision proxies), the rule every
trial (:mod:`warpick.pick`) and the planner's metadata follow. The gripper's footprints in its own
frame (fingers, palm) are measured here too, for the descent and for the trial's near-only set.

**Descent rule** (from the depth image, heights above the tray floor):
``z_target = max(h_centre - grasp_depth_m, min_tip_height_m)`` where ``h_centre`` is the highest
surface within ``centre_radius_m`` of the grasp point. The gripper starts ``start_clearance_m``
above everything under the open fingers' and the palm's footprints: the visible surface and,
given the pile, the collision proxies (which can rise above the visible mesh); the free-space
motion above that cannot change the outcome and is not simulated. A finger or the palm that
touches something before the tips reach ``z_target`` stops the descent there (``blocked``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .errors import WarpickError
from .piles import posed_bounds

if TYPE_CHECKING:
    from .pick import TrialConfig
    from .piles import Pile
    from .scene import Scene


@dataclass(frozen=True)
class Grasp:
    """A grasp: the gripper's centre [m] and yaw [rad] (closing axis (cos yaw, sin yaw, 0))."""

    x_m: float
    y_m: float
    yaw_rad: float
    opening_m: float | None = None
    """Gap between the open fingers' inner faces [m]; default the gripper's opening rule for the
    scene's parts (:meth:`~warpick.gripper.Gripper.opening_for`)."""



def plan_descent(points_m: np.ndarray, grasp: Grasp, scene: Scene, config: TrialConfig, *,
                 pile: Pile | None = None) -> tuple[float, float, float]:
    """(z_start, z_target, surface height at the grasp) [m] of the finger tips by the module's descent rule.

    Args:
        points_m: world points of the depth image's pixels [H, W, 3] (:func:`warpick.camera.heights_from_depth`).
        pile: the settled pile; given, the start also clears its collision proxies.
    """
    opening = opening_of(grasp, scene)
    h_centre, h_fingers, h_palm = footprint_heights(points_m, grasp, scene, opening, centre_radius_m=config.centre_radius_m)
    if pile is not None:
        f, p = proxy_tops(pile, grasp, opening, scene)
        h_fingers, h_palm = max(h_fingers, f), max(h_palm, p)
    z_target = tip_target_m(h_centre, grasp_depth_m=config.grasp_depth_m, min_tip_height_m=config.min_tip_height_m)
    z_start = max(h_centre, h_fingers, h_palm - scene.gripper.palm_underside_m, z_target) + config.start_clearance_m
    return z_start, z_target, h_centre


def tip_target_m(h_centre_m: float, *, grasp_depth_m: float, min_tip_height_m: float) -> float:
    """The descent rule's finger-tip target [m]: ``grasp_depth_m`` below the surface at the grasp
    point ``h_centre_m``, never lower than ``min_tip_height_m`` above the floor."""
    return max(h_centre_m - grasp_depth_m, min_tip_height_m)


def footprint_heights(points_m: np.ndarray, grasp: Grasp, scene: Scene, opening_m: float, *,
                      centre_radius_m: float) -> tuple[float, float, float]:
    """Highest visible surface [m] within ``centre_radius_m`` of the grasp centre, under the open
    fingers' footprints and under the palm's (the tray's wall height where a footprint leaves the
    tray's interior); 0 where a region holds no pixel.

    Args:
        points_m: world points of the depth image's pixels [H, W, 3] (:func:`warpick.camera.heights_from_depth`),
            or any [..., 3] that holds at least those within :func:`footprint_reach_m` plus
            ``centre_radius_m`` of the grasp in x and y (:meth:`PixelIndex.near`).
    """
    fingers_rects, palm_rect = gripper_rects(scene.gripper, opening_m)
    reach = footprint_reach_m(scene.gripper, opening_m)
    dx = points_m[..., 0] - grasp.x_m
    dy = points_m[..., 1] - grasp.y_m
    near = (np.abs(dx) <= reach + centre_radius_m) & (np.abs(dy) <= reach + centre_radius_m)  # the rest cannot count
    dx, dy = dx[near], dy[near]
    z = np.nan_to_num(points_m[..., 2][near], nan=0.0)
    c, s = np.cos(grasp.yaw_rad), np.sin(grasp.yaw_rad)
    along, across = dx * c + dy * s, -dx * s + dy * c
    under_fingers = in_rects(along, across, fingers_rects)
    under_palm = in_rects(along, across, [palm_rect])
    h_centre = _highest(z[dx**2 + dy**2 <= centre_radius_m**2])
    h_fingers, h_palm = _highest(z[under_fingers]), _highest(z[under_palm])
    if not inside_tray(grasp, fingers_rects, scene):
        h_fingers = max(h_fingers, scene.tray.wall_height_m)  # a finger is over a wall
    if not inside_tray(grasp, [palm_rect], scene):
        h_palm = max(h_palm, scene.tray.wall_height_m)
    return h_centre, h_fingers, h_palm


def centre_height_m(points_m: np.ndarray, grasp: Grasp, *, centre_radius_m: float) -> float:
    """Highest visible surface [m] within ``centre_radius_m`` of the grasp centre (0 where no pixel
    is), as :func:`footprint_heights` reads it: the descent rule's ``h_centre``."""
    dx, dy = points_m[..., 0] - grasp.x_m, points_m[..., 1] - grasp.y_m
    return _highest(np.nan_to_num(points_m[..., 2][dx**2 + dy**2 <= centre_radius_m**2], nan=0.0))


def _highest(z: np.ndarray) -> float:
    """The largest of the heights ``z`` [m]; 0 for none."""
    return float(z.max()) if z.size else 0.0


def footprint_reach_m(gripper, opening_m: float) -> float:
    """How far [m] from the grasp centre the open fingers' and the palm's footprints reach, at most
    (their farthest corner, in any yaw)."""
    fingers_rects, palm_rect = gripper_rects(gripper, opening_m)
    return float(max(np.hypot(max(abs(r[0]), abs(r[1])), max(abs(r[2]), abs(r[3]))) for r in fingers_rects + [palm_rect]))


class PixelIndex:
    """A depth image's world points bucketed by square cells of the tray plane, so the pixels
    around a grasp are read without scanning the whole image (:meth:`near`): built once per
    image, it serves the checks a policy runs on many candidates (:func:`warpick.candidates.first_clear`).

    Args:
        points_m: world points of the depth image's pixels [H, W, 3] (:func:`warpick.camera.heights_from_depth`).
        cell_m: the cells' side [m].
    """

    def __init__(self, points_m: np.ndarray, *, cell_m: float = 0.01):
        if not cell_m > 0.0:
            raise WarpickError(f"a pixel index needs cells of positive size, got cell_m={cell_m!r}")
        flat = np.asarray(points_m, dtype=np.float64).reshape(-1, 3)
        flat = flat[np.isfinite(flat[:, 0]) & np.isfinite(flat[:, 1])]  # no x, y: never near anything
        self.cell_m = float(cell_m)
        ij = np.floor(flat[:, :2] / self.cell_m).astype(np.int64)
        self.origin = ij.min(axis=0) if len(ij) else np.zeros(2, dtype=np.int64)
        ij -= self.origin
        self.shape = tuple(int(n) for n in (ij.max(axis=0) + 1 if len(ij) else (0, 0)))
        key = ij[:, 0] * max(self.shape[1], 1) + ij[:, 1]
        order = np.argsort(key, kind="stable")
        self.points_m = flat[order]
        self.starts = np.searchsorted(key[order], np.arange(self.shape[0] * self.shape[1] + 1))

    def near(self, x_m: float, y_m: float, half_m: float) -> np.ndarray:
        """The points [K, 3] [m] of every pixel within ``half_m`` of (``x_m``, ``y_m``) in both x and
        y, and others of the cells they lie in (a superset: the caller's own test picks among them)."""
        half_m = half_m + 1e-9  # the caller's own test rounds differently at the edge: keep its pixels
        lo = np.floor((np.array([x_m, y_m]) - half_m) / self.cell_m).astype(np.int64) - self.origin
        hi = np.floor((np.array([x_m, y_m]) + half_m) / self.cell_m).astype(np.int64) - self.origin
        lo, hi = np.maximum(lo, 0), np.minimum(hi, np.array(self.shape) - 1)
        if (hi < lo).any():
            return self.points_m[:0]
        rows = [self.points_m[self.starts[i * self.shape[1] + lo[1]]:self.starts[i * self.shape[1] + hi[1] + 1]]
                for i in range(lo[0], hi[0] + 1)]
        return np.concatenate(rows)


def descent_blockage_m(points_m: np.ndarray, grasp: Grasp, scene: Scene, *, grasp_depth_m: float,
                       centre_radius_m: float, min_tip_height_m: float) -> float:
    """How far [m] the visible surface under the open fingers, or under the palm less the palm's
    height above the tips, rises above the finger tips' target by the descent rule (the rule's
    three settings, as :class:`~warpick.pick.TrialConfig` or a planner's ``descent`` metadata
    give them): > 0, a finger or the palm lands on what the depth image shows before the tips
    reach their target, a ``blocked`` descent unless what it lands on moves; <= 0, nothing seen is in the way.

    Args:
        points_m: world points of the depth image's pixels [H, W, 3] (:func:`warpick.camera.heights_from_depth`),
            or those of them near the grasp (:func:`footprint_heights`).
    """
    h_centre, h_fingers, h_palm = footprint_heights(points_m, grasp, scene, opening_of(grasp, scene),
                                                    centre_radius_m=centre_radius_m)
    z_target = tip_target_m(h_centre, grasp_depth_m=grasp_depth_m, min_tip_height_m=min_tip_height_m)
    return max(h_fingers, h_palm - scene.gripper.palm_underside_m) - z_target


SCREEN_SPACING_M = 0.002
"""How far apart [m] :func:`screen_checks` samples the fingers' footprints and the closing strip,
at most (the palm's footprint: 2.5 times as far)."""


def screen_checks(points_m: np.ndarray, candidates_xy_yaw: np.ndarray, camera, scene: Scene, opening_m: float, *,
                  grasp_depth_m: float, centre_radius_m: float, min_tip_height_m: float,
                  max_width_m: float | None = None, pixels: PixelIndex | None = None,
                  spacing_m: float = SCREEN_SPACING_M) -> tuple[np.ndarray, np.ndarray]:
    """Which candidates surely fail the descent and the grip checks, read from a sparse sample of
    the depth image's pixels, for many candidates at once: ``(blocked, wide)``, [N] bool each.

    ``blocked`` is True only where :func:`descent_blockage_m` is > 0 (the same rule, its three
    settings): each footprint's highest surface is bounded from below by a sample of the pixels
    under it. ``wide`` (with ``max_width_m``; else all False) is True only where
    :func:`closing_contacts` meets surfaces more than ``max_width_m`` apart or nothing: the sampled
    pixels of the closing strip above the tips bound the width from below. The samples lie on a
    grid ``spacing_m`` apart in the gripper's frame (2.5 times that under the palm), each looked up
    at its nearest pixel, which counts only if its own point lies inside the region; the tips'
    target is the exact one (the grasp point's surface, from all the pixels within
    ``centre_radius_m``). False says nothing: the full check decides. A stacked bin's best-ranked
    candidates are mostly blocked or wide, and a policy that needs several that pass both reads
    far fewer pixels this way.

    Args:
        points_m: world points of the depth image's pixels [H, W, 3] (:func:`warpick.camera.heights_from_depth`).
        candidates_xy_yaw: [N, 3] x, y [m], yaw [rad].
        camera: the image's camera (its ``world_to_pixel``).
        pixels: ``points_m`` indexed (:class:`PixelIndex`), to read each grasp point's surface fast.
    """
    candidates_xy_yaw = np.asarray(candidates_xy_yaw, dtype=np.float64).reshape(-1, 3)
    n = len(candidates_xy_yaw)
    if n == 0 or np.ndim(points_m) != 3:
        return np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
    fingers_rects, palm_rect = gripper_rects(scene.gripper, opening_m)
    x, y, yaw = candidates_xy_yaw[:, 0:1], candidates_xy_yaw[:, 1:2], candidates_xy_yaw[:, 2:3]
    c, s = np.cos(yaw), np.sin(yaw)
    height, width = points_m.shape[:2]
    margin, tolerance = 1e-7, 1e-9  # a pixel this close to an edge, or a bound this close, is the full check's

    def sampled(rects, spacing_m: float) -> tuple[np.ndarray, np.ndarray]:
        """[N, S] the sampled pixels' positions along the closing axis [m] and heights [m] (NaN
        where no return; -inf where the pixel lies outside ``rects``)."""
        along, across = [], []
        for a0, a1, c0, c1 in rects:
            na, nc = (max(2, int(np.ceil((hi - lo) / spacing_m)) + 1) for lo, hi in ((a0, a1), (c0, c1)))
            aa, cc = np.meshgrid(np.linspace(a0, a1, na), np.linspace(c0, c1, nc))
            along.append(aa.ravel())
            across.append(cc.ravel())
        a, b = np.concatenate(along)[None, :], np.concatenate(across)[None, :]
        world = np.stack([x + a * c - b * s, y + a * s + b * c, np.zeros((n, a.shape[1]))], axis=-1)
        uv = np.rint(camera.world_to_pixel(world))
        u, v = np.clip(uv[..., 0], 0, width - 1).astype(np.int64), np.clip(uv[..., 1], 0, height - 1).astype(np.int64)
        p = points_m[v, u]
        dx, dy = p[..., 0] - x, p[..., 1] - y
        pa, pb = dx * c + dy * s, -dx * s + dy * c
        inside = in_rects(pa, pb, [(a0 + margin, a1 - margin, c0 + margin, c1 - margin) for a0, a1, c0, c1 in rects])
        return pa, np.where(inside, p[..., 2], -np.inf)

    def lowest_top(rects, spacing_m: float) -> np.ndarray:
        """[N] a lower bound of the highest surface under ``rects`` (-inf: no sampled pixel lies in them)."""
        _, z = sampled(rects, spacing_m)
        return np.nan_to_num(z, nan=0.0, neginf=-np.inf).max(axis=1)  # no return: the floor, as the full check

    fingers, palm = lowest_top(fingers_rects, spacing_m), lowest_top([palm_rect], 2.5 * spacing_m)
    positions, back = np.unique(candidates_xy_yaw[:, :2], axis=0, return_inverse=True)
    centre = np.array([centre_height_m(points_m if pixels is None else pixels.near(px, py, centre_radius_m),
                                       Grasp(float(px), float(py), 0.0, opening_m), centre_radius_m=centre_radius_m)
                       for px, py in positions])[np.ravel(back)]
    target = np.maximum(centre - grasp_depth_m, min_tip_height_m)  # tip_target_m, for every candidate
    blocked = np.maximum(fingers, palm - scene.gripper.palm_underside_m) - target > tolerance
    wide = np.zeros(n, dtype=bool)
    if max_width_m is not None:
        half = scene.gripper.finger_width_m / 2
        along, z = sampled([(-opening_m / 2, opening_m / 2, -half, half)], spacing_m)
        met = z > target[:, None] + tolerance  # NaN (no return) and -inf (outside) meet nothing, as in the full check
        lo, hi = np.where(met, along, np.inf).min(axis=1), np.where(met, along, -np.inf).max(axis=1)
        wide = met.any(axis=1) & (hi - lo > max_width_m + tolerance)
    return blocked, wide


def closing_contacts(points_m: np.ndarray, grasp: Grasp, scene: Scene, *, grasp_depth_m: float,
                     centre_radius_m: float, min_tip_height_m: float, rise_m: float = 0.005,
                     max_run_m: float = 0.03) -> tuple[float, float]:
    """Where the fingers, closing at the tips' target height (the descent rule's three settings, as
    :func:`descent_blockage_m`), first meet the visible surface, from the depth image alone:
    ``(width_m, steepness_rad)``.

    ``width_m`` [m]: between the outermost pixels above the tips within the fingers' width along the
    closing line (the grip the fingers would stop at, if what they meet does not move); NaN when
    nothing there rises above the tips (they would close on nothing). ``steepness_rad``: at each of
    the two first contacts, ``atan(rise_m / run)`` where ``run`` [m] is how far inward the surface
    takes to climb ``rise_m`` above the tips (at most ``max_run_m``); the gentler of the two. A wall
    (a part's side) is steep, near pi / 2; a dome met above its widest section (a part lying on its
    side, gripped near its top) is gentle, and force-limited fingers squeeze it out and ride over.

    Args:
        points_m: world points of the depth image's pixels [H, W, 3] (:func:`warpick.camera.heights_from_depth`),
            or those of them near the grasp (:func:`footprint_heights`).
    """
    opening = opening_of(grasp, scene)
    h_centre = centre_height_m(points_m, grasp, centre_radius_m=centre_radius_m)
    tip = tip_target_m(h_centre, grasp_depth_m=grasp_depth_m, min_tip_height_m=min_tip_height_m)
    reach = np.hypot(opening / 2, scene.gripper.finger_width_m / 2)  # the strip's corners: pixels past it cannot count
    dx = points_m[..., 0] - grasp.x_m
    dy = points_m[..., 1] - grasp.y_m
    near = (np.abs(dx) <= reach) & (np.abs(dy) <= reach)
    dx, dy, z = dx[near], dy[near], points_m[..., 2][near]
    c, s = np.cos(grasp.yaw_rad), np.sin(grasp.yaw_rad)
    along, across = dx * c + dy * s, -dx * s + dy * c
    strip = (np.abs(across) <= scene.gripper.finger_width_m / 2) & (np.abs(along) <= opening / 2) & np.isfinite(z)
    along, z = along[strip], z[strip]
    met = z > tip
    if not met.any():
        return float("nan"), float("nan")
    first = (float(along[met].min()), float(along[met].max()))  # the finger closing from -opening/2, from +opening/2
    high = along[z >= tip + rise_m]
    runs = []
    for contact, inward in zip(first, (1.0, -1.0)):
        ahead = (high - contact) * inward  # how far inward of the contact each high enough pixel lies
        ahead = ahead[ahead >= 0.0]
        runs.append(min(float(ahead.min()), max_run_m) if len(ahead) else max_run_m)
    return first[1] - first[0], float(np.arctan2(rise_m, max(runs)))


def gripper_rects(g, opening: float) -> tuple[list[tuple], tuple]:
    """The open fingers' footprints (two rectangles) and the palm's, in the gripper frame [m]:
    each ``(along lo, along hi, across lo, across hi)``."""
    inner, outer, half = opening / 2, opening / 2 + g.finger_thickness_m, g.finger_width_m / 2
    return [(inner, outer, -half, half), (-outer, -inner, -half, half)], g.palm_rect_m


def rect_gap(lo: np.ndarray, hi: np.ndarray, rect: tuple) -> np.ndarray:
    """Distance [m] in the plane from each box (``lo``, ``hi`` [K, >=2], gripper frame) to a
    rectangle ``(along lo, along hi, across lo, across hi)``; 0 where they overlap or touch."""
    a0, a1, c0, c1 = rect
    along = np.maximum(0.0, np.maximum(lo[:, 0] - a1, a0 - hi[:, 0]))
    across = np.maximum(0.0, np.maximum(lo[:, 1] - c1, c0 - hi[:, 1]))
    return np.hypot(along, across)


def in_rects(along: np.ndarray, across: np.ndarray, rects) -> np.ndarray:
    """Which points (gripper frame [m]) lie in or on any of the rectangles (bool): :func:`overlaps`
    for boxes of no size, without its distances."""
    inside = np.zeros(np.shape(along), dtype=bool)
    for a0, a1, c0, c1 in rects:
        inside |= (along >= a0) & (along <= a1) & (across >= c0) & (across <= c1)
    return inside


def overlaps(lo: np.ndarray, hi: np.ndarray, rects) -> np.ndarray:
    """Which boxes (``lo``, ``hi`` [K, >=2]) overlap or touch any of the rectangles (bool [K])."""
    return np.any([rect_gap(lo, hi, rect) == 0.0 for rect in rects], axis=0)


def proxy_tops(pile: Pile, grasp: Grasp, opening: float, scene: Scene) -> tuple[float, float]:
    """Highest collision-proxy point [m] over the open fingers' and over the palm's footprints.

    Each collision shape is bounded by its box in the gripper's frame (conservative: the gripper
    may start a little higher than it needs to, never inside a proxy).
    """
    from scipy.spatial.transform import Rotation

    present = np.flatnonzero(np.ones(len(pile.part_types), dtype=bool) if pile.present is None else pile.present)
    if len(present) == 0:
        return 0.0, 0.0
    shapes = [scene.type_shapes[int(pile.part_types[k])] for k in present]
    owner = np.repeat(present, [len(s) for s in shapes])
    lo, hi = posed_bounds(scene.shape_points, np.concatenate(shapes), pile.poses[owner],
                          frame=Rotation.from_euler("z", grasp.yaw_rad), origin_m=(grasp.x_m, grasp.y_m, 0.0))
    fingers_rects, palm_rect = gripper_rects(scene.gripper, opening)
    fingers, palm = overlaps(lo, hi, fingers_rects), overlaps(lo, hi, [palm_rect])
    return float(hi[fingers, 2].max(initial=0.0)), float(hi[palm, 2].max(initial=0.0))


def inside_tray(grasp: Grasp, rects, scene: Scene) -> bool:
    """Whether every rectangle (gripper frame, :func:`gripper_rects`) lies over the tray interior."""
    c, s = np.cos(grasp.yaw_rad), np.sin(grasp.yaw_rad)
    a = np.array([x for r in rects for x in (r[0], r[0], r[1], r[1])])
    b = np.array([x for r in rects for x in (r[2], r[3], r[2], r[3])])
    corners = np.stack([grasp.x_m + a * c - b * s, grasp.y_m + a * s + b * c, np.zeros_like(a)], axis=-1)
    return bool(scene.tray.inside_xy(corners).all())


def opening_of(grasp: Grasp, scene: Scene) -> float:
    g = scene.gripper
    opening = scene.opening_m if grasp.opening_m is None else float(grasp.opening_m)
    if not g.finger_thickness_m <= opening <= g.max_opening_m:
        raise WarpickError(f"opening {opening} m is outside [{g.finger_thickness_m}, {g.max_opening_m}] m "
                           "(the gripper's finger thickness and maximum opening)")
    return opening


def sample_grasps(
    pile: Pile,
    scene: Scene,
    count: int,
    rng: np.random.Generator,
    *,
    position_noise_m: float = 0.005,
    random_share: float = 0.0,
) -> list[Grasp]:
    """Grasps as in the paper: at the top-most part's centre plus Gaussian noise, yaw uniform.

    With ``random_share`` > 0 that share of grasps is uniform over the tray interior instead. The
    fingers open by the gripper's one opening rule (``Scene.opening_m``), as the planner does.
    """
    z = pile.poses[:, 2] if pile.present is None else np.where(pile.present, pile.poses[:, 2], -np.inf)
    k = int(np.argmax(z))
    top = pile.poses[k, :2]
    half = np.array([scene.tray.inner_x_m, scene.tray.inner_y_m]) / 2
    grasps = []
    for _ in range(count):
        if rng.random() < random_share:
            xy = rng.uniform(-half, half)
        else:
            xy = top + rng.normal(0.0, position_noise_m, size=2)
        grasps.append(Grasp(float(xy[0]), float(xy[1]), float(rng.uniform(0.0, np.pi)), scene.opening_m))
    return grasps


def descent_rule(trial=None) -> dict:
    """The simulator's finger-tip target rule (:func:`warpick.grasps.plan_descent`) of the trial
    settings ``trial`` (a :class:`~warpick.pick.TrialConfig`; None: the defaults), for the metadata:
    ``z = max(h - grasp_depth_m, min_tip_height_m)``, ``h`` the highest surface within
    ``centre_radius_m`` of the grasp centre [m]."""
    from .pick import TrialConfig

    rule = TrialConfig() if trial is None else trial
    return {"centre_radius_m": float(rule.centre_radius_m), "grasp_depth_m": float(rule.grasp_depth_m),
            "min_tip_height_m": float(rule.min_tip_height_m)}


def descent_mismatch(rule: dict, other: dict) -> str | None:
    """How two descent rules (:func:`descent_rule` dicts: a planner's metadata ``descent``, a run's
    trial settings, a shard's) differ: None when every field they both have agrees to 1 µm; else
    the fields that differ, ``rule``'s value against ``other``'s. A planner's labels and its
    descent check assume the fingers aim as deep as in its training trials."""
    differing = [k for k in rule if k in other and abs(float(rule[k]) - float(other[k])) > 1e-6]
    if not differing:
        return None
    return ", ".join(f"{k} {float(rule[k]) * 1000:g} mm against {float(other[k]) * 1000:g} mm" for k in differing)


def check_grasp_depth(grasp_depth_m: float, gripper) -> None:
    """Refuse a finger-tip target ``grasp_depth_m`` [m] below the surface at the grasp point that is
    not a number >= 0, or that reaches past the fingers' length (:class:`~warpick.gripper.Gripper`):
    the palm would land before the tips."""
    if not (isinstance(grasp_depth_m, (int, float)) and np.isfinite(grasp_depth_m) and grasp_depth_m >= 0):
        raise WarpickError(f"grasp depth must be a number >= 0 mm, got {grasp_depth_m!r} m")
    if grasp_depth_m >= gripper.finger_length_m:
        raise WarpickError(f"finger tips {grasp_depth_m * 1000:g} mm below the surface reach past the fingers' length "
                           f"({gripper.finger_length_m * 1000:g} mm): the palm would land first")
