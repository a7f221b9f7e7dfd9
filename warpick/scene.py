"""The stepped scene: a Newton model (XPBD on Warp) of many worlds, each a tray, a pile's parts and a gripper.

Each part is ONE rigid body: its exact mesh is visible, does not collide and carries the mass
and inertia (density on the watertight mesh only); its collision proxy (``boxes`` from
:func:`warpick.approximate`, ``hulls``, or the ``reference`` geometry) collides and is invisible.
Every world also holds the tray (static) and the gripper (:mod:`warpick.gripper`: a kinematic
palm carrying two dynamic fingers on prismatic joints), parked above the tray until a pick trial
(:mod:`warpick.pick`) moves it.

World frame: the tray interior is centred on the origin, its floor's top face at z = 0, z up.
Poses are ``[x, y, z, qx, qy, qz, qw]`` (metres; scalar-last quaternion, Newton's order).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Sequence

import numpy as np

from .errors import WarpickError
from .gripper import Gripper
from .mesh import Part
from .proxy import Proxy, proxy_shapes
from .tray import Tray

GRIPPER_PARK_Z_M = 1.0
"""Height [m] of the finger tips of an idle gripper, far above any pile."""

FINGER_STOP_M = 0.0005
"""Where a closing finger stops: this far short of the closing axis's centre [m]."""

GRIPPER_CLEAR_M = 0.001
"""A gripper box this clear [m] of everything touches nothing (``TrialConfig.end_when_decided``); a
contact gap must exceed it, since the separations come from the contacts found within the gap."""

SETTLE_CONTACTS_PER_PART = 40
"""Contacts per part a settle starts with (:attr:`Scene.pile_capacity`); default stacked bins of the
bundled parts peak at about 27."""

WAKE_SPEED_M_S = 0.02
"""A sleeping part wakes when something touches it faster than this [m/s] (``kernels/sleep.py``)."""


