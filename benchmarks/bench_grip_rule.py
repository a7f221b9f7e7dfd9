"""What the depth image says about a grip before it is tried: logged trials against the fingers' first contacts.

For each logged trial aimed by ``--source`` (say the ranker's ``cnn:planner+g16+dc`` of an
on-policy round), :func:`warpick.grasps.closing_contacts` reads from the pile's logged depth image
alone, with the run's descent rule and gripper, where the closing fingers would first meet the
visible surface: the grip width that predicts and how steep the surface is there (the gentler of
the two contacts). Printed: the predicted width against the logged grip opening (trials that closed
on something), and the logged success and miss shares by width and by steepness, with 95 % Wilson
intervals.

Then, per pile, a choice without simulation: each pile's trials of the source in their logged order
(trial index: the policy's own order of its distinct candidates, best first) are the candidates, and
the rule ``steepness >= --min-steepness-deg`` (and ``width <= --max-width-mm``, if given) picks the
first that passes (the first of all when none does). Its logged outcome is set beside the source's
own first choice on the same pile: paired counts and a two-sided sign test. Every candidate was
simulated on the same settled pile, so this is the first attempt each rule would have made. Usage::

    python benchmarks/bench_grip_rule.py 'prepick79-w*.mcap' --source cnn:planner+g16+dc [--min-steepness-deg 75]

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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("shards", nargs="+")
    parser.add_argument("--source", required=True, help="the grasp_source of the trials (e.g. cnn:planner+g16+dc)")
    parser.add_argument("--min-steepness-deg", type=float, default=75.0)
    parser.add_argument("--max-width-mm", type=float, default=None)
    args = parser.parse_args()
    if not 0.0 <= args.min_steepness_deg <= 90.0:
        parser.error(f"--min-steepness-deg must be an angle in [0, 90], got {args.min_steepness_deg:g}")

    from scipy.stats import binomtest

    from warpick.camera import camera_from_dict, heights_from_depth
    from warpick.errors import WarpickError
    from warpick.grasps import Grasp, closing_contacts, descent_rule
    from warpick.log import read_shards
    from warpick.replay import logged_settings
    from warpick.stats import wilson_interval
    from warpick.tray import Tray

    rows, piles, config = [], defaultdict(list), None
    for shard in read_shards(args.shards):
        config = json.loads(shard.metadata["config"])
        trial, gripper = logged_settings(config)
        rule = descent_rule(trial)
        points = {}
        for t in shard.trials:
            pile = shard.piles.get(t["pile_id"], {})
            if t.get("grasp_source") != args.source or "depth" not in pile:
                continue
            if t["pile_id"] not in points:
                points[t["pile_id"]] = heights_from_depth(pile["depth"], camera_from_dict(pile["info"]["camera"]))
            scene = SimpleNamespace(gripper=gripper, tray=Tray(**pile["info"]["tray"]), opening_m=t["opening_m"])
            width, steep = closing_contacts(points[t["pile_id"]], Grasp(t["x_m"], t["y_m"], t["yaw_rad"], t["opening_m"]),
                                            scene, **rule)
            row = {"kind": t["kind"], "success": bool(t["success"]), "grip_m": float(t["grip_opening_m"]),
                   "width_m": width, "steepness_deg": float(np.degrees(steep))}
            rows.append(row)
            piles[(str(shard.path), t["pile_id"])].append((int(t["trial_index"]), row))
    if not rows:
        raise WarpickError(f"no trials aimed by {args.source!r} with their pile's depth in {args.shards}")

    def share(k, n):
        return {"k": int(k), "n": int(n), "share": k / max(n, 1), "ci95": list(wilson_interval(int(k), int(n)))}

    width = np.array([r["width_m"] for r in rows])
    steep = np.array([r["steepness_deg"] for r in rows])
    grip = np.array([r["grip_m"] for r in rows])
    ok = np.array([r["success"] for r in rows])
    miss = np.array([r["kind"] == "miss" for r in rows])
    closed = np.isfinite(width) & (grip > 0.005)

    def bins(values, edges):
        return [{"range": [lo, hi], "success": share(ok[m].sum(), m.sum()), "miss": share(miss[m].sum(), m.sum())}
                for lo, hi in zip(edges[:-1], edges[1:]) for m in [(values >= lo) & (values < hi)] if m.any()]

    def passes(r):
        return r["steepness_deg"] >= args.min_steepness_deg and (
            args.max_width_mm is None or (np.isfinite(r["width_m"]) and r["width_m"] <= args.max_width_mm / 1000.0))

    own, ruled = [], []
    for trials in piles.values():
        trials.sort(key=lambda x: x[0])
        candidates = [r for _, r in trials]
        own.append(candidates[0]["success"])
        ruled.append(next((r for r in candidates if passes(r)), candidates[0])["success"])
    own, ruled = np.array(own), np.array(ruled)
    better, worse = int((ruled & ~own).sum()), int((~ruled & own).sum())
    figures = {
        "shards": args.shards, "source": args.source, "trials": len(rows), "piles": len(piles),
        "part_count": config.get("part_count"), "grasp_depth_m": rule["grasp_depth_m"],
        "width_vs_grip": {"trials": int(closed.sum()),
                          "median_abs_diff_m": float(np.median(np.abs(width - grip)[closed])) if closed.any() else None,
                          "correlation": float(np.corrcoef(width[closed], grip[closed])[0, 1]) if closed.sum() > 2 else None},
        "by_width_mm": bins(np.nan_to_num(width, nan=0.0) * 1000.0, [0, 10, 20, 30, 40, 50, 70]),
        "by_steepness_deg": bins(np.nan_to_num(steep, nan=0.0), [0, 30, 45, 60, 75, 90.01]),
        "rule": {"min_steepness_deg": args.min_steepness_deg, "max_width_mm": args.max_width_mm},
        "first_choice": {"source": share(own.sum(), len(own)), "rule": share(ruled.sum(), len(ruled)),
                         "better": better, "worse": worse,
                         "sign_p": float(binomtest(better, better + worse).pvalue) if better + worse else None},
    }
    w = figures["width_vs_grip"]
    print(f"{len(rows)} trials aimed by {args.source} on {len(piles)} piles; predicted width vs logged grip "
          f"({w['trials']} closed on something): median |difference| {1000 * (w['median_abs_diff_m'] or 0):.1f} mm, "
          f"correlation {w['correlation'] or float('nan'):.2f}")
    for name, unit in (("by_width_mm", "mm"), ("by_steepness_deg", "deg")):
        for b in figures[name]:
            s, m = b["success"], b["miss"]
            print(f"{name[3:-len(unit) - 1]:9s} {b['range'][0]:g}-{b['range'][1]:g} {unit}: {s['n']:5d} trials, success "
                  f"{s['share']:.2f} ({s['ci95'][0]:.2f}-{s['ci95'][1]:.2f}), miss {m['share']:.2f}")
    f = figures["first_choice"]
    print(f"first choice per pile: {args.source} {f['source']['k']} / {f['source']['n']}, the rule "
          f"{f['rule']['k']} / {f['rule']['n']} ({f['rule']['ci95'][0]:.2f}-{f['rule']['ci95'][1]:.2f}); "
          f"better on {better}, worse on {worse} (sign test p = {f['sign_p'] if f['sign_p'] is None else round(f['sign_p'], 3)})")
    print(json.dumps(figures))


if __name__ == "__main__":
    from warpick.errors import run_reporting_errors

    raise SystemExit(run_reporting_errors(main, prog=__file__.rsplit("/", 1)[-1]))
