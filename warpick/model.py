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


class MaxPool2(nn.Module):
    """2×2 max pooling with stride 2, flooring odd sides: ``nn.MaxPool2d(2)``'s numbers.

    In evaluation it is two strided maxima, which on the CPU is several times faster than
    ``max_pool2d`` on contiguous NCHW maps (8 ms against 1 ms for a 32 × 326 × 326 map here);
    in training ``max_pool2d``, whose backward pass is the faster one (625 against 422
    samples/s for the CPU-small network).
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.training:
            return F.max_pool2d(x, 2)
        h, w = x.shape[-2] // 2 * 2, x.shape[-1] // 2 * 2
        rows = torch.maximum(x[..., 0:h:2, :w], x[..., 1:h:2, :w])
        return torch.maximum(rows[..., 0::2], rows[..., 1::2])


def _conv(c_in: int, c_out: int, k: int, s: int, p: int) -> nn.Sequential:
    # Pooling before the ReLU gives the same numbers (both are monotone) on a quarter of the values.
    return nn.Sequential(nn.Conv2d(c_in, c_out, k, stride=s, padding=p), MaxPool2(), nn.ReLU())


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

    def branch_lattice_px(self) -> int:
        """Input pixels between neighbouring outputs of conv 3 run on a branch's maps (strides of
        conv 1–3 times the two poolings), or 0 if conv 1–3 are padded: crops whose corners lie on
        this lattice are slices of the branch and conv 3 run once over a larger image."""
        cfg = self.config
        if any(p != 0 for p in cfg.paddings[:3]):
            return 0
        return cfg.strides[0] * 2 * cfg.strides[1] * 2 * cfg.strides[2]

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
        za = self.conv3_depth(self.depth_branch(depth))
        zb = self.conv3_gripper(self.gripper_branch(gripper))
        return self.pair_logits(za, zb)

    @torch.jit.export
    def conv3_depth(self, a: torch.Tensor) -> torch.Tensor:
        """Conv 3's depth half on depth-branch maps (no bias): conv 3's input is the
        concatenation of the two branches, so its output is the sum of its two halves."""
        conv3 = self.trunk[0][0]
        return F.conv2d(a, conv3.weight[:, :a.shape[1]], None, conv3.stride, conv3.padding)

    @torch.jit.export
    def conv3_gripper(self, b: torch.Tensor) -> torch.Tensor:
        """Conv 3's gripper half (with the bias) on gripper-branch maps."""
        conv3 = self.trunk[0][0]
        return F.conv2d(b, conv3.weight[:, conv3.weight.shape[1] - b.shape[1]:], conv3.bias, conv3.stride,
                        conv3.padding)

    @torch.jit.export
    def pair_logits(self, za: torch.Tensor, zb: torch.Tensor) -> torch.Tensor:
        """Logits [Y * P, 2] (yaw-major) of every pair of conv-3 halves ``za`` [P] and ``zb`` [Y]."""
        block3 = self.trunk[0]
        z = (zb[:, None] + za[None]).flatten(0, 1)  # [Y * P, C3, S3, S3]
        z = block3[2](block3[1](z))  # pooling, then ReLU
        return self.head(self.trunk[1](z))

    def success_probability(self, depth: torch.Tensor, gripper: torch.Tensor) -> torch.Tensor:
        """p(success) [B] (the softmax's second entry)."""
        return torch.softmax(self.forward(depth, gripper), dim=1)[:, 1]


def _mixture_logits(logits: list[torch.Tensor]) -> torch.Tensor:
    """The log-probabilities of the equal mixture of the members' softmaxes (each [B, 2])."""
    p = torch.stack([torch.softmax(z, dim=1) for z in logits]).mean(dim=0)
    return torch.log(p.clamp_min(1e-30))


class GraspEnsemble(nn.Module):
    """Several trained :class:`GraspCNN` of one :class:`NetConfig` read as one network: its p(success)
    is the mean of theirs (a mixture; averaging trained networks lowers the variance of a score).

    It answers every call a planner makes of a :class:`GraspCNN` (``depth_branch``,
    ``gripper_branch``, ``conv3_depth``, ``conv3_gripper``, ``pair_logits``, ``forward``): the
    branch and conv-3 maps are the members' maps side by side along the channels, and the
    "logits" it returns are the mixture's log-probabilities, whose softmax is the mean of the
    members' softmaxes.
    """

    def __init__(self, nets: list[GraspCNN]):
        super().__init__()
        if len(nets) < 2:
            raise ValueError(f"an ensemble needs at least two networks, got {len(nets)}")
        if any(n.config != nets[0].config for n in nets[1:]):
            raise ValueError("the ensemble's networks must share one NetConfig")
        self.members = nn.ModuleList(nets)
        self.config = nets[0].config
        self.branch_channels = int(self.config.channels[1])
        self.conv3_channels = int(self.config.channels[2])

    def branch_lattice_px(self) -> int:
        return self.members[0].branch_lattice_px()

    @torch.jit.export
    def depth_branch(self, depth: torch.Tensor) -> torch.Tensor:
        return torch.cat([m.depth_branch(depth) for m in self.members], dim=1)

    @torch.jit.export
    def gripper_branch(self, gripper: torch.Tensor) -> torch.Tensor:
        return torch.cat([m.gripper_branch(gripper) for m in self.members], dim=1)

    @torch.jit.export
    def conv3_depth(self, a: torch.Tensor) -> torch.Tensor:
        c = self.branch_channels
        return torch.cat([m.conv3_depth(a[:, i * c:(i + 1) * c]) for i, m in enumerate(self.members)], dim=1)

    @torch.jit.export
    def conv3_gripper(self, b: torch.Tensor) -> torch.Tensor:
        c = self.branch_channels
        return torch.cat([m.conv3_gripper(b[:, i * c:(i + 1) * c]) for i, m in enumerate(self.members)], dim=1)

    @torch.jit.export
    def pair_logits(self, za: torch.Tensor, zb: torch.Tensor) -> torch.Tensor:
        c = self.conv3_channels
        return _mixture_logits([m.pair_logits(za[:, i * c:(i + 1) * c], zb[:, i * c:(i + 1) * c])
                                for i, m in enumerate(self.members)])

    def forward(self, depth: torch.Tensor, gripper: torch.Tensor) -> torch.Tensor:
        return _mixture_logits([m(depth, gripper) for m in self.members])

    def success_probability(self, depth: torch.Tensor, gripper: torch.Tensor) -> torch.Tensor:
        """p(success) [B]: the mean of the members'."""
        return torch.softmax(self.forward(depth, gripper), dim=1)[:, 1]
