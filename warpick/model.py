"""The paper's two-channel grasp CNN (Table I), a plain scriptable ``nn.Module``.

Two branches see the depth crop (1A, 2A) and the gripper image (1B, 2B): a 16×16 then an 8×8
convolution, 32 then 64 channels, each with ReLU and 2×2 max pooling. Their 64-channel maps are
concatenated (depth first) before conv 3 (5×5, 64) and conv 4 (3×3, 64), each with ReLU and 2×2
max pooling, then FC 1024 → 1024 → 2 with ReLU and dropout 0.5 after the first two.

**Strides and padding** (the paper's stated sizes follow from no single choice): conv 1 has
stride 2, the others stride 1, none is padded, pooling floors. A 250×250 input gives
118 → 59 (conv 1A/1B + pool; paper: 55), 52 → 26 (conv 2; paper 24), 22 → 11 (conv 3; paper
10) and 9 → 4 (conv 4; paper 4), so the last map is the paper's 4×4×64 = 1024 features.

Output: logits over (failure, success); ``success_probability`` is the softmax's second entry.
:data:`CPU_SMALL` is a scaled-down variant (125×125 inputs: the 250-pixel crop halved; narrower
layers) that shares the code.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F
from torch import nn


@dataclass(frozen=True)
class NetConfig:
    """Layer sizes of :class:`GraspCNN`; one entry per conv layer 1–4."""

    input_px: int = 250
    kernels: tuple[int, int, int, int] = (16, 8, 5, 3)
    strides: tuple[int, int, int, int] = (2, 1, 1, 1)
    paddings: tuple[int, int, int, int] = (0, 0, 0, 0)
    channels: tuple[int, int, int, int] = (32, 64, 64, 64)
    fc: int = 1024
    dropout: float = 0.5

    def to_dict(self) -> dict:
        return asdict(self)


PAPER = NetConfig()
CPU_SMALL = NetConfig(input_px=125, kernels=(8, 5, 3, 3), strides=(2, 1, 1, 1), paddings=(0, 0, 0, 1),
                      channels=(16, 32, 32, 32), fc=256)


def conv_output_px(size_px: int, kernel: int, stride: int, padding: int) -> int:
    """Side of a convolution's output followed by 2×2 max pooling (floors)."""
    return ((size_px + 2 * padding - kernel) // stride + 1) // 2


def _conv(c_in: int, c_out: int, k: int, s: int, p: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(c_in, c_out, k, stride=s, padding=p), nn.ReLU(), nn.MaxPool2d(2))


class GraspCNN(nn.Module):
    """Scores grasps: ``forward(depth [B,1,N,N], gripper [B,1,N,N]) -> logits [B, 2]``."""

    def __init__(self, config: NetConfig = PAPER):
        super().__init__()
        k, s, p, c = config.kernels, config.strides, config.paddings, config.channels
        self.config = config
        self.depth_branch = nn.Sequential(_conv(1, c[0], k[0], s[0], p[0]), _conv(c[0], c[1], k[1], s[1], p[1]))
        self.gripper_branch = nn.Sequential(_conv(1, c[0], k[0], s[0], p[0]), _conv(c[0], c[1], k[1], s[1], p[1]))
        self.trunk = nn.Sequential(_conv(2 * c[1], c[2], k[2], s[2], p[2]), _conv(c[2], c[3], k[3], s[3], p[3]))
        sizes = self.layer_sizes()
        if sizes[-1] < 1:
            raise ValueError(f"input of {config.input_px} px is too small for these layers (sizes {sizes})")
        self.head = nn.Sequential(
            nn.Flatten(),
            nn.Linear(c[3] * sizes[-1] ** 2, config.fc), nn.ReLU(), nn.Dropout(config.dropout),
            nn.Linear(config.fc, config.fc), nn.ReLU(), nn.Dropout(config.dropout),
            nn.Linear(config.fc, 2),
        )

    def layer_sizes(self) -> list[int]:
        """Side of each conv layer's pooled output for this config's input."""
        cfg, n, out = self.config, self.config.input_px, []
        for k, s, p in zip(cfg.kernels, cfg.strides, cfg.paddings):
            n = conv_output_px(n, k, s, p)
            out.append(n)
        return out

    def forward(self, depth: torch.Tensor, gripper: torch.Tensor) -> torch.Tensor:
        merged = torch.cat([self.depth_branch(depth), self.gripper_branch(gripper)], dim=1)
        return self.head(self.trunk(merged))

    @torch.jit.export
    def grid_logits(self, depth: torch.Tensor, gripper: torch.Tensor) -> torch.Tensor:
        """Logits of every (gripper image, depth crop) pair: [Y * P, 2], yaw-major.

        The same numbers as ``forward`` on all Y × P pairs (up to float summation order), with
        each branch run once per input rather than once per pair, and conv 3 split into its
        depth and gripper halves (its input is their concatenation), so each half also runs
        once per input; only pooling, conv 4 and the FC layers run per pair.
        """
        a = self.depth_branch(depth)  # [P, C, S, S]
        b = self.gripper_branch(gripper)  # [Y, C, S, S]
        block3 = self.trunk[0]
        conv3 = block3[0]
        c = a.shape[1]
        weight = conv3.weight
        za = F.conv2d(a, weight[:, :c], None, conv3.stride, conv3.padding)
        zb = F.conv2d(b, weight[:, c:], conv3.bias, conv3.stride, conv3.padding)
        z = (zb[:, None] + za[None]).flatten(0, 1)  # [Y * P, C3, S3, S3]
        z = block3[2](block3[1](z))  # ReLU, then pooling
        return self.head(self.trunk[1](z))

    def success_probability(self, depth: torch.Tensor, gripper: torch.Tensor) -> torch.Tensor:
        """p(success) [B] (the softmax's second entry)."""
        return torch.softmax(self.forward(depth, gripper), dim=1)[:, 1]
