"""Stacked bins: pile statistics and settling cost of the default bins, per part and for mixes.

Run:  .venv/bin/python benchmarks/bench_piles.py [--piles 8] [--workers 2] [--fill 1.0]

For every bundled part alone, every held-out part alone (``data/heldout``, never tuned on), the
five-part mix of ``bench_sim.py`` and a held-out mix, settles ``--piles`` default bins (the
``column`` drop, the default fill) in one model and measures them from the settled poses and
exact meshes: share of parts resting on others, floor coverage, pile height, parts visible
from above, and the wall time per pile on one core. The five-part mix is also dropped with the
earlier ``layers`` generator, the comparison of drop methods. Prints a table, then, last, one
JSON line with every figure and the goals for stacked bins: >= 40 % resting, >= 50 % of the floor
covered, median pile height >= twice the smallest part's thickness.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
os.environ.setdefault("WARP_CACHE_PATH", str(ROOT / ".cache" / "warp"))

MIX = ["hex_prism", "elliptic_cylinder", "l_bracket", "hex_nut", "pipe_tee"]
GOALS = {"resting_share": 0.40, "floor_coverage": 0.50, "height_over_thickness": 2.0}


def measure(label: str, catalogs: list[str], names: list[str], method: str, piles: int, fill: float, seed: int) -> dict:
    import multiprocessing

    import numpy as np

    import warpick
    from warpick.piles import PileConfig, PileStatistics, count_for_fill, discard_reason_kind, settle, summarize, thickness_m
    from warpick.scene import Scene

    by_name = {p.name: p for c in catalogs for p in warpick.load_catalog(c)}
    parts = [by_name[n] for n in names]
    count = count_for_fill(parts, fill)
    config = PileConfig(method=method)
    settle(Scene(parts, part_count=1, worlds=1), [0], config=config)  # compile outside the timing
    scene = Scene(parts, part_count=count, worlds=piles)
    tick = time.perf_counter()
    result = settle(scene, [seed * 1000 + k for k in range(piles)], config=config)
    wall = time.perf_counter() - tick
    statistics = PileStatistics(scene, config=config)
    stats = [statistics(p.poses, p.present, p.resting_on) for p in result if p.ok]
    summary = summarize(stats)
    thickness = min(thickness_m(p) for p in parts)
    discarded: dict[str, int] = {}
    for p in result:
        if not p.ok:
            kind = discard_reason_kind(p.reason)
            discarded[kind] = discarded.get(kind, 0) + 1
    row = {
        "bin": label, "method": method, "parts": names, "part_count": count, "piles": piles,
        "settled_piles": len(stats), "discarded": discarded, "spilled_parts": int(sum(p.spilled for p in result)),
        "settle_sim_s_median": round(float(np.median([p.settle_s for p in result])), 3),
        "wall_s_per_pile_one_core": round(wall / piles, 2),
        "min_separation_mm_worst": round(min(p.min_separation_m for p in result) * 1000, 3),
        "thickness_m": round(thickness, 4), "process": multiprocessing.current_process().name,
    }
    if stats:
        medians = {k: summary[k]["median"] for k in ("resting_share", "supported_share", "floor_coverage", "height_m",
                                                     "visible_share")}
        row.update(medians)
        row["height_over_thickness"] = round(medians["height_m"] / thickness, 2)
        row["goals_met"] = {k: bool(row[k] >= v) for k, v in GOALS.items()}
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--piles", type=int, default=8)
    parser.add_argument("--workers", type=int, default=2, help="processes (one per core)")
    parser.add_argument("--fill", type=float, default=None, help="fill level (default: warpick's default)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--only", nargs="*", help="bins to run (labels), default all")
    args = parser.parse_args()

    import warpick
    from warpick.simulate import DEFAULT_FILL

    fill = DEFAULT_FILL if args.fill is None else args.fill
    bundled = str(warpick.bundled_catalog())
    heldout = str(ROOT / "data" / "heldout" / "parts.json")
    jobs = [(p.name, [bundled], [p.name], "column") for p in warpick.bundled_parts()]
    held = [p.name for p in warpick.load_catalog(heldout)]
    jobs += [(f"heldout:{n}", [heldout], [n], "column") for n in held]
    jobs += [("mix5", [bundled], MIX, "column"), ("mix5", [bundled], MIX, "layers"),
             ("heldout:mix", [heldout], held, "column")]
    if args.only:
        jobs = [j for j in jobs if j[0] in args.only]
    tick = time.perf_counter()
    rows = []
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        futures = {pool.submit(measure, label, cats, names, method, args.piles, fill, args.seed): (label, method)
                   for label, cats, names, method in jobs}
        for future in as_completed(futures):
            label, method = futures[future]
            try:
                rows.append(future.result())
            except Exception as exc:  # one failing bin is reported, the others still count
                rows.append({"bin": label, "method": method, "error": f"{type(exc).__name__}: {exc}"})
            print(json.dumps(rows[-1]), flush=True)  # each bin as it ends: a killed run keeps what it did
    rows = [r for r in rows if "error" not in r] + [r for r in rows if "error" in r]
    print(f"{'bin':26s} {'drop':7s} {'parts':>5s} {'resting':>7s} {'floor':>6s} {'height':>7s} {'h/thick':>7s} "
          f"{'visible':>7s} {'s/pile':>7s} {'ok':>5s} goals")
    for r in rows:
        if "error" in r:
            print(f"{r['bin']:26s} {r['method']:7s} failed: {r['error']}")
            continue
        met = r.get("goals_met", {})
        print(f"{r['bin']:26s} {r['method']:7s} {r['part_count']:5d} {r.get('resting_share', float('nan')):7.2f} "
              f"{r.get('floor_coverage', float('nan')):6.2f} {r.get('height_m', float('nan')) * 1000:5.0f}mm "
              f"{r.get('height_over_thickness', float('nan')):7.1f} {r.get('visible_share', float('nan')):7.2f} "
              f"{r['wall_s_per_pile_one_core']:7.1f} {r['settled_piles']:2d}/{r['piles']:<2d} "
              f"{'all' if met and all(met.values()) else ','.join(k for k, v in met.items() if not v) or '-'}")
    print(json.dumps({"fill": fill, "goals": GOALS, "wall_s": round(time.perf_counter() - tick, 1), "bins": rows}))


if __name__ == "__main__":
    from warpick.errors import run_reporting_errors

    raise SystemExit(run_reporting_errors(main, prog=__file__.rsplit("/", 1)[-1]))
