"""Closed-loop picking, beyond the paper: policies empty simulated trays, one pick at a time.

Each policy faces the same seeded piles, simulated with the parts' collision geometry of your
choice (by default the high-fidelity ``reference`` decomposition, not the boxes the CNN was
trained with). An attempt renders the top-down depth of the exact meshes, asks the policy for a
grasp, runs the pick trial (:class:`~warpick.pick.TrialRunner`), takes the lifted parts out
and lets the rest settle again. A tray's run ends when it is empty or its attempt budget is
spent.

Policies (``policy(view) -> Grasp``):

- :class:`RandomPolicy`: a uniformly random candidate of the planner's grid.
- :class:`TopMostPolicy`: the paper's data-collection rule, the top-most part's centre with a
  random yaw; it reads the simulator's part poses (privileged information no camera gives).
- :class:`GraspabilityPolicy`: the graspability index of Domae et al. (2014), from the depth
  alone: a contact template (the closing region between the fingers) and a collision template
  (the finger footprints) of the gripper convolved with the depth map sliced at several heights.
- :class:`PlannerPolicy`: an exported CNN planner (:mod:`warpick.planner`).

The deterministic policies (graspability, planner) take their best candidate that is not a
repeat of a grasp that already failed on the tray since its last successful pick
(:func:`first_untried`): facing an unchanged tray they would otherwise repeat it forever.

Metrics per policy: first-attempt success (share of trays whose first pick succeeds), successes
per attempt, clearance (share of parts picked one at a time), attempts, and wall time.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from .errors import WarpickError
from .gripper import Gripper
from .mesh import Part
from .pick import Grasp, TrialConfig, heights_from_depth, sample_grasps
from .piles import PileConfig, settle


@dataclass
class View:
    """What a policy sees for one attempt."""

    depth_m: np.ndarray
    """Top-down depth image [H, W] of the exact meshes [m]."""
    camera: object
    """The camera of ``depth_m`` (:class:`~warpick.camera.OrthoCamera`)."""
    points_m: np.ndarray
    """World points of every pixel [H, W, 3] [m]."""
    pile: object
    """The simulator's pile (ground truth); only privileged policies may read it."""
    scene: object
    rng: np.random.Generator
    failed: list = field(default_factory=list)
    """Grasps that failed on this tray since its last successful pick: a deterministic policy
    facing an unchanged tray would repeat them, so :func:`first_untried` skips them."""


def first_untried(candidates_xy_yaw: np.ndarray, order: np.ndarray, failed: Sequence[Grasp], *,
                  radius_m: float = 0.01, yaw_tolerance_rad: float = math.pi / 16) -> int:
    """The first index in ``order`` whose candidate ([N, 3] x, y [m], yaw [rad]) is not within
    ``radius_m`` and ``yaw_tolerance_rad`` (modulo π) of a failed grasp; ``order[0]`` if all are."""
    if not failed:
        return int(order[0])
    f = np.array([[g.x_m, g.y_m, g.yaw_rad] for g in failed])
    c = candidates_xy_yaw[order]
    near = np.hypot(c[:, None, 0] - f[None, :, 0], c[:, None, 1] - f[None, :, 1]) <= radius_m
    dyaw = np.abs(np.remainder(c[:, None, 2] - f[None, :, 2] + math.pi / 2, math.pi) - math.pi / 2)
    tried = (near & (dyaw <= yaw_tolerance_rad)).any(axis=1)
    free = np.flatnonzero(~tried)
    return int(order[free[0]]) if len(free) else int(order[0])


Policy = Callable[[View], Grasp]


@dataclass(frozen=True)
class ClosedLoopConfig:
    """Closed-loop runs: ``piles`` trays of ``part_count`` parts, at most ``max_attempts`` picks each."""

    piles: int = 4
    part_count: int = 8
    max_attempts: int | None = None
    """Pick budget per tray (default: twice the part count)."""
    proxy: str = "reference"
    """Collision geometry of the evaluation simulation (:class:`~warpick.scene.Proxy`)."""
    max_boxes: int = 10
    seed: int = 0
    counts: tuple[int, ...] | None = None
    trial: TrialConfig = field(default_factory=TrialConfig)
    pile: PileConfig = field(default_factory=PileConfig)
    gripper: Gripper = field(default_factory=Gripper)

    @property
    def parts_per_tray(self) -> int:
        return sum(self.counts) if self.counts is not None else self.part_count

    @property
    def budget(self) -> int:
        return self.max_attempts if self.max_attempts is not None else 2 * self.parts_per_tray

    def to_dict(self) -> dict:
        return asdict(self)


