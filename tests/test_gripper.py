"""The gripper: its file, and physics that decide a grasp (mass, friction, lever arm, pushing)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from warpick.camera import OrthoCamera
from warpick.errors import WarpickError
from warpick.gripper import Gripper
from warpick.mesh import Part
from warpick.camera import heights_from_depth
from warpick.grasps import Grasp
from warpick.pick import TrialConfig, TrialRunner
from warpick.piles import settle
from warpick.scene import Scene, SolverConfig

BOX_M = (0.024, 0.04, 0.021)
"""A block lying flat, closed on across its 24 mm side."""
ALUMINIUM = 2700.0


def _trials(parts, grasps, *, gripper=Gripper(), friction=0.8):
    """One world per grasp; world w holds part type w alone, lying flat at the tray's centre."""
    n = len(grasps)
    scene = Scene(parts, counts=[1] * len(parts), worlds=n, gripper=gripper, solver=SolverConfig(friction=friction))
    poses = np.zeros((n, len(parts), 7))
    for k, part in enumerate(parts):
        poses[:, k] = [0.0, 0.0, part.mesh.extents[2] / 2, 0, 0, 0, 1]
    parked = ~np.eye(n, len(parts), dtype=bool) if len(parts) > 1 else None
    piles = settle(scene, list(range(n)), poses=poses, parked=parked)
    camera = OrthoCamera(125, 125, 0.002)
    renderer = scene.depth_renderer(camera)
    points = [heights_from_depth(renderer.render(p.poses), camera) for p in piles]
    results = TrialRunner(scene).run(piles, grasps, points)
    return [(r, r.final_poses[w if len(parts) > 1 else 0]) for w, r in enumerate(results)]


def _block(density: float, size=BOX_M) -> Part:
    return Part(f"block{density:g}", trimesh.creation.box(size), density)


LIFT_ACCEL_M_S2 = TrialConfig().lift_accel_m_s2


def _coulomb_limit_kg(mu: float, grip_force_n: float = Gripper().grip_force_n) -> float:
    """The heaviest part two pads at friction ``mu`` pressing ``grip_force_n`` each can lift."""
    return 2 * mu * grip_force_n / (9.81 + LIFT_ACCEL_M_S2)


def test_a_part_sixty_times_denser_slips_where_the_normal_one_holds():
    heavy_block = _block(60 * ALUMINIUM)
    assert heavy_block.mass_kg > _coulomb_limit_kg(0.8)  # 3.3 kg: more than friction 0.8 at 20 N holds
    results = _trials([_block(ALUMINIUM), heavy_block], [Grasp(0.0, 0.0, 0.0)] * 2)
    (light, _), (heavy, heavy_pose) = results
    assert light.kind == "success"
    assert heavy.kind in ("slip", "miss") and heavy_pose[2] < 0.03, "a 3.3 kg block is not held by 20 N"


def test_quartering_friction_makes_a_grasp_slip_that_coulombs_law_drops():
    # A 0.48 kg block: held at friction 0.4 (fingers and part; Coulomb holds up to 1.4 kg), above
    # the 0.34 kg Coulomb holds at 0.1, where it slips.
    block = _block(0.48 / float(np.prod(BOX_M)))
    assert _coulomb_limit_kg(0.1) < block.mass_kg < _coulomb_limit_kg(0.4)
    (held, _), = _trials([block], [Grasp(0.0, 0.0, 0.0)], gripper=Gripper(friction=0.4), friction=0.4)
    (slipped, pose), = _trials([block], [Grasp(0.0, 0.0, 0.0)], gripper=Gripper(friction=0.1), friction=0.1)
    assert held.kind == "success"
    assert slipped.kind in ("slip", "miss") and pose[2] < 0.05


def test_a_long_part_held_far_from_its_centre_turns_or_slips():
    bar = Part("bar", trimesh.creation.box((0.016, 0.14, 0.016)), 7800.0)  # 0.28 kg steel bar
    results = _trials([bar], [Grasp(0.0, 0.0, 0.0)])
    far = _trials([bar], [Grasp(0.0, 0.05, 0.0)])  # 5 cm along the bar from its centre
    (centred, centred_pose), = results
    (off, off_pose), = far
    tilt = lambda pose: np.degrees(Rotation.from_quat(pose[3:]).magnitude())  # noqa: E731
    assert centred.kind == "success" and tilt(centred_pose) < 3.0
    assert tilt(off_pose) > 20.0 or off.kind in ("slip", "miss"), "the bar's weight turns it about the fingers"


