"""Box compounds: excess and time of the paper's boxes against the refined ones, and the curve.

Run:  .venv/bin/python benchmarks/bench_boxes.py [--curve-boxes 32] [--png boxes_curve.png]

For every bundled part (``data/parts``) and every held-out part (``data/heldout``, never used to
tune the refinement): boxes, coverage, excess and seconds of ``approximate(method="boxes")`` (one
box per CoACD convex part, the paper's: CoACD's and the fit's seconds) and ``method="refined"`` with at
most 10 boxes (seconds from an empty cache: CoACD, run beside the split's other starts, included), and the
refined split's excess against its box count up to ``--curve-boxes`` (where more boxes stop
paying). Issue 14's goals (<= 10 boxes, coverage >= 0.99): excess <= 0.10 on solid parts, at
most half the paper's elsewhere. Prints, last, one JSON line.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--curve-boxes", type=int, default=32)
    parser.add_argument("--png", type=Path, help="draw excess against boxes per part")
    args = parser.parse_args()

    from warpick.approximation import approximate
    from warpick.refine import refined_curve
    from warpick.mesh import load_part

    warnings.simplefilter("ignore")
    rows = []
    for folder in ("parts", "heldout"):
        for path in sorted((ROOT / "data" / folder).glob("*.obj")):
            part = load_part(path)
            row = {"part": part.name, "set": "bundled" if folder == "parts" else "held out"}
            with tempfile.TemporaryDirectory() as cache:
                # Cold, as a user's first `warpick decompose --method refined`: CoACD runs beside the
                # refined split's other starts; the paper's boxes are cached on the way.
                for method in ("refined", "boxes"):
                    a = approximate(part.mesh, method=method, max_boxes=10, cache_dir=cache)
                    row[method] = {"boxes": a.box_count, "coverage": round(a.coverage, 4),
                                   "excess": round(a.excess, 3), "seconds": round(a.seconds, 1)}
            row["curve"] = [[n, round(c, 4), round(e, 3)] for n, c, e in refined_curve(part.mesh, max_boxes=args.curve_boxes)]
            print(f"{part.name:18s} {row['set']:8s} paper {row['boxes']['excess']:.3f} ({row['boxes']['boxes']}, "
                  f"{row['boxes']['seconds']:.1f} s) refined {row['refined']['excess']:.3f} ({row['refined']['boxes']}, "
                  f"{row['refined']['seconds']:.1f} s); curve "
                  + " ".join(f"{n}:{e:.2f}" for n, _, e in row["curve"] if n in (1, 2, 4, 8, 10, 16, 24, 32)), flush=True)
            rows.append(row)
    if args.png is not None:
        _draw(args.png, rows)
    print(json.dumps({"curve_boxes": args.curve_boxes, "parts": rows}))


def _draw(path: Path, rows) -> None:
    from warpick.viz import save_curve_picture

    curves = {f"{r['part']}{' (held out)' if r['set'] != 'bundled' else ''}": ([c[0] for c in r["curve"]],
                                                                             [c[2] for c in r["curve"]]) for r in rows}
    save_curve_picture(path, curves, xlabel="boxes (refined split of the whole mesh)",
                       ylabel="excess (share of the boxes outside the part)", threshold=0.10,
                       title="excess against boxes; dotted: the solid parts' goal (0.10)",
                       dashed=[name for name in curves if name.endswith("(held out)")])


if __name__ == "__main__":
    from warpick.errors import run_reporting_errors

    raise SystemExit(run_reporting_errors(main, prog=__file__.rsplit("/", 1)[-1]))