# --- policies ------------------------------------------------------------------------------------


class RandomPolicy:
    """A uniformly random candidate of the planner's grid (yaws × rows × columns over the image)."""

    name = "random"

    def __init__(self, *, yaws: int = 8, rows: int = 6, cols: int = 6):
        from .planner import CandidateGrid

        self.grid = CandidateGrid(yaws, rows, cols, snap=False)

    def __call__(self, view: View) -> Grasp:
        g = self.grid
        uu, vv = g.positions_px(*view.depth_m.shape)
        row, col, k = view.rng.integers(g.rows), view.rng.integers(g.cols), view.rng.integers(g.yaws)
        x, y = view.points_m[int(round(float(vv[row, col]))), int(round(float(uu[row, col]))), :2]
        return Grasp(float(x), float(y), float(g.yaws_rad()[k]), view.scene.opening_m)


class TopMostPolicy:
    """The top-most part's centre, yaw uniform, opened by the gripper's rule (privileged: reads poses)."""

    name = "top_most"

    def __call__(self, view: View) -> Grasp:
        return sample_grasps(view.pile, view.scene, 1, view.rng, position_noise_m=0.0)[0]


class GraspabilityPolicy:
    """The graspability index of Domae et al. (2014) on the depth image.

    The height map (max-pooled to ``cell_m`` cells) is sliced at levels from the highest point
    down in ``level_step_m`` steps. For each level and yaw, with the finger tips
    ``grasp_depth_m`` below the level:

    - contact = share of the closing region (between the fingers) that is material above the
      level (the contact template convolved with the sliced map);
    - collision = any material above the finger tips under either finger (the collision
      template convolved with the map of what is higher than the tips, walls included);
    - graspability = contact where there is no collision and the surface at the centre lies
      within the level's step, smoothed by a Gaussian (``sigma_m``).

    The highest graspability over levels, yaws and positions is the grasp. The fingers' sizes and
    opening are the simulated gripper's (``view.scene.gripper``, ``view.scene.opening_m``).
    """

    name = "graspability"

    def __init__(self, *, yaws: int = 8, grasp_depth_m: float = 0.015, cell_m: float = 0.002,
                 level_step_m: float = 0.005, levels: int = 12, sigma_m: float = 0.003):
        self.yaws, self.grasp_depth_m = yaws, grasp_depth_m
        self.cell_m, self.level_step_m, self.levels, self.sigma_m = cell_m, level_step_m, levels, sigma_m

    def templates(self, gripper, opening_m: float):
        """(contact, collision) templates [yaws, 1, K, K] (torch, float32) on ``cell_m`` cells for
        a :class:`~warpick.gripper.Gripper` opened to ``opening_m`` [m]."""
        import torch

        reach = opening_m / 2 + gripper.finger_thickness_m
        half = int(math.ceil(math.hypot(reach, gripper.finger_width_m / 2) / self.cell_m)) + 1
        coords = torch.arange(-half, half + 1, dtype=torch.float32) * self.cell_m
        vv, uu = torch.meshgrid(coords, coords, indexing="ij")
        phi = -torch.arange(self.yaws, dtype=torch.float32)[:, None, None] * math.pi / self.yaws  # v points down
        along = uu * torch.cos(phi) + vv * torch.sin(phi)
        across = -uu * torch.sin(phi) + vv * torch.cos(phi)
        in_width = across.abs() <= gripper.finger_width_m / 2
        contact = (along.abs() <= opening_m / 2) & in_width
        collision = (along.abs() > opening_m / 2 - self.cell_m / 2) & (along.abs() <= reach + self.cell_m / 2) & in_width
        return contact.float()[:, None], collision.float()[:, None]

    def scores(self, view: View):
        """(graspability [yaws, rows, cols], cell-centre pixel (u, v) [rows, cols], level heights)."""
        import torch
        import torch.nn.functional as F

        z = torch.from_numpy(np.nan_to_num(view.points_m[..., 2], nan=0.0).astype(np.float32))
        pixel_m = view.camera.pixel_size_m
        k = max(1, int(round(self.cell_m / pixel_m)))
        hz = F.max_pool2d(z[None, None], k, ceil_mode=True)[0, 0]  # conservative: the highest point per cell
        contact_t, collision_t = self.templates(view.scene.gripper, view.scene.opening_m)
        pad = contact_t.shape[-1] // 2
        wall = view.scene.tray.wall_height_m
        top = float(hz.max())
        levels = [top - i * self.level_step_m for i in range(self.levels) if top - i * self.level_step_m > 0.0]
        sigma = self.sigma_m / self.cell_m
        radius = int(math.ceil(3 * sigma))
        g = torch.exp(-(torch.arange(-radius, radius + 1, dtype=torch.float32) ** 2) / (2 * sigma**2))
        gauss = (g[:, None] * g[None]) / (g.sum() ** 2)
        best = torch.full((self.yaws,) + hz.shape, -1.0)
        best_level = torch.zeros((self.yaws,) + hz.shape)
        padded = F.pad(hz[None, None], (pad, pad, pad, pad), value=wall)  # outside the image: the walls
        for level in levels:
            graspable = self.level_map(padded, hz, level, contact_t, collision_t)
            smooth = F.conv2d(graspable[:, None], gauss[None, None], padding=radius)[:, 0]
            better = smooth > best
            best = torch.where(better, smooth, best)
            best_level = torch.where(better, torch.full_like(best_level, level), best_level)
        rows, cols = hz.shape
        v = torch.arange(rows, dtype=torch.float32) * k + (k - 1) / 2
        u = torch.arange(cols, dtype=torch.float32) * k + (k - 1) / 2
        vv, uu = torch.meshgrid(v, u, indexing="ij")
        return best, (uu, vv), best_level

    def level_map(self, padded, hz, level: float, contact_t, collision_t):
        """Graspability [yaws, rows, cols] at one level, before smoothing (the class docstring).

        ``hz``: the cell height map [m]; ``padded``: it with the templates' half size of wall
        height around it, [1, 1, rows + 2 pad, cols + 2 pad].
        """
        import torch.nn.functional as F

        above_level = (padded >= level).float()
        above_tips = (padded > level - self.grasp_depth_m).float()
        contact = F.conv2d(above_level, contact_t)[0] / contact_t.sum(dim=(1, 2, 3))[:, None, None]
        collision = F.conv2d(above_tips, collision_t)[0] > 0.5
        centre = ((hz >= level) & (hz < level + self.level_step_m)).float()[None]
        return contact * (~collision).float() * centre

    def __call__(self, view: View) -> Grasp:
        best, (uu, vv), _ = self.scores(view)
        h, w = view.depth_m.shape
        flat = best.flatten().numpy()
        order = np.argsort(-flat, kind="stable")[:4096]  # the best few; the rest never matter
        yaw_index, row, col = np.unravel_index(order, tuple(best.shape))
        u = np.minimum(np.round(uu.numpy()[row, col]).astype(int), w - 1)
        v = np.minimum(np.round(vv.numpy()[row, col]).astype(int), h - 1)
        candidates = np.column_stack([view.points_m[v, u, 0], view.points_m[v, u, 1], yaw_index * math.pi / self.yaws])
        k = first_untried(candidates, np.arange(len(order)), view.failed)
        return Grasp(float(candidates[k, 0]), float(candidates[k, 1]), float(candidates[k, 2]), view.scene.opening_m)


