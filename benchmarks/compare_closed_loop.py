"""Pair closed-loop runs kept in stores: policies run under other settings, on their common trays.

Run:  .venv/bin/python benchmarks/compare_closed_loop.py NAME=STORE:POLICY NAME=STORE:POLICY ... [--trays N]

``bench_closed_loop.py`` pairs the policies of one run. Runs made under other trial settings
(``--grasp-depth-mm``), by another build of the code or in another folder keep their trays in other
stores (``--store``), where one run cannot pair them. Each ``NAME=STORE:POLICY`` names the runs of
the policy ``POLICY`` (its name in the evaluation's table, e.g. ``graspability+dc`` or a planner's
``NAME``) kept in the store folder ``STORE``. They are compared on the trays all of them ran (the
first ``--trays`` of those, by index), which must be the same bins (their pile seeds are checked).
Prints the common trays' pile statistics before their first pick (where the stores kept them),
a table row per run (successes per attempt, first attempt, clearance, each with its 95 %
Wilson interval, and the failures by kind), every later run against every earlier one paired by
tray, and, last, one JSON line with the same figures.
"""

from __future__ import annotations

import argparse
import json


def _spec(text: str) -> tuple[str, str, str]:
    name, sep, rest = text.partition("=")
    store, colon, policy = rest.rpartition(":")
    if not (sep and colon and name and store and policy):
        raise argparse.ArgumentTypeError(f"expected NAME=STORE:POLICY, got {text!r}")
    return name, store, policy


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=_spec, metavar="NAME=STORE:POLICY")
    parser.add_argument("--trays", type=int, default=None, help="compare the first N common trays (default: all)")
    args = parser.parse_args()
    if len(args.runs) < 2:
        parser.error("give at least two runs to compare")
    if len({name for name, _, _ in args.runs}) != len(args.runs):
        parser.error("give each run its own NAME")
    if args.trays is not None and args.trays < 1:
        parser.error(f"--trays must be >= 1, got {args.trays}")

    from warpick.errors import WarpickError
    from warpick.evaluate import describe_tray_piles, stored_tray_runs, tray_pile_statistics
    from warpick.metrics import compare_policies, describe_comparison, tray_metrics

    stored = {}
    for name, store, policy in args.runs:
        stored[name] = stored_tray_runs(store, policy)
    common = sorted(set.intersection(*(set(r) for r in stored.values())))
    if not common:
        raise WarpickError("the runs have no tray in common: " + "; ".join(
            f"{name}: trays {min(r)}-{max(r)}" for name, r in stored.items()))
    common = common[:args.trays]
    first_name = next(iter(stored))
    for name, runs in stored.items():
        differ = [i for i in common if runs[i].pile_seed != stored[first_name][i].pile_seed]
        if differ:
            raise WarpickError(f"{name} and {first_name} ran other bins as tray {differ[0]} (pile seeds "
                               f"{runs[differ[0]].pile_seed} and {stored[first_name][differ[0]].pile_seed}): "
                               "not the same trays, so they cannot be paired")
    piles = tray_pile_statistics([[runs[i] for i in common] for runs in stored.values()], len(common))
    figures = {"trays": len(common), "tray_indices": [common[0], common[-1]], "piles": piles, "runs": {}, "paired": {}}
    print(f"{len(common)} common trays ({common[0]}-{common[-1]})")
    print(describe_tray_piles(piles))
    print("| run | successes / attempts | per attempt (95 %) | first attempt (95 %) | clearance (95 %) | failures |")
    print("|---|---|---|---|---|---|")
    for (name, store, policy), runs in zip(args.runs, stored.values()):
        trays = [runs[i] for i in common]
        types = max((len(r.type_counts) for r in trays), default=0)
        m = tray_metrics(trays, [f"type{k}" for k in range(types)])
        share, first, clear = (m["intervals"][k] for k in ("successes_per_attempt", "first_attempt_success", "clearance"))
        cell = lambda d: f"{d['value']:.3f} ({d['ci95'][0]:.3f}–{d['ci95'][1]:.3f})"  # noqa: E731
        failures = ", ".join(f"{k} {v}" for k, v in sorted(m["failures"].items(), key=lambda kv: -kv[1]))
        print(f"| {name} | {m['successes']} / {m['attempts']} | {cell(share)} | {cell(first)} | {cell(clear)} | {failures} |")
        figures["runs"][name] = {"store": store, "policy": policy, "attempts": m["attempts"], "successes": m["successes"],
                                 "successes_per_attempt": share, "first_attempt_success": first, "clearance": clear,
                                 "failures": m["failures"], "ended": m["ended"]}
    names = list(stored)
    for j, later in enumerate(names):
        for earlier in names[:j]:
            pair = f"{later} vs {earlier}"
            comparison = compare_policies([stored[earlier][i] for i in common], [stored[later][i] for i in common])
            print(describe_comparison(pair, comparison))
            figures["paired"][pair] = comparison
    print(json.dumps(figures))


if __name__ == "__main__":
    from warpick.errors import run_reporting_errors

    raise SystemExit(run_reporting_errors(main, prog=__file__.rsplit("/", 1)[-1]))
