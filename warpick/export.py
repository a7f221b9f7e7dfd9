"""The planner artefact (the paper's Section IV-C): a checkpoint's CNN scripted to score a grid of candidates.

Candidates: ``yaws`` yaws evenly in ``[0, π)`` × ``rows`` × ``cols`` positions at the centres of
a grid of equal cells over the image (the paper: 8 × 6 × 6 = 288). Each candidate's depth crop
and gripper image (:mod:`warpick.features`, the code training used) go through the CNN; the
best p(success) is the grasp.

:class:`PlannerModule` is an ``nn.Module`` that scripts to a self-contained TorchScript
artefact: ``forward(depth [H, W] float32 metres, min_p=0.0, descent_check=False,
wall_height_m=0.08, grip_check=False) -> Dict[str, Tensor]`` with ``best`` ``[u_px, v_px, yaw_rad, p_success]``,
``scores`` ``[yaws, rows, cols]``, ``grasps`` ``[yaws * rows * cols, 4]`` (u, v, yaw, p),
``status`` (0: pick ``best``; 1: nothing to pick, the tray is empty: no surface
``empty_height_m`` above the floor; 2: nothing to pick, the best p is below the caller's
``min_p``; 3: nothing to pick, every candidate's descent is blocked; :data:`STATUS`),
``top_height_m`` (the highest surface above the floor [m], NaN when the floor's depth is
unknown) and ``descent_blockage_m``: with ``descent_check``, each candidate's
(:meth:`PlannerModule.descent_blockage_m`, as :func:`warpick.grasps.descent_blockage_m` on the
despeckled image, the image's edges the bin's walls ``wall_height_m`` high), and ``best`` is
the most probable candidate whose descent is not blocked (<= 0). With ``grip_check`` too,
``grip_width_m`` is each candidate's predicted grip (:meth:`PlannerModule.grip_width_m`, as
:func:`warpick.grasps.closing_contacts`' width; NaN: nothing met) and ``best`` the most probable
clear candidate that grips at most ``max_width_m`` (metadata ``grip_check``: half the opening,
:data:`warpick.candidates.NARROW_GRIP_SHARE`); none such: the most probable clear one, as the
closed loop's ``+gw`` policies choose. ``score(depth, u_px, v_px, yaw_rad)
-> p [N]`` scores candidates of the caller's own (another sampler's), each through the whole CNN.
It refuses input it was not made for. :func:`export_planner` builds it from a ``warpick-train``
checkpoint (:func:`build_planner`) and saves it; :class:`warpick.planner.Planner` loads and runs
it. Its metadata (image size, camera and axes, gripper, normalisation, grid, a config hash) is
the ``warpick.json`` extra file, readable from Python (``torch.jit.load(path,
_extra_files=...)``) and C++.

The image is despeckled (a 3 × 3 median, :func:`warpick.features.despeckled_m`) before anything
else when the network was trained so: a stray pixel moves neither a crop nor the height reference.

Scoring shares what candidates share. Conv 3 is split into its depth and gripper halves (its
input is the two branches' concatenation). The gripper channel depends on the yaw only, so its
branch and conv-3 half are computed once, when the planner is built. The depth half runs

- **once over the whole image** when the depth is normalised relative to the image
  (``depth_reference="image"``, the default) and the positions are snapped to the network's
  lattice (:class:`CandidateGrid` ``snap``): every crop is then a slice of one canvas;
- once per candidate for crops in the grasp's frame (``FeatureConfig.frame="grasp"``), one yaw's
  positions at a time (the gripper channel is then the same for every yaw);
- otherwise once per position.

Only pooling, conv 4 and the FC layers run per candidate. The result equals running every
candidate through the CNN (tested to 1e-5).

A grasp-frame planner can average each candidate's p over the crop's symmetries that training
augmented with (``symmetries``, test-time augmentation: the crop as it is, turned by a half turn,
flipped across and along the closing axis), at that many times the depth branch's cost. A planner
built from several checkpoints trained alike averages their p (an ensemble), at that many times
the cost of the whole network.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

import torch
import torch.nn.functional as F
from torch import nn

from .errors import WarpickError
from .grasps import check_grasp_depth, descent_rule
from .features import (FeatureConfig, augment_images, crop_and_normalise, crop_corners_px, despeckled_m, draw_grippers,
                       heights, surface_m)
from .model import GraspCNN, GraspEnsemble, NetConfig
from .weights import checkpoint_weights, weights_checksum, weights_sha256

METADATA_FILE = "warpick.json"
FORMAT = "warpick.planner"
FORMAT_VERSION = 1
STATUS = ("grasp", "empty", "below_min_p", "blocked")
"""The planner's ``status`` codes, in order: pick ``best``; the tray is empty; the best p is below ``min_p``;
with the descent check, every candidate's descent lands on a surface the image shows."""


