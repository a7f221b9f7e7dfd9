"""One worker's shard of :func:`warpick.simulate`: piles settled, prepicked, rendered, aimed at and
picked, their records written to one MCAP file.

:func:`simulate_shard` runs in each of ``simulate``'s worker processes (and in each of
:mod:`warpick.cluster`'s Ray tasks); :mod:`warpick.simulate` holds the run around it (its config,
checks, worker processes and report). A worker settles ``worlds`` piles at once, renders each
pile's depth, then runs ``trials_per_pile`` trials on every pile (one per world, in lockstep); when
a pile's last trial ends, its depth, info and trials are logged together (one chunk:
:mod:`warpick.log`).
"""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from .camera import OrthoCamera
from .pick import TrialResult
from ._runs import Progress, deferred_signals, run_versions
from .simulate import SimulateConfig, SimulateReport, pile_seed


def simulate_shard(parts, path, pile_indices, config: SimulateConfig, sink, device) -> SimulateReport:
    """One shard: the piles ``pile_indices`` of ``config`` simulated into the MCAP file ``path``, in
    this process (``sink``: where each trial's outcome goes, a progress bar or a queue; ``device``:
    Warp's, None for its default). :func:`simulate`'s workers and :mod:`warpick.cluster`'s
    tasks each run one."""
    from . import __version__
    from .log import ShardWriter
    from .camera import heights_from_depth
    from .grasps import sample_grasps
    from .pick import TrialRunner
    from .piles import PileStatistics, settle
    from .scene import Scene

    config = config.for_parts(parts)
    report = SimulateReport([Path(path)])
    progress = Progress(sink)
    if not pile_indices:
        return report
    worlds = min(config.worlds, len(pile_indices))
    scene = Scene(
        parts, counts=config.counts, part_count=config.part_count, worlds=worlds, proxy=config.proxy,
        max_boxes=config.max_boxes, tray=config.tray, gripper=config.gripper, solver=config.solver, device=device,
    )
    runner = TrialRunner(scene, config.trial)
    camera = config.camera()
    from .policies import PlannerPolicy

    policy, prepick_policy = _policies(config, threads=1)  # one core per worker
    planner_sha256 = policy.planner.metadata.get("weights_sha256") if isinstance(policy, PlannerPolicy) else None
    prepick = None
    if prepick_policy is not None:
        prepick = (prepick_policy, TrialRunner(scene, replace(config.trial, near_margin_m=None)))
    renderer = scene.depth_renderer(camera)
    sensor_renderer = None if config.sensor is None else scene.depth_renderer(replace(config.sensor, distortion=()))
    statistics = PileStatistics(scene, config=config.pile)
    metadata = {
        "config": config.to_dict(),
        "gripper_sha256": config.gripper.sha256(),
        "opening_m": scene.opening_m,
        "parts": [{"name": p.name, "mesh_sha256": p.sha256, "density_kg_m3": p.density_kg_m3, "source": str(p.source)}
                  for p in parts],
        "pile_indices": [int(i) for i in pile_indices],
        "policy": None if policy is None else {"name": policy.name, "weights_sha256": planner_sha256},
        "versions": run_versions(),
        "warpick": __version__,
    }
    t0 = time.time_ns()
    unwritten: dict[int, dict] = {}
    """World -> a settled pile's records (depth, info, trials so far, trials expected), until all its
    trials are done: then the pile is written together (:meth:`ShardWriter.write_pile`)."""

    def write(w: int) -> None:
        tick = time.perf_counter()
        with deferred_signals():
            rec = unwritten[w]
            writer.write_pile(rec["pile_id"], rec["depth"], rec["info"], trials=rec["trials"], time_ns=t0)
            del unwritten[w]
        report.timings_s["write"] += time.perf_counter() - tick

    with ShardWriter(path, metadata=metadata) as writer:
        try:
            for batch_start in range(0, len(pile_indices), worlds):
                batch = pile_indices[batch_start : batch_start + worlds]
                seeds = [pile_seed(config.seed, i) for i in batch]
                seeds += [pile_seed(config.seed, k, idle=True) for k in range(worlds - len(batch))]  # idle worlds
                tick = time.perf_counter()
                piles = settle(scene, seeds, config=config.pile)
                report.timings_s["settle"] += time.perf_counter() - tick
                prepicked: list[dict | None] = [None] * worlds
                if prepick is not None:
                    tick = time.perf_counter()
                    piles, prepicked = _prepick(*prepick, piles, batch, renderer, config)
                    report.timings_s["prepick"] += time.perf_counter() - tick
                points, grasps = [], []
                sources: dict[int, list[str]] = {}
                pile_ids = [f"{config.seed}-{i:06d}" for i in batch]
                for w, pile in enumerate(piles):
                    if w >= len(batch):  # an idle world filling the last batch: parked, never rendered or logged
                        points.append(np.zeros((1, 1, 3)))
                        grasps.append([])
                        continue
                    pile_id = pile_ids[w]
                    report.piles += 1
                    if not pile.ok:
                        report.discarded[pile.reason] = report.discarded.get(pile.reason, 0) + 1
                        tick = time.perf_counter()
                        with deferred_signals():
                            writer.write_pile_discarded(pile_id, {**_pile_info(pile, scene, camera, config),
                                                                  "prepicks": prepicked[w]}, time_ns=t0)
                        report.timings_s["write"] += time.perf_counter() - tick
                        points.append(np.zeros((1, 1, 3)))
                        grasps.append([])
                        continue
                    tick = time.perf_counter()
                    depth, seen = _pile_depth(pile, renderer, sensor_renderer, camera, config,
                                              np.random.default_rng([config.seed, batch[w], 2]))
                    points.append(heights_from_depth(depth, camera))
                    report.timings_s["render"] += time.perf_counter() - tick
                    tick = time.perf_counter()
                    stats = statistics(pile.poses, pile.present, pile.resting_on).to_dict()
                    report.pile_stats.append(stats)
                    report.timings_s["stats"] += time.perf_counter() - tick
                    rng = np.random.default_rng([config.seed, batch[w], 1])
                    aimed = _policy_grasps(policy, config, depth, camera, points[-1], pile, scene, rng)
                    grasps.append(aimed + sample_grasps(pile, scene, config.trials_per_pile - len(aimed), rng,
                                                        position_noise_m=config.position_noise_m,
                                                        random_share=config.random_share))
                    sources[w] = [policy.name for _ in aimed] + ["sampled"] * (len(grasps[w]) - len(aimed))
                    unwritten[w] = {"pile_id": pile_id, "depth": depth, "trials": [], "expected": len(grasps[w]),
                                    "info": {**_pile_info(pile, scene, camera, config, stats), **seen,
                                             "prepicks": prepicked[w]}}
                    if not grasps[w]:
                        write(w)
                tick = time.perf_counter()
                for w, k, result in runner.run_queues(piles, grasps, points):
                    report.timings_s["pick"] += time.perf_counter() - tick
                    rec = unwritten[w]
                    rec["trials"].append(_trial_record(pile_ids[w], k, result, camera, config, sources[w][k]))
                    report.trials += 1
                    report.successes += int(result.success)
                    report.kinds[result.kind] += 1
                    if result.unstable_reason:
                        report.unstable[result.unstable_reason] += 1
                    report.source_trials[sources[w][k]] += 1
                    report.source_successes[sources[w][k]] += int(result.success)
                    progress(result.success)
                    if len(rec["trials"]) == rec["expected"]:
                        write(w)
                    tick = time.perf_counter()
                report.timings_s["pick"] += time.perf_counter() - tick
                for w in sorted(unwritten):
                    write(w)
        except KeyboardInterrupt:
            # Stopped (further signals are ignored now): the piles in progress keep their finished
            # trials, and the file stays .partial.
            report.interrupted = True
            for w in sorted(unwritten):
                write(w)
            writer.close(complete=False)
    return report


