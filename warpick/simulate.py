"""Trial generation: piles -> depth -> pick trials -> MCAP, in worker processes.

Each worker owns one shard and one :class:`~warpick.scene.Scene` of ``worlds`` worlds: it settles
``worlds`` piles at once, renders and logs each pile's depth, then runs ``trials_per_pile``
trials on every pile (one per world, in lockstep), logging each trial as it finishes.

Pile ``i`` of a run always gets the seed ``SeedSequence([seed, i])`` and its trials their own
stream, so the same seed and config give the same trial records on the CPU.
"""

from __future__ import annotations

import signal
import time
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from .camera import DepthNoise, OrthoCamera
from .errors import WarpickError
from .mesh import Part
from .pick import TrialConfig, TrialResult
from .gripper import Gripper
from .piles import PileConfig
from .scene import SolverConfig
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
    depth_noise: DepthNoise | None = None
    tray: Tray = Tray()
    gripper: Gripper = Gripper()
    solver: SolverConfig = SolverConfig()
    pile: PileConfig = PileConfig()
    trial: TrialConfig = TrialConfig()

    def for_parts(self, parts: Sequence[Part]) -> SimulateConfig:
        """This config with its part count fixed: ``counts``, ``part_count``, or from the fill level."""
        from dataclasses import replace

        from .piles import count_for_fill

        if self.counts is not None or self.part_count is not None:
            return self
        fill = DEFAULT_FILL if self.fill is None else self.fill
        return replace(self, fill=fill, part_count=count_for_fill(parts, fill, tray=self.tray))

    def camera(self) -> OrthoCamera:
        size = max(self.tray.inner_x_m, self.tray.inner_y_m)
        return OrthoCamera(self.image_px, self.image_px, size / self.image_px, position_m=(0.0, 0.0, 0.5))

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class SimulateReport:
    """What a run produced, and where its time went [s]."""

    paths: list[Path]
    trials: int = 0
    successes: int = 0
    kinds: Counter = field(default_factory=Counter)
    piles: int = 0
    discarded: dict = field(default_factory=dict)
    """Reason -> count of discarded piles."""
    pile_stats: list = field(default_factory=list)
    """:class:`~warpick.piles.PileStats` (as dicts) of every logged pile that settled."""
    timings_s: dict = field(default_factory=lambda: {"settle": 0.0, "render": 0.0, "stats": 0.0, "pick": 0.0,
                                                     "write": 0.0})
    wall_s: float = 0.0
    interrupted: bool = False

    def merge(self, other: SimulateReport) -> None:
        self.trials += other.trials
        self.successes += other.successes
        self.kinds.update(other.kinds)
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
    from .piles import check_fits
    from .scene import expand_counts

    if config.piles < 1 or config.trials_per_pile < 1 or config.worlds < 1 or config.workers < 1:
        raise WarpickError("piles, trials per pile, worlds and workers must all be >= 1")
    if config.seed < 0:
        raise WarpickError(f"seed must be >= 0, got {config.seed}")
    if not 0.0 <= config.random_share <= 1.0:
        raise WarpickError(f"random share must lie between 0 and 1 (a share of the trials), got {config.random_share}")
    if config.workers > config.piles:
        raise WarpickError(f"{config.workers} workers for {config.piles} piles: a worker would simulate nothing; "
                           f"use at most {config.piles} workers")
    _warn_ungraspable(parts, config.gripper)
    config = config.for_parts(parts)
    check_fits(parts, expand_counts(parts, config.counts, config.part_count or 1), proxy=config.proxy,
               max_boxes=config.max_boxes, tray=config.tray, config=config.pile, seed=pile_seed(config.seed, 0))
    paths = shard_paths(out, config.workers)
    existing = [p for p in paths if p.exists()]
    if existing and not overwrite:
        raise WarpickError(f"{existing[0]}: exists; choose another --out or pass --overwrite")
    piles = np.array_split(np.arange(config.piles), config.workers)
    start = time.perf_counter()
    report = SimulateReport(paths)
    bar = _progress_bar(config.piles * config.trials_per_pile, progress)
    with _terminate_as_interrupt():
        if config.workers == 1:
            report.merge(_worker(list(parts), paths[0], piles[0].tolist(), config, bar, device))
        else:
            report.merge(_run_workers(list(parts), paths, piles, config, bar, device))
    if bar is not None:
        bar.close()
    report.wall_s = time.perf_counter() - start
    return report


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
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    ctx = mp.get_context("spawn")  # Warp and Newton hold threads and device state: never fork them
    queue = ctx.Manager().Queue()
    total = SimulateReport([])
    with ProcessPoolExecutor(max_workers=len(paths), mp_context=ctx) as pool:
        futures = [pool.submit(_worker_entry, parts, p, idx.tolist(), config, queue, device)
                   for p, idx in zip(paths, piles)]
        pending = set(futures)
        while pending:
            while not queue.empty():
                _tick(bar, queue.get())
            pending = {f for f in pending if not f.done()}
            time.sleep(0.2)
        while not queue.empty():
            _tick(bar, queue.get())
        for f in futures:
            total.merge(f.result())
    return total


