"""Closed-loop picking, beyond the paper: policies empty simulated trays, one pick at a time.

Each policy (:mod:`warpick.policies`) faces the same seeded piles, simulated with the parts'
collision geometry of your choice (by default the high-fidelity ``reference`` decomposition, not
the boxes the CNN was trained with). An attempt renders the top-down depth of the exact meshes,
asks the policy for a grasp, runs the pick trial (:class:`~warpick.pick.TrialRunner`), takes the
lifted parts out and lets the rest settle again. A tray's run ends when it is empty, after
``max_failures_in_row`` failed attempts in a row, or when its attempt budget is spent.

Metrics per policy (:mod:`warpick.metrics`), each share with its 95 % Wilson interval: successes per attempt,
first-attempt success (share of trays whose first pick succeeds), clearance (share of parts
picked one at a time); attempts, failures by kind, how the trays' runs ended, the policy's
decision time per attempt and the wall time. A tray's attempts share its pile, so successes per
attempt and clearance also get an interval that resamples whole trays (``ci95_trays``), and
every two policies are compared paired by tray (:func:`compare_policies`).
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from .errors import WarpickError
from .gripper import Gripper
from .mesh import Part
from .metrics import paired_comparisons, tray_metrics
from .grasps import Grasp
from .pick import TrialConfig
from .piles import PileConfig, PileStatistics, describe_statistics, settle, summarize
from .policies import Policy, check_policy, pick_round, policy_identity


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
    trays_per_run: int = 4
    """Trays simulated together, one world each: one policy on one run is a task for a worker
    (:func:`closed_loop`). Tray ``i``'s seed is the same in any run."""
    trial: TrialConfig = field(default_factory=lambda: TrialConfig(near_margin_m=None))
    """Every part is simulated in every pick: the pile a pick leaves is the next pick's. Near-only
    trials (``TrialConfig.near_margin_m``) keep the labels but not that pile: the parts a pick moves
    pass through the parts it parked (by up to 15 mm in two default bins examined), and the heap then
    cannot settle again without penetration (16 of 60 benchmark tray runs ended so)."""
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
    type_counts: list[int] = field(default_factory=list)
    """Parts of each part type in the tray at the start (in the order of the run's parts; empty in
    results stored before it was kept)."""
    picked_types: list[int] = field(default_factory=list)
    """The part type of each part picked, in order."""
    unstable_reasons: list[str] = field(default_factory=list)
    """Why each ``unstable`` attempt was (:data:`~warpick.pick.UNSTABLE_REASONS`), in order."""
    aimed_types: list[int] = field(default_factory=list)
    """Per attempt, in order: the type of the part seen at the grasp point in the depth image the
    policy was given (-1: none, the floor or the tray; empty in results stored before it was kept)."""
    grasps: list[list[float]] = field(default_factory=list)
    """Per attempt, in order: the grasp tried, x [m], y [m], yaw [rad] and the fingers' opening [m]
    (empty in results stored before it was kept)."""
    scores: list[float | None] = field(default_factory=list)
    """Per attempt, in order: the policy's own value for its grasp (:attr:`~warpick.policies.View.score`:
    a planner's p(success), the index's graspability; None for a policy that scores nothing; empty
    in results stored before it was kept)."""
    pile_stats: dict | None = None
    """The tray's pile before its first pick (:class:`~warpick.piles.PileStats` as a dict: parts
    resting on others, floor covered, height [m], ...), the workload its figures were measured on;
    None when the pile failed to settle, or in results stored before it was kept."""


@dataclass
class ClosedLoopReport:
    """Metrics per policy (``metrics``, JSON-ready) and each tray's depth before its first pick."""

    metrics: dict
    first_depths: list[np.ndarray | None]
    """Per tray (None: the pile failed to settle)."""
    camera: object


