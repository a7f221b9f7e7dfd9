"""Closed-loop picking, beyond the paper: policies empty simulated trays, one pick at a time.

Each policy (:mod:`warpick.policies`) faces the same seeded piles, simulated with the parts'
collision geometry of your choice (by default the high-fidelity ``reference`` decomposition, not
the boxes the CNN was trained with). An attempt renders the top-down depth of the exact meshes,
asks the policy for a grasp, runs the pick trial (:class:`~warpick.pick.TrialRunner`), takes the
lifted parts out and lets the rest settle again. A tray's run ends when it is empty, after
``max_failures_in_row`` failed attempts in a row, or when its attempt budget is spent.

Metrics per policy, each share with its 95 % Wilson interval: successes per attempt,
first-attempt success (share of trays whose first pick succeeds), clearance (share of parts
picked one at a time); attempts, failures by kind, how the trays' runs ended, the policy's
decision time per attempt and the wall time.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from typing import Sequence

import numpy as np

from .camera import heights_from_depth
from .errors import WarpickError
from .gripper import Gripper
from .mesh import Part
from .pick import Grasp, TrialConfig
from .piles import PileConfig, settle
from .policies import Policy, View


@dataclass(frozen=True)
class ClosedLoopConfig:
    """Closed-loop runs: ``piles`` trays of ``part_count`` parts, at most ``max_attempts`` picks each."""

    piles: int = 4
    part_count: int = 8
    max_attempts: int | None = None
    """Pick budget per tray (default: twice the part count)."""
    max_failures_in_row: int | None = 3
    """A tray's run ends after this many failed attempts in a row (``None``: only the budget)."""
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
    """Why the run stopped: ``empty``, ``failures`` (``max_failures_in_row`` in a row), ``budget``
    or the pile's failure."""
    settle_retries: int = 0
    """Settles after a pick that failed with the resting parts asleep and were run again awake."""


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
    if config.max_failures_in_row is not None and config.max_failures_in_row < 1:
        raise WarpickError(f"failures in a row must be >= 1 (or None), got {config.max_failures_in_row}")
    for policy in policies:
        if not isinstance(policy, Policy):
            raise WarpickError(f"{policy!r} is not a policy: it needs a name, check(gripper=, camera=) and "
                               "__call__(view) (warpick.policies.Policy)")
    camera = OrthoCamera()
    for policy in policies:
        policy.check(gripper=config.gripper, camera=camera)
    scene = Scene(parts, counts=config.counts, part_count=config.part_count, worlds=config.piles, proxy=config.proxy,
                  max_boxes=config.max_boxes, gripper=config.gripper, device=device)
    runner = TrialRunner(scene, config.trial)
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
        report["policies"][policy.name] = {**_metrics(runs), "decision_s_per_attempt": policy_s,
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
        resting = np.ones(present.shape, dtype=bool)  # trays whose runs ended only wait
        for w in active:
            r, run = results[w], runs[w]
            run.kinds.append(r.kind)
            run.picked += int(r.success)
            failed[w] = [] if r.success else failed[w] + [r.grasp]
            poses[w] = r.final_poses
            resting[w] = r.asleep
            spilled = present[w] & ~scene.tray.inside_xy(r.final_poses[:, :3], margin_m=0.005) & ~r.lifted
            gone = present[w] & (r.lifted | spilled)
            run.removed += int(gone.sum())
            present[w] &= ~gone
            streak = config.max_failures_in_row
            if not present[w].any():
                run.ended = "empty"
            elif streak is not None and len(run.kinds) >= streak and "success" not in run.kinds[-streak:]:
                run.ended = "failures"
            elif len(run.kinds) >= config.budget:
                run.ended = "budget"
            if bar is not None:
                bar.update(1)
        # What the pick left at rest sleeps: the heap settles again where the pick disturbed it.
        piles = settle(scene, seeds, config=config.pile, poses=poses, parked=~present, asleep=resting & present)
        retry = [w for w in active if not piles[w].ok and (resting[w] & present[w]).any()]
        if retry:
            # A sleeping part is immovable: a woken part pressed against sleepers can stay pressed in
            # (penetration past the pile's limit). Those trays settle again from the same poses with
            # every part awake; the others keep their first settle.
            asleep = resting & present
            asleep[retry] = False
            again = settle(scene, seeds, config=config.pile, poses=poses, parked=~present, asleep=asleep)
            for w in retry:
                piles[w] = again[w]
                runs[w].settle_retries += 1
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


def headline_intervals(metrics: dict) -> dict[str, dict[str, tuple[float, float]]]:
    """Policy -> the 95 % Wilson interval of each :data:`HEADLINE` metric."""
    return {name: {k: tuple(m["intervals"][k]["ci95"]) for k in HEADLINE} for name, m in metrics["policies"].items()}


def wilson_interval(successes: int, trials: int, *, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval of a binomial share (95 % for ``z`` = 1.96); (0, 1) with no trials."""
    if trials <= 0:
        return 0.0, 1.0
    p = successes / trials
    centre = (p + z * z / (2 * trials)) / (1 + z * z / trials)
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / (1 + z * z / trials)
    return max(0.0, centre - half), min(1.0, centre + half)


def _share(successes: int, trials: int) -> dict:
    lo, hi = wilson_interval(successes, trials)
    return {"value": round(successes / trials, 3) if trials else 0.0, "ci95": [round(lo, 3), round(hi, 3)],
            "n": int(trials)}


def _metrics(runs: Sequence[TrayRun]) -> dict:
    attempts = sum(len(r.kinds) for r in runs)
    successes = sum(r.picked for r in runs)
    first = [r.kinds[0] == "success" for r in runs if r.kinds]
    parts = sum(r.parts for r in runs)
    kinds: dict[str, int] = {}
    for r in runs:
        for k in r.kinds:
            kinds[k] = kinds.get(k, 0) + 1
    ended: dict[str, int] = {}
    for r in runs:
        key = r.ended if r.ended in ("empty", "failures", "budget") else "pile failed"
        ended[key] = ended.get(key, 0) + 1
    return {
        "trays": len(runs),
        "attempts": attempts,
        "successes": successes,
        "first_attempt_success": round(float(np.mean(first)), 3) if first else 0.0,
        "successes_per_attempt": round(successes / attempts, 3) if attempts else 0.0,
        "clearance": round(successes / parts, 3) if parts else 0.0,
        "intervals": {"successes_per_attempt": _share(successes, attempts),
                      "first_attempt_success": _share(int(sum(first)), len(first)),
                      "clearance": _share(successes, parts)},
        "emptied_trays": sum(r.ended == "empty" for r in runs),
        "settle_retries": sum(r.settle_retries for r in runs),
        "ended": dict(sorted(ended.items())),
        "outcomes": dict(sorted(kinds.items())),
        "failures": {k: v for k, v in sorted(kinds.items()) if k != "success"},
    }
