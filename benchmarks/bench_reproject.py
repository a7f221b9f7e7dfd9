"""Pinhole depth → the planner's height map: time and fidelity on a default stacked bin.

Run:  .venv/bin/python benchmarks/bench_reproject.py [--tilt-deg 30] [--repeats 20]

Settles one default stacked bin of the five-part mix (74 parts; its statistics are printed with
the figures), renders it through each sensor profile from ``--tilt-deg`` off vertical, 0.6 m
from the floor's centre (the exact meshes, ideal and with the ``stereo`` noise model), and
reprojects the image into the planner's 500 x 500 map of 0.5 mm cells
(:func:`warpick.sensor.reproject`). Per profile: the reprojection time (sensor units → metres →
map, median of ``--repeats`` after a warm-up that fills the ray cache), the share of the map
seen (covered by the sensor's surface; the rest is filled), and on the cells seen the agreement
with the top-down render of the same bin (|error| ≤ 1 mm). The issue's goal: ≤ 50 ms for 1280 x 720. Prints, last, one JSON line.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
os.environ.setdefault("WARP_CACHE_PATH", str(ROOT / ".cache" / "warp"))

PARTS = ["hex_prism", "elliptic_cylinder", "l_bracket", "hex_nut", "pipe_tee"]
PROFILES = ["realsense-d435-1280x720", "realsense-d415-1280x720", "realsense-d435-848x480", "kinect-v1-640x480"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tilt-deg", type=float, nargs="+", default=[10.0, 30.0])
    parser.add_argument("--distance-m", type=float, default=0.6)
    parser.add_argument("--repeats", type=int, default=20)
    args = parser.parse_args()

    import numpy as np

    import warpick
    from warpick.camera import OrthoCamera, PinholeCamera
    from warpick.piles import PileStatistics, settle, summarize
    from warpick.scene import Scene
    from warpick.sensor import DepthNoise, reproject, sensor_depth_m
    from warpick.simulate import SimulateConfig

    by_name = {p.name: p for p in warpick.bundled_parts()}
    parts = [by_name[n] for n in PARTS]
    config = SimulateConfig().for_parts(parts)
    scene = Scene(parts, part_count=config.part_count, worlds=1)
    pile = settle(scene, [11])[0]
    stats = summarize([PileStatistics(scene)(pile.poses, pile.present, pile.resting_on).to_dict()])
    grid = OrthoCamera()  # the planner's map: 500 x 500 cells of 0.5 mm, floor 0.5 m below
    top_down = scene.depth_renderer(grid).render(pile.poses)
    rows = {}
    rng = np.random.default_rng(0)
    for tilt_deg in args.tilt_deg:
        tilt = math.radians(tilt_deg)
        position = (0.0, -args.distance_m * math.sin(tilt), args.distance_m * math.cos(tilt))
        for name in PROFILES:
            camera = PinholeCamera.looking_at(PinholeCamera.profile(name, position_m=position), (0.0, 0.0, 0.0))
            clean = scene.depth_renderer(camera).render(pile.poses)
            row = {"size_px": [camera.width_px, camera.height_px]}
            for noise_name, image in (("ideal", clean), ("stereo", DepthNoise.preset("stereo").apply(clean, rng))):
                raw = np.where(np.isfinite(image), np.round(image / camera.depth_scale_m), 0).astype(np.uint16)
                reproject(sensor_depth_m(raw, camera), camera, grid)  # the ray cache, Warp's start
                times = []
                for _ in range(args.repeats):
                    tick = time.perf_counter()
                    heights = reproject(sensor_depth_m(raw, camera), camera, grid)
                    times.append(time.perf_counter() - tick)
                both = heights.seen & np.isfinite(top_down)
                error = np.abs(heights.depth_m - top_down)[both]
                row[noise_name] = {"ms": round(float(np.median(times)) * 1000, 1),
                                   "seen_share": round(float(heights.seen.mean()), 3),
                                   "sample_gap_cells": round(heights.sample_gap_cells, 2),
                                   "within_1mm_share": round(float((error <= 0.001).mean()), 3),
                                   "median_error_mm": round(float(np.median(error)) * 1000, 3)}
            rows[f"{name}@{tilt_deg:g}deg"] = row
            print(name, f"{tilt_deg:g} deg", json.dumps(row))
    print(json.dumps({"tilt_deg": args.tilt_deg, "distance_m": args.distance_m, "map_px": [grid.width_px, grid.height_px],
                      "map_cell_m": grid.pixel_size_m, "parts_per_pile": config.part_count, "pile_stats": stats,
                      "profiles": rows, "python": sys.version.split()[0], "numpy": np.__version__}))


if __name__ == "__main__":
    from warpick.errors import run_reporting_errors

    raise SystemExit(run_reporting_errors(main, prog=__file__.rsplit("/", 1)[-1]))
