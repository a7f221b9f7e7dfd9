"""Parallel-jaw pick trials on settled piles (the paper's data collection).

A trial starts from a settled pile with the gripper (:mod:`warpick.gripper`) open above the grasp
point ``(x, y, yaw)``, descends vertically, closes its force-limited fingers until both touch,
squeezes, lifts 10 cm, holds, and is judged from the parts' heights. One trial runs per world,
all worlds in lockstep; the gripper's state machine runs on the device (``kernels/gripper.py``).

Grasps, how they are sampled and the descent rule are in :mod:`warpick.grasps`.

**Outcome**: a part is *lifted* when it ends more than ``lifted_fraction * lift_m`` above its
settled height. ``success`` = exactly one part lifted and held. Kinds: ``success``, ``miss``
(nothing lifted), ``slip`` (a part was up at the end of the lift but fell during the hold),
``multi`` (two or more lifted), ``blocked`` (a finger landed on something and nothing was
lifted), ``palm`` (the palm landed on something and nothing was lifted), ``unstable`` (NaN, an
explosion, a part thrown out of the tray, deep penetration: :data:`UNSTABLE_REASONS`, the first
that applies recorded as :attr:`TrialResult.unstable_reason`).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from typing import Iterator, Sequence

import numpy as np

from .errors import WarpickError
from .grasps import Grasp, gripper_rects, opening_of, plan_descent, rect_gap
from .piles import Pile, PileConfig, posed_bounds, settle
from .scene import FINGER_STOP_M, GRIPPER_CLEAR_M, WAKE_SPEED_M_S, Scene, gripper_poses, park_positions

KINDS = ("success", "miss", "slip", "multi", "blocked", "palm", "unstable")
UNSTABLE_REASONS = ("nan", "exploded", "thrown", "penetration")
"""Why a trial is ``unstable``: a pose not finite, a part faster than ``explode_speed_m_s``, a part
(not lifted) out of the tray, collision shapes overlapping deeper than ``penetration_m``."""


@dataclass(frozen=True)
class TrialConfig:
    """Motion, timing and judging of a pick trial [m, s, m/s]."""

    descend_speed_m_s: float = 0.2
    lift_speed_m_s: float = 0.2
    lift_accel_m_s2: float = 2.0
    """The robot's acceleration and braking at the start and end of the lift."""
    lift_m: float = 0.10
    hold_s: float = 0.3
    squeeze_hold_s: float = 0.06
    """Time between both fingers touching and the lift, for the grip force to build up [s]."""
    touch_tol_m: float = 0.0005
    """A finger (or the palm) touches something when its signed separation is below this."""
    grasp_depth_m: float = 0.015
    """How far below the surface at the grasp point the finger tips aim."""
    min_tip_height_m: float = 0.002
    """Lowest target for the finger tips above the floor."""
    centre_radius_m: float = 0.003
    start_clearance_m: float = 0.01
    lifted_fraction: float = 0.5
    explode_speed_m_s: float = 5.0
    penetration_m: float = 0.002
    """A trial whose collision shapes overlap deeper than this [m] is judged ``unstable``."""
    check_every_steps: int = 25
    """Steps between checks for ended trials (a world starts its next trial at a check)."""
    near_margin_m: float | None = 0.02
    """Simulate only the parts near the gripper: a part stays dynamic when its collision proxy
    comes within this margin [m] of the open fingers' reach or of the palm's footprint (above its
    underside at the target); then, following the settled pile's
    contact graph, what those parts touch (``Pile.touching``: leaning on them or they on it),
    what rests on them (``Pile.resting_on``, ``near_up_hops`` removed) and everything that holds
    them up (supports of supports, down to the floor) stays too; the rest
    are parked out of the scene for the trial. ``None`` simulates every part (see
    ``benchmarks/bench_near_only.py`` for the agreement of the two)."""
    near_up_hops: int = 2
    """How many parts removed, upwards, the near-only rule keeps what rests on the near parts."""

    wake_speed_m_s: float | None = WAKE_SPEED_M_S
    """The settled pile sleeps: its parts are held at rest (as a real heap stays put) until
    something touches them faster than this [m/s] or a finger comes near
    (:meth:`~warpick.scene.Scene.sleep_parts`); what wakes stays awake for the trial. XPBD alone
    lets a settled heap creep (the median part of a default bin slides 4-5 mm in a trial's 1.3 s).
    ``None``: every simulated part is awake from the start."""
    rest_speed_m_s: float | None = 0.005
    """A woken part falls asleep again once it has moved slower than this [m/s] for ``rest_s``
    while farther than ``rest_margin_m`` from the gripper's boxes (the part of a heap a grasp
    disturbed settles back; it wakes again as before). ``None``: a woken part stays awake."""
    rest_s: float = 0.05
    rest_margin_m: float = 0.02

    end_when_decided: bool = True
    """End a trial once its outcome cannot change: lifting or holding, the gripper has touched
    nothing (every finger and the palm more than 1 mm clear) for ``decided_s`` and no part is up
    by the lifted height. What is below stays below, so the judgement is the one the full lift and
    hold would give; the hold of a part that is held is never cut."""
    decided_s: float = 0.05

    contact_gap_m: float | None = None
    """Speculative contact gap during trials [m] (``None``: ``SolverConfig.rigid_gap_m``, which
    settling uses). A smaller gap makes fewer contacts and faster trials, but it is not free: on
    512 trials of default bins, 2 mm instead of 5 mm was 1.18x faster and changed the success
    label of 15 (agreement 0.971, 95 % interval 0.952-0.982), raising the success rate from
    0.213 to 0.234 (``benchmarks/bench_near_only.py --reference settle_gap``)."""

    contact_headroom: float = 0.5
    """The trials' contact buffer starts at this many times the settled contacts of the parts a
    trial simulates (plus the fingers'; sleeping parts make far fewer contacts than a settling
    heap). XPBD's contact kernels run over the whole buffer, so a tight one is much of a step's
    speed. Steps that fill it dropped contacts: the trials then running start over from their
    piles with a buffer 1.5 times larger (``TrialRunner.restarts`` counts them), up to the
    settling buffer, where the run stops with an error naming this setting."""

    def to_dict(self) -> dict:
        return asdict(self)


