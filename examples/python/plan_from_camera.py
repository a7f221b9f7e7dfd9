"""Plan a grasp from a depth camera's image, answered in the robot's frame.

    python plan_from_camera.py planner.pt depth.png camera.json [--min-p 0.5]

``depth.png``: the sensor's 16-bit depth image (units of the camera file's ``depth_scale_m``, 0 for
no depth), or a ``.npy`` of float metres. ``camera.json``: intrinsics (or a profile), the
camera's pose in the robot's frame (``camera_to_world``, the hand-eye calibration) and the bin's
pose there (``bin``). warpick reprojects the image over the bin into the height map the planner
was trained on, fills what the camera could not see (and refuses an image where too much is
missing), scores the candidates, and gives back the best grasp in metres and radians in the robot's
frame. Prints one JSON line; exit status 1 with a one-line reason when it cannot answer.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

import warpick


def read_depth(path: str) -> np.ndarray:
    if path.endswith(".npy"):
        return np.load(path)
    from PIL import Image

    return np.array(Image.open(path))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("planner")
    parser.add_argument("depth")
    parser.add_argument("camera")
    parser.add_argument("--min-p", type=float, default=0.0)
    args = parser.parse_args(argv)
    try:
        planner = warpick.Planner.load(args.planner)
        camera = warpick.Camera.from_file(args.camera)
        bin_pose = warpick.BinPose.from_file(args.camera)
        plan = planner.plan(read_depth(args.depth), camera=camera, bin_pose=bin_pose, min_p=args.min_p)
    except warpick.WarpickError as error:
        print(f"plan_from_camera: {error}", file=sys.stderr)
        return 1
    best = plan.best
    print(json.dumps({"status": plan.status, "x_m": best["x_m"], "y_m": best["y_m"], "z_m": best["z_m"],
                      "yaw_rad": best["yaw_rad"], "opening_m": best["opening_m"], "p_success": best["p_success"],
                      "filled_share": plan.filled_share, "runner_up": plan.ranked[1] if len(plan.ranked) > 1 else None}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
