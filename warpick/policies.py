"""Grasp policies: what picks a grasp from a view of the tray.

Every policy follows :class:`Policy`: a ``name``, a ``check`` that refuses a simulation it was
not made for (another gripper, another camera), and ``policy(view) -> Grasp``.

- :class:`RandomPolicy`: a uniformly random candidate of the planner's grid.
- :class:`TopMostPolicy`: the paper's data-collection rule, the top-most part's centre with a
  random yaw; it reads the simulator's part poses (privileged information no camera gives).
- :class:`GraspabilityPolicy`: the graspability index of Domae et al. (2014), from the depth
  alone: a contact template (the closing region between the fingers) and a collision template
  (the finger footprints) of the gripper convolved with the depth map sliced at several heights.
- :class:`PlannerPolicy`: an exported CNN planner (:mod:`warpick.planner`), scoring its grid or
  the graspability index's best distinct candidates (``proposals``).

The deterministic policies (graspability, planner) take their best candidate that is not a
repeat of a grasp that already failed on the tray since its last successful pick
(:func:`~warpick.candidates.first_untried`): facing an unchanged tray they would otherwise repeat it forever. Two
checks from the depth image alone may skip candidates (:func:`~warpick.candidates.first_clear`): the descent check
(``+dc``: nothing seen lies in the open fingers' or the palm's way down) and the grip check
(``+gw``: the closing fingers meet what they close on at most :data:`~warpick.candidates.NARROW_GRIP_SHARE` of the
opening apart, so they grip a part across a narrow section and not over the top of a wide one).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol, Sequence, runtime_checkable

import numpy as np

from .errors import WarpickError
from .candidates import as_grasp, clear_distinct, distinct_untried, first_clear, first_untried
from .grasps import Grasp, sample_grasps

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
    facing an unchanged tray would repeat them, so :func:`~warpick.candidates.first_untried` skips them."""
    ranked: dict = field(default_factory=dict)
    """Each deterministic policy's candidates on this view, best first (:meth:`GraspabilityPolicy.ranked`),
    by ``id(policy)``: the depth does not change while the view lives, so asking again reuses them."""
    score: float | None = None
    """The policy's own value for the grasp it last returned on this view, set by the policy: a
    planner's p(success), the index's graspability (None: a policy that scores nothing)."""
    descent: dict | None = None
    """The finger-tip target rule the trial will descend by (:func:`warpick.grasps.descent_rule` of
    its :class:`~warpick.pick.TrialConfig`); None: the defaults."""


@runtime_checkable
class Policy(Protocol):
    """What the closed loop (:func:`warpick.evaluate.closed_loop`) asks of a policy."""

    name: str

    def check(self, *, gripper, camera, trial=None) -> None:
        """Raise :class:`~warpick.WarpickError` for a simulated gripper, camera or trial settings
        (:class:`~warpick.pick.TrialConfig`; None: the defaults) it cannot work with."""

    def __call__(self, view: View) -> Grasp:
        """The grasp to try on the tray ``view`` shows (a policy that scores its candidates may set
        :attr:`View.score` to its value for it; the closed loop keeps it)."""


def check_policy(policy: Policy, *, gripper, camera, trial) -> None:
    """``policy.check`` with the run's gripper, camera and trial settings; a policy written before
    ``check`` took ``trial`` (one without that keyword) is asked about the gripper and camera only."""
    import inspect

    try:
        parameters = list(inspect.signature(policy.check).parameters.values())
        takes_trial = any(p.name == "trial" or p.kind is p.VAR_KEYWORD for p in parameters)
    except (TypeError, ValueError):  # no signature to read: ask it everything
        takes_trial = True
    if takes_trial:
        policy.check(gripper=gripper, camera=camera, trial=trial)
    else:
        policy.check(gripper=gripper, camera=camera)


