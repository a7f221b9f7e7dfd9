"""Piles of parts in a tray on Newton (XPBD on Warp), many worlds per model.

Each part is ONE rigid body: its exact mesh is visible, does not collide and carries the mass
and inertia (density on the watertight mesh only); its collision proxy (``boxes`` from
:func:`warpick.approximate`, ``hulls``, or the ``reference`` geometry) collides and is invisible.
Every world also holds the tray (static) and the gripper's two kinematic fingers, parked above
the tray until a pick trial (:mod:`warpick.pick`) moves them.

World frame: the tray interior is centred on the origin, its floor's top face at z = 0, z up.
Poses are ``[x, y, z, qx, qy, qz, qw]`` (metres; scalar-last quaternion, Newton's order).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from enum import Enum
from typing import Sequence

import numpy as np

from .errors import WarpickError
from .mesh import Part

FINGER_PARK_Z_M = 1.0
"""Height [m] at which idle fingers wait, far above any pile."""
FINGER_PARK_POSES = np.array([[0.0, 0.0, FINGER_PARK_Z_M, 0, 0, 0, 1], [0.1, 0.0, FINGER_PARK_Z_M, 0, 0, 0, 1]])
"""Poses of a world's two idle fingers [m, xyzw]."""


def park_positions(world: int, part_index: np.ndarray) -> np.ndarray:
    """Where parts wait out of the scene [m]: 50 m below the tray, 0.5 m apart, touching nothing."""
    k = np.asarray(part_index)
    return np.column_stack([0.5 * k - 5.0, np.full(len(k), 0.5 * world - 5.0), np.full(len(k), -50.0)])


class Proxy(str, Enum):
    """Collision geometry of the parts (the exact mesh is always what the camera sees)."""

    BOXES = "boxes"
    """One oriented box per CoACD convex part (at most ``max_boxes``): the paper's approximation."""
    HULLS = "hulls"
    """The CoACD convex parts themselves (at most ``max_boxes``)."""
    REFERENCE = "reference"
    """High-fidelity reference: a fine CoACD decomposition (concavity threshold 0.02, up to 32
    convex hulls) collided as convex meshes; the geometry closest to the exact mesh that Newton
    collides robustly and fast on a CPU."""


REFERENCE_THRESHOLD = 0.02
REFERENCE_MAX_PARTS = 32


@dataclass(frozen=True)
class Tray:
    """A tray with a flat floor and four walls; the interior is centred on the origin [m]."""

    inner_x_m: float = 0.25
    inner_y_m: float = 0.25
    wall_height_m: float = 0.08
    wall_thickness_m: float = 0.01
    floor_thickness_m: float = 0.01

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

        return [
            trimesh.creation.box(extents=2 * np.asarray(half), transform=_translation(centre))
            for centre, half in self.boxes()
        ]

    def inside_xy(self, points_m: np.ndarray, *, margin_m: float = 0.0) -> np.ndarray:
        """Which points [m] (shape [..., 3]) lie over the interior grown by ``margin_m``."""
        p = np.asarray(points_m)
        return (np.abs(p[..., 0]) <= self.inner_x_m / 2 + margin_m) & (np.abs(p[..., 1]) <= self.inner_y_m / 2 + margin_m)

    def to_dict(self) -> dict:
        return asdict(self)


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


