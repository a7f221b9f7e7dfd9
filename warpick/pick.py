"""Parallel-jaw pick trials on settled piles (the paper's data collection).

A trial starts from a settled pile with the gripper open above the grasp point ``(x, y, yaw)``,
descends vertically, closes until both fingers touch, squeezes, lifts 10 cm, holds, and is
judged from the parts' heights. One trial runs per world, all worlds in lockstep; the gripper's
state machine runs on the device (``kernels/gripper.py``).

**Descent rule** (from the depth image, heights above the tray floor):
``z_target = max(h_centre - grasp_depth_m, min_tip_height_m)`` where ``h_centre`` is the highest
surface within ``centre_radius_m`` of the grasp point. The fingers start ``start_clearance_m``
above the highest surface under their open footprints: the free-space motion above that
cannot change the outcome and is not simulated. A finger that touches something before reaching
``z_target`` stops the descent there (``blocked``).

**Outcome**: a part is *lifted* when it ends more than ``lifted_fraction * lift_m`` above its
settled height. ``success`` = exactly one part lifted and held. Kinds: ``success``, ``miss``
(nothing lifted), ``slip`` (a part was up at the end of the lift but fell during the hold),
``multi`` (two or more lifted), ``blocked`` (a finger landed on something and nothing was
lifted), ``unstable`` (NaN, an explosion, a part thrown out of the tray, deep penetration).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from typing import Sequence

import numpy as np

from .errors import WarpickError
from .scene import FINGER_PARK_Z_M, Pile, Scene

KINDS = ("success", "miss", "slip", "multi", "blocked", "unstable")


@dataclass(frozen=True)
class TrialConfig:
    """Motion, timing and judging of a pick trial [m, s, m/s]."""

    descend_speed_m_s: float = 0.1
    close_speed_m_s: float = 0.05
    lift_speed_m_s: float = 0.1
    lift_m: float = 0.10
    hold_s: float = 0.3
    squeeze_m: float = 0.001
    """Contact depth each finger keeps from first touch on (a force-limited grip)."""
    squeeze_hold_s: float = 0.05
    """Least time between both fingers touching and the lift [s]."""
    squeeze_timeout_s: float = 0.3
    """Most time for the grip to reach half its contact depth before lifting anyway [s]."""
    grip_time_constant_s: float = 0.02
    """Time constant of each finger's approach to its contact depth [s]."""
    touch_tol_m: float = 0.0005
    """A finger touches something when its signed separation is below this."""
    grasp_depth_m: float = 0.015
    """How far below the surface at the grasp point the finger tips aim."""
    min_tip_height_m: float = 0.002
    """Lowest target for the finger tips above the floor."""
    centre_radius_m: float = 0.003
    start_clearance_m: float = 0.01
    lifted_fraction: float = 0.5
    explode_speed_m_s: float = 5.0
    penetration_m: float = 0.006
    near_margin_m: float | None = 0.02
    """Simulate only the parts near the gripper: a part stays dynamic when its bounding circle
    comes within this margin [m] of the open fingers' reach, or overlaps (twice removed) a part
    that stays, so that what supports them stays too; the rest are parked out of the scene for
    the trial. ``None`` simulates every part (see ``benchmarks/bench_near_only.py`` for the
    agreement of the two)."""

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class Grasp:
    """A grasp: the gripper's centre [m] and yaw [rad] (closing axis (cos yaw, sin yaw, 0))."""

    x_m: float
    y_m: float
    yaw_rad: float
    opening_m: float | None = None
    """Gap between the open fingers' inner faces [m]; default the gripper's maximum."""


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
    grip_opening_m: float
    """Gap between the fingers when both touched (or when closing ended) [m]."""
    sim_s: float
    wall_s: float


def heights_from_depth(depth_m: np.ndarray, camera) -> np.ndarray:
    """World points [m] of every pixel ([H, W, 3]); NaN depth gives NaN points."""
    vv, uu = np.mgrid[0 : depth_m.shape[0], 0 : depth_m.shape[1]]
    return camera.pixel_to_world(uu, vv, depth_m)


