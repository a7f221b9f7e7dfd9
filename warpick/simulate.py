"""Trial generation: piles -> depth -> pick trials -> MCAP, in worker processes.

Each worker owns one shard and one :class:`~warpick.scene.Scene` of ``worlds`` worlds
(:func:`warpick._shard.simulate_shard`: it settles ``worlds`` piles at once, renders each pile's
depth, then runs ``trials_per_pile`` trials on every pile, one per world, in lockstep; when a
pile's last trial ends, its depth, info and trials are logged together, one chunk:
:mod:`warpick.log`). This module holds the run around the workers: its config, its checks, the
processes and the report.

Stopping (:mod:`warpick._runs`): the first SIGTERM or SIGINT finishes the shards (the piles in
progress keep the trials they finished) and passes the signal on to every worker process; later
signals are ignored until the files are finished.

Pile ``i`` of a run always gets the seed ``SeedSequence([seed, i])`` and its trials their own
stream, so the same seed and config give the same trial records on the CPU.
"""

from __future__ import annotations

import signal
import time
import traceback
from collections import Counter
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Sequence

import numpy as np

from .camera import OrthoCamera, PinholeCamera
from .errors import WarpickError
from .log import PARTIAL_SUFFIX, partial_path
from .mesh import Part
from .pick import TrialConfig
from ._runs import progress_bar, run_lock, stop_on_signals, tick
from .gripper import Gripper
from .piles import PileConfig
from .scene import SolverConfig
from .sensor import DepthNoise
from .tray import Tray


DEFAULT_FILL = 1.0
"""Default fill level: the parts' summed mean shadow equals the floor area (a stacked bin, ``docs/piles.md``)."""


@dataclass(frozen=True)
class SimulateConfig:
    """Everything a generation run depends on (stored in every shard's metadata)."""

    piles: int = 10
    trials_per_pile: int = 16
    seed: int = 0
    worlds: int = 32
    """Worlds per model, stepped together (capped at a worker's pile count)."""
    workers: int = 1
    proxy: str = "boxes"
    max_boxes: int = 10
    counts: tuple[int, ...] | None = None
    """Parts of each type per pile; else ``part_count``; else ``fill``."""
    part_count: int | None = None
    """Parts per pile, spread evenly over the types (when ``counts`` is not given)."""
    fill: float | None = None
    """Fill level when neither ``counts`` nor ``part_count`` is given (:func:`~warpick.piles.count_for_fill`;
    default :data:`DEFAULT_FILL`, a stacked bin)."""
    image_px: int = 500
    """Width and height of the orthographic depth image covering the tray interior."""
    position_noise_m: float = 0.005
    random_share: float = 0.0
    policy: str | None = None
    """Where ``policy_share`` of each pile's trials are aimed (:func:`warpick.policies.policy_from_spec`):
    a baseline's name (``random``: the planner's candidate grid; ``graspability``; ``top_most``) or an
    exported planner's path, whose best candidates are tried in order, each one not a repeat of
    those before (:func:`~warpick.candidates.first_untried`): on-policy data, the false positives a
    planner acts on. ``None``: every trial is sampled as the paper's data collection does."""
    policy_share: float = 0.5
    """With ``policy``: the share of each pile's trials it picks (rounded); the rest are sampled."""
    policy_proposals: int = 0
    """With an exported planner as ``policy``: score the graspability index's best distinct candidates,
    this many, instead of the planner's grid (:class:`~warpick.policies.PlannerPolicy`); 0: the grid."""
    policy_descent_check: bool = False
    """With an exported planner as ``policy``: its candidates whose descent the depth image shows
    blocked are skipped (:class:`~warpick.policies.PlannerPolicy`'s ``descent_check``), so the
    trials are aimed where the checked planner acts (for the index, the baseline ``graspability+dc``)."""
    policy_grip_check: bool = False
    """With an exported planner as ``policy``: it prefers candidates whose predicted grip is narrow
    (:class:`~warpick.policies.PlannerPolicy`'s ``grip_check``; the index with both checks is the
    baseline ``graspability+dc+gw``)."""
    policy_checked_proposals: bool = False
    """With an exported planner, proposals and a check: its proposals are the index's best distinct
    candidates that pass the checks (:class:`~warpick.policies.PlannerPolicy`'s ``checked_proposals``)."""
    prepicks: int = 0
    """Before its trials, each pile is picked a seeded number of times, 0 to this many, by
    ``prepick_policy`` (every part simulated; what a pick lifts out leaves the tray, the heap settles
    again: :func:`~warpick.pick.settle_after_picks`), so the trials start from the states a bin is in
    while it is emptied, not only from fresh heaps; the pile's info records them (``prepicks``).
    0: fresh heaps only."""
    prepick_policy: str = "graspability"
    """What picks the piles before their trials (:func:`warpick.policies.policy_from_spec`), from
    the orthographic depth without sensor noise."""
    depth_noise: DepthNoise | None = None
    """Noise of the depth images: of the sensor's image with ``sensor``, else of the orthographic one."""
    sensor: PinholeCamera | None = None
    """A depth sensor in the bin frame (tray floor's centre at the origin): each pile is rendered through it,
    its image made noisy (``depth_noise``) and reprojected into the orthographic image
    (:func:`warpick.sensor.reproject`, holes filled), so the training images have its view, its
    occlusions and its holes. Its distortion is not simulated."""
    tray: Tray = Tray()
    gripper: Gripper = Gripper()
    solver: SolverConfig = SolverConfig()
    pile: PileConfig = PileConfig()
    trial: TrialConfig = TrialConfig()

    def for_parts(self, parts: Sequence[Part]) -> SimulateConfig:
        """This config with its part count fixed: ``counts``, ``part_count``, or from the fill level."""

        from .piles import count_for_fill

        if self.counts is not None or self.part_count is not None:
            return self
        fill = DEFAULT_FILL if self.fill is None else self.fill
        return replace(self, fill=fill, part_count=count_for_fill(parts, fill, tray=self.tray))

    def camera(self) -> OrthoCamera:
        size = max(self.tray.inner_x_m, self.tray.inner_y_m)
        return OrthoCamera(self.image_px, self.image_px, size / self.image_px, position_m=(0.0, 0.0, 0.5))

    def to_dict(self) -> dict:
        doc = asdict(self)
        for key in ("policy_descent_check", "policy_grip_check", "policy_checked_proposals"):
            if not doc[key]:
                del doc[key]  # only when on: the keys of runs made before it existed stay as they were
        return doc