@dataclass(frozen=True)
class SolverConfig:
    """Every setting of the physics engine, in one place."""

    dt_s: float = 0.002
    iterations: int = 10
    rigid_gap_m: float = 0.005
    """Speculative contact gap; Newton's 0.1 m default makes useless pairs at centimetre scale."""
    friction: float = 0.8
    """Coulomb friction of parts and tray."""
    rigid_contact_relaxation: float = 0.8
    angular_damping: float = 0.0
    contacts_per_body: int | None = None
    """Contact buffer capacity per body; ``None``: 40 for box proxies, 120 for convex hulls
    (``hulls``, ``reference``: up to 32 hulls per part make more contact points). XPBD loops over
    the whole buffer every iteration, so on a CPU a tight buffer is most of its speed (Newton's
    estimate is ~15x what a pile uses; 15-part piles of the bundled parts peak at 19 per body
    with boxes and over 40 with the reference). A run that fills it stops with an error naming
    this setting."""

    def contacts_for(self, proxy: str) -> int:
        """The contact buffer capacity per body for a proxy kind (``boxes``, ``hulls``, ``reference``)."""
        if self.contacts_per_body is not None:
            return int(self.contacts_per_body)
        return 40 if proxy == "boxes" else 120

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class PileConfig:
    """How piles are dropped and when they count as settled or as blown up."""

    drop_z_m: float = 0.04
    """Height of the lowest layer of dropped parts [m] (centres)."""
    drop_spacing_m: float | None = None
    """Vertical spacing of the drop layers [m]; default the largest part's diagonal."""
    xy_margin_m: float = 0.03
    """Parts start at least this far inside the walls [m]."""
    settle_speed_m_s: float = 0.02
    """Settled when no part moves faster than this (linear speed [m/s]) ..."""
    settle_max_s: float = 2.0
    """... or when this much time is simulated [s] (then accepted if slower than moving_speed)."""
    settle_min_s: float = 0.3
    moving_speed_m_s: float = 0.1
    """At the time cap, a part faster than this [m/s] means the pile never settled: discarded."""
    check_every_steps: int = 25
    explode_speed_m_s: float = 5.0
    penetration_m: float = 0.004
    """A settled pile whose collision shapes overlap deeper than this [m] is discarded."""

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


def expand_counts(parts: Sequence[Part], counts: Sequence[int] | None, total: int) -> np.ndarray:
    """Part-type index of each part in a pile: ``counts[i]`` of type i, or ``total`` spread evenly."""
    if not parts:
        raise WarpickError("a pile needs at least one part type")
    if counts is None:
        if total < 1:
            raise WarpickError(f"part count must be >= 1, got {total}")
        return np.arange(total) % len(parts)
    if len(counts) != len(parts):
        raise WarpickError(f"{len(counts)} counts given for {len(parts)} part types; give one count per part")
    if any(int(c) < 0 for c in counts) or sum(int(c) for c in counts) < 1:
        raise WarpickError(f"counts must be >= 0 with at least one part, got {list(counts)}")
    return np.repeat(np.arange(len(parts)), [int(c) for c in counts])