def plan_descent(points_m: np.ndarray, grasp: Grasp, scene: Scene, config: TrialConfig) -> tuple[float, float, float]:
    """(z_start, z_target, surface height at the grasp) [m] by the module's descent rule.

    Args:
        points_m: world points of the depth image's pixels [H, W, 3] (:func:`heights_from_depth`).
    """
    g = scene.gripper
    opening = _opening(grasp, scene)
    dx = points_m[..., 0] - grasp.x_m
    dy = points_m[..., 1] - grasp.y_m
    z = np.nan_to_num(points_m[..., 2], nan=0.0)
    c, s = np.cos(grasp.yaw_rad), np.sin(grasp.yaw_rad)
    along, across = dx * c + dy * s, -dx * s + dy * c
    centre = dx**2 + dy**2 <= config.centre_radius_m**2
    h_centre = float(z[centre].max()) if centre.any() else 0.0
    inner, outer = opening / 2, opening / 2 + g.finger_thickness_m
    under_fingers = (np.abs(across) <= g.finger_width_m / 2) & (np.abs(along) >= inner) & (np.abs(along) <= outer)
    h_fingers = float(z[under_fingers].max()) if under_fingers.any() else 0.0
    if not _footprint_inside_tray(grasp, opening, scene):
        h_fingers = max(h_fingers, scene.tray.wall_height_m)  # a finger is over a wall
    z_target = max(h_centre - config.grasp_depth_m, config.min_tip_height_m)
    z_start = max(h_centre, h_fingers, z_target) + config.start_clearance_m
    return z_start, z_target, h_centre


def _footprint_inside_tray(grasp: Grasp, opening: float, scene: Scene) -> bool:
    """Whether both open fingers' rectangles lie over the tray interior."""
    g = scene.gripper
    c, s = np.cos(grasp.yaw_rad), np.sin(grasp.yaw_rad)
    along = np.array([opening / 2, opening / 2 + g.finger_thickness_m])
    across = np.array([-g.finger_width_m / 2, g.finger_width_m / 2])
    a, b = np.meshgrid(np.concatenate([along, -along]), across)
    corners = np.stack([grasp.x_m + a * c - b * s, grasp.y_m + a * s + b * c, np.zeros_like(a)], axis=-1)
    return bool(scene.tray.inside_xy(corners).all())


def _opening(grasp: Grasp, scene: Scene) -> float:
    opening = scene.gripper.max_opening_m if grasp.opening_m is None else float(grasp.opening_m)
    if not 0.0 < opening <= scene.gripper.max_opening_m:
        raise WarpickError(f"opening {opening} m is outside (0, {scene.gripper.max_opening_m}] m")
    return opening


def sample_grasps(
    pile: Pile,
    scene: Scene,
    count: int,
    rng: np.random.Generator,
    *,
    position_noise_m: float = 0.005,
    random_share: float = 0.0,
    opening_margin_m: float | None = 0.01,
) -> list[Grasp]:
    """Grasps as in the paper: at the top-most part's centre plus Gaussian noise, yaw uniform.

    With ``random_share`` > 0 that share of grasps is uniform over the tray interior instead.
    The fingers open to the top part's largest extent plus ``opening_margin_m`` (capped at the
    gripper's maximum), as one sets a gripper for a known part; ``None`` opens fully.
    """
    k = int(np.argmax(pile.poses[:, 2]))
    top = pile.poses[k, :2]
    opening = None
    if opening_margin_m is not None:
        extent = float(scene.parts[int(pile.part_types[k])].mesh.extents.max())
        opening = min(extent + opening_margin_m, scene.gripper.max_opening_m)
    half = np.array([scene.tray.inner_x_m, scene.tray.inner_y_m]) / 2
    grasps = []
    for _ in range(count):
        if rng.random() < random_share:
            xy = rng.uniform(-half, half)
        else:
            xy = top + rng.normal(0.0, position_noise_m, size=2)
        grasps.append(Grasp(float(xy[0]), float(xy[1]), float(rng.uniform(0.0, np.pi)), opening))
    return grasps


