"""Re-ranking a policy's candidates on logged piles: a planner's first choice against the policy's own, without simulation.

On-policy shards (``warpick simulate --policy P --policy-share ...``) hold, for every pile, the
policy's best distinct candidates in its own order (``trial_index``), each simulated on the same
settled pile. So every candidate's outcome is known, and the first attempt any other ordering of
them would have made is known too: a counterfactual comparison paired by pile, free of the
closed loop's noise.

For each pile the candidates are the trials aimed by ``--source`` (say ``graspability+dc+gw``).
With ``--checked`` only those that pass the descent and grip checks on the logged depth image
(:func:`warpick.grasps.descent_blockage_m`, :func:`warpick.grasps.closing_contacts`, the run's
descent rule; the policies' :data:`~warpick.policies.NARROW_GRIP_SHARE`) are candidates, where any
pass. Choices:

- ``source``: the policy's own first candidate;
- each ``--planner NAME=PATH``: its most probable candidate (:meth:`warpick.planner.Planner.score`
  on the logged depth at the logged pixel and yaw);
- ``any``: a pile with at least one success among the candidates (what a perfect re-ranker gets);
- ``mean``: the candidates' mean success (what a random choice among them gets).

Printed for each planner: its first-choice success with a Wilson 95 % interval, its paired
difference with the source's (percentile bootstrap over piles, 95 %), the piles where only it or
only the source succeeded with an exact sign test, and the within-pile ROC area (the share of a
pile's (success, failure) pairs it orders right, ties half; the source's order is its trial index).
Usage::

    python benchmarks/bench_rerank.py 'out/ix/prepick101-w*.mcap' --source graspability+dc+gw \\
        --planner ranker=data/planners/ranker.pt [--checked]

Last line: one JSON object with the figures.
"""

from __future__ import annotations

import argparse
import json
import os
from collections import defaultdict
from pathlib import Path
from types import SimpleNamespace

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
os.environ.setdefault("WARP_CACHE_PATH", str(ROOT / ".cache" / "warp"))


def within_pile_auc(piles: list[tuple[np.ndarray, np.ndarray]]) -> tuple[float, int]:
    """The share of (success, failure) pairs of one pile that ``scores`` order right (ties half),
    over every pile's pairs: ``piles`` is [(scores [N], successes [N])]; (NaN, 0) without pairs."""
    right, pairs = 0.0, 0
    for scores, ok in piles:
        pos, neg = scores[ok], scores[~ok]
        right += (pos[:, None] > neg[None]).sum() + 0.5 * (pos[:, None] == neg[None]).sum()
        pairs += len(pos) * len(neg)
    return (right / pairs if pairs else float("nan")), int(pairs)


