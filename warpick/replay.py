"""Logged trials looked at again: grips that held the box compound's phantom volume, and a
grasp re-run on its tray with another collision geometry (the paper's Section VI-C).

Both work on the shards ``warpick simulate`` writes and on trays of one part (the isolated
part of the paper's analysis).
"""

from __future__ import annotations

import numpy as np


def logged_settings(config: dict):
    """The trial settings and gripper a shard's ``config`` metadata records, as
    (:class:`~warpick.pick.TrialConfig`, :class:`~warpick.gripper.Gripper`): what trials run again
    must use to give the logged labels back. A field the shard lacks (it predates the field) takes
    today's default; one this version lacks is dropped."""
    from dataclasses import fields

    from .gripper import Gripper
    from .pick import TrialConfig

    def known(cls, values) -> dict:
        names = {f.name for f in fields(cls)}
        return {k: v for k, v in (values or {}).items() if k in names}

    return TrialConfig(**known(TrialConfig, config.get("trial"))), Gripper(**known(Gripper, config.get("gripper")))


def unrealistic_grips(shards, parts_by_name, *, tolerance_m: float = 0.002,
                      samples: int = 20000) -> list[tuple[dict, np.ndarray]]:
    """Successful trials whose fingers stopped wider than the exact part is along the closing line.

    For each success, the exact mesh (at the settled pose) is sampled, and its width along the
    closing axis is measured over the points inside the finger's width and below the surface
    by the descent depth; a grip opening more than ``tolerance_m`` wider than that means the
    fingers closed on box volume the part lacks. Returns (grip record, the pile's depth [m]).
    """
    from scipy.spatial.transform import Rotation

    from .log import read_shards

    out = []
    for shard in read_shards(shards):
        for t in shard.trials:
            if not t["success"]:
                continue
            info = shard.piles[t["pile_id"]]["info"]
            (part,) = info["parts"]  # isolated: one part per tray
            mesh = parts_by_name[part["name"]].mesh
            points = mesh.sample(samples, seed=int(t["trial_index"]))
            world = Rotation.from_quat(part["quat_xyzw"]).apply(points) + part["position_m"]
            c, s_ = np.cos(t["yaw_rad"]), np.sin(t["yaw_rad"])
            d = world[:, :2] - [t["x_m"], t["y_m"]]
            along, across = d[:, 0] * c + d[:, 1] * s_, -d[:, 0] * s_ + d[:, 1] * c
            gripped = (np.abs(across) <= 0.01) & (world[:, 2] >= t["z_stop_m"])
            width = float(np.ptp(along[gripped])) if gripped.sum() > 1 else 0.0
            record = {k: t[k] for k in ("pile_id", "trial_index", "x_m", "y_m", "u_px", "v_px", "yaw_rad", "opening_m",
                                        "grip_opening_m")}
            record.update(part=part["name"], exact_width_m=width, unrealistic=t["grip_opening_m"] - width > tolerance_m,
                          pose=[*part["position_m"], *part["quat_xyzw"]], camera=info["camera"])
            out.append((record, shard.piles[t["pile_id"]]["depth"]))
    return out


def jittered_grasps(record: dict, rng: np.random.Generator, count: int, *, position_sd_m: float = 0.001,
                    yaw_sd_rad: float = float(np.radians(2.0))) -> list[dict]:
    """``count`` copies of a grasp record (``x_m``, ``y_m`` [m], ``yaw_rad``) each moved by a normal
    offset: ``position_sd_m`` per axis [m] and ``yaw_sd_rad`` in yaw [rad] (far below a planner's
    grid pitch and a robot's error): how repeatable its outcome is."""
    out = []
    for _ in range(count):
        dx, dy = rng.normal(0.0, position_sd_m, 2)
        out.append({**record, "x_m": record["x_m"] + dx, "y_m": record["y_m"] + dy,
                    "yaw_rad": record["yaw_rad"] + rng.normal(0.0, yaw_sd_rad)})
    return out


def replay(part, grips: list[tuple[dict, np.ndarray]], *, proxy: str = "reference", worlds: int = 32,
           gripper=None) -> list[bool]:
    """Run each grip's grasp again on its tray with the part's ``proxy`` geometry (by default the
    exact shape's fine decomposition), from the same pose and depth image, with ``gripper`` (a
    :class:`~warpick.gripper.Gripper`, default the default one): did it succeed? (Trays of one part:
    :func:`unrealistic_grips`' records; whole piles: :func:`replay_trials`.)"""
    from .camera import camera_from_dict

    if not grips:
        return []
    scene = _scene([part], np.ones(1, dtype=int), min(worlds, len(grips)), proxy, gripper, None)
    jobs = [(g, np.zeros(1, dtype=int), np.array([g["pose"]], dtype=float), None, depth, camera_from_dict(g["camera"]))
            for g, depth in grips]
    return _rerun(scene, jobs)