@dataclass
class SimulateReport:
    """What a run produced, and where its time went [s]."""

    paths: list[Path]
    trials: int = 0
    successes: int = 0
    kinds: Counter = field(default_factory=Counter)
    unstable: Counter = field(default_factory=Counter)
    """Unstable trials by reason (:data:`~warpick.pick.UNSTABLE_REASONS`)."""
    source_trials: Counter = field(default_factory=Counter)
    """Trials by what aimed them (``grasp_source``: ``sampled`` or the policy's name)."""
    source_successes: Counter = field(default_factory=Counter)
    """Successes by what aimed them."""
    piles: int = 0
    discarded: dict = field(default_factory=dict)
    """Reason -> count of discarded piles."""
    pile_stats: list = field(default_factory=list)
    """:class:`~warpick.piles.PileStats` (as dicts) of every logged pile that settled."""
    timings_s: dict = field(default_factory=lambda: {"settle": 0.0, "prepick": 0.0, "render": 0.0, "stats": 0.0,
                                                     "pick": 0.0, "write": 0.0})
    wall_s: float = 0.0
    interrupted: bool = False

    def merge(self, other: SimulateReport) -> None:
        self.trials += other.trials
        self.successes += other.successes
        self.kinds.update(other.kinds)
        self.unstable.update(other.unstable)
        self.source_trials.update(other.source_trials)
        self.source_successes.update(other.source_successes)
        self.piles += other.piles
        self.pile_stats += other.pile_stats
        for reason, count in other.discarded.items():
            self.discarded[reason] = self.discarded.get(reason, 0) + count
        for key, value in other.timings_s.items():
            self.timings_s[key] += value
        self.interrupted |= other.interrupted


def shard_paths(out: str | Path, workers: int) -> list[Path]:
    """``out`` itself for one worker, else ``out`` with ``-w0``, ``-w1``... before the suffix."""
    out = Path(out)
    if workers == 1:
        return [out]
    return [out.with_name(f"{out.stem}-w{k}{out.suffix or '.mcap'}") for k in range(workers)]


