"""Crop frames compared: the paper's (along the image's axes) against the grasp's, out of fold.

Run:  .venv/bin/python benchmarks/bench_crop_frame.py 'out/r/train-w*.mcap' ['out/r/test-w*.mcap' ...]
          [--folds 3] [--epochs 12] [--network cpu-small] [--lr 0.0005] [--dropout 0.5] [--top 16]
          [--source graspability] [--frames image grasp] [--train-share 1.0]
          [--extra 'out/r/train3-w*.mcap' ...] [--save-models DIR] [--scores-out scores.npz]

The shards' piles are split into ``--folds`` folds (seeded). For each frame (``FeatureConfig.frame``)
and fold, a model of ``configs/NETWORK.yaml`` (its model and data settings, ``--lr`` and ``--dropout`` over them;
the frame, epochs and seed the run's, at most the 4 symmetries that keep the closing axis in the grasp frame) trains on
the other folds' trials, failures subsampled to the successes, through warpick's own dataset and
Lightning module, and scores the fold's trials: every trial gets a score from a model that never
saw its pile (``--train-share S``: a seeded share S of the other folds' piles, for a learning
curve; ``--extra SHARDS``: every trial of these shards joins each fold's training set and none
is scored, so a curve's points share their scored piles). Each frame is scored twice by the same
models: on the crop as it is, and averaged over the symmetries it was trained with (``FRAME+symmetries``, test-time augmentation). Printed per
frame: the AUC over all trials, the balanced accuracy at 0.5, and per pile the success of the
trial the model scores highest among the pile's first ``--top`` trials aimed by ``--source`` (the
graspability index's proposals, in its order), beside the index's own first choice, each with its
95 % Wilson interval over piles. Then picks paired pile by pile, each pair with an exact two-sided
sign test on the piles where exactly one succeeds: the two frames' plain picks, and each frame's
averaged picks against its plain ones. ``--save-models DIR`` keeps each fold's model as
``DIR/FRAME-foldK.ckpt``, a checkpoint ``warpick export`` turns into a planner; ``--scores-out``
writes every scored trial's out-of-fold scores beside its pile, order, aim and label (``.npz``) for
analyses that need no retraining. Last line: one JSON object with the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
os.environ.setdefault("WARP_CACHE_PATH", str(ROOT / ".cache" / "warp"))


def out_of_fold_scores(table, folds: list[np.ndarray], frame: str, network: str, epochs: int, seed: int,
                       overrides: dict, *, train_share: float = 1.0, extra_piles=(), save_dir: Path | None = None
                       ) -> tuple[np.ndarray, np.ndarray]:
    """p(success) of every trial of the folds' piles from the model trained on the other folds'
    piles (and every ``extra_piles`` pile): of the crop as it is, and averaged over the symmetries
    the model was trained with (test-time augmentation). Trials of no fold keep score 0."""
    import lightning as L
    import torch
    from torch.utils.data import DataLoader

    from warpick.data import GraspDataset, balance, gripper_record
    from warpick.stats import roc_auc
    from warpick.features import FeatureConfig
    from warpick.train import GraspModule, training_config

    config = training_config(network)
    data = config.get("data", {})
    recorded_gripper = gripper_record(table)
    fingers = {k: recorded_gripper["gripper"][k] for k in ("finger_thickness_m", "finger_width_m")}
    features = FeatureConfig(crop_px=data.get("crop_px", 250), input_px=data.get("input_px", 250),
                             pixel_size_m=table.pixel_size_m, depth_scale_m=data.get("depth_scale_m", 0.05),
                             floor_depth_m=table.floor_depth_m, frame=frame, **fingers)
    augment = min(int(data.get("augment", 1)), len(features.symmetries))
    scored = np.concatenate(folds)
    scores, averaged = np.zeros(len(table.label)), np.zeros(len(table.label))
    for k, held in enumerate(folds):
        L.seed_everything(seed + k, verbose=False)
        test = np.flatnonzero(np.isin(table.pile, held))
        others = np.setdiff1d(scored, held)
        kept = np.random.default_rng(seed + k).permutation(others)[: max(1, round(train_share * len(others)))]
        kept = np.concatenate([kept, np.asarray(extra_piles, dtype=kept.dtype)])
        train = balance(np.flatnonzero(np.isin(table.pile, kept)), table.label, seed + k)
        module = GraspModule(**{**config.get("model", {}), **overrides, "input_px": features.input_px})
        loader = DataLoader(GraspDataset(table, train, features, augment=augment), batch_size=data.get("batch_size", 64),
                            shuffle=True, generator=torch.Generator().manual_seed(seed + k))
        trainer = L.Trainer(max_epochs=epochs, accelerator="cpu", devices=1, logger=False, enable_checkpointing=False,
                            enable_progress_bar=False, enable_model_summary=False)
        tick = time.perf_counter()
        trainer.fit(module, train_dataloaders=loader)
        if save_dir is not None:  # what warpick-train's data module would have given it
            module.features, module.gripper = features, recorded_gripper
            save_dir.mkdir(parents=True, exist_ok=True)
            trainer.save_checkpoint(save_dir / f"{frame}-fold{k}.ckpt")
        module.eval()
        with torch.no_grad():  # each trial's symmetries in a row, the identity first
            p = [torch.softmax(module(depth, gripper), dim=1)[:, 1]
                 for depth, gripper, _ in DataLoader(GraspDataset(table, test, features, augment=augment), batch_size=256)]
        p = torch.cat(p).numpy().reshape(len(test), augment)
        scores[test], averaged[test] = p[:, 0], p.mean(axis=1)
        print(f"{frame}: fold {k + 1}/{len(folds)} trained on {len(train)} trials in {time.perf_counter() - tick:.0f} s, "
              f"AUC {roc_auc(scores[test], table.label[test]):.3f} on its {len(test)}", flush=True)
    return scores, averaged


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("shards", nargs="+")
    parser.add_argument("--folds", type=int, default=3)
    parser.add_argument("--epochs", type=int, default=12)
    parser.add_argument("--network", default="cpu-small", help="a bundled training configuration (configs/NAME.yaml)")
    parser.add_argument("--top", type=int, default=16, help="a pile's first N aimed trials are its proposals (16)")
    parser.add_argument("--source", default="graspability", help="the grasp_source of the proposals")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--lr", type=float, default=None, help="learning rate (default: the configuration's)")
    parser.add_argument("--dropout", type=float, default=None, help="dropout (default: the configuration's)")
    parser.add_argument("--frames", nargs="+", choices=("image", "grasp"), default=["image", "grasp"],
                        help="the crop frames to train and score (both)")
    parser.add_argument("--train-share", type=float, default=1.0,
                        help="each fold's model trains on this seeded share of the other folds' piles (1): a learning curve")
    parser.add_argument("--extra", nargs="+", default=[],
                        help="shards whose trials join every fold's training set and are never scored")
    parser.add_argument("--save-models", type=Path, default=None, metavar="DIR",
                        help="keep each fold's model as DIR/FRAME-foldK.ckpt")
    parser.add_argument("--scores-out", type=Path, default=None, metavar="FILE",
                        help="write the scored trials' out-of-fold scores, piles, order, aims and labels (.npz)")
    args = parser.parse_args()
    if args.folds < 2:
        parser.error("--folds must be >= 2")
    if not 0.0 < args.train_share <= 1.0:
        parser.error(f"--train-share must be in (0, 1], got {args.train_share}")

    import torch

    from warpick.data import load_trials
    from warpick.errors import WarpickError
    from warpick.stats import roc_auc, sign_test_p, wilson_interval
    from warpick.log import expand_paths

    torch.set_num_threads(max(1, os.cpu_count() or 1))
    scored_files, extra_files = ({str(p) for p in expand_paths(g)} if g else set() for g in (args.shards, args.extra))
    if scored_files & extra_files:
        raise WarpickError(f"{', '.join(sorted(scored_files & extra_files))}: both scored and --extra; give a shard once")
    table = load_trials([*args.shards, *args.extra])
    from_scored = np.array([key.rsplit(":", 1)[0] in scored_files for key in table.pile_keys])
    piles, extra_piles = np.flatnonzero(from_scored), np.flatnonzero(~from_scored)
    rng = np.random.default_rng(args.seed)
    folds = np.array_split(rng.permutation(piles), args.folds)
    proposals = []  # per pile: its first --top aimed trials, in the order tried
    for pile in piles:
        aimed = np.flatnonzero((table.pile == pile) & (table.grasp_source == args.source))
        if len(aimed):
            proposals.append(aimed[np.argsort(table.trial_index[aimed], kind="stable")][: args.top])
    if not proposals:
        raise WarpickError(f"no trials aimed by {args.source!r} in {args.shards}")
    in_folds = np.isin(table.pile, piles)
    labels = table.label
    figures = {"shards": args.shards, "trials": int(in_folds.sum()), "successes": int(labels[in_folds].sum()), "piles": int(len(piles)),
               "extra": args.extra, "extra_trials": int((~in_folds).sum()), "extra_successes": int(labels[~in_folds].sum()),
               "folds": args.folds, "epochs": args.epochs, "network": args.network, "lr": args.lr, "dropout": args.dropout, "train_share": args.train_share, "proposal_piles": len(proposals),
               "proposals_per_pile": args.top, "source": args.source}
    first = [int(labels[s[0]]) for s in proposals]
    figures["index_first"] = {"successes": sum(first), "ci95": list(wilson_interval(sum(first), len(first)))}
    picks, all_scores = {}, {}
    overrides = {k: v for k, v in (("lr", args.lr), ("dropout", args.dropout)) if v is not None}
    for frame in args.frames:
        plain, averaged = out_of_fold_scores(table, folds, frame, args.network, args.epochs, args.seed, overrides,
                                             train_share=args.train_share, extra_piles=extra_piles,
                                             save_dir=args.save_models)
        for name, scores in ((frame, plain), (f"{frame}+symmetries", averaged)):
            picked = np.array([int(labels[s[np.argmax(scores[s])]]) for s in proposals])
            picks[name], all_scores[name] = picked, scores
            s, y = scores[in_folds], labels[in_folds]
            balanced = float(np.mean([((s > 0.5) == (y == 1))[y == c].mean() for c in (0, 1)]))
            figures[name] = {"auc": round(roc_auc(s, y), 3), "balanced_accuracy": round(balanced, 3),
                             "top_pick": {"successes": int(picked.sum()), "ci95": list(wilson_interval(int(picked.sum()), len(picked)))}}
    pairs = [(f"{f}+symmetries", f) for f in args.frames]
    if {"image", "grasp"} <= set(args.frames):
        pairs.insert(0, ("grasp", "image"))
    figures["paired"] = {}
    for a, b in pairs:
        wins, losses = int(((picks[a] == 1) & (picks[b] == 0)).sum()), int(((picks[a] == 0) & (picks[b] == 1)).sum())
        figures["paired"][f"{a} vs {b}"] = {"only_first": wins, "only_second": losses, "sign_test_p": sign_test_p(wins, losses, significant=3)}
    if args.scores_out is not None:
        args.scores_out.parent.mkdir(parents=True, exist_ok=True)
        rows = np.flatnonzero(in_folds)
        np.savez_compressed(args.scores_out, pile_key=np.array(table.pile_keys)[table.pile[rows]], pile=table.pile[rows],
                            trial_index=table.trial_index[rows], grasp_source=table.grasp_source[rows],
                            label=labels[rows], **{f"score_{name}": all_scores[name][rows] for name in picks})
    n = len(proposals)
    extra = f" and all {figures['extra_trials']} trials of {len(extra_piles)} --extra piles" if len(extra_piles) else ""
    print(f"{figures['trials']} trials on {len(piles)} piles, {args.folds} folds by pile (training on {args.train_share:g} of the "
          f"other folds' piles{extra}); {n} piles with {args.source} proposals")
    print(f"{'index first':36s} {sum(first):4d} / {n} = {sum(first) / n:.3f}")
    for name in picks:
        f = figures[name]
        k, (lo, hi) = f["top_pick"]["successes"], f["top_pick"]["ci95"]
        label = name.replace("+symmetries", " frame, symmetry-averaged") if "+" in name else f"{name} frame"
        print(f"{label:36s} {k:4d} / {n} = {k / n:.3f} ({lo:.2f}-{hi:.2f})  AUC {f['auc']:.3f}  "
              f"balanced accuracy {f['balanced_accuracy']:.3f}")
    for pair, f in figures["paired"].items():
        a, b = pair.split(" vs ")
        print(f"paired: {f['only_first']} piles only {a}'s pick succeeds, {f['only_second']} only {b}'s "
              f"(sign test p = {f['sign_test_p']})")
    print(json.dumps(figures))


if __name__ == "__main__":
    from warpick.errors import run_reporting_errors

    raise SystemExit(run_reporting_errors(main, prog=__file__.rsplit("/", 1)[-1]))
