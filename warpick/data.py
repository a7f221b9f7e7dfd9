"""Training data from MCAP shards: a ``LightningDataModule`` of (depth crop, gripper image, label).

- Reads one or many shards (paths or globs) with :func:`warpick.log.read_shards`; a truncated
  shard is used up to its last chunk, with a warning.
- Channels as in :mod:`warpick.features` (shared with the planner); label 1 = success.
- Split 90 % / 10 % **by pile** (no pile in both), seeded; the validation split doubles as the
  test split.
- Class balance as in the paper: failures subsampled to the number of successes in each split
  (``balance="subsample"``), or ``"weight"`` (keep all; :attr:`class_weights` for the loss),
  or ``"none"``.
- Augmentation (training only): each sample appears in ``augment`` of the 8 flips × quarter
  turns of its channels (identity first), the yaw turned with them (``augment=6`` grows the
  paper's 10,800 to 64,800); in the grasp frame (``crop_frame="grasp"``) of the 4 that keep the
  closing axis along the crop's columns.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Literal

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from .errors import WarpickError
from .features import FRAMES, FeatureConfig, augment_images, depth_crops, gripper_images, prepare_depth, rotate_yaw
from .log import expand_paths, read_shards


@dataclass
class TrialTable:
    """Every usable trial: which pile, where, how, and its label."""

    depths: list[torch.Tensor]
    """One depth image [H, W] (metres) per pile."""
    pile_keys: list[str]
    """Shard path + pile id, per pile."""
    pile: np.ndarray
    u_px: np.ndarray
    v_px: np.ndarray
    yaw_rad: np.ndarray
    opening_m: np.ndarray
    label: np.ndarray
    pixel_size_m: float
    floor_depth_m: float
    """The tray floor's depth in the images [m] (the camera's height above it)."""
    gripper: dict
    """The gripper the trials were run with (``Gripper.to_dict()`` of the run's config)."""
    trial_index: np.ndarray | None = None
    """Each trial's index within its pile (the order it was tried in)."""
    grasp_source: np.ndarray | None = None
    """What aimed each trial (``sampled`` or the simulation's policy; ``""`` when not logged)."""
    descent: dict | None = None
    """The finger-tip target rule the trials descended by (:func:`warpick.grasps.descent_rule` of
    the run's trial settings; a shard that predates a field takes its default)."""


def load_trials(paths) -> TrialTable:
    """Read every trial with its pile's depth from the shards; errors name the file."""
    from .grasps import descent_mismatch, descent_rule
    from .replay import logged_settings

    depths, keys, rows, sources, pixel_size, floor_depth, gripper = [], [], [], [], None, None, None
    descent, descent_from = None, None
    files = expand_paths(paths)
    for shard in read_shards(files):
        path = shard.path
        config = json.loads(shard.metadata.get("config", "{}"))
        shard_gripper = config.get("gripper", {})
        if gripper is None:
            gripper = shard_gripper
        elif shard_gripper != gripper:
            from .gripper import fields_sha256

            raise WarpickError(f"{path}: simulated with another gripper (sha256 {fields_sha256(shard_gripper)[:12]}) "
                               f"than the other shards (sha256 {fields_sha256(gripper)[:12]}); train on the shards of one gripper")
        trial, _ = logged_settings(config)
        if descent is None:
            descent, descent_from = descent_rule(trial), path
        else:
            mismatch = descent_mismatch(descent, descent_rule(trial))
            if mismatch:
                raise WarpickError(f"{path}: its trials aim the finger tips otherwise than {descent_from}'s "
                                   f"({mismatch}, that shard's against this one's); train on the shards of one "
                                   "descent rule")
        index = {}
        for pile_id, pile in shard.piles.items():
            info = pile.get("info")
            if info is None or "depth" not in pile:
                continue
            camera = info["camera"]
            if camera.get("kind") != "orthographic":
                raise WarpickError(f"{path}: pile {pile_id} has a {camera.get('kind')} camera; training reads "
                                   "orthographic depth")
            size = float(camera["pixel_size_m"])
            if pixel_size is None:
                pixel_size = size
            elif abs(size - pixel_size) > 1e-12:
                raise WarpickError(f"{path}: pixel size {size} m differs from the other shards' {pixel_size} m")
            floor = float(camera["position_m"][2])  # the floor's top face is z = 0
            if floor_depth is None:
                floor_depth = floor
            elif abs(floor - floor_depth) > 1e-9:
                raise WarpickError(f"{path}: pile {pile_id}'s camera is {floor} m above the floor, the other piles' "
                                   f"{floor_depth} m; train on images from one camera height")
            index[pile_id] = len(depths)
            depths.append(torch.from_numpy(pile["depth"]))
            keys.append(f"{path}:{pile_id}")
        for t in shard.trials:
            if t["pile_id"] in index:
                rows.append((index[t["pile_id"]], t["u_px"], t["v_px"], t["yaw_rad"], t["opening_m"], int(bool(t["success"])),
                             int(t.get("trial_index", -1))))
                sources.append(str(t.get("grasp_source", "")))
    if not rows:
        raise WarpickError(f"no trials with a depth image in {', '.join(map(str, files))}")
    arr = np.array(rows, dtype=np.float64)
    labels = arr[:, 5].astype(np.int64)
    if labels.min() == labels.max():
        only = "successes" if labels[0] else "failures"
        raise WarpickError(f"only {only} in {', '.join(map(str, files))}: training needs both classes")
    return TrialTable(depths, keys, arr[:, 0].astype(np.int64), arr[:, 1], arr[:, 2], arr[:, 3], arr[:, 4], labels,
                      float(pixel_size), float(floor_depth), gripper or {}, arr[:, 6].astype(np.int64), np.array(sources),
                      descent)


def gripper_record(table: TrialTable) -> dict:
    """What a trained network must know of the gripper: its fields, their hash, the one opening
    the trials used (the planner draws that opening; mixed openings are refused) and the trials'
    descent rule (``descent``: the planner's descent check and the closed loop use it)."""
    from .gripper import Gripper

    if not table.gripper:
        raise WarpickError("the shards record no gripper (simulated before grippers were recorded); simulate them again")
    gripper = Gripper.from_dict(table.gripper, source="the shards' gripper")
    openings = np.unique(np.round(table.opening_m, 6))
    if len(openings) != 1:
        raise WarpickError(f"the trials open the gripper {len(openings)} ways ({', '.join(f'{o:g}' for o in openings[:4])} m); "
                           "a planner draws one opening: simulate with one (opening_m in the gripper file)")
    record = {"gripper": gripper.to_dict(), "sha256": gripper.sha256(), "opening_m": float(openings[0])}
    if table.descent is not None:
        record["descent"] = dict(table.descent)
    return record


def split_by_pile(table: TrialTable, val_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Trial indices (train, val): whole piles go to one side, seeded."""
    piles = np.unique(table.pile)
    rng = np.random.default_rng(seed)
    rng.shuffle(piles)
    n_val = min(max(int(math.ceil(val_fraction * len(piles))), 1 if len(piles) > 1 else 0), len(piles) - 1)
    val_piles = set(piles[:n_val].tolist())
    in_val = np.array([p in val_piles for p in table.pile])
    return np.flatnonzero(~in_val), np.flatnonzero(in_val)


def balance(indices: np.ndarray, labels: np.ndarray, seed: int) -> np.ndarray:
    """Subsample the larger class to the size of the smaller (the paper: failures to successes)."""
    successes = int((labels[indices] == 1).sum())
    return per_class(indices, labels, min(successes, len(indices) - successes), seed)


def cap_per_class(indices: np.ndarray, labels: np.ndarray, cap: int, seed: int) -> np.ndarray:
    """At most ``cap`` of each class of ``indices``, drawn seeded (a class with fewer keeps them all)."""
    rng = np.random.default_rng(seed)
    return np.sort(np.concatenate([rng.permutation(indices[labels[indices] == c])[:cap] for c in (0, 1)]))


def per_class(indices: np.ndarray, labels: np.ndarray, count: int, seed: int) -> np.ndarray:
    """``count`` successes and ``count`` failures drawn from ``indices``."""
    rng = np.random.default_rng(seed)
    pos, neg = indices[labels[indices] == 1], indices[labels[indices] == 0]
    if min(len(pos), len(neg)) < count:
        raise WarpickError(f"the test shards have {len(pos)} successes and {len(neg)} failures; "
                           f"{count} of each were asked for (test_per_class)")
    return np.sort(np.concatenate([rng.permutation(pos)[:count], rng.permutation(neg)[:count]]))


class GraspDataset(Dataset):
    """(depth [1, N, N], gripper [1, N, N], label) per (trial, symmetry) pair."""

    def __init__(self, table: TrialTable, indices: np.ndarray, features: FeatureConfig, *, augment: int = 1):
        self.table, self.indices, self.features = table, np.asarray(indices), features
        symmetries = features.symmetries
        self.symmetries = symmetries[: max(1, min(int(augment), len(symmetries)))]
        self._prepared: dict[int, torch.Tensor] = {}
        """Each pile's image as crops are cut from it (despeckled once, on first use)."""

    def __len__(self) -> int:
        return len(self.indices) * len(self.symmetries)

    def __getitem__(self, item: int):
        i = int(self.indices[item // len(self.symmetries)])
        turns, flip = self.symmetries[item % len(self.symmetries)]
        t = self.table
        pile = int(t.pile[i])
        if pile not in self._prepared:
            self._prepared[pile] = prepare_depth(t.depths[pile], self.features)
        yaw = torch.tensor([t.yaw_rad[i]], dtype=torch.float32)
        depth = depth_crops(self._prepared[pile], torch.tensor([t.u_px[i]]), torch.tensor([t.v_px[i]]), self.features,
                            yaw_rad=yaw, prepared=True)[0]
        gripper = gripper_images(rotate_yaw(yaw, turns, flip), torch.tensor([t.opening_m[i]]), self.features)[0]
        return augment_images(depth, turns, flip), gripper, torch.tensor(t.label[i])


class GraspDataModule(L.LightningDataModule):
    """Trials of MCAP shards as training batches (see the module docstring).

    Args:
        paths: shard paths or glob patterns.
        batch_size: samples per batch.
        val_fraction: share of piles held out for validation (and test).
        seed: seed of the split and of the class balancing.
        balance: ``subsample`` (the paper), ``weight`` or ``none``.
        augment: how many of the 8 flips × quarter turns each training sample appears in (1-8).
        crop_px: depth crop side in source pixels; input_px: side the network sees.
        depth_scale_m: depth normalisation scale [m].
        depth_reference: ``image`` (height 0 at the image's highest point; the planner's fast path)
            or ``crop`` (at the crop's).
        despeckle: run the 3 × 3 median over each depth image first (:mod:`warpick.features`; the
            planner then does the same).
        crop_frame: ``image`` (the paper's crops along the image's axes) or ``grasp`` (crops in
            each grasp's frame; at most 4 symmetries augment them; ``FeatureConfig.frame``).
        num_workers: DataLoader worker processes.
        test_paths: shards of fresh piles for ``test`` (balanced as ``balance`` says); without
            them ``test`` uses the validation piles.
        test_per_class: with ``test_paths``, test on this many successes and as many failures
            (the paper: 600 + 600); an error if the shards have fewer.
        max_per_class: train on at most this many trials of each class (after ``balance``; seeded),
            which bounds an epoch's time on a large data set.
    """

    def __init__(
        self,
        paths: list[str],
        batch_size: int = 32,
        val_fraction: float = 0.1,
        seed: int = 0,
        balance: Literal["subsample", "weight", "none"] = "subsample",
        augment: int = 1,
        crop_px: int = 250,
        input_px: int = 250,
        depth_scale_m: float = 0.05,
        depth_reference: Literal["image", "crop"] = "image",
        despeckle: bool = True,
        crop_frame: Literal["image", "grasp"] = "image",
        num_workers: int = 0,
        test_paths: list[str] | None = None,
        test_per_class: int | None = None,
        max_per_class: int | None = None,
    ):
        super().__init__()
        if not paths:
            raise WarpickError("no MCAP files given (--data.paths)")
        if not 1 <= augment <= 8:
            raise WarpickError(f"augment must be 1..8 (symmetries per sample), got {augment}")
        if max_per_class is not None and max_per_class < 1:
            raise WarpickError(f"max_per_class must be >= 1 (or unset), got {max_per_class}")
        if crop_frame not in FRAMES:
            raise WarpickError(f"crop_frame must be one of {', '.join(FRAMES)}, got {crop_frame!r}")
        if crop_frame == "grasp" and augment > 4:
            raise WarpickError(f"grasp-frame crops have 4 symmetries that keep the closing axis; augment must be 1..4, "
                               f"got {augment}")
        self.save_hyperparameters()
        self.table: TrialTable | None = None
        self.features: FeatureConfig | None = None
        self.gripper: dict | None = None
        """The trials' gripper (:func:`gripper_record`), saved in the checkpoint."""
        self.class_weights: torch.Tensor | None = None

    def setup(self, stage: str | None = None) -> None:
        if self.table is not None:
            return
        h = self.hparams
        self.table = load_trials(h.paths)
        self.gripper = gripper_record(self.table)
        fingers = {k: self.gripper["gripper"][k] for k in ("finger_thickness_m", "finger_width_m")}
        self.features = FeatureConfig(crop_px=h.crop_px, input_px=h.input_px, pixel_size_m=self.table.pixel_size_m,
                                      depth_scale_m=h.depth_scale_m, depth_reference=h.depth_reference,
                                      despeckle=h.despeckle, floor_depth_m=self.table.floor_depth_m, frame=h.crop_frame,
                                      **fingers)
        train, val = split_by_pile(self.table, h.val_fraction, h.seed)
        if h.balance == "subsample":
            train, val = balance(train, self.table.label, h.seed), balance(val, self.table.label, h.seed + 1)
        if h.max_per_class is not None:
            train = cap_per_class(train, self.table.label, h.max_per_class, h.seed + 3)
        if h.balance == "weight":
            counts = np.bincount(self.table.label[train], minlength=2).astype(np.float64)
            self.class_weights = torch.tensor(counts.sum() / (2 * np.maximum(counts, 1)), dtype=torch.float32)
        if len(train) == 0:
            raise WarpickError("no training samples after the split and class balance; give more piles")
        self.train_indices, self.val_indices = train, val
        self.test_table, self.test_indices = self.table, val
        if h.test_paths:
            from .grasps import descent_mismatch, descent_rule

            self.test_table = load_trials(h.test_paths)
            tested = gripper_record(self.test_table)
            if tested["sha256"] != self.gripper["sha256"]:
                raise WarpickError("the test shards were simulated with another gripper than the training shards")
            mismatch = descent_mismatch(tested.get("descent") or descent_rule(),  # none recorded: the defaults
                                        self.gripper.get("descent") or descent_rule())
            if mismatch:
                raise WarpickError(f"the test shards' trials aim the finger tips otherwise than the training shards' "
                                   f"({mismatch}, the test shards' against the training shards')")
            everything = np.arange(len(self.test_table.label))
            self.test_indices = balance(everything, self.test_table.label, h.seed + 2) if h.balance == "subsample" else everything
            if h.test_per_class:
                self.test_indices = per_class(everything, self.test_table.label, h.test_per_class, h.seed + 2)
            ids = lambda table: {key.rsplit(":", 1)[1] for key in table.pile_keys}  # noqa: E731 (run seed-index)
            held_in = ids(self.table) & ids(self.test_table)
            if held_in:
                raise WarpickError(f"{len(held_in)} test piles are also training piles (e.g. pile {sorted(held_in)[0]}); "
                                   "simulate the test set with another --seed")

    def _loader(self, indices, *, augment: int, shuffle: bool, table: TrialTable | None = None) -> DataLoader:
        dataset = GraspDataset(self.table if table is None else table, indices, self.features, augment=augment)
        return DataLoader(dataset, batch_size=self.hparams.batch_size, shuffle=shuffle,
                          num_workers=self.hparams.num_workers, generator=torch.Generator().manual_seed(self.hparams.seed))

    def train_dataloader(self) -> DataLoader:
        return self._loader(self.train_indices, augment=self.hparams.augment, shuffle=True)

    def val_dataloader(self) -> DataLoader:
        return self._loader(self.val_indices, augment=1, shuffle=False)

    def test_dataloader(self) -> DataLoader:
        return self._loader(self.test_indices, augment=1, shuffle=False, table=self.test_table)

    def pile_keys(self, indices: np.ndarray) -> set[str]:
        """The piles (shard:pile id) behind trial indices."""
        return {self.table.pile_keys[self.table.pile[i]] for i in indices}
