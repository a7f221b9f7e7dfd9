"""The ``warpick`` command: one subcommand per pipeline job.

Errors in the user's input print as one line ``warpick: error: ...`` (exit status 2); warnings
about repaired meshes print as ``warpick: warning: ...``.
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

from ._arguments import build_parser
from ._files import check_writable, read_depth, write_text_atomic
from .errors import WarpickError, run_reporting_errors


def _decompose(args: argparse.Namespace) -> int:
    from .approximation import Method, approximate, check_target_excess
    from .mesh import load_part

    check_target_excess(args.target_excess, args.method, name="--target-excess", method_name="--method")
    for out in (args.out, args.preview):
        if out is not None:
            check_writable(out)
    # Load and validate every mesh first, so a bad file stops the run before any long work.
    parts = [load_part(p, units=args.units, scale=args.scale) for p in args.meshes]
    noun = "hulls" if args.method == Method.HULLS.value else "boxes"
    print(f"{'part':24s} {noun:>5s} {'coverage':>8s} {'excess':>7s} {'seconds':>8s}")
    results = []
    for part in parts:
        approx = approximate(
            part.mesh, max_boxes=args.max_boxes, method=args.method, seed=args.seed, cache=not args.no_cache,
            target_excess=args.target_excess,
        )
        results.append((part, approx))
        cached = "  (cached)" if approx.from_cache else ""
        print(
            f"{part.name:24s} {approx.shape_count:5d} {approx.coverage:8.3f} {approx.excess:7.3f} "
            f"{approx.seconds:8.2f}{cached}",
            flush=True,
        )
    if args.out is not None:
        doc = {
            "format": "warpick.decomposition",
            "version": 1,
            "parts": [
                {"name": part.name, "source": str(part.source), **approx.to_dict()} for part, approx in results
            ],
        }
        write_text_atomic(args.out, json.dumps(doc, indent=1) + "\n")
        print(f"wrote {args.out}")
    if args.preview is not None:
        from .viz import save_preview

        try:
            save_preview(args.preview, [(part.name, part.mesh, approx) for part, approx in results])
        except OSError as exc:
            raise WarpickError(f"{args.preview}: cannot write ({exc.strerror or exc})") from None
        print(f"wrote {args.preview}")
    return 0


def _load_sensor(path: Path | None):
    """The pinhole camera of a camera file, in the bin's frame (``None`` without a file)."""
    if path is None:
        return None
    from .camera import PinholeCamera
    from .camera_file import read_camera

    camera, bin_pose = read_camera(path)
    if not isinstance(camera, PinholeCamera):
        raise WarpickError(f"{path}: --camera simulates a pinhole depth sensor; this is an {camera.kind} camera")
    return camera.in_bin_frame(bin_pose)


def _listed(counts) -> str:
    """``name n, name n`` of (name, count) pairs, in the order given."""
    return ", ".join(f"{k} {n}" for k, n in counts)