def test_parallel_closing_pushes_an_off_centre_part_and_independent_does_not():
    offset = 0.006  # the grasp 6 mm off the block's centre along the closing axis
    block = _block(ALUMINIUM)
    (pushed, pushed_pose), = _trials([block], [Grasp(offset, 0.0, 0.0)])
    (kept, kept_pose), = _trials([block], [Grasp(offset, 0.0, 0.0)], gripper=Gripper(closing="independent"))
    assert pushed.kind == "success" and kept.kind == "success"
    assert pushed_pose[0] == pytest.approx(offset, abs=0.0015), "coupled fingers centre the block on the grasp"
    assert kept_pose[0] == pytest.approx(0.0, abs=0.0015), "each finger stops where it touches"


def test_a_gripper_file_round_trips_in_yaml_and_json(tmp_path):
    g = Gripper(finger_width_m=0.025, grip_force_n=40.0, closing="independent")
    (tmp_path / "g.json").write_text(json.dumps(g.to_dict()))
    import yaml

    (tmp_path / "g.yaml").write_text(yaml.safe_dump(g.to_dict()))
    assert Gripper.from_file(tmp_path / "g.json") == g == Gripper.from_file(tmp_path / "g.yaml")
    assert Gripper.from_file(tmp_path / "g.json").sha256() == g.sha256() != Gripper().sha256()


@pytest.mark.parametrize("change, field", [
    ({"grip_forse_n": 5.0}, "grip_forse_n"),  # unknown (a typo)
    ({"finger_width_m": -0.01}, "finger_width_m"),
    ({"finger_length_m": 0.0}, "finger_length_m"),
    ({"grip_force_n": 0.0}, "grip_force_n"),
    ({"max_opening_m": 0.005}, "max_opening_m"),  # smaller than the 8 mm finger thickness
    ({"closing": "sideways"}, "closing"),
    ({"palm_size_m": [0.1, 0.04]}, "palm_size_m"),
    ({"palm_offset_m": [0.0, 0.0, -0.01]}, "palm_offset_m"),
])
def test_a_bad_gripper_file_is_refused_naming_the_file_and_field(tmp_path, change, field):
    path = tmp_path / "bad.yaml"
    import yaml

    path.write_text(yaml.safe_dump({**Gripper().to_dict(), **change}))
    with pytest.raises(WarpickError, match=field) as e:
        Gripper.from_file(path)
    assert str(path) in str(e.value) and "\n" not in str(e.value)


def test_a_gripper_file_missing_a_field_or_unreadable_is_refused(tmp_path):
    values = Gripper().to_dict()
    del values["grip_force_n"]
    path = tmp_path / "short.json"
    path.write_text(json.dumps(values))
    with pytest.raises(WarpickError, match="grip_force_n") as e:
        Gripper.from_file(path)
    assert str(path) in str(e.value)
    (tmp_path / "broken.yaml").write_text("finger_width_m: [0.02\n")
    with pytest.raises(WarpickError, match="broken.yaml"):
        Gripper.from_file(tmp_path / "broken.yaml")
    with pytest.raises(WarpickError, match="cannot read"):
        Gripper.from_file(tmp_path / "absent.yaml")