class Scene:
    """A Newton model of ``worlds`` identical-layout worlds: tray, a pile's parts, two fingers.

    Args:
        parts: the part types.
        counts: how many of each type per pile (default: ``part_count`` spread evenly).
        part_count: parts per pile when ``counts`` is not given.
        worlds: worlds stepped together in one model (piles and trials run in lockstep).
        proxy: collision geometry of the parts (:class:`Proxy`).
        max_boxes: most boxes (or hulls) per part for the ``boxes`` / ``hulls`` proxies.
        device: Warp device; ``None`` is Warp's default (the same code runs on CPU and CUDA).
    """

    def __init__(
        self,
        parts: Sequence[Part],
        *,
        counts: Sequence[int] | None = None,
        part_count: int = 12,
        worlds: int = 1,
        proxy: Proxy | str = Proxy.BOXES,
        max_boxes: int = 10,
        tray: Tray = Tray(),
        gripper: Gripper = Gripper(),
        solver: SolverConfig = SolverConfig(),
        approximation_seed: int = 0,
        device=None,
    ):
        from . import _warp

        if worlds < 1:
            raise WarpickError(f"worlds must be >= 1, got {worlds}")
        try:
            self.proxy = Proxy(proxy)
        except ValueError:
            raise WarpickError(f"unknown proxy {proxy!r}; use one of {', '.join(p.value for p in Proxy)}") from None
        self.parts = list(parts)
        self.part_types = expand_counts(self.parts, counts, part_count)
        self.world_count = int(worlds)
        self.tray, self.gripper, self.solver_config = tray, gripper, solver
        self.max_boxes = int(max_boxes)
        self.approximation_seed = int(approximation_seed)
        self.wp = wp = _warp.init()
        try:
            self.device = wp.get_device(device)
        except (ValueError, RuntimeError):
            available = ", ".join(d.alias for d in wp.get_devices())
            raise WarpickError(f"Warp device {device!r} is not available here (available: {available})") from None
        self._shapes = [self._proxy_shapes(p) for p in self.parts]
        with wp.ScopedDevice(self.device):
            self._build()

    # --- building ----------------------------------------------------------------------------

    def _proxy_shapes(self, part: Part):
        """('box', centres, quats, halves) or ('hull', [(vertices, faces)...]) for one part type."""
        from .approximation import approximate

        if self.proxy is Proxy.BOXES:
            a = approximate(part.mesh, max_boxes=self.max_boxes, seed=self.approximation_seed)
            return ("box", a.centers_m, a.quats_xyzw, a.half_extents_m)
        if self.proxy is Proxy.HULLS:
            a = approximate(part.mesh, max_boxes=self.max_boxes, method="hulls", seed=self.approximation_seed)
        else:
            a = approximate(
                part.mesh, max_boxes=REFERENCE_MAX_PARTS, method="hulls", threshold=REFERENCE_THRESHOLD,
                seed=self.approximation_seed,
            )
        return ("hull", a.hulls)

    def _build(self) -> None:
        import newton

        wp = self.wp
        cfg = newton.ModelBuilder.ShapeConfig
        s = self.solver_config
        tray_cfg = cfg(density=0.0, mu=s.friction, has_particle_collision=False)
        proxy_cfg = cfg(density=0.0, mu=s.friction, is_visible=False, has_particle_collision=False)
        finger_cfg = cfg(density=0.0, mu=self.gripper.friction, is_visible=False, has_particle_collision=False)
        world = newton.ModelBuilder()
        world.rigid_gap = s.rigid_gap_m
        for centre, half in self.tray.boxes():
            world.add_shape_box(-1, xform=wp.transform(centre, wp.quat_identity()), hx=half[0], hy=half[1], hz=half[2],
                                cfg=tray_cfg)
        meshes = {}
        for k, t in enumerate(self.part_types):
            part = self.parts[t]
            body = world.add_body(xform=wp.transform((0.3 * k, 0.0, 2.0), wp.quat_identity()), label=f"part{k}")
            if t not in meshes:
                meshes[t] = newton.Mesh(part.mesh.vertices.astype(np.float32), part.mesh.faces.astype(np.int32).ravel())
            visual_cfg = cfg(density=part.density_kg_m3, has_shape_collision=False, has_particle_collision=False)
            world.add_shape_mesh(body, mesh=meshes[t], cfg=visual_cfg)
            kind, *data = self._shapes[t]
            if kind == "box":
                for centre, quat, half in zip(*data):
                    world.add_shape_box(body, xform=wp.transform(tuple(centre), wp.quat(*quat)), hx=half[0], hy=half[1],
                                        hz=half[2], cfg=proxy_cfg)
            else:
                for vertices, faces in data[0]:
                    hull = newton.Mesh(vertices.astype(np.float32), faces.astype(np.int32).ravel(), compute_inertia=False)
                    world.add_shape_convex_hull(body, mesh=hull, cfg=proxy_cfg)
        g = self.gripper
        for side in range(2):
            body = world.add_body(
                xform=wp.transform(tuple(FINGER_PARK_POSES[side, :3]), wp.quat_identity()), is_kinematic=True,
                label=f"finger{side}",
            )
            world.add_shape_box(body, hx=g.finger_thickness_m / 2, hy=g.finger_width_m / 2, hz=g.finger_length_m / 2,
                                cfg=finger_cfg)
        top = newton.ModelBuilder()
        top.rigid_gap = s.rigid_gap_m
        top.replicate(world, self.world_count)
        self.model = model = top.finalize()
        self.bodies_per_world = world.body_count
        n = len(self.part_types)
        base = np.arange(self.world_count)[:, None] * self.bodies_per_world
        self.part_bodies = base + np.arange(n)[None, :]
        self.finger_bodies = base + np.array([n, n + 1])[None, :]
        if not (model.body_world.numpy()[self.part_bodies] == np.arange(self.world_count)[:, None]).all():
            raise RuntimeError("Newton laid out the worlds' bodies in an unexpected order")

        self.solver = newton.solvers.SolverXPBD(
            model, iterations=s.iterations, rigid_contact_relaxation=s.rigid_contact_relaxation,
            angular_damping=s.angular_damping,
        )
        self.state, self._next = model.state(), model.state()
        self.control = model.control()
        self.contacts_per_body = s.contacts_for(self.proxy.value)
        self.contact_capacity = int(self.contacts_per_body * model.body_count)
        self.pipeline = newton.CollisionPipeline(model, rigid_contact_max=self.contact_capacity)
        self.contacts = self.pipeline.contacts()

        shape_body = model.shape_body.numpy()
        body_slot = np.full(model.body_count + 1, -1, dtype=np.int32)
        body_slot[self.finger_bodies.ravel()] = np.arange(self.finger_bodies.size)
        is_part_body = np.zeros(model.body_count + 1, dtype=np.int32)
        is_part_body[self.part_bodies.ravel()] = 1
        self.shape_finger = wp.array(body_slot[shape_body], dtype=wp.int32)
        self.shape_part = wp.array(is_part_body[shape_body], dtype=wp.int32)
        self.finger_sep = wp.zeros(self.finger_bodies.size, dtype=float)
        self.world_part_sep = wp.zeros(self.world_count, dtype=float)
        self.body_world = model.body_world

    # --- stepping ----------------------------------------------------------------------------

    def reset_separations(self, *, fingers: bool = True, worlds: bool = False) -> None:
        """Refill the running-minimum separation arrays with a large value."""
        if fingers:
            self.finger_sep.fill_(1.0e6)
        if worlds:
            self.world_part_sep.fill_(1.0e6)

    def step(self, before_collide=None) -> None:
        """One physics step of every world: ``before_collide(state)``, contacts, separations, solve."""
        from .kernels.contact import contact_separations

        wp = self.wp
        state = self.state
        state.clear_forces()
        if before_collide is not None:
            before_collide(state)
        self.pipeline.collide(state, self.contacts)
        self.reset_separations(fingers=True)
        c = self.contacts
        wp.launch(
            contact_separations,
            dim=c.rigid_contact_max,
            inputs=[c.rigid_contact_count, c.rigid_contact_shape0, c.rigid_contact_shape1, c.rigid_contact_point0,
                    c.rigid_contact_point1, c.rigid_contact_normal, c.rigid_contact_margin0, c.rigid_contact_margin1,
                    self.model.shape_body, state.body_q, self.shape_finger, self.shape_part, self.model.shape_world],
            outputs=[self.finger_sep, self.world_part_sep],
            device=self.device,
        )
        self.solver.step(state, self._next, self.control, self.contacts, self.solver_config.dt_s)
        self.state, self._next = self._next, state

    # --- piles -------------------------------------------------------------------------------

    def drop_poses(self, seed: int, pile: PileConfig = PileConfig()) -> np.ndarray:
        """Random drop poses [N, 7] for one pile: random orientations, in layers of a jittered grid.

        The tray interior (less the xy margin) is cut into cells as large as the largest part's
        diagonal; each layer fills the cells in random order, and layers stack ``drop_spacing_m``
        apart from ``drop_z_m`` up, so parts start apart and fall no higher than they must.
        """
        from scipy.spatial.transform import Rotation

        rng = np.random.default_rng(seed)
        n = len(self.part_types)
        cell = max(float(np.linalg.norm(p.mesh.extents)) for p in self.parts)
        spacing = pile.drop_spacing_m or cell
        span = np.array([self.tray.inner_x_m, self.tray.inner_y_m]) - 2 * pile.xy_margin_m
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
            z[part] = pile.drop_z_m + layer * spacing + rng.uniform(0.0, 0.2) * spacing
        quats = Rotation.random(n, random_state=rng).as_quat()
        return np.column_stack([xy, z, quats])

    def set_part_poses(self, poses_per_world: np.ndarray, *, parked: np.ndarray | None = None) -> None:
        """Place every world's parts ([W, N, 7]) at rest; park the fingers.

        ``parked`` ([W, N] bool) moves those parts out of the scene instead: far below the tray,
        apart from each other, where they fall freely and touch nothing.
        """
        wp = self.wp
        q = self.state.body_q.numpy()
        qd = self.state.body_qd.numpy()
        poses = np.array(poses_per_world, dtype=np.float64).reshape(self.world_count, -1, 7)
        if parked is not None:
            for w in range(self.world_count):
                k = np.flatnonzero(parked[w])
                poses[w, k, :3] = park_positions(w, k)
        q[self.part_bodies.ravel()] = poses.reshape(-1, 7)
        qd[self.part_bodies.ravel()] = 0.0
        for w in range(self.world_count):
            q[self.finger_bodies[w]] = FINGER_PARK_POSES
            qd[self.finger_bodies[w]] = 0.0
        self.state.body_q.assign(wp.array(q, dtype=wp.transform, device=self.device))
        self.state.body_qd.assign(wp.array(qd, dtype=wp.spatial_vector, device=self.device))

    def settle(self, seeds: Sequence[int], *, pile: PileConfig = PileConfig(), poses=None,
               parked: np.ndarray | None = None) -> list[Pile]:
        """Drop one pile per world (seeded random poses, or ``poses`` [W, N, 7]) and settle it.

        A pile that blows up (NaN, a part outside the tray, an explosion, deep penetration) or
        never settles is returned with ``ok=False`` and its ``reason``; the others go on.
        ``parked`` ([W, N] bool) leaves those parts out (picked parts, say): they wait at
        :func:`park_positions` and no check looks at them.
        """
        if len(seeds) != self.world_count:
            raise WarpickError(f"{len(seeds)} seeds given for {self.world_count} worlds")
        start = time.perf_counter()
        if poses is None:
            poses = np.stack([self.drop_poses(int(s), pile) for s in seeds])
        self.set_part_poses(poses, parked=parked)
        present = np.ones((self.world_count, len(self.part_types)), dtype=bool) if parked is None else ~np.asarray(parked)
        self.reset_separations(worlds=True)
        names = [self.parts[t].name for t in self.part_types]
        piles = [Pile(w, int(seeds[w]), names, self.part_types.copy(), np.zeros((len(names), 7))) for w in range(self.world_count)]
        active = np.ones(self.world_count, dtype=bool)
        dt = self.solver_config.dt_s
        max_steps = int(round(pile.settle_max_s / dt))
        step = 0
        while active.any() and step < max_steps:
            for _ in range(pile.check_every_steps):
                self.step()
            step += pile.check_every_steps
            self.check_contact_capacity()
            q, qd = self._part_state()
            # Least separation over the last interval: a settled pile's, not the drop's impacts.
            sep = self.world_part_sep.numpy().copy()  # numpy() is a view on the CPU: copy before the reset
            self.reset_separations(fingers=False, worlds=True)
            t_s = step * dt
            for w in np.flatnonzero(active):
                reason = self._blow_up_reason(q[w], qd[w], pile, present[w])
                speed = float(np.linalg.norm(qd[w][present[w], :3], axis=1).max(initial=0.0))
                piles[w].max_speed_m_s = speed
                piles[w].min_separation_m = float(sep[w])
                if reason:
                    self._finish(piles[w], q[w], t_s, ok=False, reason=reason)
                    active[w] = False
                elif t_s >= pile.settle_min_s and speed < pile.settle_speed_m_s:
                    self._finish(piles[w], q[w], t_s, ok=True)
                    active[w] = False
        if active.any():
            q, qd = self._part_state()
            for w in np.flatnonzero(active):
                speed = piles[w].max_speed_m_s
                slow = speed < pile.moving_speed_m_s
                reason = "" if slow else f"did not settle in {pile.settle_max_s:g} s (a part moves at {speed:.2f} m/s)"
                self._finish(piles[w], q[w], step * dt, ok=slow, reason=reason, settled=False)
        for p in piles:
            if p.ok and p.min_separation_m < -pile.penetration_m:
                p.ok = False
                p.reason = f"deep penetration ({-p.min_separation_m * 1000:.1f} mm) between collision shapes"
            p.wall_s = time.perf_counter() - start
        return piles

    def check_contact_capacity(self) -> None:
        """Raise when the last step filled the contact buffer (contacts would be dropped)."""
        count = int(self.contacts.rigid_contact_count.numpy()[0])
        if count >= self.contact_capacity:
            raise WarpickError(
                f"the contact buffer is full ({count} contacts, {self.contacts_per_body} per body); "
                "raise SolverConfig.contacts_per_body"
            )

    def _part_state(self) -> tuple[np.ndarray, np.ndarray]:
        q = self.state.body_q.numpy()[self.part_bodies]
        qd = self.state.body_qd.numpy()[self.part_bodies]
        return q, qd

    def _blow_up_reason(self, q: np.ndarray, qd: np.ndarray, pile: PileConfig, present: np.ndarray) -> str:
        index = np.flatnonzero(present)  # parked parts are not looked at
        q, qd = q[index], qd[index]
        if not (np.isfinite(q).all() and np.isfinite(qd).all()):
            return "NaN in the simulation state"
        if len(q) == 0:
            return ""
        speed = np.linalg.norm(qd[:, :3], axis=1)
        if speed.max() > pile.explode_speed_m_s:
            return f"exploded (part {int(index[speed.argmax()])} at {speed.max():.1f} m/s)"
        out = ~self.tray.inside_xy(q[:, :3], margin_m=0.005) | (q[:, 2] < -self.tray.floor_thickness_m)
        if out.any():
            j = int(np.flatnonzero(out)[0])
            k = int(index[j])
            return f"part {k} ({self.parts[self.part_types[k]].name}) left the tray at {np.round(q[j, :3], 3).tolist()} m"
        return ""

    @staticmethod
    def _finish(p: Pile, q: np.ndarray, t_s: float, *, ok: bool, reason: str = "", settled: bool = True) -> None:
        p.poses, p.ok, p.reason, p.settle_s, p.settled = q.copy(), ok, reason, t_s, settled and ok

    # --- rendering ---------------------------------------------------------------------------

    def depth_renderer(self, camera):
        """A :class:`~warpick.camera.DepthRenderer` of a pile's exact meshes and the tray.

        Every world has the same layout, so one renderer serves all: pass a pile's ``poses``
        ([N, 7]) to its ``render``.
        """
        from .camera import DepthRenderer

        meshes = [p.mesh for p in self.parts] + self.tray.meshes()
        tray_ids = list(range(len(self.parts), len(meshes)))
        return DepthRenderer(
            camera, meshes, [*self.part_types, *tray_ids],
            instance_body=[*range(len(self.part_types)), *([-1] * len(tray_ids))], device=self.device,
        )


def _translation(centre) -> np.ndarray:
    transform = np.eye(4)
    transform[:3, 3] = centre
    return transform