class PlannerPolicy:
    """An exported CNN planner: its best candidate, opened as the planner drew the gripper."""

    def __init__(self, path: str | Path, *, name: str | None = None):
        from .planner import Planner

        self.path = Path(path)
        self.planner = Planner.load(self.path)
        self.name = name or f"cnn:{self.path.stem}"
        self.opening_m = float(self.planner.metadata["opening_m"])

    def check_gripper(self, gripper) -> None:
        """Refuse a simulated gripper other than the one the planner was trained with."""
        trained = self.planner.metadata.get("gripper_sha256")
        if trained != gripper.sha256():
            raise WarpickError(f"{self.path}: trained with gripper {str(trained)[:12]}; this evaluation simulates "
                               f"gripper {gripper.sha256()[:12]} (give --gripper the file the training run used)")

    def check_camera(self, camera) -> None:
        meta = self.planner.metadata
        hw = [camera.height_px, camera.width_px]
        if list(meta["image_hw_px"]) != hw or abs(float(meta["pixel_size_m"]) - camera.pixel_size_m) > 1e-12:
            raise WarpickError(f"{self.path}: made for {meta['image_hw_px']} px images of {meta['pixel_size_m']} m "
                               f"pixels; this camera gives {hw} px of {camera.pixel_size_m} m")

    def __call__(self, view: View) -> Grasp:
        import torch

        grasps = self.planner(torch.from_numpy(np.ascontiguousarray(view.depth_m, dtype=np.float32)))["grasps"].numpy()
        h, w = view.depth_m.shape
        u = np.clip(np.round(grasps[:, 0]).astype(int), 0, w - 1)
        v = np.clip(np.round(grasps[:, 1]).astype(int), 0, h - 1)
        candidates = np.column_stack([view.points_m[v, u, 0], view.points_m[v, u, 1], grasps[:, 2]])
        k = first_untried(candidates, np.argsort(-grasps[:, 3], kind="stable"), view.failed)
        return Grasp(float(candidates[k, 0]), float(candidates[k, 1]), float(candidates[k, 2]), self.opening_m)


