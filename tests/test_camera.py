"""Depth rendering of exact meshes against trimesh's ray casting; camera models and noise."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

import warpick
from warpick import WarpickError
from warpick.camera import DepthRenderer, OrthoCamera, PinholeCamera, camera_from_dict
from warpick.sensor import DepthNoise

from conftest import posed, trimesh_depth


@pytest.fixture(scope="module")
def pile():
    """Eight bundled parts at seeded random poses over a floor slab: (meshes, types, poses, floor)."""
    parts = warpick.bundled_parts()
    rng = np.random.default_rng(0)
    count = 8
    types = rng.integers(0, len(parts), count)
    positions = np.column_stack([rng.uniform(-0.06, 0.06, (count, 2)), rng.uniform(0.01, 0.05, count)])
    poses = np.hstack([positions, Rotation.random(count, random_state=1).as_quat()])
    floor = trimesh.creation.box((0.2, 0.2, 0.01))
    floor.apply_translation([0, 0, -0.005])
    return [p.mesh for p in parts], types, poses, floor


def _agreement(depth, ref, tol_m=1e-4) -> float:
    same = (np.abs(depth - ref) <= tol_m) | (np.isnan(depth) & np.isnan(ref))
    return float(same.mean())


@pytest.mark.parametrize(
    "camera",
    [
        OrthoCamera(64, 48, 0.004, position_m=(0.0113, -0.0047, 0.4)),  # no pixel centre on the floor edge
        PinholeCamera.from_fov(64, 48, fov_x_rad=0.5, position_m=(0.0, 0.01, 0.45)),
        PinholeCamera(60, 50, 80.0, 90.0, 31.0, 22.5, position_m=(0.0, 0.0, 0.4)),
    ],
    ids=["ortho", "pinhole-fov", "pinhole-intrinsics"],
)
def test_depth_matches_trimesh_raycast(pile, camera):
    meshes, types, poses, floor = pile
    renderer = DepthRenderer(
        camera, meshes + [floor], [*types, len(meshes)], instance_body=[*range(len(types)), -1]
    )
    depth = renderer.render(poses)
    assert depth.dtype == np.float32 and depth.shape == (camera.height_px, camera.width_px)
    scene = trimesh.util.concatenate([posed(meshes[t], p) for t, p in zip(types, poses)] + [floor])
    ref = trimesh_depth(camera, scene)
    assert _agreement(depth, ref) >= 0.999
    assert np.isfinite(ref).mean() > 0.5  # the floor is seen: the test compares real depth


def test_static_instances_and_misses():
    camera = OrthoCamera(20, 10, 0.01, position_m=(0.0, 0.0, 1.0))
    slab = trimesh.creation.box((0.1, 0.05, 0.02))  # top face at z = +0.01
    depth = DepthRenderer(camera, [slab], [0], instance_local=[[0.05, 0, 0.2, 0, 0, 0, 1]]).render()
    u, v = camera.world_to_pixel(np.array([0.05, 0.0, 0.21])).round().astype(int)
    assert depth[v, u] == pytest.approx(1.0 - 0.21, abs=1e-6)
    assert np.isnan(depth[:, :4]).all()  # x < -0.05 m: nothing there


def test_pixel_world_round_trip():
    for camera in (OrthoCamera(), PinholeCamera.from_fov(640, 480, fov_x_rad=1.0)):
        points = np.array([[0.01, 0.02, 0.0], [-0.1, 0.05, 0.03]])
        uv = camera.world_to_pixel(points)
        depth = camera.position_m[2] - points[:, 2]
        np.testing.assert_allclose(camera.pixel_to_world(uv[:, 0], uv[:, 1], depth), points, atol=1e-12)
        assert camera_from_dict(camera.to_dict()) == camera
    top_left = OrthoCamera().pixel_to_world(0, 0, 0.5)
    assert top_left[0] < 0 and top_left[1] > 0  # u grows with world x, v with world -y


def test_each_render_returns_its_own_image():
    camera = OrthoCamera(8, 8, 0.01)
    renderer = DepthRenderer(camera, [trimesh.creation.box((0.02, 0.02, 0.02))], [0], instance_body=[0])
    first = renderer.render([[0, 0, 0, 0, 0, 0, 1]])
    kept = first.copy()
    renderer.render([[0, 0, 0.1, 0, 0, 0, 1]])
    np.testing.assert_array_equal(first, kept)


def test_noise_is_off_by_default_and_seeded():
    camera = OrthoCamera(16, 16, 0.01)
    renderer = DepthRenderer(camera, [trimesh.creation.box((1, 1, 0.1))], [0])
    clean = renderer.render()
    np.testing.assert_array_equal(clean, renderer.render())
    noise = DepthNoise(sigma_m=0.001, dropout=0.1)
    a = renderer.render(noise=noise, rng=np.random.default_rng(5))
    b = renderer.render(noise=noise, rng=np.random.default_rng(5))
    np.testing.assert_array_equal(a, b)
    assert 0 < np.isnan(a).sum() < a.size and np.nanstd(a - clean) == pytest.approx(0.001, rel=0.3)


def test_bad_cameras():
    with pytest.raises(WarpickError, match="image size must be >= 1 px"):
        OrthoCamera(0, 10)
    with pytest.raises(WarpickError, match="pixel_size_m must be > 0"):
        OrthoCamera(pixel_size_m=0.0)
    with pytest.raises(WarpickError, match="focal lengths must be > 0"):
        PinholeCamera(10, 10, 0.0, 1.0, 5, 5)
    with pytest.raises(WarpickError, match="instance_mesh must index the 1 meshes"):
        DepthRenderer(OrthoCamera(4, 4), [trimesh.creation.box()], [1])
