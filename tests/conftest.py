"""Shared fixtures: tiny meshes with known geometry, a private approximation cache per test."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
# Reuse the checkout's Warp kernel cache (git-ignored) unless the caller chose one; must be set
# before Warp is imported anywhere.
os.environ.setdefault("WARP_CACHE_PATH", str(ROOT / ".cache" / "warp"))

import trimesh  # noqa: E402


@pytest.fixture(scope="session")
def cpp_example(tmp_path_factory) -> Path:
    """The C++ example (examples/cpp) built once against the installed torch's libtorch; skips
    where cmake or a C++ compiler is missing."""
    import shutil
    import subprocess

    import torch

    missing = [tool for tool in ("cmake", "c++") if shutil.which(tool) is None]
    if missing:
        pytest.skip(f"the C++ example needs {' and '.join(missing)} on PATH")
    build = tmp_path_factory.mktemp("cpp")
    subprocess.run(["cmake", "-S", str(ROOT / "examples" / "cpp"), "-B", str(build), "-DCMAKE_BUILD_TYPE=Release",
                    f"-DCMAKE_PREFIX_PATH={torch.utils.cmake_prefix_path}"], check=True, capture_output=True)
    subprocess.run(["cmake", "--build", str(build), "-j2"], check=True, capture_output=True)
    return build / "plan_grasp"


@pytest.fixture
def cache_dir(tmp_path, monkeypatch) -> Path:
    """A fresh approximation cache folder, also set as ``$WARPICK_CACHE_DIR``."""
    path = tmp_path / "cache"
    monkeypatch.setenv("WARPICK_CACHE_DIR", str(path))
    return path


@pytest.fixture
def box_mesh() -> trimesh.Trimesh:
    """A 30 x 20 x 10 mm box, rotated and shifted off the axes [m]."""
    transform = trimesh.transformations.euler_matrix(0.3, -0.2, 0.7)
    transform[:3, 3] = [0.01, -0.02, 0.005]
    return trimesh.creation.box(extents=(0.03, 0.02, 0.01), transform=transform)


@pytest.fixture
def l_mesh() -> trimesh.Trimesh:
    """An L-shaped solid: legs 40 x 10 and 10 x 30 mm, 10 mm thick [m] (the union of two boxes)."""
    outline = np.array([[0, 0], [40, 0], [40, 10], [10, 10], [10, 30], [0, 30]], dtype=float) * 1e-3
    return extrude(outline, 0.01)


def extrude(outline_m: np.ndarray, height_m: float) -> trimesh.Trimesh:
    """Closed prism over a simple counter-clockwise polygon [m] (caps by ear clipping)."""
    n = len(outline_m)
    bottom = np.column_stack([outline_m, np.zeros(n)])
    top = np.column_stack([outline_m, np.full(n, height_m)])
    vertices = np.vstack([bottom, top])
    tris = _ear_clip(outline_m)
    faces = [t[::-1] for t in tris] + [t + n for t in tris]
    for i in range(n):
        j = (i + 1) % n
        faces += [[i, j, j + n], [i, j + n, i + n]]
    return trimesh.Trimesh(vertices, np.array(faces), process=True)


def _ear_clip(poly: np.ndarray) -> list[np.ndarray]:
    """Triangulate a simple CCW polygon by ear clipping (small inputs only)."""
    idx = list(range(len(poly)))
    tris = []

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    while len(idx) > 3:
        for k in range(len(idx)):
            i, j, m = idx[k - 1], idx[k], idx[(k + 1) % len(idx)]
            a, b, c = poly[i], poly[j], poly[m]
            if cross(a, b, c) <= 0:
                continue
            if any(
                cross(a, b, poly[p]) >= 0 and cross(b, c, poly[p]) >= 0 and cross(c, a, poly[p]) >= 0
                for p in idx
                if p not in (i, j, m)
            ):
                continue
            tris.append(np.array([i, j, m]))
            idx.pop(k)
            break
    tris.append(np.array(idx))
    return tris


def trimesh_depth(camera, scene: trimesh.Trimesh) -> np.ndarray:
    """Reference depth [m] by trimesh's ray casting (one ray per pixel centre; NaN on a miss)."""
    vv, uu = np.mgrid[0 : camera.height_px, 0 : camera.width_px]
    origins = camera.pixel_to_world(uu.ravel(), vv.ravel(), 0.0)
    directions = camera.pixel_to_world(uu.ravel(), vv.ravel(), 1.0) - origins
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    locations, rays, _ = scene.ray.intersects_location(origins, directions, multiple_hits=True)
    depth = np.full(len(origins), np.nan)
    along_axis = camera.world_to_camera(locations)[:, 2]
    order = np.argsort(-along_axis)  # the nearest hit of each ray is written last
    depth[rays[order]] = along_axis[order]
    return depth.reshape(camera.height_px, camera.width_px)


def posed(mesh: trimesh.Trimesh, pose7) -> trimesh.Trimesh:
    """A copy of ``mesh`` moved by a pose [x, y, z, qx, qy, qz, qw] (metres, scalar-last)."""
    from scipy.spatial.transform import Rotation

    transform = np.eye(4)
    transform[:3, :3] = Rotation.from_quat(pose7[3:]).as_matrix()
    transform[:3, 3] = pose7[:3]
    return mesh.copy().apply_transform(transform)


def parts_named(*names: str) -> list:
    """Bundled parts by name, in the order given."""
    import warpick

    found = {p.name: p for p in warpick.bundled_parts()}
    return [found[n] for n in names]
