"""How repeatable a trial's label is: logged trials run again, exactly and with the grasp jittered.

A ranker can only pick what is predictable. Each logged trial aimed by ``--source`` (the
graspability index's proposals of ``warpick simulate --policy graspability``) in the first
``--piles`` piles of the shards is run again on its own settled pile, with the run's collision
geometry and trial settings (near-only, as logged; ``--every-part`` simulates every part):

- once with its own grasp: ``exact`` is the share whose label comes back (with ``--every-part``,
  the logged near-only labels' agreement with full simulation);
- ``--repeats`` times with the grasp moved by a random offset (normal, ``--jitter-mm`` per axis
  and ``--jitter-deg`` in yaw; far below the planner's grid pitch and any real robot's error):
  ``stable`` is the share of trials whose every jittered run gives the logged label, and
  ``mixed`` the share whose jittered runs disagree among themselves.

Per pile, with the jittered runs split in halves, a ranker that knew each proposal's success
frequency (measured on the first half) is scored on the second half: ``oracle`` is what the
best possible ranker of these proposals reaches when grasps land with that error, beside the
index's own first choice and a random proposal on the same half. Shares of trials have their
95 % Wilson intervals; the per-pile figures a percentile bootstrap interval over piles. Usage::

    python benchmarks/bench_label_noise.py 'test-w*.mcap' [--piles 24] [--repeats 4] [--jitter-mm 1]
        [--proxy reference] [--grasp-depth-mm 25] [--runs-out runs.json]

``--proxy`` runs the trials again with another collision geometry than the logged run's (say the
reference geometry, the closed loop's, for trials logged with boxes; from the logged poses, so
parts settled on boxes start up to the boxes' phantom gap above their supports): then ``exact``
is how many logged labels carry over, printed apart for the logged successes and failures, with
the index's first choice run again. ``--grasp-depth-mm`` runs them again with the finger tips'
target that far below the surface at the grasp point instead of the logged run's
(``TrialConfig.grasp_depth_m``): which logged failures a deeper (or shallower) descent turns into
successes, by the logged kind (``miss``: nothing lifted), and which successes it costs. ``--repeats 0`` runs only the exact grasps. ``--runs-out``
writes every trial's labels (pile id, trial index, logged, run again) for analyses of their own.

Last line: one JSON object with the figures.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time
import zlib
from collections import defaultdict
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
os.environ.setdefault("WARP_CACHE_PATH", str(ROOT / ".cache" / "warp"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("shards", nargs="+")
    parser.add_argument("--source", default="graspability", help="the grasp_source of the trials (graspability)")
    parser.add_argument("--piles", type=int, default=24, help="the first N piles that have such trials")
    parser.add_argument("--repeats", type=int, default=4, help="jittered runs per trial (even: split in halves)")
    parser.add_argument("--jitter-mm", type=float, default=1.0)
    parser.add_argument("--jitter-deg", type=float, default=2.0)
    parser.add_argument("--worlds", type=int, default=16)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--every-part", action="store_true", help="simulate every part (default: near-only, as logged)")
    parser.add_argument("--proxy", choices=("boxes", "refined", "hulls", "reference"), default=None,
                        help="collision geometry of the runs again (default: the logged run's); another one measures "
                        "how the logged labels carry over to it")
    parser.add_argument("--grasp-depth-mm", type=float, default=None,
                        help="finger tips' target this far [mm] below the surface at the grasp point in the runs again "
                        "(default: the logged run's); another depth measures how the logged labels carry over to it")
    parser.add_argument("--runs-out", type=Path, default=None, metavar="FILE.json",
                        help="also write every trial's runs: pile id, trial index, logged label, labels run again")
    args = parser.parse_args()
    if args.repeats < 0 or args.repeats % 2:
        parser.error(f"--repeats must be even and >= 0 (0: the exact runs only), got {args.repeats}")
    if args.grasp_depth_mm is not None and not args.grasp_depth_mm >= 0.0:
        parser.error(f"--grasp-depth-mm must be a depth >= 0 below the surface, got {args.grasp_depth_mm:g}")

    from warpick.errors import WarpickError
    from warpick.grasps import check_grasp_depth
    from warpick.stats import wilson_interval
    from warpick.log import read_shards
    from warpick.mesh import DEFAULT_DENSITY_KG_M3, load_part
    from warpick.replay import jittered_grasps, logged_settings, replay_trials

    meta, keys = None, set()  # the run's metadata; the ids of the first --piles piles with such trials
    for shard in read_shards(args.shards):
        meta = meta or shard.metadata
        for t in shard.trials:
            if t.get("grasp_source") == args.source and len(keys) < args.piles:
                keys.add(t["pile_id"])
    if meta is None:
        raise WarpickError(f"no shards in {args.shards}")
    config = json.loads(meta["config"])  # a shard's metadata values are JSON text
    parts = [load_part(p["source"] if Path(p["source"]).is_absolute() else ROOT / p["source"], name=p["name"],
                       density_kg_m3=p.get("density_kg_m3", DEFAULT_DENSITY_KG_M3))  # as logged
             for p in json.loads(meta["parts"])]

    def variants(t: dict) -> list[dict]:
        rng = np.random.default_rng([args.seed, zlib.crc32(str(t["pile_id"]).encode()), int(t["trial_index"])])
        if not args.repeats:
            return [t]
        return [t] + jittered_grasps(t, rng, args.repeats, position_sd_m=args.jitter_mm / 1000.0,
                                     yaw_sd_rad=float(np.radians(args.jitter_deg)))

    start = time.perf_counter()
    proxy = args.proxy or config["proxy"]
    trial, gripper = logged_settings(config)  # the logged run's
    if args.every_part:
        trial = dataclasses.replace(trial, near_margin_m=None)
    if args.grasp_depth_mm is not None:
        trial = dataclasses.replace(trial, grasp_depth_m=args.grasp_depth_mm / 1000.0)
    check_grasp_depth(trial.grasp_depth_m, gripper)
    runs = replay_trials(args.shards, parts, proxy=proxy, worlds=args.worlds, gripper=gripper,
                         select=lambda t: t.get("grasp_source") == args.source and t["pile_id"] in keys,
                         trial=trial, variants=variants)
    wall_s = time.perf_counter() - start
    k = 1 + args.repeats
    trials = [(runs[i][0], np.array([ok for _, ok in runs[i : i + k]])) for i in range(0, len(runs), k)]
    if not trials:
        raise WarpickError(f"no trials aimed by {args.source!r} in {args.shards}")
    n = len(trials)
    logged = np.array([bool(t["success"]) for t, _ in trials])
    again = np.array([bool(r[0]) for _, r in trials])
    share = lambda k_, n_: {"k": int(k_), "n": int(n_), "share": k_ / max(n_, 1), "ci95": list(wilson_interval(int(k_), n_))}  # noqa: E731
    by_pile = defaultdict(list)
    for t, r in trials:
        by_pile[t["pile_id"]].append((t["trial_index"], r))
    for pile in by_pile.values():
        pile.sort(key=lambda x: x[0])
    figures = {
        "shards": args.shards, "source": args.source, "logged_proxy": config["proxy"], "proxy": proxy,
        "part_count": config.get("part_count"), "parts": [p.name for p in parts], "piles": len(by_pile), "trials": n,
        "repeats": args.repeats, "jitter_mm": args.jitter_mm, "jitter_deg": args.jitter_deg, "every_part": args.every_part,
        "logged_success": share(logged.sum(), n), "exact": share((logged == again).sum(), n),
        "again_success": share(again.sum(), n),
        # how the logged labels carry over, by class
        "logged_successes_failing": share((logged & ~again).sum(), logged.sum()),
        "logged_failures_succeeding": share((~logged & again).sum(), (~logged).sum()),
        "grasp_depth_m": trial.grasp_depth_m, "logged_grasp_depth_m": config.get("trial", {}).get("grasp_depth_m"),
        # the index's first choice on each pile, run again
        "first_choice_again": share(sum(bool(first_runs[0]) for (_, first_runs), *_ in by_pile.values()), len(by_pile)),
        "wall_s": round(wall_s, 1), "trials_run": len(runs),
    }
    names = ["logged_success", "exact", "again_success", "logged_successes_failing", "logged_failures_succeeding",
             "first_choice_again"]
    kinds = np.array([t["kind"] for t, _ in trials])
    figures["logged_kind_succeeding"] = {str(kind): share((again & (kinds == kind)).sum(), (kinds == kind).sum())
                                         for kind in sorted(set(kinds)) if kind != "success"}
    names += [f"logged {kind} succeeding" for kind in figures["logged_kind_succeeding"]]
    if args.repeats:
        jittered = [(t, r[1:]) for t, r in trials]
        figures["stable"] = share(sum(bool((r == bool(t["success"])).all()) for t, r in jittered), n)
        figures["mixed"] = share(sum(bool(r.any() and not r.all()) for _, r in jittered), n)
        names += ["stable", "mixed"]
        half = args.repeats // 2
        picks = defaultdict(list)
        for pile in by_pile.values():
            known = np.array([r[1 : 1 + half].mean() for _, r in pile])
            later = np.array([r[1 + half :].mean() for _, r in pile])
            picks["oracle"].append(later[int(np.argmax(known))])
            picks["graspability"].append(later[0])
            picks["random"].append(later.mean())
        # Per pile, the chosen proposal's success over the second half's runs; mean over piles
        # with a percentile bootstrap interval over piles (a pile's runs are not independent).
        figures["second_half"] = {name: _mean_ci(v, args.seed) for name, v in picks.items()}
    if args.runs_out is not None:
        args.runs_out.write_text(json.dumps([{"pile_id": t["pile_id"], "trial_index": int(t["trial_index"]),
                                              "logged": bool(t["success"]), "again": [bool(x) for x in r]}
                                             for t, r in trials]))
    print(f"{n} trials of {len(by_pile)} piles logged with {config['proxy']}, run again with {proxy}, "
          f"finger tips {trial.grasp_depth_m * 1000:g} mm below the surface; "
          f"{args.repeats} jittered runs each ({args.jitter_mm:g} mm, {args.jitter_deg:g} deg), {len(runs)} runs in {wall_s:.0f} s")
    for name in names:
        f = figures[name] if name in figures else figures["logged_kind_succeeding"][name.split()[1]]
        print(f"{name:28s} {f['k']:5d} / {f['n']:5d} = {f['share']:.3f} ({f['ci95'][0]:.2f}-{f['ci95'][1]:.2f})")
    for name, f in figures.get("second_half", {}).items():
        print(f"{name + ' pick':28s} {f['mean']:.3f} ({f['ci95'][0]:.2f}-{f['ci95'][1]:.2f}) per pile, jittered runs")
    print(json.dumps(figures))


def _mean_ci(values, seed: int, resamples: int = 2000) -> dict:
    """Mean of per-pile values and its 95 % percentile bootstrap interval over piles."""
    v = np.asarray(values, dtype=float)
    rng = np.random.default_rng(seed)
    means = v[rng.integers(0, len(v), (resamples, len(v)))].mean(axis=1)
    return {"mean": float(v.mean()), "ci95": [float(np.quantile(means, 0.025)), float(np.quantile(means, 0.975))],
            "piles": len(v)}


if __name__ == "__main__":
    from warpick.errors import run_reporting_errors

    raise SystemExit(run_reporting_errors(main, prog=__file__.rsplit("/", 1)[-1]))