MIN_TRIAL_CONTACTS = 1024
"""The smallest contact buffer trials start with (all worlds together)."""

GRIPPER_CONTACTS = 128
"""Contacts a world's gripper (two fingers and the palm) may add to the buffer (a trial's allowance)."""


@dataclass
class TrialResult:
    """The outcome of one pick trial."""

    world: int
    grasp: Grasp
    opening_m: float
    z_start_m: float
    z_target_m: float
    z_stop_m: float
    """Finger-tip height where the descent ended [m]."""
    descent_depth_m: float
    """How far below the surface at the grasp point the finger tips went [m]."""
    success: bool
    lifted_count: int
    kind: str
    blocked: bool
    """A finger or the palm landed on something during the descent."""
    grip_opening_m: float
    """Gap between the fingers when both touched (or when closing ended) [m]."""
    sim_s: float
    wall_s: float
    unstable_reason: str = ""
    """With ``kind == "unstable"``: the first of :data:`UNSTABLE_REASONS` that applies; else ``""``."""
    final_poses: np.ndarray | None = field(default=None, repr=False)
    """Every part's pose when the trial ended [N, 7] ([m], xyzw; parts the trial left out at their pile
    pose, which the parts a near-only trial moved may overlap: a pile to settle from wants every part
    simulated, as the closed loop does)."""
    lifted: np.ndarray | None = field(default=None, repr=False)
    """Which parts were lifted at the end [N] bool."""
    asleep: np.ndarray | None = field(default=None, repr=False)
    """Which parts were at rest, asleep, when the trial ended [N] bool: never disturbed (the parts
    it left out included) or come to rest again (``TrialConfig.rest_speed_m_s``)."""