def pile_seed(seed: int, pile_index: int, *, idle: bool = False) -> int:
    """The drop seed of pile ``pile_index`` of a run (``idle``: a filler world's, never logged)."""
    return int(np.random.SeedSequence([seed, pile_index, int(idle)]).generate_state(1)[0])


def simulate(
    parts: Sequence[Part], out: str | Path, config: SimulateConfig = SimulateConfig(), *, progress: bool = True,
    overwrite: bool = False, device=None,
) -> SimulateReport:
    """Generate ``config.piles`` piles with their trials into one MCAP shard per worker."""
    from ._shard import _policies, simulate_shard
    from .piles import check_fits
    from .scene import expand_counts

    if config.piles < 1 or config.trials_per_pile < 1 or config.worlds < 1 or config.workers < 1:
        raise WarpickError("piles, trials per pile, worlds and workers must all be >= 1")
    if config.seed < 0:
        raise WarpickError(f"seed must be >= 0, got {config.seed}")
    if not 0.0 <= config.random_share <= 1.0:
        raise WarpickError(f"random share must lie between 0 and 1 (a share of the trials), got {config.random_share}")
    if not 0.0 <= config.policy_share <= 1.0:
        raise WarpickError(f"policy share must lie between 0 and 1 (a share of the trials), got {config.policy_share}")
    if config.policy_proposals < 0:
        raise WarpickError(f"policy proposals must be >= 0 (0: the planner's grid), got {config.policy_proposals}")
    if config.prepicks < 0:
        raise WarpickError(f"prepicks must be >= 0 (0: fresh heaps only), got {config.prepicks}")
    if config.policy_descent_check and config.policy is None:
        raise WarpickError("the policy descent check is for a planner as policy; no policy is given")
    if config.policy_grip_check and config.policy is None:
        raise WarpickError("the policy grip check is for a planner as policy; no policy is given")
    if config.policy_checked_proposals and config.policy is None:
        raise WarpickError("the policy's checked proposals are for a planner as policy; no policy is given")
    from .policies import check_policy

    for policy in _policies(config):
        if policy is not None:  # a planner made for another gripper, camera or descent is refused before anything runs
            check_policy(policy, gripper=config.gripper, camera=config.camera(), trial=config.trial)
    if config.workers > config.piles:
        raise WarpickError(f"{config.workers} workers for {config.piles} piles: a worker would simulate nothing; "
                           f"use at most {config.piles} workers")
    _warn_ungraspable(parts, config.gripper)
    config = config.for_parts(parts)
    check_fits(parts, expand_counts(parts, config.counts, config.part_count or 1), proxy=config.proxy,
               max_boxes=config.max_boxes, tray=config.tray, config=config.pile, seed=pile_seed(config.seed, 0))
    paths = shard_paths(out, config.workers)
    piles = np.array_split(np.arange(config.piles), config.workers)
    with run_lock(Path(out)):
        old = run_shards(out)
        if old and not overwrite:
            if old[0].name.endswith(PARTIAL_SUFFIX):
                raise WarpickError(f"{old[0]}: left by a run that did not finish (stopped or killed; its whole piles "
                                   f"are readable: warpick inspect {old[0]}); move it away or pass --overwrite")
            raise WarpickError(f"{old[0]}: exists; choose another --out or pass --overwrite "
                               "(which removes every shard of the old run)")
        for path in old:
            path.unlink(missing_ok=True)
        start = time.perf_counter()
        report = SimulateReport(paths)
        bar = progress_bar(config.piles * config.trials_per_pile, progress)
        with stop_on_signals():
            if config.workers == 1:
                report.merge(simulate_shard(list(parts), paths[0], piles[0].tolist(), config, bar, device))
            else:
                report.merge(_run_workers(list(parts), paths, piles, config, bar, device))
        if bar is not None:
            bar.close()
    report.paths = [p if p.exists() else partial_path(p) for p in paths]  # a stopped run's shards stay partial
    report.wall_s = time.perf_counter() - start
    return report


def run_shards(out: str | Path) -> list[Path]:
    """Every shard on disk of a run written to ``out`` with any number of workers, complete or
    partial: ``out``, ``STEM-wK.SUFFIX`` and their ``.partial`` files."""
    import re

    out = Path(out)
    suffix = out.suffix or ".mcap"
    pattern = re.compile(re.escape(out.name) + "|" + re.escape(out.stem) + r"-w\d+" + re.escape(suffix))
    folder = out.parent
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.iterdir()
                  if pattern.fullmatch(p.name[: -len(PARTIAL_SUFFIX)] if p.name.endswith(PARTIAL_SUFFIX) else p.name))