def _worker_entry(parts, path, pile_indices, config, queue, device=None) -> SimulateReport:
    with _terminate_as_interrupt():
        return _worker(parts, path, pile_indices, config, queue, device)


def _tick(bar, success: bool) -> None:
    if bar is None:
        return
    bar.n_success = getattr(bar, "n_success", 0) + int(success)
    bar.update(1)
    rate = bar.format_dict.get("rate") or 0.0
    bar.set_postfix_str(f"success {bar.n_success / bar.n:.0%}, {rate:.2f} trials/s", refresh=False)


def _progress_bar(total: int, enabled: bool, *, desc: str = "simulate", unit: str = "trial"):
    """A tqdm bar of ``total`` units, or None when progress is off (also used by cluster and evaluate)."""
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit=unit, desc=desc, dynamic_ncols=True)


class _Progress:
    """Sends each finished trial to a progress bar (in this process) or a queue (from a worker)."""

    def __init__(self, sink):
        self.sink = sink

    def __call__(self, success: bool) -> None:
        if self.sink is None:
            return
        if hasattr(self.sink, "put"):
            self.sink.put(success)
        else:
            _tick(self.sink, success)


def _worker(parts, path, pile_indices, config: SimulateConfig, sink, device) -> SimulateReport:
    from . import __version__
    from .log import ShardWriter
    from .pick import TrialRunner, heights_from_depth, sample_grasps
    from .piles import PileStatistics, settle
    from .scene import Scene

    config = config.for_parts(parts)
    report = SimulateReport([Path(path)])
    progress = _Progress(sink)
    if not pile_indices:
        return report
    worlds = min(config.worlds, len(pile_indices))
    scene = Scene(
        parts, counts=config.counts, part_count=config.part_count, worlds=worlds, proxy=config.proxy,
        max_boxes=config.max_boxes, tray=config.tray, gripper=config.gripper, solver=config.solver, device=device,
    )
    runner = TrialRunner(scene, config.trial)
    camera = config.camera()
    renderer = scene.depth_renderer(camera)
    statistics = PileStatistics(scene, config=config.pile)
    metadata = {
        "config": config.to_dict(),
        "gripper_sha256": config.gripper.sha256(),
        "opening_m": scene.opening_m,
        "parts": [{"name": p.name, "mesh_sha256": p.sha256, "density_kg_m3": p.density_kg_m3, "source": str(p.source)}
                  for p in parts],
        "pile_indices": [int(i) for i in pile_indices],
        "versions": _versions(),
        "warpick": __version__,
    }
    t0 = time.time_ns()
    with ShardWriter(path, metadata=metadata) as writer:
        try:
            for batch_start in range(0, len(pile_indices), worlds):
                batch = pile_indices[batch_start : batch_start + worlds]
                seeds = [pile_seed(config.seed, i) for i in batch]
                seeds += [pile_seed(config.seed, k, idle=True) for k in range(worlds - len(batch))]  # idle worlds
                tick = time.perf_counter()
                piles = settle(scene, seeds, config=config.pile)
                report.timings_s["settle"] += time.perf_counter() - tick
                points, grasps = [], []
                pile_ids = [f"{config.seed}-{i:06d}" for i in batch]
                for w, pile in enumerate(piles):
                    logged = w < len(batch)
                    pile_id = pile_ids[w] if logged else ""
                    if logged:
                        report.piles += 1
                    if not pile.ok:
                        if logged:
                            report.discarded[pile.reason] = report.discarded.get(pile.reason, 0) + 1
                            tick = time.perf_counter()
                            writer.write_pile_discarded(pile_id, _pile_info(pile, scene, camera, config), time_ns=t0)
                            report.timings_s["write"] += time.perf_counter() - tick
                        points.append(np.zeros((1, 1, 3)))
                        grasps.append([])
                        continue
                    tick = time.perf_counter()
                    depth = renderer.render(pile.poses)
                    if config.depth_noise is not None:
                        depth = config.depth_noise.apply(depth, np.random.default_rng([config.seed, batch[w], 2]))
                    points.append(heights_from_depth(depth, camera))
                    report.timings_s["render"] += time.perf_counter() - tick
                    if logged:
                        tick = time.perf_counter()
                        stats = statistics(pile.poses, pile.present, pile.resting_on).to_dict()
                        report.pile_stats.append(stats)
                        report.timings_s["stats"] += time.perf_counter() - tick
                        tick = time.perf_counter()
                        info = _pile_info(pile, scene, camera, config, stats)
                        writer.write_pile(pile_id, depth, info, time_ns=t0)
                        report.timings_s["write"] += time.perf_counter() - tick
                        rng = np.random.default_rng([config.seed, batch[w], 1])
                        grasps.append(sample_grasps(pile, scene, config.trials_per_pile, rng,
                                                    position_noise_m=config.position_noise_m,
                                                    random_share=config.random_share))
                    else:
                        grasps.append([])  # an idle world: parked
                tick = time.perf_counter()
                for w, k, result in runner.run_queues(piles, grasps, points):
                    picked = time.perf_counter()
                    report.timings_s["pick"] += picked - tick
                    writer.write_trial(_trial_record(pile_ids[w], k, result, camera, config), time_ns=t0)
                    report.trials += 1
                    report.successes += int(result.success)
                    report.kinds[result.kind] += 1
                    progress(result.success)
                    tick = time.perf_counter()
                    report.timings_s["write"] += tick - picked
                report.timings_s["pick"] += time.perf_counter() - tick
        except KeyboardInterrupt:
            report.interrupted = True  # the writer still finishes the file
    return report