def _prepick(policy, runner, piles, batch, renderer, config: SimulateConfig) -> tuple[list, list]:
    """The piles of ``batch`` (the worlds after them idle) each picked by ``policy`` a seeded number
    of times, 0 to ``config.prepicks``, as the closed loop picks; per world what was done
    (``attempts``, ``picked``, parts ``removed``; ``None`` for an idle world)."""
    from .policies import pick_round

    n = len(piles)
    counts = [int(np.random.default_rng([config.seed, i, 3]).integers(0, config.prepicks + 1)) for i in batch]
    rngs = [np.random.default_rng([config.seed, i, 4]) for i in batch] + [None] * (n - len(batch))
    done: list[dict | None] = [{"attempts": 0, "picked": 0, "removed": 0} for _ in batch] + [None] * (n - len(batch))
    failed: list[list] = [[] for _ in range(n)]
    for step in range(max(counts, default=0)):
        worlds = [w for w, pile in enumerate(piles[:len(batch)]) if step < counts[w] and pile.ok and pile.present.any()]
        if not worlds:
            break
        picks = pick_round(policy, runner, renderer, piles, worlds, rngs, failed, config=config.pile)
        piles = picks.piles
        for w in worlds:
            r = picks.results[w]
            done[w]["attempts"] += 1
            done[w]["picked"] += int(r.success)
            done[w]["removed"] += int(picks.gone[w].sum())
            if not piles[w].ok:
                piles[w].reason = f"settling after pick {done[w]['attempts']}: {piles[w].reason}"
    return piles, done


