"""A real depth camera to a grasp in the robot's frame: camera files, sensor units, noise,
reprojection against the orthographic render of the same bin, and the planner's answer."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

import warpick
from warpick import WarpickError
from warpick.camera import BinPose, Camera, DepthRenderer, OrthoCamera, PinholeCamera, quat_matrix
from warpick.cli import main
from warpick.features import FeatureConfig
from warpick.export import export_planner
from warpick.planner import Planner
from warpick.sensor import DepthNoise, depth_edges, reproject, sensor_depth_m
from warpick.tray import Tray

from conftest import ROOT
from test_planner import NET

GRID = OrthoCamera(64, 64, 0.004, position_m=(0.0, 0.0, 0.5))  # the test planner's height map: 0.256 m
BIN = BinPose((0.55, -0.05, 0.02), 0.4)  # the bin in a robot's frame


def _oblique(width=320, height=240, *, fov_x_rad=0.9, tilt_rad=math.radians(30), distance_m=0.55):
    """A pinhole camera in the bin frame, ``tilt_rad`` off vertical, looking at the floor's centre."""
    position = (0.0, -distance_m * math.sin(tilt_rad), distance_m * math.cos(tilt_rad))
    return PinholeCamera.looking_at(PinholeCamera.from_fov(width, height, fov_x_rad=fov_x_rad, position_m=position),
                                    (0.0, 0.0, 0.0))


def _in_world(camera: PinholeCamera, bin_pose: BinPose) -> PinholeCamera:
    """A bin-frame camera's pose in the world of ``bin_pose`` (the inverse of ``in_bin_frame``)."""
    from dataclasses import replace

    from warpick.camera import matrix_quat

    rotation = bin_pose.rotation() @ quat_matrix(camera.rotation_xyzw)
    return replace(camera, position_m=tuple(bin_pose.bin_to_world(camera.position_m)),
                   rotation_xyzw=matrix_quat(rotation))


@pytest.fixture(scope="module")
def bin_scene():
    """Ten bundled parts at seeded poses in the tray, their lowest points 0-5 mm above the floor:
    (meshes, instance types, instance bodies, poses)."""
    parts = warpick.bundled_parts()
    rng = np.random.default_rng(4)
    count = 10
    types = rng.integers(0, len(parts), count)
    rotations = Rotation.random(count, random_state=5)
    poses = []
    for t, r in zip(types, rotations):
        low = (parts[t].mesh.vertices @ r.as_matrix().T)[:, 2].min()
        poses.append([*rng.uniform(-0.08, 0.08, 2), rng.uniform(0.0, 0.005) - low, *r.as_quat()])
    tray = Tray().meshes()
    meshes = [p.mesh for p in parts] + tray
    instance_types = [*types, *range(len(parts), len(meshes))]
    bodies = [*range(count), *([-1] * len(tray))]
    return meshes, instance_types, bodies, np.array(poses)


def _render(bin_scene, camera, *, ids=False):
    meshes, types, bodies, poses = bin_scene
    return DepthRenderer(camera, meshes, types, instance_body=bodies).render(poses, ids=ids)


def test_oblique_camera_depth_matches_trimesh_raycast(bin_scene):
    from conftest import posed, trimesh_depth

    camera = _oblique(80, 60)
    meshes, types, bodies, poses = bin_scene
    scene = trimesh.util.concatenate([posed(meshes[t], poses[b]) if b >= 0 else meshes[t] for t, b in zip(types, bodies)])
    depth = _render(bin_scene, camera)
    reference = trimesh_depth(camera, scene)
    same = (np.abs(depth - reference) <= 1e-4) | (np.isnan(depth) & np.isnan(reference))
    assert same.mean() >= 0.999 and np.isfinite(reference).mean() > 0.4  # the tray fills half the view


