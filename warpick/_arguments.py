"""The ``warpick`` command line's grammar: its subcommands, their arguments and the argument types that
refuse bad numbers with a one-line usage error. ``warpick.cli`` runs the parsed command."""

from __future__ import annotations

import argparse
from pathlib import Path


def int_at_least(minimum: int):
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


positive_int = int_at_least(1)
non_negative_int = int_at_least(0)


def _finite_float(text: str, *, zero_allowed: bool) -> float:
    """``text`` as a finite number > 0 (>= 0 with ``zero_allowed``), else an argparse error."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not ((value >= 0.0 if zero_allowed else value > 0.0) and value < float("inf")):
        raise argparse.ArgumentTypeError(f"must be {'>=' if zero_allowed else '>'} 0, got {text}")
    return value


def positive_float(text: str) -> float:
    """An argparse type: a finite number > 0."""
    return _finite_float(text, zero_allowed=False)


def non_negative_float(text: str) -> float:
    """An argparse type: a finite number >= 0."""
    return _finite_float(text, zero_allowed=True)


def add_grasp_depth_argument(parser: argparse.ArgumentParser, default_text: str) -> None:
    """``--grasp-depth-mm``: where the finger tips aim below the surface at the grasp point
    (``TrialConfig.grasp_depth_m``), in millimetres; None when not given."""
    parser.add_argument("--grasp-depth-mm", type=non_negative_float, metavar="D",
                        help=f"finger tips' target this far [mm] below the surface at the grasp point ({default_text})")


def add_pile_arguments(parser: argparse.ArgumentParser, *, part_count: int | None) -> None:
    from .piles import DropMethod

    parser.add_argument("--parts", nargs="+", type=Path, required=True, metavar="P", help="part mesh files")
    parser.add_argument("--counts", nargs="+", type=int, metavar="N", help="parts of each type per pile")
    default = "from --fill" if part_count is None else str(part_count)
    parser.add_argument("--part-count", type=positive_int, default=part_count,
                        help=f"parts per pile without --counts ({default})")
    parser.add_argument("--fill", type=positive_float, metavar="F",
                        help="fill level without --counts or --part-count: the parts' summed mean shadow over the "
                        "floor area (1.0 = a stacked bin)")
    parser.add_argument("--drop", choices=[m.value for m in DropMethod], default=DropMethod.COLUMN.value,
                        help="how piles start: a collapsing column of parts (column) or a sparse grid of layers")
    parser.add_argument("--units", choices=["m", "cm", "mm", "in"], help="length unit of the part files (m)")
    parser.add_argument("--gripper", type=Path, metavar="FILE",
                        help="gripper file, YAML or JSON (default: data/grippers/default.yaml's gripper)")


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
    dec.add_argument("--max-boxes", type=positive_int, default=10, metavar="N", help="most boxes per part (10)")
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

    sim = sub.add_parser(
        "simulate",
        help="simulate piles and pick trials into MCAP shards",
        description="Drop piles of parts in a tray, render exact-mesh depth, run parallel-jaw pick trials and "
        "log every trial to MCAP (one shard per worker).",
    )
    add_pile_arguments(sim, part_count=None)
    sim.add_argument("--piles", type=positive_int, required=True, metavar="N", help="piles to simulate")
    sim.add_argument("--trials-per-pile", type=positive_int, default=16, metavar="K", help="trials per pile (16)")
    sim.add_argument("--out", type=Path, required=True, metavar="FILE.mcap", help="output shard (-wK per worker)")
    sim.add_argument("--seed", type=non_negative_int, default=0, help="run seed (0)")
    sim.add_argument("--workers", type=positive_int, default=1, metavar="W", help="processes, one per core (1)")
    sim.add_argument("--worlds", type=positive_int, default=32, metavar="B",
                     help="worlds stepped together per worker (32; at most its piles)")
    sim.add_argument("--proxy", choices=["boxes", "refined", "hulls", "reference"], default="boxes",
                     help="collision proxy (boxes: the paper's; refined: warpick decompose --method refined)")
    sim.add_argument("--max-boxes", type=positive_int, default=10, metavar="N", help="most boxes per part (10)")
    sim.add_argument("--image-px", type=positive_int, default=500, help="depth image size in pixels (500)")
    sim.add_argument("--random-share", type=float, default=0.0, help="share of uniformly random grasps (0)")
    sim.add_argument("--policy", metavar="planner.pt|NAME",
                     help="aim --policy-share of each pile's trials with this policy: an exported planner (its best "
                     "distinct candidates in order: on-policy data) or a baseline (random: the planner's candidate "
                     "grid; graspability; top_most)")
    sim.add_argument("--policy-share", type=float, default=0.5, metavar="S",
                     help="with --policy: the share of each pile's trials it aims (0.5); the rest are sampled")
    sim.add_argument("--policy-proposals", type=int_at_least(0), default=0, metavar="N",
                     help="with a planner as --policy: it scores the graspability index's N best distinct candidates "
                     "instead of its grid (0: the grid)")
    sim.add_argument("--policy-descent-check", action="store_true",
                     help="with a planner as --policy: skip its candidates whose descent the depth image shows blocked, "
                     "as evaluate --descent-check on does (the index with the check: --policy graspability+dc)")
    sim.add_argument("--policy-grip-check", action="store_true",
                     help="with a planner as --policy: prefer its candidates whose predicted grip is at most half the "
                     "opening, as evaluate --grip-check on does (the index with both checks: --policy graspability+dc+gw)")
    sim.add_argument("--policy-checked-proposals", action="store_true",
                     help="with a planner as --policy, --policy-proposals N and a check: its proposals are the index's "
                     "N best distinct candidates that pass the checks, as evaluate --checked-proposals does")
    sim.add_argument("--prepicks", type=non_negative_int, default=0, metavar="N",
                     help="before its trials, pick each pile a seeded number of times, 0 to N, with --prepick-policy "
                     "(lifted parts leave, the heap settles again): trials on bins being emptied, not only fresh "
                     "heaps (0)")
    sim.add_argument("--prepick-policy", metavar="planner.pt|NAME",
                     help="with --prepicks: what picks the piles before their trials (graspability)")
    sim.add_argument("--contacts-per-body", type=positive_int, metavar="N",
                     help="contact buffer per body while settling (default: from the parts' collision shapes)")
    sim.add_argument("--contact-headroom", type=positive_float, metavar="X",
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
    add_grasp_depth_argument(sim, "15")
    sim.add_argument("--overwrite", action="store_true", help="replace existing shards")
    sim.add_argument("--ray", nargs="?", const="", metavar="ADDRESS",
                     help="run the shards as Ray tasks (on the cluster at ADDRESS, or a local one); --out is then "
                     "a folder; a re-run resumes (needs warpick[ray])")
    sim.add_argument("--shards", type=positive_int, help="with --ray: how many shards (tasks)")
    sim.add_argument("--device", help="Warp device, e.g. cuda:0 (default: Warp's default device)")
    sim.add_argument("--quiet", action="store_true", help="no progress bar")

    ins = sub.add_parser("inspect", help="summarise MCAP shards; draw a pile with its trials",
                         description="Counts, success rate, outcome histogram and truncation of MCAP shards.")
    ins.add_argument("files", nargs="+", metavar="FILE.mcap", help="shards (paths or globs)")
    ins.add_argument("--png", type=Path, metavar="OUT.png", help="draw a pile's depth with its trials")
    ins.add_argument("--pile", help="which pile to draw (default: the first)")

    exp = sub.add_parser("export", help="export a trained checkpoint as a TorchScript grasp planner",
                         description="Write a self-contained TorchScript planner (with its metadata) from a "
                         "warpick-train checkpoint.")
    exp.add_argument("checkpoint", type=Path, nargs="+",
                     help="warpick-train checkpoint (.ckpt); several trained alike make an ensemble (p: their mean)")
    exp.add_argument("--out", type=Path, required=True, metavar="planner.pt")
    exp.add_argument("--yaws", type=positive_int, default=8)
    exp.add_argument("--rows", type=positive_int, default=6)
    exp.add_argument("--cols", type=positive_int, default=6)
    exp.add_argument("--height-px", type=positive_int, default=500)
    exp.add_argument("--width-px", type=positive_int, default=500)
    exp.add_argument("--depth-min-m", type=float, default=0.3, help="smallest valid depth [m] (0.3)")
    exp.add_argument("--depth-max-m", type=float, default=0.7, help="largest valid depth [m] (0.7)")
    exp.add_argument("--empty-height-m", type=float, default=0.005,
                     help="a tray with no surface this high above the floor is empty [m] (0.005)")
    add_grasp_depth_argument(exp, "the training trials'")
    exp.add_argument("--symmetries", type=positive_int, default=1, metavar="N",
                     help="grasp-frame networks: average each candidate's p over the first N (1-4) of the crop's "
                     "training symmetries (1: none; N times the scoring cost)")

    pln = sub.add_parser("plan", help="plan a grasp on a depth image with an exported planner",
                         description="Print the best grasp in the world (with --camera, the robot's frame), or "
                         "'nothing to pick' when the tray is empty (no surface the planner's empty height above the "
                         "floor), the best p(success) is below --min-p, or every candidate's fingers would land where "
                         "the camera saw nothing (with --descent-check, or whose descent the map shows blocked); with --json the "
                         "answer's status is grasp, empty, below_min_p, unseen or blocked, beside every candidate ranked.")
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
    pln.add_argument("--descent-check", action="store_true",
                     help="never answer a candidate whose descent the height map shows blocked (a finger or the palm "
                     "would land on a surface it shows before the tips reach their target); all blocked: 'nothing "
                     "to pick'")
    pln.add_argument("--wall-height-m", type=float, default=0.08, metavar="M",
                     help="with --descent-check: the bin's walls around the map, their height above the floor (0.08)")
    pln.add_argument("--grip-check", action="store_true",
                     help="with --descent-check: prefer the candidates whose closing fingers the map shows meeting "
                     "something at most half the opening apart (a narrow grip); none such: the best clear one")

    evl = sub.add_parser(
        "evaluate", help="closed-loop picking: policies empty simulated trays, metrics per policy",
        description="Every policy faces the same seeded trays (by default stacked bins simulated with the reference "
        "geometry) and picks until a tray is empty, after --failures-in-row failures in a row, or when its attempts "
        "are spent. Prints successes per attempt, first-attempt success and clearance per policy with their 95 % "
        "Wilson intervals, failures by kind and how the trays' runs ended.")
    add_pile_arguments(evl, part_count=None)
    evl.set_defaults(part_count=None)
    evl.add_argument("--trays", type=positive_int, default=4, help="trays, each picked by every policy (4)")
    evl.add_argument("--trays-per-run", type=positive_int, default=4, metavar="K",
                     help="trays simulated together: one policy on K trays is one task (4)")
    evl.add_argument("--workers", type=positive_int, default=1, metavar="W",
                     help="processes sharing the runs of trays, one per core (1); the results do not depend on W")
    evl.add_argument("--store", type=Path, metavar="DIR",
                     help="keep each finished task here; a rerun with the same settings reuses them (resume)")
    evl.add_argument("--attempts", type=positive_int, help="pick budget per tray (twice the parts)")
    evl.add_argument("--failures-in-row", type=int_at_least(0), default=3,
                     help="a tray's run ends after this many failed attempts in a row (3; 0: only the budget)")
    evl.add_argument("--planner", action="append", metavar="[NAME=]planner.pt", help="an exported CNN planner (repeat)")
    evl.add_argument("--proposals", type=int_at_least(0), nargs="+", default=[0], metavar="N",
                     help="each planner scores the graspability index's N best distinct candidates instead of its grid "
                     "(0: the grid, the default); several values evaluate each planner once per value")
    evl.add_argument("--descent-check", nargs="+", choices=["off", "on"], default=["off"], metavar="off|on",
                     help="on: each planner skips candidates whose descent the depth image shows blocked (a finger "
                     "or the palm would land on a surface it sees); both values evaluate each planner once each")
    evl.add_argument("--grip-check", nargs="+", choices=["off", "on"], default=["off"], metavar="off|on",
                     help="on: each planner prefers candidates whose predicted grip, where the closing fingers first "
                     "meet the surface, is at most half the opening (warpick.candidates.NARROW_GRIP_SHARE); both "
                     "values evaluate each planner once each")
    evl.add_argument("--checked-proposals", action="store_true",
                     help="with --proposals N and --descent-check on: each planner's proposals are the index's N best "
                     "distinct candidates that pass the checks (the first N choices of graspability+dc, or "
                     "graspability+dc+gw with --grip-check on): it re-ranks what the checked index picks from")
    evl.add_argument("--baselines", nargs="*", default=["random", "top_most", "graspability"],
                     help="baseline policies (random top_most graspability graspability+dc graspability+dc+gw)")
    evl.add_argument("--proxy", choices=["boxes", "hulls", "reference"], default="reference",
                     help="collision geometry of the evaluation (reference)")
    add_grasp_depth_argument(evl, "15; a planner must have been trained or exported with it")
    evl.add_argument("--seed", type=non_negative_int, default=1000, help="tray seed (1000; unlike training's)")
    evl.add_argument("--out", type=Path, metavar="FILE.json", help="write the metrics and every attempt")
    evl.add_argument("--png", type=Path, metavar="FILE.png", help="bar chart of the metrics")
    evl.add_argument("--save-depth", type=Path, metavar="FILE.npy", help="the first tray's depth before any pick")
    evl.add_argument("--quiet", action="store_true", help="no progress bar")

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
    return parser
