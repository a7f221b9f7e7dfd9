"""The policies' checks from the depth image: their time per decision, and their choice against a whole-image scan.

For each logged pile with its depth image (the first ``--piles`` of the shards), the graspability
index ranks its candidates, then the ``+dc`` and ``+dc+gw`` choices are made twice: by
:func:`warpick.candidates.first_clear` (each check reads only the pixels near its candidate,
through :class:`warpick.grasps.PixelIndex`, past the first few after a screen of many candidates
at once, :func:`warpick.grasps.screen_checks`) and by a reference loop that passes the whole
image to :func:`warpick.candidates.check_grasp` (:func:`warpick.grasps.descent_blockage_m`, then
:func:`warpick.grasps.closing_contacts`) for every candidate, in the same order with the same fallback. The same for the ``--proposals``
checked proposals (``cg``: :func:`warpick.candidates.clear_distinct`, the index's best distinct
candidates that pass both checks) against a reference loop over the whole image. Printed: the
time per decision of each (after the ranking, which all share) and how many choices differ (0
expected). Usage::

    python benchmarks/bench_checks.py 'out/ranker/round43-w*.mcap' [--piles 20]

Last line: one JSON object with the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
os.environ.setdefault("WARP_CACHE_PATH", str(ROOT / ".cache" / "warp"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("shards", nargs="+")
    parser.add_argument("--piles", type=int, default=20)
    parser.add_argument("--proposals", type=int, default=16, help="checked proposals per decision (cg)")
    args = parser.parse_args()
    if args.piles < 1:
        parser.error(f"--piles must be at least 1, got {args.piles}")
    if args.proposals < 1:
        parser.error(f"--proposals must be at least 1, got {args.proposals}")

    from warpick.camera import camera_from_dict, heights_from_depth
    from warpick.errors import WarpickError
    from warpick.grasps import descent_rule
    from warpick.log import read_shards
    from warpick.candidates import _near, as_grasp, check_grasp, clear_distinct, first_clear
    from warpick.policies import GraspabilityPolicy, View
    from warpick.replay import logged_settings
    from warpick.tray import Tray

    def whole_image(view, candidates, rule, grip):
        """first_clear's rule (no failed grasps), each check on the whole image."""
        clear = None
        for k in range(len(candidates)):
            passed, narrow = check_grasp(view.points_m, as_grasp(candidates[k], view.scene.opening_m), view.scene,
                                         rule, grip=grip)
            if not passed:
                continue
            if narrow:
                return k
            clear = k if clear is None else clear
        return 0 if clear is None else clear

    def whole_image_distinct(view, candidates, rule, count):
        """clear_distinct's rule (no failed grasps, both checks), each check on the whole image."""
        taken = []
        for k in range(len(candidates)):
            if taken and _near(candidates[k:k + 1], candidates[taken], 0.01, np.pi / 16).any():
                continue
            if check_grasp(view.points_m, as_grasp(candidates[k], view.scene.opening_m), view.scene, rule)[1]:
                taken.append(k)
                if len(taken) == count:
                    break
        return taken

    index = GraspabilityPolicy()
    times = {"dc": ([], []), "dc+gw": ([], []), "cg": ([], [])}
    differ, piles, image_px = 0, 0, None
    for shard in read_shards(args.shards):
        trial, gripper = logged_settings(json.loads(shard.metadata["config"]))
        rule = descent_rule(trial)
        for pile_id, pile in shard.piles.items():
            first = next((t for t in shard.trials if t["pile_id"] == pile_id), None)
            if "depth" not in pile or first is None or piles >= args.piles:
                continue
            camera = camera_from_dict(pile["info"]["camera"])
            scene = SimpleNamespace(gripper=gripper, tray=Tray(**pile["info"]["tray"]), opening_m=first["opening_m"])
            view = View(pile["depth"], camera, heights_from_depth(pile["depth"], camera), None, scene,
                        np.random.default_rng(0), descent=rule)
            candidates, _, _ = index.ranked(view)
            image_px = list(pile["depth"].shape)
            for name, grip in (("dc", False), ("dc+gw", True)):
                tick = time.perf_counter()
                k = first_clear(view, candidates, np.arange(len(candidates)), opening_m=scene.opening_m, rule=rule,
                                default=0, grip=grip)
                indexed_s = time.perf_counter() - tick
                tick = time.perf_counter()
                reference = whole_image(view, candidates, rule, grip)
                times[name][0].append(indexed_s)
                times[name][1].append(time.perf_counter() - tick)
                differ += int(k != reference)
            tick = time.perf_counter()
            chosen = clear_distinct(view, candidates, args.proposals, opening_m=scene.opening_m, rule=rule, grip=True)
            times["cg"][0].append(time.perf_counter() - tick)
            tick = time.perf_counter()
            reference = whole_image_distinct(view, candidates, rule, args.proposals)
            times["cg"][1].append(time.perf_counter() - tick)
            differ += int(list(chosen) != reference)
            piles += 1
    if not piles:
        raise WarpickError(f"no pile with its depth image in {args.shards}")
    figures = {"piles": piles, "image_px": image_px, "proposals": args.proposals, "choices_differing": differ}
    for name, (indexed, whole) in times.items():
        figures[name] = {"indexed_mean_s": round(float(np.mean(indexed)), 4), "indexed_max_s": round(float(np.max(indexed)), 4),
                         "whole_image_mean_s": round(float(np.mean(whole)), 4),
                         "whole_image_max_s": round(float(np.max(whole)), 4),
                         "ratio": round(float(np.sum(whole) / max(np.sum(indexed), 1e-12)), 2)}
        print(f"{name}: {figures[name]['indexed_mean_s']:.3f} s per decision (whole image: "
              f"{figures[name]['whole_image_mean_s']:.3f} s), {piles} piles")
    print(f"choices that differ from the whole-image scan: {differ} of {3 * piles}")
    print(json.dumps(figures))


if __name__ == "__main__":
    from warpick.errors import run_reporting_errors

    raise SystemExit(run_reporting_errors(main, prog=__file__.rsplit("/", 1)[-1]))
