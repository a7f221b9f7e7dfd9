"""The ``warpick`` command: one subcommand per pipeline job.

Errors in the user's input print as one line ``warpick: error: ...`` (exit status 2); warnings
about repaired meshes print as ``warpick: warning: ...``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import warnings
from pathlib import Path

from .errors import WarpickError, run_reporting_errors


def _decompose(args: argparse.Namespace) -> int:
    from .approximation import Method, approximate, check_target_excess
    from .mesh import load_part

    check_target_excess(args.target_excess, args.method, name="--target-excess", method_name="--method")
    for out in (args.out, args.preview):
        if out is not None:
            _check_writable(out)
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
        _write_text_atomic(args.out, json.dumps(doc, indent=1) + "\n")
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
    from .piles import PileConfig, summarize
    from .scene import SolverConfig
    from .proxy import Proxy
    from .simulate import SimulateConfig, shard_paths, simulate

    parts = _load_parts(args)
    if args.ray is None:
        for path in shard_paths(args.out, args.workers):
            _check_writable(path)
    config = SimulateConfig(
        piles=args.piles, trials_per_pile=args.trials_per_pile, seed=args.seed, worlds=args.worlds,
        workers=args.workers, proxy=Proxy(args.proxy).value, max_boxes=args.max_boxes,
        counts=tuple(args.counts) if args.counts else None, part_count=args.part_count, fill=args.fill,
        image_px=args.image_px, random_share=args.random_share, pile=PileConfig(method=args.drop),
        policy=args.policy, policy_share=args.policy_share, policy_proposals=args.policy_proposals,
        gripper=_load_gripper(args), solver=SolverConfig(contacts_per_body=args.contacts_per_body),
        trial=TrialConfig() if args.contact_headroom is None else TrialConfig(contact_headroom=args.contact_headroom),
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
    print(_stats_line(summarize(report.pile_stats), config.part_count))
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


def _stats_line(summary: dict, part_count: int | None = None) -> str:
    """One line of pile statistics (medians over piles) from :func:`warpick.piles.summarize`."""
    if not summary.get("piles") or "resting_share" not in summary:
        return "piles: no statistics (no settled pile, or shards written before pile statistics existed)"
    m = {k: v["median"] for k, v in summary.items() if isinstance(v, dict)}
    parts = f"{part_count} parts" if part_count is not None else f"{m['part_count']:.0f} parts"
    held = f" ({m['supported_share']:.0%} held up by others)" if "supported_share" in m else ""
    return (f"piles (median of {summary['piles']}): {parts}, {m['resting_share']:.0%} resting on others{held}, "
            f"{m['floor_coverage']:.0%} of the floor covered, {m['height_m'] * 1000:.0f} mm high, "
            f"{m['visible_count']:.0f} visible from above; top part resting on others in "
            f"{summary['top_part_resting_share']:.0%}")


def _inspect(args: argparse.Namespace) -> int:
    from collections import Counter

    from .log import expand_paths, read_shard

    from .piles import summarize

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
    print(_stats_line(summarize(stats)))
    sensed = [p["info"]["sensor"] for s in shards for p in s.piles.values() if p.get("info") and p["info"].get("sensor")]
    if sensed:
        import numpy as np

        camera = sensed[0]["camera"]
        print(f"seen through a {camera['width_px']} x {camera['height_px']} px pinhole sensor in {len(sensed)} piles: "
              f"median {np.median([x['filled_share'] for x in sensed]):.0%} of the bin filled (unseen)")
    if args.png is not None:
        from .viz import save_trials_picture

        _check_writable(args.png)
        pile_id, pile, shard = _pick_pile(shards, args.pile)
        trials = [t for t in shard.trials if t["pile_id"] == pile_id]
        save_trials_picture(args.png, pile["depth"], pile["info"], trials, title=f"{shard.path.name}: pile {pile_id}")
        print(f"wrote {args.png} (pile {pile_id}, {len(trials)} trials)")
    return 0


def _export(args: argparse.Namespace) -> int:
    from .export import CandidateGrid, export_planner

    _check_writable(args.out)
    grid = CandidateGrid(yaws=args.yaws, rows=args.rows, cols=args.cols)
    checkpoints = args.checkpoint[0] if len(args.checkpoint) == 1 else args.checkpoint
    meta = export_planner(checkpoints, args.out, grid=grid, image_hw=(args.height_px, args.width_px),
                          depth_range_m=(args.depth_min_m, args.depth_max_m), empty_height_m=args.empty_height_m,
                          symmetries=args.symmetries)
    networks = f", an ensemble of {meta['ensemble']} networks" if meta["ensemble"] > 1 else ""
    print(f"wrote {args.out}: {grid.yaws * grid.rows * grid.cols} candidates on {args.height_px}x{args.width_px} px "
          f"depth{networks}, config {meta['config_sha256'][:12]}")
    return 0


def _plan(args: argparse.Namespace) -> int:
    import time
    from dataclasses import replace

    import numpy as np

    from .planner import Planner
    from .sensor import metres_from_units

    planner = Planner.load(args.planner)
    camera, bin_pose = planner.resolve_camera(args.camera)  # None: the planner's own height map
    raw = _read_depth(args.depth)
    if camera is not None and args.depth_scale is not None:
        camera = replace(camera, depth_scale_m=args.depth_scale)
    if camera is None and np.issubdtype(raw.dtype, np.integer):
        raw = metres_from_units(raw, 0.001 if args.depth_scale is None else args.depth_scale)
    tick = time.perf_counter()
    plan = planner.plan(raw, camera=camera, bin_pose=bin_pose, min_p=args.min_p,
                        max_filled_share=args.max_filled_share)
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

        _check_writable(args.out)
        save_plan_picture(args.out, plan.height_map, plan.raw["grasps"].numpy(),
                          opening_px=planner.metadata["opening_m"] / planner.metadata["pixel_size_m"],
                          filled=plan.filled_mask, best=plan.best_index)
        if not args.json:
            print(f"wrote {args.out}")
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    import numpy as np

    from .evaluate import ClosedLoopConfig, closed_loop
    from .metrics import (describe_comparison, describe_picked_by_type, describe_success_by_aimed_type, headline,
                          headline_intervals)
    from .policies import POLICIES, PlannerPolicy

    parts = _load_parts(args)
    for path in (args.out, args.png, args.save_depth):
        if path is not None:
            _check_writable(path)
    if any(args.proposals) and not args.planner:
        raise WarpickError(f"--proposals {' '.join(map(str, args.proposals))} is for planners to rank the graspability "
                           "index's candidates; give --planner NAME=planner.pt")
    policies = []
    for name in args.baselines:
        if name not in POLICIES:
            raise WarpickError(f"unknown baseline {name!r}; use any of {', '.join(POLICIES)}")
        policies.append(POLICIES[name]())
    for spec in args.planner or []:
        name, _, path = spec.rpartition("=")
        for n in args.proposals:
            suffix = f"+g{n}" if name and n and len(args.proposals) > 1 else ""
            policies.append(PlannerPolicy(path, name=(name + suffix) if name else None, proposals=n))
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
                              gripper=_load_gripper(args))
    report = closed_loop(parts, policies, config, workers=args.workers, store=args.store, progress=not args.quiet)
    metrics = report.metrics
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
    for pair, comparison in metrics["paired"].items():
        print(describe_comparison(pair, comparison))
    if args.out is not None:
        _write_text_atomic(args.out, json.dumps(metrics, indent=1) + "\n")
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


def _part_count(args: argparse.Namespace, parts, default: int) -> int | None:
    """The part count the pile arguments ask for (None with --counts): --part-count, --fill, or ``default``."""
    from .piles import count_for_fill

    if args.counts is not None:
        return None
    if args.part_count is not None:
        return args.part_count
    return count_for_fill(parts, args.fill) if args.fill is not None else default


def _add_pile_arguments(parser: argparse.ArgumentParser, *, part_count: int | None) -> None:
    from .piles import DropMethod

    parser.add_argument("--parts", nargs="+", type=Path, required=True, metavar="P", help="part mesh files")
    parser.add_argument("--counts", nargs="+", type=int, metavar="N", help="parts of each type per pile")
    default = "from --fill" if part_count is None else str(part_count)
    parser.add_argument("--part-count", type=_positive_int, default=part_count,
                        help=f"parts per pile without --counts ({default})")
    parser.add_argument("--fill", type=_positive_float, metavar="F",
                        help="fill level without --counts or --part-count: the parts' summed mean shadow over the "
                        "floor area (1.0 = a stacked bin)")
    parser.add_argument("--drop", choices=[m.value for m in DropMethod], default=DropMethod.COLUMN.value,
                        help="how piles start: a collapsing column of parts (column) or a sparse grid of layers")
    parser.add_argument("--units", choices=["m", "cm", "mm", "in"], help="length unit of the part files (m)")
    parser.add_argument("--gripper", type=Path, metavar="FILE",
                        help="gripper file, YAML or JSON (default: data/grippers/default.yaml's gripper)")


def _read_depth(path: Path):
    """A depth image as stored: .npy as saved (float metres), a 16-bit PNG as its integer units."""
    import numpy as np

    if not path.exists():
        raise WarpickError(f"{path}: file not found")
    try:
        if path.suffix.lower() == ".npy":
            depth = np.load(path)
        elif path.suffix.lower() == ".png":
            from PIL import Image

            raw = np.array(Image.open(path))
            if raw.dtype != np.uint16:
                raise WarpickError(f"{path}: a depth PNG must be 16-bit (got {raw.dtype})")
            depth = raw
        else:
            raise WarpickError(f"{path}: depth must be .npy (metres) or a 16-bit .png")
    except WarpickError:
        raise
    except Exception as exc:
        raise WarpickError(f"{path}: cannot read depth ({type(exc).__name__}: {exc})") from None
    if np.issubdtype(depth.dtype, np.integer):
        return depth
    return np.ascontiguousarray(depth, dtype=np.float32) if depth.dtype != np.float32 else depth


def _pick_pile(shards, wanted: str | None):
    for shard in shards:
        for pile_id, pile in shard.piles.items():
            if "depth" in pile and pile.get("info") and (wanted is None or pile_id == wanted):
                return pile_id, pile, shard
    raise WarpickError(f"no pile {wanted!r} with a depth image in these files" if wanted else "no pile to draw")


def _check_writable(path: Path) -> None:
    """Fail before any long work when an output file cannot be written."""
    if path.is_dir():
        raise WarpickError(f"{path}: is a folder; give a file name")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise WarpickError(f"{path}: cannot create its folder ({exc.strerror or exc})") from None
    if not os.access(path.parent, os.W_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise WarpickError(f"{path}: not writable")


def _write_text_atomic(path: Path, text: str) -> None:
    """Write via a temporary file and rename, so a failure never leaves half a file behind."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp.write_text(text)
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise WarpickError(f"{path}: cannot write ({exc.strerror or exc})") from None


