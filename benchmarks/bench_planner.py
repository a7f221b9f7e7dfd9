"""Planner timing on this CPU: the direct scoring of every candidate, both networks, two grids.

Run:  .venv/bin/python benchmarks/bench_planner.py [--threads 2] [--repeats 2]

Builds planners with random weights for the paper-size and CPU-small networks on a 500 x 500
depth image and times ``forward`` for the paper's 288 candidates (8 yaws x 6 x 6) and a dense
grid (16 yaws x 12 x 12). This slice has only the direct path (every candidate through the CNN,
crops once per position, gripper images once per yaw): ``fast_ms`` and the ratio are null until
the exact fast path exists. The issue's goal: <= 100 ms for 288 candidates, paper-size network.
Prints, last, one JSON line.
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
    from warpick.model import CPU_SMALL, PAPER, GraspCNN
    from warpick.planner import CandidateGrid, build_planner

    torch.set_num_threads(args.threads)
    rng = np.random.default_rng(0)
    depth = torch.from_numpy(rng.uniform(0.45, 0.5, (500, 500)).astype(np.float32))
    figures = {"threads": args.threads, "goal_ms_288_paper": 100}
    with tempfile.TemporaryDirectory() as tmp:
        for name, net_config, input_px in (("paper", PAPER, 250), ("cpu_small", CPU_SMALL, 125)):
            torch.manual_seed(0)
            net = GraspCNN(net_config)
            features = FeatureConfig(crop_px=250, input_px=input_px)
            path = Path(tmp) / f"{name}.ckpt"
            torch.save({"state_dict": {f"net.{k}": v for k, v in net.state_dict().items()},
                        "warpick_features": features.to_dict(), "warpick_net": net_config.to_dict()}, path)
            for grid_name, grid in (("288", CandidateGrid()), ("dense_2304", CandidateGrid(16, 12, 12))):
                planner, _ = build_planner(path, grid=grid)
                planner(depth)  # warm-up
                tick = time.perf_counter()
                for _ in range(args.repeats):
                    planner(depth)
                ms = (time.perf_counter() - tick) / args.repeats * 1000
                figures[f"{name}_{grid_name}_naive_ms"] = round(ms, 1)
                figures[f"{name}_{grid_name}_fast_ms"] = None
                figures[f"{name}_{grid_name}_ratio"] = None
    print(json.dumps(figures))


if __name__ == "__main__":
    main()
