"""The grasp planner a program runs: a planner artefact loaded, checked and asked for grasps.

:class:`Planner` loads a TorchScript file that :func:`warpick.export.export_planner` wrote (and
refuses one that is corrupted or not a planner), runs it on a depth image (``planner(depth_m)``:
the module's own answer; :meth:`Planner.score`: candidates of the caller's), and answers in the
world (:meth:`Planner.plan` -> :class:`GraspPlan`): a pinhole camera's image reprojected to the
planner's top-down map first, the candidates ranked, those whose fingers would stand over unseen
cells last, and the grasp centre's height and the finger tips' target height in metres.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Dict

import numpy as np
import torch

from .camera import BinPose, Camera, OrthoCamera
from .camera_file import read_camera
from .errors import WarpickError
from .export import METADATA_FILE, STATUS, descent_rule, planner_camera
from .weights import weights_sha256

PLAN_STATUS = STATUS + ("unseen",)
""":meth:`Planner.plan`'s statuses: also ``unseen``, every candidate's fingers over cells the camera did not see
(with the descent check, ``blocked`` also when every candidate not over unseen cells is blocked)."""


@dataclass(frozen=True)
class GraspPlan:
    """A planner's answer in the world (:meth:`Planner.plan`): ``status`` (:data:`PLAN_STATUS`: pick
    ``best`` only when it is ``grasp``), the best grasp and every candidate ranked (by p, those
    over unseen cells last), each a dict of ``x_m, y_m`` (the grasp centre), ``z_m`` (the finger
    tips' target height), ``yaw_rad`` (in [0, π), the jaw's closing direction from the world x
    axis), ``opening_m``, ``p_success``, the height map's ``u_px, v_px`` and ``unseen_share`` (of
    the open fingers' footprints); the highest surface above the floor [m]; the height map scored;
    for a pinhole image, the shares of the bin filled and in view."""

    status: str
    best: dict
    ranked: list
    top_height_m: float | None
    height_map: np.ndarray
    filled_share: float | None
    view_share: float | None
    bin_pose: BinPose
    raw: dict
    filled_mask: np.ndarray | None = None
    """bool [H, W]: the cells of ``height_map`` that were filled (pinhole images)."""
    best_index: int = 0
    """Which row of ``raw["grasps"]`` the best is."""

    def to_dict(self, *, candidates: bool = True) -> dict:
        doc = {"status": self.status, "frame": "world", **self.best,
               "top_height_m": None if self.top_height_m is None else round(self.top_height_m, 6),
               "filled_share": None if self.filled_share is None else round(self.filled_share, 4),
               "view_share": None if self.view_share is None else round(self.view_share, 4),
               "bin": self.bin_pose.to_dict(), "candidates": len(self.ranked)}
        if candidates:
            doc["ranked"] = self.ranked
        return doc


class Planner:
    """A loaded planner artefact: ``Planner.load(path)(depth_m) -> dict``."""

    def __init__(self, module, metadata: dict):
        self.module, self.metadata = module, metadata

    @property
    def descent_rule(self) -> dict:
        """The finger-tip target rule the planner was exported with (:func:`warpick.export.descent_rule`);
        the simulator's for planners exported before it was recorded."""
        return self.metadata.get("descent") or descent_rule()

    @classmethod
    def load(cls, path: str | Path) -> Planner:
        path = Path(path)
        if not path.is_file():
            raise WarpickError(f"{path}: {'not a file' if path.exists() else 'file not found'}")
        extra = {METADATA_FILE: ""}
        try:
            module = torch.jit.load(str(path), map_location="cpu", _extra_files=extra)
        except (RuntimeError, ValueError, FileNotFoundError) as exc:
            raise WarpickError(f"{path}: not a planner TorchScript file ({str(exc).splitlines()[0][:120]})") from None
        if not extra[METADATA_FILE]:
            raise WarpickError(f"{path}: no {METADATA_FILE} metadata; not a warpick planner")
        try:
            metadata = json.loads(extra[METADATA_FILE])
        except json.JSONDecodeError:
            raise WarpickError(f"{path}: its {METADATA_FILE} metadata is not JSON: the file is corrupted") from None
        if not hasattr(module, "verify") or "weights_sha256" not in metadata:
            raise WarpickError(f"{path}: a planner without a weights checksum (exported before they existed); "
                               "export it again")
        try:
            module.verify()
        except torch.jit.Error:
            raise WarpickError(f"{path}: the weights do not match their checksum: the file is corrupted") from None
        if weights_sha256(module.weights) != metadata["weights_sha256"]:
            raise WarpickError(f"{path}: the weights do not match the metadata's weights_sha256: the file is corrupted")
        return cls(module, metadata)

    def __call__(self, depth_m, *, min_p: float = 0.0, camera: dict | str | Path | None = None,
                 descent_check: bool = False, wall_height_m: float = 0.08,
                 grip_check: bool = False) -> Dict[str, torch.Tensor]:
        """The planner's answer for a depth image [m] (module docstring); ``status`` says whether to
        pick ``best`` (:data:`STATUS`); below ``min_p`` (0-1) there is nothing to pick. ``camera``:
        the image's camera description (a dict, or a JSON / YAML file; :meth:`check_camera`),
        refused unless it is the camera the planner reads. ``descent_check``: ``best`` is the most
        probable candidate whose descent the image does not show blocked (``descent_blockage_m``
        [N] <= 0; the image's edges the bin's walls, ``wall_height_m`` high); none: ``blocked``.
        ``grip_check`` (with ``descent_check``): of those, the most probable whose predicted grip
        is narrow (``grip_width_m`` [N] at most the metadata's ``grip_check`` ``max_width_m``);
        none narrow: the most probable clear one."""
        if not 0.0 <= float(min_p) <= 1.0:
            raise WarpickError(f"min_p must be a probability in [0, 1], got {min_p}")
        if camera is not None:
            self.check_camera(camera)
        if grip_check and not descent_check:
            raise WarpickError("the grip check ranks the candidates whose descent is clear: give descent_check=True "
                               "with grip_check=True")
        if not descent_check:
            return _answer(self.module, torch.as_tensor(depth_m), float(min_p))
        if not (math.isfinite(wall_height_m) and wall_height_m >= 0.0):
            raise WarpickError(f"wall_height_m must be a height >= 0 m, got {wall_height_m}")
        if not hasattr(self.module, "descent_blockage_m"):
            raise WarpickError("this planner was exported before the descent check; export it again (warpick export) "
                               "to check descents")
        if not grip_check:
            return _answer(self.module, torch.as_tensor(depth_m), float(min_p), True, float(wall_height_m))
        if not hasattr(self.module, "grip_width_m"):
            raise WarpickError("this planner was exported before the grip check; export it again (warpick export) "
                               "to check grips")
        return _answer(self.module, torch.as_tensor(depth_m), float(min_p), True, float(wall_height_m), True)

    def score(self, depth_m, u_px, v_px, yaw_rad) -> np.ndarray:
        """p(success) [N] of the caller's own candidates: grasps centred on pixels (``u_px``,
        ``v_px``) [N] at yaws ``yaw_rad`` [N] [rad], each through the whole CNN (the module's
        ``score``; another sampler's candidates rather than the grid's)."""
        u, v, yaw = (torch.as_tensor(np.asarray(a, dtype=np.float32).reshape(-1)) for a in (u_px, v_px, yaw_rad))
        return _answer(self.module.score, torch.as_tensor(depth_m), u, v, yaw).numpy()

    def grid_camera(self) -> OrthoCamera:
        """The orthographic top-down camera of the height map the planner reads, in the bin frame
        (floor at z = 0, the camera ``floor_depth_m`` above it; 0.5 m when unrecorded)."""
        h, w = self.metadata["image_hw_px"]
        floor = self.metadata.get("floor_depth_m") or 0.5
        return OrthoCamera(int(w), int(h), float(self.metadata["pixel_size_m"]), position_m=(0.0, 0.0, float(floor)))

    def resolve_camera(self, camera: Camera | dict | str | Path | None, *,
                       bin_pose: BinPose | None = None) -> tuple[Camera | None, BinPose]:
        """The camera of an image (``None``: the planner's own height map) and the bin's pose.

        ``camera``: a :class:`~warpick.camera.Camera`, a camera description (a dict, or its JSON /
        YAML file; its ``bin`` entry is the bin's pose unless ``bin_pose`` is given), or ``None``.
        An orthographic camera, or a height map's description (``u_axis_world`` ...), is checked
        against the planner's (:meth:`check_camera`) and answered as ``None``.
        """
        from .camera import PinholeCamera

        source = "camera description"
        if isinstance(camera, (str, Path)):
            from ._files import read_mapping

            source, camera = str(camera), read_mapping(camera, what="camera description")
        if isinstance(camera, dict) and "u_axis_world" in camera:
            self.check_camera(camera, source=source)
            camera = None
        if isinstance(camera, dict):
            camera, described_bin = read_camera(camera, source=source)
            bin_pose = described_bin if bin_pose is None else bin_pose
        if isinstance(camera, OrthoCamera):
            self.check_camera(planner_camera((camera.height_px, camera.width_px), camera.pixel_size_m), source=source)
            camera = None
        elif camera is not None and not isinstance(camera, PinholeCamera):
            raise WarpickError(f"camera must be a Camera, a camera description or its file, got {type(camera).__name__}")
        return camera, BinPose() if bin_pose is None else bin_pose

    def plan(self, depth, *, camera: Camera | dict | str | Path | None = None, bin_pose: BinPose | None = None,
             min_p: float = 0.0, max_filled_share: float = 0.75, min_view_share: float = 0.95,
             max_unseen_under_fingers: float = 0.25, descent_check: bool = False,
             wall_height_m: float = 0.08, grip_check: bool = False) -> GraspPlan:
        """The best grasp and every candidate, ranked, in the world [m, rad].

        Args:
            depth: without ``camera``, or with the planner's own orthographic camera, the height
                map the planner reads (float32 metres; NaN: no depth, a hole filled from the
                nearest cell with depth and counted as unseen); with a pinhole camera, the
                sensor's depth image (integer units of its ``depth_scale_m``, 0: no depth; or
                float metres), reprojected over the bin (:func:`warpick.sensor.reproject`).
            camera: a :class:`~warpick.camera.Camera`, or a camera description (dict, or a JSON /
                YAML file, whose ``bin`` entry is the bin's pose unless ``bin_pose`` is given).
            bin_pose: where the bin is in the world (default: the file's, else the world's origin).
            max_filled_share: refuse an image of which more of the bin's map than this was not
                seen (occluded, outside the view, missing depth) and had to be filled.
            min_view_share: refuse a camera that sees less of the bin's floor than this.
            max_unseen_under_fingers: a candidate whose open fingers would descend onto more
                unseen (filled) cells than this share is never the best; when every candidate is
                such, ``status`` is ``unseen``: nothing to pick from this view.
            descent_check: a candidate whose descent the height map shows blocked (a finger, or
                the palm less its height above the tips, would land on a surface it shows before
                the tips reach their target by the planner's descent rule:
                :func:`warpick.grasps.descent_blockage_m` > 0, each candidate's
                ``descent_blockage_m``) is never the best; when every candidate is such or
                unseen, ``status`` is ``blocked``.
            wall_height_m: for the descent check, the bin's walls around the map's edges (the
                map covers the bin's interior): their height above the floor [m].
            grip_check: with ``descent_check``, of the eligible candidates those whose closing
                fingers the height map shows meeting something at most the metadata's
                ``grip_check`` ``max_width_m`` apart (each candidate's ``grip_width_m``, as
                :func:`warpick.grasps.closing_contacts`; NaN: nothing met) rank first.
        """
        from .camera import PinholeCamera
        from .sensor import bin_view_share, fill_holes, reproject, sensor_depth_m

        for name, share in (("max_filled_share", max_filled_share), ("min_view_share", min_view_share),
                            ("max_unseen_under_fingers", max_unseen_under_fingers)):
            if not 0.0 <= share <= 1.0:
                raise WarpickError(f"{name} must be a share in [0, 1], got {share}")
        camera, bin_pose = self.resolve_camera(camera, bin_pose=bin_pose)
        grid = self.grid_camera()
        filled_share, view_share, filled_mask = None, None, None
        if isinstance(camera, PinholeCamera):
            sensor = sensor_depth_m(np.asarray(depth), camera)
            view_share = bin_view_share(camera, grid, bin_pose=bin_pose)
            if view_share < min_view_share:
                raise WarpickError(f"the bin is outside the camera's view: {view_share:.0%} of its floor is inside the "
                                   f"{camera.width_px} x {camera.height_px} image (at least {min_view_share:.0%} must "
                                   "be; check camera_to_world and the bin pose)")
            heights = reproject(sensor, camera, grid, bin_pose=bin_pose)
            filled_share, filled_mask = heights.filled_share, heights.filled
            if filled_share > max_filled_share:
                raise WarpickError(f"{filled_share:.0%} of the bin was not seen by the camera (occluded, outside the "
                                   f"view or without depth) and would be filled; at most {max_filled_share:.0%} may be")
            depth = torch.from_numpy(heights.depth_m)
        else:
            # A height map's holes (NaN): unseen, filled as a reprojected image's are.
            heights = torch.as_tensor(depth)
            if heights.dim() == 2 and heights.dtype == torch.float32 and bool(torch.isnan(heights).any()):
                seen = ~torch.isnan(heights).numpy()
                filled_share, filled_mask = float(1.0 - seen.mean()), ~seen
                if filled_share > max_filled_share:
                    raise WarpickError(f"{filled_share:.0%} of the height map has no depth and would be filled; at "
                                       f"most {max_filled_share:.0%} may be")
                depth = torch.from_numpy(fill_holes(heights.numpy(), seen))
        out = self(depth, min_p=min_p, descent_check=descent_check, wall_height_m=wall_height_m, grip_check=grip_check)
        return self._grasps(out, torch.as_tensor(depth).numpy(), grid, bin_pose, filled_share, view_share,
                            filled_mask, max_unseen_under_fingers, min_p)

    def _grasps(self, out: dict, height_map: np.ndarray, grid: OrthoCamera, bin_pose: BinPose,
                filled_share: float | None, view_share: float | None, filled_mask: np.ndarray | None,
                max_unseen_under_fingers: float, min_p: float) -> GraspPlan:
        """The module's answer in the world: each candidate's position, finger-tip height by the
        simulator's descent rule (:func:`warpick.grasps.plan_descent`), yaw, opening, p and the share
        of its fingers' footprints the camera did not see; the best is the most probable of those
        whose share is at most ``max_unseen_under_fingers`` (and, when the module checked descents,
        whose descent it does not show blocked; when it checked grips, the narrow ones among those first)."""
        rule = self.descent_rule
        grasps = out["grasps"].numpy().astype(np.float64)
        floor = grid.position_m[2]
        surface = floor - np.where(np.isnan(height_map), floor, height_map)  # heights above the floor [m]
        radius_px = rule["centre_radius_m"] / grid.pixel_size_m
        tops = {}
        for u, v in {(float(u), float(v)) for u, v in grasps[:, :2]}:
            r0, r1 = max(0, int(math.floor(v - radius_px))), min(height_map.shape[0], int(math.ceil(v + radius_px)) + 1)
            c0, c1 = max(0, int(math.floor(u - radius_px))), min(height_map.shape[1], int(math.ceil(u + radius_px)) + 1)
            vv, uu = np.mgrid[r0:r1, c0:c1]
            window = surface[r0:r1, c0:c1][(uu - u) ** 2 + (vv - v) ** 2 <= radius_px**2]
            tops[(u, v)] = float(window.max()) if window.size else 0.0
        top = np.array([tops[(float(u), float(v))] for u, v in grasps[:, :2]])
        tip = np.maximum(top - rule["grasp_depth_m"], rule["min_tip_height_m"])
        points = grid.pixel_to_world(grasps[:, 0], grasps[:, 1], floor)
        points[:, 2] = tip
        world = bin_pose.bin_to_world(points)
        yaw = bin_pose.yaw_to_world(grasps[:, 2])
        opening = float(self.metadata["opening_m"])
        unseen = (np.zeros(len(grasps)) if filled_mask is None
                  else self._unseen_under_fingers(grasps, filled_mask, opening, grid.pixel_size_m))
        seen = unseen <= max_unseen_under_fingers
        checked = out.get("descent_blockage_m")
        blockage = None if checked is None or checked.numel() == 0 else checked.numpy().astype(np.float64)
        eligible = seen if blockage is None else seen & (blockage <= 0.0)
        widths = out.get("grip_width_m")
        width = None if widths is None or widths.numel() == 0 else widths.numpy().astype(np.float64)
        narrow = np.ones(len(grasps), bool) if width is None else width <= self.metadata["grip_check"]["max_width_m"]
        order = np.lexsort((-grasps[:, 3], ~narrow, ~eligible))  # the eligible first, the narrow among them, each by p
        ranked = [{"x_m": round(float(world[k, 0]), 6), "y_m": round(float(world[k, 1]), 6),
                   "z_m": round(float(world[k, 2]), 6), "yaw_rad": round(float(yaw[k]), 6), "opening_m": opening,
                   "p_success": round(float(grasps[k, 3]), 6), "u_px": float(grasps[k, 0]), "v_px": float(grasps[k, 1]),
                   "unseen_share": round(float(unseen[k]), 4),
                   **({} if blockage is None else {"descent_blockage_m": round(float(blockage[k]), 6)}),
                   **({} if width is None else {"grip_width_m": None if np.isnan(width[k]) else round(float(width[k]), 6)})}
                  for k in order]
        top_height = float(out["top_height_m"])
        status = STATUS[int(out["status"])]
        if status in ("grasp", "blocked") and not seen.any():
            status = "unseen"
        elif status == "grasp" and not eligible.any():
            status = "blocked"  # the clear ones are over unseen cells
        elif status == "grasp" and ranked[0]["p_success"] < min_p:
            status = "below_min_p"
        return GraspPlan(status=status, best=ranked[0], ranked=ranked,
                         top_height_m=None if math.isnan(top_height) else top_height, height_map=height_map,
                         filled_share=filled_share, view_share=view_share, bin_pose=bin_pose, raw=out,
                         filled_mask=filled_mask, best_index=int(order[0]))

    def _unseen_under_fingers(self, grasps: np.ndarray, filled: np.ndarray, opening_m: float,
                              pixel_m: float) -> np.ndarray:
        """Share of each candidate's two open fingers' footprints [m] over filled cells ([N])."""
        gripper = self.metadata["gripper"]
        thickness, width = float(gripper["finger_thickness_m"]), float(gripper["finger_width_m"])
        along = np.linspace(opening_m / 2, opening_m / 2 + thickness, 4)
        across = np.linspace(-width / 2, width / 2, 7)
        a, c = np.meshgrid(np.concatenate([along, -along]), across)
        a, c = a.ravel(), c.ravel()  # gripper frame: along the closing axis, across it [m]
        u, v, yaw = grasps[:, :1], grasps[:, 1:2], grasps[:, 2:3]
        cos, sin = np.cos(yaw), np.sin(yaw)
        # World x along the image's u, world y against v.
        cols = np.rint(u + (a * cos - c * sin) / pixel_m).astype(np.int64)
        rows = np.rint(v - (a * sin + c * cos) / pixel_m).astype(np.int64)
        inside = (cols >= 0) & (cols < filled.shape[1]) & (rows >= 0) & (rows < filled.shape[0])
        hit = np.where(inside, filled[np.clip(rows, 0, filled.shape[0] - 1), np.clip(cols, 0, filled.shape[1] - 1)],
                       False)
        return hit.mean(axis=1)

    def check_camera(self, camera: dict | str | Path, *, source: str | None = None) -> None:
        """Refuse an image whose camera description differs from the one the planner reads.

        The description (a dict, or a JSON / YAML file of one) states ``kind`` (``orthographic``),
        ``width_px``, ``height_px``, ``pixel_size_m`` and the world directions of the image axes,
        ``u_axis_world`` (columns) and ``v_axis_world`` (rows): what the pixels themselves cannot
        tell (an image flipped, transposed or of another pixel size scores, wrongly). The error
        names the field and, for the axes, the fix.
        """
        source = source or "the camera description"
        if not isinstance(camera, dict):
            source = str(camera)
            from ._files import read_mapping

            camera = read_mapping(camera, what="camera description")
        expected = self.metadata.get("camera")
        if not isinstance(expected, dict):
            raise WarpickError(f"{source}: this planner states no camera (exported before cameras were recorded); "
                               "export it again")
        missing = [k for k in ("kind", "width_px", "height_px", "pixel_size_m", "u_axis_world", "v_axis_world")
                   if k not in camera]
        if missing:
            raise WarpickError(f"{source}: missing {', '.join(missing)}")
        if camera["kind"] != expected["kind"]:
            raise WarpickError(f"{source}: a {camera['kind']} camera; the planner reads {expected['kind']} top-down "
                               "height maps (reproject the image into one first)")
        size, want = (camera["width_px"], camera["height_px"]), (expected["width_px"], expected["height_px"])
        if tuple(size) != tuple(want):
            raise WarpickError(f"{source}: the image is {size[0]} x {size[1]} px; the planner reads {want[0]} x {want[1]} px")
        pixel, want_pixel = float(camera["pixel_size_m"]), float(expected["pixel_size_m"])
        if not abs(pixel - want_pixel) <= 1e-6 * want_pixel:
            raise WarpickError(f"{source}: pixel size {pixel * 1000:g} mm; the planner was trained on "
                               f"{want_pixel * 1000:g} mm pixels (resample the image)")
        u, v = (_unit(camera[k], f"{source}: {k}") for k in ("u_axis_world", "v_axis_world"))
        eu, ev = np.asarray(expected["u_axis_world"], float), np.asarray(expected["v_axis_world"], float)
        if u @ eu > 0.999 and v @ ev > 0.999:
            return
        if u @ ev > 0.999 and v @ eu > 0.999:
            fix = "the image is transposed (use depth.T)"
        elif u @ eu < -0.999 and v @ ev > 0.999:
            fix = "the image is flipped left-right (use numpy.fliplr)"
        elif u @ eu > 0.999 and v @ ev < -0.999:
            fix = "the image is flipped upside down (use numpy.flipud)"
        else:
            fix = "turn the image so that they do"
        raise WarpickError(f"{source}: image axes u {u.round(3).tolist()}, v {v.round(3).tolist()} in the world; the "
                           f"planner reads u along {eu.tolist()} and v along {ev.tolist()}: {fix}")


def _answer(method, *args):
    """Run a method of the scripted module; its refusals (ValueError) become one-line WarpickErrors."""
    try:
        return method(*args)
    except torch.jit.Error as exc:  # TorchScript re-raises the module's ValueError like this
        message = str(exc)
        start = message.rfind("warpick planner: ")  # the raised message, after the source listing
        raise WarpickError(message[start:].splitlines()[0] if start >= 0 else message.splitlines()[0]) from None
    except ValueError as exc:
        raise WarpickError(str(exc)) from None


def _unit(value, name: str) -> np.ndarray:
    try:
        vector = np.asarray(value, dtype=np.float64).reshape(3)
    except (TypeError, ValueError):
        raise WarpickError(f"{name} must be three numbers (a world direction), got {value!r}") from None
    norm = float(np.linalg.norm(vector))
    if not np.isfinite(norm) or norm == 0.0:
        raise WarpickError(f"{name} must be a nonzero direction, got {value!r}")
    return vector / norm
