"""The graspability index: against explicit geometry, on a lone block, and with the descent check."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from warpick.camera import OrthoCamera, heights_from_depth
from warpick.policies import GraspabilityPolicy, View
from warpick.gripper import Gripper
from warpick.tray import Tray



def _brute_force_level(policy: GraspabilityPolicy, gripper: Gripper, opening_m: float, hz: np.ndarray, level: float,
                       yaw_index: int, row: int, col: int, wall_m: float) -> float:
    """The index at one cell by explicit geometry: every cell's centre tested against the
    closing rectangle and the finger rectangles at this yaw."""
    cell = policy.cell_m
    rows, cols = hz.shape
    vv, uu = np.mgrid[-rows:2 * rows, -cols:2 * cols]
    heights = np.full(vv.shape, wall_m)  # outside the image: the walls
    heights[rows:2 * rows, cols:2 * cols] = hz
    du, dv = (uu - col) * cell, (vv - row) * cell
    phi = -yaw_index * math.pi / policy.yaws
    along, across = du * math.cos(phi) + dv * math.sin(phi), -du * math.sin(phi) + dv * math.cos(phi)
    in_width = np.abs(across) <= gripper.finger_width_m / 2
    closing = (np.abs(along) <= opening_m / 2) & in_width
    reach = opening_m / 2 + gripper.finger_thickness_m
    fingers = (np.abs(along) > opening_m / 2 - cell / 2) & (np.abs(along) <= reach + cell / 2) & in_width
    contact = (heights[closing] >= level).mean()
    collision = (heights[fingers] > level - policy.grasp_depth_m).any()
    centre = level <= hz[row, col] < level + policy.level_step_m
    return float(contact * (not collision) * centre)


def test_graspability_convolution_equals_explicit_geometry():
    rng = np.random.default_rng(0)
    hz = np.zeros((40, 40), np.float32)
    for _ in range(5):  # a few blocks of 8-30 mm
        r, c = rng.integers(0, 34, 2)
        hz[r : r + rng.integers(4, 12), c : c + rng.integers(4, 12)] = rng.uniform(0.008, 0.03)
    policy, gripper, opening = GraspabilityPolicy(), Gripper(), 0.03
    contact_t, collision_t = policy.templates(gripper, opening)
    pad = contact_t.shape[-1] // 2
    wall = 0.08
    padded = F.pad(torch.from_numpy(hz)[None, None], (pad, pad, pad, pad), value=wall)
    for level in (0.03, 0.02, 0.012):
        maps = policy.level_map(padded, torch.from_numpy(hz), level, contact_t, collision_t).numpy()
        for yaw_index, row, col in [(0, 20, 20), (3, 10, 30), (5, 30, 8), *zip(rng.integers(0, 8, 12),
                                                                                rng.integers(0, 40, 12),
                                                                                rng.integers(0, 40, 12))]:
            expected = _brute_force_level(policy, gripper, opening, hz, level, int(yaw_index), int(row), int(col), wall)
            assert maps[yaw_index, row, col] == pytest.approx(expected, abs=1e-5)


def test_graspability_picks_a_lone_block_across_its_narrow_side():
    """A 20 x 60 mm block, 20 mm high, in the middle of an empty tray: grasp it across 20 mm."""
    camera = OrthoCamera(250, 250, 0.001)
    depth = np.full((250, 250), 0.5, np.float32)
    depth[115:135, 95:155] = 0.48  # v (rows) 20 mm, u (columns) 60 mm: the long axis along world x
    points = heights_from_depth(depth, camera)

    class _Scene:
        tray, gripper, opening_m = Tray(), Gripper(), 0.05

    grasp = GraspabilityPolicy()(View(depth, camera, points, None, _Scene(), np.random.default_rng(0)))
    assert abs(grasp.x_m) <= 0.025 and abs(grasp.y_m) <= 0.004
    assert abs(math.sin(grasp.yaw_rad)) == pytest.approx(1.0, abs=0.1)  # closing along world y


def test_the_index_with_the_descent_check_skips_a_grasp_whose_palm_lands_on_a_taller_neighbour():
    """graspability+dc: the index's best candidate whose descent by the simulator's rule the depth does
    not show blocked; the plain index's best, on a block beside a 70 mm shelf, puts the palm on it."""
    from warpick.grasps import Grasp, descent_blockage_m, descent_rule
    from warpick.pick import TrialConfig
    from warpick.policies import POLICIES, policy_identity

    camera = OrthoCamera(250, 250, 0.001)
    depth = np.full((250, 250), 0.5, np.float32)
    depth[115:135, 95:155] = 0.48  # the 20 mm block of the test above
    depth[162:, :] = 0.43  # a 70 mm shelf 27 mm beyond its side: higher than the palm above the tips' target
    points = heights_from_depth(depth, camera)

    class _Scene:
        tray, gripper, opening_m = Tray(), Gripper(), 0.05

    def view(failed=()):
        return View(depth, camera, points, None, _Scene(), np.random.default_rng(0), list(failed))

    def blockage(xy_yaw):
        return descent_blockage_m(points, Grasp(*map(float, xy_yaw), 0.05), _Scene(), **descent_rule())

    plain, checked = GraspabilityPolicy(), POLICIES["graspability+dc"]()
    candidates, _, _ = plain.ranked(view())
    g = plain(view())
    assert blockage([g.x_m, g.y_m, g.yaw_rad]) > 0.0  # the index alone: blocked
    first = next(k for k in range(len(candidates)) if blockage(candidates[k]) <= 0.0)  # brute force, best first
    seen = view()
    g = checked(seen)
    assert [g.x_m, g.y_m, g.yaw_rad] == pytest.approx(candidates[first].tolist())
    assert seen.score == plain.ranked(view())[1][first]  # its graspability, kept by the closed loop
    failed = Grasp(*map(float, candidates[first]), 0.05)
    g = checked(view([failed]))  # that one failed: the next clear one that repeats no failure
    assert blockage([g.x_m, g.y_m, g.yaw_rad]) <= 0.0
    assert math.hypot(g.x_m - failed.x_m, g.y_m - failed.y_m) > 0.01 or abs(g.yaw_rad - failed.yaw_rad) > math.pi / 16
    # Trials that aim the tips shallower (View.descent, the trial's rule): the first candidate clear by that rule.
    shallow = descent_rule(TrialConfig(grasp_depth_m=0.004))
    clear_shallow = [k for k in range(len(candidates)) if descent_blockage_m(
        points, Grasp(*map(float, candidates[k]), 0.05), _Scene(), **shallow) <= 0.0]
    seen = view()
    seen.descent = shallow
    g = checked(seen)
    assert [g.x_m, g.y_m, g.yaw_rad] == pytest.approx(candidates[clear_shallow[0]].tolist())
    assert clear_shallow[0] < first  # tips 4 mm into the block keep the palm above the shelf: an earlier one is clear
    assert checked.name == "graspability+dc" and plain.name == "graspability"
    assert policy_identity(checked)["settings"]["descent_check"] is True
    assert "descent_check" not in policy_identity(plain)["settings"]