class TrialRunner:
    """Runs one pick trial per world of a :class:`~warpick.scene.Scene`, all in lockstep."""

    def __init__(self, scene: Scene, config: TrialConfig = TrialConfig()):
        from .kernels.gripper import GripperParams

        self.scene, self.config = scene, config
        wp = scene.wp
        g, c = scene.gripper, config
        p = GripperParams()
        p.finger_thickness_m, p.finger_length_m, p.max_opening_m = g.finger_thickness_m, g.finger_length_m, g.max_opening_m
        p.palm_height_m, p.finger_mass_kg = g.palm_size_m[2], g.finger_mass_kg
        p.palm_offset_m = wp.vec3(*g.palm_offset_m)
        p.grip_force_n, p.force_rise_s = g.grip_force_n, g.force_rise_s
        p.independent = int(g.closing == "independent")
        p.descend_speed_m_s, p.close_speed_m_s, p.lift_speed_m_s = c.descend_speed_m_s, g.close_speed_m_s, c.lift_speed_m_s
        p.lift_accel_m_s2 = c.lift_accel_m_s2
        p.touch_tol_m, p.squeeze_hold_s = c.touch_tol_m, c.squeeze_hold_s
        p.closed_tol_m = FINGER_STOP_M + 0.0005
        p.lift_m, p.hold_s = c.lift_m, c.hold_s
        p.close_timeout_s = g.max_opening_m / 2 / g.close_speed_m_s + 0.2
        p.free_sep_m = GRIPPER_CLEAR_M
        self.params = p
        self.restarts = 0
        """Trials started over because the contact buffer filled (``TrialConfig.contact_headroom``)."""
        n = scene.world_count
        with wp.ScopedDevice(scene.device):
            f = lambda: wp.zeros(n, dtype=float)  # noqa: E731
            self.grasp_x, self.grasp_y, self.grasp_yaw, self.z_target = f(), f(), f(), f()
            self.phase = wp.zeros(n, dtype=wp.int32)
            self.phase_time, self.z_tip, self.vz_palm, self.z_lift_end, self.grip_opening = f(), f(), f(), f(), f()
            self.blocked = wp.zeros(n, dtype=wp.int32)
            self.lift_end_flag = wp.zeros(n, dtype=wp.int32)
            self.z_stop = f()
            self.force_integral = wp.zeros(2 * n, dtype=float)
            self.free_steps = wp.zeros(n, dtype=wp.int32)
            self.z_at_lift_end = wp.zeros(scene.model.body_count, dtype=float)

    def _near_parts(self, pile: Pile, grasp: Grasp, opening: float, z_target_m: float) -> np.ndarray:
        """Which parts of a pile can matter to a grasp (bool [N]); see ``TrialConfig.near_margin_m``.

        Near: a part whose collision proxy, measured in the gripper's frame, comes within the margin
        of the strip the open fingers sweep while closing (their outer faces' span along the closing
        axis by the finger width across it) and reaches above ``z_target_m`` less the margin, or
        comes within the margin of the palm's footprint and reaches above the palm's underside at
        the target less the margin.
        """
        from scipy.spatial.transform import Rotation

        scene, cfg = self.scene, self.config
        g = scene.gripper
        n = len(pile.part_types)
        present = np.ones(n, dtype=bool) if pile.present is None else pile.present
        gripper_frame = Rotation.from_euler("z", grasp.yaw_rad)  # axes: along the closing axis, across, up
        lo, hi = posed_bounds(scene.proxy_points, pile.part_types, pile.poses, frame=gripper_frame,
                              origin_m=(grasp.x_m, grasp.y_m, 0.0))
        (finger, other), palm_rect = gripper_rects(g, opening)
        strip = (other[0], finger[1], finger[2], finger[3])  # what the closing fingers sweep
        margin = cfg.near_margin_m
        kept = present & (rect_gap(lo, hi, strip) <= margin) & (hi[:, 2] >= z_target_m - margin)
        kept |= present & (rect_gap(lo, hi, palm_rect) <= margin) & (  # and what the palm can come down on
            hi[:, 2] >= z_target_m + g.palm_underside_m - margin)
        above, touching = pile.resting_on, pile.touching  # above[i, j]: i rests on j
        if above is None:  # no contact graph (a pile made by hand): world boxes 1 mm apart or less, i higher
            wlo, whi = posed_bounds(scene.proxy_points, pile.part_types, pile.poses)
            touching = ((wlo[:, None] <= whi[None] + 0.001) & (wlo[None] <= whi[:, None] + 0.001)).all(axis=2)
            above = touching & (pile.poses[:, 2][:, None] > pile.poses[:, 2][None, :])
        both = present[:, None] & present[None, :]
        above = above & both
        if touching is not None:  # what the near parts lean on, and what leans on them
            kept = kept | (touching & both & kept[None, :]).any(axis=1)
        for _ in range(cfg.near_up_hops):  # what rests on the kept parts (a lift may carry it)
            kept = kept | (above & kept[None, :]).any(axis=1)
        while True:  # what holds the kept parts up: supports, supports of supports, down to the floor
            grown = kept | (above.T & kept[None, :]).any(axis=1)
            if (grown == kept).all():
                return kept
            kept = grown

    def max_steps(self, z_drop_m: float) -> int:
        """Worst-case steps of a trial whose descent is ``z_drop_m`` long."""
        c = self.config
        t = (
            z_drop_m / c.descend_speed_m_s
            + self.params.close_timeout_s
            + c.squeeze_hold_s
            + c.lift_m / c.lift_speed_m_s + 2 * c.lift_speed_m_s / c.lift_accel_m_s2
            + c.hold_s
            + 0.05
        )
        return int(np.ceil(t / self.scene.solver_config.dt_s)) + 8

    def run(self, piles: Sequence[Pile], grasps: Sequence[Grasp | None], points: Sequence[np.ndarray]) -> list[TrialResult | None]:
        """One trial per world: ``grasps[w]`` on ``piles[w]`` (``None``: world idle)."""
        results: list[TrialResult | None] = [None] * self.scene.world_count
        for w, _, result in self.run_queues(piles, [[] if g is None else [g] for g in grasps], points):
            results[w] = result
        return results

    def run_queues(
        self, piles: Sequence[Pile], grasps: Sequence[Sequence[Grasp]], points: Sequence[np.ndarray]
    ) -> Iterator[tuple[int, int, TrialResult]]:
        """Every grasp of ``grasps[w]`` on ``piles[w]``; yields ``(world, index, result)`` as each ends.

        Worlds run at once; a world whose trial ends starts its next one at the following check
        (every ``check_every_steps``), so no world waits for the slowest. A world with nothing
        left, or with a discarded pile, is parked and costs nothing.

        Args:
            piles: the settled pile of each world.
            grasps: the grasps to try on each world's pile, in order.
            points: world points of each pile's depth image [H, W, 3] (:func:`warpick.camera.heights_from_depth`).
        """
        from .kernels.gripper import gripper_step, record_lift_heights

        scene = self.scene
        wp = scene.wp
        n = scene.world_count
        if not (len(piles) == len(grasps) == len(points) == n):
            raise WarpickError(f"need one pile, grasp list and depth image per world ({n})")
        queues = [[(k, *self._prepare(p, g, pts)) for k, g in enumerate(gs)] if p.ok else []
                  for p, gs, pts in zip(piles, grasps, points)]
        trials = [None] * n  # per world: dict of the running trial, or None
        inputs = [self.params, scene.solver_config.dt_s, scene.gripper_sep, scene.palm_body, scene.finger_body,
                  self.grasp_x, self.grasp_y, self.grasp_yaw, self.z_target, self.phase, self.phase_time, self.z_tip,
                  self.vz_palm, self.z_lift_end, self.blocked, self.grip_opening, self.lift_end_flag, self.z_stop,
                  self.force_integral, self.free_steps]

        def drive(state):
            wp.launch(gripper_step, dim=n, inputs=inputs, outputs=[state.body_q, state.body_qd, state.body_f],
                      device=scene.device)
            wp.launch(record_lift_heights, dim=scene.model.body_count,
                      inputs=[self.lift_end_flag, scene.body_world, state.body_q], outputs=[self.z_at_lift_end],
                      device=scene.device)

        step = 0
        settle_capacity, settle_gap = scene.contact_capacity, scene.contact_gap_m
        scene.use_contact_gap(self.config.contact_gap_m)
        scene.use_contact_capacity(self._contact_capacity(piles, queues))
        if self.config.wake_speed_m_s is not None:
            c = self.config
            scene.sleep_parts(np.zeros(scene.part_bodies.shape, dtype=bool), wake_speed_m_s=c.wake_speed_m_s,
                              rest_speed_m_s=c.rest_speed_m_s, rest_s=c.rest_s, rest_margin_m=c.rest_margin_m)
        try:
            yield from self._run(piles, queues, trials, drive, step)
        finally:
            scene.use_contact_capacity(settle_capacity)
            scene.use_contact_gap(settle_gap)
            scene.wake_all()

    def _prepare(self, pile: Pile, grasp: Grasp, points: np.ndarray) -> tuple:
        """A queued trial: the grasp, its descent plan, its opening and which parts it simulates."""
        cfg = self.config
        plan = plan_descent(points, grasp, self.scene, cfg, pile=pile)
        opening = opening_of(grasp, self.scene)
        kept = np.ones(len(pile.part_types), dtype=bool)
        if cfg.near_margin_m is not None:
            kept = self._near_parts(pile, grasp, opening, plan[1])
        if pile.present is not None:
            kept &= pile.present  # parts that fell out of the bin stay parked
        return grasp, plan, opening, kept

    def _contact_capacity(self, piles: Sequence[Pile], queues) -> int:
        """Contacts the trials' buffer needs, all worlds together (``TrialConfig.contact_headroom``).

        Per world, the most any of its queued trials can use: the settled contacts of the parts it
        simulates (``Pile.contact_count``; else ``contacts_per_body`` per part) and the fingers'.
        """
        scene, cfg = self.scene, self.config
        total = 0
        for pile, queue in zip(piles, queues):
            need = 0.0
            for *_, kept in queue:
                counted = (pile.contact_count[kept].sum() if pile.contact_count is not None
                           else scene.contacts_per_body * kept.sum())
                need = max(need, cfg.contact_headroom * counted + GRIPPER_CONTACTS)
            total += need
        capacity = MIN_TRIAL_CONTACTS  # in steps of a quarter: few buffers are ever made, none much too large
        while capacity < total:
            capacity = int(capacity * 1.25) + 1
        return min(capacity, scene.settle_capacity)

    def _run(self, piles, queues, trials, drive, step):
        from .kernels.gripper import PHASE_DONE, PHASE_HOLD, PHASE_LIFT

        scene, cfg = self.scene, self.config
        n = scene.world_count
        dt = scene.solver_config.dt_s
        decided_steps = max(1, int(round(cfg.decided_s / dt)))
        up_m = cfg.lifted_fraction * cfg.lift_m
        self._start(piles, queues, trials, list(range(n)), step)
        while any(t is not None for t in trials):
            tick = time.perf_counter()
            for _ in range(cfg.check_every_steps):
                scene.step(before_collide=drive)
            step += cfg.check_every_steps
            running = [w for w in range(n) if trials[w] is not None]
            if scene.contacts_overflowed():
                self._grow_contacts(queues, trials, running)
                self._start(piles, queues, trials, running, step)
                continue
            share = (time.perf_counter() - tick) / len(running)
            qd = scene.state.body_qd.numpy()[scene.part_bodies]
            phase = self.phase.numpy()
            if cfg.end_when_decided:
                z = scene.state.body_q.numpy()[scene.part_bodies, 2]
                free = self.free_steps.numpy()
            ended = []
            for w in running:
                t = trials[w]
                t["wall_s"] += share
                v = qd[w][t["kept"]]
                if not np.isfinite(v).all() or np.linalg.norm(v[:, :3], axis=1).max(initial=0.0) > cfg.explode_speed_m_s:
                    t["exploded"] = True
                if phase[w] == int(PHASE_DONE) or step - t["start_step"] >= t["budget"]:
                    ended.append(w)
                elif (cfg.end_when_decided and phase[w] in (int(PHASE_LIFT), int(PHASE_HOLD))
                      and free[w] >= decided_steps
                      and not (z[w][t["kept"]] - piles[w].poses[t["kept"], 2] > up_m).any()):
                    ended.append(w)  # holding nothing, nothing up: decided (TrialConfig.end_when_decided)
            if not ended:
                continue
            state = self._read_state()
            for w in ended:
                t = trials[w]
                yield w, t["index"], self._judge(w, piles[w], t, state, (step - t["start_step"]) * dt)
            self._start(piles, queues, trials, ended, step)

    def _grow_contacts(self, queues, trials, running) -> None:
        """The last steps dropped contacts: a buffer 1.5 times larger, and the running trials queued
        again to start over from their settled piles (nothing they did counts)."""
        scene = self.scene
        scene.use_contact_capacity(scene.larger_contact_capacity(
            setting="TrialConfig.contact_headroom (warpick simulate --contact-headroom X) or "
                    "SolverConfig.contacts_per_body (warpick simulate --contacts-per-body N)"))
        self.restarts += len(running)
        for w in running:
            queues[w].insert(0, trials[w]["queued"])
            trials[w] = None

    def _start(self, piles, queues, trials, worlds, step) -> None:
        """Begin the next queued trial in each of ``worlds`` (or park the world when none is left)."""
        from .kernels.gripper import PHASE_DESCEND, PHASE_DONE

        scene = self.scene
        wp = scene.wp
        arrays = {name: getattr(self, name).numpy().copy() for name in (
            "grasp_x", "grasp_y", "grasp_yaw", "z_target", "z_tip", "vz_palm", "phase", "phase_time", "blocked",
            "grip_opening", "z_stop", "force_integral", "z_at_lift_end", "free_steps")}
        gripper_sep = scene.gripper_sep.numpy().copy()
        asleep = scene.asleep.numpy().copy()
        rest_steps = scene.rest_steps.numpy().copy()
        world_sep = scene.world_part_sep.numpy().copy()
        q = scene.state.body_q.numpy().copy()
        qd = scene.state.body_qd.numpy().copy()
        for w in worlds:
            trials[w] = None
            bodies = scene.part_bodies[w]
            gripper = scene.gripper_bodies[w]
            asleep[bodies] = 0
            rest_steps[bodies] = 0
            arrays["vz_palm"][w] = 0.0
            arrays["force_integral"][2 * w : 2 * w + 2] = 0.0
            arrays["free_steps"][w] = 0
            qd[gripper] = 0.0
            if not queues[w]:
                arrays["phase"][w] = int(PHASE_DONE)
                q[bodies, :3] = park_positions(w, np.arange(len(bodies)))
                qd[bodies] = 0.0
                q[gripper] = scene.gripper_park_poses
                continue
            queued = queues[w].pop(0)
            index, grasp, (z_start, z_target, h_centre), opening, kept = queued
            poses = piles[w].poses.copy()
            poses[~kept, :3] = park_positions(w, np.flatnonzero(~kept))
            q[bodies] = poses
            qd[bodies] = 0.0
            if scene.sleeping:
                asleep[bodies[kept]] = 1
            arrays["grasp_x"][w], arrays["grasp_y"][w], arrays["grasp_yaw"][w] = grasp.x_m, grasp.y_m, grasp.yaw_rad
            arrays["z_target"][w], arrays["z_tip"][w], arrays["z_stop"][w] = z_target, z_start, z_start
            arrays["phase"][w], arrays["phase_time"][w] = int(PHASE_DESCEND), 0.0
            arrays["blocked"][w], arrays["grip_opening"][w] = 0, 0.0
            q[gripper] = gripper_poses(scene.gripper, grasp.x_m, grasp.y_m, grasp.yaw_rad, z_start, opening)
            arrays["z_at_lift_end"][bodies] = poses[:, 2]
            gripper_sep[3 * w : 3 * w + 3] = 1.0e6  # the gripper reads the last step's: none yet
            world_sep[w] = 1.0e6
            trials[w] = {"index": index, "queued": queued, "grasp": grasp, "plan": (z_start, z_target, h_centre), "opening": opening,
                         "kept": kept, "start_step": step, "budget": self.max_steps(z_start - z_target),
                         "exploded": False, "wall_s": 0.0}
        for name, values in arrays.items():
            getattr(self, name).assign(values)
        scene.gripper_sep.assign(gripper_sep)
        scene.world_part_sep.assign(world_sep)
        scene.asleep.assign(asleep)
        scene.rest_steps.assign(rest_steps)
        scene.state.body_q.assign(wp.array(q, dtype=wp.transform, device=scene.device))
        scene.state.body_qd.assign(wp.array(qd, dtype=wp.spatial_vector, device=scene.device))

    def _read_state(self) -> dict:
        scene = self.scene
        return {
            "q": scene.state.body_q.numpy().copy(),
            "z_lift": self.z_at_lift_end.numpy().copy(),
            "z_stop": self.z_stop.numpy().copy(),
            "blocked": self.blocked.numpy().copy(),
            "grip": self.grip_opening.numpy().copy(),
            "sep": scene.world_part_sep.numpy().copy(),
            "asleep": scene.asleep.numpy().copy(),
        }

    def _judge(self, w: int, pile: Pile, t: dict, state: dict, sim_s: float) -> TrialResult:
        """The outcome of world ``w``'s trial ``t`` from the parts' heights (module docstring)."""
        from .kernels.gripper import BLOCKED_PALM

        scene, cfg = self.scene, self.config
        kept = t["kept"]
        bodies = scene.part_bodies[w][kept]  # parked parts took no part in the trial
        q = state["q"]
        rise = q[bodies, 2] - pile.poses[kept, 2]
        rise_at_lift = state["z_lift"][bodies] - pile.poses[kept, 2]
        lifted = rise > cfg.lifted_fraction * cfg.lift_m
        lifted_at_lift = rise_at_lift > cfg.lifted_fraction * cfg.lift_m
        count = int(lifted.sum())
        stray = ~scene.tray.inside_xy(q[bodies, :3], margin_m=0.01) & ~lifted
        reasons = (not np.isfinite(q[bodies]).all(), bool(t["exploded"]), bool(stray.any()),
                   bool(state["sep"][w] < -cfg.penetration_m))
        unstable = any(reasons)
        blocked = bool(state["blocked"][w])
        palm = int(state["blocked"][w]) == int(BLOCKED_PALM)
        if unstable:
            kind = "unstable"
        elif count == 1:
            kind = "success"
        elif count >= 2:
            kind = "multi"
        elif palm:
            kind = "palm"
        elif blocked:
            kind = "blocked"
        elif lifted_at_lift.any():
            kind = "slip"
        else:
            kind = "miss"
        z_start, z_target, h_centre = t["plan"]
        z_stop = float(state["z_stop"][w])
        final = pile.poses.copy()
        final[kept] = q[bodies]
        lifted_all = np.zeros(len(kept), dtype=bool)
        lifted_all[np.flatnonzero(kept)] = lifted
        asleep = ~kept
        asleep[np.flatnonzero(kept)] = state["asleep"][bodies].astype(bool) & ~lifted
        return TrialResult(
            world=w, grasp=t["grasp"], opening_m=float(t["opening"]), z_start_m=float(z_start),
            z_target_m=float(z_target), z_stop_m=z_stop, descent_depth_m=float(h_centre - z_stop),
            success=kind == "success", lifted_count=count, kind=kind, blocked=blocked,
            unstable_reason=next((r for r, why in zip(UNSTABLE_REASONS, reasons) if why), ""),
            grip_opening_m=float(state["grip"][w]), sim_s=sim_s, wall_s=t["wall_s"], final_poses=final,
            lifted=lifted_all, asleep=asleep,
        )


