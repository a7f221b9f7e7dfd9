"""The bundled planner (data/planners/ranker.pt): the file its record describes, one that fits the
closed loop's current defaults, and an answer on a lone part that is on the part."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
PLANNER = ROOT / "data" / "planners" / "ranker.pt"
RECORD = ROOT / "data" / "planners" / "ranker.json"


@pytest.fixture(scope="module")
def record() -> dict:
    return json.loads(RECORD.read_text())


@pytest.fixture(scope="module")
def planner():
    from warpick.planner import Planner

    return Planner.load(PLANNER)


def test_the_bundled_planner_is_the_file_its_record_describes(record, planner):
    data = PLANNER.read_bytes()
    assert record["file"] == PLANNER.name and record["bytes"] == len(data)
    assert record["sha256"] == hashlib.sha256(data).hexdigest()
    for key, value in record["planner"].items():
        assert planner.metadata[key] == value, key
    training = record["training"]
    assert training["trials"] == sum(s["trials"] for s in training["shards"]) > 0
    assert all(s["complete"] for s in training["shards"])


def test_the_bundled_planner_fits_the_closed_loops_defaults(planner):
    """What `bench_closed_loop.py --planner ranker=data/planners/ranker.pt --proposals 16
    --descent-check on` runs: the default gripper, camera and descent rule (a change to any refuses it)."""
    from warpick.camera import OrthoCamera
    from warpick.evaluate import ClosedLoopConfig
    from warpick.grasps import descent_rule
    from warpick.policies import PlannerPolicy

    config = ClosedLoopConfig()
    policy = PlannerPolicy(PLANNER, proposals=16, descent_check=True)
    policy.check(gripper=config.gripper, camera=OrthoCamera(), trial=config.trial)
    assert planner.metadata["gripper_sha256"] == config.gripper.sha256()
    assert planner.metadata["descent"] == descent_rule(config.trial)


def _lone_block(meta: dict, *, centre_px: tuple[int, int], size_m: tuple[float, float], height_m: float):
    """A depth image [m] of the planner's camera: the bare floor and one block, its sides along the
    image axes (``size_m``: along u, along v)."""
    h, w = meta["image_hw_px"]
    depth = np.full((h, w), meta["floor_depth_m"], np.float32)
    half_u, half_v = (int(round(s / meta["pixel_size_m"] / 2)) for s in size_m)
    u, v = centre_px
    depth[v - half_v : v + half_v, u - half_u : u + half_u] -= height_m
    return depth


def test_the_bundled_planner_grasps_a_lone_part_and_not_the_floor(planner):
    """A 20 x 40 mm block, 17 mm high (a hex prism's size, lying down) on the bare floor: the best of
    every candidate is on the block, and it outranks every grasp of the empty floor (ranking is what
    the planner acts on; a bare floor is never in its training bins, so its p there is no calibrated
    chance, and an empty tray is the module's ``status``, not a low p)."""
    meta = planner.metadata
    centre = (300, 220)
    depth = _lone_block(meta, centre_px=centre, size_m=(0.020, 0.040), height_m=0.017)
    answer = planner(depth)
    u, v, _, p_best = (float(x) for x in answer["best"])
    pixel = meta["pixel_size_m"]
    assert abs(u - centre[0]) * pixel <= 0.010 + 1e-9 and abs(v - centre[1]) * pixel <= 0.020 + 1e-9
    rng = np.random.default_rng(0)
    floor_u = rng.uniform(80, 160, 64)  # 70-110 mm left of and 60-110 mm below the block's centre:
    floor_v = rng.uniform(340, 440, 64)  # the block is beyond the fingers' reach
    p_floor = planner.score(depth, floor_u, floor_v, rng.uniform(0, np.pi, 64))
    assert float(p_floor.max()) < p_best
