"""Logged trials looked at again: grips that held the box compound's phantom volume, and a
grasp re-run on its tray with another collision geometry (the paper's Section VI-C).

Both work on the shards ``warpick simulate`` writes and on trays of one part (the isolated
part of the paper's analysis).
"""

from __future__ import annotations

import numpy as np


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


def replay(part, grips: list[tuple[dict, np.ndarray]], *, proxy: str = "reference", worlds: int = 32,
           gripper=None) -> list[bool]:
    """Run each grip's grasp again on its tray with the part's ``proxy`` geometry (by default the
    exact shape's fine decomposition), from the same pose and depth image, with ``gripper`` (a
    :class:`~warpick.gripper.Gripper`, default the default one): did it succeed?"""
    from .gripper import Gripper
    from .camera import camera_from_dict
    from .pick import Grasp, TrialRunner, heights_from_depth
    from .piles import Pile
    from .scene import Scene

    if not grips:
        return []
    n = min(worlds, len(grips))
    scene = Scene([part], part_count=1, worlds=n, proxy=proxy, gripper=Gripper() if gripper is None else gripper)
    runner = TrialRunner(scene)
    out: list[bool] = []
    for start in range(0, len(grips), n):
        batch = grips[start : start + n]
        piles, grasps, points = [], [], []
        for w in range(n):
            if w < len(batch):
                g, depth = batch[w]
                piles.append(Pile(w, 0, [part.name], np.zeros(1, dtype=int), np.array([g["pose"]], dtype=float)))
                grasps.append(Grasp(g["x_m"], g["y_m"], g["yaw_rad"], g["opening_m"]))
                points.append(heights_from_depth(depth, camera_from_dict(g["camera"])))
            else:  # an idle world
                piles.append(Pile(w, 0, [part.name], np.zeros(1, dtype=int), np.zeros((1, 7)), ok=False))
                grasps.append(None)
                points.append(np.zeros((1, 1, 3)))
        results = runner.run(piles, grasps, points)
        out += [bool(results[w].success) for w in range(len(batch))]
    return out