def _pile_depth(pile, renderer, sensor_renderer, camera: OrthoCamera, config: SimulateConfig,
                rng: np.random.Generator) -> tuple[np.ndarray, dict]:
    """A settled pile's orthographic depth image [m], through the sensor when there is one, and
    what the pile's info records of the sensor's view."""
    if sensor_renderer is None:
        depth = renderer.render(pile.poses)
        if config.depth_noise is not None:
            depth = config.depth_noise.apply(depth, rng)
        return depth, {}
    from .sensor import reproject

    image = sensor_renderer.render(pile.poses)
    if config.depth_noise is not None:
        image = config.depth_noise.apply(image, rng)
    heights = reproject(image, sensor_renderer.camera, camera)
    return heights.depth_m, {"sensor": {"camera": config.sensor.to_dict(), "filled_share": heights.filled_share,
                                        "view_share": heights.view_share}}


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


def _policies(config: SimulateConfig, *, threads: int | None = None) -> tuple:
    """The policy that aims trials and the one that picks before them (each ``None`` when unused),
    as :func:`~warpick.policies.policy_from_spec` makes them from the config (``threads``: torch's).
    A planner as prepick policy ranks as many proposals as the trials' policy, without the descent check."""
    from .policies import POLICIES, policy_from_spec

    policy = None if config.policy is None else policy_from_spec(
        config.policy, threads=threads, proposals=config.policy_proposals, descent_check=config.policy_descent_check,
        grip_check=config.policy_grip_check, checked_proposals=config.policy_checked_proposals)
    prepick = None
    if config.prepicks:
        proposals = 0 if config.prepick_policy in POLICIES else config.policy_proposals  # a baseline takes none
        prepick = policy_from_spec(config.prepick_policy, threads=threads, proposals=proposals)
    return policy, prepick


def _policy_grasps(policy, config: SimulateConfig, depth, camera, points, pile, scene, rng) -> list:
    """The trials ``config.policy`` aims at a pile: its choices one after the other, each told the
    ones before as failed, so a deterministic policy gives its best distinct candidates in order."""
    if policy is None:
        return []
    from .grasps import descent_rule
    from .policies import View

    view = View(depth, camera, points, pile, scene, rng, descent=descent_rule(config.trial))
    for _ in range(int(round(config.policy_share * config.trials_per_pile))):
        view.failed.append(policy(view))
    return view.failed


def _trial_record(pile_id: str, index: int, r: TrialResult, camera, config: SimulateConfig, source: str) -> dict:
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
        **({"unstable_reason": r.unstable_reason} if r.unstable_reason else {}),
        "blocked": r.blocked,
        "proxy": config.proxy,
        "grasp_source": source,
        "timings": {"sim_s": r.sim_s, "wall_s": r.wall_s},
    }
