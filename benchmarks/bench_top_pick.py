"""Precision at the top on held-out piles: which of a pile's proposed grasps a planner would act on.

A planner acts on its best-scored candidate, so what picks parts is whether that one succeeds.
Shards simulated with ``warpick simulate --policy P`` hold, for every pile, the policy's best
distinct candidates tried in order (``grasp_source``; say ``graspability``, or
``graspability+dc+gw``: the checked index's first choices), each simulated on the same settled
pile. So the first attempt any other ordering of them would have made is known: a comparison
paired by pile, free of the closed loop's noise. Per pile this compares the grasp each rule would
pick among those logged trials:

- ``graspability``: the source's own first choice (the first aimed trial);
- ``planner``: the aimed trial the planner scores highest (``Planner.score`` on the logged depth
  image at the trial's pixel and yaw), i.e. the planner ranking the source's proposals;
- ``any``: the share of piles where some aimed trial succeeded (what a perfect ranker reaches);
- ``mean``: the aimed trials' success (a random choice among them).

With ``--checked`` the proposals are only those that pass the descent and grip checks on the
logged depth (:func:`warpick.candidates.check_grasp`, the policies' own checks, by the run's
descent rule), where any does: what a planner with checked proposals (``evaluate
--checked-proposals``) chooses from.

Each share is over piles, with its 95 % Wilson interval. Also: the planner's AUC over every
proposal it scored and within piles (the share of a pile's (success, failure) pairs it orders
right, ties half; beside it the source's own order's), and its pick against the source's paired
by pile (the difference with a percentile bootstrap over piles, and an exact sign test on the
piles where only one succeeds). Usage::

    python benchmarks/bench_top_pick.py planner.pt 'test-w*.mcap' [--source graspability] [--top 16] [--checked]

Last line: one JSON object with the figures.
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from types import SimpleNamespace

import numpy as np


def within_pile_auc(piles: list[tuple[np.ndarray, np.ndarray]]) -> tuple[float, int]:
    """The share of (success, failure) pairs of one pile that the scores order right (ties half),
    over every pile's pairs: ``piles`` is [(scores [N], successes [N])]; (NaN, 0) without pairs."""
    right, pairs = 0.0, 0
    for scores, ok in piles:
        pos, neg = scores[ok], scores[~ok]
        right += (pos[:, None] > neg[None]).sum() + 0.5 * (pos[:, None] == neg[None]).sum()
        pairs += len(pos) * len(neg)
    return (float(right / pairs) if pairs else float("nan")), int(pairs)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("planner")
    parser.add_argument("shards", nargs="+")
    parser.add_argument("--source", default="graspability", help="the grasp_source of the proposals (graspability)")
    parser.add_argument("--top", type=int, default=16, help="the first N aimed trials of a pile are its proposals (16)")
    parser.add_argument("--checked", action="store_true",
                        help="only the proposals that pass the descent and grip checks, where any does")
    args = parser.parse_args()
    if args.top < 1:
        parser.error(f"--top must be at least 1, got {args.top}")

    from warpick.camera import camera_from_dict, heights_from_depth
    from warpick.errors import WarpickError
    from warpick.grasps import Grasp, descent_rule
    from warpick.log import read_shards
    from warpick.planner import Planner
    from warpick.candidates import check_grasp
    from warpick.replay import logged_settings
    from warpick.stats import roc_auc, sign_test_p, wilson_interval
    from warpick.tray import Tray

    planner = Planner.load(args.planner)
    picks = defaultdict(list)
    scored, scored_labels, per_pile, checked_share = [], [], [], []
    for shard in read_shards(args.shards):
        trial_config, gripper = logged_settings(json.loads(shard.metadata.get("config") or "{}"))
        rule = descent_rule(trial_config)
        by_pile = defaultdict(list)
        for trial in shard.trials:
            if trial.get("grasp_source") == args.source:
                by_pile[trial["pile_id"]].append(trial)
        for pile_id, trials in by_pile.items():
            pile = shard.piles.get(pile_id)
            if pile is None or "depth" not in pile:
                continue
            trials = sorted(trials, key=lambda t: t["trial_index"])[: args.top]
            if args.checked:
                points = heights_from_depth(pile["depth"], camera_from_dict(pile["info"]["camera"]))
                scene = SimpleNamespace(gripper=gripper, tray=Tray(**pile["info"]["tray"]))
                passes = []
                for t in trials:
                    scene.opening_m = t["opening_m"]
                    grasp = Grasp(t["x_m"], t["y_m"], t["yaw_rad"], t["opening_m"])
                    passes.append(all(check_grasp(points, grasp, scene, rule)))
                checked_share.append(float(np.mean(passes)))
                trials = [t for t, ok in zip(trials, passes) if ok] if any(passes) else trials
            labels = np.array([bool(t["success"]) for t in trials])
            meta, shape = planner.metadata, list(np.shape(pile["depth"]))
            if list(meta["image_hw_px"]) != shape:
                raise WarpickError(f"{args.planner}: made for {meta['image_hw_px']} px images; {shard.path}'s are "
                                   f"{shape} px")
            p = planner.score(pile["depth"], [t["u_px"] for t in trials], [t["v_px"] for t in trials],
                              [t["yaw_rad"] for t in trials])
            scored += list(p)
            scored_labels += list(labels)
            per_pile.append((p, labels))
            picks["graspability"].append(labels[0])
            picks["planner"].append(labels[int(np.argmax(p))])
            picks["any"].append(labels.any())
            picks["mean"].append(labels.mean())
    piles = len(picks["any"])
    if piles == 0:
        raise WarpickError(f"no trials aimed by {args.source!r} in {args.shards}")
    figures = {"planner": args.planner, "piles": piles, "proposals_per_pile": args.top, "source": args.source,
               "checked": args.checked, "mean_proposals": float(np.mean([len(ok) for _, ok in per_pile]))}
    if args.checked:
        figures["checked_share"] = float(np.mean(checked_share))
    for name in ("graspability", "planner", "any"):
        k = int(np.sum(picks[name]))
        figures[name] = {"successes": k, "piles": piles, "share": k / piles, "ci95": list(wilson_interval(k, piles))}
    figures["mean"] = {"share": float(np.mean(picks["mean"]))}
    figures["auc"] = {"value": round(roc_auc(scored, scored_labels), 3), "trials": len(scored),
                      "successes": int(np.sum(scored_labels))}
    auc, pairs = within_pile_auc(per_pile)
    source_auc, _ = within_pile_auc([(-np.arange(len(ok), dtype=float), ok) for _, ok in per_pile])
    figures["within_pile_auc"] = {"planner": round(auc, 4), "source_order": round(source_auc, 4), "pairs": pairs}
    mine, index = np.array(picks["planner"]), np.array(picks["graspability"])
    wins, losses = int((mine & ~index).sum()), int((~mine & index).sum())
    d = mine.astype(float) - index.astype(float)
    draw = np.random.default_rng(0).integers(0, piles, size=(10_000, piles))
    figures["paired"] = {"only_planner": wins, "only_graspability": losses, "sign_test_p": sign_test_p(wins, losses, significant=3),
                         "difference": float(d.mean()),
                         "difference_ci95": [float(x) for x in np.quantile(d[draw].mean(axis=1), [0.025, 0.975])]}
    print(f"{piles} piles, {figures['mean_proposals']:.1f} proposals each aimed by {args.source}"
          + (f" that pass both checks ({figures['checked_share']:.2f} of its first {args.top} do)" if args.checked else ""))
    for name in ("graspability", "planner", "any"):
        f = figures[name]
        print(f"{name:13s} {f['successes']:4d} / {piles} = {f['share']:.3f} ({f['ci95'][0]:.2f}-{f['ci95'][1]:.2f})")
    print(f"{'mean':13s} {figures['mean']['share']:.3f} (a random choice among the proposals)")
    lo, hi = figures["paired"]["difference_ci95"]
    print(f"AUC {figures['auc']['value']:.3f} over {len(scored)} proposals, within piles {auc:.3f} on {pairs} pairs "
          f"(the source's order {source_auc:.3f}); paired: {d.mean():+.3f} ({lo:+.3f} to {hi:+.3f}), {wins} piles only "
          f"the planner's pick succeeds, {losses} only the source's (sign test p = {figures['paired']['sign_test_p']})")
    print(json.dumps(figures))


if __name__ == "__main__":
    from warpick.errors import run_reporting_errors

    raise SystemExit(run_reporting_errors(main, prog=__file__.rsplit("/", 1)[-1]))
