"""Piles: how parts are dropped into the bin, settled, checked, and measured.

**Drop methods** (:class:`DropMethod`), all seeded:

- ``column`` (default): parts at random orientations are stacked into a loose column over the
  drop area, each placed at a random spot as low as its collision proxy's bounding box allows
  on what is already there (a height map of the boxes placed so far, ``gap_m`` apart); then
  gravity collapses it. Parts start touching-close, so a heap of tens of parts settles in about
  a second of simulated time, with parts lying on and against each other.
- ``layers``: the earlier generator: one part per cell of a grid as large as the largest part,
  layer above layer. With few parts it makes a sparse single layer.

**Fill**: :func:`count_for_fill` turns a fill level into a part count: ``fill`` = summed mean
shadow area of the parts / floor area, the shadow rendered from the exact mesh at random
orientations (:func:`mean_shadow_area_m2`). A convex body's mean shadow is a quarter of its
surface area (Cauchy); a concave part's is less than its hull's, and such parts pack closer.

**Pile statistics** (:func:`pile_statistics`, stored in every ``/pile/info``): from the settled
poses and the exact meshes: the share of parts resting on other parts (lowest point more than
3 mm above the floor, or half the part's thickness if that is less), the share of the floor covered seen from above, the pile
height (highest point above the floor) and the parts visible from above.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from enum import Enum
from typing import Sequence

import numpy as np

from .errors import WarpickError
from .mesh import Part
from .scene import Scene, park_positions
from .tray import Tray



class DropMethod(str, Enum):
    """How a pile's parts start before gravity settles them (module docstring)."""

    COLUMN = "column"
    LAYERS = "layers"


@dataclass(frozen=True)
class PileConfig:
    """How piles are dropped and when they count as settled or as blown up."""

    method: str = DropMethod.COLUMN.value
    """A :class:`DropMethod`."""
    drop_area_fraction: float = 1.0
    """``column``: share of the interior's half-widths (less ``xy_margin_m``) the column covers."""
    gap_m: float = 0.002
    """``column``: vertical gap between stacked bounding boxes [m]."""
    candidates: int = 3
    """``column``: random spots tried per part; the lowest wins (more: a denser, flatter column)."""
    max_column_m: float = 0.6
    """``column``: a column taller than this [m] means the parts do not fit the bin: an error."""
    drop_z_m: float = 0.04
    """``layers``: height of the lowest layer of dropped parts [m] (centres)."""
    drop_spacing_m: float | None = None
    """``layers``: vertical spacing of the drop layers [m]; default the largest part's diagonal."""
    xy_margin_m: float = 0.005
    """Parts start at least this far inside the walls [m]."""
    settle_speed_m_s: float = 0.02
    """Settled when no part moves faster than this (linear speed [m/s]) ..."""
    settle_max_s: float = 2.5
    """... or when this much time is simulated [s] (then accepted if slower than moving_speed)."""
    settle_min_s: float = 0.3
    moving_speed_m_s: float = 0.1
    """At the time cap, a part faster than this [m/s] means the pile never settled: discarded."""
    check_every_steps: int = 25
    solver_iterations: int = 30
    """XPBD iterations per step while settling (trials use ``SolverConfig.iterations``, 60): a heap's weight presses thin stacked boxes deeper than 1 mm into each other at 10
    (the retaining ring's, the hex nut's), and it settles no slower at 30."""
    solver_relaxation: float = 0.8
    """XPBD contact relaxation while settling (trials use ``SolverConfig.rigid_contact_relaxation``)."""
    explode_speed_m_s: float = 5.0
    penetration_m: float = 0.001
    """A settled pile whose collision shapes overlap deeper than this [m] is discarded."""
    resting_height_m: float = 0.003
    """Statistics: a part whose lowest point is higher than this above the floor rests on others [m]
    (or higher than half its thickness, for parts thinner than twice this: a 2.5 mm ring on another)."""
    visible_area_m2: float = 25e-6
    """Statistics: a part seen from above over at least this area [m^2] is visible."""

    def __post_init__(self):
        try:
            DropMethod(self.method)
        except ValueError:
            raise WarpickError(f"unknown drop method {self.method!r}; use one of "
                               f"{', '.join(m.value for m in DropMethod)}") from None
        if not 0.0 < self.drop_area_fraction <= 1.0:
            raise WarpickError(f"drop area fraction must be in (0, 1], got {self.drop_area_fraction}")
        if self.candidates < 1:
            raise WarpickError(f"candidates must be >= 1, got {self.candidates}")
        if self.solver_iterations < 1 or not 0.0 < self.solver_relaxation < 2.0:
            raise WarpickError(f"settling needs >= 1 XPBD iterations and a relaxation in (0, 2), got "
                               f"{self.solver_iterations} and {self.solver_relaxation}")

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class Pile:
    """One world's pile after settling."""

    world: int
    seed: int
    part_names: list[str]
    part_types: np.ndarray
    """Index into the scene's part types, per part [N]."""
    poses: np.ndarray
    """Part poses after settling [N, 7] ([m], quaternion xyzw)."""
    ok: bool = True
    reason: str = ""
    """Why the pile was discarded (empty when ok)."""
    settled: bool = True
    settle_s: float = 0.0
    """Simulated time until settled [s]."""
    max_speed_m_s: float = 0.0
    min_separation_m: float = 0.0
    wall_s: float = 0.0
    present: np.ndarray | None = field(default=None, repr=False)
    """Which parts are in the tray [N] bool (None: all); the others (left out, or spilled over the
    walls while settling) wait parked out of the scene, and ``poses`` holds their park positions."""
    spilled: int = 0
    """Parts that fell out of the bin while the pile settled (then parked and left out)."""
    resting_on: np.ndarray | None = field(default=None, repr=False)
    """Which parts rest on which in the settled pile, [N, N] bool, ``[i, j]``: i rests on j
    (:meth:`~warpick.scene.Scene.resting_on`): what the trials' near-only rule follows to the parts
    that hold up, or lie on, the grasped ones."""
    contact_count: np.ndarray | None = field(default=None, repr=False)
    """Contacts of each part in the settled pile [N] (what a trial's contact buffer is sized from)."""
    touching: np.ndarray | None = field(default=None, repr=False)
    """Which parts touch which in the settled pile, [N, N] bool, symmetric, whatever the contact's
    direction (a part leaning on another touches it): the near-only rule keeps what the grasped
    parts lean on and what leans on them."""