def _simulate(args: argparse.Namespace) -> int:
    from .pick import TrialConfig
    from .sensor import DepthNoise
    from .piles import PileConfig, describe_statistics, summarize
    from .scene import SolverConfig
    from .proxy import Proxy
    from .simulate import SimulateConfig, shard_paths, simulate

    if args.prepick_policy is not None and not args.prepicks:
        raise WarpickError(f"--prepick-policy {args.prepick_policy} picks before the trials only with --prepicks N "
                           "(N > 0); without it every pile is a fresh heap")
    parts = _load_parts(args)
    gripper = _load_gripper(args)
    if args.ray is None:
        for path in shard_paths(args.out, args.workers):
            check_writable(path)
    config = SimulateConfig(
        piles=args.piles, trials_per_pile=args.trials_per_pile, seed=args.seed, worlds=args.worlds,
        workers=args.workers, proxy=Proxy(args.proxy).value, max_boxes=args.max_boxes,
        counts=tuple(args.counts) if args.counts else None, part_count=args.part_count, fill=args.fill,
        image_px=args.image_px, random_share=args.random_share, pile=PileConfig(method=args.drop),
        policy=args.policy, policy_share=args.policy_share, policy_proposals=args.policy_proposals,
        policy_descent_check=args.policy_descent_check, policy_grip_check=args.policy_grip_check,
        policy_checked_proposals=args.policy_checked_proposals, prepicks=args.prepicks, prepick_policy=args.prepick_policy or SimulateConfig.prepick_policy, gripper=gripper,
        solver=SolverConfig(contacts_per_body=args.contacts_per_body),
        trial=_trial_config(args, gripper, TrialConfig() if args.contact_headroom is None
                            else TrialConfig(contact_headroom=args.contact_headroom)),
        sensor=_load_sensor(args.camera), depth_noise=None if args.depth_noise is None else DepthNoise.preset(args.depth_noise),
    ).for_parts(parts)
    if args.ray is not None:
        from .cluster import simulate_on_ray

        if args.out.suffix == ".mcap":
            raise WarpickError(f"--out {args.out}: with --ray, --out is a folder every node can reach (shards "
                               "and manifest.json go inside)")
        manifest, report = simulate_on_ray(parts, args.out, config, shards=args.shards,
                                           address=args.ray or None, progress=not args.quiet)
        print(f"wrote {manifest.path}: {len(manifest.shards)} shards, {manifest.trials} trials, "
              f"{manifest.successes} successes")
        return 0
    report = simulate(parts, args.out, config, overwrite=args.overwrite, progress=not args.quiet, device=args.device)
    rate = report.successes / report.trials if report.trials else 0.0
    print(f"{report.trials} trials, {report.successes} successes ({rate:.0%}) from {report.piles} piles "
          f"({sum(report.discarded.values())} discarded) in {report.wall_s:.1f} s")
    print("kinds: " + _listed(sorted(report.kinds.items())))
    if report.unstable:
        print("unstable: " + _listed(report.unstable.most_common()))
    print(_sources_line(report.source_trials, report.source_successes))
    # The parts dropped, unless picks before the trials took some: then the median left in the tray.
    print(describe_statistics(summarize(report.pile_stats), None if config.prepicks else config.part_count))
    for reason, count in report.discarded.items():
        print(f"discarded {count}: {reason}")
    print("time [s]: " + ", ".join(f"{k} {v:.1f}" for k, v in report.timings_s.items()))
    for path in report.paths:
        print(f"wrote {path}")
    if report.interrupted:
        print("warpick: interrupted; the .partial shards hold every pile written so far with its finished trials "
              "(read them by name; rename them to drop .partial)", file=sys.stderr)
        return 130
    return 0


def _sources_line(trials: dict, successes: dict) -> str:
    """Success by what aimed the trials (``grasp_source`` -> trials, successes)."""
    parts = [f"{name} {successes[name]}/{n} ({successes[name] / n:.0%})" for name, n in sorted(trials.items()) if n]
    return "success by grasp source: " + (", ".join(parts) or "none")