POLICIES = {"random": RandomPolicy, "top_most": TopMostPolicy, "graspability": GraspabilityPolicy}
"""The baselines by name (each built with its defaults)."""


# --- the closed loop ---------------------------------------------------------------------------


@dataclass
class TrayRun:
    """One policy on one tray: every attempt's outcome kind, in order."""

    pile_seed: int
    parts: int
    kinds: list[str] = field(default_factory=list)
    picked: int = 0
    """Parts lifted one at a time (successes)."""
    removed: int = 0
    """Parts out of the tray: picked, lifted together, or spilled over the walls."""
    ended: str = ""
    """Why the run stopped: ``empty``, ``budget`` or the pile's failure."""


@dataclass
class ClosedLoopReport:
    """Metrics per policy (``metrics``, JSON-ready) and each tray's depth before its first pick."""

    metrics: dict
    first_depths: list[np.ndarray | None]
    """Per tray (None: the pile failed to settle)."""
    camera: object


def closed_loop(parts: Sequence[Part], policies: Sequence[Policy], config: ClosedLoopConfig = ClosedLoopConfig(), *,
                progress: bool = True, device=None) -> ClosedLoopReport:
    """Run every policy on the same ``config.piles`` seeded trays."""
    from .camera import OrthoCamera
    from .pick import TrialRunner
    from .scene import Scene
    from .simulate import _progress_bar, pile_seed

    if config.piles < 1 or config.part_count < 1 or config.budget < 1:
        raise WarpickError("piles, part count and attempts must all be >= 1")
    for policy in policies:
        if hasattr(policy, "check_gripper"):
            policy.check_gripper(config.gripper)
    scene = Scene(parts, counts=config.counts, part_count=config.part_count, worlds=config.piles, proxy=config.proxy,
                  max_boxes=config.max_boxes, gripper=config.gripper, device=device)
    runner = TrialRunner(scene, config.trial)
    camera = OrthoCamera()
    for policy in policies:
        if hasattr(policy, "check_camera"):
            policy.check_camera(camera)
    renderer = scene.depth_renderer(camera)
    seeds = [pile_seed(config.seed, i) for i in range(config.piles)]
    if len({p.name for p in policies}) != len(policies):
        raise WarpickError(f"policy names must differ: {[p.name for p in policies]}")
    report = {"config": config.to_dict(), "parts": [p.name for p in parts], "policies": {}}
    bar = _progress_bar(len(policies) * config.piles * config.budget, progress, desc="closed loop", unit="pick")
    first_depths: list[np.ndarray] = []
    for policy in policies:
        tick = time.perf_counter()
        runs, policy_s = _run_policy(policy, scene, runner, camera, renderer, seeds, config, bar, first_depths)
        report["policies"][policy.name] = {**_metrics(runs), "policy_s_per_attempt": policy_s,
                                           "wall_s": round(time.perf_counter() - tick, 2),
                                           "trays": [asdict(r) for r in runs]}
    if bar is not None:
        bar.close()
    return ClosedLoopReport(report, first_depths, camera)


