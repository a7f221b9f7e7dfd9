"""Replaying logged grasps: with the exact shape, with the run's own geometry, jittered; grips wider than the exact part."""

from __future__ import annotations

import math

import numpy as np
import pytest

import warpick
from warpick import WarpickError
from warpick.camera import OrthoCamera
from warpick.pick import TrialConfig
from warpick.log import ShardWriter
from warpick.replay import unrealistic_grips

from conftest import parts_named


def _shard_with_one_success(path, part, pose, grip_opening_m):
    """One isolated part and one successful trial closing along world x at its centre."""
    with ShardWriter(path, metadata={"config": {}}) as writer:
        info = {"camera": {"kind": "orthographic", "pixel_size_m": 0.0005}, "tray": {},
                "parts": [{"name": part.name, "position_m": pose[:3], "quat_xyzw": pose[3:]}]}
        writer.write_pile("p0", np.full((8, 8), 0.5, np.float32), info, time_ns=0)
        writer.write_trial({"pile_id": "p0", "trial_index": 0, "x_m": pose[0], "y_m": pose[1], "u_px": 4.0,
                            "v_px": 4.0, "yaw_rad": 0.0, "opening_m": 0.05, "grip_opening_m": grip_opening_m,
                            "z_stop_m": 0.0, "success": True, "kind": "success"}, time_ns=0)


@pytest.mark.parametrize("extra_m, unrealistic", [(0.0, False), (0.001, False), (0.006, True)])
def test_unrealistic_grip_is_a_grip_wider_than_the_exact_part(tmp_path, extra_m, unrealistic):
    (cylinder,) = parts_named("elliptic_cylinder")
    # Lying on its side (turned about x): the 40 mm axis (mesh z) along world y, so closing along
    # x meets the 30 x 18 mm ellipse's 30 mm axis everywhere along the fingers.
    pose = [0.01, -0.02, 0.02, math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5)]
    exact_width = 0.030
    _shard_with_one_success(tmp_path / "s.mcap", cylinder, pose, exact_width + extra_m)
    ((grip, depth),) = unrealistic_grips([tmp_path / "s.mcap"], {cylinder.name: cylinder})
    assert grip["exact_width_m"] == pytest.approx(exact_width, abs=5e-4)
    assert grip["unrealistic"] is unrealistic and depth.shape == (8, 8)


def test_replay_with_the_exact_shape_repeats_a_grasp_from_the_same_pose():
    from scipy.spatial.transform import Rotation

    from warpick.replay import replay
    from warpick.piles import settle
    from warpick.scene import Scene

    (prism,) = parts_named("hex_prism")
    scene = Scene([prism], part_count=1, worlds=1)
    (pile,) = settle(scene, [3])
    camera = OrthoCamera()
    depth = scene.depth_renderer(camera).render(pile.poses)
    axis = Rotation.from_quat(pile.poses[0, 3:]).apply([0.0, 0.0, 1.0])  # the prism's long axis
    across = float(np.arctan2(axis[1], axis[0]) + np.pi / 2)
    x, y = (float(c) for c in pile.poses[0, :2])
    record = {"pose": pile.poses[0].tolist(), "camera": camera.to_dict(), "yaw_rad": across, "opening_m": 0.04}
    grips = [({**record, "x_m": x, "y_m": y}, depth), ({**record, "x_m": x + 0.06, "y_m": y}, depth)]
    assert replay(prism, grips) == [True, False]  # centred across the prism holds it; 6 cm off misses


def test_replaying_logged_trials_with_their_own_geometry_repeats_their_outcomes(tmp_path):
    """replay_trials on whole piles: the same proxy gives the logged outcomes back; the parts must be the run's."""
    from warpick.replay import replay_trials
    from warpick.simulate import SimulateConfig, simulate

    parts = [p for p in warpick.bundled_parts() if p.name in ("hex_prism", "hex_nut")]
    config = SimulateConfig(piles=2, trials_per_pile=4, worlds=2, part_count=4, image_px=64, seed=5)
    simulate(parts, tmp_path / "run.mcap", config, progress=False)
    again = replay_trials([tmp_path / "run.mcap"], parts, proxy="boxes", select=lambda t: True, worlds=4)
    assert len(again) == 8
    assert all(t["success"] == ok for t, ok in again)  # the same physics from the same state
    assert any(ok for _, ok in again) and any(t["success"] for t, _ in again)
    assert replay_trials([tmp_path / "run.mcap"], parts, select=lambda t: False) == []
    # Variants: each trial's own grasp and the same grasp turned by a quarter turn, every part simulated.
    turned = lambda t: [t, {**t, "yaw_rad": t["yaw_rad"] + math.pi / 2}]  # noqa: E731
    both = replay_trials([tmp_path / "run.mcap"], parts, proxy="boxes", select=lambda t: True, worlds=4,
                         trial=TrialConfig(near_margin_m=None), variants=turned)
    assert [t for t, _ in both] == [t for t, _ in again for _ in range(2)]
    assert [ok for _, ok in both[::2]] == [t["success"] for t, _ in again]  # 4 parts: every one was near
    assert [ok for _, ok in both[1::2]] != [ok for _, ok in both[::2]]
    with pytest.raises(WarpickError, match="give the run's parts in its order"):
        replay_trials([tmp_path / "run.mcap"], parts[::-1], proxy="boxes", limit=1)


def test_jittered_grasps_move_position_and_yaw_by_the_given_spreads():
    from warpick.replay import jittered_grasps

    record = {"x_m": 0.1, "y_m": -0.2, "yaw_rad": 1.0, "opening_m": 0.04, "trial_index": 7}
    moved = jittered_grasps(record, np.random.default_rng(3), 4000, position_sd_m=0.002, yaw_sd_rad=0.05)
    offsets = np.array([[g["x_m"] - 0.1, g["y_m"] + 0.2, g["yaw_rad"] - 1.0] for g in moved])
    np.testing.assert_allclose(offsets.std(axis=0), [0.002, 0.002, 0.05], rtol=0.05)
    assert np.all(np.abs(offsets.mean(axis=0)) < 3 * np.array([0.002, 0.002, 0.05]) / np.sqrt(4000))  # 3 standard errors
    assert all(g["opening_m"] == 0.04 and g["trial_index"] == 7 for g in moved) and record["x_m"] == 0.1


def test_logged_settings_give_back_the_run_s_trial_settings_and_gripper():
    """What a shard's config records (SimulateConfig.to_dict, as JSON) comes back as the objects;
    a field the shard predates takes today's default, one this version lacks is dropped."""
    import json

    from warpick.gripper import Gripper
    from warpick.replay import logged_settings
    from warpick.simulate import SimulateConfig

    trial, gripper = TrialConfig(grasp_depth_m=0.025, hold_s=0.2), Gripper(grip_force_n=35.0, palm_size_m=(0.09, 0.04, 0.03))
    config = json.loads(json.dumps(SimulateConfig(trial=trial, gripper=gripper).to_dict()))
    assert logged_settings(config) == (trial, gripper)
    del config["trial"]["hold_s"], config["gripper"]["grip_force_n"]
    config["trial"]["a_later_field"] = 1
    assert logged_settings(config) == (TrialConfig(grasp_depth_m=0.025), Gripper(palm_size_m=(0.09, 0.04, 0.03)))
    assert logged_settings({}) == (TrialConfig(), Gripper())
