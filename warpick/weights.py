"""Checksums of a network's weights: what a checkpoint and a planner record of them, so that a
corrupted file is refused instead of answered.

``warpick-train`` writes :func:`weights_sha256` of a checkpoint's network into it; export checks it
and records it, with :func:`weights_checksum` (scriptable: the TorchScript planner checks its own
weights with it, in Python and in C++), in the planner's metadata.
"""

from __future__ import annotations

import hashlib
from typing import List

import torch


def weights_checksum(tensors: List[torch.Tensor]) -> int:
    """An exact, order-fixed checksum of tensors' values (scriptable; -1 when a float is not finite).

    Floats are split into their exact mantissa and exponent (``frexp``), so the sum is integer
    arithmetic modulo a prime: the same on every machine, in Python and in C++, and changed by
    any flipped bit of a weight (but for one chance in two billion).
    """
    p = 2147483647  # a prime
    total = 0
    offset = 0
    for t in tensors:
        x = t.detach().flatten()
        if x.is_floating_point():
            if not bool(torch.isfinite(x).all()):
                return -1
            m, e = torch.frexp(x.double())
            w = (m * 9007199254740992.0).to(torch.int64) * 64 + e.to(torch.int64)  # mantissa * 2^53, exponent
        else:
            w = x.to(torch.int64)
        i = torch.arange(w.numel(), dtype=torch.int64) + offset
        term = ((w % p) * ((i * 2654435761) % 1000003 + 1)) % p
        total = (total + int(term.sum())) % p
        offset += w.numel()
    return total


def weights_sha256(tensors) -> str:
    """SHA-256 of tensors' raw bytes, in order (for checkpoints and the planner's metadata)."""
    h = hashlib.sha256()
    for t in tensors:
        h.update(t.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


def checkpoint_weights(state_dict: dict) -> list:
    """The network's tensors of a checkpoint's ``state_dict``, in name order (what its hash covers)."""
    return [state_dict[k] for k in sorted(state_dict) if k.startswith("net.")]
