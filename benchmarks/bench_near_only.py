"""Do labels from near-only simulation agree with simulating every part?

Run:  .venv/bin/python benchmarks/bench_near_only.py [--piles 16] [--trials-per-pile 32]

Settles the same default stacked bins of the five-part mix once (the default fill: 74 parts),
then runs every trial twice from the same settled state: with the default ``TrialConfig`` (far
parts parked, woken parts that come to rest sleep again, a trial that holds nothing ends once it
is decided) and with a reference. ``--reference every_part`` (the default) only simulates every
part (``near_margin_m=None``); ``--reference plain`` takes every shortcut away: every part, woken
parts stay awake, the whole lift and hold; ``--reference settle_gap`` keeps the shortcuts and finds
contacts within the settle's 5 mm gap instead of the trials' 2 mm (``contact_gap_m=None``);
``--reference default`` keeps the default trials, for comparing a coarser physics step alone.
``--dt-ms``, ``--iterations`` and ``--relaxation`` step the first run (not the reference, nor the
settle) with another ``SolverConfig`` (default 2 ms, 60 XPBD iterations, contact relaxation 1.5); ``--reference-iterations`` steps the
reference with that many XPBD iterations, ``--reference-relaxation`` at that contact relaxation
(``--reference default --reference-iterations 120 --reference-relaxation 0.8``: how far the default
trials' labels are from a better converged solver's). Prints, last, one JSON line: the share
of trials whose success label and kind agree, and the speed of each. The issue's bar: labels agree
on >= 98 %.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
os.environ.setdefault("WARP_CACHE_PATH", str(ROOT / ".cache" / "warp"))

PARTS = ["hex_prism", "elliptic_cylinder", "l_bracket", "hex_nut", "pipe_tee"]


def _left_out_movers(full_result, kept, pile, moved_m: float = 0.002) -> dict:
    """Parts the near-only rule parked that moved more than ``moved_m`` in the full simulation."""
    import numpy as np

    shift = np.linalg.norm(full_result.final_poses[:, :3] - pile.poses[:, :3], axis=1)
    moved = (shift > moved_m) & ~kept
    if pile.present is not None:
        moved &= pile.present
    return {"left_out_moved": int(moved.sum()), "left_out_max_shift_m": round(float(shift[moved].max(initial=0.0)), 4),
            "kept": int(kept.sum())}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--piles", type=int, default=16)
    parser.add_argument("--trials-per-pile", type=int, default=32)
    parser.add_argument("--fill", type=float, default=None, help="fill level (default: warpick's default)")
    parser.add_argument("--reference", choices=("every_part", "plain", "settle_gap", "default"), default="every_part",
                        help="what the default trials are compared with (see the module docstring)")
    parser.add_argument("--dt-ms", type=float, default=None, help="physics step of the first run [ms] (2)")
    parser.add_argument("--iterations", type=int, default=None, help="XPBD iterations of the first run (default: SolverConfig's, 60)")
    parser.add_argument("--relaxation", type=float, default=None,
                        help="XPBD contact relaxation of the first run (default: SolverConfig's)")
    parser.add_argument("--reference-iterations", type=int, default=None,
                        help="XPBD iterations of the reference run (the default SolverConfig's)")
    parser.add_argument("--reference-relaxation", type=float, default=None,
                        help="XPBD contact relaxation of the reference run (the default SolverConfig's)")
    args = parser.parse_args()
    if args.dt_ms is not None and not 0.1 <= args.dt_ms <= 20:
        parser.error(f"--dt-ms must be within 0.1-20 ms, got {args.dt_ms}")

    import numpy as np

    import warpick
    from warpick.camera import OrthoCamera
    from warpick.stats import wilson_interval
    from warpick.camera import heights_from_depth
    from warpick.errors import WarpickError
    from warpick.grasps import sample_grasps
    from warpick.pick import TrialConfig, TrialRunner
    from warpick.piles import PileStatistics, count_for_fill, settle, summarize
    from warpick.scene import Scene, SolverConfig
    from warpick.simulate import DEFAULT_FILL

    def solver_with(options: str, **overrides) -> SolverConfig:
        """The default SolverConfig with the given settings (None: the default's); SolverConfig's
        own checks make a bad value a usage error naming ``options``."""
        try:
            return dataclasses.replace(SolverConfig(), **{k: v for k, v in overrides.items() if v is not None})
        except WarpickError as error:
            parser.error(f"{options}: {error}")

    solver = solver_with("--dt-ms / --iterations / --relaxation",
                         dt_s=None if args.dt_ms is None else args.dt_ms / 1000, iterations=args.iterations,
                         rigid_contact_relaxation=args.relaxation)
    reference_solver = solver_with("--reference-iterations / --reference-relaxation",
                                   iterations=args.reference_iterations,
                                   rigid_contact_relaxation=args.reference_relaxation)

    by_name = {p.name: p for p in warpick.bundled_parts()}
    parts = [by_name[n] for n in PARTS]
    count = count_for_fill(parts, DEFAULT_FILL if args.fill is None else args.fill)
    scene = Scene(parts, part_count=count, worlds=args.piles)
    piles = settle(scene, list(range(100, 100 + args.piles)))
    statistics = PileStatistics(scene)
    pile_stats = summarize([statistics(p.poses, p.present) for p in piles if p.ok])
    camera = OrthoCamera()
    renderer = scene.depth_renderer(camera)
    points = [heights_from_depth(renderer.render(p.poses), camera) if p.ok else None for p in piles]
    rng = np.random.default_rng(0)
    grasps = [sample_grasps(p, scene, args.trials_per_pile, rng) if p.ok else [None] * args.trials_per_pile
              for p in piles]
    points = [p if p is not None else np.zeros((1, 1, 3)) for p in points]
    runs, seconds = {}, {}
    kept = []
    reference = {"settle_gap": {"contact_gap_m": None}, "default": {}}.get(args.reference, {"near_margin_m": None})
    if args.reference == "plain":
        reference.update(rest_speed_m_s=None, end_when_decided=False, contact_gap_m=None)
    first_scene = scene if solver == scene.solver_config else Scene(parts, part_count=count, worlds=args.piles,
                                                                    solver=solver)
    reference_scene = scene if reference_solver == scene.solver_config else Scene(
        parts, part_count=count, worlds=args.piles, solver=reference_solver)
    for name, config in (("near_only", TrialConfig()), ("full", TrialConfig(**reference))):
        runner = TrialRunner(first_scene if name == "near_only" else reference_scene, config)
        if name == "near_only" or args.reference == "default":
            runner.run(piles, [g[0] for g in grasps], points)  # warm-up: kernels compiled outside the timings
        tick = time.perf_counter()
        runs[name] = [r for k in range(args.trials_per_pile) for r in runner.run(piles, [g[k] for g in grasps], points)
                      if r is not None]
        seconds[name] = time.perf_counter() - tick
        print(f"{name}: {len(runs[name])} trials in {seconds[name]:.0f} s", flush=True)
        if name == "near_only":
            kept_sets = [runner._prepare(p, g[k], pts)[3] for k in range(args.trials_per_pile)
                         for p, g, pts in zip(piles, grasps, points) if p.ok]
            kept = [int(k.sum()) for k in kept_sets]
    near, full = runs["near_only"], runs["full"]
    ok_piles = dict(enumerate(piles))
    same_success = sum(a.success == b.success for a, b in zip(near, full))
    same_kind = sum(a.kind == b.kind for a, b in zip(near, full))
    figures = {
        "trials": len(full),
        "success_label_agreement": round(same_success / len(full), 4),
        "success_label_agreement_ci95": [round(x, 4) for x in wilson_interval(same_success, len(full))],
        "kind_agreement": round(same_kind / len(full), 4),
        "success_rate_full": round(sum(r.success for r in full) / len(full), 3),
        "success_rate_near_only": round(sum(r.success for r in near) / len(near), 3),
        "kinds_full": dict(Counter(r.kind for r in full)),
        "kinds_near_only": dict(Counter(r.kind for r in near)),
        "trials_per_s_full": round(len(full) / seconds["full"], 3),
        "trials_per_s_near_only": round(len(near) / seconds["near_only"], 3),
        "speedup": round(seconds["full"] / seconds["near_only"], 3),
        "kept_parts_mean": round(float(np.mean(kept)), 2) if kept else None,
        "parts_per_pile": count,
        "pile_stats": pile_stats,
        "disagreements": [{"near_only": a.kind, "full": b.kind, **_left_out_movers(b, k, ok_piles[b.world])}
                          for a, b, k in zip(near, full, kept_sets) if a.kind != b.kind],
        "agreeing_trials_with_left_out_movers": sum(bool(_left_out_movers(b, k, ok_piles[b.world])["left_out_moved"])
                                                    for a, b, k in zip(near, full, kept_sets) if a.kind == b.kind),
        "reference": args.reference,
        "first_run_solver": {"dt_s": solver.dt_s, "iterations": solver.iterations,
                             "relaxation": solver.rigid_contact_relaxation},
        "reference_solver": {"dt_s": reference_scene.solver_config.dt_s,
                             "iterations": reference_scene.solver_config.iterations,
                             "relaxation": reference_scene.solver_config.rigid_contact_relaxation},
        "sim_s_mean_full": round(float(np.mean([r.sim_s for r in full])), 3),
        "sim_s_mean_near_only": round(float(np.mean([r.sim_s for r in near])), 3),
        "bar": 0.98,
    }
    print(json.dumps(figures))


if __name__ == "__main__":
    from warpick.errors import run_reporting_errors

    raise SystemExit(run_reporting_errors(main, prog=__file__.rsplit("/", 1)[-1]))