def closed_loop(parts: Sequence[Part], policies: Sequence[Policy], config: ClosedLoopConfig = ClosedLoopConfig(), *,
                workers: int = 1, store: str | Path | None = None, progress: bool = True,
                device=None) -> ClosedLoopReport:
    """Run every policy on the same ``config.piles`` seeded trays.

    The trays are simulated in runs of ``config.trays_per_run`` (one world each); one policy on one
    run is a task. A run's trays settle once and every policy starts from that. ``workers``
    processes (one per core) share the runs; the results do not depend on how many. ``store``: a
    folder that keeps each finished task (:class:`TaskStore`); a later call with the same parts,
    settings and policy reuses it, so a run that was stopped or killed resumes from what it
    finished, a policy added later faces the same trays without the others being run again, and
    more trays (``config.piles``) add to the ones already run.
    """
    from .camera import OrthoCamera
    from ._runs import progress_bar

    if config.piles < 1 or config.part_count < 1 or config.budget < 1 or config.trays_per_run < 1:
        raise WarpickError("piles, part count, attempts and trays per run must all be >= 1")
    if config.max_failures_in_row is not None and config.max_failures_in_row < 1:
        raise WarpickError(f"failures in a row must be >= 1 (or None), got {config.max_failures_in_row}")
    if workers < 1:
        raise WarpickError(f"workers must be >= 1, got {workers}")
    for policy in policies:
        if not isinstance(policy, Policy):
            raise WarpickError(f"{policy!r} is not a policy: it needs a name, check(gripper=, camera=, trial=) and "
                               "__call__(view) (warpick.policies.Policy)")
    if len({p.name for p in policies}) != len(policies):
        raise WarpickError(f"policy names must differ: {[p.name for p in policies]}")
    camera = OrthoCamera()
    for policy in policies:
        check_policy(policy, gripper=config.gripper, camera=camera, trial=config.trial)
    task_store = TaskStore(store, parts, config) if store is not None else None
    runs = [list(range(i, min(i + config.trays_per_run, config.piles)))
            for i in range(0, config.piles, config.trays_per_run)]
    tasks = [(k, trays) for k in range(len(policies)) for trays in runs]
    done: dict[int, _TaskResult] = {}
    if task_store is not None:
        for i, (k, trays) in enumerate(tasks):
            found = task_store.load(policies[k], trays)
            if found is not None:
                done[i] = found
    bar = progress_bar(len(policies) * config.piles * config.budget, progress, desc="closed loop", unit="pick")
    if bar is not None and done:
        bar.update(sum(len(tasks[i][1]) * config.budget for i in done))
    todo = [i for i in range(len(tasks)) if i not in done]
    tick = bar.update if bar is not None else (lambda n: None)
    jobs = [(trays, [i for i in todo if tasks[i][1] == trays]) for trays in runs]
    jobs = [job for job in jobs if job[1]]
    try:
        if workers == 1 or len(jobs) <= 1:
            scenes: dict[int, tuple] = {}

            def finished(i: int, result: _TaskResult) -> None:
                done[i] = result
                if task_store is not None:
                    task_store.save(policies[tasks[i][0]], tasks[i][1], result)

            for trays, indices in jobs:
                _run_job(parts, policies, config, tasks, trays, indices, scenes, camera, device, tick, finished)
        else:
            done.update(_run_job_workers(parts, policies, config, tasks, jobs, min(workers, len(jobs)), store,
                                         camera, device, tick))
    finally:
        if bar is not None:
            bar.close()
    report = {"config": config.to_dict(), "parts": [p.name for p in parts], "policies": {}}
    first_depths: list[np.ndarray | None] = [None] * config.piles
    for k, policy in enumerate(policies):
        results = [done[i] for i, (j, _) in enumerate(tasks) if j == k]
        trays = [run for r in results for run in r.trays]
        asked = sum(r.asked for r in results)
        for r, indices in zip(results, runs):
            for t, depth in zip(indices, r.first_depths):
                if first_depths[t] is None:
                    first_depths[t] = depth
        report["policies"][policy.name] = {
            **tray_metrics(trays, [p.name for p in parts]),
            "decision_s_per_attempt": round(sum(r.thinking_s for r in results) / max(asked, 1), 4),
            "wall_s": round(sum(r.wall_s for r in results), 2), "trays": [asdict(r) for r in trays]}
    report["piles"] = tray_pile_statistics([done[i].trays for i in sorted(done)], config.piles)
    report["paired"] = paired_comparisons(report)
    return ClosedLoopReport(report, first_depths, camera)


def tray_pile_statistics(runs: Sequence[Sequence[TrayRun]], trays: int) -> dict:
    """:func:`~warpick.piles.summarize` of the trays' piles before their first pick (the workload)
    from any policy's runs that kept them (each tray once: every policy starts from the same pile),
    with ``trays`` (how many trays were run) and ``trays_with_statistics``."""
    seen: dict[int, dict] = {}
    for group in runs:
        for run in group:
            if run.pile_stats is not None:
                seen.setdefault(run.pile_seed, run.pile_stats)
    return {**summarize(list(seen.values())), "trays": trays, "trays_with_statistics": len(seen)}


