"""Top-down depth cameras and the exact-mesh depth renderer (a Warp kernel, ``kernels/raycast.py``).

Both camera models look straight down. Camera frame (OpenCV): x along world +x, y along world
-y, z along world -z; image column ``u`` grows with world x, row ``v`` with world -y. Pixel
centres sit at integer ``(u, v)``. Depth images are float32 metres, the distance along the
optical axis; pixels whose ray hits nothing are NaN. Only the meshes given to the renderer are
seen: in a scene these are the parts' exact meshes and the tray, never the collision boxes.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from .errors import WarpickError


@dataclass(frozen=True)
class OrthoCamera:
    """Orthographic top-down camera: parallel rays along world -Z.

    The default covers a 0.25 x 0.25 m tray interior with 500 x 500 pixels of 0.5 mm, from 0.5 m
    above the origin.
    """

    width_px: int = 500
    height_px: int = 500
    pixel_size_m: float = 0.0005
    position_m: tuple[float, float, float] = (0.0, 0.0, 0.5)
    """Centre of the image plane in the world [m]; rays start there and go down."""
    kind = "orthographic"

    def __post_init__(self):
        _check_size(self)
        if not self.pixel_size_m > 0:
            raise WarpickError(f"pixel_size_m must be > 0, got {self.pixel_size_m}")

    def intrinsics(self) -> tuple[float, float, float, float]:
        return (self.pixel_size_m, 0.0, (self.width_px - 1) / 2.0, (self.height_px - 1) / 2.0)

    def pixel_to_world(self, u: np.ndarray, v: np.ndarray, depth_m: np.ndarray | float) -> np.ndarray:
        """World points [m] of pixels ``(u, v)`` at ``depth_m``; shape [..., 3]."""
        _, _, cx, cy = self.intrinsics()
        x_c = (np.asarray(u, dtype=np.float64) - cx) * self.pixel_size_m
        y_c = (np.asarray(v, dtype=np.float64) - cy) * self.pixel_size_m
        return _camera_to_world(self.position_m, x_c, y_c, np.asarray(depth_m, dtype=np.float64))

    def world_to_pixel(self, points_m: np.ndarray) -> np.ndarray:
        """Pixel coordinates ``(u, v)`` of world points [m] (shape [..., 3]); shape [..., 2]."""
        c = _world_to_camera(self.position_m, points_m)
        _, _, cx, cy = self.intrinsics()
        return np.stack([c[..., 0] / self.pixel_size_m + cx, c[..., 1] / self.pixel_size_m + cy], axis=-1)

    def to_dict(self) -> dict:
        return {"kind": self.kind, **asdict(self), "pose": _pose_doc(self.position_m)}


@dataclass(frozen=True)
class PinholeCamera:
    """Pinhole top-down camera with intrinsics in pixels (OpenCV convention)."""

    width_px: int
    height_px: int
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    position_m: tuple[float, float, float] = (0.0, 0.0, 0.5)
    """Optical centre in the world [m]."""
    kind = "pinhole"

    def __post_init__(self):
        _check_size(self)
        if not (self.fx_px > 0 and self.fy_px > 0):
            raise WarpickError(f"focal lengths must be > 0 px, got fx={self.fx_px}, fy={self.fy_px}")

    @classmethod
    def from_fov(
        cls, width_px: int, height_px: int, *, fov_x_rad: float, position_m=(0.0, 0.0, 0.5)
    ) -> PinholeCamera:
        """Square pixels, principal point at the image centre, horizontal field of view [rad]."""
        if not 0.0 < fov_x_rad < math.pi:
            raise WarpickError(f"fov_x_rad must be in (0, pi), got {fov_x_rad}")
        f = (width_px / 2.0) / math.tan(fov_x_rad / 2.0)
        return cls(width_px, height_px, f, f, (width_px - 1) / 2.0, (height_px - 1) / 2.0, tuple(position_m))

    def intrinsics(self) -> tuple[float, float, float, float]:
        return (self.fx_px, self.fy_px, self.cx_px, self.cy_px)

    def pixel_to_world(self, u: np.ndarray, v: np.ndarray, depth_m: np.ndarray | float) -> np.ndarray:
        z = np.asarray(depth_m, dtype=np.float64)
        x_c = (np.asarray(u, dtype=np.float64) - self.cx_px) / self.fx_px * z
        y_c = (np.asarray(v, dtype=np.float64) - self.cy_px) / self.fy_px * z
        return _camera_to_world(self.position_m, x_c, y_c, z)

    def world_to_pixel(self, points_m: np.ndarray) -> np.ndarray:
        c = _world_to_camera(self.position_m, points_m)
        return np.stack(
            [self.fx_px * c[..., 0] / c[..., 2] + self.cx_px, self.fy_px * c[..., 1] / c[..., 2] + self.cy_px], axis=-1
        )

    def to_dict(self) -> dict:
        return {"kind": self.kind, **asdict(self), "pose": _pose_doc(self.position_m)}


Camera = OrthoCamera | PinholeCamera


def camera_from_dict(doc: dict) -> Camera:
    """Inverse of ``camera.to_dict()``."""
    fields = {k: v for k, v in doc.items() if k not in ("kind", "pose")}
    fields["position_m"] = tuple(fields["position_m"])
    if doc["kind"] == OrthoCamera.kind:
        return OrthoCamera(**fields)
    if doc["kind"] == PinholeCamera.kind:
        return PinholeCamera(**fields)
    raise WarpickError(f"unknown camera kind {doc['kind']!r}")


def _check_size(camera) -> None:
    if not (isinstance(camera.width_px, int) and isinstance(camera.height_px, int)):
        raise WarpickError(f"image size must be whole pixels, got {camera.width_px} x {camera.height_px}")
    if camera.width_px < 1 or camera.height_px < 1:
        raise WarpickError(f"image size must be >= 1 px, got {camera.width_px} x {camera.height_px}")


def _pose_doc(position_m) -> dict:
    # Camera-to-world rotation of the top-down frame (x, -y, -z) as a quaternion [x, y, z, w].
    return {"position_m": list(position_m), "quat_xyzw": [1.0, 0.0, 0.0, 0.0], "frame": "opencv"}


def _world_to_camera(position_m, points_m) -> np.ndarray:
    p = np.asarray(points_m, dtype=np.float64)
    o = np.asarray(position_m, dtype=np.float64)
    return np.stack([p[..., 0] - o[0], o[1] - p[..., 1], o[2] - p[..., 2]], axis=-1)


def _camera_to_world(position_m, x_c, y_c, z_c) -> np.ndarray:
    o = np.asarray(position_m, dtype=np.float64)
    x_c, y_c, z_c = np.broadcast_arrays(x_c, y_c, z_c)
    return np.stack([o[0] + x_c, o[1] - y_c, o[2] - z_c], axis=-1)


@dataclass(frozen=True)
class DepthNoise:
    """Optional sensor noise (off by default): Gaussian depth noise and missing pixels."""

    sigma_m: float = 0.0005
    """Standard deviation of additive depth noise [m]."""
    dropout: float = 0.0
    """Probability that a pixel is missing (NaN)."""

    def apply(self, depth_m: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        out = depth_m + rng.normal(0.0, self.sigma_m, size=depth_m.shape).astype(np.float32)
        if self.dropout > 0:
            out[rng.random(depth_m.shape) < self.dropout] = np.nan
        return out


class DepthRenderer:
    """Renders the depth of a fixed set of mesh instances; only their poses change between calls.

    Args:
        camera: an :class:`OrthoCamera` or :class:`PinholeCamera`.
        meshes: the mesh types, each ``(vertices [V, 3] m, faces [F, 3])`` or a trimesh.
        instance_mesh: which mesh type each instance shows, shape [instance_count].
        instance_body: the body that carries each instance (index into ``body_q``), or -1 for a
            static instance placed by ``instance_local`` alone; default all -1.
        instance_local: each instance's pose relative to its body (or the world, for -1), as
            [instance_count, 7] = position [m] + quaternion [x, y, z, w]; default identity.
        device: Warp device; ``None`` is Warp's default.
    """

    def __init__(self, camera: Camera, meshes, instance_mesh, *, instance_body=None, instance_local=None, device=None):
        from . import _warp

        wp = _warp.init()
        self.camera = camera
        self._wp = wp
        self.device = wp.get_device(device)
        arrays = [_mesh_arrays(m) for m in meshes]
        instance_mesh = np.asarray(instance_mesh, dtype=np.int64).reshape(-1)
        if len(instance_mesh) and (instance_mesh.min() < 0 or instance_mesh.max() >= len(arrays)):
            raise WarpickError(f"instance_mesh must index the {len(arrays)} meshes, got {instance_mesh.tolist()}")
        count = len(instance_mesh)
        body = np.full(count, -1) if instance_body is None else np.asarray(instance_body).reshape(-1)
        local = np.tile([0, 0, 0, 0, 0, 0, 1.0], (count, 1)) if instance_local is None else np.asarray(instance_local)
        if len(body) != count or local.shape != (count, 7):
            raise WarpickError("instance_body and instance_local need one entry per instance")
        vertex_offset = np.cumsum([0] + [len(v) for v, _ in arrays])
        face_offset = np.cumsum([0] + [len(f) for _, f in arrays])
        vertices = np.vstack([v for v, _ in arrays]) if arrays else np.zeros((0, 3))
        faces = np.vstack([f + vertex_offset[k] for k, (_, f) in enumerate(arrays)]) if arrays else np.zeros((0, 3))
        tri_instance = np.concatenate([np.full(len(arrays[m][1]), i) for i, m in enumerate(instance_mesh)] or [[]])
        tri_face = np.concatenate(
            [np.arange(face_offset[m], face_offset[m + 1]) for m in instance_mesh] or [[]]
        )
        with wp.ScopedDevice(self.device):
            self._vertices = wp.array(vertices.astype(np.float32), dtype=wp.vec3)
            self._faces = wp.array(faces.astype(np.int32), dtype=wp.int32, ndim=2)
            self._tri_instance = wp.array(tri_instance.astype(np.int32), dtype=wp.int32)
            self._tri_face = wp.array(tri_face.astype(np.int32), dtype=wp.int32)
            self._instance_body = wp.array(body.astype(np.int32), dtype=wp.int32)
            self._instance_local = wp.array(local.astype(np.float32), dtype=wp.transform)
            self._depth = wp.empty((camera.height_px, camera.width_px), dtype=float)
            self._ids = wp.empty((camera.height_px, camera.width_px), dtype=wp.int32)
            self._no_bodies = wp.zeros(1, dtype=wp.transform)
        self.triangle_count = len(tri_face)

    def render(self, body_q=None, *, noise: DepthNoise | None = None, rng: np.random.Generator | None = None,
               ids: bool = False):
        """Depth image [m], float32 [height_px, width_px], NaN where no mesh is hit.

        With ``ids``, also the instance seen at each pixel (int32 [height_px, width_px], -1 where
        nothing is hit): ``(depth, ids)``.

        Args:
            body_q: body poses, a Warp array of transforms (e.g. a Newton ``State.body_q``) or
                [body_count, 7] numpy (position + quaternion [x, y, z, w]); needed when any
                instance sits on a body.
            noise: optional :class:`DepthNoise`, drawn from ``rng``.
        """
        wp = self._wp
        from .kernels.raycast import CAMERA_ORTHOGRAPHIC, CAMERA_PINHOLE, render_depth

        if body_q is None:
            body_q = self._no_bodies
        elif not isinstance(body_q, wp.array):
            body_q = wp.array(np.asarray(body_q, dtype=np.float32).reshape(-1, 7), dtype=wp.transform, device=self.device)
        kind = CAMERA_ORTHOGRAPHIC if self.camera.kind == OrthoCamera.kind else CAMERA_PINHOLE
        self._depth.fill_(np.inf)
        self._ids.fill_(-1)
        for write_ids in (0, 1) if ids else (0,):
            if not self.triangle_count:
                break
            wp.launch(
                render_depth,
                dim=self.triangle_count,
                inputs=[
                    self._vertices, self._faces, self._tri_instance, self._tri_face, self._instance_body,
                    self._instance_local, body_q, kind, wp.vec3(*self.camera.position_m),
                    wp.vec4(*self.camera.intrinsics()), 1.0e-6, write_ids,
                ],
                outputs=[self._depth, self._ids],
                device=self.device,
            )
        depth = self._depth.numpy().copy()  # numpy() is a view of the buffer on the CPU
        depth[~np.isfinite(depth)] = np.nan
        if noise is not None:
            depth = noise.apply(depth, rng if rng is not None else np.random.default_rng())
        return (depth, self._ids.numpy().copy()) if ids else depth


def _mesh_arrays(mesh) -> tuple[np.ndarray, np.ndarray]:
    if hasattr(mesh, "vertices") and hasattr(mesh, "faces"):
        return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)
    vertices, faces = mesh
    return np.asarray(vertices, dtype=np.float64).reshape(-1, 3), np.asarray(faces, dtype=np.int64).reshape(-1, 3)
