"""Depth cameras, their description files, the bin's place in the world, and the exact-mesh renderer.

Camera frame (OpenCV): x to the image's right, y down the image, z along the optical axis. Pixel
centres sit at integer ``(u, v)``. Depth images are float32 metres, the distance along the
optical axis; pixels whose ray hits nothing are NaN.

- :class:`OrthoCamera` looks straight down (camera x along world +x, y along world -y): the
  planner's height map, image column ``u`` growing with world x, row ``v`` with world -y.
- :class:`PinholeCamera` is a real depth sensor: intrinsics in pixels, OpenCV distortion, the
  metres per unit of its 16-bit depth images, and its pose in the world (the hand-eye
  calibration), straight down by default.
- :class:`BinPose` places the bin in that world (the robot's frame): the planner's height map is
  taken over the bin, and its grasps are given back in the world.

A camera description file (JSON or YAML) is read by :meth:`Camera.from_file` (its format:
:mod:`warpick.camera_file`).

Only the meshes given to the renderer are seen: in a scene these are the parts' exact meshes and
the tray, never the collision boxes.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from .errors import WarpickError

TOP_DOWN_XYZW = (1.0, 0.0, 0.0, 0.0)
"""Camera-to-world rotation of a camera looking straight down, image right along world +x."""

SENSOR_PROFILES = {
    # Nominal pinhole intrinsics from the datasheets' depth fields of view (square pixels, principal
    # point at the centre). A device's own calibration (its SDK reports it) is better: use that.
    "realsense-d435-848x480": {"width_px": 848, "height_px": 480, "hfov_deg": 87.0, "depth_scale_m": 0.001},
    "realsense-d435-1280x720": {"width_px": 1280, "height_px": 720, "hfov_deg": 87.0, "depth_scale_m": 0.001},
    "realsense-d415-1280x720": {"width_px": 1280, "height_px": 720, "hfov_deg": 65.0, "depth_scale_m": 0.001},
    "kinect-v1-640x480": {"width_px": 640, "height_px": 480, "hfov_deg": 57.0, "depth_scale_m": 0.001},
    "orbbec-astra-640x480": {"width_px": 640, "height_px": 480, "hfov_deg": 60.0, "depth_scale_m": 0.001},
}
"""Ready camera profiles by name: ``profile: NAME`` in a camera file (the pose is still the user's)."""



class Camera:
    """A depth camera (:class:`OrthoCamera`, :class:`PinholeCamera`); read one with :meth:`from_file`."""

    kind = ""

    @staticmethod
    def from_file(path: str | Path) -> Camera:
        """The camera of a description file (JSON, or YAML; the module docstring); errors name the file."""
        from ._files import read_mapping

        return Camera.from_dict(read_mapping(path, what="camera description"), source=str(path))

    @staticmethod
    def from_dict(doc: dict, *, source: str = "camera description") -> Camera:
        """The camera of a description (the file format, or ``camera.to_dict()``)."""
        from .camera_file import camera_from_doc

        return camera_from_doc(doc, source)

    def world_to_camera(self, points_m: np.ndarray) -> np.ndarray:
        """World points [m] [..., 3] in the camera frame (OpenCV axes) [m]."""
        p = np.asarray(points_m, dtype=np.float64) - np.asarray(self.position_m, dtype=np.float64)
        return p @ quat_matrix(self.rotation_xyzw)

    def camera_to_world(self, points_c: np.ndarray) -> np.ndarray:
        """Camera-frame points [m] [..., 3] in the world [m]."""
        return np.asarray(points_c, dtype=np.float64) @ quat_matrix(self.rotation_xyzw).T + np.asarray(self.position_m)

    def world_to_camera_transform(self) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
        """The world-to-camera transform as (position [m], quaternion [x, y, z, w])."""
        x, y, z, w = self.rotation_xyzw
        inverse = (-x, -y, -z, w)
        t = -(np.asarray(self.position_m, dtype=np.float64) @ quat_matrix(self.rotation_xyzw))
        return tuple(float(c) for c in t), inverse


@dataclass(frozen=True)
class OrthoCamera(Camera):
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
    rotation_xyzw = TOP_DOWN_XYZW

    def __post_init__(self):
        _check_size(self)
        if not self.pixel_size_m > 0:
            raise WarpickError(f"pixel_size_m must be > 0, got {self.pixel_size_m}")
        object.__setattr__(self, "position_m", _vector3(self.position_m, "position_m"))

    def intrinsics(self) -> tuple[float, float, float, float]:
        return (self.pixel_size_m, 0.0, (self.width_px - 1) / 2.0, (self.height_px - 1) / 2.0)

    def pixel_to_world(self, u: np.ndarray, v: np.ndarray, depth_m: np.ndarray | float) -> np.ndarray:
        """World points [m] of pixels ``(u, v)`` at ``depth_m``; shape [..., 3]."""
        _, _, cx, cy = self.intrinsics()
        x_c = (np.asarray(u, dtype=np.float64) - cx) * self.pixel_size_m
        y_c = (np.asarray(v, dtype=np.float64) - cy) * self.pixel_size_m
        x_c, y_c, z_c = np.broadcast_arrays(x_c, y_c, np.asarray(depth_m, dtype=np.float64))
        o = self.position_m
        return np.stack([o[0] + x_c, o[1] - y_c, o[2] - z_c], axis=-1)

    def world_to_pixel(self, points_m: np.ndarray) -> np.ndarray:
        """Pixel coordinates ``(u, v)`` of world points [m] (shape [..., 3]); shape [..., 2]."""
        p = np.asarray(points_m, dtype=np.float64)
        _, _, cx, cy = self.intrinsics()
        o = self.position_m
        return np.stack([(p[..., 0] - o[0]) / self.pixel_size_m + cx, (o[1] - p[..., 1]) / self.pixel_size_m + cy],
                        axis=-1)

    def to_dict(self) -> dict:
        return {"kind": self.kind, **asdict(self), "camera_to_world": _pose_doc(self)}


@dataclass(frozen=True)
class PinholeCamera(Camera):
    """Pinhole depth camera with intrinsics in pixels (OpenCV convention), looking down by default.

    ``rotation_xyzw`` and ``position_m`` are the camera-to-world pose (the camera frame's axes
    and optical centre in the world: the hand-eye calibration). ``distortion``: OpenCV's
    plumb-bob coefficients ``(k1, k2, p1, p2[, k3])``; the renderer draws the ideal pinhole image
    and refuses a distorted camera. ``depth_scale_m``: metres per unit of the sensor's 16-bit
    depth images.
    """

    width_px: int
    height_px: int
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    position_m: tuple[float, float, float] = (0.0, 0.0, 0.5)
    """Optical centre in the world [m]."""
    rotation_xyzw: tuple[float, float, float, float] = TOP_DOWN_XYZW
    """Camera-to-world rotation, a unit quaternion [x, y, z, w]."""
    distortion: tuple[float, ...] = ()
    depth_scale_m: float = 0.001
    kind = "pinhole"

    def __post_init__(self):
        _check_size(self)
        values = (self.fx_px, self.fy_px, self.cx_px, self.cy_px)
        if not all(isinstance(x, (int, float)) and math.isfinite(x) for x in values):
            raise WarpickError(f"intrinsics must be finite numbers, got fx={self.fx_px}, fy={self.fy_px}, "
                               f"cx={self.cx_px}, cy={self.cy_px}")
        if not (self.fx_px > 0 and self.fy_px > 0):
            raise WarpickError(f"focal lengths must be > 0 px, got fx={self.fx_px}, fy={self.fy_px}")
        object.__setattr__(self, "position_m", _vector3(self.position_m, "position_m"))
        object.__setattr__(self, "rotation_xyzw", _unit_quaternion(self.rotation_xyzw, "rotation_xyzw"))
        distortion = tuple(float(k) for k in self.distortion)
        if len(distortion) not in (0, 4, 5) or not all(math.isfinite(k) for k in distortion):
            raise WarpickError(f"distortion must be OpenCV's plumb-bob (k1, k2, p1, p2[, k3]), got {self.distortion}")
        object.__setattr__(self, "distortion", distortion if any(distortion) else ())
        if not (isinstance(self.depth_scale_m, (int, float)) and self.depth_scale_m > 0):
            raise WarpickError(f"depth_scale_m must be > 0 (metres per depth unit), got {self.depth_scale_m}")

    @classmethod
    def from_fov(
        cls, width_px: int, height_px: int, *, fov_x_rad: float, position_m=(0.0, 0.0, 0.5),
        rotation_xyzw=TOP_DOWN_XYZW, depth_scale_m: float = 0.001,
    ) -> PinholeCamera:
        """Square pixels, principal point at the image centre, horizontal field of view [rad]."""
        if not 0.0 < fov_x_rad < math.pi:
            raise WarpickError(f"fov_x_rad must be in (0, pi), got {fov_x_rad}")
        f = (width_px / 2.0) / math.tan(fov_x_rad / 2.0)
        return cls(width_px, height_px, f, f, (width_px - 1) / 2.0, (height_px - 1) / 2.0, tuple(position_m),
                   tuple(rotation_xyzw), depth_scale_m=depth_scale_m)

    @classmethod
    def profile(cls, name: str, *, position_m=(0.0, 0.0, 0.5), rotation_xyzw=TOP_DOWN_XYZW) -> PinholeCamera:
        """A sensor of :data:`SENSOR_PROFILES` at a pose."""
        if name not in SENSOR_PROFILES:
            raise WarpickError(f"unknown camera profile {name!r}; known: {', '.join(sorted(SENSOR_PROFILES))}")
        p = SENSOR_PROFILES[name]
        return cls.from_fov(p["width_px"], p["height_px"], fov_x_rad=math.radians(p["hfov_deg"]),
                            position_m=position_m, rotation_xyzw=rotation_xyzw, depth_scale_m=p["depth_scale_m"])

    @staticmethod
    def looking_at(camera: PinholeCamera, target_m, *, up_world=(0.0, 1.0, 0.0)) -> PinholeCamera:
        """``camera`` turned to look at ``target_m`` from its position, the image's top towards ``up_world``."""
        z = np.asarray(target_m, dtype=np.float64) - np.asarray(camera.position_m)
        z /= np.linalg.norm(z)
        x = np.cross(z, np.asarray(up_world, dtype=np.float64))  # image x = y × z, image y (down) away from up
        if np.linalg.norm(x) < 1e-9:
            raise WarpickError("up_world is along the view direction; choose another up direction")
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        return replace(camera, rotation_xyzw=matrix_quat(np.column_stack([x, y, z])))

    def in_bin_frame(self, bin_pose: BinPose) -> PinholeCamera:
        """This camera with its pose in the bin's frame instead of the world's (the simulator's frame)."""
        rotation = bin_pose.rotation().T @ quat_matrix(self.rotation_xyzw)
        return replace(self, position_m=tuple(bin_pose.world_to_bin(self.position_m)), rotation_xyzw=matrix_quat(rotation))

    def intrinsics(self) -> tuple[float, float, float, float]:
        return (self.fx_px, self.fy_px, self.cx_px, self.cy_px)

    def rays(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Camera-frame rays [..., 3] with z = 1 through pixels ``(u, v)`` (undistorted)."""
        x = (np.asarray(u, dtype=np.float64) - self.cx_px) / self.fx_px
        y = (np.asarray(v, dtype=np.float64) - self.cy_px) / self.fy_px
        if self.distortion:
            x, y = _undistort(x, y, self.distortion)
        x, y = np.broadcast_arrays(x, y)
        return np.stack([x, y, np.ones_like(x)], axis=-1)

    def pixel_to_world(self, u: np.ndarray, v: np.ndarray, depth_m: np.ndarray | float) -> np.ndarray:
        """World points [m] of pixels ``(u, v)`` at ``depth_m`` along the optical axis; [..., 3]."""
        return self.camera_to_world(self.rays(u, v) * np.asarray(depth_m, dtype=np.float64)[..., None])

    def world_to_pixel(self, points_m: np.ndarray) -> np.ndarray:
        """Pixel coordinates ``(u, v)`` of world points [m] [..., 3] (distorted, as the sensor sees them)."""
        c = self.world_to_camera(points_m)
        x, y = c[..., 0] / c[..., 2], c[..., 1] / c[..., 2]
        if self.distortion:
            x, y = _distort(x, y, self.distortion)
        return np.stack([self.fx_px * x + self.cx_px, self.fy_px * y + self.cy_px], axis=-1)

    def to_dict(self) -> dict:
        doc = {k: v for k, v in asdict(self).items() if k not in ("position_m", "rotation_xyzw")}
        doc["distortion"] = list(self.distortion)
        return {"kind": self.kind, **doc, "camera_to_world": _pose_doc(self)}


@dataclass(frozen=True)
class BinPose:
    """Where the bin is in the world (the robot's frame): its floor's centre [m] and its yaw [rad].

    The bin frame has its origin at the floor's centre, z up, x and y along the bin's sides: the
    frame the simulator, the trained planner and its height map use.
    """

    floor_centre_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_rad: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "floor_centre_m", _vector3(self.floor_centre_m, "bin floor_centre_m"))
        if not (isinstance(self.yaw_rad, (int, float)) and math.isfinite(self.yaw_rad)):
            raise WarpickError(f"bin yaw_rad must be a finite number [rad], got {self.yaw_rad!r}")

    @staticmethod
    def from_dict(doc: dict | None, *, source: str = "camera description") -> BinPose:
        if doc is None:
            return BinPose()
        if not isinstance(doc, dict):
            raise WarpickError(f"{source}: bin must be a mapping (floor_centre_m, yaw_rad), got {doc!r}")
        unknown = sorted(set(doc) - {"floor_centre_m", "yaw_rad"})
        if unknown:
            raise WarpickError(f"{source}: unknown bin fields {', '.join(unknown)} (floor_centre_m, yaw_rad)")
        try:
            return BinPose(tuple(doc.get("floor_centre_m", (0.0, 0.0, 0.0))), float(doc.get("yaw_rad", 0.0)))
        except (TypeError, ValueError):
            raise WarpickError(f"{source}: bin yaw_rad must be a number, got {doc.get('yaw_rad')!r}") from None
        except WarpickError as exc:
            raise WarpickError(f"{source}: {exc}") from None

    @staticmethod
    def from_file(path: str | Path) -> BinPose:
        """The ``bin`` entry of a camera description file (the bin at the world's origin when absent)."""
        from ._files import read_mapping

        return BinPose.from_dict(read_mapping(path, what="camera description").get("bin"), source=str(path))

    def rotation(self) -> np.ndarray:
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def world_to_bin(self, points_m: np.ndarray) -> np.ndarray:
        return (np.asarray(points_m, dtype=np.float64) - np.asarray(self.floor_centre_m)) @ self.rotation()

    def bin_to_world(self, points_m: np.ndarray) -> np.ndarray:
        return np.asarray(points_m, dtype=np.float64) @ self.rotation().T + np.asarray(self.floor_centre_m)

    def yaw_to_world(self, yaw_rad):
        """A gripper yaw in the bin frame as a world yaw, in [0, pi) (a parallel jaw is symmetric)."""
        return np.mod(np.asarray(yaw_rad, dtype=np.float64) + self.yaw_rad, math.pi)

    def to_dict(self) -> dict:
        return {"floor_centre_m": list(self.floor_centre_m), "yaw_rad": self.yaw_rad}


def heights_from_depth(depth_m: np.ndarray, camera: Camera) -> np.ndarray:
    """World points [m] of every pixel of a depth image [H, W] ([H, W, 3]); NaN depth gives NaN points."""
    vv, uu = np.mgrid[0 : depth_m.shape[0], 0 : depth_m.shape[1]]
    return camera.pixel_to_world(uu, vv, depth_m)


def camera_from_dict(doc: dict) -> Camera:
    """Inverse of ``camera.to_dict()`` (also reads the file format; :meth:`Camera.from_dict`)."""
    return Camera.from_dict(doc)


def quat_matrix(q_xyzw) -> np.ndarray:
    """Rotation matrix of a unit quaternion [x, y, z, w]."""
    x, y, z, w = (float(c) for c in q_xyzw)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def matrix_quat(r: np.ndarray) -> tuple[float, float, float, float]:
    """Unit quaternion [x, y, z, w] of a rotation matrix."""
    from scipy.spatial.transform import Rotation

    return tuple(float(c) for c in Rotation.from_matrix(np.asarray(r, dtype=np.float64)).as_quat())


def _vector3(value, name: str) -> tuple[float, float, float]:
    try:
        v = np.asarray(value, dtype=np.float64).reshape(3)
    except (TypeError, ValueError):
        raise WarpickError(f"{name} must be three numbers [m], got {value!r}") from None
    if not np.isfinite(v).all():
        raise WarpickError(f"{name} must be finite, got {value!r}")
    return tuple(float(c) for c in v)


def _unit_quaternion(value, name: str) -> tuple[float, float, float, float]:
    try:
        q = np.asarray(value, dtype=np.float64).reshape(4)
    except (TypeError, ValueError):
        raise WarpickError(f"{name} must be four numbers [x, y, z, w], got {value!r}") from None
    norm = float(np.linalg.norm(q))
    if not np.isfinite(q).all() or abs(norm - 1.0) > 1e-3:
        raise WarpickError(f"{name} must be a unit quaternion [x, y, z, w] (a rotation), got norm {norm:.6g}")
    return tuple(float(c) for c in q / norm)


def _pose_doc(camera) -> dict:
    return {"position_m": list(camera.position_m), "quat_xyzw": list(camera.rotation_xyzw), "frame": "opencv"}


def _check_size(camera) -> None:
    if not (isinstance(camera.width_px, int) and isinstance(camera.height_px, int)):
        raise WarpickError(f"image size must be whole pixels, got {camera.width_px} x {camera.height_px}")
    if camera.width_px < 1 or camera.height_px < 1:
        raise WarpickError(f"image size must be >= 1 px, got {camera.width_px} x {camera.height_px}")


def _distort(x, y, k):
    k1, k2, p1, p2 = k[:4]
    k3 = k[4] if len(k) > 4 else 0.0
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    return (x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
            y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y)


def _undistort(xd, yd, k, iterations: int = 20):
    """Normalised undistorted coordinates of distorted ones (OpenCV's fixed-point iteration)."""
    k1, k2, p1, p2 = k[:4]
    k3 = k[4] if len(k) > 4 else 0.0
    x, y = np.array(xd, dtype=np.float64), np.array(yd, dtype=np.float64)
    for _ in range(iterations):
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        dy = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        x, y = (xd - dx) / radial, (yd - dy) / radial
    return x, y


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

        if getattr(camera, "distortion", ()):
            raise WarpickError("the renderer draws ideal pinhole images: give it the camera without distortion")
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
        position, rotation = camera.world_to_camera_transform()
        self._world_to_camera = wp.transform(wp.vec3(*position), wp.quat(*rotation))
        self.triangle_count = len(tri_face)

    def render(self, body_q=None, *, noise=None, rng: np.random.Generator | None = None,
               ids: bool = False):
        """Depth image [m], float32 [height_px, width_px], NaN where no mesh is hit.

        With ``ids``, also the instance seen at each pixel (int32 [height_px, width_px], -1 where
        nothing is hit): ``(depth, ids)``.

        Args:
            body_q: body poses, a Warp array of transforms (e.g. a Newton ``State.body_q``) or
                [body_count, 7] numpy (position + quaternion [x, y, z, w]); needed when any
                instance sits on a body.
            noise: optional :class:`~warpick.sensor.DepthNoise`, drawn from ``rng``.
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
                    self._instance_local, body_q, kind, self._world_to_camera,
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
