"""The closed-loop benchmark: policies picking default stacked bins until empty, with intervals.

Run:  .venv/bin/python benchmarks/bench_closed_loop.py [--trays 50] [--attempts 10] [--workers 2]
          [--planner NAME=planner.pt ...] [--baselines random top_most graspability graspability+dc] [--part-set heldout]
          [--grasp-depth-mm 15]

Every policy faces the same ``--trays`` seeded default bins of the four demo parts (77 parts:
about 47 % of them resting on others, 70 % of the floor covered), or with ``--part-set heldout``
of the four held-out parts (``data/heldout``: spur gear, hex bolt, U-channel, flanged spacer;
made for this project and never tuned on, so a planner trained on the demo parts meets them
for the first time), simulated with the
high-fidelity reference geometry, and picks until a tray is empty, after 3 failures in a row,
or after ``--attempts`` picks (``warpick evaluate``). Finished tasks are kept in ``--store``
(default ``out/bench/closed-loop-store``): a stopped or killed run, rerun with the same
arguments, goes on from what it finished; a planner added later faces the same trays without
the baselines being run again; more trays add to those already run. A change of warpick's code
runs everything again. Prints the evaluation's table, then, last, one JSON line: per policy,
successes per attempt, first-attempt success and clearance with their 95 % Wilson intervals
(and, for the two that pool a tray's attempts or parts, the interval with whole trays
resampled), attempts, failures by kind, decision time, the parts picked by type and the success
per attempt by the type aimed at, and the core-seconds it took; and every
two policies compared paired by tray (``paired``: the difference in successes per attempt with
its paired bootstrap interval, and sign tests on parts picked and on first attempts).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
os.environ.setdefault("WARP_CACHE_PATH", str(ROOT / ".cache" / "warp"))

PART_SETS = {"demo": ("parts", ["hex_prism", "hex_nut", "l_bracket", "pipe_tee"]),
             "heldout": ("heldout", ["spur_gear", "hex_bolt", "u_channel", "flanged_spacer"])}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trays", type=int, default=50)
    parser.add_argument("--trays-per-run", type=int, default=2)
    parser.add_argument("--attempts", type=int, default=10)
    parser.add_argument("--workers", type=int, default=2, help="processes (one per core)")
    parser.add_argument("--baselines", nargs="*", default=["random", "top_most", "graspability"])
    parser.add_argument("--planner", action="append", default=[], metavar="[NAME=]planner.pt")
    parser.add_argument("--proposals", type=int, nargs="+", default=[0], metavar="N",
                        help="planners score the graspability index's N best distinct candidates (0: their grid)")
    parser.add_argument("--descent-check", nargs="+", choices=["off", "on"], default=["off"],
                        help="on: planners skip candidates whose descent the depth shows blocked; both: each once each")
    parser.add_argument("--grip-check", nargs="+", choices=["off", "on"], default=["off"],
                        help="on: planners prefer candidates whose predicted grip is at most half the opening")
    parser.add_argument("--checked-proposals", action="store_true",
                        help="planners re-rank the index's best distinct candidates that pass the checks")
    parser.add_argument("--store", type=Path, default=ROOT / "out" / "bench" / "closed-loop-store")
    parser.add_argument("--seed", type=int, default=1000)
    parser.add_argument("--grasp-depth-mm", type=float, metavar="D",
                        help="finger tips' target below the surface at the grasp point (15); the planners' must match")
    parser.add_argument("--part-set", choices=sorted(PART_SETS), default="demo",
                        help="the demo parts (data/parts) or the held-out ones (data/heldout)")
    args = parser.parse_args()

    from warpick.cli import main as warpick

    folder, names = PART_SETS[args.part_set]
    parts = [str(ROOT / "data" / folder / f"{name}.obj") for name in names]
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "loop.json"
        argv = ["evaluate", "--parts", *parts, "--trays", str(args.trays), "--trays-per-run", str(args.trays_per_run),
                "--workers", str(args.workers), "--attempts", str(args.attempts), "--seed", str(args.seed),
                "--store", str(args.store), "--out", str(out), "--baselines", *args.baselines]
        if args.grasp_depth_mm is not None:
            argv += ["--grasp-depth-mm", str(args.grasp_depth_mm)]
        for spec in args.planner:
            argv += ["--planner", spec]
        if args.planner:
            argv += ["--proposals", *map(str, args.proposals), "--descent-check", *args.descent_check,
                     "--grip-check", *args.grip_check] + (["--checked-proposals"] if args.checked_proposals else [])
        code = warpick(argv)
        if code != 0:
            sys.exit(code)
        metrics = json.loads(out.read_text())
    figures = {
        "part_set": args.part_set, "parts": names, "trays": args.trays, "attempts_per_tray": args.attempts, "seed": args.seed,
        "proxy": metrics["config"]["proxy"], "part_count": metrics["config"]["part_count"], "piles": metrics["piles"],
        "grasp_depth_m": metrics["config"]["trial"]["grasp_depth_m"],
        "policies": {name: {**{k: m["intervals"][k] for k in ("successes_per_attempt", "first_attempt_success",
                                                               "clearance")},
                            "attempts": m["attempts"], "failures": m["failures"], "ended": m["ended"],
                            "settle_retries": m["settle_retries"], "decision_s_per_attempt": m["decision_s_per_attempt"],
                            "picked_by_type": m["picked_by_type"], "success_by_aimed_type": m["success_by_aimed_type"],
                            "success_by_attempt": m.get("success_by_attempt"),
                            "success_by_score": m.get("success_by_score"),
                            "core_s": m["wall_s"]}
                     for name, m in metrics["policies"].items()},
        "paired": metrics["paired"],
    }
    print(json.dumps(figures))


if __name__ == "__main__":
    from warpick.errors import run_reporting_errors

    raise SystemExit(run_reporting_errors(main, prog=__file__.rsplit("/", 1)[-1]))