def paired_bootstrap(a: np.ndarray, b: np.ndarray, *, resamples: int = 10_000, seed: int = 0) -> list[float]:
    """95 % percentile bootstrap interval of mean(a - b), the piles resampled."""
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    draw = np.random.default_rng(seed).integers(0, len(d), size=(resamples, len(d)))
    return [float(x) for x in np.quantile(d[draw].mean(axis=1), [0.025, 0.975])]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("shards", nargs="+")
    parser.add_argument("--source", required=True, help="the grasp_source of the candidates (e.g. graspability+dc+gw)")
    parser.add_argument("--planner", action="append", default=[], metavar="NAME=PATH",
                        help="an exported planner to re-rank them (repeatable)")
    parser.add_argument("--checked", action="store_true",
                        help="only the candidates that pass the descent and grip checks, where any do")
    parser.add_argument("--min-candidates", type=int, default=2,
                        help="piles with fewer candidates are left out (nothing to re-rank)")
    args = parser.parse_args()
    planners = {}
    for spec in args.planner:
        name, sep, path = spec.partition("=")
        if not sep or not name or not path:
            parser.error(f"--planner takes NAME=PATH, got {spec!r}")
        planners[name] = path

    from warpick.camera import camera_from_dict, heights_from_depth
    from warpick.errors import WarpickError
    from warpick.grasps import Grasp, closing_contacts, descent_blockage_m, descent_rule
    from warpick.log import read_shards
    from warpick.planner import Planner
    from warpick.policies import NARROW_GRIP_SHARE
    from warpick.replay import logged_settings
    from warpick.stats import sign_test_p, wilson_interval
    from warpick.tray import Tray

    loaded = {name: Planner.load(path) for name, path in planners.items()}
    piles, config = [], None
    for shard in read_shards(args.shards):
        config = json.loads(shard.metadata["config"])
        trial, gripper = logged_settings(config)
        rule = descent_rule(trial)
        by_pile = defaultdict(list)
        for t in shard.trials:
            if t.get("grasp_source") == args.source and "depth" in shard.piles.get(t["pile_id"], {}):
                by_pile[t["pile_id"]].append(t)
        for pile_id, trials in by_pile.items():
            trials.sort(key=lambda t: int(t["trial_index"]))
            pile = shard.piles[pile_id]
            depth = np.ascontiguousarray(pile["depth"], dtype=np.float32)
            camera = camera_from_dict(pile["info"]["camera"])
            for name, planner in loaded.items():
                meta = planner.metadata
                if list(meta["image_hw_px"]) != list(depth.shape) or abs(meta["pixel_size_m"] - camera.pixel_size_m) > 1e-12:
                    raise WarpickError(f"{planners[name]}: made for {meta['image_hw_px']} px images of "
                                       f"{meta['pixel_size_m']} m pixels; {shard.path}'s are {list(depth.shape)} px "
                                       f"of {camera.pixel_size_m} m")
            points = heights_from_depth(depth, camera)
            passes = []
            for t in trials:
                scene = SimpleNamespace(gripper=gripper, tray=Tray(**pile["info"]["tray"]), opening_m=t["opening_m"])
                grasp = Grasp(t["x_m"], t["y_m"], t["yaw_rad"], t["opening_m"])
                clear = descent_blockage_m(points, grasp, scene, **rule) <= 0.0
                width_m, _ = closing_contacts(points, grasp, scene, **rule)
                passes.append(bool(clear and width_m <= NARROW_GRIP_SHARE * t["opening_m"]))
            passes = np.array(passes)
            keep = passes if args.checked and passes.any() else np.ones(len(trials), bool)
            trials = [t for t, k in zip(trials, keep) if k]
            if len(trials) < args.min_candidates:
                continue
            u, v, yaw = (np.array([t[k] for t in trials]) for k in ("u_px", "v_px", "yaw_rad"))
            piles.append({"ok": np.array([bool(t["success"]) for t in trials]),
                          "kind": [t["kind"] for t in trials], "checked_share": float(passes.mean()),
                          "p": {name: planner.score(depth, u, v, yaw) for name, planner in loaded.items()}})
    if not piles:
        raise WarpickError(f"no pile with {args.min_candidates}+ candidates aimed by {args.source!r} and its depth "
                           f"in {args.shards}")

    def share(k, n):
        return {"k": int(k), "n": int(n), "share": round(k / max(n, 1), 4),
                "ci95": [round(x, 4) for x in wilson_interval(int(k), int(n))]}

    n = len(piles)
    source = np.array([p["ok"][0] for p in piles])
    figures = {
        "shards": args.shards, "source": args.source, "checked": args.checked, "piles": n,
        "part_count": config.get("part_count"), "grasp_depth_m": rule["grasp_depth_m"],
        "candidates_per_pile": float(np.mean([len(p["ok"]) for p in piles])),
        "checked_share": float(np.mean([p["checked_share"] for p in piles])),
        "source_first": share(source.sum(), n),
        "any": share(sum(p["ok"].any() for p in piles), n),
        "mean": round(float(np.mean([p["ok"].mean() for p in piles])), 4),
        "source_auc": within_pile_auc([(-np.arange(len(p["ok"]), dtype=float), p["ok"]) for p in piles])[0],
        "planners": {},
    }
    print(f"{n} piles, {figures['candidates_per_pile']:.1f} candidates each aimed by {args.source}"
          f"{' that pass both checks' if args.checked else ''} ({figures['checked_share']:.2f} of them pass): "
          f"its first {source.sum()} / {n}, any {figures['any']['k']}, mean {figures['mean']:.3f}, "
          f"within-pile AUC of its order {figures['source_auc']:.3f}")
    for name in loaded:
        choice = np.array([p["ok"][int(np.argmax(p["p"][name]))] for p in piles])
        better, worse = int((choice & ~source).sum()), int((~choice & source).sum())
        auc, pairs = within_pile_auc([(p["p"][name], p["ok"]) for p in piles])
        fig = {"first": share(choice.sum(), n), "difference": round(float(choice.mean() - source.mean()), 4),
               "difference_ci95": [round(x, 4) for x in paired_bootstrap(choice, source)],
               "better": better, "worse": worse, "sign_p": sign_test_p(better, worse, significant=3),
               "within_pile_auc": round(auc, 4), "pairs": pairs}
        figures["planners"][name] = fig
        lo, hi = fig["difference_ci95"]
        print(f"{name}: first {choice.sum()} / {n} ({fig['first']['ci95'][0]:.2f}-{fig['first']['ci95'][1]:.2f}), "
              f"{fig['difference']:+.3f} ({lo:+.3f} to {hi:+.3f}) against {args.source}; better on {better}, worse on "
              f"{worse} (sign test p = {fig['sign_p']}); within-pile AUC {auc:.3f} on {pairs} pairs")
    print(json.dumps(figures))


if __name__ == "__main__":
    from warpick.errors import run_reporting_errors

    raise SystemExit(run_reporting_errors(main, prog=__file__.rsplit("/", 1)[-1]))
