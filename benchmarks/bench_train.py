"""Training speed of the grasp CNN on this CPU, for the paper-size and the CPU-small networks.

Run:  .venv/bin/python benchmarks/bench_train.py [--threads 2] [--batch 32] [--steps 8]

Times full training steps (forward, cross-entropy, backward, Adam) on random inputs of each
network's size, after two warm-up steps, with ``torch.set_num_threads(threads)``. Prints, last,
one JSON line of samples/s, and the data module's own rate (crop, normalisation, gripper
image; no workers). Plain PyTorch measured here earlier: ~24 samples/s for the paper-size network
at batch 32 with 2 threads.
"""

from __future__ import annotations

import argparse
import json
import time


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--batch", type=int, default=32)
    parser.add_argument("--steps", type=int, default=8)
    args = parser.parse_args()

    import torch

    from warpick.model import CPU_SMALL, PAPER, GraspCNN

    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    figures = {"threads": args.threads, "batch": args.batch, "reference_paper_samples_per_s": 24}
    for name, config in (("paper", PAPER), ("cpu_small", CPU_SMALL)):
        net = GraspCNN(config)
        opt = torch.optim.Adam(net.parameters(), lr=1e-4)
        n = config.input_px
        depth, gripper = torch.rand(args.batch, 1, n, n), torch.rand(args.batch, 1, n, n)
        label = torch.randint(0, 2, (args.batch,))

        def step():
            opt.zero_grad()
            loss = torch.nn.functional.cross_entropy(net(depth, gripper), label)
            loss.backward()
            opt.step()

        for _ in range(2):
            step()
        tick = time.perf_counter()
        for _ in range(args.steps):
            step()
        seconds = time.perf_counter() - tick
        figures[f"{name}_samples_per_s"] = round(args.steps * args.batch / seconds, 1)
        figures[f"{name}_parameters"] = sum(p.numel() for p in net.parameters())
    figures.update(_data_rate(args.batch))
    print(json.dumps(figures))


def _data_rate(batch: int) -> dict:
    """Samples/s of the data module alone (crop, normalise, gripper image), both input sizes."""
    import tempfile
    from pathlib import Path

    import numpy as np

    from warpick.camera import OrthoCamera
    from warpick.data import GraspDataModule
    from warpick.log import ShardWriter

    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "synthetic.mcap"
        rng = np.random.default_rng(0)
        with ShardWriter(path, metadata={}) as w:
            for p in range(4):
                depth = rng.uniform(0.45, 0.5, (500, 500)).astype(np.float32)
                w.write_pile(f"p{p}", depth, {"camera": OrthoCamera().to_dict(), "tray": {}, "parts": []}, time_ns=p)
                for k in range(64):
                    w.write_trial({"pile_id": f"p{p}", "x_m": 0.0, "y_m": 0.0, "u_px": float(rng.uniform(0, 500)),
                                   "v_px": float(rng.uniform(0, 500)), "yaw_rad": float(rng.uniform(0, 3)),
                                   "opening_m": 0.04, "success": bool(k % 2), "kind": "miss"}, time_ns=p)
        for name, input_px in (("paper", 250), ("cpu_small", 125)):
            dm = GraspDataModule([str(path)], batch_size=batch, input_px=input_px, augment=8, val_fraction=0.25)
            dm.setup("fit")
            loader = dm.train_dataloader()
            tick = time.perf_counter()
            count = sum(len(b[2]) for b in loader)
            out[f"{name}_data_samples_per_s"] = round(count / (time.perf_counter() - tick), 1)
    return out


if __name__ == "__main__":
    from warpick.errors import run_reporting_errors

    raise SystemExit(run_reporting_errors(main, prog=__file__.rsplit("/", 1)[-1]))