def _inspect(args: argparse.Namespace) -> int:
    from collections import Counter

    from .log import expand_paths, read_shard

    from .piles import describe_statistics, summarize

    total, successes, kinds, piles, discarded = 0, 0, Counter(), 0, 0
    source_trials, source_successes = Counter(), Counter()
    shards = []
    for path in expand_paths(args.files):
        shard = read_shard(path)
        shards.append(shard)
        n = len(shard.trials)
        ok = sum(bool(t["success"]) for t in shard.trials)
        bad = sum(1 for p in shard.piles.values() if p.get("info") and not p["info"].get("ok", True))
        state = "TRUNCATED (writer did not finish)" if shard.truncated else "complete"
        print(f"{path}: {len(shard.piles)} piles ({bad} discarded), {n} trials, {ok} successes "
              f"({ok / n if n else 0:.0%}); {state}")
        total, successes, piles, discarded = total + n, successes + ok, piles + len(shard.piles), discarded + bad
        kinds.update(t["kind"] for t in shard.trials)
        source_trials.update(t.get("grasp_source", "sampled") for t in shard.trials)
        source_successes.update(t.get("grasp_source", "sampled") for t in shard.trials if t["success"])
    if len(shards) > 1:
        print(f"all: {piles} piles ({discarded} discarded), {total} trials, {successes} successes "
              f"({successes / total if total else 0:.0%})")
    print("outcomes: " + (_listed(sorted(kinds.items())) or "none"))
    print(_sources_line(source_trials, source_successes))
    stats = [p["info"]["stats"] for s in shards for p in s.piles.values()
             if p.get("info") and p["info"].get("ok", True) and p["info"].get("stats")]
    print(describe_statistics(summarize(stats)))
    sensed = [p["info"]["sensor"] for s in shards for p in s.piles.values() if p.get("info") and p["info"].get("sensor")]
    if sensed:
        import numpy as np

        camera = sensed[0]["camera"]
        print(f"seen through a {camera['width_px']} x {camera['height_px']} px pinhole sensor in {len(sensed)} piles: "
              f"median {np.median([x['filled_share'] for x in sensed]):.0%} of the bin filled (unseen)")
    if args.png is not None:
        from .viz import save_trials_picture

        check_writable(args.png)
        pile_id, pile, shard = _pick_pile(shards, args.pile)
        trials = [t for t in shard.trials if t["pile_id"] == pile_id]
        save_trials_picture(args.png, pile["depth"], pile["info"], trials, title=f"{shard.path.name}: pile {pile_id}")
        print(f"wrote {args.png} (pile {pile_id}, {len(trials)} trials)")
    return 0


def _export(args: argparse.Namespace) -> int:
    from .export import CandidateGrid, export_planner

    check_writable(args.out)
    grid = CandidateGrid(yaws=args.yaws, rows=args.rows, cols=args.cols)
    checkpoints = args.checkpoint[0] if len(args.checkpoint) == 1 else args.checkpoint
    meta = export_planner(checkpoints, args.out, grid=grid, image_hw=(args.height_px, args.width_px),
                          depth_range_m=(args.depth_min_m, args.depth_max_m), empty_height_m=args.empty_height_m,
                          symmetries=args.symmetries,
                          grasp_depth_m=None if args.grasp_depth_mm is None else args.grasp_depth_mm / 1000.0)
    networks = f", an ensemble of {meta['ensemble']} networks" if meta["ensemble"] > 1 else ""
    print(f"wrote {args.out}: {grid.yaws * grid.rows * grid.cols} candidates on {args.height_px}x{args.width_px} px "
          f"depth{networks}, finger tips {meta['descent']['grasp_depth_m'] * 1000:g} mm below the surface, "
          f"config {meta['config_sha256'][:12]}")
    return 0


