"""Sleeping parts (kernels/sleep.py): a settled pile stays put until disturbed; fingers touch the tray."""

from __future__ import annotations

import numpy as np
import pytest

import warpick
from warpick import WarpickError
from warpick.piles import PileConfig, settle
from warpick.scene import GRIPPER_PARK_Z_M, Scene, gripper_poses


@pytest.fixture(scope="module")
def parts():
    return {p.name: p for p in warpick.bundled_parts()}


@pytest.fixture(scope="module")
def stacked(parts):
    """Two worlds of six hex prisms dropped as a column (they land on each other), settled."""
    scene = Scene([parts["hex_prism"]], part_count=6, worlds=2)
    piles = settle(scene, [5, 6], config=PileConfig(drop_area_fraction=0.3))
    assert all(p.ok for p in piles)
    return scene, piles


def _restore(scene, piles):
    scene.set_part_poses(np.stack([p.poses for p in piles]), parked=np.stack([~p.present for p in piles]))


def _run(scene, steps):
    for _ in range(steps):
        scene.step()
    return scene.part_state()[0]


def test_an_undisturbed_sleeping_pile_does_not_move(stacked):
    scene, piles = stacked
    poses = np.stack([p.poses for p in piles])
    _restore(scene, piles)
    scene.sleep_parts(np.stack([p.present for p in piles]))
    try:
        q = _run(scene, 100)
    finally:
        scene.wake_all()
    present = np.stack([p.present for p in piles])
    np.testing.assert_array_equal(q[present], poses[present])  # held exactly, no creep
    assert (scene.model.body_flags.numpy()[scene.part_bodies] == 1).all()  # dynamic again after wake_all


def test_a_falling_part_wakes_what_it_hits_and_nothing_else(parts):
    scene = Scene([parts["hex_prism"]], part_count=3, worlds=1)
    (pile,) = settle(scene, [0], config=PileConfig(method="layers"))
    assert pile.ok
    poses = pile.poses.copy()
    # Part 0 lies on the floor; part 1 is held 6 cm above it; part 2 stays where it settled.
    low = poses[0].copy()
    poses[1] = low
    poses[1, 2] += 0.06
    asleep = np.array([[True, False, True]])
    poses[2, :2] = np.where(low[:2] >= 0.0, -0.08, 0.08)  # the tray's far corner from the impact
    scene.set_part_poses(poses[None])
    scene.sleep_parts(asleep)
    try:
        q = _run(scene, 150)[0]
        state = scene.asleep.numpy()[scene.part_bodies[0]]
    finally:
        scene.wake_all()
    assert state[0] == 0, "the part hit from above was woken"
    assert state[2] == 1, "the part nobody touched sleeps on"
    np.testing.assert_array_equal(q[2], poses[2])
    assert q[1, 2] < poses[1, 2] - 0.03, "the dropped part fell onto the pile"


def test_a_finger_coming_near_wakes_a_sleeping_part(stacked):
    scene, piles = stacked
    _restore(scene, piles)
    scene.sleep_parts(np.stack([p.present for p in piles]))
    try:
        top = int(np.argmax(np.where(piles[0].present, piles[0].poses[:, 2], -np.inf)))
        q = scene.state.body_q.numpy()
        finger = scene.finger_bodies[0, 0]
        q[finger, :3] = piles[0].poses[top, :3] + [0.0, 0.0, 0.05]  # its 6 cm long box ends 2 cm above the centre
        scene.state.body_q.assign(scene.wp.array(q, dtype=scene.wp.transform, device=scene.device))
        scene.step()
        asleep = scene.asleep.numpy()[scene.part_bodies]
    finally:
        scene.wake_all()
    assert asleep[0, top] == 0
    assert asleep[1].all(), "the other world's fingers are parked: its pile sleeps on"


def test_bad_wake_speed_is_refused(stacked):
    scene, piles = stacked
    with pytest.raises(WarpickError, match="wake speed"):
        scene.sleep_parts(np.ones(scene.part_bodies.shape, dtype=bool), wake_speed_m_s=0.0)