def test_looking_at_gives_an_upright_unmirrored_image():
    camera = _oblique()
    r = quat_matrix(camera.rotation_xyzw)
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0)
    (u_right, _), (_, v_far), (uc, vc) = camera.world_to_pixel(np.array([[0.05, 0, 0], [0, 0.05, 0], [0, 0, 0]]))
    assert u_right > uc and v_far < vc  # world +x to the image's right, the far side (+y) up
    assert (uc, vc) == pytest.approx(((camera.width_px - 1) / 2, (camera.height_px - 1) / 2))
    off_vertical = math.degrees(math.acos(-r[2, 2]))
    assert off_vertical == pytest.approx(30.0)


def test_reprojection_matches_the_orthographic_render(bin_scene):
    """The oblique image reprojected over the bin equals the top-down render on the cells both see."""
    camera = _oblique(tilt_rad=math.radians(30))
    grid = OrthoCamera(125, 125, 0.002, position_m=(0.0, 0.0, 0.5))
    heights = reproject(_render(bin_scene, camera), camera, grid)
    top_down = _render(bin_scene, grid)
    both = heights.seen & np.isfinite(top_down)
    assert both.mean() > 0.7  # most of the bin is compared (the near wall hides a strip of floor)
    error = np.abs(heights.depth_m - top_down)[both]
    assert (error <= 0.001).mean() >= 0.95
    assert heights.view_share == 1.0 and 0.0 < heights.filled_share < 0.3  # the parts and the wall hide some floor
    # The same through a camera posed in a robot's world, with the bin placed there.
    world_camera = _in_world(camera, BIN)
    again = reproject(_render(bin_scene, camera), world_camera, grid, bin_pose=BIN)
    np.testing.assert_allclose(again.depth_m, heights.depth_m, atol=1e-5)


def test_a_sparse_sensors_surface_is_interpolated_between_its_samples(bin_scene):
    camera = _oblique(160, 120)  # about 3.6 mm pixels on the floor, 1 mm cells
    grid = OrthoCamera(250, 250, 0.001, position_m=(0.0, 0.0, 0.5))
    heights = reproject(_render(bin_scene, camera), camera, grid)
    assert heights.sample_gap_cells > 2
    top_down = _render(bin_scene, grid)
    both = heights.seen & np.isfinite(top_down)
    assert both.mean() > 0.6 and (np.abs(heights.depth_m - top_down)[both] <= 0.001).mean() >= 0.95


def test_distortion_round_trips():
    camera = PinholeCamera(640, 480, 600.0, 605.0, 318.0, 242.0, position_m=(0.1, -0.2, 0.6),
                           rotation_xyzw=tuple(Rotation.from_euler("xyz", [3.0, 0.2, 0.1]).as_quat()),
                           distortion=(-0.12, 0.05, 0.001, -0.0008, -0.01))
    rng = np.random.default_rng(0)
    uv = np.column_stack([rng.uniform(0, 639, 200), rng.uniform(0, 479, 200)])
    depth = rng.uniform(0.3, 0.9, 200)
    points = camera.pixel_to_world(uv[:, 0], uv[:, 1], depth)
    np.testing.assert_allclose(camera.world_to_pixel(points), uv, atol=1e-6)
    np.testing.assert_allclose(camera.world_to_camera(points)[:, 2], depth, atol=1e-12)
    with pytest.raises(WarpickError, match="ideal pinhole"):
        DepthRenderer(camera, [trimesh.creation.box((0.1, 0.1, 0.1))], [0])


def _write(path, doc) -> str:
    path.write_text(json.dumps(doc))
    return str(path)


