"""What boxes can do for a tube: the excess of k boxes around a straight tube, against k.

Run:  .venv/bin/python benchmarks/bench_tube_cover.py [--outer-mm 16] [--inner-mm 11] [--length-mm 48] [--max-k 12]

A tube's wall cannot be covered tightly by few boxes: each box that holds a piece of the wall
also holds some of the bore or of the space outside it. For a straight tube of the bundled tee's
and elbow's section (16 mm outer, 11 mm inner diameter by default) this prints, for k = 1 ..
``--max-k``, the excess (share of the boxes' union outside the tube) of

- ``layout``: k equal boxes, each the smallest box around one of k equal sectors of the wall
  (its outer face tangent to the tube), measured from the cross-section (seeded points); and
- ``sectors``: what :func:`warpick.refine.sector_pieces` and a minimum-volume box per piece give
  on the tube's mesh (the refined method's start for a part with a through hole), measured as
  ``warpick decompose`` measures (coverage and excess from points sampled in the mesh and the
  boxes).

A part made of such tubes (the tee: two axes; the elbow: a bend) needs that many boxes around
each stretch of tube to reach that excess, so the box budget it needs follows from the table.
This is the excess of one layout, not a proof that no other layout of k boxes does better.
Prints, last, one JSON line.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
os.environ.setdefault("WARP_CACHE_PATH", str(ROOT / ".cache" / "warp"))


def layout_excess(outer_m: float, inner_m: float, k: int, *, samples: int = 400_000, seed: int = 0) -> float:
    """Excess of k equal boxes around the k sectors of an annulus of radii ``outer_m`` > ``inner_m``
    (one box around the whole section for k = 1), from seeded points of the section's square."""
    points = np.random.default_rng(seed).uniform(-outer_m, outer_m, size=(samples, 2))
    if k == 1:
        union = np.ones(samples, dtype=bool)
    else:
        half_angle = np.pi / k
        width, depth = 2 * outer_m * np.sin(half_angle), outer_m - inner_m * np.cos(half_angle)
        union = np.zeros(samples, dtype=bool)
        for j in range(k):
            a = 2 * np.pi * j / k
            u = points @ np.array([np.cos(a), np.sin(a)])
            v = points @ np.array([-np.sin(a), np.cos(a)])
            union |= (u <= outer_m) & (u >= outer_m - depth) & (np.abs(v) <= width / 2)
    union_area = union.mean() * (2 * outer_m) ** 2
    return float(1.0 - np.pi * (outer_m**2 - inner_m**2) / union_area)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--outer-mm", type=float, default=16.0)
    parser.add_argument("--inner-mm", type=float, default=11.0)
    parser.add_argument("--length-mm", type=float, default=48.0)
    parser.add_argument("--max-k", type=int, default=12)
    args = parser.parse_args()
    if not 0 < args.inner_mm < args.outer_mm or args.length_mm <= 0 or args.max_k < 1:
        parser.error("need 0 < --inner-mm < --outer-mm, --length-mm > 0 and --max-k >= 1")

    import trimesh

    from warpick.boxfit import stack_boxes
    from warpick.refine import as_manifold, box_quality, piece_box, sector_pieces

    outer, inner, length = args.outer_mm / 2000, args.inner_mm / 2000, args.length_mm / 1000
    mesh = trimesh.creation.annulus(r_min=inner, r_max=outer, height=length, sections=96)
    whole = as_manifold(mesh)
    rows = []
    for k in range(1, args.max_k + 1):
        pieces = sector_pieces(whole, np.zeros(3), np.array([0.0, 0.0, 1.0]), k, 0.0)
        coverage, excess = box_quality(mesh, stack_boxes([piece_box(p) for p in pieces]), samples=40_000, seed=0)
        rows.append({"k": k, "layout_excess": round(layout_excess(outer, inner, k), 3),
                     "sectors_excess": round(excess, 3), "sectors_coverage": round(coverage, 4)})
        print(f"k {k:2d}  layout {rows[-1]['layout_excess']:.3f}  sectors {excess:.3f} (coverage {coverage:.3f})",
              flush=True)
    print(json.dumps({"outer_mm": args.outer_mm, "inner_mm": args.inner_mm, "length_mm": args.length_mm,
                      "tube_share_of_its_box": round(1 - layout_excess(outer, inner, 1), 3), "rows": rows}))


if __name__ == "__main__":
    from warpick.errors import run_reporting_errors

    raise SystemExit(run_reporting_errors(main, prog=__file__.rsplit("/", 1)[-1]))
