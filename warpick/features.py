"""The CNN's two input channels, in one place for training and the planner (vectorised torch).

- **Despeckling**: the whole depth image first goes through a 3 × 3 median (``despeckle``, the
  default), NaN counted as farther than anything: a stray pixel, or any cluster of fewer than five
  in a 3 × 3 window, cannot move a height, a crop or the reference, the way real sensors' flying
  pixels would. Training and the planner run the same :func:`despeckled_m`.
- **Depth channel**: a ``crop_px`` square of the depth image centred on the grasp point (to the
  nearest pixel; NaN outside the image), normalised as ``h = (d - d_ref) / depth_scale_m``,
  clipped to ``[0, depth_clip]``, NaN (no return) as ``depth_clip``, then resized to
  ``input_px`` (area averaging). ``d_ref`` is the highest point (smallest depth) of the whole
  image (``depth_reference="image"``, the default) or of the crop (``"crop"``); larger is deeper.
  With the image's reference the normalisation is the same for every crop, so the planner can run
  the depth branch once over the whole image; with the crop's, each crop is invariant to its
  height in the pile.
- **Gripper channel**: an ``input_px`` square image of the gripper seen from above at the
  grasp's yaw: the segment between the fingers (``line_px`` wide) with the two finger
  rectangles at its ends, 1 inside and 0 outside.
- **Frame** (``frame``): ``image`` (the paper's) cuts the crop along the image's axes and draws
  the gripper at its yaw; ``grasp`` cuts it in the gripper's frame, its columns along the closing
  axis (each crop pixel the nearest image pixel of the rotated square, turned about the crop's
  centre; the same crop as ``image`` at yaw 0), and draws the gripper at yaw 0, so the network
  never has to learn how a grasp's yaw relates to the depth under it (as grasp-quality networks
  that align the image with the grasp axis do). Only the four symmetries that keep the closing
  axis along the columns augment it (:data:`GRASP_FRAME_SYMMETRIES`).

Image frame: ``u`` right, ``v`` down, so a world yaw ``θ`` (closing axis ``(cos θ, sin θ)`` in
the world's xy) is the image angle ``-θ``. The gripper is symmetric under a half turn.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Optional

import torch
import torch.nn.functional as F

from .errors import WarpickError
from .gripper import Gripper

DEPTH_REFERENCES = ("image", "crop")
FRAMES = ("image", "grasp")
DIHEDRAL = [(k, flip) for flip in (False, True) for k in range(4)]
"""The 8 image symmetries as (quarter turns, left-right flip); identity first."""
GRASP_FRAME_SYMMETRIES = [(0, False), (2, False), (0, True), (2, True)]
"""The symmetries of a grasp-frame crop that keep the closing axis along its columns; identity first."""


@dataclass(frozen=True)
class FeatureConfig:
    """How trials become network inputs; stored with every trained model."""

    crop_px: int = 250
    """Side of the depth crop in source-image pixels."""
    input_px: int = 250
    """Side of both channels as the network sees them."""
    pixel_size_m: float = 0.0005
    """Source-image pixel size [m] (orthographic camera)."""
    depth_scale_m: float = 0.05
    depth_clip: float = 2.0
    finger_thickness_m: float = Gripper.finger_thickness_m
    """The trained gripper's finger size along the closing axis [m] (:class:`~warpick.gripper.Gripper`)."""
    finger_width_m: float = Gripper.finger_width_m
    """And across it [m]."""
    line_px: float = 2.0
    depth_reference: str = "image"
    """``image`` or ``crop``: whose highest point is height 0 (module docstring)."""
    despeckle: bool = True
    """Run the 3 × 3 median over the depth image first (module docstring)."""
    floor_depth_m: float | None = None
    """The tray floor's depth in the training images [m] (the camera's height above it), when known:
    the planner calls a tray with nothing above it empty."""
    frame: str = "image"
    """``image`` or ``grasp``: the crop along the image's axes or the gripper's (module docstring)."""

    def __post_init__(self):
        if self.depth_reference not in DEPTH_REFERENCES:
            raise WarpickError(f"depth_reference must be one of {', '.join(DEPTH_REFERENCES)}, got {self.depth_reference!r}")
        if self.frame not in FRAMES:
            raise WarpickError(f"frame must be one of {', '.join(FRAMES)}, got {self.frame!r}")

    @property
    def symmetries(self) -> list[tuple[int, bool]]:
        """The (quarter turns, flip) that augment this frame's channels, identity first."""
        return GRASP_FRAME_SYMMETRIES if self.frame == "grasp" else DIHEDRAL

    @classmethod
    def from_dict(cls, saved: dict) -> FeatureConfig:
        """From :meth:`to_dict`; settings saved before ``depth_reference`` existed used ``crop``, before
        ``despeckle`` none, before ``frame`` the image's."""
        return cls(**{"depth_reference": "crop", "despeckle": False, **saved})

    @property
    def input_pixel_size_m(self) -> float:
        """Size of one network-input pixel [m]."""
        return self.pixel_size_m * self.crop_px / self.input_px

    def to_dict(self) -> dict:
        return asdict(self)