def replay_trials(shards, parts, *, proxy: str = "reference", select=None, limit: int | None = None,
                  worlds: int = 16, gripper=None, trial=None, variants=None) -> list[tuple[dict, bool]]:
    """Logged trials run again on their own settled piles — the same poses, the same depth image,
    the same grasp — with every part's ``proxy`` geometry (by default the exact shape's fine
    decomposition): ``(trial record, success)`` for each trial ``select`` keeps (default: the
    successes), at most ``limit``, in the shards' order.

    ``parts``: the run's part types in the order ``warpick simulate`` was given them (each pile
    records its parts' names and type indices; a mismatch is an error). Answers the issue's
    question of the approximation: which box-simulation successes fail with the exact shape.
    ``trial``: the trials' :class:`~warpick.pick.TrialConfig` (default the default one: near-only,
    following each pile's contact graph, found again from its logged poses). ``variants(record) -> [grasp, ...]``: the grasps to run on each trial's pile instead of
    its own (dicts with ``x_m``, ``y_m`` [m], ``yaw_rad``, ``opening_m`` [m]; a perturbed grasp,
    say): one ``(record, success)`` per variant, in order.
    """
    from .camera import camera_from_dict
    from .errors import WarpickError
    from .log import read_shards
    from .scene import expand_counts
    from .tray import Tray

    select = select or (lambda t: bool(t["success"]))
    jobs, layout, tray = [], None, None
    for shard in read_shards(shards):
        for t in shard.trials:
            pile = shard.piles.get(t["pile_id"], {})
            info = pile.get("info")
            if not select(t) or info is None or "depth" not in pile:
                continue
            types = np.array([p["type_index"] for p in info["parts"]], dtype=int)
            for p, k in zip(info["parts"], types):
                if k >= len(parts) or parts[k].name != p["name"]:
                    raise WarpickError(f"{shard.path}: pile {t['pile_id']} has {p['name']} as part type {k}; the parts "
                                       f"given are {[q.name for q in parts]} (give the run's parts in its order)")
            if layout is None:
                layout, tray = types, Tray(**info["tray"])
                counts = np.bincount(types, minlength=len(parts))
                if np.array_equal(expand_counts(parts, None, len(types)), types):
                    counts = None  # --part-count's layout: the types in turn
                elif not np.array_equal(expand_counts(parts, counts, len(types)), types):
                    raise WarpickError(f"{shard.path}: its piles' parts are laid out neither by --part-count nor by "
                                       "--counts; they cannot be replayed")
            elif not np.array_equal(types, layout):
                raise WarpickError(f"{shard.path}: pile {t['pile_id']} has another layout of parts than the first "
                                   "pile; replay one run at a time")
            poses = np.array([[*p["position_m"], *p["quat_xyzw"]] for p in info["parts"]], dtype=float)
            present = np.array([p.get("present", True) for p in info["parts"]], dtype=bool)
            camera = camera_from_dict(info["camera"])
            for grasp in (variants(t) if variants is not None else [t]):
                jobs.append((t, grasp, types, poses, present, pile["depth"], camera))
            if limit is not None and len(jobs) >= limit:
                break
        if limit is not None and len(jobs) >= limit:
            break
    if not jobs:
        return []
    scene = _scene(parts, counts, min(worlds, len(jobs)), proxy, gripper, tray, part_count=len(layout))
    return list(zip([job[0] for job in jobs], _rerun(scene, [job[1:] for job in jobs], trial)))


def _scene(parts, counts, worlds: int, proxy: str, gripper, tray, *, part_count: int = 1):
    from .gripper import Gripper
    from .scene import Scene
    from .tray import Tray

    return Scene(parts, counts=None if counts is None else [int(c) for c in counts], part_count=part_count,
                 worlds=worlds, proxy=proxy, gripper=Gripper() if gripper is None else gripper,
                 tray=Tray() if tray is None else tray)


def _rerun(scene, jobs, trial=None) -> list[bool]:
    """Each job's grasp on its pile in ``scene``, ``worlds`` at a time: success or not. A job is
    (grasp record with ``x_m, y_m, yaw_rad, opening_m``, part types, poses [N, 7], present or
    None, depth image [m], its camera); ``trial`` the :class:`~warpick.pick.TrialConfig`. Each
    pile's contact graph (what near-only trials follow) is found from its poses."""
    from .camera import heights_from_depth
    from .grasps import Grasp
    from .pick import TrialConfig, TrialRunner
    from .piles import Pile

    runner = TrialRunner(scene, trial if trial is not None else TrialConfig())
    n = scene.world_count
    names = [scene.parts[k].name for k in scene.part_types]
    out: list[bool] = []
    for start in range(0, len(jobs), n):
        batch = jobs[start : start + n]
        piles, grasps, points = [], [], []
        for w in range(n):
            if w < len(batch):
                g, types, poses, present, depth, camera = batch[w]
                piles.append(Pile(w, 0, names, types, poses, present=present))
                grasps.append(Grasp(g["x_m"], g["y_m"], g["yaw_rad"], g["opening_m"]))
                points.append(heights_from_depth(depth, camera))
            else:  # an idle world
                piles.append(Pile(w, 0, names, np.array(scene.part_types), np.zeros((len(names), 7)), ok=False,
                                  present=np.zeros(len(names), dtype=bool)))
                grasps.append(None)
                points.append(np.zeros((1, 1, 3)))
        # The contact graph the near-only rule follows, from the logged poses, as settling makes it.
        present = np.stack([np.ones(len(names), dtype=bool) if p.present is None else p.present for p in piles])
        scene.set_part_poses(np.stack([p.poses for p in piles]), parked=~present)
        resting, counts, touching = scene.contact_graph()
        for w, p in enumerate(piles):
            p.resting_on, p.contact_count, p.touching = resting[w], counts[w], touching[w]
        results = runner.run(piles, grasps, points)
        out += [bool(results[w].success) for w in range(len(batch))]
    return out