def _plan(args: argparse.Namespace) -> int:
    import time
    from dataclasses import replace

    import numpy as np

    from .planner import Planner
    from .sensor import metres_from_units

    planner = Planner.load(args.planner)
    camera, bin_pose = planner.resolve_camera(args.camera)  # None: the planner's own height map
    raw = read_depth(args.depth)
    if camera is not None and args.depth_scale is not None:
        camera = replace(camera, depth_scale_m=args.depth_scale)
    if camera is None and np.issubdtype(raw.dtype, np.integer):
        raw = metres_from_units(raw, 0.001 if args.depth_scale is None else args.depth_scale)
    tick = time.perf_counter()
    plan = planner.plan(raw, camera=camera, bin_pose=bin_pose, min_p=args.min_p,
                        max_filled_share=args.max_filled_share, descent_check=args.descent_check,
                        wall_height_m=args.wall_height_m, grip_check=args.grip_check)
    ms = (time.perf_counter() - tick) * 1000
    best = plan.best
    result = {**plan.to_dict(candidates=args.json), "ms": round(ms, 1)}
    if args.json:
        import json

        print(json.dumps(result))
    else:
        filled = "" if plan.filled_share is None else f"; {plan.filled_share:.1%} of the bin filled"
        if plan.status == "empty":
            top_mm = (plan.top_height_m or 0.0) * 1000
            print(f"nothing to pick: the tray is empty (the highest surface is {top_mm:.1f} mm above the floor, "
                  f"under the planner's {planner.metadata['empty_height_m'] * 1000:g} mm)  [{ms:.0f} ms{filled}]")
        elif plan.status == "unseen":
            print(f"nothing to pick: every candidate's fingers would land where the camera saw nothing  "
                  f"[{ms:.0f} ms{filled}]")
        elif plan.status == "blocked":
            print(f"nothing to pick: every candidate's descent would land a finger or the palm on a surface the map "
                  f"shows (or over unseen cells)  [{ms:.0f} ms{filled}]")
        elif plan.status == "below_min_p":
            print(f"nothing to pick: the best grasp's p(success) {best['p_success']:.3f} is below --min-p "
                  f"{args.min_p:g} (x {best['x_m']:+.4f} m, y {best['y_m']:+.4f} m, yaw {best['yaw_rad']:.3f} rad)"
                  f"  [{ms:.0f} ms{filled}]")
        else:
            print(f"best grasp: x {best['x_m']:+.4f} m, y {best['y_m']:+.4f} m, z {best['z_m']:+.4f} m (finger tips), "
                  f"yaw {best['yaw_rad']:.3f} rad, opening {best['opening_m'] * 1000:g} mm, p(success) "
                  f"{best['p_success']:.3f} (u {best['u_px']:.1f} px, v {best['v_px']:.1f} px)  "
                  f"[{result['candidates']} candidates, {ms:.0f} ms{filled}]")
    if args.out is not None:
        from .viz import save_plan_picture

        check_writable(args.out)
        save_plan_picture(args.out, plan.height_map, plan.raw["grasps"].numpy(),
                          opening_px=planner.metadata["opening_m"] / planner.metadata["pixel_size_m"],
                          filled=plan.filled_mask, best=plan.best_index)
        if not args.json:
            print(f"wrote {args.out}")
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    import numpy as np

    from .evaluate import ClosedLoopConfig, closed_loop, describe_tray_piles
    from .metrics import (describe_comparison, describe_picked_by_type, describe_success_by_aimed_type,
                          describe_success_by_attempt, describe_success_by_score, headline, headline_intervals)
    from .policies import POLICIES, PlannerPolicy

    parts = _load_parts(args)
    for path in (args.out, args.png, args.save_depth):
        if path is not None:
            check_writable(path)
    if any(args.proposals) and not args.planner:
        raise WarpickError(f"--proposals {' '.join(map(str, args.proposals))} is for planners to rank the graspability "
                           "index's candidates; give --planner NAME=planner.pt")
    if "on" in args.descent_check and not args.planner:
        raise WarpickError("--descent-check on is for planners; give --planner NAME=planner.pt (the index with the "
                           "check is the baseline graspability+dc)")
    if "on" in args.grip_check and not args.planner:
        raise WarpickError("--grip-check on is for planners; give --planner NAME=planner.pt (the index with both "
                           "checks is the baseline graspability+dc+gw)")
    if args.checked_proposals and not (any(args.proposals) and "on" in args.descent_check):
        raise WarpickError("--checked-proposals are the index's best candidates that pass the checks: give --planner, "
                           "--proposals N (N > 0) and --descent-check on")
    gripper = _load_gripper(args)
    policies = []
    for name in args.baselines:
        if name not in POLICIES:
            raise WarpickError(f"unknown baseline {name!r}; use any of {', '.join(POLICIES)}")
        policies.append(POLICIES[name]())
    for spec in args.planner or []:
        name, _, path = spec.rpartition("=")
        for n in args.proposals:
            for check in dict.fromkeys(args.descent_check):
                for grip in dict.fromkeys(args.grip_check):
                    checked = args.checked_proposals and bool(n) and check == "on"
                    suffix = f"+{'cg' if checked else 'g'}{n}" if name and n and len(args.proposals) > 1 else ""
                    suffix += "+dc" if name and check == "on" and len(set(args.descent_check)) > 1 else ""
                    suffix += "+gw" if name and grip == "on" and len(set(args.grip_check)) > 1 else ""
                    policies.append(PlannerPolicy(
                        path, name=(name + suffix) if name else None, proposals=n, descent_check=check == "on",
                        grip_check=grip == "on", checked_proposals=checked))
    if not policies:
        raise WarpickError("nothing to evaluate: give --planner and/or --baselines")
    from .piles import PileConfig

    from .piles import count_for_fill
    from .simulate import DEFAULT_FILL

    part_count = _part_count(args, parts, count_for_fill(parts, DEFAULT_FILL))  # stacked bins, as simulate's
    config = ClosedLoopConfig(piles=args.trays, part_count=part_count or 1, max_attempts=args.attempts,
                              max_failures_in_row=args.failures_in_row or None,
                              proxy=args.proxy, seed=args.seed, counts=tuple(args.counts) if args.counts else None,
                              trays_per_run=args.trays_per_run, pile=PileConfig(method=args.drop),
                              gripper=gripper, trial=_trial_config(args, gripper, ClosedLoopConfig().trial))
    report = closed_loop(parts, policies, config, workers=args.workers, store=args.store, progress=not args.quiet)
    metrics = report.metrics
    print(describe_tray_piles(metrics["piles"]))
    ci = lambda m, k: f"{m[k]:.3f} ({m['intervals'][k]['ci95'][0]:.2f}-{m['intervals'][k]['ci95'][1]:.2f})"  # noqa: E731
    print(f"{'policy':18s} {'succ/attempt':>18s} {'first-attempt':>18s} {'clearance':>18s} {'attempts':>8s} "
          f"{'s/decision':>10s}   (95 % Wilson intervals)")
    for name, m in metrics["policies"].items():
        print(f"{name:18s} {ci(m, 'successes_per_attempt'):>18s} {ci(m, 'first_attempt_success'):>18s} "
              f"{ci(m, 'clearance'):>18s} {m['attempts']:8d} {m['decision_s_per_attempt']:10.3f}")
    for name, m in metrics["policies"].items():
        failures = _listed(m["failures"].items()) or "none"
        if m.get("unstable_reasons"):
            failures += " (unstable: " + _listed(m["unstable_reasons"].items()) + ")"
        ended = _listed(m["ended"].items())
        trays = m["intervals"]["successes_per_attempt"]["ci95_trays"]
        print(f"{name}: failures {failures}; trays ended: {ended}; succ/attempt with trays resampled "
              f"{trays[0]:.2f}-{trays[1]:.2f}")
        if m["picked_by_type"] and len(m["picked_by_type"]) > 1:
            print(f"{name}: picked by part type: {describe_picked_by_type(m['picked_by_type'])}")
        if m.get("success_by_aimed_type"):
            print(f"{name}: successes / attempts by the part type aimed at: "
                  f"{describe_success_by_aimed_type(m['success_by_aimed_type'])}")
        if m.get("success_by_attempt"):
            print(f"{name}: successes / trays at each attempt: {describe_success_by_attempt(m['success_by_attempt'])}")
        if m.get("success_by_score"):
            print(f"{name}: successes / attempts by its own score for them: "
                  f"{describe_success_by_score(m['success_by_score'])}")
    for pair, comparison in metrics["paired"].items():
        print(describe_comparison(pair, comparison))
    if args.out is not None:
        write_text_atomic(args.out, json.dumps(metrics, indent=1) + "\n")
        print(f"wrote {args.out}")
    if args.png is not None:
        from .viz import save_bars_picture

        save_bars_picture(args.png, headline(metrics), intervals=headline_intervals(metrics),
                          title=f"{args.trays} trays x {config.parts_per_tray} parts ({args.proxy})", ylabel="share")
        print(f"wrote {args.png}")
    if args.save_depth is not None:
        first = next((d for d in report.first_depths if d is not None), None)
        if first is None:
            raise WarpickError("no tray settled; no depth image to save")
        np.save(args.save_depth, first.astype(np.float32))
        print(f"wrote {args.save_depth} (tray 0 before its first pick)")
    return 0