def hull_shadow_area_m2(part: Part) -> float:
    """Mean area of the part's convex hull's shadow over orientations [m^2]: its area / 4 (Cauchy)."""
    return float(part.mesh.convex_hull.area) / 4.0


_SHADOWS: dict[tuple, float] = {}


def mean_shadow_area_m2(part: Part, *, orientations: int = 64, pixel_m: float = 0.0005, seed: int = 0) -> float:
    """Mean area of the part's top-down shadow over random orientations [m^2].

    Rendered: ``orientations`` copies of the exact mesh, each turned by a seeded uniformly random
    rotation, laid out apart and seen from above at ``pixel_m`` pixels (the pile statistics' id
    render). A concave part (a bracket, a ring, a nut) casts less shadow than its convex hull,
    whose mean shadow is its area / 4 (:func:`hull_shadow_area_m2`), and packs closer; for a convex
    part the two agree. Cached per mesh.
    """
    import hashlib

    from scipy.spatial.transform import Rotation

    from .camera import DepthRenderer, OrthoCamera

    mesh = part.mesh
    key = (hashlib.sha1(np.ascontiguousarray(mesh.vertices).tobytes() + np.ascontiguousarray(mesh.faces).tobytes())
           .hexdigest(), orientations, pixel_m, seed)
    if key not in _SHADOWS:
        centre = np.array(mesh.bounding_box.centroid, dtype=float)
        radius = float(np.linalg.norm(np.asarray(mesh.vertices) - centre, axis=1).max())
        side = int(np.ceil(np.sqrt(orientations)))
        spacing = 2.0 * radius + 4.0 * pixel_m
        rotations = Rotation.random(orientations, random_state=seed)
        k = np.arange(orientations)
        grid = np.column_stack([(k % side - (side - 1) / 2) * spacing, (k // side - (side - 1) / 2) * spacing,
                                np.zeros(orientations)])
        local = np.hstack([grid - rotations.apply(centre), rotations.as_quat()])  # each copy centred on its cell
        pixels = int(np.ceil(side * spacing / pixel_m)) + 2
        camera = OrthoCamera(pixels, pixels, pixel_m, position_m=(0.0, 0.0, radius + 1.0))
        renderer = DepthRenderer(camera, [mesh], np.zeros(orientations, dtype=int), instance_local=local)
        _, ids = renderer.render(ids=True)
        areas = np.bincount(ids[ids >= 0], minlength=orientations) * pixel_m**2
        _SHADOWS[key] = float(areas.mean())
    return _SHADOWS[key]


def count_for_fill(parts: Sequence[Part], fill: float, *, tray: Tray = Tray()) -> int:
    """Parts (spread evenly over the types) whose summed mean shadow is ``fill`` x the floor area."""
    if not fill > 0.0:
        raise WarpickError(f"fill must be > 0, got {fill}")
    if not parts:
        raise WarpickError("a pile needs at least one part type")
    shadow = float(np.mean([mean_shadow_area_m2(p) for p in parts]))
    return max(1, int(round(fill * tray.floor_area_m2 / shadow)))


def posed_bounds(points_m: Sequence[np.ndarray], part_types: np.ndarray, poses: np.ndarray, *, frame=None,
                 origin_m=(0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """Each part's bounds [N, 3] (lower, upper) [m]: its type's points ``points_m[t]`` [P, 3] (part
    frame) moved by its pose ``poses`` [N, 7] (xyzw), measured in a frame at ``origin_m`` turned by
    ``frame`` (a scipy Rotation, the frame's axes in world; default the world's axes)."""
    from scipy.spatial.transform import Rotation

    counts = np.array([len(points_m[t]) for t in part_types])
    local = np.vstack([points_m[t] for t in part_types])
    world = Rotation.from_quat(np.repeat(poses[:, 3:], counts, axis=0)).apply(local)
    framed = world + np.repeat(poses[:, :3], counts, axis=0) - np.asarray(origin_m)
    if frame is not None:
        framed = frame.inv().apply(framed)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    return np.minimum.reduceat(framed, starts, axis=0), np.maximum.reduceat(framed, starts, axis=0)


# --- drop poses ------------------------------------------------------------------------------


def drop_poses(scene: Scene, seed: int, config: PileConfig = PileConfig()) -> np.ndarray:
    """Random start poses [N, 7] ([m], xyzw) for one pile of ``scene``'s parts, by ``config.method``."""
    rng = np.random.default_rng(seed)
    if DropMethod(config.method) is DropMethod.LAYERS:
        return _layer_poses(scene, rng, config)
    return column_poses(scene.proxy_points, scene.part_types, [p.name for p in scene.parts], scene.tray, rng, config)


def check_fits(parts: Sequence[Part], part_types: np.ndarray, *, proxy: str = "boxes", max_boxes: int = 10,
               tray: Tray = Tray(), config: PileConfig = PileConfig(), seed: int = 0) -> None:
    """Raise the ``column`` drop's overflow error now, before a run builds its scenes, if the parts
    cannot be stacked into the bin (nothing happens for the ``layers`` drop)."""
    from .proxy import proxy_shapes

    if DropMethod(config.method) is not DropMethod.COLUMN:
        return
    points = [proxy_shapes(p.mesh, proxy, max_boxes=max_boxes).points() for p in parts]
    column_poses(points, part_types, [p.name for p in parts], tray, np.random.default_rng(seed), config)


def _random_quats(n: int, rng: np.random.Generator) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.random(n, random_state=rng).as_quat()


def _layer_poses(scene: Scene, rng: np.random.Generator, config: PileConfig) -> np.ndarray:
    """One part per grid cell as large as the largest part's diagonal, layer above layer."""
    n = len(scene.part_types)
    cell = max(float(np.linalg.norm(p.mesh.extents)) for p in scene.parts)
    spacing = config.drop_spacing_m or cell
    span = np.array([scene.tray.inner_x_m, scene.tray.inner_y_m]) - 2 * config.xy_margin_m
    cells_xy = np.floor(span / cell).astype(int)
    if (cells_xy < 1).any():
        raise WarpickError("the parts are too large for the tray and its xy margin")
    per_layer = int(cells_xy.prod())
    order = rng.permutation(n)
    xy = np.zeros((n, 2))
    z = np.zeros(n)
    for k, part in enumerate(order):
        layer, slot = divmod(k, per_layer)
        if slot == 0:
            slots = rng.permutation(per_layer)
        i, j = divmod(int(slots[slot]), cells_xy[1])
        centre = -span / 2 + (np.array([i, j]) + 0.5) * span / cells_xy
        jitter = (span / cells_xy - cell) / 2
        xy[part] = centre + rng.uniform(-1, 1, 2) * np.maximum(jitter, 0.0)
        z[part] = config.drop_z_m + layer * spacing + rng.uniform(0.0, 0.2) * spacing
    return np.column_stack([xy, z, _random_quats(n, rng)])


HEIGHT_MAP_CELL_M = 0.002
"""Cell size of the column generator's height map [m]."""


def column_poses(points_m: Sequence[np.ndarray], part_types: np.ndarray, names: Sequence[str], tray: Tray,
                 rng: np.random.Generator, config: PileConfig = PileConfig()) -> np.ndarray:
    """Start poses [N, 7] of the ``column`` drop (module docstring): parts stacked at random spots
    as low as their collision proxies' bounding boxes allow.

    Args:
        points_m: per part type, its collision proxy's vertices in the part frame [P, 3] [m].
        part_types: each part's type [N]; ``names`` the types' names (for messages).
    """
    from scipy.spatial.transform import Rotation

    n = len(part_types)
    quats = _random_quats(n, rng)
    order = rng.permutation(n)
    half = (np.array([tray.inner_x_m, tray.inner_y_m]) / 2 - config.xy_margin_m) * config.drop_area_fraction
    cells = np.maximum(np.ceil(2 * half / HEIGHT_MAP_CELL_M).astype(int), 1)
    cell = 2 * half / cells
    top = np.zeros(cells)  # height of the highest box over each cell [m]
    poses = np.zeros((n, 7))
    for placed, k in enumerate(order):
        local = Rotation.from_quat(quats[k]).apply(points_m[part_types[k]])
        lo, hi = local.min(axis=0), local.max(axis=0)
        size = hi[:2] - lo[:2]
        if (size > 2 * half + 1e-9).any():
            name = names[part_types[k]]
            raise WarpickError(f"part {name} ({size.max() * 1000:.0f} mm across) does not fit the drop area "
                               f"({2 * half.min() * 1000:.0f} mm); raise drop_area_fraction or use a larger tray")
        best = None
        for _ in range(config.candidates):
            corner = rng.uniform(-half, half - size)  # the box's lower xy corner, inside the drop area
            i0, j0 = np.floor((corner + half) / cell).astype(int)
            i1, j1 = np.ceil((corner + size + half) / cell).astype(int)
            floor_z = float(top[i0:i1, j0:j1].max(initial=0.0))
            if best is None or floor_z < best[0]:
                best = (floor_z, corner, (i0, i1, j0, j1))
        floor_z, corner, (i0, i1, j0, j1) = best
        bottom = floor_z + config.gap_m
        if bottom + hi[2] - lo[2] > config.max_column_m:
            raise WarpickError(
                f"the bin overflows: {n} parts stack higher than {config.max_column_m:g} m over the drop area; "
                f"about {placed} fit (lower the part count or fill, or raise PileConfig.max_column_m)")
        top[i0:i1, j0:j1] = bottom + hi[2] - lo[2]
        poses[k, :2] = corner - lo[:2]
        poses[k, 2] = bottom - lo[2]
        poses[k, 3:] = quats[k]
    return poses


# --- settling --------------------------------------------------------------------------------


def settle(scene: Scene, seeds: Sequence[int], *, config: PileConfig = PileConfig(), poses=None,
           parked: np.ndarray | None = None, asleep: np.ndarray | None = None) -> list[Pile]:
    """Drop one pile per world of ``scene`` (seeded by ``seeds``, or from ``poses`` [W, N, 7]) and settle it.

    A pile that blows up (NaN, an explosion, penetration deeper than ``config.penetration_m``)
    or never settles is returned with ``ok=False`` and its ``reason``; the others go on. A part
    that falls out of the bin (over a wall) is parked, counted in ``Pile.spilled`` and left out
    of the pile. ``parked`` ([W, N] bool) leaves those parts out from the start (picked parts,
    say): they wait far below the tray and no check looks at them. ``asleep`` ([W, N] bool) starts
    those parts asleep (:meth:`Scene.sleep_parts`: held still until something touches them faster
    than the wake speed), e.g. the parts a pick trial left at rest (``TrialResult.asleep``): a
    heap settling again after a pick then simulates only what the pick disturbed.
    """
    if len(seeds) != scene.world_count:
        raise WarpickError(f"{len(seeds)} seeds given for {scene.world_count} worlds")
    start = time.perf_counter()
    if poses is None:
        poses = np.stack([drop_poses(scene, int(s), config) for s in seeds])
    iterations, relaxation, capacity = scene.solver.iterations, scene.solver.rigid_contact_relaxation, scene.contact_capacity
    scene.solver.iterations, scene.solver.rigid_contact_relaxation = config.solver_iterations, config.solver_relaxation
    try:
        while True:
            scene.use_contact_capacity(scene.pile_capacity)
            try:
                return _settle(scene, seeds, config, poses, parked, asleep, start)
            except _BufferFull:  # contacts were dropped: settle again in a larger buffer, kept for later piles
                scene.pile_capacity = scene.larger_contact_capacity(
                    setting="SolverConfig.contacts_per_body (warpick simulate --contacts-per-body N)")
    finally:
        scene.solver.iterations, scene.solver.rigid_contact_relaxation = iterations, relaxation
        scene.wake_all()
        scene.use_contact_capacity(capacity)


class _BufferFull(Exception):
    """A settle filled its contact buffer."""


def _settle(scene: Scene, seeds, config: PileConfig, poses, parked, asleep, start: float) -> list[Pile]:
    scene.set_part_poses(poses, parked=parked)
    n = len(scene.part_types)
    present = np.ones((scene.world_count, n), dtype=bool) if parked is None else ~np.asarray(parked, dtype=bool)
    sleeping = np.zeros((scene.world_count, n), dtype=bool)
    if asleep is not None:
        sleeping = np.asarray(asleep, dtype=bool).reshape(sleeping.shape) & present
        scene.sleep_parts(sleeping)
    scene.reset_separations(worlds=True)
    names = [scene.parts[t].name for t in scene.part_types]
    piles = [Pile(w, int(seeds[w]), names, scene.part_types.copy(), np.zeros((n, 7)), present=present[w].copy())
             for w in range(scene.world_count)]
    active = np.ones(scene.world_count, dtype=bool)
    dt = scene.solver_config.dt_s
    max_steps = int(round(config.settle_max_s / dt))
    step = 0
    while active.any() and step < max_steps:
        for _ in range(config.check_every_steps):
            scene.step()
        step += config.check_every_steps
        if scene.contacts_overflowed():
            raise _BufferFull
        q, qd = scene.part_state()
        # Least separation over the last interval: a settled pile's, not the drop's impacts.
        sep = scene.world_part_sep.numpy().copy()  # numpy() is a view on the CPU: copy before the reset
        scene.reset_separations(fingers=False, worlds=True)
        t_s = step * dt
        for w in np.flatnonzero(active):
            spilled = _spilled(scene, q[w], present[w])
            if spilled.any():
                scene.park_parts(w, np.flatnonzero(spilled))
                present[w] &= ~spilled
                piles[w].spilled += int(spilled.sum())
            reason = _blow_up_reason(scene, q[w], qd[w], config, present[w])
            speed = float(np.linalg.norm(qd[w][present[w], :3], axis=1).max(initial=0.0))
            piles[w].max_speed_m_s = speed
            piles[w].min_separation_m = float(sep[w])
            if reason:
                _finish(piles[w], q[w], t_s, ok=False, reason=reason)
                active[w] = False
            elif t_s >= config.settle_min_s and speed < config.settle_speed_m_s:
                _finish(piles[w], q[w], t_s, ok=True)
                active[w] = False
        if not active.all():  # a finished world's parts sleep: it costs no contacts while the rest settle
            if scene.sleeping:
                sleeping = scene.asleep.numpy()[scene.part_bodies].astype(bool)
            sleeping[~active] = True
            scene.sleep_parts(sleeping)
    if active.any():
        q, qd = scene.part_state()
        for w in np.flatnonzero(active):
            speed = piles[w].max_speed_m_s
            slow = speed < config.moving_speed_m_s
            reason = "" if slow else f"did not settle in {config.settle_max_s:g} s (a part moves at {speed:.2f} m/s)"
            _finish(piles[w], q[w], step * dt, ok=slow, reason=reason, settled=False)
    for w, p in enumerate(piles):
        p.present = present[w].copy()
        gone = np.flatnonzero(~present[w])
        p.poses[gone, :3] = park_positions(w, gone)
        p.poses[gone, 3:] = [0.0, 0.0, 0.0, 1.0]
    # The contact graph of the poses just recorded (each world stopped at its own time).
    ok_poses = np.stack([p.poses if np.isfinite(p.poses).all() else np.tile([0, 0, -50.0, 0, 0, 0, 1], (n, 1))
                         for p in piles])
    scene.wake_all()  # sleeping pairs are not collided
    scene.set_part_poses(ok_poses, parked=~present)
    resting, contact_count, touching = scene.contact_graph()
    for w, p in enumerate(piles):
        p.resting_on = resting[w] & present[w][:, None] & present[w][None, :]
        p.contact_count = contact_count[w]
        p.touching = touching[w] & present[w][:, None] & present[w][None, :]
        if p.ok and not present[w].any() and p.spilled:
            p.ok, p.reason = False, f"every part ({p.spilled}) fell out of the bin"
        if p.ok and p.min_separation_m < -config.penetration_m:
            p.ok = False
            p.reason = (f"penetration {-p.min_separation_m * 1000:.1f} mm between collision shapes "
                        f"(more than {config.penetration_m * 1000:g} mm)")
        p.wall_s = time.perf_counter() - start
    return piles


def _blow_up_reason(scene: Scene, q: np.ndarray, qd: np.ndarray, config: PileConfig, present: np.ndarray) -> str:
    index = np.flatnonzero(present)  # parked parts are not looked at
    q, qd = q[index], qd[index]
    if not (np.isfinite(q).all() and np.isfinite(qd).all()):
        return "NaN in the simulation state"
    if len(q) == 0:
        return ""
    speed = np.linalg.norm(qd[:, :3], axis=1)
    if speed.max() > config.explode_speed_m_s:
        return f"exploded (part {int(index[speed.argmax()])} at {speed.max():.1f} m/s)"
    return ""


def _spilled(scene: Scene, q: np.ndarray, present: np.ndarray) -> np.ndarray:
    """Present parts [N] bool whose centre is outside the bin (beyond a wall, or below the floor)."""
    out = ~scene.tray.inside_xy(q[:, :3], margin_m=0.005) | (q[:, 2] < -scene.tray.floor_thickness_m)
    return present & out & np.isfinite(q).all(axis=1)


def _finish(p: Pile, q: np.ndarray, t_s: float, *, ok: bool, reason: str = "", settled: bool = True) -> None:
    p.poses, p.ok, p.reason, p.settle_s, p.settled = q.copy(), ok, reason, t_s, settled and ok


def discard_reason_kind(reason: str) -> str:
    """A discarded pile's reason without its numbers (for counting piles by kind of failure)."""
    for kind in ("NaN", "exploded", "left the tray", "did not settle", "penetration"):
        if kind in reason:
            return kind
    return reason


# --- statistics ------------------------------------------------------------------------------


@dataclass(frozen=True)
class PileStats:
    """What a settled pile looks like (module docstring); JSON-ready via :meth:`to_dict`."""

    part_count: int
    """Parts in the tray."""
    resting_share: float
    """Share of the parts whose lowest point is above :func:`resting_height_m`: resting on others."""
    floor_coverage: float
    """Share of the interior floor that a part hides from a camera straight above."""
    height_m: float
    """Highest point of any part above the floor [m]."""
    visible_count: int
    """Parts seen from above over at least ``visible_area_m2``."""
    visible_share: float
    top_part_resting: bool
    """Whether the part with the highest centre rests on others (the paper's grasp target)."""
    supported_share: float | None = None
    """Share of the parts that some other part holds up (a contact of their collision proxies
    within 60 degrees of vertical, the other part below: ``Pile.resting_on``), leaning parts
    with a foot on the floor included; None without the contact graph."""

    def to_dict(self) -> dict:
        return asdict(self)


def thickness_m(part: Part) -> float:
    """The part's smallest extent [m] (of its minimum-volume oriented bounding box)."""
    return float(np.min(part.mesh.bounding_box_oriented.primitive.extents))


def resting_height_m(part: Part, config: PileConfig = PileConfig()) -> float:
    """Lowest-point height [m] above which a part counts as resting on others (``PileConfig.resting_height_m``)."""
    return min(config.resting_height_m, 0.5 * thickness_m(part))


class PileStatistics:
    """Computes :class:`PileStats` of a scene's piles (one top-down id render per pile)."""

    def __init__(self, scene: Scene, *, config: PileConfig = PileConfig(), pixel_m: float = 0.001):
        from .camera import OrthoCamera

        tray = scene.tray
        self.scene, self.config = scene, config
        width = int(round(tray.inner_x_m / pixel_m))
        height = int(round(tray.inner_y_m / pixel_m))
        self.camera = OrthoCamera(width, height, pixel_m, position_m=(0.0, 0.0, 1.0))
        self.renderer = scene.depth_renderer(self.camera, tray=False)
        self.pixel_area_m2 = pixel_m * pixel_m
        self._hull_vertices = [np.asarray(p.mesh.convex_hull.vertices) for p in scene.parts]
        self.resting_height_m = np.array([resting_height_m(p, config) for p in scene.parts])
        """Per part type: above this [m] its lowest point rests on other parts."""

    def __call__(self, poses: np.ndarray, present: np.ndarray | None = None, resting_on: np.ndarray | None = None
                 ) -> PileStats:
        """Statistics of a pile with part ``poses`` [N, 7]; ``present`` [N] bool (default all);
        ``resting_on`` [N, N] (``Pile.resting_on``) adds ``supported_share``."""
        scene, cfg = self.scene, self.config
        n = len(scene.part_types)
        present = np.ones(n, dtype=bool) if present is None else np.asarray(present, dtype=bool)
        index = np.flatnonzero(present)
        if len(index) == 0:
            return PileStats(0, 0.0, 0.0, 0.0, 0, 0.0, False)
        lo, hi = posed_bounds(self._hull_vertices, scene.part_types[index], poses[index])
        low, high = lo[:, 2], hi[:, 2]
        shown = poses.copy()
        shown[~present, :3] = [0.0, 0.0, -100.0]  # parked parts: far below the camera's view
        _, ids = self.renderer.render(shown, ids=True)
        seen = ids[(ids >= 0) & (ids < n)]
        coverage = seen.size / ids.size
        area = np.bincount(seen, minlength=n)[index] * self.pixel_area_m2
        visible = int((area >= cfg.visible_area_m2).sum())
        resting = low > self.resting_height_m[scene.part_types[index]]
        top = int(np.argmax(poses[index, 2]))
        supported = None
        if resting_on is not None:
            supported = round(float(np.asarray(resting_on)[np.ix_(index, index)].any(axis=1).mean()), 4)
        return PileStats(
            part_count=len(index), resting_share=round(float(resting.mean()), 4), floor_coverage=round(float(coverage), 4),
            height_m=round(float(max(high.max(), 0.0)), 5), visible_count=visible,
            visible_share=round(visible / len(index), 4), top_part_resting=bool(resting[top]),
            supported_share=supported,
        )


def summarize(stats: Sequence[PileStats | dict]) -> dict:
    """Medians (and 10th/90th percentiles) of pile statistics over piles, JSON-ready."""
    docs = [s.to_dict() if isinstance(s, PileStats) else s for s in stats]
    out: dict = {"piles": len(docs)}
    if not docs:
        return out
    for key in ("part_count", "resting_share", "supported_share", "floor_coverage", "height_m", "visible_count",
                "visible_share"):
        if any(d.get(key) is None for d in docs):
            continue
        values = np.array([d[key] for d in docs], dtype=float)
        out[key] = {"median": round(float(np.median(values)), 4), "p10": round(float(np.percentile(values, 10)), 4),
                    "p90": round(float(np.percentile(values, 90)), 4)}
    out["top_part_resting_share"] = round(float(np.mean([d["top_part_resting"] for d in docs])), 4)
    return out


def describe_statistics(summary: dict, part_count: int | None = None) -> str:
    """One line of pile statistics (medians over piles) from :func:`summarize`; ``part_count``, when
    given, is said instead of the median."""
    if not summary.get("piles") or "resting_share" not in summary:
        return "piles: no statistics (no settled pile, or shards written before pile statistics existed)"
    m = {k: v["median"] for k, v in summary.items() if isinstance(v, dict)}
    parts = f"{part_count} parts" if part_count is not None else f"{m['part_count']:.0f} parts"
    held = f" ({m['supported_share']:.0%} held up by others)" if "supported_share" in m else ""
    return (f"piles (median of {summary['piles']}): {parts}, {m['resting_share']:.0%} resting on others{held}, "
            f"{m['floor_coverage']:.0%} of the floor covered, {m['height_m'] * 1000:.0f} mm high, "
            f"{m['visible_count']:.0f} visible from above; top part resting on others in "
            f"{summary['top_part_resting_share']:.0%}")