def policy_identity(policy: Policy) -> dict:
    """What a policy's choices depend on, JSON-ready: its name, type and settings (its attributes
    that are numbers, strings or lists of them); for a planner, its metadata (the weights'
    checksum, candidate grid, features and gripper) instead of the loaded network. The closed
    loop's store (:class:`warpick.evaluate.TaskStore`) keys results by it."""
    settings = {}
    for key, value in sorted(getattr(policy, "__dict__", {}).items()):
        if key == "name" or (key in ("descent_check", "grip_check") and not value):  # off: earlier runs' keys stay
            continue
        if isinstance(value, (bool, int, float, str)) or (
                isinstance(value, (list, tuple)) and all(isinstance(v, (bool, int, float, str)) for v in value)):
            settings[key] = value
    if isinstance(policy, PlannerPolicy):  # its weights' checksum, grid, features, gripper, and what proposes
        settings = {"planner": policy.planner.metadata, "proposals": policy.proposals}
        if policy.descent_check:  # only when on: the keys of runs made before it existed stay as they were
            settings["descent_check"] = True
        if policy.grip_check:
            settings["grip_check"] = True
        if policy.checked_proposals:
            settings["checked_proposals"] = True
    elif isinstance(policy, RandomPolicy):
        g = policy.grid
        settings["grid"] = [g.yaws, g.rows, g.cols]
    return {"name": policy.name, "type": f"{type(policy).__module__}.{type(policy).__qualname__}", "settings": settings}


class _Baseline:
    """A policy made for any gripper and camera (it reads both from the view)."""

    def check(self, *, gripper, camera, trial=None) -> None:
        return None



class RandomPolicy(_Baseline):
    """A uniformly random candidate of the planner's grid (yaws × rows × columns over the image)."""

    name = "random"

    def __init__(self, *, yaws: int = 8, rows: int = 6, cols: int = 6):
        from .export import CandidateGrid

        self.grid = CandidateGrid(yaws, rows, cols, snap=False)

    def __call__(self, view: View) -> Grasp:
        g = self.grid
        uu, vv = g.positions_px(*view.depth_m.shape)
        row, col, k = view.rng.integers(g.rows), view.rng.integers(g.cols), view.rng.integers(g.yaws)
        x, y = view.points_m[int(round(float(vv[row, col]))), int(round(float(uu[row, col]))), :2]
        return Grasp(float(x), float(y), float(g.yaws_rad()[k]), view.scene.opening_m)


class TopMostPolicy(_Baseline):
    """The top-most part's centre, yaw uniform, opened by the gripper's rule (privileged: reads poses)."""

    name = "top_most"

    def __call__(self, view: View) -> Grasp:
        return sample_grasps(view.pile, view.scene, 1, view.rng, position_noise_m=0.0)[0]


class GraspabilityPolicy(_Baseline):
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

    With ``descent_check`` (``graspability+dc``) the candidates are taken best first, skipping any
    whose descent the depth image shows blocked by the simulator's descent rule (:func:`~warpick.candidates.first_clear`,
    as :class:`PlannerPolicy`'s check): the index's own collision test is at its level, not at
    the tips' target that the gripper descends to. With ``grip_check`` (``+gw``) also any whose
    predicted grip is wider than :data:`~warpick.candidates.NARROW_GRIP_SHARE` of the opening.
    """

    def __init__(self, *, yaws: int = 8, grasp_depth_m: float = 0.015, cell_m: float = 0.002,
                 level_step_m: float = 0.005, levels: int = 12, sigma_m: float = 0.003,
                 descent_check: bool = False, grip_check: bool = False):
        self.yaws, self.grasp_depth_m = yaws, grasp_depth_m
        self.cell_m, self.level_step_m, self.levels, self.sigma_m = cell_m, level_step_m, levels, sigma_m
        self.descent_check = bool(descent_check)
        self.grip_check = bool(grip_check)
        self.name = "graspability" + ("+dc" if self.descent_check else "") + ("+gw" if self.grip_check else "")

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

    def ranked(self, view: View) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The best few thousand candidates, best first: (x [m], y [m], yaw [rad]) [K, 3], their
        graspability [K] and their pixels (u, v) [K, 2]; computed once per view (:attr:`View.ranked`)."""
        memo = view.ranked.get(id(self))
        if memo is not None:
            return memo
        best, (uu, vv), _ = self.scores(view)
        h, w = view.depth_m.shape
        flat = best.flatten().numpy()
        order = np.argsort(-flat, kind="stable")[:4096]  # the best few; the rest never matter
        yaw_index, row, col = np.unravel_index(order, tuple(best.shape))
        u = np.minimum(np.round(uu.numpy()[row, col]).astype(int), w - 1)
        v = np.minimum(np.round(vv.numpy()[row, col]).astype(int), h - 1)
        candidates = np.column_stack([view.points_m[v, u, 0], view.points_m[v, u, 1], yaw_index * math.pi / self.yaws])
        view.ranked[id(self)] = memo = (candidates, flat[order], np.column_stack([u, v]))
        return memo

    def __call__(self, view: View) -> Grasp:
        candidates, values, _ = self.ranked(view)
        order = np.arange(len(candidates))
        k = first_untried(candidates, order, view.failed)
        if self.descent_check or self.grip_check:
            from .grasps import descent_rule

            k = first_clear(view, candidates, order, opening_m=view.scene.opening_m,
                            rule=view.descent or descent_rule(), default=k, descent=self.descent_check,
                            grip=self.grip_check)
        view.score = float(values[k])
        return as_grasp(candidates[k], view.scene.opening_m)