def _pile_info(pile, scene, camera, config: SimulateConfig, stats: dict | None = None) -> dict:
    return {
        "seed": pile.seed,
        "world": pile.world,
        "ok": pile.ok,
        "reason": pile.reason,
        "camera": camera.to_dict(),
        "tray": scene.tray.to_dict(),
        "proxy": scene.proxy.value,
        "settle_s": pile.settle_s,
        "settled": pile.settled,
        "drop": config.pile.method,
        "stats": stats,
        "spilled": pile.spilled,
        "min_separation_m": pile.min_separation_m,
        "parts": [
            {"name": scene.parts[t].name, "mesh_sha256": scene.parts[t].sha256, "type_index": int(t),
             "position_m": pose[:3].tolist(), "quat_xyzw": pose[3:].tolist(),
             "present": bool(pile.present is None or pile.present[k])}
            for k, (t, pose) in enumerate(zip(pile.part_types, pile.poses))
        ],
    }


def _trial_record(pile_id: str, index: int, r: TrialResult, camera, config: SimulateConfig) -> dict:
    surface_z = r.z_stop_m + r.descent_depth_m
    u, v = camera.world_to_pixel(np.array([r.grasp.x_m, r.grasp.y_m, surface_z]))
    return {
        "pile_id": pile_id,
        "trial_index": index,
        "x_m": r.grasp.x_m,
        "y_m": r.grasp.y_m,
        "u_px": float(u),
        "v_px": float(v),
        "yaw_rad": r.grasp.yaw_rad,
        "opening_m": r.opening_m,
        "descent_depth_m": r.descent_depth_m,
        "z_target_m": r.z_target_m,
        "z_stop_m": r.z_stop_m,
        "grip_opening_m": r.grip_opening_m,
        "success": r.success,
        "lifted_count": r.lifted_count,
        "kind": r.kind,
        "blocked": r.blocked,
        "proxy": config.proxy,
        "timings": {"sim_s": r.sim_s, "wall_s": r.wall_s},
    }


def _versions() -> dict:
    from importlib.metadata import version

    return {name: version(name) for name in ("warp-lang", "newton", "coacd", "trimesh", "numpy", "mcap")}


class _terminate_as_interrupt:
    """Within the block, SIGTERM raises KeyboardInterrupt (as SIGINT does), so files get finished."""

    def __enter__(self):
        def handler(signum, frame):
            raise KeyboardInterrupt

        try:
            self._old = signal.signal(signal.SIGTERM, handler)
        except ValueError:  # not the main thread
            self._old = None
        return self

    def __exit__(self, *exc):
        if self._old is not None:
            signal.signal(signal.SIGTERM, self._old)
        return False