def test_camera_files(tmp_path):
    pose = {"position_m": [0.1, 0.2, 0.6], "quat_xyzw": [1.0, 0.0, 0.0, 0.0]}
    profile = Camera.from_file(_write(tmp_path / "a.json", {"profile": "realsense-d435-1280x720",
                                                            "camera_to_world": pose}))
    assert (profile.width_px, profile.height_px) == (1280, 720) and profile.fx_px == pytest.approx(640 / math.tan(math.radians(43.5)))
    k = Camera.from_file(_write(tmp_path / "b.json", {"width": 640, "height": 480, "K": [[600, 0, 320], [0, 610, 240], [0, 0, 1]],
                                                      "depth_units": "0.1mm", "distortion": [0.1, 0, 0, 0, 0],
                                                      "camera_to_world": {"matrix": np.eye(4).tolist()}}))
    assert (k.fx_px, k.fy_px, k.cx_px, k.cy_px, k.depth_scale_m) == (600, 610, 320, 240, 0.0001)
    assert k.distortion == (0.1, 0.0, 0.0, 0.0, 0.0) and k.rotation_xyzw == (0.0, 0.0, 0.0, 1.0)
    assert Camera.from_dict(k.to_dict()) == k and Camera.from_dict(OrthoCamera().to_dict()) == OrthoCamera()
    yaml_file = tmp_path / "c.yaml"
    yaml_file.write_text("profile: kinect-v1-640x480\ncamera_to_world: {position_m: [0, 0, 1], quat_xyzw: [1, 0, 0, 0]}\n"
                         "bin: {floor_centre_m: [0.5, 0, 0.1], yaw_rad: 0.3}\n")
    assert Camera.from_file(yaml_file).width_px == 640 and BinPose.from_file(yaml_file) == BinPose((0.5, 0, 0.1), 0.3)
    assert BinPose.from_file(tmp_path / "a.json") == BinPose()


@pytest.mark.parametrize("doc, message", [
    ({"width_px": 640, "height_px": 480, "fx_px": 600, "cx_px": 320, "cy_px": 240,
      "camera_to_world": {"position_m": [0, 0, 1], "quat_xyzw": [1, 0, 0, 0]}}, "missing intrinsics fy"),
    ({"profile": "kinect-v1-640x480"}, "missing camera_to_world"),
    ({"profile": "kinect-v1-640x480", "camera_to_world": {"matrix": (np.eye(4) * [1.1, 1, 1, 1]).tolist()}},
     "not a rigid transform"),
    ({"profile": "kinect-v1-640x480", "camera_to_world": {"matrix": np.diag([1, 1, -1, 1]).tolist()}}, "a reflection"),
    ({"profile": "kinect-v1-640x480", "camera_to_world": {"position_m": [0, 0, 1], "quat_xyzw": [1, 1, 0, 0]}},
     "not a unit quaternion|must be a unit quaternion"),
    ({"profile": "nosuch", "camera_to_world": {"matrix": np.eye(4).tolist()}}, "unknown camera profile 'nosuch'"),
    ({"profile": "kinect-v1-640x480", "focal": 3, "camera_to_world": {"matrix": np.eye(4).tolist()}},
     "unknown camera fields focal"),
    ({"profile": "kinect-v1-640x480", "fx_px": -5, "camera_to_world": {"matrix": np.eye(4).tolist()}},
     "focal lengths must be > 0"),
    ({"profile": "kinect-v1-640x480", "camera_to_world": {"matrix": np.eye(4).tolist()}, "bin": {"yaw": 1}},
     "unknown bin fields yaw"),
])
def test_a_bad_camera_file_is_one_line_naming_the_file(tmp_path, doc, message):
    path = _write(tmp_path / "camera.json", doc)
    with pytest.raises(WarpickError, match=message) as error:
        Camera.from_file(path)
        BinPose.from_file(path)
    assert str(error.value).startswith(path) and "\n" not in str(error.value)