class PlannerPolicy:
    """An exported CNN planner: its best candidate, opened as the planner drew the gripper.

    With ``proposals`` N > 0 the candidates are not the planner's grid but the graspability
    index's N best distinct ones (:class:`GraspabilityPolicy`, :func:`~warpick.candidates.distinct_untried`), each
    scored through the whole CNN (the planner's ``score``): a sampler proposes, the network
    ranks, as in learned grasp planners that rank a sampler's grasps.

    With ``descent_check`` the candidates are taken most probable first, skipping any whose
    descent the depth image shows blocked (:func:`~warpick.grasps.descent_blockage_m` > 0 by the
    planner's ``descent`` rule: a finger, or the palm, would land on a surface it sees before the
    tips reach their target); when every untried one is, the most probable untried one. With
    ``grip_check`` (``+gw``) also any whose predicted grip is wider than :data:`~warpick.candidates.NARROW_GRIP_SHARE`
    of the opening (:func:`~warpick.candidates.first_clear`).

    With ``checked_proposals`` the N proposals are the index's N best distinct candidates that
    pass the checks asked for (:func:`~warpick.candidates.clear_distinct`: the first N choices of ``graspability+dc``,
    or of ``graspability+dc+gw`` with both checks), so the network re-ranks exactly what the
    checked index picks from and acts on its most probable; where none passes, the proposals and
    checks above. Its name marks them ``+cg``.
    """

    def __init__(self, path: str | Path, *, name: str | None = None, proposals: int = 0,
                 descent_check: bool = False, grip_check: bool = False, checked_proposals: bool = False):
        from .planner import Planner

        if int(proposals) < 0:
            raise WarpickError(f"proposals must be >= 0 (0: the planner's grid), got {proposals}")
        if checked_proposals and not (int(proposals) and (descent_check or grip_check)):
            raise WarpickError("checked proposals are the index's best candidates that pass the checks: give "
                               f"proposals N > 0 (got {proposals}) and the descent check (and grip check)")
        self.path = Path(path)
        self.planner = Planner.load(self.path)
        self.proposals = int(proposals)
        self.descent_check = bool(descent_check)
        self.grip_check = bool(grip_check)
        self.checked_proposals = bool(checked_proposals)
        mark = "+cg" if self.checked_proposals else "+g"
        self.name = name or (f"cnn:{self.path.stem}" + (f"{mark}{self.proposals}" if self.proposals else "")
                             + ("+dc" if self.descent_check else "") + ("+gw" if self.grip_check else ""))
        self.opening_m = float(self.planner.metadata["opening_m"])
        self.sampler = GraspabilityPolicy() if self.proposals else None

    def __getstate__(self) -> dict:  # a TorchScript module does not pickle: a worker process loads the file again
        return {"path": str(self.path), "name": self.name, "proposals": self.proposals,
                "descent_check": self.descent_check, "grip_check": self.grip_check,
                "checked_proposals": self.checked_proposals}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["path"], name=state["name"], proposals=state.get("proposals", 0),
                      descent_check=state.get("descent_check", False), grip_check=state.get("grip_check", False),
                      checked_proposals=state.get("checked_proposals", False))

    def check(self, *, gripper, camera, trial=None) -> None:
        """Refuse a simulated gripper other than the one the planner was trained with, another
        image, or trials that aim the finger tips otherwise than its descent rule."""
        from .grasps import descent_mismatch, descent_rule

        trained = self.planner.metadata.get("gripper_sha256")
        if trained != gripper.sha256():
            raise WarpickError(f"{self.path}: trained with gripper {str(trained)[:12]}; this evaluation simulates "
                               f"gripper {gripper.sha256()[:12]} (give --gripper the file the training run used)")
        mismatch = descent_mismatch(self.planner.descent_rule, descent_rule(trial))
        if mismatch:
            raise WarpickError(f"{self.path}: its descent rule differs from the trials' ({mismatch}, the planner's "
                               "against the trials'): run the trials with its depth (--grasp-depth-mm) or export it "
                               "with theirs (warpick export --grasp-depth-mm)")
        meta = self.planner.metadata
        hw = [camera.height_px, camera.width_px]
        if list(meta["image_hw_px"]) != hw or abs(float(meta["pixel_size_m"]) - camera.pixel_size_m) > 1e-12:
            raise WarpickError(f"{self.path}: made for {meta['image_hw_px']} px images of {meta['pixel_size_m']} m "
                               f"pixels; this camera gives {hw} px of {camera.pixel_size_m} m")

    def ranked(self, view: View) -> tuple[np.ndarray, np.ndarray]:
        """Its candidates (x [m], y [m], yaw [rad]) [K, 3] and their p(success) [K].

        The grid's are scored once per view. With proposals they are the sampler's N best
        distinct candidates that are no repeat of ``view.failed`` (with ``checked_proposals``, those
        that pass the checks, where any does): chosen and scored on every call, as ``view.failed``
        grows (the sampler's map itself is computed once per view)."""
        import torch

        depth = np.ascontiguousarray(view.depth_m, dtype=np.float32)
        if self.sampler is not None:
            candidates, _, uv = self.sampler.ranked(view)
            pick = np.zeros(0, dtype=int)
            if self.checked_proposals:
                pick = clear_distinct(view, candidates, self.proposals, opening_m=self.opening_m,
                                      rule=self.planner.descent_rule, descent=self.descent_check, grip=self.grip_check)
            if len(pick) == 0:
                pick = distinct_untried(candidates, self.proposals, view.failed)
            p = self.planner.score(depth, uv[pick, 0], uv[pick, 1], candidates[pick, 2])
            return candidates[pick], p
        memo = view.ranked.get(id(self))
        if memo is None:
            grasps = self.planner(torch.from_numpy(depth))["grasps"].numpy()
            h, w = view.depth_m.shape
            u = np.clip(np.round(grasps[:, 0]).astype(int), 0, w - 1)
            v = np.clip(np.round(grasps[:, 1]).astype(int), 0, h - 1)
            memo = (np.column_stack([view.points_m[v, u, 0], view.points_m[v, u, 1], grasps[:, 2]]), grasps[:, 3])
            view.ranked[id(self)] = memo
        return memo

    def __call__(self, view: View) -> Grasp:
        candidates, p = self.ranked(view)
        order = np.argsort(-p, kind="stable")
        k = first_untried(candidates, order, view.failed)
        if self.descent_check or self.grip_check:
            k = first_clear(view, candidates, order, opening_m=self.opening_m, rule=self.planner.descent_rule,
                            default=k, descent=self.descent_check, grip=self.grip_check)
        view.score = float(p[k])
        return as_grasp(candidates[k], self.opening_m)


