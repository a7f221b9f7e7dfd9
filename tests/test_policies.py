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


def test_the_grip_check_takes_the_best_candidate_that_grips_narrow_and_falls_back_to_the_descent_check():
    """graspability+dc+gw: the index's best candidate whose descent is clear and whose predicted grip
    (closing_contacts) is at most NARROW_GRIP_SHARE of the opening, found by brute force over its
    ranked candidates; with nothing narrow to grip, the first clear descent."""
    from warpick.grasps import Grasp, closing_contacts, descent_blockage_m, descent_rule
    from warpick.candidates import NARROW_GRIP_SHARE
    from warpick.policies import POLICIES, policy_identity

    camera = OrthoCamera(250, 250, 0.001)
    depth = np.full((250, 250), 0.5, np.float32)
    depth[40:85, 40:85] = 0.47  # a 45 x 45 mm block, 30 mm high: every grip of it is 45 mm or more
    depth[160:180, 140:200] = 0.48  # a 20 x 60 mm block, 20 mm high
    points = heights_from_depth(depth, camera)
    opening = 0.055

    class _Scene:
        tray, gripper, opening_m = Tray(), Gripper(), opening

    def view(d=depth):
        return View(d, camera, heights_from_depth(d, camera), None, _Scene(), np.random.default_rng(0))

    rule = descent_rule()

    def passes(xy_yaw, grip):
        g = Grasp(*map(float, xy_yaw), opening)
        if descent_blockage_m(points, g, _Scene(), **rule) > 0.0:
            return False
        return not grip or closing_contacts(points, g, _Scene(), **rule)[0] <= NARROW_GRIP_SHARE * opening

    checked, gripping = POLICIES["graspability+dc"](), POLICIES["graspability+dc+gw"]()
    candidates, _, _ = checked.ranked(view())
    narrow = next(k for k in range(len(candidates)) if passes(candidates[k], True))
    clear = next(k for k in range(len(candidates)) if passes(candidates[k], False))
    assert narrow != clear  # the index's first clear candidate grips the wide block
    g = gripping(view())
    assert [g.x_m, g.y_m, g.yaw_rad] == pytest.approx(candidates[narrow].tolist())
    block = points[160:180, 140:200].reshape(-1, 3)
    assert block[:, 0].min() <= g.x_m <= block[:, 0].max() and block[:, 1].min() <= g.y_m <= block[:, 1].max()
    assert gripping.name == "graspability+dc+gw" and policy_identity(gripping)["settings"]["grip_check"] is True
    assert "grip_check" not in policy_identity(checked)["settings"]

    # Candidates with nothing narrow to grip: across the wide block's middle both ways (45 mm), the bare
    # floor (nothing met): the grip check falls back to the first clear descent, then to the default.
    from warpick.candidates import first_clear

    centre = points[62, 62]
    across = np.array([[centre[0], centre[1], 0.0], [centre[0], centre[1], math.pi / 2], [0.0, -0.08, 0.0]])
    assert [closing_contacts(points, Grasp(*map(float, c), opening), _Scene(), **rule)[0] > 0.04 for c in across[:2]] == [True, True]
    assert first_clear(view(), across, np.array([2, 0, 1]), opening_m=opening, rule=rule, default=1, grip=True) == 2
    assert first_clear(view(), across, np.array([0, 1]), opening_m=opening, rule=rule, default=1, grip=True) == 0
    assert first_clear(view(), across, np.array([0, 1]), opening_m=opening, rule=rule, default=1, descent=False,
                       grip=True) == 0


def _cluttered(seed=0, size=250):
    """A 250 x 250 mm bin at 1 mm pixels, cluttered with 40 random blocks 5-40 mm high and 8-50 mm
    across (some on others), a few pixels without a return (NaN): most of the index's candidates
    are blocked or wide."""
    rng = np.random.default_rng(seed)
    depth = np.full((size, size), 0.5, np.float32)
    for _ in range(40):
        r, c = rng.integers(0, size - 50, 2)
        h, w = rng.integers(8, 50, 2)
        depth[r:r + h, c:c + w] = np.minimum(depth[r:r + h, c:c + w], 0.5 - rng.uniform(0.005, 0.04))
    depth[rng.integers(0, size, 30), rng.integers(0, size, 30)] = np.nan
    return OrthoCamera(size, size, 0.001), depth


def test_the_screened_checks_choose_as_the_whole_image_checks_and_never_fail_a_passing_candidate():
    """screen_checks on a cluttered bin: every candidate it calls blocked is blocked by
    descent_blockage_m, every one it calls wide grips wider than the share (or nothing) by
    closing_contacts, and it finds some of each; first_clear (+dc, +dc+gw) and clear_distinct, which
    screen past their first checks, choose as brute-force loops of the full checks on the whole image."""
    from warpick.candidates import NARROW_GRIP_SHARE, _near, clear_distinct, first_clear
    from warpick.grasps import Grasp, PixelIndex, closing_contacts, descent_blockage_m, descent_rule, screen_checks

    camera, depth = _cluttered()
    points = heights_from_depth(depth, camera)
    opening = 0.05

    class _Scene:
        tray, gripper, opening_m = Tray(), Gripper(), opening

    rule = descent_rule()
    view = View(depth, camera, points, None, _Scene(), np.random.default_rng(0))
    candidates, _, _ = GraspabilityPolicy().ranked(view)
    grasps = [Grasp(*map(float, c), opening) for c in candidates]
    blockage = np.array([descent_blockage_m(points, g, _Scene(), **rule) for g in grasps])
    widths = np.array([closing_contacts(points, g, _Scene(), **rule)[0] for g in grasps])
    narrow = widths <= NARROW_GRIP_SHARE * opening  # NaN: nothing met, not narrow
    blocked, wide = screen_checks(points, candidates, camera, _Scene(), opening, max_width_m=NARROW_GRIP_SHARE * opening,
                                  pixels=PixelIndex(points), **rule)
    assert not (blocked & (blockage <= 0.0)).any() and not (wide & narrow).any()
    assert blocked.sum() > 0.3 * (blockage > 0.0).sum() and wide.sum() > 0.3 * (~narrow).sum()
    assert (blockage > 0.0).sum() > 50  # the first checks do not decide: the screen is used

    clear = np.flatnonzero(blockage <= 0.0)
    both = np.flatnonzero((blockage <= 0.0) & narrow)
    order = np.arange(len(candidates))
    assert first_clear(view, candidates, order, opening_m=opening, rule=rule, default=0) == clear[0]
    assert first_clear(view, candidates, order, opening_m=opening, rule=rule, default=0, grip=True) == both[0]
    taken = []
    for k in both:
        if not taken or not _near(candidates[k:k + 1], candidates[taken], 0.01, math.pi / 16).any():
            taken.append(int(k))
    assert list(clear_distinct(view, candidates, 12, opening_m=opening, rule=rule, grip=True)) == taken[:12]
    assert len(taken) >= 3
