"""The CNN's two input channels, in one place for training and the planner (vectorised torch).

- **Depth channel**: a ``crop_px`` square of the depth image centred on the grasp point (to the
  nearest pixel; NaN outside the image), resized to ``input_px`` (area averaging), then normalised relative to the
  crop's surface: ``h = (d - min(d)) / depth_scale_m``, clipped to ``[0, depth_clip]``, NaN (no
  return) as ``depth_clip``. 0 is the crop's highest point; larger is deeper.
- **Gripper channel**: an ``input_px`` square image of the gripper seen from above at the
  grasp's yaw: the segment between the fingers (``line_px`` wide) with the two finger
  rectangles at its ends, 1 inside and 0 outside.

Image frame: ``u`` right, ``v`` down, so a world yaw ``θ`` (closing axis ``(cos θ, sin θ)`` in
the world's xy) is the image angle ``-θ``. The gripper is symmetric under a half turn.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F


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
    finger_thickness_m: float = 0.008
    finger_width_m: float = 0.02
    line_px: float = 2.0

    @property
    def input_pixel_size_m(self) -> float:
        """Size of one network-input pixel [m]."""
        return self.pixel_size_m * self.crop_px / self.input_px

    def to_dict(self) -> dict:
        return asdict(self)


def depth_crops(depth_m: torch.Tensor, u_px: torch.Tensor, v_px: torch.Tensor, config: FeatureConfig) -> torch.Tensor:
    """Normalised depth channels [B, 1, input_px, input_px] around pixels (u, v) of one image [H, W].

    The crop's centre (``(crop_px - 1) / 2``, between pixels for an even size, as in the gripper
    image) is placed on the grasp point to the nearest pixel, within half a pixel; parts outside
    the image are NaN (then ``depth_clip``).
    """
    crop = config.crop_px
    h, w = depth_m.shape
    offsets = torch.arange(crop)
    rows = torch.round(v_px.double() - (crop - 1) / 2).long()[:, None] + offsets[None]  # [B, crop]
    cols = torch.round(u_px.double() - (crop - 1) / 2).long()[:, None] + offsets[None]
    crops = depth_m.float()[rows.clamp(0, h - 1)[:, :, None], cols.clamp(0, w - 1)[:, None, :]]
    outside = ((rows < 0) | (rows >= h))[:, :, None] | ((cols < 0) | (cols >= w))[:, None, :]
    crops = torch.where(outside, torch.full_like(crops, float("nan")), crops)
    return normalise_depth(crops[:, None], config)


def normalise_depth(crops_m: torch.Tensor, config: FeatureConfig) -> torch.Tensor:
    """Resize [B, 1, crop, crop] depth [m] to the input size and normalise (module docstring)."""
    x = crops_m.float()
    missing = torch.isnan(x)
    surface = torch.where(missing, torch.full_like(x, float("inf")), x).amin(dim=(-2, -1), keepdim=True)
    surface = torch.where(torch.isinf(surface), torch.zeros_like(surface), surface)
    h = ((x - surface) / config.depth_scale_m).clamp(0.0, config.depth_clip)
    h = torch.where(missing, torch.full_like(h, config.depth_clip), h)
    if config.input_px != config.crop_px:
        h = F.interpolate(h, size=(config.input_px, config.input_px), mode="area")
    return h


def gripper_images(yaw_rad: torch.Tensor, opening_m: torch.Tensor, config: FeatureConfig) -> torch.Tensor:
    """Gripper channels [B, 1, input_px, input_px] for world yaws [rad] and openings [m] ([B])."""
    n = config.input_px
    px = config.input_pixel_size_m
    centre = (n - 1) / 2.0
    coords = torch.arange(n, dtype=torch.float32) - centre
    vv, uu = torch.meshgrid(coords, coords, indexing="ij")
    phi = -yaw_rad.float()[:, None, None]  # image angle: v points down
    along = uu[None] * torch.cos(phi) + vv[None] * torch.sin(phi)
    across = -uu[None] * torch.sin(phi) + vv[None] * torch.cos(phi)
    half_open = (opening_m.float() / 2 / px)[:, None, None]
    thick = config.finger_thickness_m / px
    width = config.finger_width_m / px
    segment = (along.abs() <= half_open) & (across.abs() <= config.line_px / 2)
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