class TrialRunner:
    """Runs one pick trial per world of a :class:`~warpick.scene.Scene`, all in lockstep."""

    def __init__(self, scene: Scene, config: TrialConfig = TrialConfig()):
        from .kernels.gripper import GripperParams

        self.scene, self.config = scene, config
        wp = scene.wp
        g, c = scene.gripper, config
        p = GripperParams()
        p.finger_thickness_m, p.finger_width_m, p.finger_length_m = g.finger_thickness_m, g.finger_width_m, g.finger_length_m
        p.descend_speed_m_s, p.close_speed_m_s, p.lift_speed_m_s = c.descend_speed_m_s, c.close_speed_m_s, c.lift_speed_m_s
        p.touch_tol_m, p.squeeze_m, p.squeeze_hold_s = c.touch_tol_m, c.squeeze_m, c.squeeze_hold_s
        p.grip_time_constant_s, p.squeeze_timeout_s = c.grip_time_constant_s, c.squeeze_timeout_s
        p.lift_m, p.hold_s = c.lift_m, c.hold_s
        p.close_timeout_s = g.max_opening_m / 2 / c.close_speed_m_s + 0.2
        self.params = p
        n = scene.world_count
        with wp.ScopedDevice(scene.device):
            f = lambda: wp.zeros(n, dtype=float)  # noqa: E731
            self.grasp_x, self.grasp_y, self.grasp_yaw, self.z_target = f(), f(), f(), f()
            self.phase = wp.zeros(n, dtype=wp.int32)
            self.phase_time, self.z_tip, self.z_lift_end, self.grip_opening = f(), f(), f(), f()
            self.blocked = wp.zeros(n, dtype=wp.int32)
            self.lift_end_flag = wp.zeros(n, dtype=wp.int32)
            self.z_stop = f()
            self.half_open = wp.zeros(2 * n, dtype=float)
            self.finger_body = wp.array(scene.finger_bodies.ravel().astype(np.int32), dtype=wp.int32)
            self.z_at_lift_end = wp.zeros(scene.model.body_count, dtype=float)

    def _near_parts(self, pile: Pile, grasp: Grasp, opening: float) -> np.ndarray:
        """Which parts of a pile can matter to a grasp (bool [N]); see ``TrialConfig.near_margin_m``."""
        scene = self.scene
        radius = np.array([float(np.linalg.norm(scene.parts[t].mesh.extents)) / 2 for t in pile.part_types])
        xy = pile.poses[:, :2]
        reach = np.hypot(opening / 2 + scene.gripper.finger_thickness_m, scene.gripper.finger_width_m / 2)
        gap = np.linalg.norm(xy - [grasp.x_m, grasp.y_m], axis=1) - radius - reach
        kept = gap <= self.config.near_margin_m
        for _ in range(2):  # what the kept parts lean on or lie under
            d = np.linalg.norm(xy[:, None] - xy[None], axis=2) - radius[:, None] - radius[None]
            kept = kept | ((d <= 0) & kept[None, :]).any(axis=1)
        return kept

    def max_steps(self, z_drop_m: float) -> int:
        """Worst-case steps of a trial whose descent is ``z_drop_m`` long."""
        c = self.config
        t = (
            z_drop_m / c.descend_speed_m_s
            + self.params.close_timeout_s
            + c.squeeze_timeout_s
            + c.lift_m / c.lift_speed_m_s
            + c.hold_s
            + 0.05
        )
        return int(np.ceil(t / self.scene.solver_config.dt_s)) + 8

    def run(self, piles: Sequence[Pile], grasps: Sequence[Grasp | None], points: Sequence[np.ndarray]) -> list[TrialResult | None]:
        """One trial per world: ``grasps[w]`` on ``piles[w]`` (``None``: world idle).

        Args:
            piles: the settled pile of each world.
            grasps: the grasp of each world, or ``None`` to leave that world idle.
            points: world points of each pile's depth image [H, W, 3] (:func:`heights_from_depth`).
        """
        from .kernels.gripper import PHASE_DESCEND, PHASE_DONE, gripper_step, record_lift_heights

        scene, cfg = self.scene, self.config
        wp = scene.wp
        n = scene.world_count
        if not (len(piles) == len(grasps) == len(points) == n):
            raise WarpickError(f"need one pile, grasp and depth image per world ({n})")
        start = time.perf_counter()
        active = np.array([g is not None and p.ok for p, g in zip(piles, grasps)])
        plans = np.zeros((n, 3))
        openings = np.zeros(n)
        xs, ys, yaws = np.zeros(n), np.zeros(n), np.zeros(n)
        for w in np.flatnonzero(active):
            plans[w] = plan_descent(points[w], grasps[w], scene, cfg)
            openings[w] = _opening(grasps[w], scene)
            xs[w], ys[w], yaws[w] = grasps[w].x_m, grasps[w].y_m, grasps[w].yaw_rad
        poses = np.stack([p.poses for p in piles])
        kept = np.ones(poses.shape[:2], dtype=bool)
        if cfg.near_margin_m is not None:
            for w in np.flatnonzero(active):
                kept[w] = self._near_parts(piles[w], grasps[w], openings[w])
        scene.set_part_poses(poses, parked=~kept)
        z_start = np.where(active, plans[:, 0], FINGER_PARK_Z_M)
        self.grasp_x.assign(xs.astype(np.float32))
        self.grasp_y.assign(ys.astype(np.float32))
        self.grasp_yaw.assign(yaws.astype(np.float32))
        self.z_target.assign(np.where(active, plans[:, 1], FINGER_PARK_Z_M).astype(np.float32))
        self.z_tip.assign(z_start.astype(np.float32))
        self.phase.assign(np.where(active, int(PHASE_DESCEND), int(PHASE_DONE)).astype(np.int32))
        self.phase_time.zero_()
        self.blocked.zero_()
        self.grip_opening.zero_()
        self.z_stop.assign(z_start.astype(np.float32))
        self.half_open.assign(np.repeat(np.where(active, openings, 0.1) / 2, 2).astype(np.float32))
        self.z_at_lift_end.assign(scene.state.body_q.numpy()[:, 2].astype(np.float32))
        scene.reset_separations(fingers=True, worlds=True)  # the gripper reads the last step's: none yet

        dt = scene.solver_config.dt_s
        budget = self.max_steps(float((z_start - plans[:, 1])[active].max()) if active.any() else 0.0)
        inputs = [self.params, dt, scene.finger_sep, self.finger_body, self.grasp_x, self.grasp_y, self.grasp_yaw,
                  self.z_target, self.phase, self.phase_time, self.z_tip, self.half_open,
                  self.z_lift_end, self.blocked, self.grip_opening, self.lift_end_flag, self.z_stop]

        def drive(state):
            wp.launch(gripper_step, dim=n, inputs=inputs, outputs=[state.body_q, state.body_qd], device=scene.device)
            wp.launch(record_lift_heights, dim=scene.model.body_count,
                      inputs=[self.lift_end_flag, scene.body_world, state.body_q], outputs=[self.z_at_lift_end],
                      device=scene.device)

        steps = 0
        exploded = np.zeros(n, dtype=bool)
        while steps < budget:
            for _ in range(50):
                scene.step(before_collide=drive)
            steps += 50
            scene.check_contact_capacity()
            qd = np.where(kept[..., None], scene.state.body_qd.numpy()[scene.part_bodies], 0.0)  # parked: falling
            speed = np.linalg.norm(np.nan_to_num(qd[..., :3], nan=1e9), axis=2).max(axis=1)
            exploded |= ~np.isfinite(qd).all(axis=(1, 2)) | (speed > cfg.explode_speed_m_s)
            if (self.phase.numpy() == int(PHASE_DONE)).all():
                break
        wall = (time.perf_counter() - start) / max(int(active.sum()), 1)
        return self._judge(piles, grasps, active, plans, openings, exploded, kept, steps * dt, wall)

    def _judge(self, piles, grasps, active, plans, openings, exploded, kept, sim_s, wall_s) -> list[TrialResult | None]:
        scene, cfg = self.scene, self.config
        q = scene.state.body_q.numpy()
        z_lift = self.z_at_lift_end.numpy()
        z_stop = self.z_stop.numpy()
        blocked = self.blocked.numpy()
        grip = self.grip_opening.numpy()
        sep = scene.world_part_sep.numpy()
        results: list[TrialResult | None] = []
        for w in range(scene.world_count):
            if not active[w]:
                results.append(None)
                continue
            bodies = scene.part_bodies[w][kept[w]]  # parked parts took no part in the trial
            rise = q[bodies, 2] - piles[w].poses[kept[w], 2]
            rise_at_lift = z_lift[bodies] - piles[w].poses[kept[w], 2]
            lifted = rise > cfg.lifted_fraction * cfg.lift_m
            lifted_at_lift = rise_at_lift > cfg.lifted_fraction * cfg.lift_m
            count = int(lifted.sum())
            stray = ~scene.tray.inside_xy(q[bodies, :3], margin_m=0.01) & ~lifted
            unstable = bool(exploded[w] or not np.isfinite(q[bodies]).all() or stray.any() or sep[w] < -cfg.penetration_m)
            if unstable:
                kind = "unstable"
            elif count == 1:
                kind = "success"
            elif count >= 2:
                kind = "multi"
            elif blocked[w]:
                kind = "blocked"
            elif lifted_at_lift.any():
                kind = "slip"
            else:
                kind = "miss"
            results.append(
                TrialResult(
                    world=w, grasp=grasps[w], opening_m=float(openings[w]), z_start_m=float(plans[w, 0]),
                    z_target_m=float(plans[w, 1]), z_stop_m=float(z_stop[w]),
                    descent_depth_m=float(plans[w, 2] - z_stop[w]),
                    success=kind == "success", lifted_count=count, kind=kind, blocked=bool(blocked[w]),
                    grip_opening_m=float(grip[w]), sim_s=sim_s, wall_s=wall_s,
                )
            )
        return results