def test_sensor_units_and_sizes_are_checked():
    camera = PinholeCamera.from_fov(8, 6, fov_x_rad=1.0, depth_scale_m=0.0001)
    raw = np.full((6, 8), 5000, dtype=np.uint16)
    raw[0, 0] = 0
    depth = sensor_depth_m(raw, camera)
    assert depth.dtype == np.float32 and np.isnan(depth[0, 0]) and depth[1, 1] == pytest.approx(0.5)
    with pytest.raises(WarpickError, match="the image is 6 x 8 px but the camera's intrinsics are for 8 x 6"):
        sensor_depth_m(raw.T, camera)
    with pytest.raises(WarpickError, match="cannot be a bin seen by a depth sensor .millimetres"):
        sensor_depth_m(np.full((6, 8), 500.0, dtype=np.float32), camera)  # millimetres as floats
    with pytest.raises(WarpickError, match="cannot be a bin"):
        sensor_depth_m(raw, PinholeCamera.from_fov(8, 6, fov_x_rad=1.0, depth_scale_m=0.01))  # 50 m
    with pytest.raises(WarpickError, match="no pixel has depth"):
        sensor_depth_m(np.zeros((6, 8), dtype=np.uint16), camera)


def test_the_noise_model_grows_with_range_and_drops_edge_pixels():
    rng = np.random.default_rng(0)
    near, far = np.full((200, 200), 0.4, np.float32), np.full((200, 200), 0.8, np.float32)
    noise = DepthNoise(sigma_m=0.0002, sigma_per_m2=0.004)
    for depth in (near, far):
        measured = float(np.std(noise.apply(depth, rng) - depth))
        assert measured == pytest.approx(0.0002 + 0.004 * depth[0, 0] ** 2, rel=0.05)
    step = np.full((100, 100), 0.5, np.float32)
    step[:, 50:] = 0.45
    dropped = np.isnan(DepthNoise(sigma_m=0.0, edge_dropout=1.0).apply(step, rng))
    edges = depth_edges(step, 0.01)
    assert dropped.any() and np.array_equal(dropped, edges) and set(np.flatnonzero(edges.any(axis=0))) == {49, 50}
    holes = np.isnan(DepthNoise(sigma_m=0.0, holes_per_mpx=2000.0, hole_radius_px=3.0).apply(near, rng))
    assert 0.05 < holes.mean() < 0.4  # about 80 discs of ~28 px
    assert DepthNoise.preset("stereo").edge_dropout > 0
    with pytest.raises(WarpickError, match="edge_dropout must be a probability"):
        DepthNoise(edge_dropout=2.0)