def _warn_ungraspable(parts: Sequence[Part], gripper) -> None:
    """Warn about a part whose narrowest side is wider than the gripper opens: no trial can lift it."""
    import warnings

    from .errors import UngraspableWarning

    for part in parts:
        narrow = float(min(part.mesh.bounding_box_oriented.primitive.extents))
        if narrow >= gripper.max_opening_m:
            warnings.warn(f"{part.name}: its narrowest side ({narrow * 1000:.0f} mm) is wider than the gripper opens "
                          f"({gripper.max_opening_m * 1000:.0f} mm): every trial on it will fail (a gripper file with a "
                          "larger max_opening_m: --gripper)", UngraspableWarning, stacklevel=3)


def _run_workers(parts, paths, piles, config, bar, device=None) -> SimulateReport:
    """One process per shard; SIGTERM or SIGINT here is passed on to every worker, each of which
    finishes its file (the piles done so far) and stops."""
    import multiprocessing as mp
    import os

    ctx = mp.get_context("spawn")  # Warp and Newton hold threads and device state: never fork them
    queue = ctx.Queue()
    procs = [ctx.Process(target=_worker_entry, args=(parts, p, idx.tolist(), config, queue, device, k))
             for k, (p, idx) in enumerate(zip(paths, piles))]
    for proc in procs:
        proc.start()
    results: dict[int, tuple[str, object]] = {}
    try:
        try:
            _collect(procs, queue, bar, results)
        except KeyboardInterrupt:
            for proc in procs:
                if proc.is_alive():
                    os.kill(proc.pid, signal.SIGTERM)
            _collect(procs, queue, bar, results)  # further signals are ignored (stop_on_signals)
    finally:
        for proc in procs:
            proc.join()
    total = SimulateReport([])
    errors = [value for kind, value in results.values() if kind == "error"]
    for kind, value in results.values():
        if kind == "done":
            total.merge(value)
    if errors:
        raise errors[0]
    return total


def _collect(procs, queue, bar, results: dict) -> None:
    """Progress and results from the workers until each has answered or died."""
    import queue as queues

    dead_since: dict[int, float] = {}
    while len(results) < len(procs):
        try:
            kind, k, value = queue.get(timeout=0.2)
        except queues.Empty:
            now = time.monotonic()
            for k, proc in enumerate(procs):
                if k in results or proc.exitcode is None:
                    continue
                if now - dead_since.setdefault(k, now) > 2.0:  # its last words had time to arrive
                    results[k] = ("error", WarpickError(f"simulate worker {k} died (exit code {proc.exitcode}) "
                                                        "before it answered; its shard stays .partial"))
            continue
        if kind == "trial":
            tick(bar, value)
        else:
            results[k] = (kind, value)


def _worker_entry(parts, path, pile_indices, config, queue, device=None, k: int = 0) -> None:
    """A worker process: its shard's report (or error) goes back through ``queue`` as ``(kind, k, value)``."""
    from ._shard import simulate_shard

    try:
        with stop_on_signals():
            report = simulate_shard(parts, path, pile_indices, config, _QueueSink(queue), device)
        queue.put(("done", k, report))
    except KeyboardInterrupt:  # stopped before the shard was opened
        queue.put(("done", k, SimulateReport([Path(path)], interrupted=True)))
    except BaseException as exc:  # noqa: BLE001 - every failure is reported to the parent
        if not isinstance(exc, WarpickError):  # a bug: its traceback travels with it (the parent's has only its own)
            exc.add_note(f"in simulate worker {k}:\n{traceback.format_exc()}")
        try:
            queue.put(("error", k, exc))
        except Exception:  # an exception that does not pickle
            queue.put(("error", k, RuntimeError(f"simulate worker {k}: {type(exc).__name__}: {exc}\n{traceback.format_exc()}")))


class _QueueSink:
    """Progress of a worker process: each finished trial's success, to the parent."""

    def __init__(self, queue):
        self.queue = queue

    def put(self, success: bool) -> None:
        self.queue.put(("trial", -1, success))