POLICIES = {"random": RandomPolicy, "top_most": TopMostPolicy, "graspability": GraspabilityPolicy,
            "graspability+dc": lambda: GraspabilityPolicy(descent_check=True),
            "graspability+dc+gw": lambda: GraspabilityPolicy(descent_check=True, grip_check=True)}
"""The baselines by name (each built with its defaults; ``+dc``: with the descent check; ``+gw``:
with the grip check too)."""


def policy_from_spec(spec: str | Path, *, threads: int | None = None, proposals: int = 0,
                     descent_check: bool = False, grip_check: bool = False, checked_proposals: bool = False) -> Policy:
    """A baseline by name (:data:`POLICIES`) or, for anything else, the exported planner at that path
    (``threads``: torch's thread count for it, e.g. 1 in a worker process that has one core;
    ``proposals``, ``descent_check``, ``grip_check``, ``checked_proposals``: :class:`PlannerPolicy`'s)."""
    if str(spec) in POLICIES:
        if proposals or checked_proposals:
            raise WarpickError(f"proposals ({proposals}{', checked' if checked_proposals else ''}) are for a planner "
                               f"to rank; the baseline {str(spec)!r} "
                               "takes none")
        if descent_check:
            raise WarpickError(f"the descent check is for a planner; the baseline {str(spec)!r} takes none (the index "
                               "with the check is graspability+dc)")
        if grip_check:
            raise WarpickError(f"the grip check is for a planner; the baseline {str(spec)!r} takes none (the index "
                               "with both checks is graspability+dc+gw)")
        return POLICIES[str(spec)]()
    path = Path(spec)
    if not path.is_file():
        raise WarpickError(f"policy {str(spec)!r} is neither a baseline ({', '.join(POLICIES)}) nor a planner file")
    if threads is not None:
        import torch

        torch.set_num_threads(int(threads))
    return PlannerPolicy(path, proposals=proposals, descent_check=descent_check, grip_check=grip_check,
                         checked_proposals=checked_proposals)