def _height_seeking_checkpoint(path, features: FeatureConfig):
    """A checkpoint whose network scores a grasp by how high the surface around its centre is (the
    averaged heights below the image's top under the central unit of conv 4; the gripper channel
    unused): a planner that prefers the tops of parts, as a trained one does."""
    import torch

    from warpick.gripper import Gripper
    from warpick.model import GraspCNN

    net = GraspCNN(NET)
    with torch.no_grad():
        for parameter in net.parameters():
            parameter.zero_()
        for conv in (net.depth_branch[0][0], net.depth_branch[1][0], net.trunk[0][0], net.trunk[1][0]):
            conv.weight[0, 0] = 1.0 / conv.weight[0, 0].numel()
        side = net.layer_sizes()[-1]
        net.head[1].weight[0, (side // 2) * side + side // 2] = 1.0
        net.head[4].weight[0, 0] = 1.0
        net.head[7].weight[0, 0] = 20.0  # the failure logit grows with the depth below the top
    gripper = {"gripper": Gripper().to_dict(), "sha256": Gripper().sha256(), "opening_m": 0.05}
    torch.save({"state_dict": {f"net.{k}": v for k, v in net.state_dict().items()},
                "warpick_features": features.to_dict(), "warpick_net": NET.to_dict(), "warpick_gripper": gripper}, path)
    return path


@pytest.fixture(scope="module")
def planner_file(tmp_path_factory):
    folder = tmp_path_factory.mktemp("planner")
    features = FeatureConfig(crop_px=32, input_px=32, pixel_size_m=0.004, floor_depth_m=0.5)
    checkpoint = _height_seeking_checkpoint(folder / "model.ckpt", features)
    export_planner(checkpoint, folder / "p.pt", image_hw=(GRID.height_px, GRID.width_px))
    return folder / "p.pt"


def test_the_planner_answers_the_same_grasp_from_an_oblique_camera(bin_scene, planner_file):
    """Same part, position within 3 mm: the reprojected image against the top-down one."""
    planner = Planner.load(planner_file)
    camera = _oblique(tilt_rad=math.radians(25))
    top_down, ids = _render(bin_scene, GRID, ids=True)
    reference = planner.plan(top_down, bin_pose=BIN)
    raw = np.round(_render(bin_scene, camera) / camera.depth_scale_m)
    image = np.where(np.isfinite(raw), raw, 0).astype(np.uint16)  # the sensor's 16-bit PNG
    plan = planner.plan(image, camera=_in_world(camera, BIN), bin_pose=BIN)
    assert plan.status == reference.status == "grasp" and 0.0 < plan.filled_share < 0.5
    assert plan.best["unseen_share"] <= 0.25 and max(c["unseen_share"] for c in plan.ranked) > 0.25
    u, v, yaw, p = plan.raw["grasps"][plan.best_index].tolist()
    assert (u, v, p) == pytest.approx((plan.best["u_px"], plan.best["v_px"], plan.best["p_success"]), abs=1e-6)
    a, b = reference.best, plan.best
    assert math.hypot(a["x_m"] - b["x_m"], a["y_m"] - b["y_m"]) <= 0.003 and a["yaw_rad"] == b["yaw_rad"]
    part = ids[round(a["v_px"]), round(a["u_px"])]
    assert part == ids[round(b["v_px"]), round(b["u_px"])] and part < len(bin_scene[3])  # a part, not the tray
    # In the robot's frame: the bin-frame grasp moved by the bin's pose.
    bin_xy = GRID.pixel_to_world(a["u_px"], a["v_px"], 0.5)[:2]
    expected = BIN.bin_to_world([*bin_xy, a["z_m"] - BIN.floor_centre_m[2]])
    assert [a["x_m"], a["y_m"]] == pytest.approx(expected[:2], abs=1e-5)
    ranked = [c["p_success"] for c in plan.ranked]
    assert ranked == sorted(ranked, reverse=True) and len(ranked) == 288 and plan.best == plan.ranked[0]
    assert 0.0 <= a["yaw_rad"] < math.pi and a["z_m"] >= BIN.floor_centre_m[2]


def test_the_planner_refuses_what_a_camera_cannot_give(bin_scene, planner_file):
    planner = Planner.load(planner_file)
    camera = _oblique()
    depth = _render(bin_scene, camera)
    away = PinholeCamera.looking_at(camera, (0.6, 0.0, 0.0))  # looking past the bin
    with pytest.raises(WarpickError, match="the bin is outside the camera's view"):
        planner.plan(depth, camera=away)
    holed = np.full_like(depth, np.nan)  # most of the image without depth: a patch at its centre left
    rows, cols = slice(camera.height_px // 2 - 30, camera.height_px // 2 + 30), slice(camera.width_px // 2 - 40, camera.width_px // 2 + 40)
    holed[rows, cols] = depth[rows, cols]
    with pytest.raises(WarpickError, match=r"of the bin was not seen by the camera .* at most 75%"):
        planner.plan(holed, camera=camera)
    with pytest.raises(WarpickError, match="the image is 240 x 320 px"):
        planner.plan(depth.T, camera=camera)
    with pytest.raises(WarpickError, match="cannot be a bin"):
        planner.plan(depth * 1000, camera=camera)
    with pytest.raises(WarpickError, match=r"no depth pixel falls over the bin, though 100% of its floor is in the "
                                           r"camera's view: are the depths in the camera's units"):
        planner.plan(depth * 10, camera=camera)  # a depth scale ten times too large: plausible metres, wrong ones


def _save_png(path, image: np.ndarray) -> str:
    from PIL import Image

    Image.fromarray(image).save(path)
    return str(path)


def test_plan_command_and_examples(bin_scene, planner_file, tmp_path, capsys):
    camera_file = ROOT / "examples" / "python" / "camera.json"
    sensor = Camera.from_file(camera_file).in_bin_frame(BinPose.from_file(camera_file))
    raw = np.round(_render(bin_scene, sensor) / sensor.depth_scale_m)
    png = _save_png(tmp_path / "depth.png", np.where(np.isfinite(raw), raw, 0).astype(np.uint16))
    assert main(["plan", str(planner_file), png, "--camera", str(camera_file), "--json"]) == 0
    answer = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert answer["status"] == "grasp" and answer["frame"] == "world" and len(answer["ranked"]) == 288
    assert answer["bin"] == {"floor_centre_m": [0.55, -0.05, 0.02], "yaw_rad": 0.4}
    assert abs(answer["x_m"] - 0.55) < 0.15 and abs(answer["y_m"] + 0.05) < 0.15 and 0 <= answer["filled_share"] < 0.5
    assert main(["plan", str(planner_file), png, "--camera", str(camera_file), "--out", str(tmp_path / "p.png")]) == 0
    assert "best grasp: x" in capsys.readouterr().out and (tmp_path / "p.png").stat().st_size > 1000
    bad = _write(tmp_path / "bad.json", {"profile": "realsense-d435-848x480"})
    assert main(["plan", str(planner_file), png, "--camera", bad]) == 2
    assert "missing camera_to_world" in capsys.readouterr().err
    # The examples, run as a user would.
    example = subprocess.run([sys.executable, str(ROOT / "examples" / "python" / "plan_from_camera.py"),
                              str(planner_file), png, str(camera_file)], capture_output=True, text=True, check=True)
    doc = json.loads(example.stdout.strip().splitlines()[-1])
    assert (doc["x_m"], doc["y_m"], doc["yaw_rad"]) == (answer["x_m"], answer["y_m"], answer["yaw_rad"])
    height_map = tmp_path / "heights.npy"
    np.save(height_map, _render(bin_scene, GRID))
    blocked = f"import sys, runpy; sys.modules['warpick'] = None; sys.argv = ['x', {str(planner_file)!r}, {str(height_map)!r}]; " \
              f"runpy.run_path({str(ROOT / 'examples' / 'python' / 'load_planner.py')!r}, run_name='__main__')"
    plain = subprocess.run([sys.executable, "-c", blocked], capture_output=True, text=True)
    assert plain.returncode == 0, plain.stderr
    doc = json.loads(plain.stdout.strip().splitlines()[-1])
    direct = Planner.load(planner_file).plan(np.load(height_map))
    assert (doc["u_px"], doc["v_px"], doc["p_success"]) == pytest.approx(
        (direct.best["u_px"], direct.best["v_px"], direct.best["p_success"]), abs=1e-6)
    assert (doc["x_m"], doc["y_m"]) == pytest.approx((direct.best["x_m"], direct.best["y_m"]), abs=1e-6)


def test_a_grasp_over_what_the_camera_did_not_see_is_never_the_best(bin_scene, planner_file):
    planner = Planner.load(planner_file)
    camera = _oblique(tilt_rad=math.radians(25))
    depth = _render(bin_scene, camera)
    first = planner.plan(depth, camera=camera)
    centre = camera.world_to_pixel(np.array([first.best["x_m"], first.best["y_m"], first.best["z_m"]]))
    vv, uu = np.mgrid[0 : camera.height_px, 0 : camera.width_px]
    holed = np.where((uu - centre[0]) ** 2 + (vv - centre[1]) ** 2 <= 30**2, np.nan, depth)  # a dark patch there
    plan = planner.plan(holed, camera=camera)
    assert plan.status == "grasp" and plan.best["unseen_share"] <= 0.25
    assert (plan.best["u_px"], plan.best["v_px"]) != (first.best["u_px"], first.best["v_px"])
    darker = next(c for c in plan.ranked if (c["u_px"], c["v_px"], c["yaw_rad"]) ==
                  (first.best["u_px"], first.best["v_px"], first.best["yaw_rad"]))
    assert darker["unseen_share"] > 0.25 and darker["p_success"] >= plan.best["p_success"]
    dark = np.where((uu - camera.width_px / 2) ** 2 + (vv - camera.height_px / 2) ** 2 <= 5**2, depth, np.nan)
    nothing = planner.plan(dark, camera=camera, max_filled_share=1.0)  # only a patch of the bin seen
    assert nothing.status == "unseen" and min(c["unseen_share"] for c in nothing.ranked) > 0.25
    with pytest.raises(WarpickError, match="max_unseen_under_fingers must be a share"):
        planner.plan(depth, camera=camera, max_unseen_under_fingers=2.0)


def test_the_cpp_example_reprojects_and_plans_as_warpick_does(bin_scene, planner_file, tmp_path, cpp_example):
    camera = _in_world(_oblique(tilt_rad=math.radians(25)), BIN)
    camera_file = _write(tmp_path / "camera.json", {**camera.to_dict(), "bin": BIN.to_dict()})
    raw = np.round(_render(bin_scene, _oblique(tilt_rad=math.radians(25))) / camera.depth_scale_m)
    image = np.where(np.isfinite(raw), raw, 0).astype(np.uint16)
    np.save(tmp_path / "sensor.npy", image)
    result = subprocess.run([str(cpp_example), str(planner_file), str(tmp_path / "sensor.npy"), "--camera", camera_file],
                            capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    cpp = json.loads(result.stdout.strip().splitlines()[-1])
    plan = Planner.load(planner_file).plan(image, camera=camera_file)
    best = plan.best
    assert cpp["status"] == plan.status == "grasp" and cpp["candidates"] == 288
    assert (cpp["u_px"], cpp["v_px"], cpp["yaw_rad"]) == pytest.approx((best["u_px"], best["v_px"], best["yaw_rad"]), abs=1e-5)
    assert (cpp["x_m"], cpp["y_m"], cpp["z_m"]) == pytest.approx((best["x_m"], best["y_m"], best["z_m"]), abs=1e-5)
    assert cpp["p_success"] == pytest.approx(best["p_success"], abs=1e-4)
    assert cpp["filled_share"] == pytest.approx(plan.filled_share, abs=0.002)
    # With the descent check: the best candidate over seen cells whose descent is clear, as Planner.plan's.
    checked = subprocess.run([str(cpp_example), str(planner_file), str(tmp_path / "sensor.npy"), "--camera", camera_file,
                              "--descent-check", "--wall-height-m", "0.05"], capture_output=True, text=True)
    assert checked.returncode == 0, checked.stderr
    cpp = json.loads(checked.stdout.strip().splitlines()[-1])
    plan = Planner.load(planner_file).plan(image, camera=camera_file, descent_check=True, wall_height_m=0.05)
    assert cpp["status"] == plan.status
    assert (cpp["u_px"], cpp["v_px"], cpp["yaw_rad"]) == pytest.approx(
        (plan.best["u_px"], plan.best["v_px"], plan.best["yaw_rad"]), abs=1e-5)
    assert plan.status == "grasp" and plan.best["descent_blockage_m"] <= 0.0
    assert (plan.best["v_px"], plan.best["u_px"]) != (best["v_px"], best["u_px"])  # the unchecked best is blocked
    checked_best = plan.best
    # With the grip check too: the best clear candidate over seen cells that grips narrow, as Planner.plan's.
    gripped = subprocess.run([str(cpp_example), str(planner_file), str(tmp_path / "sensor.npy"), "--camera", camera_file,
                              "--descent-check", "--wall-height-m", "0.05", "--grip-check"], capture_output=True, text=True)
    assert gripped.returncode == 0, gripped.stderr
    cpp = json.loads(gripped.stdout.strip().splitlines()[-1])
    plan = Planner.load(planner_file).plan(image, camera=camera_file, descent_check=True, wall_height_m=0.05,
                                           grip_check=True)
    assert cpp["status"] == plan.status
    assert (cpp["u_px"], cpp["v_px"], cpp["yaw_rad"]) == pytest.approx(
        (plan.best["u_px"], plan.best["v_px"], plan.best["yaw_rad"]), abs=1e-5)
    narrow = [c for c in plan.ranked if c["descent_blockage_m"] <= 0.0 and c["unseen_share"] <= 0.25
              and c["grip_width_m"] is not None
              and c["grip_width_m"] <= Planner.load(planner_file).metadata["grip_check"]["max_width_m"]]
    assert narrow and plan.best == narrow[0]
    assert (plan.best["u_px"], plan.best["v_px"], plan.best["yaw_rad"]) != (checked_best["u_px"], checked_best["v_px"],
                                                                            checked_best["yaw_rad"])  # a wide grip
    bad = _write(tmp_path / "bad.json", {**camera.to_dict(), "camera_to_world": {"matrix": (np.eye(4) * 2).tolist()}})
    refused = subprocess.run([str(cpp_example), str(planner_file), str(tmp_path / "sensor.npy"), "--camera", bad],
                             capture_output=True, text=True)
    assert refused.returncode == 1 and "not a rigid transform" in refused.stderr


def test_a_height_maps_holes_are_filled_and_kept_from_the_fingers(bin_scene, planner_file):
    planner = Planner.load(planner_file)
    heights = _render(bin_scene, GRID)
    first = planner.plan(heights)
    assert first.filled_share is None and first.best["unseen_share"] == 0.0
    holed = heights.copy()
    u, v = round(first.best["u_px"]), round(first.best["v_px"])
    holed[max(v - 12, 0) : v + 13, max(u - 12, 0) : u + 13] = np.nan  # no depth around the best grasp
    plan = planner.plan(holed)
    assert plan.filled_share == pytest.approx(float(np.isnan(holed).mean()))
    assert plan.status == "grasp" and (plan.best["u_px"], plan.best["v_px"]) != (first.best["u_px"], first.best["v_px"])
    assert plan.best["unseen_share"] <= 0.25 and np.isfinite(plan.height_map).all()
    with pytest.raises(WarpickError, match="of the height map has no depth and would be filled; at most 75%"):
        planner.plan(np.where(np.arange(64)[None, :] < 56, np.nan, heights).astype(np.float32))


def test_flying_pixels_in_a_sensor_image_move_neither_the_map_nor_the_grasp(bin_scene, planner_file):
    """0.1 % of the pixels replaced by returns 15-25 cm in front of the surface: isolated points
    join no triangle (their edges are depth steps), so the map and the answer stay as they were."""
    planner = Planner.load(planner_file)
    camera = _oblique(tilt_rad=math.radians(25))
    depth = _render(bin_scene, camera)
    rng = np.random.default_rng(7)
    spiked = depth.copy()
    spots = rng.random(depth.shape) < 0.001
    spiked[spots] = depth[spots] - rng.uniform(0.15, 0.25, spots.sum())
    grid = OrthoCamera(125, 125, 0.002, position_m=(0.0, 0.0, 0.5))
    clean, noisy = reproject(depth, camera, grid), reproject(spiked, camera, grid)
    changed = np.abs(noisy.depth_m - clean.depth_m) > 1e-6
    assert spots.sum() > 50 and changed.mean() <= 0.01  # only the few cells whose seen pixels were replaced
    nearer = noisy.depth_m < clean.depth_m - 1e-6
    assert not (nearer & noisy.seen).any()  # no surface in the air; the holes left are filled from beside them
    assert (np.abs(noisy.depth_m - clean.depth_m)[noisy.seen] <= 1e-6).mean() >= 0.999
    a, b = planner.plan(depth, camera=camera).best, planner.plan(spiked, camera=camera).best
    assert (a["u_px"], a["v_px"], a["yaw_rad"]) == (b["u_px"], b["v_px"], b["yaw_rad"])