def depth_crops(depth_m: torch.Tensor, u_px: torch.Tensor, v_px: torch.Tensor, config: FeatureConfig, *,
                yaw_rad: torch.Tensor | None = None, prepared: bool = False) -> torch.Tensor:
    """Normalised depth channels [B, 1, input_px, input_px] around pixels (u, v) of one image [H, W] [m].

    The crop's centre (``(crop_px - 1) / 2``, between pixels for an even size, as in the gripper
    image) is placed on the grasp point to the nearest pixel, within half a pixel; parts outside
    the image are NaN (then ``depth_clip``). ``yaw_rad`` [B] (world yaws [rad]): the grasps',
    needed in the ``grasp`` frame. ``prepared``: the image already went through
    :func:`prepare_depth` (so many crops of one image despeckle it once).
    """
    if config.frame == "grasp" and yaw_rad is None:
        raise WarpickError("grasp-frame crops need the grasps' yaws (yaw_rad)")
    image = depth_m if prepared else prepare_depth(depth_m, config)
    return crop_and_normalise(image, u_px, v_px, config.crop_px, config.input_px, config.depth_scale_m,
                              config.depth_clip, config.depth_reference == "image",
                              yaw_rad if config.frame == "grasp" else None)


def prepare_depth(depth_m: torch.Tensor, config: FeatureConfig) -> torch.Tensor:
    """The depth image [H, W] [m] as crops are cut from it: despeckled when ``config.despeckle``."""
    return despeckled_m(depth_m) if config.despeckle else depth_m.float()


def normalise_depth(crops_m: torch.Tensor, config: FeatureConfig) -> torch.Tensor:
    """Normalise [B, 1, crop, crop] depth [m] relative to each crop's highest point and resize to
    the input size (module docstring; ``depth_reference="crop"``)."""
    return _normalise(crops_m, config.input_px, config.depth_scale_m, config.depth_clip)


def gripper_images(yaw_rad: torch.Tensor, opening_m: torch.Tensor, config: FeatureConfig) -> torch.Tensor:
    """Gripper channels [B, 1, input_px, input_px] for world yaws [rad] and openings [m] ([B]); in
    the ``grasp`` frame every gripper is drawn at yaw 0."""
    if config.frame == "grasp":
        yaw_rad = torch.zeros_like(yaw_rad)
    return draw_grippers(yaw_rad, opening_m, config.input_px, config.input_pixel_size_m, config.finger_thickness_m,
                         config.finger_width_m, config.line_px)


# The scriptable kernels of the functions above (plain arguments, so the planner's TorchScript
# artefact runs the very same code).