def describe_tray_piles(summary: dict) -> str:
    """:func:`~warpick.piles.describe_statistics` of a closed loop's trays before their first pick
    (:func:`tray_pile_statistics`), saying how many of the trays it covers when some kept none."""
    if not summary["trays_with_statistics"]:
        return (f"trays' piles: no statistics (none of the {summary['trays']} trays kept them: stored before "
                "they were kept, or none settled)")
    line = "trays' " + describe_statistics(summary)
    if summary["trays_with_statistics"] < summary["trays"]:
        line += f" ({summary['trays_with_statistics']} of {summary['trays']} trays)"
    return line


@dataclass
class _TaskResult:
    """One policy on one run of trays."""

    trays: list[TrayRun]
    first_depths: list[np.ndarray | None]
    """Each tray's depth before its first pick (None: the pile failed to settle)."""
    thinking_s: float
    """The policy's decision time, all attempts together [s]."""
    asked: int
    wall_s: float
    """The task's wall time on one core [s], its trays' first settle included (shared with the
    other policies that ran on them, but counted in each: each policy's time as if alone)."""


def _run_job(parts, policies, config: ClosedLoopConfig, tasks, trays: list[int], indices: list[int], scenes: dict,
             camera, device, tick, finished) -> None:
    """The tasks ``indices`` (the policies still to run on the trays ``trays``, tray indices of the
    config's seeds): the trays settle once, simulated together, and each policy starts from a copy
    of that; ``finished(task, result)`` is called as each ends. ``scenes`` caches a scene per world
    count between jobs."""
    import copy

    from .pick import TrialRunner
    from .scene import Scene
    from .simulate import pile_seed

    n = len(trays)
    if n not in scenes:
        scene = Scene(parts, counts=config.counts, part_count=config.part_count, worlds=n, proxy=config.proxy,
                      max_boxes=config.max_boxes, gripper=config.gripper, device=device)
        scenes[n] = (scene, TrialRunner(scene, config.trial), scene.depth_renderer(camera),
                     PileStatistics(scene, config=config.pile))
    scene, runner, renderer, statistics = scenes[n]
    start = time.perf_counter()
    settled = settle(scene, [pile_seed(config.seed, t) for t in trays], config=config.pile)
    settle_s = time.perf_counter() - start
    stats = [statistics(p.poses, p.present, p.resting_on).to_dict() if p.ok else None for p in settled]
    for i in indices:
        start = time.perf_counter()
        result = _run_task(policies[tasks[i][0]], trays, config, copy.deepcopy(settled), (scene, runner, renderer),
                           camera, tick)
        for run, pile_stats in zip(result.trays, stats):
            run.pile_stats = pile_stats
        result.wall_s = settle_s + time.perf_counter() - start  # as if alone: the shared settle counted in each
        finished(i, result)


def _run_task(policy, trays: list[int], config: ClosedLoopConfig, piles, simulation, camera, tick) -> _TaskResult:
    """One policy on the settled ``piles`` of the trays ``trays``."""
    scene, runner, renderer = simulation
    runs, depths, thinking_s, asked = _run_policy(policy, scene, runner, camera, renderer, trays, piles, config, tick)
    return _TaskResult(runs, depths, thinking_s, asked, 0.0)


