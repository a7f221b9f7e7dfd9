"""Planner timing on this CPU: naive against shared scoring, both networks, two grids.

Run:  .venv/bin/python benchmarks/bench_planner.py [--threads 2] [--repeats 2]

Builds planners with random weights for the paper-size and CPU-small networks on a 500 x 500
depth image and times ``forward`` for the paper's 288 candidates (8 yaws x 6 x 6) and a dense
grid (16 yaws x 12 x 12): naive (every candidate's own crop and gripper image through the CNN)
against the planner's shared scoring (the depth branch once over the whole image, the gripper
branch once per yaw at build time, conv 3 split), with the largest difference of their
p(success); also the TorchScript artefact's time (and with its descent check, every
candidate's footprints against the image, and with its grip check too, every candidate's closing
strip), and the per-position path that depth
normalised per crop (``depth_reference="crop"``) takes. The issue's goal: <= 100 ms for 288
candidates with the paper-size network. Prints, last, one JSON line.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()

    import numpy as np
    import torch

    from warpick.features import FeatureConfig
    from warpick.gripper import Gripper
    from warpick.model import CPU_SMALL, PAPER, GraspCNN
    from warpick.export import CandidateGrid, build_planner

    torch.set_num_threads(args.threads)
    rng = np.random.default_rng(0)
    depth = torch.from_numpy(rng.uniform(0.45, 0.5, (500, 500)).astype(np.float32))
    figures = {"threads": args.threads, "goal_ms_288_paper": 100}
    with tempfile.TemporaryDirectory() as tmp:
        for name, net_config, input_px, reference in (("paper", PAPER, 250, "image"), ("cpu_small", CPU_SMALL, 125, "image"),
                                                      ("paper_crop_ref", PAPER, 250, "crop")):
            torch.manual_seed(0)
            net = GraspCNN(net_config)
            features = FeatureConfig(crop_px=250, input_px=input_px, depth_reference=reference)
            path = Path(tmp) / f"{name}.ckpt"
            gripper = {"gripper": Gripper().to_dict(), "sha256": Gripper().sha256(), "opening_m": 0.05}
            torch.save({"state_dict": {f"net.{k}": v for k, v in net.state_dict().items()},
                        "warpick_features": features.to_dict(), "warpick_net": net_config.to_dict(),
                        "warpick_gripper": gripper}, path)
            grids = (("288", CandidateGrid()), ("dense_2304", CandidateGrid(16, 12, 12)))
            for grid_name, grid in grids[:1] if reference == "crop" else grids:
                planner, _ = build_planner(path, grid=grid)
                fast_ms, out = _time(lambda: planner(depth), args.repeats)
                naive_ms, naive_p = _time(lambda: _naive(planner, depth), args.repeats)
                figures[f"{name}_{grid_name}_naive_ms"] = round(naive_ms, 1)
                figures[f"{name}_{grid_name}_fast_ms"] = round(fast_ms, 1)
                figures[f"{name}_{grid_name}_ratio"] = round(naive_ms / fast_ms, 2)
                figures[f"{name}_{grid_name}_max_abs_dp"] = float((out["grasps"][:, 3] - naive_p).abs().max())
                if grid_name == "288":
                    scripted = torch.jit.script(planner)
                    figures[f"{name}_{grid_name}_scripted_ms"] = round(_time(lambda: scripted(depth), args.repeats)[0], 1)
                    checked_ms = _time(lambda: scripted(depth, 0.0, True, 0.08), args.repeats)[0]
                    figures[f"{name}_{grid_name}_scripted_descent_check_ms"] = round(checked_ms, 1)
                    both_ms = _time(lambda: scripted(depth, 0.0, True, 0.08, True), args.repeats)[0]
                    figures[f"{name}_{grid_name}_scripted_descent_grip_check_ms"] = round(both_ms, 1)
    print(json.dumps(figures))


def _time(fn, repeats: int):
    result = fn()  # warm-up
    tick = time.perf_counter()
    for _ in range(repeats):
        result = fn()
    return (time.perf_counter() - tick) / repeats * 1000, result


def _naive(planner, depth):
    """Every candidate's own crop and gripper image through the CNN, in one batch."""
    import torch

    from warpick.features import crop_and_normalise, despeckled_m, draw_grippers

    if planner.despeckle:
        depth = despeckled_m(depth)
    positions = planner.u_px.shape[0]
    u, v = planner.u_px.repeat(planner.yaws), planner.v_px.repeat(planner.yaws)
    yaw = planner.yaw_rad.repeat_interleave(positions)
    d = crop_and_normalise(depth, u, v, planner.crop_px, planner.input_px, planner.depth_scale_m, planner.depth_clip,
                           planner.image_reference)
    g = draw_grippers(yaw, torch.full_like(yaw, planner.opening_m), planner.input_px, planner.input_pixel_size_m,
                      planner.finger_thickness_m, planner.finger_width_m, planner.line_px)
    with torch.no_grad():
        return torch.softmax(planner.net(d, g), dim=1)[:, 1]


if __name__ == "__main__":
    from warpick.errors import run_reporting_errors

    raise SystemExit(run_reporting_errors(main, prog=__file__.rsplit("/", 1)[-1]))