def _run_policy(policy, scene, runner, camera, renderer, seeds, config: ClosedLoopConfig, bar, first_depths):
    n = scene.world_count
    if not first_depths:
        first_depths.extend([None] * n)
    piles = settle(scene, seeds, config=config.pile)
    runs = [TrayRun(int(s), int(p.present.sum())) for s, p in zip(seeds, piles)]
    present = np.stack([p.present for p in piles])  # parts that fell out while settling are not in the tray
    rng = np.random.default_rng([config.seed, 99])
    failed: list[list[Grasp]] = [[] for _ in range(n)]
    thinking_s, asked = 0.0, 0
    for w, p in enumerate(piles):
        if not p.ok:
            runs[w].ended = p.reason
    for _ in range(config.budget):
        active = [w for w in range(n) if not runs[w].ended]
        if not active:
            break
        grasps, points = [None] * n, [np.zeros((1, 1, 3))] * n
        for w in active:
            depth = renderer.render(piles[w].poses)
            if first_depths[w] is None:
                first_depths[w] = depth
            points[w] = heights_from_depth(depth, camera)
            tick = time.perf_counter()
            grasps[w] = policy(View(depth, camera, points[w], piles[w], scene, rng, failed[w]))
            thinking_s += time.perf_counter() - tick
            asked += 1
        results = runner.run(piles, grasps, points)
        poses = np.stack([p.poses for p in piles])
        for w in active:
            r, run = results[w], runs[w]
            run.kinds.append(r.kind)
            run.picked += int(r.success)
            failed[w] = [] if r.success else failed[w] + [r.grasp]
            poses[w] = r.final_poses
            spilled = present[w] & ~scene.tray.inside_xy(r.final_poses[:, :3], margin_m=0.005) & ~r.lifted
            gone = present[w] & (r.lifted | spilled)
            run.removed += int(gone.sum())
            present[w] &= ~gone
            if not present[w].any():
                run.ended = "empty"
            elif len(run.kinds) >= config.budget:
                run.ended = "budget"
            if bar is not None:
                bar.update(1)
        piles = settle(scene, seeds, config=config.pile, poses=poses, parked=~present)
        for w in active:
            runs[w].removed += int((present[w] & ~piles[w].present).sum())  # fell out while settling again
            present[w] &= piles[w].present
            if not runs[w].ended and not piles[w].ok:
                runs[w].ended = f"pile failed: {piles[w].reason}"
    for run in runs:
        run.ended = run.ended or "budget"
    if bar is not None:  # trays that ended early skip the rest of their budget
        bar.update(n * config.budget - sum(len(r.kinds) for r in runs))
    return runs, round(thinking_s / max(asked, 1), 4)


HEADLINE = ("first_attempt_success", "successes_per_attempt", "clearance")
"""The metrics the bar charts show."""


def headline(metrics: dict) -> dict[str, dict[str, float]]:
    """Policy -> its :data:`HEADLINE` metrics, from :func:`closed_loop`'s ``metrics``."""
    return {name: {k: m[k] for k in HEADLINE} for name, m in metrics["policies"].items()}


def _metrics(runs: Sequence[TrayRun]) -> dict:
    attempts = sum(len(r.kinds) for r in runs)
    first = [r.kinds[0] == "success" for r in runs if r.kinds]
    kinds: dict[str, int] = {}
    for r in runs:
        for k in r.kinds:
            kinds[k] = kinds.get(k, 0) + 1
    return {
        "trays": len(runs),
        "attempts": attempts,
        "successes": sum(r.picked for r in runs),
        "first_attempt_success": round(float(np.mean(first)), 3) if first else 0.0,
        "successes_per_attempt": round(sum(r.picked for r in runs) / attempts, 3) if attempts else 0.0,
        "clearance": round(sum(r.picked for r in runs) / sum(r.parts for r in runs), 3),
        "emptied_trays": sum(r.ended == "empty" for r in runs),
        "outcomes": dict(sorted(kinds.items())),
    }