def _run_policy(policy, scene, runner, camera, renderer, trays, piles, config: ClosedLoopConfig, tick):
    n = scene.world_count
    seeds = [p.seed for p in piles]
    first_depths: list[np.ndarray | None] = [None] * n
    types = np.asarray(scene.part_types)
    runs = [TrayRun(int(s), int(p.present.sum()), type_counts=np.bincount(types[p.present], minlength=len(scene.parts))
                    .tolist()) for s, p in zip(seeds, piles)]
    rngs = [np.random.default_rng([config.seed, 99, t]) for t in trays]  # a tray's own: the same in any run
    failed: list[list[Grasp]] = [[] for _ in range(n)]
    thinking_s, asked = 0.0, 0
    for w, p in enumerate(piles):
        if not p.ok:
            runs[w].ended = p.reason
    for _ in range(config.budget):
        active = [w for w in range(n) if not runs[w].ended]
        if not active:
            break
        # One pick per tray; what the pick left at rest sleeps: the heap settles again where it was disturbed.
        picks = pick_round(policy, runner, renderer, piles, active, rngs, failed, config=config.pile)
        piles, gone, retried = picks.piles, picks.gone, picks.retried
        thinking_s += picks.thinking_s
        asked += len(active)
        for w in active:
            r, run = picks.results[w], runs[w]
            if first_depths[w] is None:
                first_depths[w] = picks.depths[w]
            k = part_at(picks.ids[w], camera, r.grasp, len(types))
            run.aimed_types.append(int(types[k]) if k >= 0 else -1)
            run.grasps.append([float(r.grasp.x_m), float(r.grasp.y_m), float(r.grasp.yaw_rad), float(r.opening_m)])
            run.scores.append(picks.scores[w])
            run.kinds.append(r.kind)
            if r.unstable_reason:
                run.unstable_reasons.append(r.unstable_reason)
            run.picked += int(r.success)
            if r.success:
                run.picked_types.append(int(types[np.flatnonzero(r.lifted)[0]]))
            run.removed += int(gone[w].sum())
            run.settle_retries += int(retried[w])
            streak = config.max_failures_in_row
            if not piles[w].present.any():  # what left the tray, lifted or fallen out, is not present
                run.ended = "empty"
            elif streak is not None and len(run.kinds) >= streak and "success" not in run.kinds[-streak:]:
                run.ended = "failures"
            elif len(run.kinds) >= config.budget:
                run.ended = "budget"
            elif not piles[w].ok:
                run.ended = f"pile failed: {piles[w].reason}"
            tick(1)
    for run in runs:
        run.ended = run.ended or "budget"
    tick(n * config.budget - sum(len(r.kinds) for r in runs))  # trays that ended early skip the rest of their budget
    return runs, first_depths, thinking_s, asked


# --- tasks in worker processes, and the store that keeps them -----------------------------------


def _run_job_workers(parts, policies, config, tasks, jobs, workers, store, camera, device, tick) -> dict:
    """The jobs (runs of trays, each with the tasks still to run on it) shared by ``workers``
    spawned processes; each worker saves what it finishes to the store itself, so a parent that is
    stopped or killed loses no finished task."""
    import multiprocessing as mp
    import queue as queues

    ctx = mp.get_context("spawn")  # Warp and Newton hold threads and device state: never fork them
    queue, answers = ctx.Queue(), ctx.Queue()
    for job in jobs:
        queue.put(job)
    for _ in range(workers):
        queue.put(None)
    procs = [ctx.Process(target=_job_worker, args=(parts, policies, config, tasks, str(store) if store else None,
                                                    camera, device, queue, answers), daemon=True)
             for _ in range(workers)]
    for proc in procs:
        proc.start()
    expected = sum(len(indices) for _, indices in jobs)
    done: dict[int, _TaskResult] = {}
    try:
        while len(done) < expected:
            try:
                kind, i, value = answers.get(timeout=0.5)
            except queues.Empty:
                if all(proc.exitcode is not None for proc in procs):
                    codes = sorted({proc.exitcode for proc in procs})
                    kept = "; finished tasks are kept in the store, a rerun resumes" if store else ""
                    raise WarpickError(f"closed loop: the workers stopped (exit codes {codes}) with "
                                       f"{expected - len(done)} tasks unfinished{kept}") from None
                continue
            if kind == "pick":
                tick(value)
            elif kind == "error":
                raise value
            else:
                done[i] = value
    finally:
        for proc in procs:
            if proc.is_alive() and len(done) < expected:
                proc.terminate()
        for proc in procs:
            proc.join()
    return done


def _job_worker(parts, policies, config, tasks, store, camera, device, queue, answers) -> None:
    """A worker process: takes jobs from ``queue`` until ``None``, answers ``(kind, task, value)``."""
    try:
        import torch

        torch.set_num_threads(1)  # one core per worker (the planner's and the graspability index's convolutions)
        task_store = TaskStore(store, parts, config) if store is not None else None
        scenes: dict[int, tuple] = {}

        def finished(i: int, result: _TaskResult) -> None:
            if task_store is not None:
                task_store.save(policies[tasks[i][0]], tasks[i][1], result)
            answers.put(("task", i, result))

        while (job := queue.get()) is not None:
            trays, indices = job
            _run_job(parts, policies, config, tasks, trays, indices, scenes, camera, device,
                     lambda n: answers.put(("pick", -1, n)), finished)
    except BaseException as exc:  # noqa: BLE001 - every failure is reported to the parent
        try:
            answers.put(("error", -1, exc))
        except Exception:  # an exception that does not pickle
            answers.put(("error", -1, WarpickError(f"closed-loop worker: {type(exc).__name__}: {exc}")))