@dataclass
class PickRound:
    """One pick by a policy in each of some worlds, and the heaps settled again after it
    (:func:`pick_round`); per world, ``None`` where the world did not pick."""

    piles: list
    """The piles after the picks: what left the tray removed, the rest settled again."""
    results: list
    """Each world's :class:`~warpick.pick.TrialResult`."""
    depths: list
    """The depth image [H, W] each world's grasp was chosen on [m]."""
    ids: list
    """Its instance image [H, W] (part ``k`` is ``k``; the floor and tray are not parts)."""
    gone: np.ndarray
    """[W, N] bool: the parts each world lost (lifted, pushed out, or fallen out settling again)."""
    retried: np.ndarray
    """[W] bool: the worlds that settled a second time, every part awake."""
    thinking_s: float
    """Seconds the policy spent choosing, all worlds together."""
    scores: list
    """Each world's :attr:`View.score` of its grasp (None: the policy scores nothing)."""


def pick_round(policy: Policy, runner, renderer, piles: Sequence, worlds: Sequence[int], rngs: Sequence,
               failed: list[list[Grasp]], *, config) -> PickRound:
    """Each world in ``worlds`` picks once: ``policy`` chooses a grasp on its pile's depth (through
    ``renderer``, exact meshes), ``runner`` (a :class:`~warpick.pick.TrialRunner` that simulates
    every part) runs every world's trial at once, and the heaps settle again
    (:func:`~warpick.pick.settle_after_picks`, ``config`` a :class:`~warpick.piles.PileConfig`).
    ``rngs[w]`` is world ``w``'s generator; ``failed[w]``, the grasps that failed on its tray since
    its last success, is updated in place (emptied by a success). The closed loop and
    ``simulate --prepicks`` both pick this way."""
    from .camera import heights_from_depth
    from .grasps import descent_rule
    from .pick import settle_after_picks

    scene, camera = runner.scene, renderer.camera
    descent = descent_rule(runner.config)
    n = scene.world_count
    grasps, points = [None] * n, [np.zeros((1, 1, 3))] * n
    depths, ids, scores = [None] * n, [None] * n, [None] * n
    thinking_s = 0.0
    for w in worlds:
        depths[w], ids[w] = renderer.render(piles[w].poses, ids=True)
        points[w] = heights_from_depth(depths[w], camera)
        tick = time.perf_counter()
        view = View(depths[w], camera, points[w], piles[w], scene, rngs[w], failed[w], descent=descent)
        grasps[w], scores[w] = policy(view), view.score
        thinking_s += time.perf_counter() - tick
    results = runner.run(piles, grasps, points)  # None for the worlds that did not pick
    for w, r in enumerate(results):
        if r is not None:
            failed[w] = [] if r.success else failed[w] + [r.grasp]
    settled, gone, retried = settle_after_picks(scene, piles, results, config=config)
    return PickRound(settled, results, depths, ids, gone, retried, thinking_s, scores)
