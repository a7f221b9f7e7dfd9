"""Trial-generation throughput on this machine, against the PyBullet peer's figures.

Run:  .venv/bin/python benchmarks/bench_sim.py [--piles 32] [--trials-per-pile 20] [--worlds 32] [--parts-per-pile N]

Generates the default stacked bins of five bundled parts (the default fill: 74 parts; box proxies,
2 ms steps) with one worker (one core), then times one reference pile settling alone. Prints,
last, one JSON line: trials and successes per core-hour beside the pile statistics of the same
run, the time split (settle, render, stats, pick, write), wall-s per simulated s of the
reference pile, and the 500 x 500 depth render time. Run the PyBullet peer
(``shared/peers/pybullet_trials.py``) beside it on the other core, on the same kind of bin
(``N_OBJ=60 TRAY_HALF=0.125 DROP_FRAC=0.6 DROP_ZMAX=0.8``), and report the ratio of that run.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
os.environ.setdefault("WARP_CACHE_PATH", str(ROOT / ".cache" / "warp"))

PEER = {"trials_per_core_hour": 965, "note": "PyBullet peer, 60-part stacked bin in the 25 cm tray, as measured "
        "beside an earlier run of this benchmark; rerun it beside this one for the ratio"}
PARTS = ["hex_prism", "elliptic_cylinder", "l_bracket", "hex_nut", "pipe_tee"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--piles", type=int, default=32)
    parser.add_argument("--trials-per-pile", type=int, default=20)
    parser.add_argument("--worlds", type=int, default=32)
    parser.add_argument("--parts-per-pile", type=int, default=None, help="default: from the default fill")
    parser.add_argument("--device", default=None, help="Warp device (cuda:0 on a GPU; default: Warp's default)")
    parser.add_argument("--no-capture", action="store_true",
                        help="launch every kernel from Python each step (SolverConfig.capture_steps off), to compare")
    parser.add_argument("--iterations", type=int, default=None,
                        help="XPBD iterations per trial step (default: SolverConfig's), to compare")
    parser.add_argument("--relaxation", type=float, default=None,
                        help="XPBD contact relaxation of the trials (default: SolverConfig's), to compare")
    args = parser.parse_args()
    if args.iterations is not None and args.iterations < 1:
        parser.error(f"--iterations must be >= 1, got {args.iterations}")
    if args.relaxation is not None and not 0.0 < args.relaxation < 2.0:
        parser.error(f"--relaxation must be within (0, 2), got {args.relaxation}")

    import numpy as np

    import warpick
    from warpick.camera import OrthoCamera
    from warpick.piles import drop_poses
    from warpick.piles import summarize
    from warpick.scene import Scene, SolverConfig
    from warpick.simulate import SimulateConfig, simulate

    by_name = {p.name: p for p in warpick.bundled_parts()}
    parts = [by_name[n] for n in PARTS]
    config = SimulateConfig(piles=args.piles, trials_per_pile=args.trials_per_pile, worlds=args.worlds,
                            part_count=args.parts_per_pile, seed=1,
                            solver=SolverConfig(capture_steps=not args.no_capture,
                                                **({} if args.iterations is None else {"iterations": args.iterations}),
                                                **({} if args.relaxation is None else
                                                   {"rigid_contact_relaxation": args.relaxation}))
                            ).for_parts(parts)
    # Warm-up: compile every kernel once, outside the timings.
    with tempfile.TemporaryDirectory() as tmp:
        simulate(parts, Path(tmp) / "warm.mcap", SimulateConfig(piles=1, trials_per_pile=1, worlds=1,
                 part_count=config.part_count, solver=config.solver), progress=False, device=args.device)
        report = simulate(parts, Path(tmp) / "bench.mcap", config, progress=False, device=args.device)

    # Reference pile: one world, the same part count, stepped 1 simulated second after the drop.
    scene = Scene(parts, part_count=config.part_count, worlds=1, solver=config.solver, device=args.device)
    scene.set_part_poses(drop_poses(scene, 0)[None])
    for _ in range(10):
        scene.step()
    steps = 500
    tick = time.perf_counter()
    for _ in range(steps):
        scene.step()
    scene.state.body_q.numpy()
    wall_per_sim = (time.perf_counter() - tick) / (steps * scene.solver_config.dt_s)

    renderer = scene.depth_renderer(OrthoCamera())
    poses = scene.state.body_q.numpy()[scene.part_bodies[0]]
    renderer.render(poses)
    tick = time.perf_counter()
    for _ in range(10):
        renderer.render(poses)
    render_ms = (time.perf_counter() - tick) / 10 * 1000

    hours = report.wall_s / 3600.0  # one worker = one core
    figures = {
        "trials": report.trials,
        "successes": report.successes,
        "piles": report.piles,
        "discarded_piles": sum(report.discarded.values()),
        "kinds": dict(report.kinds),
        "wall_s": round(report.wall_s, 2),
        "trials_per_core_hour": round(report.trials / hours),
        "successes_per_core_hour": round(report.successes / hours),
        "success_rate": round(report.successes / max(report.trials, 1), 3),
        "time_split_s": {k: round(v, 2) for k, v in report.timings_s.items()},
        "parts_per_pile": config.part_count,
        "trials_per_pile": config.trials_per_pile,
        "pile_stats": summarize(report.pile_stats),
        "wall_s_per_sim_s_one_pile": round(wall_per_sim, 3),
        "depth_500x500_ms": round(render_ms, 2),
        "worlds": args.worlds,
        "capture_steps": config.solver.capture_steps,
        "iterations": config.solver.iterations, "relaxation": config.solver.rigid_contact_relaxation,
        "peer": PEER,
        "ratio_trials_vs_peer": round(report.trials / hours / PEER["trials_per_core_hour"], 3),
        "python": sys.version.split()[0],
        "warpick": warpick.__version__,
        "numpy": np.__version__,
    }
    print(json.dumps(figures))


if __name__ == "__main__":
    from warpick.errors import run_reporting_errors

    raise SystemExit(run_reporting_errors(main, prog=__file__.rsplit("/", 1)[-1]))