def _experiment(args: argparse.Namespace) -> int:
    from .experiments import run
    from .report import write_report

    if not args.names and args.report is None:
        raise WarpickError("name an experiment (or all), or give --report to rewrite the report from earlier runs")
    written = (run(args.names, out=args.out, size=args.size, progress=not args.quiet, gripper=_load_gripper(args))
               if args.names else [])
    for path in written:
        print(f"wrote {path}")
    if args.report is not None:
        print(f"wrote {write_report(args.out, args.report)}")
    return 0


def _load_parts(args: argparse.Namespace):
    from .mesh import load_part

    parts = [load_part(p, units=args.units) for p in args.parts]
    if args.counts is not None and len(args.counts) != len(parts):
        raise WarpickError(f"{len(args.counts)} --counts for {len(parts)} --parts; give one count per part")
    given = [name for name, value in (("--counts", args.counts), ("--part-count", args.part_count),
                                      ("--fill", args.fill)) if value is not None]
    if len(given) > 1:
        raise WarpickError(f"{' and '.join(given)} both say how many parts a pile has; give one")
    return parts


def _load_gripper(args: argparse.Namespace):
    """The ``--gripper FILE`` gripper, else the default one."""
    from .gripper import Gripper

    return Gripper() if args.gripper is None else Gripper.from_file(args.gripper)