@pytest.mark.parametrize("palm_offset_m", [(0.0, 0.0, 0.0), (-0.03, 0.0, 0.0)])
def test_the_palm_stops_a_descent_into_a_deep_pile(palm_offset_m):
    """A post beside the grasp, under the palm but clear of the fingers, stops the descent with the
    finger tips 9 mm above the block (nothing to close on); with the palm moved 3 cm the other
    way it clears the post and the block is picked."""
    g = Gripper(opening_m=0.05, palm_offset_m=palm_offset_m)  # the rule would open to the post's 9 cm
    post_m = (0.02, 0.02, 0.09)
    scene = Scene([_block(ALUMINIUM), Part("post", trimesh.creation.box(post_m), ALUMINIUM)], counts=[1, 1], gripper=g)
    post_x = g.opening_m / 2 + g.finger_thickness_m + 0.004 + post_m[0] / 2  # 4 mm beyond a finger
    poses = np.array([[[0.0, 0.0, BOX_M[2] / 2, 0, 0, 0, 1], [post_x, 0.0, post_m[2] / 2, 0, 0, 0, 1]]])
    pile = settle(scene, [0], poses=poses)[0]
    camera = OrthoCamera(125, 125, 0.002)
    points = heights_from_depth(scene.depth_renderer(camera).render(pile.poses), camera)
    result = TrialRunner(scene).run([pile], [Grasp(0.0, 0.0, 0.0)], [points])[0]
    if palm_offset_m[0] < 0:
        assert result.kind == "success" and not result.blocked
        return
    assert result.blocked and result.kind == "palm"
    assert result.z_stop_m == pytest.approx(post_m[2] - g.finger_length_m, abs=0.002)
    assert result.z_start_m >= post_m[2] - g.finger_length_m, "the palm starts above the post"


@pytest.mark.parametrize("name", ["default.yaml", "wide_jaw.yaml"])
def test_the_bundled_gripper_files_load(name):
    from conftest import ROOT

    g = Gripper.from_file(ROOT / "data" / "grippers" / name)
    assert (g == Gripper()) == (name == "default.yaml")


def _inside_any_proxy(scene: Scene, pile, points_m: np.ndarray) -> bool:
    """Whether any of the world points [P, 3] lies inside a collision box of the pile (brute force)."""
    for k, t in enumerate(pile.part_types):
        shapes = scene.proxy_shapes[int(t)]
        pose = Rotation.from_quat(pile.poses[k, 3:])
        local = pose.inv().apply(points_m - pile.poses[k, :3])
        for centre, quat, half in zip(shapes.centers_m, shapes.quats_xyzw, shapes.half_extents_m):
            box = Rotation.from_quat(quat).inv().apply(local - centre)
            if (np.abs(box) < half - 1e-6).all(axis=1).any():
                return True
    return False


def test_the_gripper_starts_clear_of_every_proxy():
    """Where the boxes rise above the visible mesh (a pipe elbow's boxes hold 59 % phantom volume),
    the start pose clears the boxes, not only the depth image's surface (no clearance added, so
    that the 1 cm default does not hide the difference)."""
    from warpick.mesh import bundled_parts
    from warpick.grasps import plan_descent, sample_grasps
    from warpick.pick import TrialConfig
    from warpick.scene import gripper_poses

    elbow = next(p for p in bundled_parts() if p.name == "pipe_elbow")
    scene = Scene([elbow], part_count=8)
    pile = settle(scene, [3])[0]
    camera = OrthoCamera(125, 125, 0.002)
    points = heights_from_depth(scene.depth_renderer(camera).render(pile.poses), camera)
    g = scene.gripper
    grid = np.stack(np.meshgrid(*[np.linspace(-0.5, 0.5, 7)] * 3, indexing="ij"), axis=-1).reshape(-1, 3)
    sizes = [np.array(g.palm_size_m)] + [np.array([g.finger_thickness_m, g.finger_width_m, g.finger_length_m])] * 2
    visible_only_overlaps = 0
    for grasp in sample_grasps(pile, scene, 40, np.random.default_rng(0), random_share=0.5):
        for with_pile in (True, False):
            z_start, _, _ = plan_descent(points, grasp, scene, TrialConfig(start_clearance_m=0.0),
                                         pile=pile if with_pile else None)
            poses = gripper_poses(g, grasp.x_m, grasp.y_m, grasp.yaw_rad, z_start, scene.opening_m)
            samples = np.vstack([Rotation.from_quat(p[3:]).apply(grid * size) + p[:3] for p, size in zip(poses, sizes)])
            overlap = _inside_any_proxy(scene, pile, samples)
            if with_pile:
                assert not overlap, f"the gripper starts inside a proxy at {grasp}"
            visible_only_overlaps += overlap
    assert visible_only_overlaps > 0, "the visible surface alone would start some grasps inside the boxes"