def source_digest() -> str:
    """SHA-256 of warpick's Python sources and Warp kernels, as code (:func:`code_digest`): a result
    kept by one build of the code is not served to another, and a change of docstrings, comments
    or layout alone keeps what a long run has stored."""
    import warpick
    import warpick.kernels

    h = hashlib.sha256()
    for package in (warpick, warpick.kernels):
        for root in map(Path, package.__path__):
            for path in sorted(root.rglob("*.py")):
                h.update(f"{package.__name__}/{path.relative_to(root).as_posix()}".encode())
                h.update(code_digest(path.read_text(encoding="utf-8")).encode())
    return h.hexdigest()


def code_digest(source: str) -> str:
    """SHA-256 of a Python module's syntax tree without its docstrings and other bare string
    statements (comments and layout are not in the tree): what the code does, not its prose."""
    import ast

    tree = ast.parse(source)
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if isinstance(body, list):
            kept = [b for b in body if not (isinstance(b, ast.Expr) and isinstance(b.value, ast.Constant)
                                           and isinstance(b.value.value, str))]
            node.body = kept or [ast.Pass()]
    return hashlib.sha256(ast.dump(tree).encode()).hexdigest()


class TaskStore:
    """Finished closed-loop tasks in a folder, one ``.json`` (tray runs, times) and one ``.npz``
    (first depths) per task, each named by a key of everything its result depends on: warpick's
    version and code (:func:`source_digest`), the simulator's and its libraries' versions
    (:func:`~warpick._runs.run_versions`: another Newton or Warp release settles the same trays
    differently), the parts (names and mesh checksums), the config
    but for its tray count (a tray's seed and run do not depend on it), the policy (its name,
    type and settings; a planner by its metadata) and the task's trays. A file that is unreadable
    or whose key differs is not used: the task runs again (unreadable: with a warning) and
    replaces it. A policy whose code changes under the same name and settings is not noticed:
    give it another name, or another folder.
    """

    FORMAT = "warpick.closed_loop_task"

    def __init__(self, folder: str | Path, parts: Sequence[Part], config: ClosedLoopConfig):
        from . import __version__
        from ._runs import run_versions

        self.folder = Path(folder)
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise WarpickError(f"{self.folder}: cannot make the store folder ({exc.strerror or exc})") from None
        settings = {k: v for k, v in config.to_dict().items() if k != "piles"}
        self._base = {"format": self.FORMAT, "warpick": [__version__, source_digest()], "versions": run_versions(),
                      "config": settings, "parts": [[p.name, p.sha256] for p in parts]}

    def key(self, policy: Policy, trays: Sequence[int]) -> str:
        doc = {**self._base, "policy": policy_identity(policy), "trays": list(map(int, trays))}
        return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()

    def paths(self, policy: Policy, trays: Sequence[int]) -> tuple[Path, Path]:
        name = "".join(c if c.isalnum() or c in "-_" else "_" for c in policy.name)
        stem = f"{name}-trays{trays[0]}-{trays[-1]}-{self.key(policy, trays)[:12]}"
        return self.folder / f"{stem}.json", self.folder / f"{stem}.npz"

    def load(self, policy: Policy, trays: Sequence[int]) -> _TaskResult | None:
        """The stored result of this task, or None (not stored, or unusable: warned)."""
        import warnings

        doc_path, depth_path = self.paths(policy, trays)
        if not doc_path.exists():
            return None
        try:
            doc = json.loads(doc_path.read_text())
            if doc.get("format") != self.FORMAT or doc.get("key") != self.key(policy, trays):
                raise ValueError("written for another task")
            runs = [TrayRun(**r) for r in doc["trays"]]
            with np.load(depth_path, allow_pickle=False) as z:
                depths, settled = z["first_depths"], z["settled"]
            if len(runs) != len(trays) or len(settled) != len(trays):
                raise ValueError("holds another number of trays")
            first = [d if ok else None for d, ok in zip(depths, settled)]
            return _TaskResult(runs, first, float(doc["thinking_s"]), int(doc["asked"]), float(doc["wall_s"]))
        except Exception as exc:  # noqa: BLE001 - whatever a damaged file raises (a bad zip, a cut JSON), it runs again
            warnings.warn(f"{doc_path}: not reused ({type(exc).__name__}: {exc}); the task runs again", stacklevel=2)
            return None

    def save(self, policy: Policy, trays: Sequence[int], result: _TaskResult) -> None:
        """Write one finished task: the depths first, then the document that marks it finished
        (each written to a temporary file and renamed, so a killed writer leaves nothing half-written)."""
        doc_path, depth_path = self.paths(policy, trays)
        shape = next((d.shape for d in result.first_depths if d is not None), (0, 0))
        depths = np.stack([d if d is not None else np.zeros(shape, np.float32) for d in result.first_depths])
        settled = np.array([d is not None for d in result.first_depths])
        doc = {"format": self.FORMAT, "key": self.key(policy, trays), "policy": policy.name, "trays_index": list(trays),
               "trays": [asdict(r) for r in result.trays], "thinking_s": result.thinking_s, "asked": result.asked,
               "wall_s": result.wall_s}
        try:
            tmp = depth_path.with_name(depth_path.name + f".{os.getpid()}.tmp")
            with open(tmp, "wb") as f:
                np.savez_compressed(f, first_depths=depths.astype(np.float32), settled=settled)
            os.replace(tmp, depth_path)
            tmp = doc_path.with_name(doc_path.name + f".{os.getpid()}.tmp")
            tmp.write_text(json.dumps(doc, indent=1) + "\n")
            os.replace(tmp, doc_path)
        except OSError as exc:
            raise WarpickError(f"{doc_path}: cannot write a finished task ({exc.strerror or exc})") from None