def _trial_config(args: argparse.Namespace, gripper, trial):
    """``trial`` (a :class:`~warpick.pick.TrialConfig`) with ``--grasp-depth-mm`` when given, checked
    against the gripper's fingers."""
    from dataclasses import replace

    from .grasps import check_grasp_depth

    if args.grasp_depth_mm is not None:
        trial = replace(trial, grasp_depth_m=args.grasp_depth_mm / 1000.0)
    check_grasp_depth(trial.grasp_depth_m, gripper)
    return trial


def _part_count(args: argparse.Namespace, parts, default: int) -> int | None:
    """The part count the pile arguments ask for (None with --counts): --part-count, --fill, or ``default``."""
    from .piles import count_for_fill

    if args.counts is not None:
        return None
    if args.part_count is not None:
        return args.part_count
    return count_for_fill(parts, args.fill) if args.fill is not None else default


def _pick_pile(shards, wanted: str | None):
    for shard in shards:
        for pile_id, pile in shard.piles.items():
            if "depth" in pile and pile.get("info") and (wanted is None or pile_id == wanted):
                return pile_id, pile, shard
    raise WarpickError(f"no pile {wanted!r} with a depth image in these files" if wanted else "no pile to draw")


COMMANDS = {"decompose": _decompose, "simulate": _simulate, "inspect": _inspect, "export": _export, "plan": _plan,
            "evaluate": _evaluate, "experiment": _experiment}
"""Each subcommand of :func:`warpick._arguments.build_parser` and the function that runs it."""


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    print(f"warpick: warning: {message}", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    run = COMMANDS[args.command]
    warnings.showwarning = _show_warning
    return run_reporting_errors(lambda: run(args), prog="warpick")


if __name__ == "__main__":
    sys.exit(main())
