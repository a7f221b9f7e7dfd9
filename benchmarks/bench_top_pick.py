"""Precision at the top on held-out piles: which of a pile's proposed grasps a planner would act on.

A planner acts on its best-scored candidate, so what picks parts is whether that one succeeds.
Shards simulated with ``warpick simulate --policy graspability`` hold, for every pile, the
graspability index's best distinct candidates tried in order (``grasp_source``), each with its
label. Per pile this compares the grasp each rule would pick among those logged trials:

- ``graspability``: the index's own first choice (the first aimed trial);
- ``planner``: the aimed trial the planner scores highest (``Planner.score`` on the logged depth
  image at the trial's pixel and yaw), i.e. the planner ranking the index's proposals;
- ``any``: the share of piles where some aimed trial succeeded (what a perfect ranker reaches);
- ``mean``: the aimed trials' success (a random choice among them).

Each share is over piles, with its 95 % Wilson interval. Also: the planner's AUC over every
proposal it scored (how well it orders successes above failures), and its pick against the
index's paired by pile (an exact sign test on the piles where only one succeeds). Usage::

    python benchmarks/bench_top_pick.py planner.pt 'test-w*.mcap' [--source graspability] [--top 16]

Last line: one JSON object with the figures.
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict

import numpy as np


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("planner")
    parser.add_argument("shards", nargs="+")
    parser.add_argument("--source", default="graspability", help="the grasp_source of the proposals (graspability)")
    parser.add_argument("--top", type=int, default=16, help="the first N aimed trials of a pile are its proposals (16)")
    args = parser.parse_args()

    from warpick.errors import WarpickError
    from warpick.stats import roc_auc, sign_test_p, wilson_interval
    from warpick.log import read_shards
    from warpick.planner import Planner

    planner = Planner.load(args.planner)
    picks = defaultdict(list)
    scored, scored_labels = [], []
    for shard in read_shards(args.shards):
        by_pile = defaultdict(list)
        for trial in shard.trials:
            if trial.get("grasp_source") == args.source:
                by_pile[trial["pile_id"]].append(trial)
        for pile_id, trials in by_pile.items():
            pile = shard.piles.get(pile_id)
            if pile is None or "depth" not in pile:
                continue
            trials = sorted(trials, key=lambda t: t["trial_index"])[: args.top]
            labels = np.array([bool(t["success"]) for t in trials])
            p = planner.score(pile["depth"], [t["u_px"] for t in trials], [t["v_px"] for t in trials],
                              [t["yaw_rad"] for t in trials])
            scored += list(p)
            scored_labels += list(labels)
            picks["graspability"].append(labels[0])
            picks["planner"].append(labels[int(np.argmax(p))])
            picks["any"].append(labels.any())
            picks["mean"].append(labels.mean())
    piles = len(picks["any"])
    if piles == 0:
        raise WarpickError(f"no trials aimed by {args.source!r} in {args.shards}")
    figures = {"planner": args.planner, "piles": piles, "proposals_per_pile": args.top, "source": args.source}
    for name in ("graspability", "planner", "any"):
        k = int(np.sum(picks[name]))
        figures[name] = {"successes": k, "piles": piles, "share": k / piles, "ci95": list(wilson_interval(k, piles))}
    figures["mean"] = {"share": float(np.mean(picks["mean"]))}
    figures["auc"] = {"value": round(roc_auc(scored, scored_labels), 3), "trials": len(scored),
                      "successes": int(np.sum(scored_labels))}
    mine, index = np.array(picks["planner"]), np.array(picks["graspability"])
    wins, losses = int((mine & ~index).sum()), int((~mine & index).sum())
    figures["paired"] = {"only_planner": wins, "only_graspability": losses, "sign_test_p": sign_test_p(wins, losses, significant=3)}
    for name in ("graspability", "planner", "any"):
        f = figures[name]
        print(f"{name:13s} {f['successes']:4d} / {piles} = {f['share']:.3f} ({f['ci95'][0]:.2f}-{f['ci95'][1]:.2f})")
    print(f"{'mean':13s} {figures['mean']['share']:.3f} (a random choice among the proposals)")
    print(f"AUC {figures['auc']['value']:.3f} over {len(scored)} proposals; paired: {wins} piles only the planner's "
          f"pick succeeds, {losses} only the index's (sign test p = {figures['paired']['sign_test_p']})")
    print(json.dumps(figures))


if __name__ == "__main__":
    from warpick.errors import run_reporting_errors

    raise SystemExit(run_reporting_errors(main, prog=__file__.rsplit("/", 1)[-1]))