@dataclass(frozen=True)
class CandidateGrid:
    """Candidate grasps: ``yaws`` in [0, π) × ``rows`` × ``cols`` cell centres over the image.

    ``snap``: move each position (by at most half of the network's lattice, 4 px = 2 mm for the
    paper's network) so that its crop's corner lies on the lattice, which lets the planner run
    the depth branch once over the whole image (only with ``depth_reference="image"``).
    """

    yaws: int = 8
    rows: int = 6
    cols: int = 6
    snap: bool = True

    def __post_init__(self):
        if min(self.yaws, self.rows, self.cols) < 1:
            raise WarpickError(f"the candidate grid needs at least one yaw, row and column, got {self}")

    def positions_px(self, height_px: int, width_px: int, *, crop_px: int = 1,
                     lattice_px: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
        """(u, v) [px] of the cell centres, each [rows, cols]; with ``lattice_px > 1`` each moved to
        the nearest point whose ``crop_px`` crop has its top-left corner on a multiple of it."""
        u = (torch.arange(self.cols, dtype=torch.float64) + 0.5) * width_px / self.cols - 0.5
        v = (torch.arange(self.rows, dtype=torch.float64) + 0.5) * height_px / self.rows - 0.5
        if lattice_px > 1:
            half = (crop_px - 1) / 2
            u = torch.round((u - half) / lattice_px) * lattice_px + half
            v = torch.round((v - half) / lattice_px) * lattice_px + half
        vv, uu = torch.meshgrid(v, u, indexing="ij")
        return uu, vv

    def yaws_rad(self) -> torch.Tensor:
        return torch.arange(self.yaws, dtype=torch.float64) * math.pi / self.yaws


class PlannerModule(nn.Module):
    """Scores every candidate of a depth image; scriptable (see the module docstring).

    Args:
        net: the trained CNN, or a :class:`~warpick.model.GraspEnsemble` of several. features: their
            input settings. grid: the candidates.
        image_hw: the depth image size it accepts [px]. opening_m: the gripper opening drawn.
        depth_range_m: valid depth values [m]; more than ``max_invalid_share`` of pixels outside
            it (or NaN) is refused.
        empty_height_m: a tray whose highest (despeckled) surface is less than this above the
            floor (``features.floor_depth_m``) is empty [m].
        symmetries: how many of the frame's symmetries (``FeatureConfig.symmetries``, identity
            first) each candidate's p is averaged over: the crop as it is and turned or flipped as
            training augmented it (test-time augmentation; grasp frame only, 1 to 4; 1: none).
        gripper: the trained gripper's fields (:meth:`warpick.gripper.Gripper.to_dict`), for the
            descent check (:meth:`descent_blockage_m`); the default gripper when not given.
        descent: the finger-tip target rule (:func:`descent_rule`, the simulator's when not given).
    """

    def __init__(self, net: GraspCNN | GraspEnsemble, features: FeatureConfig, grid: CandidateGrid, image_hw: tuple[int, int],
                 opening_m: float, depth_range_m: tuple[float, float], max_invalid_share: float = 0.05,
                 empty_height_m: float = 0.005, symmetries: int = 1, gripper: Optional[dict] = None,
                 descent: Optional[dict] = None):
        super().__init__()
        from .grasps import footprint_reach_m, gripper_rects
        from .gripper import Gripper
        from .candidates import NARROW_GRIP_SHARE

        self.net = net.eval()
        if symmetries != 1 and features.frame != "grasp":
            raise WarpickError(f"averaging over {symmetries} symmetries needs a grasp-frame network; this network's "
                               f"crops are in the {features.frame} frame")
        if not 1 <= symmetries <= len(features.symmetries):
            raise WarpickError(f"symmetries must be 1 to {len(features.symmetries)} of them, got {symmetries}")
        # In the grasp frame these symmetries keep the closing axis: the gripper channel is the same for each.
        self.sym_turns: List[int] = [int(k) for k, _ in features.symmetries[:symmetries]]
        self.sym_flips: List[bool] = [bool(f) for _, f in features.symmetries[:symmetries]]
        self.height_px, self.width_px = int(image_hw[0]), int(image_hw[1])
        self.crop_px, self.input_px = features.crop_px, features.input_px
        self.depth_scale_m, self.depth_clip = features.depth_scale_m, features.depth_clip
        self.image_reference = features.depth_reference == "image"
        self.grasp_frame = features.frame == "grasp"
        self.input_pixel_size_m = features.input_pixel_size_m
        self.finger_thickness_m, self.finger_width_m = features.finger_thickness_m, features.finger_width_m
        self.line_px = features.line_px
        self.opening_m = float(opening_m)
        self.depth_min_m, self.depth_max_m = float(depth_range_m[0]), float(depth_range_m[1])
        self.max_invalid_share = float(max_invalid_share)
        self.despeckle = bool(features.despeckle)
        self.floor_known = features.floor_depth_m is not None
        self.floor_depth_m = float(features.floor_depth_m) if features.floor_depth_m is not None else 0.0
        self.empty_height_m = float(empty_height_m)
        self.yaws, self.rows, self.cols = grid.yaws, grid.rows, grid.cols
        # The descent check (warpick.grasps.descent_blockage_m): footprints in the gripper frame [m].
        g = Gripper() if gripper is None else Gripper.from_dict(dict(gripper), source="the planner's gripper")
        finger_rects, palm_rect = gripper_rects(g, self.opening_m)
        self.footprints: List[List[float]] = [[float(x) for x in r] for r in finger_rects + [palm_rect]]
        self.palm_underside_m = float(g.palm_underside_m)
        # The grip check (warpick.grasps.closing_contacts, warpick.candidates.NARROW_GRIP_SHARE).
        self.grip_finger_width_m = float(g.finger_width_m)
        self.max_grip_m = float(NARROW_GRIP_SHARE * self.opening_m)
        rule = descent_rule() if descent is None else descent
        self.centre_radius_m, self.grasp_depth_m = float(rule["centre_radius_m"]), float(rule["grasp_depth_m"])
        self.min_tip_height_m = float(rule["min_tip_height_m"])
        self.pixel_size_m = float(features.pixel_size_m)
        reach = footprint_reach_m(g, self.opening_m)
        self.footprint_half_px = int(math.ceil((reach + self.centre_radius_m) / self.pixel_size_m)) + 1
        strip = max(math.hypot(self.opening_m / 2, self.grip_finger_width_m / 2), self.centre_radius_m)
        self.grip_half_px = min(int(math.ceil(strip / self.pixel_size_m)) + 1, self.footprint_half_px)
        # The whole-image path: crops on the lattice are slices of one run over the image.
        self.resize = features.crop_px // features.input_px
        lattice = net.branch_lattice_px() * self.resize
        self.whole_image = (self.image_reference and grid.snap and lattice > 0 and not self.grasp_frame
                            and features.crop_px % features.input_px == 0)
        self.lattice_px = lattice if self.whole_image else 1
        u, v = grid.positions_px(self.height_px, self.width_px, crop_px=self.crop_px, lattice_px=self.lattice_px)
        self.register_buffer("u_px", u.float().reshape(-1))
        self.register_buffer("v_px", v.float().reshape(-1))
        self.register_buffer("yaw_rad", grid.yaws_rad().float())
        top, left = crop_corners_px(self.u_px, self.v_px, self.crop_px)
        self.register_buffer("crop_top_px", top)
        self.register_buffer("crop_left_px", left)
        # The gripper channel depends on the yaw only (in the grasp frame not even on that): its branch
        # and conv-3 half are computed here.
        drawn_yaw = torch.zeros_like(self.yaw_rad) if self.grasp_frame else self.yaw_rad
        grippers = draw_grippers(drawn_yaw, torch.full_like(self.yaw_rad, self.opening_m), self.input_px,
                                 self.input_pixel_size_m, self.finger_thickness_m, self.finger_width_m,
                                 self.line_px)  # [Y, 1, N, N]
        with torch.no_grad():
            self.register_buffer("gripper_conv3", net.conv3_gripper(net.gripper_branch(grippers)))
        # Integrity: every tensor the answer depends on, sharing storage with the module's own
        # (a saved planner stores each once), and their checksum; checked before the first answer.
        self.weights: List[torch.Tensor] = [p.detach() for p in self.net.parameters()] + list(self.buffers())
        self.expected_checksum = int(weights_checksum(self.weights))
        self.verified = False

    @torch.jit.export
    def verify(self) -> int:
        """Recompute the weights' checksum; raise when it differs from the one saved (a corrupted file)."""
        found = weights_checksum(self.weights)
        if found != self.expected_checksum:
            raise ValueError("warpick planner: the weights do not match their checksum (found " + str(found)
                             + ", saved " + str(self.expected_checksum) + "): the file is corrupted")
        self.verified = True
        return found

    def checked_depth(self, depth: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        """The depth image as the network reads it (invalid pixels NaN, despeckled) and the highest
        surface above the floor [m]; raises for input the planner was not made for."""
        if not self.verified:
            self.verify()
        if depth.dim() != 2 or depth.shape[0] != self.height_px or depth.shape[1] != self.width_px:
            raise ValueError("warpick planner: depth must be [" + str(self.height_px) + ", " + str(self.width_px)
                             + "] (rows, columns), got " + str(list(depth.shape)))
        if depth.dtype != torch.float32:
            raise ValueError("warpick planner: depth must be float32 metres")
        valid = (depth >= self.depth_min_m) & (depth <= self.depth_max_m)
        invalid_share = 1.0 - float(valid.float().mean())
        if invalid_share > self.max_invalid_share:
            raise ValueError("warpick planner: " + str(int(invalid_share * 100.0 + 0.5)) + " % of the depth pixels are "
                             + "NaN or outside the trained range " + str(int(self.depth_min_m * 1000.0 + 0.5)) + "-"
                             + str(int(self.depth_max_m * 1000.0 + 0.5)) + " mm (at most "
                             + str(int(self.max_invalid_share * 100.0 + 0.5)) + " % may be)")
        depth = torch.where(valid, depth, torch.full_like(depth, float("nan")))
        if self.despeckle:
            depth = despeckled_m(depth)
        top_height = self.floor_depth_m - surface_m(depth).reshape([])
        if not self.floor_known:
            top_height = torch.full_like(top_height, float("nan"))
        return depth, top_height

    @torch.jit.export
    def score(self, depth: torch.Tensor, u_px: torch.Tensor, v_px: torch.Tensor, yaw_rad: torch.Tensor) -> torch.Tensor:
        """p(success) [N] of the grasps centred on pixels (``u_px``, ``v_px``) [N] at ``yaw_rad`` [N]
        (radians, image angle as in ``grasps``), each through the whole CNN: candidates of the
        caller's own (another sampler's), not the grid's."""
        depth, _ = self.checked_depth(depth)
        if u_px.dim() != 1 or v_px.shape != u_px.shape or yaw_rad.shape != u_px.shape:
            raise ValueError("warpick planner: score needs u_px, v_px and yaw_rad of one shape [N], got "
                             + str(list(u_px.shape)) + ", " + str(list(v_px.shape)) + ", " + str(list(yaw_rad.shape)))
        p = torch.zeros(0)
        if u_px.shape[0] > 0:
            with torch.no_grad():
                crop_yaw: Optional[torch.Tensor] = None
                drawn_yaw = yaw_rad.float()
                if self.grasp_frame:
                    crop_yaw = yaw_rad.float()
                    drawn_yaw = torch.zeros_like(drawn_yaw)
                crops = crop_and_normalise(depth, u_px.float(), v_px.float(), self.crop_px, self.input_px,
                                           self.depth_scale_m, self.depth_clip, self.image_reference, crop_yaw)
                grippers = draw_grippers(drawn_yaw, torch.full_like(drawn_yaw, self.opening_m),
                                         self.input_px, self.input_pixel_size_m, self.finger_thickness_m,
                                         self.finger_width_m, self.line_px)
                p = torch.zeros(u_px.shape[0])
                for k, flip in zip(self.sym_turns, self.sym_flips):
                    p = p + torch.softmax(self.net(augment_images(crops, k, flip), grippers), dim=1)[:, 1]
                p = p / len(self.sym_turns)
        return p

    @torch.jit.export
    def descent_blockage_m(self, depth: torch.Tensor, u_px: torch.Tensor, v_px: torch.Tensor, yaw_rad: torch.Tensor,
                           wall_height_m: float = 0.08) -> torch.Tensor:
        """How far [m] the surface the (checked, despeckled) image shows under each grasp's open
        fingers, or under its palm less the palm's height above the tips, rises above the tips'
        target by the descent rule [N]; > 0: the descent lands on it (blocked). The image's edges
        are the bin's walls, ``wall_height_m`` [m] high. As :func:`warpick.grasps.descent_blockage_m`."""
        depth, _ = self.checked_depth(depth)
        return self.blockage(depth, u_px, v_px, yaw_rad, wall_height_m)

    def blockage(self, depth: torch.Tensor, u_px: torch.Tensor, v_px: torch.Tensor, yaw_rad: torch.Tensor,
                 wall_height_m: float) -> torch.Tensor:
        """:meth:`descent_blockage_m` of a checked image, a few candidates at a time (bounded memory)."""
        padded = self._padded_heights(depth)
        out: List[torch.Tensor] = []
        for start in range(0, u_px.shape[0], 16):
            u = u_px[start:start + 16].double()
            v = v_px[start:start + 16].double()
            yaw = yaw_rad[start:start + 16].double()
            z, along, across, centre = self._window(padded, u, v, yaw, self.footprint_half_px)
            inside: List[torch.Tensor] = []
            for r in self.footprints:
                inside.append((along >= r[0]) & (along <= r[1]) & (across >= r[2]) & (across <= r[3]))
            fingers = inside[0] | inside[1]
            h_centre = self._highest(z, centre)
            h_fingers = self._highest(z, fingers)
            h_palm = self._highest(z, inside[2])
            # A footprint leaving the image stands over a wall.
            h_fingers = torch.where(self._leaves(u, v, yaw, [0, 1]), torch.clamp(h_fingers, min=wall_height_m), h_fingers)
            h_palm = torch.where(self._leaves(u, v, yaw, [2]), torch.clamp(h_palm, min=wall_height_m), h_palm)
            target = torch.clamp(h_centre - self.grasp_depth_m, min=self.min_tip_height_m)
            out.append(torch.maximum(h_fingers, h_palm - self.palm_underside_m) - target)
        return torch.cat(out).float() if out else torch.zeros(0)

    @torch.jit.export
    def grip_width_m(self, depth: torch.Tensor, u_px: torch.Tensor, v_px: torch.Tensor,
                     yaw_rad: torch.Tensor) -> torch.Tensor:
        """How far apart [m] each grasp's fingers, closing at the tips' target by the descent rule,
        first meet the surface the (checked, despeckled) image shows [N]: between the outermost
        pixels above the tips within the fingers' width along the closing line; NaN where nothing
        there rises above the tips. As :func:`warpick.grasps.closing_contacts`' width."""
        depth, _ = self.checked_depth(depth)
        return self.grip_widths(depth, u_px, v_px, yaw_rad)

    def grip_widths(self, depth: torch.Tensor, u_px: torch.Tensor, v_px: torch.Tensor,
                    yaw_rad: torch.Tensor) -> torch.Tensor:
        """:meth:`grip_width_m` of a checked image, a few candidates at a time (bounded memory)."""
        padded = self._padded_heights(depth)
        out: List[torch.Tensor] = []
        for start in range(0, u_px.shape[0], 16):
            z, along, across, centre = self._window(padded, u_px[start:start + 16].double(),
                                                    v_px[start:start + 16].double(),
                                                    yaw_rad[start:start + 16].double(), self.grip_half_px)
            tip = torch.clamp(self._highest(z, centre) - self.grasp_depth_m, min=self.min_tip_height_m)
            met = ((across.abs() <= self.grip_finger_width_m / 2.0) & (along.abs() <= self.opening_m / 2.0)
                   & torch.isfinite(z) & (z > tip[:, None, None]))
            far = torch.where(met, along, torch.full_like(along, float("-inf"))).amax(dim=(1, 2))
            near = torch.where(met, along, torch.full_like(along, float("inf"))).amin(dim=(1, 2))
            out.append(torch.where(met.any(dim=2).any(dim=1), far - near, torch.full_like(far, float("nan"))))
        return torch.cat(out).float() if out else torch.zeros(0)

    def _padded_heights(self, depth: torch.Tensor) -> torch.Tensor:
        """Heights above the floor [m] (float64) of a checked image, no depth the floor, padded by
        the footprints' reach with -inf (outside the image)."""
        half = self.footprint_half_px
        floor = self.floor_depth_m if self.floor_known else 0.5  # as Planner.grid_camera: 0.5 m when unrecorded
        height = floor - depth.double()
        height = torch.where(torch.isnan(height), torch.zeros_like(height), height)  # no depth: the floor
        return F.pad(height[None, None], [half, half, half, half], value=float("-inf"))[0, 0]

    def _window(self, padded: torch.Tensor, u: torch.Tensor, v: torch.Tensor, yaw: torch.Tensor,
                half: int) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """For grasps at pixels (``u``, ``v``) [K] and yaws [K]: the heights [K, S, S] [m] of the
        pixels within ``half`` (at most ``footprint_half_px``) of each (-inf outside the image),
        each pixel's offset along and across the closing axis [m] and whether it lies within
        ``centre_radius_m`` of the centre."""
        px = self.pixel_size_m
        pad = self.footprint_half_px
        offsets = torch.arange(-half, half + 1, dtype=torch.long, device=padded.device)
        cx, cy = (self.width_px - 1) / 2.0, (self.height_px - 1) / 2.0
        cols = torch.round(u).long()[:, None, None] + offsets[None, None, :]  # [K, 1, S]
        rows = torch.round(v).long()[:, None, None] + offsets[None, :, None]  # [K, S, 1]
        z = padded[torch.clamp(rows + pad, 0, padded.shape[0] - 1),
                   torch.clamp(cols + pad, 0, padded.shape[1] - 1)]  # [K, S, S]; -inf outside the image
        # As warpick.camera.OrthoCamera: world x along u, y against v, from the image centre.
        dx = (cols.double() - cx) * px - ((u - cx) * px)[:, None, None]
        dy = -(rows.double() - cy) * px + ((v - cy) * px)[:, None, None]
        c, s = torch.cos(yaw)[:, None, None], torch.sin(yaw)[:, None, None]
        return z, dx * c + dy * s, -dx * s + dy * c, dx * dx + dy * dy <= self.centre_radius_m ** 2

    def _highest(self, z: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Per candidate, the highest ``z`` [K, S, S] where ``mask`` holds and the pixel is in the image; 0 if none."""
        m = mask & torch.isfinite(z)
        top = torch.where(m, z, torch.full_like(z, float("-inf"))).amax(dim=(1, 2))
        return torch.where(m.any(dim=2).any(dim=1), top, torch.zeros_like(top))

    def _leaves(self, u: torch.Tensor, v: torch.Tensor, yaw: torch.Tensor, which: List[int]) -> torch.Tensor:
        """Whether a corner of any of the footprints ``which`` lies outside the image's extent [K]."""
        px = self.pixel_size_m
        cx, cy = (self.width_px - 1) / 2.0, (self.height_px - 1) / 2.0
        x, y = (u - cx) * px, -(v - cy) * px
        c, s = torch.cos(yaw), torch.sin(yaw)
        half_x, half_y = self.width_px * px / 2.0, self.height_px * px / 2.0
        out = torch.zeros(u.shape[0], dtype=torch.bool, device=u.device)
        for i in which:
            r = self.footprints[i]
            for a in [r[0], r[1]]:
                for b in [r[2], r[3]]:
                    out = out | ((x + a * c - b * s).abs() > half_x) | ((y + a * s + b * c).abs() > half_y)
        return out

    def forward(self, depth: torch.Tensor, min_p: float = 0.0, descent_check: bool = False,
                wall_height_m: float = 0.08, grip_check: bool = False) -> Dict[str, torch.Tensor]:
        depth, top_height = self.checked_depth(depth)
        with torch.no_grad():
            if self.grasp_frame:
                p = self.p_grasp_frame(depth)
            else:
                if self.whole_image:
                    za = self.depth_conv3_whole_image(depth)
                else:
                    crops = crop_and_normalise(depth, self.u_px, self.v_px, self.crop_px, self.input_px,
                                               self.depth_scale_m, self.depth_clip, self.image_reference)
                    za = self.net.conv3_depth(self.net.depth_branch(crops))  # [P, C, S, S], once per position
                p = torch.softmax(self.net.pair_logits(za, self.gripper_conv3), dim=1)[:, 1]  # yaw-major, as grasps
        positions = self.u_px.shape[0]
        scores = p.reshape(self.yaws, self.rows, self.cols)
        grasps = torch.stack([self.u_px.repeat(self.yaws), self.v_px.repeat(self.yaws),
                              self.yaw_rad.repeat_interleave(positions), p], dim=1)
        blockage = torch.zeros(0)
        clear = torch.ones_like(p, dtype=torch.bool)
        if descent_check:
            blockage = self.blockage(depth, grasps[:, 0], grasps[:, 1], grasps[:, 2], wall_height_m)
            clear = blockage <= 0.0
        any_clear = bool(clear.any())
        widths = torch.zeros(0)
        preferred = clear
        if grip_check:
            widths = self.grip_widths(depth, grasps[:, 0], grasps[:, 1], grasps[:, 2])
            narrow = clear & (widths <= self.max_grip_m)  # NaN (nothing met) is not narrow
            if bool(narrow.any()):
                preferred = narrow
        # The most probable candidate whose descent is not seen blocked (unchecked: every one is clear)
        # and, checked, whose grip is narrow (none: the most probable clear one); none clear: the most probable.
        best = grasps[int(torch.argmax(torch.where(preferred, p, torch.full_like(p, -1.0)) if any_clear else p))]
        status = 0
        if self.floor_known and float(top_height) < self.empty_height_m:
            status = 1
        elif not any_clear:
            status = 3
        elif float(best[3]) < min_p:
            status = 2
        return {"best": best, "scores": scores, "grasps": grasps, "status": torch.tensor(status),
                "top_height_m": top_height, "descent_blockage_m": blockage, "grip_width_m": widths}

    def p_grasp_frame(self, depth: torch.Tensor) -> torch.Tensor:
        """p(success) [Y * P] (yaw-major) of every candidate from its grasp-frame crop, one yaw's
        positions at a time (which bounds the memory of the turned crops), averaged over the
        symmetries; one gripper half (drawn at yaw 0) serves every yaw and symmetry."""
        zb = self.gripper_conv3[:1]
        ps: List[torch.Tensor] = []
        for y in range(self.yaws):
            yaw = self.yaw_rad[y].repeat(self.u_px.shape[0])
            crops = crop_and_normalise(depth, self.u_px, self.v_px, self.crop_px, self.input_px, self.depth_scale_m,
                                       self.depth_clip, self.image_reference, yaw)
            p = torch.zeros(crops.shape[0])
            for k, flip in zip(self.sym_turns, self.sym_flips):
                za = self.net.conv3_depth(self.net.depth_branch(augment_images(crops, k, flip)))
                p = p + torch.softmax(self.net.pair_logits(za, zb), dim=1)[:, 1]
            ps.append(p / len(self.sym_turns))
        return torch.cat(ps)

    def depth_conv3_whole_image(self, depth: torch.Tensor) -> torch.Tensor:
        """Conv 3's depth half [P, C, S, S] of every position's crop, from one run of the depth
        branch over a canvas holding all crops (the normalised image, ``depth_clip`` around it)."""
        top0, left0 = int(self.crop_top_px.min()), int(self.crop_left_px.min())
        canvas_h = int(self.crop_top_px.max()) - top0 + self.crop_px
        canvas_w = int(self.crop_left_px.max()) - left0 + self.crop_px
        image = heights(depth, self.depth_scale_m, self.depth_clip)
        canvas = torch.full([canvas_h, canvas_w], self.depth_clip, dtype=image.dtype, device=image.device)
        r0, c0 = max(0, -top0), max(0, -left0)  # the image's part inside the canvas, in canvas pixels
        r1, c1 = min(canvas_h, self.height_px - top0), min(canvas_w, self.width_px - left0)
        if r1 > r0 and c1 > c0:
            canvas[r0:r1, c0:c1] = image[r0 + top0:r1 + top0, c0 + left0:c1 + left0]
        x = canvas[None, None]
        if self.resize > 1:  # area resizing of every crop, as one average pooling of the canvas
            x = F.avg_pool2d(x, self.resize)
        za = self.net.conv3_depth(self.net.depth_branch(x))[0]  # [C, Hz, Wz]
        side = self.gripper_conv3.shape[-1]
        offsets = torch.arange(side, device=za.device)
        rows = torch.div(self.crop_top_px - top0, self.lattice_px, rounding_mode="floor")[:, None] + offsets[None]
        cols = torch.div(self.crop_left_px - left0, self.lattice_px, rounding_mode="floor")[:, None] + offsets[None]
        return za[:, rows[:, :, None], cols[:, None, :]].permute(1, 0, 2, 3)


def build_planner(checkpoint: str | Path | Sequence[str | Path], *, grid: CandidateGrid = CandidateGrid(),
                  image_hw: tuple[int, int] = (500, 500), depth_range_m: tuple[float, float] = (0.3, 0.7),
                  empty_height_m: float = 0.005, symmetries: int = 1,
                  grasp_depth_m: float | None = None) -> tuple[PlannerModule, dict]:
    """A :class:`PlannerModule` and its metadata from a ``warpick-train`` checkpoint, or from several
    trained with one input and network config: an ensemble whose p is the mean of theirs
    (:class:`~warpick.model.GraspEnsemble`, at that many times the cost).

    The gripper image is drawn at the opening the training trials used, with the trained gripper's
    fingers (the checkpoint's ``warpick_gripper`` record, copied into the metadata). ``symmetries``:
    each p averaged over that many of a grasp-frame network's symmetries (:class:`PlannerModule`).
    The descent rule (metadata ``descent``) is the training trials' (recorded in the checkpoint;
    the defaults for a checkpoint that predates the record); ``grasp_depth_m`` [m] replaces its
    depth, for a robot that aims its finger tips deeper or shallower than the trials did.
    """
    paths = [Path(checkpoint)] if isinstance(checkpoint, (str, Path)) else [Path(c) for c in checkpoint]
    if not paths:
        raise WarpickError("no checkpoint given")
    loaded = [_load_checkpoint(p) for p in paths]
    net, features, net_config, gripper = loaded[0]
    for path, (_, other_features, other_net, other_gripper) in zip(paths[1:], loaded[1:]):
        for what, mine, theirs in (("input settings (features)", features.to_dict(), other_features.to_dict()),
                                   ("network config", net_config.to_dict(), other_net.to_dict()),
                                   ("gripper", gripper, other_gripper)):
            if mine != theirs:
                differing = sorted(k for k in set(mine) | set(theirs) if mine.get(k) != theirs.get(k))
                raise WarpickError(f"{path}: its {what} differ from {paths[0].name}'s ({', '.join(differing)}); "
                                   "an ensemble's networks must be trained alike")
    if len(loaded) > 1:
        net = GraspEnsemble([n for n, _, _, _ in loaded])
    opening_m = float(gripper["opening_m"])
    descent = dict(gripper.get("descent") or descent_rule())
    if grasp_depth_m is not None:
        from .gripper import Gripper

        check_grasp_depth(grasp_depth_m, Gripper.from_dict(gripper["gripper"], source="the checkpoint's gripper"))
        descent["grasp_depth_m"] = float(grasp_depth_m)
    if not empty_height_m > 0:
        raise WarpickError(f"empty_height_m must be > 0 m, got {empty_height_m}")
    planner = PlannerModule(net, features, grid, image_hw, opening_m, depth_range_m, empty_height_m=empty_height_m,
                            symmetries=symmetries, gripper=gripper["gripper"], descent=descent)
    metadata = {
        "format": FORMAT, "version": FORMAT_VERSION, "image_hw_px": list(image_hw),
        "pixel_size_m": features.pixel_size_m, "camera": planner_camera(image_hw, features.pixel_size_m),
        "floor_depth_m": features.floor_depth_m, "empty_height_m": empty_height_m, "despeckle": features.despeckle,
        "features": features.to_dict(), "net": net_config.to_dict(), "grid": asdict(grid), "opening_m": opening_m,
        "gripper": gripper["gripper"], "gripper_sha256": gripper["sha256"],
        "depth_range_m": list(depth_range_m), "descent": descent, "reprojection": reprojection_rule(),
        "scoring": "grasp_frame" if planner.grasp_frame else "whole_image" if planner.whole_image else "per_position",
        "lattice_px": planner.lattice_px,
        "symmetries": [[k, f] for k, f in zip(planner.sym_turns, planner.sym_flips)],
        "outputs": {"best": "[u_px, v_px, yaw_rad, p_success]", "scores": "[yaws, rows, cols]",
                    "grasps": "[N, 4] u, v, yaw, p", "status": {str(i): s for i, s in enumerate(STATUS)},
                    "top_height_m": "highest surface above the floor [m], NaN if the floor is unknown",
                    "descent_blockage_m": "with descent_check: [N] how far a surface the image shows rises into "
                                          "each candidate's descent [m] (> 0: blocked); else empty",
                    "grip_width_m": "with grip_check: [N] how far apart the closing fingers first meet the surface "
                                    "[m] (NaN: nothing met); else empty"},
        "grip_check": {"max_width_m": planner.max_grip_m},
        "checkpoint": paths[0].name if len(paths) == 1 else [p.name for p in paths],
        "ensemble": len(paths),
        "weights_sha256": weights_sha256(planner.weights), "weights_checksum": planner.expected_checksum,
    }
    metadata["config_sha256"] = hashlib.sha256(json.dumps(metadata, sort_keys=True, default=str).encode()).hexdigest()
    return planner, metadata


def _load_checkpoint(path: Path) -> tuple[GraspCNN, FeatureConfig, NetConfig, dict]:
    """A ``warpick-train`` checkpoint's network (weights loaded), input settings, network config and
    gripper record; refuses files that are not one, or whose weights fail their recorded hash."""
    try:
        saved = torch.load(path, map_location="cpu", weights_only=False)
    except FileNotFoundError:
        raise WarpickError(f"{path}: file not found") from None
    except Exception as exc:
        raise WarpickError(f"{path}: not a checkpoint torch can read ({type(exc).__name__})") from None
    if not isinstance(saved, dict) or "warpick_features" not in saved or "warpick_net" not in saved:
        raise WarpickError(f"{path}: not a warpick-train checkpoint (no warpick_features / warpick_net)")
    gripper = saved.get("warpick_gripper")
    if not isinstance(gripper, dict) or "opening_m" not in gripper:
        raise WarpickError(f"{path}: the checkpoint records no gripper (trained before grippers were recorded); "
                           "train it again")
    net_config = NetConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in saved["warpick_net"].items()})
    features = FeatureConfig.from_dict(saved["warpick_features"])
    net = GraspCNN(net_config)
    recorded = saved.get("warpick_weights_sha256")
    if recorded is not None and weights_sha256(checkpoint_weights(saved["state_dict"])) != recorded:
        raise WarpickError(f"{path}: the checkpoint's weights do not match the hash it recorded when saved: "
                           "the file is corrupted")
    net.load_state_dict({k[len("net."):]: v for k, v in saved["state_dict"].items() if k.startswith("net.")})
    return net, features, net_config, gripper


def reprojection_rule() -> dict:
    """How a pinhole image becomes the planner's map (:func:`warpick.sensor.reproject`), for ports of
    it (the C++ example): the depth-step rule of its surface and the hole filling."""
    from .sensor import MAX_EDGE_PX, MIN_STEP_M

    return {"max_edge_px": MAX_EDGE_PX, "min_step_m": MIN_STEP_M, "holes": "nearest seen cell (Euclidean)"}


def planner_camera(image_hw: tuple[int, int], pixel_size_m: float) -> dict:
    """The camera a planner reads, machine-readably: an orthographic top-down view, its size and
    pixel size, and the world directions of the image axes (``u`` columns, ``v`` rows) and of the view."""
    return {"kind": "orthographic", "height_px": int(image_hw[0]), "width_px": int(image_hw[1]),
            "pixel_size_m": pixel_size_m, "u_axis_world": [1.0, 0.0, 0.0], "v_axis_world": [0.0, -1.0, 0.0],
            "view_axis_world": [0.0, 0.0, -1.0]}


def export_planner(checkpoint: str | Path | Sequence[str | Path], out: str | Path, **kwargs) -> dict:
    """Script the planner of a checkpoint (or of an ensemble of several, :func:`build_planner`) and
    save it as a TorchScript file with its metadata."""
    planner, metadata = build_planner(checkpoint, **kwargs)
    scripted = torch.jit.script(planner)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    torch.jit.save(scripted, str(out), _extra_files={METADATA_FILE: json.dumps(metadata, indent=1, default=str)})
    return metadata