@pytest.mark.parametrize(
    "xyz, yaw, expected",
    [
        ((0.0, 0.0, 0.033), 0.0, 0.003),  # 3 mm above the floor (the finger is 60 mm long)
        ((0.125 - 0.004 + 0.002, 0.0, 0.05), 0.0, -0.002),  # 2 mm into the +x wall
        ((0.0, -0.125 + 0.01 + 0.001, 0.05), 0.0, 0.001),  # 1 mm short of the -y wall (half width 10 mm)
        ((0.125, 0.0, 0.08 + 0.03 + 0.004), 0.0, 0.004),  # over the +x wall, 4 mm above its top
        # Turned 90 degrees: the 20 mm width now lies along x; 5 mm short of the -x wall.
        ((-0.125 + 0.01 + 0.005, 0.05, 0.05), np.pi / 2, 0.005),
    ],
)
def test_fingers_touch_the_tray_floor_and_walls(parts, xyz, yaw, expected):
    """The kernel finds a gripper box's touches of the tray (Newton does not collide the kinematic palm with it)."""
    scene = Scene([parts["hex_prism"]], part_count=1, worlds=1)
    q = scene.state.body_q.numpy()
    q[scene.part_bodies[0]] = [0.0, 0.0, -50.0, 0, 0, 0, 1]
    f0, f1 = scene.finger_bodies[0]
    q[f0] = [*xyz, 0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2)]
    q[f1] = gripper_poses(scene.gripper, 0.0, 0.0, 0.0, GRIPPER_PARK_Z_M, scene.gripper.max_opening_m)[2]
    scene.state.body_q.assign(scene.wp.array(q, dtype=scene.wp.transform, device=scene.device))
    scene.step()  # separations are found before the solve, where the finger was put
    sep = scene.gripper_sep.numpy()
    assert sep[0] == pytest.approx(expected, abs=1e-5)
    assert sep[1] > 0.05


def test_a_woken_part_at_rest_falls_asleep_again_unless_a_gripper_box_is_near(stacked):
    """Deactivation: awake parts that rest away from the gripper sleep again; near a finger they stay awake."""
    scene, piles = stacked
    _restore(scene, piles)
    present = np.stack([p.present for p in piles])
    top = int(np.argmax(np.where(piles[0].present, piles[0].poses[:, 2], -np.inf)))
    q = scene.state.body_q.numpy()
    # World 0's open gripper with one finger over its top part, the tip 5 mm above the part's
    # bounding sphere: within the rest margin (the kinematic palm holds it there, open).
    radius = float(np.linalg.norm(scene.proxy_points[scene.part_types[top]], axis=1).max())
    x, y, z = piles[0].poses[top, :3]
    opening = scene.gripper.max_opening_m
    grip = gripper_poses(scene.gripper, 0.0, 0.0, 0.0, float(z) + radius + 0.005, opening)
    grip[:, :2] += [x - grip[2, 0], y - grip[2, 1]]  # the second finger right over the part
    q[scene.palm_bodies[0]] = grip[0]
    q[scene.finger_bodies[0]] = grip[1:]
    scene.state.body_q.assign(scene.wp.array(q, dtype=scene.wp.transform, device=scene.device))
    scene.sleep_parts(np.zeros_like(present), rest_speed_m_s=0.005, rest_s=0.02, rest_margin_m=0.01)
    try:
        _run(scene, 60)  # 0.12 s: the settled parts are at rest from the start
        asleep = scene.asleep.numpy()[scene.part_bodies]
        speed = np.linalg.norm(scene.part_state()[1][..., :3], axis=-1)
    finally:
        scene.wake_all()
    assert asleep[0, top] == 0, "the part beside the finger stays awake"
    others = present.copy()
    others[0, top] = False
    assert asleep[others].mean() > 0.5, "parts at rest away from the gripper fell asleep again"
    assert (speed[asleep.astype(bool)] == 0.0).all()


def test_a_rest_speed_at_or_above_the_wake_speed_is_refused(stacked):
    scene, _ = stacked
    with pytest.raises(WarpickError, match="rest speed"):
        scene.sleep_parts(np.ones(scene.part_bodies.shape, dtype=bool), wake_speed_m_s=0.02, rest_speed_m_s=0.02)