@torch.jit.script
def despeckled_m(depth_m: torch.Tensor) -> torch.Tensor:
    """The 3 × 3 median of a depth image [H, W] [m], edges replicated, NaN (no return) counted as
    farther than any depth: NaN where five or more of the nine are NaN."""
    h, w = depth_m.shape[0], depth_m.shape[1]
    x = depth_m.float()
    x = torch.where(torch.isnan(x), torch.full_like(x, float("inf")), x)
    padded = F.pad(x[None, None], [1, 1, 1, 1], mode="replicate")[0, 0]
    v = [padded[k // 3:k // 3 + h, k % 3:k % 3 + w] for k in range(9)]
    # Paeth's 19 exchanges: the median of the nine ends in v[4].
    for a, b in [(1, 2), (4, 5), (7, 8), (0, 1), (3, 4), (6, 7), (1, 2), (4, 5), (7, 8), (0, 3), (5, 8), (4, 7),
                 (3, 6), (1, 4), (2, 5), (4, 7), (4, 2), (6, 4), (4, 2)]:
        lo, hi = torch.minimum(v[a], v[b]), torch.maximum(v[a], v[b])
        v[a] = lo
        v[b] = hi
    m = v[4]
    return torch.where(torch.isinf(m), torch.full_like(m, float("nan")), m)


@torch.jit.script
def surface_m(depth_m: torch.Tensor) -> torch.Tensor:
    """The smallest depth [m] over the last two dims, ignoring NaN (0 if all are NaN); keeps dims."""
    x = depth_m.float()
    surface = torch.where(torch.isnan(x), torch.full_like(x, float("inf")), x).amin(dim=(-2, -1), keepdim=True)
    return torch.where(torch.isinf(surface), torch.zeros_like(surface), surface)


@torch.jit.script
def heights_below(depth_m: torch.Tensor, surface: torch.Tensor, depth_scale_m: float, depth_clip: float) -> torch.Tensor:
    """``(d - surface) / depth_scale_m`` clipped to ``[0, depth_clip]``, NaN as ``depth_clip``."""
    x = depth_m.float()
    h = ((x - surface) / depth_scale_m).clamp(0.0, depth_clip)
    return torch.where(torch.isnan(x), torch.full_like(h, depth_clip), h)


@torch.jit.script
def heights(depth_m: torch.Tensor, depth_scale_m: float, depth_clip: float) -> torch.Tensor:
    """Depth [m] (NaN: no return) as heights below its highest point over its last two dims."""
    return heights_below(depth_m, surface_m(depth_m), depth_scale_m, depth_clip)


@torch.jit.script
def _resize(h: torch.Tensor, input_px: int) -> torch.Tensor:
    if input_px != h.shape[-1]:
        h = F.interpolate(h, size=[input_px, input_px], mode="area")
    return h


@torch.jit.script
def _normalise(crops_m: torch.Tensor, input_px: int, depth_scale_m: float, depth_clip: float) -> torch.Tensor:
    return _resize(heights(crops_m, depth_scale_m, depth_clip), input_px)


@torch.jit.script
def crop_corners_px(u_px: torch.Tensor, v_px: torch.Tensor, crop_px: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(row, column) [px] of the top-left pixel of the crops centred on (u, v)."""
    rows = torch.round(v_px.double() - (crop_px - 1) / 2).long()
    cols = torch.round(u_px.double() - (crop_px - 1) / 2).long()
    return rows, cols


@torch.jit.script
def crop_and_normalise(depth_m: torch.Tensor, u_px: torch.Tensor, v_px: torch.Tensor, crop_px: int, input_px: int,
                       depth_scale_m: float, depth_clip: float, image_reference: bool = True,
                       yaw_rad: Optional[torch.Tensor] = None) -> torch.Tensor:
    """:func:`depth_crops` on plain arguments: along the image's axes, or with ``yaw_rad`` [B]
    (world yaws [rad]) in each grasp's frame."""
    h, w = depth_m.shape[0], depth_m.shape[1]
    offsets = torch.arange(crop_px, device=depth_m.device)
    top, left = crop_corners_px(u_px, v_px, crop_px)
    if yaw_rad is None:
        rows = (top[:, None] + offsets[None])[:, :, None]  # [B, crop, 1]
        cols = (left[:, None] + offsets[None])[:, None, :]  # [B, 1, crop]
    else:
        # The square turned about the snapped centre: its columns along the closing axis, whose image
        # angle is -yaw (v points down); at yaw 0 exactly the image-frame crop.
        half = (crop_px - 1) / 2.0
        o = offsets.double() - half
        phi = -yaw_rad.double()[:, None, None]
        along, across = o[None, None, :], o[None, :, None]
        u = left.double()[:, None, None] + half + along * torch.cos(phi) - across * torch.sin(phi)
        v = top.double()[:, None, None] + half + along * torch.sin(phi) + across * torch.cos(phi)
        rows, cols = torch.floor(v + 0.5).long(), torch.floor(u + 0.5).long()  # [B, crop, crop]
    outside = (rows < 0) | (rows >= h) | (cols < 0) | (cols >= w)
    crops = depth_m.float()[rows.clamp(0, h - 1), cols.clamp(0, w - 1)]
    crops = torch.where(outside, torch.full_like(crops, float("nan")), crops)[:, None]  # outside: no return
    surface = surface_m(depth_m) if image_reference else surface_m(crops)
    return _resize(heights_below(crops, surface, depth_scale_m, depth_clip), input_px)


@torch.jit.script
def draw_grippers(yaw_rad: torch.Tensor, opening_m: torch.Tensor, input_px: int, input_pixel_size_m: float,
                  finger_thickness_m: float, finger_width_m: float, line_px: float) -> torch.Tensor:
    n = input_px
    centre = (n - 1) / 2.0
    coords = torch.arange(n, dtype=torch.float32, device=yaw_rad.device) - centre
    grid = torch.meshgrid([coords, coords], indexing="ij")
    vv, uu = grid[0], grid[1]
    phi = -yaw_rad.float()[:, None, None]  # image angle: v points down
    along = uu[None] * torch.cos(phi) + vv[None] * torch.sin(phi)
    across = -uu[None] * torch.sin(phi) + vv[None] * torch.cos(phi)
    half_open = (opening_m.float() / 2 / input_pixel_size_m)[:, None, None]
    thick = finger_thickness_m / input_pixel_size_m
    width = finger_width_m / input_pixel_size_m
    segment = (along.abs() <= half_open) & (across.abs() <= line_px / 2)
    fingers = ((along.abs() - half_open - thick / 2).abs() <= thick / 2) & (across.abs() <= width / 2)
    return (segment | fingers).float()[:, None]


def rotate_yaw(yaw_rad: torch.Tensor, quarter_turns: int, flip: bool) -> torch.Tensor:
    """The world yaw after the image is flipped left-right (first) and turned ``quarter_turns``.

    Matches :func:`augment_images` on the channels: a flip mirrors the closing axis
    (``θ -> π - θ``), each quarter turn of ``torch.rot90`` adds ``π/2``; yaws are reduced to
    ``[0, π)`` since the gripper is symmetric under a half turn.
    """
    yaw = math.pi - yaw_rad if flip else yaw_rad
    return torch.remainder(yaw + quarter_turns * math.pi / 2, math.pi)


def augment_images(images: torch.Tensor, quarter_turns: int, flip: bool) -> torch.Tensor:
    """Flip left-right (first), then turn by ``quarter_turns`` × 90°: [..., H, W] channels."""
    if flip:
        images = torch.flip(images, dims=(-1,))
    return torch.rot90(images, k=quarter_turns, dims=(-2, -1))