def _int_at_least(minimum: int):
    """An argparse type: a whole number >= ``minimum``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {minimum}, got {value}")
        return value

    return parse


_positive_int = _int_at_least(1)
_non_negative_int = _int_at_least(0)


def _positive_float(text: str) -> float:
    """An argparse type: a finite number > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (value > 0.0 and value < float("inf")):
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return value


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    parser = argparse.ArgumentParser(prog="warpick", description="Learning-based bin-picking with Newton on Warp.")
    parser.add_argument("--version", action="version", version=f"warpick {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    dec = sub.add_parser(
        "decompose",
        help="approximate part meshes by oriented boxes (CoACD + one box per convex part)",
        description="Approximate each mesh by at most N oriented boxes (or convex hulls); print a table of "
        "part, boxes, coverage, excess and seconds; optionally write JSON and a preview picture.",
    )
    dec.add_argument("meshes", nargs="+", type=Path, metavar="MESH", help="mesh files (any format trimesh reads)")
    dec.add_argument("--max-boxes", type=_positive_int, default=10, metavar="N", help="most boxes per part (10)")
    dec.add_argument("--method", choices=["boxes", "paper", "refined", "hulls"], default="boxes",
                     help="boxes (or paper): one box per CoACD convex part, the paper's approximation; refined: "
                     "boxes of a greedy plane split of the mesh, the budget spent where the phantom volume is; hulls: "
                     "the convex parts (boxes)")
    dec.add_argument("--target-excess", type=float, metavar="E",
                     help="with --method refined: stop splitting at this excess (0-1; fewer boxes)")
    dec.add_argument("--seed", type=int, default=0, help="CoACD and sampling seed (0)")
    dec.add_argument("--units", choices=["m", "cm", "mm", "in"], help="length unit of the files (default m)")
    dec.add_argument("--scale", type=float, help="metres per file unit; overrides --units")
    dec.add_argument("--out", type=Path, metavar="FILE.json", help="write the approximations as JSON")
    dec.add_argument("--preview", type=Path, metavar="FILE.png", help="draw mesh and boxes from a few views")
    dec.add_argument("--no-cache", action="store_true", help="recompute even when the cache has the result")
    dec.set_defaults(run=_decompose)

    sim = sub.add_parser(
        "simulate",
        help="simulate piles and pick trials into MCAP shards",
        description="Drop piles of parts in a tray, render exact-mesh depth, run parallel-jaw pick trials and "
        "log every trial to MCAP (one shard per worker).",
    )
    _add_pile_arguments(sim, part_count=None)
    sim.add_argument("--piles", type=_positive_int, required=True, metavar="N", help="piles to simulate")
    sim.add_argument("--trials-per-pile", type=_positive_int, default=16, metavar="K", help="trials per pile (16)")
    sim.add_argument("--out", type=Path, required=True, metavar="FILE.mcap", help="output shard (-wK per worker)")
    sim.add_argument("--seed", type=_non_negative_int, default=0, help="run seed (0)")
    sim.add_argument("--workers", type=_positive_int, default=1, metavar="W", help="processes, one per core (1)")
    sim.add_argument("--worlds", type=_positive_int, default=32, metavar="B",
                     help="worlds stepped together per worker (32; at most its piles)")
    sim.add_argument("--proxy", choices=["boxes", "refined", "hulls", "reference"], default="boxes",
                     help="collision proxy (boxes: the paper's; refined: warpick decompose --method refined)")
    sim.add_argument("--max-boxes", type=_positive_int, default=10, metavar="N", help="most boxes per part (10)")
    sim.add_argument("--image-px", type=_positive_int, default=500, help="depth image size in pixels (500)")
    sim.add_argument("--random-share", type=float, default=0.0, help="share of uniformly random grasps (0)")
    sim.add_argument("--policy", metavar="planner.pt|NAME",
                     help="aim --policy-share of each pile's trials with this policy: an exported planner (its best "
                     "distinct candidates in order: on-policy data) or a baseline (random: the planner's candidate "
                     "grid; graspability; top_most)")
    sim.add_argument("--policy-share", type=float, default=0.5, metavar="S",
                     help="with --policy: the share of each pile's trials it aims (0.5); the rest are sampled")
    sim.add_argument("--policy-proposals", type=_int_at_least(0), default=0, metavar="N",
                     help="with a planner as --policy: it scores the graspability index's N best distinct candidates "
                     "instead of its grid (0: the grid)")
    sim.add_argument("--contacts-per-body", type=_positive_int, metavar="N",
                     help="contact buffer per body while settling (default: from the parts' collision shapes)")
    sim.add_argument("--contact-headroom", type=_positive_float, metavar="X",
                     help="trial contact buffer to start with: X times the settled contacts of the parts a trial "
                          "simulates (default: TrialConfig's; a full one starts the running trials over in a "
                          "larger one)")
    sim.add_argument("--camera", type=Path, metavar="camera.json",
                     help="render each pile through this pinhole depth sensor (its pose in the world, the file's "
                     "bin pose placing the tray) and reproject its image into the orthographic one, holes filled as "
                     "warpick plan --camera fills them")
    sim.add_argument("--depth-noise", choices=["stereo", "ideal"],
                     help="sensor noise of the depth images (stereo: noise growing with range, dropouts at edges, "
                     "holes; of the --camera image when given)")
    sim.add_argument("--overwrite", action="store_true", help="replace existing shards")
    sim.add_argument("--ray", nargs="?", const="", metavar="ADDRESS",
                     help="run the shards as Ray tasks (on the cluster at ADDRESS, or a local one); --out is then "
                     "a folder; a re-run resumes (needs warpick[ray])")
    sim.add_argument("--shards", type=_positive_int, help="with --ray: how many shards (tasks)")
    sim.add_argument("--device", help="Warp device, e.g. cuda:0 (default: Warp's default device)")
    sim.add_argument("--quiet", action="store_true", help="no progress bar")
    sim.set_defaults(run=_simulate)

    ins = sub.add_parser("inspect", help="summarise MCAP shards; draw a pile with its trials",
                         description="Counts, success rate, outcome histogram and truncation of MCAP shards.")
    ins.add_argument("files", nargs="+", metavar="FILE.mcap", help="shards (paths or globs)")
    ins.add_argument("--png", type=Path, metavar="OUT.png", help="draw a pile's depth with its trials")
    ins.add_argument("--pile", help="which pile to draw (default: the first)")
    ins.set_defaults(run=_inspect)

    exp = sub.add_parser("export", help="export a trained checkpoint as a TorchScript grasp planner",
                         description="Write a self-contained TorchScript planner (with its metadata) from a "
                         "warpick-train checkpoint.")
    exp.add_argument("checkpoint", type=Path, nargs="+",
                     help="warpick-train checkpoint (.ckpt); several trained alike make an ensemble (p: their mean)")
    exp.add_argument("--out", type=Path, required=True, metavar="planner.pt")
    exp.add_argument("--yaws", type=_positive_int, default=8)
    exp.add_argument("--rows", type=_positive_int, default=6)
    exp.add_argument("--cols", type=_positive_int, default=6)
    exp.add_argument("--height-px", type=_positive_int, default=500)
    exp.add_argument("--width-px", type=_positive_int, default=500)
    exp.add_argument("--depth-min-m", type=float, default=0.3, help="smallest valid depth [m] (0.3)")
    exp.add_argument("--depth-max-m", type=float, default=0.7, help="largest valid depth [m] (0.7)")
    exp.add_argument("--empty-height-m", type=float, default=0.005,
                     help="a tray with no surface this high above the floor is empty [m] (0.005)")
    exp.add_argument("--symmetries", type=_positive_int, default=1, metavar="N",
                     help="grasp-frame networks: average each candidate's p over the first N (1-4) of the crop's "
                     "training symmetries (1: none; N times the scoring cost)")
    exp.set_defaults(run=_export)

    pln = sub.add_parser("plan", help="plan a grasp on a depth image with an exported planner",
                         description="Print the best grasp in the world (with --camera, the robot's frame), or "
                         "'nothing to pick' when the tray is empty (no surface the planner's empty height above the "
                         "floor), the best p(success) is below --min-p, or every candidate's fingers would land where "
                         "the camera saw nothing; with --json the answer's status is grasp, empty, below_min_p or "
                         "unseen, beside every candidate ranked.")
    pln.add_argument("planner", type=Path, help="planner.pt from warpick export")
    pln.add_argument("depth", type=Path, help=".npy (float metres) or 16-bit .png (sensor units; 0: no depth)")
    pln.add_argument("--depth-scale", type=float, metavar="M", help="metres per PNG unit (default: the pinhole "
                     "camera's depth_scale_m, else 0.001)")
    pln.add_argument("--out", type=Path, metavar="plan.png", help="draw the height map, the candidates and the best "
                     "grasp (unseen, filled cells tinted blue)")
    pln.add_argument("--json", action="store_true", help="print the answer as JSON: the best grasp in the world "
                     "and every candidate ranked")
    pln.add_argument("--camera", type=Path, metavar="camera.json",
                     help="the depth image's camera (JSON or YAML): a pinhole sensor (intrinsics or a profile, "
                     "distortion, depth units, camera_to_world, optional bin pose), whose image is reprojected over "
                     "the bin, or an orthographic height map's description, refused unless it is the planner's")
    pln.add_argument("--max-filled-share", type=float, default=0.75, metavar="S",
                     help="refuse an image that leaves more of the bin unseen (holes) than this (0.75); a candidate "
                     "whose fingers would land on more than a quarter unseen cells is never the best")
    pln.add_argument("--min-p", type=float, default=0.0, metavar="P",
                     help="below this best p(success) answer 'nothing to pick' (0-1; default 0: always a grasp)")
    pln.set_defaults(run=_plan)

    evl = sub.add_parser(
        "evaluate", help="closed-loop picking: policies empty simulated trays, metrics per policy",
        description="Every policy faces the same seeded trays (by default stacked bins simulated with the reference "
        "geometry) and picks until a tray is empty, after --failures-in-row failures in a row, or when its attempts "
        "are spent. Prints successes per attempt, first-attempt success and clearance per policy with their 95 % "
        "Wilson intervals, failures by kind and how the trays' runs ended.")
    _add_pile_arguments(evl, part_count=None)
    evl.set_defaults(part_count=None)
    evl.add_argument("--trays", type=_positive_int, default=4, help="trays, each picked by every policy (4)")
    evl.add_argument("--trays-per-run", type=_positive_int, default=4, metavar="K",
                     help="trays simulated together: one policy on K trays is one task (4)")
    evl.add_argument("--workers", type=_positive_int, default=1, metavar="W",
                     help="processes sharing the runs of trays, one per core (1); the results do not depend on W")
    evl.add_argument("--store", type=Path, metavar="DIR",
                     help="keep each finished task here; a rerun with the same settings reuses them (resume)")
    evl.add_argument("--attempts", type=_positive_int, help="pick budget per tray (twice the parts)")
    evl.add_argument("--failures-in-row", type=_int_at_least(0), default=3,
                     help="a tray's run ends after this many failed attempts in a row (3; 0: only the budget)")
    evl.add_argument("--planner", action="append", metavar="[NAME=]planner.pt", help="an exported CNN planner (repeat)")
    evl.add_argument("--proposals", type=_int_at_least(0), nargs="+", default=[0], metavar="N",
                     help="each planner scores the graspability index's N best distinct candidates instead of its grid "
                     "(0: the grid, the default); several values evaluate each planner once per value")
    evl.add_argument("--baselines", nargs="*", default=["random", "top_most", "graspability"],
                     help="baseline policies (random top_most graspability)")
    evl.add_argument("--proxy", choices=["boxes", "hulls", "reference"], default="reference",
                     help="collision geometry of the evaluation (reference)")
    evl.add_argument("--seed", type=_non_negative_int, default=1000, help="tray seed (1000; unlike training's)")
    evl.add_argument("--out", type=Path, metavar="FILE.json", help="write the metrics and every attempt")
    evl.add_argument("--png", type=Path, metavar="FILE.png", help="bar chart of the metrics")
    evl.add_argument("--save-depth", type=Path, metavar="FILE.npy", help="the first tray's depth before any pick")
    evl.add_argument("--quiet", action="store_true", help="no progress bar")
    evl.set_defaults(run=_evaluate)

    xp = sub.add_parser(
        "experiment", help="run the paper's experiments and the closed-loop evaluation (JSON + PNG each)",
        description="boxes (time vs. boxes), table2 (confusion matrix), approximation and approximation-share "
        "(Section VI-C), closed-loop (against baselines), or all. Data sets and models are reused between runs.")
    xp.add_argument("names", nargs="*", metavar="NAME",
                    help="boxes table2 approximation approximation-share closed-loop | all")
    xp.add_argument("--size", choices=["quick", "full"], default="full", help="full (docs/results.md) or quick")
    xp.add_argument("--out", type=Path, default=Path("out/experiments"), help="output folder (out/experiments)")
    xp.add_argument("--report", type=Path, metavar="results.md", help="then write the report (docs/results.md)")
    xp.add_argument("--quiet", action="store_true", help="no progress bars")
    xp.add_argument("--gripper", type=Path, metavar="FILE", help="gripper file, YAML or JSON (default gripper)")
    xp.set_defaults(run=_experiment)
    return parser


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    print(f"warpick: warning: {message}", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    warnings.showwarning = _show_warning
    return run_reporting_errors(lambda: args.run(args), prog="warpick")


if __name__ == "__main__":
    sys.exit(main())
