"""Where trials' collision shapes overlap too deep, and how the solver's iterations change it.

Run:  .venv/bin/python benchmarks/bench_trial_overlap.py [--piles 16] [--trials-per-pile 16] [--iterations 30 60]
      [--reference-iterations 120] [--reference-relaxation 0.8] [--parts NAME ...] [--seed 47]

Each ``--iterations`` setting is ``ITER[,relax=R][,unweighted]``: XPBD iterations per trial step,
optionally another contact relaxation (``SolverConfig.rigid_contact_relaxation``, 1.5) and contact
corrections summed instead of averaged (``SolverConfig.rigid_contact_con_weighting`` off); e.g.
``30,relax=0.8`` or ``20,unweighted``. The reference is 120 iterations at Newton's default
relaxation, 0.8 (``--reference-iterations``, ``--reference-relaxation``).

Settles default stacked bins of the bundled catalogue (all nine parts at their catalogue densities,
as ``make ranker`` simulates them; ``--parts`` names a subset, ``--steel`` gives every part steel's
density) once, aims 80 % of each bin's trials as ``make ranker`` does (the graspability index's
best distinct candidates; ``make ranker`` samples the other 20 % at the top part, a fifth of them
random, where this takes them uniformly random), then runs the same trials from the same settled state
at each ``--iterations`` and at ``--reference-iterations`` (XPBD iterations per trial step; the
settle keeps ``PileConfig.solver_iterations``). A probe around each step records every contact
whose shapes overlap deeper than ``TrialConfig.penetration_m`` (2 mm, the ``unstable`` rule): the
two shapes' owners (a part type, a finger, the palm, the tray) and the gripper's phase. Prints,
last, one JSON line: per setting the outcomes, the ``unstable`` reasons, the overlapping pairs
(steps seen, deepest [mm]) and phases, the wall time, and the share of success labels and kinds
agreeing with the reference, with 95 % intervals. One core; at 16 x 16 about 7 min at 30
iterations, 9 at 60 and 14 at 120.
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

RECORDS = 200_000
"""Deep contacts kept per setting (more are counted, not stored)."""


def parse_setting(text: str) -> dict:
    """``ITER[,relax=R][,unweighted]`` -> the solver's ``iterations``, ``rigid_contact_relaxation``
    and ``rigid_contact_con_weighting``; a clear error for anything else."""
    from warpick.scene import SolverConfig

    default = SolverConfig()
    head, *options = [t.strip() for t in text.split(",")]
    try:
        setting = {"iterations": int(head), "rigid_contact_relaxation": default.rigid_contact_relaxation,
                   "rigid_contact_con_weighting": default.rigid_contact_con_weighting}
        for option in options:
            if option == "unweighted":
                setting["rigid_contact_con_weighting"] = False
            elif option.startswith("relax="):
                setting["rigid_contact_relaxation"] = float(option.removeprefix("relax="))
            else:
                raise ValueError(option)
    except ValueError:
        raise argparse.ArgumentTypeError(f"setting {text!r}: expected ITER[,relax=R][,unweighted], e.g. 30,relax=1.5")
    if setting["iterations"] < 1 or not 0.0 < setting["rigid_contact_relaxation"] < 2.0:
        raise argparse.ArgumentTypeError(f"setting {text!r}: iterations must be >= 1 and relax in (0, 2)")
    return setting


def _aimed_grasps(piles, depths, points, scene, camera, trials: int, rng) -> list[list]:
    """Each bin's trials: the graspability index's best distinct candidates (as ``warpick simulate
    --policy graspability --policy-share 0.8`` aims them), then uniformly random ones."""
    from warpick.grasps import sample_grasps
    from warpick.policies import policy_from_spec
    from warpick._shard import _policy_grasps
    from warpick.simulate import SimulateConfig

    config = SimulateConfig(trials_per_pile=trials, policy="graspability", policy_share=0.8)
    policy = policy_from_spec(config.policy)
    queues = []
    for pile, depth, pts in zip(piles, depths, points):
        if not pile.ok:
            queues.append([])
            continue
        aimed = _policy_grasps(policy, config, depth, camera, pts, pile, scene, rng)
        queues.append(aimed + sample_grasps(pile, scene, trials - len(aimed), rng, random_share=1.0))
    return queues


class _OverlapProbe:
    """Wraps ``scene._step``: after each step, the contacts overlapping deeper than ``depth_m``."""

    def __init__(self, scene, runner, depth_m: float):
        wp = scene.wp
        self.scene, self.runner, self.depth_m = scene, runner, float(depth_m)
        self.shapes = wp.zeros((RECORDS, 2), dtype=wp.int32, device=scene.device)
        self.separation = wp.zeros(RECORDS, dtype=float, device=scene.device)
        self.phase = wp.zeros(RECORDS, dtype=wp.int32, device=scene.device)
        self.count = wp.zeros(1, dtype=wp.int32, device=scene.device)
        self._step = scene._step
        scene._step = self
        scene._graphs.clear()

    def __call__(self, before_collide) -> None:
        from warpick.kernels.contact import deep_contacts

        self._step(before_collide)
        scene, wp = self.scene, self.scene.wp
        c = scene.contacts
        wp.launch(deep_contacts, dim=c.rigid_contact_max,
                  inputs=[c.rigid_contact_count, c.rigid_contact_shape0, c.rigid_contact_shape1, c.rigid_contact_point0,
                          c.rigid_contact_point1, c.rigid_contact_normal, c.rigid_contact_margin0, c.rigid_contact_margin1,
                          scene.model.shape_body, scene.state.body_q, scene.model.shape_world, self.runner.phase,
                          self.depth_m],
                  outputs=[self.shapes, self.separation, self.phase, self.count], device=scene.device)

    def remove(self) -> None:
        self.scene._step = self._step
        self.scene._graphs.clear()

    def summary(self, owner) -> dict:
        from warpick.kernels import gripper

        names = {int(getattr(gripper, k)): k.removeprefix("PHASE_").lower() for k in dir(gripper) if k.startswith("PHASE_")}
        n = min(int(self.count.numpy()[0]), RECORDS)
        shapes, sep, phase = self.shapes.numpy()[:n], self.separation.numpy()[:n], self.phase.numpy()[:n]
        pairs, deepest, phases = Counter(), {}, Counter()
        for (s0, s1), d, ph in zip(shapes, sep, phase):
            key = "|".join(sorted((owner(s0), owner(s1))))
            pairs[key] += 1
            deepest[key] = min(deepest.get(key, 0.0), float(d))
            phases[names.get(int(ph), "?")] += 1
        return {"deep_contact_steps": int(self.count.numpy()[0]), "phases": dict(phases.most_common()),
                "pairs": {k: {"steps": v, "deepest_mm": round(-1000 * deepest[k], 2)} for k, v in pairs.most_common(12)}}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--piles", type=int, default=16)
    parser.add_argument("--trials-per-pile", type=int, default=16)
    parser.add_argument("--iterations", type=str, nargs="+", default=["30", "60"],
                        help="settings: ITER[,relax=R][,unweighted]")
    parser.add_argument("--reference-iterations", type=int, default=120)
    parser.add_argument("--reference-relaxation", type=float, default=0.8)
    parser.add_argument("--parts", nargs="+", default=None, help="bundled part names (default: all)")
    parser.add_argument("--steel", action="store_true", help="every part at steel's density")
    parser.add_argument("--seed", type=int, default=47)
    args = parser.parse_args()
    try:
        settings = {text: parse_setting(text) for text in args.iterations}
    except argparse.ArgumentTypeError as error:
        parser.error(str(error))
    if args.reference_iterations < 1:
        parser.error(f"--reference-iterations must be >= 1, got {args.reference_iterations}")
    reference_key = f"{args.reference_iterations},relax={args.reference_relaxation:g}"
    try:
        settings.setdefault(reference_key, parse_setting(reference_key))
    except argparse.ArgumentTypeError as error:
        parser.error(str(error))
    if args.piles < 1 or args.trials_per_pile < 1:
        parser.error("--piles and --trials-per-pile must be >= 1")

    import numpy as np

    import warpick
    from warpick.camera import OrthoCamera, heights_from_depth
    from warpick.errors import WarpickError
    from warpick.mesh import DEFAULT_DENSITY_KG_M3
    from warpick.pick import TrialConfig, TrialRunner
    from warpick.piles import count_for_fill, settle
    from warpick.scene import Scene
    from warpick.simulate import DEFAULT_FILL
    from warpick.stats import wilson_interval

    by_name = {p.name: p for p in warpick.bundled_parts()}
    unknown = sorted(set(args.parts or ()) - set(by_name))
    if unknown:
        raise WarpickError(f"no bundled part named {', '.join(unknown)} (bundled: {', '.join(sorted(by_name))})")
    parts = [by_name[n] for n in args.parts] if args.parts else list(by_name.values())
    if args.steel:
        parts = [dataclasses.replace(p, density_kg_m3=DEFAULT_DENSITY_KG_M3) for p in parts]
    count = count_for_fill(parts, DEFAULT_FILL)
    scene = Scene(parts, part_count=count, worlds=args.piles)
    piles = settle(scene, [args.seed * 1000 + k for k in range(args.piles)])
    camera = OrthoCamera()
    renderer = scene.depth_renderer(camera)
    depths = [renderer.render(p.poses) if p.ok else None for p in piles]
    points = [heights_from_depth(d, camera) if d is not None else np.zeros((1, 1, 3)) for d in depths]
    queues = _aimed_grasps(piles, depths, points, scene, camera, args.trials_per_pile, np.random.default_rng(args.seed))

    shape_body = scene.model.shape_body.numpy()
    names = ["palm", "finger", "finger"]

    def owner(shape: int) -> str:
        body = shape_body[int(shape)]
        if body < 0:
            return "tray"
        k = body % scene.bodies_per_world
        return scene.parts[scene.part_types[k]].name if k < len(scene.part_types) else names[k - len(scene.part_types)]

    config = TrialConfig()
    runs, figures = {}, {}
    for key, setting in settings.items():
        scene.solver.iterations = setting["iterations"]
        scene.solver.rigid_contact_relaxation = setting["rigid_contact_relaxation"]
        scene.solver.rigid_contact_con_weighting = setting["rigid_contact_con_weighting"]
        runner = TrialRunner(scene, config)
        probe = _OverlapProbe(scene, runner, config.penetration_m)
        tick = time.perf_counter()
        results = {(w, i): r for w, i, r in runner.run_queues(piles, queues, points)}
        seconds = time.perf_counter() - tick
        probe.remove()
        runs[key] = results
        figures[key] = {**setting,
            "trials": len(results), "wall_s": round(seconds, 1),
            "success_rate": round(sum(r.success for r in results.values()) / max(len(results), 1), 3),
            "kinds": dict(Counter(r.kind for r in results.values()).most_common()),
            "unstable": dict(Counter(r.unstable_reason for r in results.values() if r.unstable_reason)),
            **probe.summary(owner)}
        print(f"{key}: {len(results)} trials in {seconds:.0f} s", flush=True)
    reference = runs[reference_key]
    for key in settings:
        if key == reference_key:
            continue
        results = runs[key]
        keys = sorted(set(results) & set(reference))
        same = sum(results[k].success == reference[k].success for k in keys)
        kind = sum(results[k].kind == reference[k].kind for k in keys)
        figures[key]["success_labels_agreeing_with_reference"] = {
            "k": same, "n": len(keys), "share": round(same / max(len(keys), 1), 3),
            "ci95": [round(x, 3) for x in wilson_interval(same, len(keys))]}
        figures[key]["kinds_agreeing_with_reference"] = round(kind / max(len(keys), 1), 3)
    print(json.dumps({"parts": [p.name for p in parts], "densities_kg_m3": [p.density_kg_m3 for p in parts],
                      "parts_per_pile": count, "piles_ok": sum(p.ok for p in piles), "trials_per_pile": args.trials_per_pile,
                      "seed": args.seed, "reference": reference_key,
                      "penetration_m": config.penetration_m, "settings": figures}))


if __name__ == "__main__":
    from warpick.errors import run_reporting_errors

    raise SystemExit(run_reporting_errors(main, prog=__file__.rsplit("/", 1)[-1]))