def stored_tray_runs(folder: str | Path, policy_name: str) -> dict[int, TrayRun]:
    """Every tray run a store (a :class:`TaskStore` folder) holds for the policy named ``policy_name``,
    by tray index, whatever code and settings made it: for pairing runs made under other settings
    (another descent depth, another build), whose store keys differ. A file that cannot be read is
    skipped with a warning; a tray stored twice for the name (two builds in one folder) is refused,
    naming both files, since which one to pair is not for this function to guess; a name with no
    tray stored is refused, naming the policies the folder holds."""
    import warnings

    folder = Path(folder)
    if not folder.is_dir():
        raise WarpickError(f"{folder}: no such closed-loop store folder")
    runs: dict[int, TrayRun] = {}
    where: dict[int, Path] = {}
    names = set()
    for path in sorted(folder.glob("*.json")):
        try:
            doc = json.loads(path.read_text())
            if doc.get("format") != TaskStore.FORMAT:
                continue
            names.add(str(doc.get("policy")))
            if doc.get("policy") != policy_name:
                continue
            found = [(int(i), TrayRun(**r)) for i, r in zip(doc["trays_index"], doc["trays"], strict=True)]
        except Exception as exc:  # noqa: BLE001 - whatever a damaged file raises, it is left out
            warnings.warn(f"{path}: not read ({type(exc).__name__}: {exc})", stacklevel=2)
            continue
        for i, run in found:
            if i in runs:
                raise WarpickError(f"{folder}: tray {i} of policy {policy_name!r} is stored twice ({where[i].name} and "
                                   f"{path.name}); give a folder holding one run of it")
            runs[i], where[i] = run, path
    if not runs:
        held = ", ".join(sorted(names)) or "none"
        raise WarpickError(f"{folder}: no tray of policy {policy_name!r} is stored there (policies stored: {held})")
    return dict(sorted(runs.items()))


def part_at(ids: np.ndarray, camera, grasp: Grasp, part_count: int) -> int:
    """The part seen at the grasp point (x, y) in an instance image (``DepthRenderer.render(...,
    ids=True)``, instance ``k`` = part ``k``), or -1 where the pixel shows the floor or the tray."""
    u, v = np.rint(camera.world_to_pixel(np.array([grasp.x_m, grasp.y_m, 0.0]))).astype(int)
    if not (0 <= v < ids.shape[0] and 0 <= u < ids.shape[1]):
        return -1
    k = int(ids[v, u])
    return k if 0 <= k < part_count else -1
