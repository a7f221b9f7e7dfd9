"""Trial generation on a Ray cluster: one Ray task per shard, a manifest, retries and resume.

``simulate_on_ray(parts, out_dir, config)`` splits the run's piles into ``shards`` seed ranges
(pile indices; pile ``i`` always gets the seed :func:`~warpick.simulate.pile_seed` of ``i``, so
the trials are those of a single-machine run with the same seed). Each shard is one Ray task that
runs :func:`warpick.simulate` 's worker over its range and writes ``shard-KKKKK.mcap`` in
``out_dir``, a folder every node can reach:

- the task writes ``shard-KKKKK.mcap.partial`` and renames it when the shard is complete, so
  a task that fails (or whose node dies) leaves no shard behind that counts; Ray retries it
  (``max_retries``) from its seed range and the retry replaces the partial file;
- the driver shows the overall progress (trials, success rate, rate, ETA) from a Ray queue the
  tasks report every trial to, and writes ``manifest.json``: the config, the parts' hashes and,
  per finished shard, its pile range, trial and success counts and the file's sha256;
- a re-run with the same config and parts (same manifest) skips the shards already finished
  whose file still has its recorded sha256 (resume); a different config is refused;
- Warp's kernels compile once per node: one warm-up task per node runs first, with every task's
  ``WARP_CACHE_PATH`` pointing at the same per-node folder (``kernel_cache``).

Ray is the optional extra ``warpick[ray]``; without it ``warpick simulate`` uses local processes.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from .errors import WarpickError
from .mesh import Part
from ._runs import progress_bar
from .simulate import SimulateConfig, SimulateReport

MANIFEST = "manifest.json"
MANIFEST_FORMAT = "warpick.manifest"


@dataclass
class Manifest:
    """The shards of a Ray run and what each holds."""

    path: Path
    key: str
    config: dict
    shards: dict = field(default_factory=dict)
    """Shard index (str) -> {"path", "piles": [first, end), "trials", "successes", "sha256", "wall_s"}."""

    @property
    def trials(self) -> int:
        return sum(s["trials"] for s in self.shards.values())

    @property
    def successes(self) -> int:
        return sum(s["successes"] for s in self.shards.values())

    def save(self) -> None:
        doc = {"format": MANIFEST_FORMAT, "version": 1, "key": self.key, "config": self.config,
               "trials": self.trials, "successes": self.successes,
               "shards": dict(sorted(self.shards.items(), key=lambda kv: int(kv[0])))}
        tmp = self.path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(doc, indent=1) + "\n")
        tmp.replace(self.path)


def shard_ranges(piles: int, shards: int) -> list[tuple[int, int]]:
    """[first, end) pile indices of each shard (as even as possible, in order)."""
    bounds = np.linspace(0, piles, shards + 1).round().astype(int)
    return [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]


def file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def run_key(parts: Sequence[Part], config: SimulateConfig, ranges) -> str:
    doc = {"parts": [p.sha256 for p in parts], "config": config.to_dict(), "ranges": ranges}
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()


def load_manifest(out_dir: Path, key: str, config: SimulateConfig) -> Manifest:
    """The manifest of ``out_dir`` for this run (new if none); another run's is refused."""
    path = out_dir / MANIFEST
    if not path.exists():
        return Manifest(path, key, config.to_dict())
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise WarpickError(f"{path}: unreadable manifest ({exc}); move it away to start afresh") from None
    if doc.get("format") != MANIFEST_FORMAT or doc.get("key") != key:
        raise WarpickError(f"{path}: the manifest of another run (other config, parts or shards); "
                           "choose another output folder or remove it")
    return Manifest(path, key, doc["config"], doc.get("shards", {}))