def gripper_poses(gripper: Gripper, x_m: float, y_m: float, yaw_rad: float, z_tip_m: float,
                  opening_m: float) -> np.ndarray:
    """Poses [m, xyzw] of the palm and the two fingers (sides +1, -1 along the closing axis) [3, 7]
    for finger tips at ``z_tip_m`` and the fingers' inner faces ``opening_m`` apart."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    quat = [0.0, 0.0, np.sin(yaw_rad / 2), np.cos(yaw_rad / 2)]
    ox, oy, _ = gripper.palm_offset_m
    palm_z = z_tip_m + gripper.palm_underside_m + gripper.palm_size_m[2] / 2
    out = [[x_m + ox * c - oy * s, y_m + ox * s + oy * c, palm_z, *quat]]
    for side in (1.0, -1.0):
        r = side * (opening_m / 2 + gripper.finger_thickness_m / 2)
        out.append([x_m + r * c, y_m + r * s, z_tip_m + gripper.finger_length_m / 2, *quat])
    return np.array(out)


def park_positions(world: int, part_index: np.ndarray) -> np.ndarray:
    """Where parts wait out of the scene [m]: 50 m below the tray, 0.5 m apart, touching nothing."""
    k = np.asarray(part_index)
    return np.column_stack([0.5 * k - 5.0, np.full(len(k), 0.5 * world - 5.0), np.full(len(k), -50.0)])


@dataclass(frozen=True)
class SolverConfig:
    """Every setting of the physics engine, in one place."""

    dt_s: float = 0.002
    iterations: int = 60
    """XPBD iterations per trial step (piles settle with ``PileConfig.solver_iterations``, 30), at
    ``rigid_contact_relaxation`` 1.5 (what follows was measured at 0.8).
    XPBD caps each iteration's friction by that iteration's normal correction, so few iterations
    grip weakly and let the fingers sink into what they squeeze: at 10, on default bins, trials
    succeed half as often as at 120 and 11 % end with more than 2 mm of overlap (README, "Trials
    step with 60 XPBD iterations"). Light parts converge slowest: squeezed between 0.1 kg fingers,
    the catalogue's 6 g PVC elbow and 8.5 g nylon bushing sink into them while lifted. On 256
    trials of the nine-part catalogue's bins aimed as ``make ranker`` aims them
    (``benchmarks/bench_trial_overlap.py``), 30 iterations ended 25 ``unstable`` and agreed with
    120's success labels on 0.78; 60, 3 and 0.88, for 26 % more wall time; 120, none."""
    rigid_gap_m: float = 0.005
    """Speculative contact gap [m] (while settling; trials use ``TrialConfig.contact_gap_m``):
    Newton's 0.1 m default makes useless pairs at centimetre scale."""
    friction: float = 0.8
    """Coulomb friction of parts and tray."""
    rigid_contact_relaxation: float = 1.5
    """XPBD's relaxation of each trial step's contact corrections (Newton's ``rigid_contact_relaxation``,
    default 0.8; piles settle with ``PileConfig.solver_relaxation``, 0.8). XPBD averages a body's
    contact corrections (``rigid_contact_con_weighting``), a Jacobi iteration that converges slowly
    where a part has many contacts; over-relaxing it converges in fewer iterations. On 256 trials of
    the nine-part catalogue's bins (``benchmarks/bench_trial_overlap.py``), against 120 iterations
    at 0.8: 60 iterations at 1.5 agree on the success label of 0.96 (0.93-0.98), at 0.8 on 0.88
    (0.83-0.91), at about the same wall time; 40 at 1.5 agree on 0.88, 1.22x faster than 60 at
    0.8; 120 at 1.5 agree on 0.94, as close as two converged solvers get. Summing the corrections
    instead (weighting off) blows up every trial."""
    rigid_contact_con_weighting: bool = True
    """Divide each body's contact correction by its number of active contacts (Newton's
    ``rigid_contact_con_weighting``, a Jacobi average). ``False`` sums them: faster to converge
    where a body has few contacts, an overshoot where it has many
    (``benchmarks/bench_trial_overlap.py`` measures both against 120 weighted iterations)."""
    angular_damping: float = 0.0
    contacts_per_body: int | None = None
    """Contact buffer capacity per body; ``None``: 20 per collision shape of the part type with
    the most shapes, at least 40 for box proxies and 120 for convex hulls (``hulls``, ``reference``
    make more contact points per pair). XPBD loops over the whole buffer every iteration, so on a
    CPU a tight buffer is much of its speed (Newton's estimate is ~15x what a pile uses). Stacked
    bins of the bundled parts peak at 8 per body with one box per part, 71 with the pipe tee's
    10 boxes and over 108 with the retaining ring's 9 flat boxes. A run that fills it stops with
    an error naming this setting."""

    broad_phase: str = "sap"
    """Newton's broad phase: ``explicit`` (every shape pair of a world tested each step), ``sap``
    (sweep and prune) or ``nxn``."""
    capture_steps: bool = True
    """Record a step's kernel launches once (Warp's graph capture: a CUDA graph on a GPU, a replayed
    launch list on the CPU) and replay it for every later step with the same settings. The
    physics is bit-identical; what it saves is Python's per-launch work (packing the arguments of
    the step's ~80 launches), most of a trial step's time on a CPU. ``False``: launch every kernel
    from Python, every step."""

    def __post_init__(self):
        if not self.dt_s > 0.0:
            raise WarpickError(f"physics step must be > 0 s, got {self.dt_s}")
        if self.iterations < 1:
            raise WarpickError(f"XPBD iterations must be >= 1, got {self.iterations}")
        if not 0.0 < self.rigid_contact_relaxation < 2.0:
            raise WarpickError(f"XPBD contact relaxation must be in (0, 2), got {self.rigid_contact_relaxation}")

    def contacts_for(self, proxy: str, shapes_per_part: int = 1) -> int:
        """The contact buffer capacity per body for a proxy kind (``boxes``, ``refined``, ``hulls``,
        ``reference``) whose part types have at most ``shapes_per_part`` collision shapes."""
        if self.contacts_per_body is not None:
            return int(self.contacts_per_body)
        from .proxy import Proxy

        return max(40 if Proxy.parse(proxy).collides_boxes else 120, 20 * int(shapes_per_part))

    def to_dict(self) -> dict:
        return asdict(self)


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
    """A Newton model of ``worlds`` identical-layout worlds: tray, a pile's parts, a gripper.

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
        self.proxy = Proxy.parse(proxy)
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
        self.proxy_shapes = [proxy_shapes(p.mesh, self.proxy, max_boxes=self.max_boxes, seed=self.approximation_seed)
                             for p in self.parts]
        """The collision shapes of each part type (:class:`~warpick.proxy.ProxyShapes`)."""
        self.proxy_points = [shapes.points() for shapes in self.proxy_shapes]
        """Each part type's collision-shape vertices in the part frame [P, 3] [m]."""
        by_shape = [shapes.points_by_shape() for shapes in self.proxy_shapes]
        self.shape_points = [points for shapes in by_shape for points in shapes]
        """Every part type's collision shapes, one after the other: each shape's vertices [P_i, 3] [m]."""
        first = np.cumsum([0] + [len(shapes) for shapes in by_shape])
        self.type_shapes = [np.arange(first[t], first[t + 1]) for t in range(len(by_shape))]
        """The indices into :attr:`shape_points` of each part type's shapes."""
        self.gripper_park_poses = gripper_poses(self.gripper, 0.0, 0.0, 0.0, GRIPPER_PARK_Z_M, self.gripper.max_opening_m)
        """Poses of an idle gripper's palm and fingers [3, 7] ([m], xyzw), far above the tray."""
        self.opening_m = self.gripper.opening_for([p.mesh.extents.max() for p in self.parts])
        """The gap the fingers open to before a grasp on these parts [m] (the gripper's opening rule)."""
        with wp.ScopedDevice(self.device):
            self._build()

    # --- building ----------------------------------------------------------------------------

    def _build(self) -> None:
        import newton

        wp = self.wp
        cfg = newton.ModelBuilder.ShapeConfig
        s = self.solver_config
        tray_cfg = cfg(density=0.0, mu=s.friction, has_particle_collision=False)
        proxy_cfg = cfg(density=0.0, mu=s.friction, is_visible=False, has_particle_collision=False)
        world = newton.ModelBuilder()
        world.rigid_gap = s.rigid_gap_m
        for centre, half in self.tray.boxes():
            world.add_shape_box(-1, xform=wp.transform(centre, wp.quat_identity()), hx=half[0], hy=half[1], hz=half[2],
                                cfg=tray_cfg)
        meshes = {}
        for k, t in enumerate(self.part_types):
            part = self.parts[t]
            body = world.add_link(xform=wp.transform((0.3 * k, 0.0, 2.0), wp.quat_identity()), label=f"part{k}")
            if t not in meshes:
                meshes[t] = newton.Mesh(part.mesh.vertices.astype(np.float32), part.mesh.faces.astype(np.int32).ravel())
            visual_cfg = cfg(density=part.density_kg_m3, has_shape_collision=False, has_particle_collision=False)
            world.add_shape_mesh(body, mesh=meshes[t], cfg=visual_cfg)
            shapes = self.proxy_shapes[t]
            if shapes.kind == "box":
                for centre, quat, half in zip(shapes.centers_m, shapes.quats_xyzw, shapes.half_extents_m):
                    world.add_shape_box(body, xform=wp.transform(tuple(centre), wp.quat(*quat)), hx=half[0], hy=half[1],
                                        hz=half[2], cfg=proxy_cfg)
            else:
                for vertices, faces in shapes.hulls:
                    hull = newton.Mesh(vertices.astype(np.float32), faces.astype(np.int32).ravel(), compute_inertia=False)
                    world.add_shape_convex_hull(body, mesh=hull, cfg=proxy_cfg)
        self._add_gripper(world, newton, cfg)
        top = newton.ModelBuilder()
        top.rigid_gap = s.rigid_gap_m
        top.replicate(world, self.world_count)
        self.model = model = top.finalize()
        self.bodies_per_world = world.body_count
        n = len(self.part_types)
        base = np.arange(self.world_count)[:, None] * self.bodies_per_world
        self.part_bodies = base + np.arange(n)[None, :]
        self.gripper_bodies = base + np.array([n, n + 1, n + 2])[None, :]
        """Each world's palm and two fingers (sides +1, -1) [W, 3]."""
        self.palm_bodies = self.gripper_bodies[:, 0]
        self.finger_bodies = self.gripper_bodies[:, 1:]
        if not (model.body_world.numpy()[self.part_bodies] == np.arange(self.world_count)[:, None]).all():
            raise RuntimeError("Newton laid out the worlds' bodies in an unexpected order")

        self.solver = newton.solvers.SolverXPBD(
            model, iterations=s.iterations, rigid_contact_relaxation=s.rigid_contact_relaxation,
            rigid_contact_con_weighting=s.rigid_contact_con_weighting, angular_damping=s.angular_damping,
        )
        self.state, self._next = model.state(), model.state()
        self._first = self.state
        self._graphs: dict[tuple, object] = {}
        """Recorded steps (:attr:`SolverConfig.capture_steps`) by the settings they depend on."""
        self._graph_owner = None
        self.control = model.control()
        self.contacts_per_body = s.contacts_for(self.proxy.value, max(p.shape_count for p in self.proxy_shapes))
        self._buffers: dict[int, tuple] = {}
        self.settle_capacity = int(self.contacts_per_body * model.body_count)
        """The largest contact buffer (``contacts_per_body`` per body): what a settling heap may fill."""
        self.pile_capacity = min(self.settle_capacity, SETTLE_CONTACTS_PER_PART * self.part_bodies.size + 1024)
        """The buffer piles settle in: a settling heap uses far fewer contacts than the largest
        buffer, and XPBD's contact kernels run over the whole buffer. It grows (up to
        :attr:`settle_capacity`) when a settle fills it (:func:`warpick.piles.settle`)."""
        self.peak_contacts = 0
        """Most contacts any step has asked for (:meth:`check_contact_capacity`), for sizing the buffer."""
        self._step_peak = wp.zeros(1, dtype=wp.int32)
        self.last_peak = 0
        self.use_contact_capacity(self.settle_capacity)
        self.contact_gap_m = s.rigid_gap_m
        """The speculative contact gap in use [m] (:meth:`use_contact_gap`)."""
        if not np.allclose(model.shape_gap.numpy(), s.rigid_gap_m):
            raise RuntimeError("Newton gave the collision shapes another gap than the builder's rigid gap")

        shape_body = model.shape_body.numpy()
        body_slot = np.full(model.body_count + 1, -1, dtype=np.int32)
        body_slot[self.finger_bodies.ravel()] = (3 * np.arange(self.world_count)[:, None] + [0, 1]).ravel()
        body_slot[self.palm_bodies] = 3 * np.arange(self.world_count) + 2
        is_part_body = np.zeros(model.body_count + 1, dtype=np.int32)
        is_part_body[self.part_bodies.ravel()] = 1
        self.shape_finger = wp.array(body_slot[shape_body], dtype=wp.int32)
        self.shape_part = wp.array(is_part_body[shape_body], dtype=wp.int32)
        self.gripper_sep = wp.zeros(3 * self.world_count, dtype=float)
        """Least separation [m] of each gripper slot (``kernels/gripper.py``) to anything, this step."""
        self.world_part_sep = wp.zeros(self.world_count, dtype=float)
        """Least separation [m] of a part from anything (a part, the tray, the gripper) in each world, since
        the last reset (:meth:`reset_separations`): a pile's or a trial's deepest overlap."""
        self.body_world = model.body_world
        self._build_sleep()

    def _build_sleep(self) -> None:
        """Arrays for sleeping parts (``kernels/sleep.py``) and the gripper's tray touches."""
        wp = self.wp
        model, g = self.model, self.gripper
        sleeps = np.zeros(model.body_count, dtype=np.int32)
        sleeps[self.part_bodies.ravel()] = 1
        radius = np.zeros(model.body_count, dtype=np.float32)
        radius[self.part_bodies] = [float(np.linalg.norm(pts, axis=1).max()) for pts in
                                    (self.proxy_points[t] for t in self.part_types)]
        first_box = np.full(model.body_count, -1, dtype=np.int32)
        first_box[self.part_bodies] = self.palm_bodies[:, None]
        finger_half = np.array([g.finger_thickness_m, g.finger_width_m, g.finger_length_m], dtype=np.float32) / 2
        palm_half = np.array(g.palm_size_m, dtype=np.float32) / 2
        self._sleeps = wp.array(sleeps, dtype=wp.int32)
        self.asleep = wp.zeros(model.body_count, dtype=wp.int32)
        """1 for a part held at rest until disturbed (:meth:`sleep_parts`)."""
        self.sleeping = False
        self.wake_speed_m_s = WAKE_SPEED_M_S
        """What wakes a sleeping part [m/s] (:meth:`sleep_parts`)."""
        self.rest: tuple[float, int, float] | None = None
        """(rest speed [m/s], steps, margin [m]) after which an awake part falls asleep again, or
        ``None`` (:meth:`sleep_parts`)."""
        self.rest_steps = wp.zeros(model.body_count, dtype=wp.int32)
        """Steps in a row each awake body has been at rest (for :attr:`rest`)."""
        self._body_radius = wp.array(radius, dtype=float)
        self._first_box = wp.array(first_box, dtype=wp.int32)
        self._box_half = wp.array(np.stack([palm_half, finger_half, finger_half]), dtype=wp.vec3)
        self.finger_body = wp.array(self.finger_bodies.ravel().astype(np.int32), dtype=wp.int32)
        """Body index of each finger slot (world * 2 + side index), on the device."""
        self.palm_body = wp.array(self.palm_bodies.astype(np.int32), dtype=wp.int32)
        """Body index of each world's palm, on the device."""
        slots = self.world_count * 3
        box_body = np.column_stack([self.finger_bodies, self.palm_bodies]).ravel()  # slot order
        self._slot_body = wp.array(box_body.astype(np.int32), dtype=wp.int32)
        self._slot_half = wp.array(np.tile(np.stack([finger_half, finger_half, palm_half]), (self.world_count, 1)),
                                   dtype=wp.vec3)
        self._slot = wp.array(np.arange(slots, dtype=np.int32), dtype=wp.int32)

    def _add_gripper(self, world, newton, cfg) -> None:
        """The palm (kinematic) and two dynamic fingers on prismatic joints along its x axis."""
        wp = self.wp
        g = self.gripper
        park = self.gripper_park_poses
        palm_cfg = cfg(density=0.0, mu=g.friction, is_visible=False, has_particle_collision=False)
        finger_volume = g.finger_thickness_m * g.finger_width_m * g.finger_length_m
        finger_cfg = cfg(density=g.finger_mass_kg / finger_volume, mu=g.friction, is_visible=False,
                         has_particle_collision=False)
        palm = world.add_link(xform=wp.transform(tuple(park[0, :3]), wp.quat_identity()), is_kinematic=True,
                              label="palm")
        world.add_shape_box(palm, hx=g.palm_size_m[0] / 2, hy=g.palm_size_m[1] / 2, hz=g.palm_size_m[2] / 2,
                            cfg=palm_cfg)
        joints = []
        for k, side in enumerate((1.0, -1.0)):
            finger = world.add_link(xform=wp.transform(tuple(park[1 + k, :3]), wp.quat_identity()), label=f"finger{k}")
            world.add_shape_box(finger, hx=g.finger_thickness_m / 2, hy=g.finger_width_m / 2, hz=g.finger_length_m / 2,
                                cfg=finger_cfg)
            # The joint coordinate is how far the finger has closed from the widest opening [m].
            anchor = (park[1 + k, :3] - park[0, :3]).tolist()
            joints.append(world.add_joint_prismatic(
                palm, finger, parent_xform=wp.transform(anchor, wp.quat_identity()), axis=(-side, 0.0, 0.0),
                limit_lower=0.0, limit_upper=g.max_opening_m / 2 - FINGER_STOP_M, collision_filter_parent=True,
                label=f"finger{k}_slide"))
        if g.closing == "parallel":
            world.set_joint_mimic(joints[1], joints[0])
        world.add_articulation(joints, label="gripper")

    # --- stepping ----------------------------------------------------------------------------

    def use_contact_capacity(self, capacity: int) -> None:
        """Collide into a contact buffer of ``capacity`` contacts (all worlds together) from now on.

        XPBD's contact kernels run over the whole buffer, so a trial that simulates only the parts
        near the gripper runs faster with a buffer sized for them (:class:`~warpick.pick.TrialRunner`
        sizes it); buffers are kept and reused by capacity.
        """
        import newton

        capacity = int(capacity)
        if capacity not in self._buffers:
            # Pairs of immovable bodies (sleeping parts, the tray, the kinematic palm) are not
            # collided; the palm's touches of the tray are found by ``kernels/sleep.py``.
            pipeline = newton.CollisionPipeline(self.model, rigid_contact_max=capacity,
                                                broad_phase=self.solver_config.broad_phase,
                                                include_static_kinematic_pairs=False)
            self._buffers[capacity] = (pipeline, pipeline.contacts())
        self.pipeline, self.contacts = self._buffers[capacity]
        self.contact_capacity = capacity
        self._step_peak.zero_()

    def use_contact_gap(self, gap_m: float | None) -> None:
        """Find contacts this far [m] before shapes touch from now on (``None``: the solver's
        ``rigid_gap_m``). Every collision shape's gap is set at once."""
        gap = self.solver_config.rigid_gap_m if gap_m is None else float(gap_m)
        if not gap > GRIPPER_CLEAR_M:
            raise WarpickError(f"contact gap must be > {GRIPPER_CLEAR_M} m (the touch tolerance), got {gap_m}")
        if gap != self.contact_gap_m:
            self.model.shape_gap.fill_(gap)
            self.contact_gap_m = gap

    def reset_separations(self, *, fingers: bool = True, worlds: bool = False) -> None:
        """Refill the running-minimum separation arrays with a large value."""
        if fingers:
            self.gripper_sep.fill_(1.0e6)
        if worlds:
            self.world_part_sep.fill_(1.0e6)

    def step(self, before_collide=None) -> None:
        """One physics step of every world: ``before_collide(state)``, contacts, separations, solve.

        ``before_collide`` must only launch kernels on arrays that stay the same from step to step
        (with :attr:`SolverConfig.capture_steps` its launches are recorded with the step's and
        replayed); a new callable is recorded anew.
        """
        if not self.solver_config.capture_steps:
            self._step(before_collide)
            return
        wp = self.wp
        # What the recorded launches depend on: the callable, the solver's iterations (a settle
        # runs more), relaxation and weighting, the sleeping settings (scalars and launches), the
        # contact buffer and gap, and which of the two states is current.
        key = (self.solver.iterations, self.solver.rigid_contact_relaxation, self.solver.rigid_contact_con_weighting,
               self.sleeping, self.rest, self.contact_capacity, self.contact_gap_m,
               self.state is self._first)
        if before_collide is not self._graph_owner:
            self._graphs.clear()  # the last run's callable and its graphs go
            self._graph_owner = before_collide
        graph = self._graphs.get(key)
        if graph is None:
            wp.capture_begin(device=self.device)
            try:
                self._step(before_collide)  # recorded, not run: the states are swapped as after a step
            finally:
                graph = wp.capture_end(device=self.device)
            self._graphs[key] = graph
        else:
            self.state, self._next = self._next, self.state
        wp.capture_launch(graph)

    def _step(self, before_collide) -> None:
        from .kernels.contact import contact_separations

        from .kernels.sleep import box_tray_separations, fall_asleep, wake_near_boxes, wake_on_contact

        wp = self.wp
        state = self.state
        state.clear_forces()
        if before_collide is not None:
            before_collide(state)
        if self.sleeping:
            wp.launch(wake_near_boxes, dim=self.model.body_count,
                      inputs=[state.body_q, self._body_radius, self._first_box, 3, self._box_half,
                              self.contact_gap_m], outputs=[self.asleep], device=self.device)
            self._apply_sleep(state)
        self.pipeline.collide(state, self.contacts)
        self.reset_separations(fingers=True)
        c = self.contacts
        wp.launch(
            contact_separations,
            dim=c.rigid_contact_max,
            inputs=[c.rigid_contact_count, c.rigid_contact_shape0, c.rigid_contact_shape1, c.rigid_contact_point0,
                    c.rigid_contact_point1, c.rigid_contact_normal, c.rigid_contact_margin0, c.rigid_contact_margin1,
                    self.model.shape_body, state.body_q, self.shape_finger, self.shape_part, self.model.shape_world],
            outputs=[self.gripper_sep, self.world_part_sep, self._step_peak],
            device=self.device,
        )
        t = self.tray
        wp.launch(box_tray_separations, dim=3 * self.world_count,
                  inputs=[state.body_q, self._slot_body, self._slot_half, self._slot, t.inner_x_m / 2,
                          t.inner_y_m / 2, t.wall_height_m], outputs=[self.gripper_sep], device=self.device)
        self.solver.step(state, self._next, self.control, self.contacts, self.solver_config.dt_s)
        self.state, self._next = self._next, state
        if self.sleeping:
            wp.launch(wake_on_contact, dim=c.rigid_contact_max,
                      inputs=[c.rigid_contact_count, c.rigid_contact_shape0, c.rigid_contact_shape1,
                              c.rigid_contact_point0, c.rigid_contact_point1, self.model.shape_body, self.state.body_q,
                              self.state.body_qd, self.model.body_com, self.wake_speed_m_s],
                      outputs=[self.asleep], device=self.device)
            if self.rest is not None:
                speed, steps, margin = self.rest
                wp.launch(fall_asleep, dim=self.model.body_count,
                          inputs=[self.state.body_q, self.state.body_qd, self._body_radius, self._sleeps, self._first_box,
                                  3, self._box_half, margin, speed, steps],
                          outputs=[self.rest_steps, self.asleep], device=self.device)

    # --- sleeping parts ----------------------------------------------------------------------

    def sleep_parts(self, asleep: np.ndarray, *, wake_speed_m_s: float = WAKE_SPEED_M_S,
                    rest_speed_m_s: float | None = None, rest_s: float = 0.05, rest_margin_m: float = 0.02) -> None:
        """Hold the parts marked in ``asleep`` ([W, N] bool) at rest until something disturbs them.

        A sleeping part is a kinematic body at zero velocity: it neither creeps nor costs contacts
        with other sleeping parts or the tray. It wakes when an awake body touches it faster than
        ``wake_speed_m_s`` [m/s] or a gripper box comes within the rigid gap of its bounding
        sphere (``kernels/sleep.py``). With ``rest_speed_m_s``, an awake part falls asleep again
        once it has moved slower than that [m/s] for ``rest_s`` [s] while farther than
        ``rest_margin_m`` [m] from every gripper box; without it a woken part stays awake.
        :meth:`wake_all` ends sleeping.
        """
        a = np.asarray(asleep, dtype=bool).reshape(self.part_bodies.shape)
        if not wake_speed_m_s > 0.0:
            raise WarpickError(f"wake speed must be > 0 m/s, got {wake_speed_m_s}")
        if rest_speed_m_s is not None and not 0.0 < rest_speed_m_s < wake_speed_m_s:
            raise WarpickError(f"rest speed must be > 0 and below the wake speed ({wake_speed_m_s} m/s), "
                               f"got {rest_speed_m_s}")
        self.wake_speed_m_s = float(wake_speed_m_s)
        self.rest = None if rest_speed_m_s is None else (
            float(rest_speed_m_s), max(1, int(round(rest_s / self.solver_config.dt_s))), float(rest_margin_m))
        self.rest_steps.zero_()
        flags = np.zeros(self.model.body_count, dtype=np.int32)
        flags[self.part_bodies.ravel()] = a.ravel()
        self.asleep.assign(flags)
        self.sleeping = True
        self._apply_sleep(self.state)

    def wake_all(self) -> None:
        """Every part dynamic again (and no sleeping from now on)."""
        self.asleep.zero_()
        self._apply_sleep(self.state)
        self.sleeping = False
        self.rest = None

    def _apply_sleep(self, state) -> None:
        import newton

        from .kernels.sleep import apply_sleep

        self.wp.launch(apply_sleep, dim=self.model.body_count, inputs=[self.asleep, self._sleeps],
                       outputs=[self.model.body_flags, state.body_qd], device=self.device)
        self.solver.notify_model_changed(newton.ModelFlags.BODY_PROPERTIES)

    def contact_graph(self, *, tolerance_m: float = 0.0005,
                      min_normal_z: float = 0.5) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Which parts rest on which in the current state, and how many contacts each part has.

        Returns ``resting_on`` [W, N, N] bool (``[w, i, j]``: part i rests on part j) and
        ``contact_count`` [W, N] (contacts in the buffer, speculative ones included, that involve
        the part), and ``touching`` [W, N, N] bool (symmetric: some pair of their collision shapes is
        closer than ``tolerance_m``, whatever the normal). Part i rests on part j when some pair of
        their collision shapes is closer than ``tolerance_m`` [m] (signed separation, as in ``kernels/contact.py``) with a contact normal
        within 60 degrees of vertical (``|n_z| >= min_normal_z``), i above; side contacts are not
        support. The tray and the fingers are not parts.
        """
        from .contact_graph import contact_graph

        previous = self.contact_capacity
        self.use_contact_capacity(self.settle_capacity)  # one collision: the largest buffer costs nothing
        try:
            self.pipeline.collide(self.state, self.contacts)
            self.check_contact_capacity()
            return contact_graph(self.contacts, self.state.body_q.numpy(), self.model.shape_body.numpy(),
                                 self.part_bodies, tolerance_m=tolerance_m, min_normal_z=min_normal_z)
        finally:
            self.use_contact_capacity(previous)

    # --- poses -------------------------------------------------------------------------------

    def set_part_poses(self, poses_per_world: np.ndarray, *, parked: np.ndarray | None = None) -> None:
        """Place every world's parts ([W, N, 7]) at rest; park the gripper.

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
        q[self.gripper_bodies] = self.gripper_park_poses
        qd[self.gripper_bodies] = 0.0
        self.state.body_q.assign(wp.array(q, dtype=wp.transform, device=self.device))
        self.state.body_qd.assign(wp.array(qd, dtype=wp.spatial_vector, device=self.device))

    def park_parts(self, world: int, part_index: np.ndarray) -> None:
        """Move parts of one world out of the scene now (at :func:`park_positions`, at rest)."""
        wp = self.wp
        k = np.asarray(part_index, dtype=int)
        if len(k) == 0:
            return
        q = self.state.body_q.numpy().copy()
        qd = self.state.body_qd.numpy().copy()
        bodies = self.part_bodies[world, k]
        q[bodies, :3] = park_positions(world, k)
        q[bodies, 3:] = [0.0, 0.0, 0.0, 1.0]
        qd[bodies] = 0.0
        self.state.body_q.assign(wp.array(q, dtype=wp.transform, device=self.device))
        self.state.body_qd.assign(wp.array(qd, dtype=wp.spatial_vector, device=self.device))

    def check_contact_capacity(self, *, setting: str = "SolverConfig.contacts_per_body "
                                                       "(warpick simulate --contacts-per-body N)") -> None:
        """Raise when a step since the last check filled the contact buffer (contacts were
        dropped), naming the ``setting`` that sizes it."""
        if self.contacts_overflowed():
            raise self._full(setting)

    def larger_contact_capacity(self, *, setting: str) -> int:
        """The buffer to use after the current one filled: 1.5 times the larger of it and the last
        peak, at most :attr:`settle_capacity`; raises, naming ``setting``, when it is that already."""
        if self.contact_capacity >= self.settle_capacity:
            raise self._full(setting)
        return min(int(max(self.contact_capacity, self.last_peak) * 1.5), self.settle_capacity)

    def _full(self, setting: str) -> WarpickError:
        return WarpickError(f"the contact buffer is full ({self.last_peak} contacts of {self.contact_capacity}); "
                            f"raise {setting}")

    def contacts_overflowed(self) -> bool:
        """Whether a step since the last call (or the last collision) asked for as many contacts as the
        buffer holds or more: contacts were dropped. Every step's count is tracked on the device,
        not only the last one's."""
        self.last_peak = max(int(self._step_peak.numpy()[0]), int(self.contacts.rigid_contact_count.numpy()[0]))
        self._step_peak.zero_()
        self.peak_contacts = max(self.peak_contacts, self.last_peak)
        return self.last_peak >= self.contact_capacity

    def part_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Every world's part poses [W, N, 7] and velocities [W, N, 6] (numpy copies)."""
        q = self.state.body_q.numpy()[self.part_bodies]
        qd = self.state.body_qd.numpy()[self.part_bodies]
        return q, qd

    # --- rendering ---------------------------------------------------------------------------

    def depth_renderer(self, camera, *, tray: bool = True):
        """A :class:`~warpick.camera.DepthRenderer` of a pile's exact meshes (and the tray's boxes).

        Every world has the same layout, so one renderer serves all: pass a pile's ``poses``
        ([N, 7]) to its ``render``. Instance ``k`` is part ``k``; the tray's boxes follow.
        """
        from .camera import DepthRenderer

        meshes = [p.mesh for p in self.parts] + (self.tray.meshes() if tray else [])
        tray_ids = list(range(len(self.parts), len(meshes)))
        return DepthRenderer(
            camera, meshes, [*self.part_types, *tray_ids],
            instance_body=[*range(len(self.part_types)), *([-1] * len(tray_ids))], device=self.device,
        )
