"""Camera description files: what ``warpick plan --camera``, ``warpick simulate --camera`` and
:meth:`warpick.Camera.from_file` read (JSON or YAML; ``docs/formats.md``). A description holds::


    kind: pinhole                 # or orthographic; pinhole when omitted
    profile: realsense-d435-1280x720   # nominal intrinsics of a sensor (SENSOR_PROFILES), or:
    width_px: 1280                # also: width;  height_px / height
    height_px: 720
    fx_px: 640.0                  # also: fx, fy, cx, cy, or K: the 3 x 3 camera matrix
    fy_px: 640.0
    cx_px: 639.5
    cy_px: 359.5
    distortion: [k1, k2, p1, p2, k3]   # OpenCV plumb-bob; optional
    depth_scale_m: 0.001          # metres per unit of a 16-bit depth PNG (also: depth_units: mm | m | 0.1mm)
    camera_to_world:              # the hand-eye calibration
      position_m: [0.0, -0.3, 0.55]
      quat_xyzw: [0.96, 0.0, 0.0, 0.26]  # or matrix: a 4 x 4 homogeneous transform
    bin:                          # optional: the bin floor's centre and yaw in the world
      floor_centre_m: [0.0, 0.0, 0.0]
      yaw_rad: 0.0

Errors (a missing intrinsic, a pose that is not a rigid transform, an unknown field or
profile) are one line naming the file.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .camera import (SENSOR_PROFILES, TOP_DOWN_XYZW, BinPose, Camera, OrthoCamera, PinholeCamera, _unit_quaternion,
                     _vector3, matrix_quat, quat_matrix)
from .errors import WarpickError

DEPTH_UNITS_M = {"m": 1.0, "mm": 0.001, "0.1mm": 0.0001, "100um": 0.0001}


def read_camera(description: dict | str | Path, *, source: str | None = None) -> tuple[Camera, BinPose]:
    """The camera and the bin's pose (its ``bin`` entry, else the world's origin) of a camera
    description: a dict, or its JSON / YAML file. Errors name ``source`` (default: the file)."""
    if not isinstance(description, dict):
        from ._files import read_mapping

        source, description = source or str(description), read_mapping(description, what="camera description")
    source = source or "camera description"
    return Camera.from_dict(description, source=source), BinPose.from_dict(description.get("bin"), source=source)


def camera_from_doc(doc: dict, source: str) -> Camera:
    """The camera a description holds (the module docstring); errors are one line naming ``source``."""
    if not isinstance(doc, dict):
        raise WarpickError(f"{source}: a camera description is a mapping of fields, got {type(doc).__name__}")
    doc = dict(doc)
    kind = doc.pop("kind", None) or ("orthographic" if "pixel_size_m" in doc else PinholeCamera.kind)
    doc.pop("bin", None)  # the bin's pose: BinPose.from_dict
    doc.pop("pose", None)  # written by older versions beside position_m
    profile = doc.pop("profile", None)
    if profile is not None:
        if profile not in SENSOR_PROFILES:
            raise WarpickError(f"{source}: unknown camera profile {profile!r}; known: {', '.join(sorted(SENSOR_PROFILES))}")
        base = PinholeCamera.profile(profile).to_dict()
        base.pop("camera_to_world")
        base.pop("kind")
        doc = {**base, **doc}
    position, rotation = _pose_from_doc(doc, source)
    try:
        if kind == OrthoCamera.kind:
            size = _size(doc, source)
            if "pixel_size_m" not in doc:
                raise WarpickError(f"{source}: an orthographic camera needs pixel_size_m")
            if not np.allclose(quat_matrix(rotation), quat_matrix(TOP_DOWN_XYZW), atol=1e-6):
                raise WarpickError(f"{source}: an orthographic camera looks straight down (its rotation must be "
                                   f"{list(TOP_DOWN_XYZW)})")
            return OrthoCamera(*size, float(doc.pop("pixel_size_m")), position_m=position)
        if kind != PinholeCamera.kind:
            raise WarpickError(f"{source}: unknown camera kind {kind!r} (pinhole, orthographic)")
        size = _size(doc, source)
        fx, fy, cx, cy = _intrinsics(doc, source)
        distortion = _distortion(doc.pop("distortion", ()), source)
        scale = _depth_scale(doc, source)
        unknown = sorted(set(doc) - {"fx_px", "fy_px", "cx_px", "cy_px", "fx", "fy", "cx", "cy", "K"})
        if unknown:
            raise WarpickError(f"{source}: unknown camera fields {', '.join(unknown)}")
        return PinholeCamera(*size, fx, fy, cx, cy, position, rotation, distortion, scale)
    except WarpickError as exc:
        message = str(exc)
        raise WarpickError(message if message.startswith(source) else f"{source}: {message}") from None


def _number(doc: dict, names, source: str, what: str) -> float:
    for name in names:
        if name in doc:
            value = doc.pop(name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise WarpickError(f"{source}: {name} must be a number, got {value!r}")
            return value
    raise WarpickError(f"{source}: missing {what} ({' or '.join(names)})")


def _size(doc: dict, source: str) -> tuple[int, int]:
    w = _number(doc, ("width_px", "width"), source, "the image width")
    h = _number(doc, ("height_px", "height"), source, "the image height")
    if w != int(w) or h != int(h):
        raise WarpickError(f"{source}: image size must be whole pixels, got {w} x {h}")
    return int(w), int(h)


def _intrinsics(doc: dict, source: str) -> tuple[float, float, float, float]:
    if "K" in doc:
        try:
            k = np.asarray(doc.pop("K"), dtype=np.float64).reshape(3, 3)
        except (TypeError, ValueError):
            raise WarpickError(f"{source}: K must be the 3 x 3 camera matrix (9 numbers)") from None
        if not (np.isfinite(k).all() and abs(k[0, 1]) < 1e-9 and np.allclose(k[2], [0, 0, 1])):
            raise WarpickError(f"{source}: K must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], got {k.tolist()}")
        return float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2])
    names = {"fx": ("fx_px", "fx"), "fy": ("fy_px", "fy"), "cx": ("cx_px", "cx"), "cy": ("cy_px", "cy")}
    missing = [k for k, alts in names.items() if not any(a in doc for a in alts)]
    if missing:
        raise WarpickError(f"{source}: missing intrinsics {', '.join(missing)} (fx_px, fy_px, cx_px, cy_px in pixels, "
                           "or K, or a profile)")
    return tuple(float(_number(doc, alts, source, key)) for key, alts in names.items())


def _distortion(value, source: str) -> tuple[float, ...]:
    if isinstance(value, dict):
        model = str(value.get("model", "plumb_bob")).lower()
        if model not in ("plumb_bob", "radtan", "brown_conrady", "opencv", "none"):
            raise WarpickError(f"{source}: distortion model {model!r} is not supported (plumb_bob: k1, k2, p1, p2, k3)")
        value = [] if model == "none" else value.get("coefficients", [])
    try:
        return tuple(float(k) for k in (value or ()))
    except (TypeError, ValueError):
        raise WarpickError(f"{source}: distortion must be numbers (k1, k2, p1, p2[, k3]), got {value!r}") from None


def _depth_scale(doc: dict, source: str) -> float:
    if "depth_units" in doc:
        units = str(doc.pop("depth_units"))
        if units not in DEPTH_UNITS_M:
            raise WarpickError(f"{source}: depth_units {units!r} unknown ({', '.join(DEPTH_UNITS_M)}; or depth_scale_m)")
        return DEPTH_UNITS_M[units]
    if "depth_scale_m" in doc:
        return float(_number(doc, ("depth_scale_m",), source, "depth_scale_m"))
    return 0.001


def _pose_from_doc(doc: dict, source: str) -> tuple[tuple, tuple]:
    """(position [m], rotation [x, y, z, w]) of ``camera_to_world`` (a rigid transform), or the
    top-level ``position_m`` of a description written before poses were recorded."""
    pose = doc.pop("camera_to_world", None)
    if pose is None:
        if "position_m" in doc:
            return _vector3(doc.pop("position_m"), f"{source}: position_m"), TOP_DOWN_XYZW
        raise WarpickError(f"{source}: missing camera_to_world (the camera's pose in the world: position_m and "
                           "quat_xyzw, or a 4 x 4 matrix)")
    if not isinstance(pose, dict):
        raise WarpickError(f"{source}: camera_to_world must be a mapping (position_m + quat_xyzw, or matrix)")
    if "matrix" in pose:
        try:
            m = np.asarray(pose["matrix"], dtype=np.float64).reshape(4, 4)
        except (TypeError, ValueError):
            raise WarpickError(f"{source}: camera_to_world matrix must be 4 x 4 numbers") from None
        r = m[:3, :3]
        if not np.isfinite(m).all() or not np.allclose(m[3], [0, 0, 0, 1], atol=1e-9):
            raise WarpickError(f"{source}: camera_to_world matrix's last row must be [0, 0, 0, 1], got {m[3].tolist()}")
        error = float(np.abs(r.T @ r - np.eye(3)).max())
        if error > 1e-3 or np.linalg.det(r) < 0:
            what = "a reflection" if np.linalg.det(r) < 0 else f"off a rotation by {error:.3g}"
            raise WarpickError(f"{source}: camera_to_world is not a rigid transform (its 3 x 3 part is {what}; "
                               "scale or shear in a hand-eye result)")
        return _vector3(m[:3, 3], f"{source}: camera_to_world translation"), matrix_quat(r)
    if "position_m" not in pose or "quat_xyzw" not in pose:
        raise WarpickError(f"{source}: camera_to_world needs position_m and quat_xyzw (or matrix)")
    return (_vector3(pose["position_m"], f"{source}: camera_to_world position_m"),
            _unit_quaternion(pose["quat_xyzw"], f"{source}: camera_to_world quat_xyzw"))