def simulate_on_ray(
    parts: Sequence[Part], out_dir: str | Path, config: SimulateConfig = SimulateConfig(), *,
    shards: int | None = None, address: str | None = None, max_retries: int = 3, progress: bool = True,
    kernel_cache: str | None = None, cpus_per_task: float = 1.0, fail_once: Sequence[int] = (),
) -> tuple[Manifest, SimulateReport]:
    """Generate ``config.piles`` piles in Ray tasks, one shard each (see the module docstring).

    Args:
        shards: how many shards (tasks); default one per 8 piles, at least one per CPU of the cluster.
        address: the Ray cluster (``ray.init(address=...)``); ``None`` starts or joins a local one.
        max_retries: how often a failed task (an error, or a dead node) is run again.
        kernel_cache: the per-node Warp kernel folder (default: ``WARP_CACHE_PATH`` or
            ``~/.cache/warpick/warp``).
        fail_once: shard indices whose first try raises (to test the retry path).
    """
    try:
        import ray
    except ImportError:
        raise WarpickError("Ray is not installed: pip install 'warpick[ray]' (or run without --ray)") from None
    if config.piles < 1 or config.trials_per_pile < 1:
        raise WarpickError("piles and trials per pile must be >= 1")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    cache = kernel_cache or os.environ.get("WARP_CACHE_PATH") or str(Path.home() / ".cache" / "warpick" / "warp")
    env = {"WARP_CACHE_PATH": cache}
    if os.environ.get("WARPICK_CACHE_DIR"):
        env["WARPICK_CACHE_DIR"] = os.environ["WARPICK_CACHE_DIR"]
    if not ray.is_initialized():
        ray.init(address=address, include_dashboard=False, log_to_driver=False, logging_level="ERROR",
                 runtime_env={"env_vars": env})
    count = shards or max(int(ray.cluster_resources().get("CPU", 1)), int(np.ceil(config.piles / 8)))
    config = config.for_parts(parts)
    ranges = shard_ranges(config.piles, count)
    manifest = load_manifest(out_dir, run_key(parts, config, ranges), config)
    todo = []
    for k, (first, end) in enumerate(ranges):
        done = manifest.shards.get(str(k))
        path = out_dir / f"shard-{k:05d}.mcap"
        if done and path.exists() and file_sha256(path) == done["sha256"]:
            continue  # resume: finished and intact
        manifest.shards.pop(str(k), None)
        todo.append((k, first, end, path))
    manifest.save()
    report = SimulateReport([out_dir / f"shard-{k:05d}.mcap" for k in range(len(ranges))])
    if not todo:
        report.trials, report.successes = manifest.trials, manifest.successes
        return manifest, report
    _warm_up_nodes(ray, parts, config, cpus_per_task)
    from ray.util.queue import Queue

    queue = Queue()
    task = ray.remote(_shard_task).options(num_cpus=cpus_per_task, max_retries=max_retries, retry_exceptions=True)
    parts_ref = ray.put(list(parts))
    pending = {task.remote(parts_ref, str(path), first, end, config, queue, k in fail_once): k
               for k, first, end, path in todo}
    total = sum(end - first for _, first, end, _ in todo) * config.trials_per_pile
    bar = progress_bar(total, progress, desc="simulate (ray)")
    start = time.perf_counter()
    try:
        while pending:
            ready, _ = ray.wait(list(pending), timeout=0.5)
            _drain(queue, bar)
            for ref in ready:
                k = pending.pop(ref)
                result = ray.get(ref)  # raises once the retries are spent
                report.kinds.update(result.pop("kinds"))
                report.unstable.update(result.pop("unstable", {}))
                manifest.shards[str(k)] = result
                manifest.save()
    finally:
        _drain(queue, bar)
        if bar is not None:
            bar.close()
    report.wall_s = time.perf_counter() - start
    report.trials, report.successes, report.piles = manifest.trials, manifest.successes, config.piles
    return manifest, report


def _shard_task(parts, path: str, first: int, end: int, config: SimulateConfig, queue, fail_first: bool) -> dict:
    """One shard: the local worker over piles [first, end) (its writer renames the file when whole)."""
    from ._shard import simulate_shard

    final = Path(path)
    marker = final.with_name(final.name + ".failed-once")
    if fail_first and not marker.exists():
        marker.write_text("the first try of this shard failed on purpose (fail_once)")
        raise RuntimeError(f"{final.name}: failing the first try on purpose")
    tick = time.perf_counter()
    report = simulate_shard(list(parts), final, list(range(first, end)), config, queue, None)
    if report.interrupted:
        raise RuntimeError(f"{final.name}: interrupted")
    return {"path": final.name, "piles": [first, end], "trials": report.trials, "successes": report.successes,
            "sha256": file_sha256(final), "wall_s": round(time.perf_counter() - tick, 2), "kinds": dict(report.kinds),
            "unstable": dict(report.unstable)}


def _warm_up_nodes(ray, parts, config: SimulateConfig, cpus: float) -> None:
    """One tiny run per node, so the kernels compile there once before the shards start."""
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    task = ray.remote(_warm_up)
    nodes = [n["NodeID"] for n in ray.nodes() if n.get("Alive")]
    ray.get([task.options(num_cpus=cpus, scheduling_strategy=NodeAffinitySchedulingStrategy(n, soft=True))
             .remote(list(parts), config) for n in nodes])


def _warm_up(parts, config: SimulateConfig) -> bool:
    import tempfile
    from dataclasses import replace

    from .simulate import simulate

    with tempfile.TemporaryDirectory() as tmp:
        simulate(parts, Path(tmp) / "warm.mcap", replace(config, piles=1, trials_per_pile=1, workers=1, worlds=1),
                 progress=False)
    return True


def _drain(queue, bar) -> None:
    from ._runs import tick

    while not queue.empty():
        success = queue.get()
        if bar is not None:
            tick(bar, success)
