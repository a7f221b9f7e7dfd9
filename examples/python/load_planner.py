"""Use an exported planner in a plain torch program (warpick is not needed).

    python load_planner.py planner.pt heightmap.npy

``heightmap.npy``: the float32 [H, W] top-down height map in metres that the planner reads (its
metadata says the size, the pixel size and the axes). Prints the best grasp as one JSON line, in
pixels and in metres from the map's centre (x right, y up the image), with the planner's status.
"""

from __future__ import annotations

import json
import sys

import numpy as np
import torch


def main(argv=None) -> int:
    planner_path, depth_path = (argv if argv is not None else sys.argv[1:])[:2]
    extra = {"warpick.json": ""}
    planner = torch.jit.load(planner_path, map_location="cpu", _extra_files=extra)
    metadata = json.loads(extra["warpick.json"])
    depth = torch.from_numpy(np.load(depth_path).astype(np.float32))
    try:
        out = planner(depth, 0.0)
    except Exception as error:  # the planner refuses input it was not made for, with a reason
        message = str(error)
        start = message.rfind("warpick planner: ")
        print(message[start:].splitlines()[0] if start >= 0 else message.splitlines()[0], file=sys.stderr)
        return 1
    u, v, yaw, p = out["best"].tolist()
    height, width = metadata["image_hw_px"]
    size = metadata["pixel_size_m"]
    status = metadata["outputs"]["status"][str(int(out["status"]))]
    print(json.dumps({"status": status, "u_px": u, "v_px": v, "x_m": (u - (width - 1) / 2) * size,
                      "y_m": -(v - (height - 1) / 2) * size, "yaw_rad": yaw, "p_success": p,
                      "candidates": int(out["grasps"].shape[0])}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