def settle_after_picks(scene: Scene, piles: Sequence[Pile], results: Sequence[TrialResult | None], *,
                       config: PileConfig = PileConfig()) -> tuple[list[Pile], np.ndarray, np.ndarray]:
    """The piles a pick trial per world left (``results[w]``; ``None``: the world's pile is kept as it is).

    What a trial lifted, and what it pushed over a wall, leaves the tray; what it left at rest
    sleeps and the heap settles again where the pick disturbed it. A sleeping part is immovable, and
    a woken part pressed against sleepers can stay pressed in (penetration past the pile's limit):
    those worlds settle again from the same poses with every part awake. The trials must have
    simulated every part (``TrialConfig.near_margin_m=None``): a near-only trial's moved parts may
    overlap the ones it left out. Returns the settled piles (their ``spilled`` counting on from the
    old ones'), the parts each world lost [W, N] bool (lifted, spilled by the pick, or fallen out
    while settling again), and which worlds settled a second time, every part awake [W] bool.
    """
    n = len(scene.part_types)
    present = np.stack([np.ones(n, dtype=bool) if p.present is None else p.present.copy() for p in piles])
    poses = np.stack([p.poses for p in piles])
    resting = np.ones(present.shape, dtype=bool)  # waiting worlds stay as they are
    gone = np.zeros(present.shape, dtype=bool)
    for w, r in enumerate(results):
        if r is None:
            continue
        poses[w] = r.final_poses
        resting[w] = r.asleep
        spilled = present[w] & ~scene.tray.inside_xy(r.final_poses[:, :3], margin_m=0.005) & ~r.lifted
        gone[w] = present[w] & (r.lifted | spilled)
    present &= ~gone
    seeds = [p.seed for p in piles]
    asleep = resting & present
    settled = settle(scene, seeds, config=config, poses=poses, parked=~present, asleep=asleep)
    retry = np.array([r is not None and not settled[w].ok and asleep[w].any() for w, r in enumerate(results)])
    if retry.any():
        asleep[retry] = False
        again = settle(scene, seeds, config=config, poses=poses, parked=~present, asleep=asleep)
        for w in np.flatnonzero(retry):
            settled[w] = again[w]
    out = list(piles)
    for w, r in enumerate(results):
        if r is not None:
            gone[w] |= present[w] & ~settled[w].present
            settled[w].spilled += piles[w].spilled
            out[w] = settled[w]
    return out, gone, retry
