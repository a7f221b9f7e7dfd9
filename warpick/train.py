"""Training the grasp CNN with PyTorch Lightning; the ``warpick-train`` LightningCLI.

``warpick-train fit --config configs/paper.yaml --data.paths '[runs/*.mcap]'
--data.test_paths '[heldout/*.mcap]'`` trains, then tests the best checkpoint on the held-out
shards (Table II); ``warpick-train test --config ... --ckpt_path FILE`` tests a checkpoint. Cross-entropy over (failure, success),
Adam or SGD with an optional cosine or step schedule. Metrics at p(success) > 0.5: accuracy,
precision, recall, F1, confusion matrix, calibration error. The feature settings (crop,
normalisation, pixel size, gripper geometry) travel in the checkpoint under ``warpick_features``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Literal

import lightning as L
import numpy as np
import torch
import torchmetrics
from torch import nn

from .errors import WarpickError, run_reporting_errors
from .features import FeatureConfig
from .model import GraspCNN, NetConfig

PAPER_TABLE_II = {"TP": 436, "FP": 134, "FN": 164, "TN": 466, "precision": 0.765, "recall": 0.727, "F": 0.745}


def _metrics(prefix: str) -> torchmetrics.MetricCollection:
    return torchmetrics.MetricCollection(
        {
            "accuracy": torchmetrics.classification.BinaryAccuracy(),
            "precision": torchmetrics.classification.BinaryPrecision(),
            "recall": torchmetrics.classification.BinaryRecall(),
            "f1": torchmetrics.classification.BinaryF1Score(),
            "calibration_error": torchmetrics.classification.BinaryCalibrationError(n_bins=10),
        },
        prefix=prefix,
    )


class GraspModule(L.LightningModule):
    """The grasp CNN with its loss, optimiser, schedule and metrics.

    Args:
        input_px, kernels, strides, paddings, channels, fc, dropout: the network (:class:`NetConfig`;
            ``input_px`` is linked from the data module by the CLI).
        lr: learning rate; weight_decay: L2 penalty.
        optimizer: ``adam`` or ``sgd`` (with ``momentum``).
        scheduler: ``none``, ``cosine`` (over ``max_epochs`` of the trainer) or ``step``
            (``step_size`` epochs, factor ``gamma``).
    """

    def __init__(
        self,
        input_px: int = 250,
        kernels: tuple[int, int, int, int] = (16, 8, 5, 3),
        strides: tuple[int, int, int, int] = (2, 1, 1, 1),
        paddings: tuple[int, int, int, int] = (0, 0, 0, 0),
        channels: tuple[int, int, int, int] = (32, 64, 64, 64),
        fc: int = 1024,
        dropout: float = 0.5,
        lr: float = 1e-3,
        weight_decay: float = 0.0,
        optimizer: Literal["adam", "sgd"] = "adam",
        momentum: float = 0.9,
        scheduler: Literal["none", "cosine", "step"] = "none",
        step_size: int = 10,
        gamma: float = 0.5,
    ):
        super().__init__()
        self.save_hyperparameters()
        self.net_config = NetConfig(input_px, tuple(kernels), tuple(strides), tuple(paddings), tuple(channels), fc,
                                    dropout)
        self.net = GraspCNN(self.net_config)
        self.loss = nn.CrossEntropyLoss()
        self.train_metrics = _metrics("train/")
        self.val_metrics = _metrics("val/")
        self.test_metrics = _metrics("test/")
        self.features: FeatureConfig | None = None
        self.gripper: dict | None = None
        """The trials' gripper and opening (:func:`warpick.data.gripper_record`)."""

    def forward(self, depth: torch.Tensor, gripper: torch.Tensor) -> torch.Tensor:
        return self.net(depth, gripper)

    def setup(self, stage: str) -> None:
        datamodule = getattr(self.trainer, "datamodule", None)
        if datamodule is not None and getattr(datamodule, "features", None) is not None:
            self.features = datamodule.features
            self.gripper = datamodule.gripper
            if datamodule.class_weights is not None:
                self.loss = nn.CrossEntropyLoss(weight=datamodule.class_weights.to(self.device))

    def _step(self, batch, metrics: torchmetrics.MetricCollection, name: str):
        depth, gripper, label = batch
        logits = self(depth, gripper)
        loss = self.loss(logits, label)
        p_success = torch.softmax(logits, dim=1)[:, 1]
        metrics.update(p_success, label)
        self.log(f"{name}/loss", loss, prog_bar=True, on_step=name == "train", on_epoch=True, batch_size=len(label))
        return loss, p_success, label

    def training_step(self, batch, batch_idx):
        return self._step(batch, self.train_metrics, "train")[0]

    def on_train_epoch_end(self):
        self.log_dict(self.train_metrics.compute())
        self.train_metrics.reset()

    def validation_step(self, batch, batch_idx):
        self._step(batch, self.val_metrics, "val")

    def on_validation_epoch_end(self):
        self.log_dict(self.val_metrics.compute(), prog_bar=True)
        self.val_metrics.reset()

    def test_step(self, batch, batch_idx):
        _, p, label = self._step(batch, self.test_metrics, "test")
        return {"p_success": p, "label": label}

    def on_test_epoch_end(self):
        self.log_dict(self.test_metrics.compute())
        self.test_metrics.reset()

    def configure_callbacks(self):
        return [TableII()]

    def configure_optimizers(self):
        h = self.hparams
        if h.optimizer == "sgd":
            opt = torch.optim.SGD(self.parameters(), lr=h.lr, momentum=h.momentum, weight_decay=h.weight_decay)
        else:
            opt = torch.optim.Adam(self.parameters(), lr=h.lr, weight_decay=h.weight_decay)
        if h.scheduler == "cosine":
            epochs = max(int(self.trainer.max_epochs or 1), 1)
            return {"optimizer": opt, "lr_scheduler": torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=epochs)}
        if h.scheduler == "step":
            return {"optimizer": opt,
                    "lr_scheduler": torch.optim.lr_scheduler.StepLR(opt, step_size=h.step_size, gamma=h.gamma)}
        return opt

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        if self.features is not None:
            checkpoint["warpick_features"] = self.features.to_dict()
        checkpoint["warpick_net"] = self.net_config.to_dict()
        from .weights import checkpoint_weights, weights_sha256

        checkpoint["warpick_weights_sha256"] = weights_sha256(checkpoint_weights(checkpoint["state_dict"]))
        if self.gripper is not None:
            checkpoint["warpick_gripper"] = self.gripper

    def on_load_checkpoint(self, checkpoint: dict) -> None:
        if "warpick_features" in checkpoint:
            self.features = FeatureConfig.from_dict(checkpoint["warpick_features"])
        self.gripper = checkpoint.get("warpick_gripper")


class TableII(L.Callback):
    """The paper's Table II from a test run: the confusion matrix at p(success) > 0.5 over every
    test batch (summed over every process under DDP), printed beside the paper's, and written to
    the run's log folder as ``table_ii.json`` (with whether the model learned:
    :func:`warpick.stats.learned`) and ``table_ii.png``. :class:`GraspModule` attaches it."""

    def __init__(self):
        self.confusion = torchmetrics.classification.BinaryConfusionMatrix()

    def on_test_epoch_start(self, trainer, pl_module) -> None:
        self.confusion = self.confusion.to(pl_module.device)
        self.confusion.reset()

    def on_test_batch_end(self, trainer, pl_module, outputs, batch, batch_idx, dataloader_idx=0) -> None:
        self.confusion.update(outputs["p_success"], outputs["label"])

    def on_test_epoch_end(self, trainer, pl_module) -> None:
        cm = self.confusion.compute().cpu()  # every rank takes part in the sum
        self.confusion.reset()
        out = Path(trainer.log_dir or trainer.default_root_dir)  # a broadcast: every rank asks
        if not trainer.is_global_zero:
            return
        from .stats import learned
        from .viz import save_confusion_picture

        table = confusion_table(cm)
        print(format_table_ii(table))
        out.mkdir(parents=True, exist_ok=True)
        (out / "table_ii.json").write_text(json.dumps({"ours": table, "paper": PAPER_TABLE_II, **learned(table)}, indent=1))
        save_confusion_picture(out / "table_ii.png", table, PAPER_TABLE_II)
        print(f"wrote {out / 'table_ii.png'}")


def cnn_scores(module, grips: list[tuple[dict, np.ndarray]]) -> list[float]:
    """p(success) of a trained :class:`GraspModule` for each (trial record with ``u_px``, ``v_px``,
    ``yaw_rad``, ``opening_m``; its pile's depth image [m]): the network on the trial's own crop."""
    from .features import depth_crops, gripper_images

    with torch.no_grad():
        return [float(module.net.success_probability(
            depth_crops(torch.from_numpy(d), torch.tensor([g["u_px"]]), torch.tensor([g["v_px"]]), module.features,
                        yaw_rad=torch.tensor([g["yaw_rad"]])),
            gripper_images(torch.tensor([g["yaw_rad"]]), torch.tensor([g["opening_m"]]), module.features))[0])
            for g, d in grips]


def confusion_table(cm: torch.Tensor) -> dict:
    """TP/FP/FN/TN, precision, recall and F from a binary confusion matrix [[TN, FP], [FN, TP]]."""
    tn, fp, fn, tp = (int(x) for x in cm.flatten().tolist())
    precision = tp / (tp + fp) if tp + fp else 0.0
    recall = tp / (tp + fn) if tp + fn else 0.0
    f = 2 * precision * recall / (precision + recall) if precision + recall else 0.0
    return {"TP": tp, "FP": fp, "FN": fn, "TN": tn, "precision": round(precision, 3), "recall": round(recall, 3),
            "F": round(f, 3)}


def format_table_ii(ours: dict, paper: dict = PAPER_TABLE_II) -> str:
    """The paper's Table II layout, ours beside the paper's, and whether the model learned
    (:func:`warpick.stats.learned`): a model that calls every grasp a success has F 0.667 on a balanced test."""
    from .stats import learned

    verdict = learned(ours)
    low, high = verdict["test_accuracy_ci95"]
    said = ("learned" if verdict["learned"] else
            "NOT LEARNED: the interval reaches a constant answer's accuracy; these figures are no result")
    rows = [
        "                      actual success   actual failure",
        f"predicted success     TP {ours['TP']:>6d}        FP {ours['FP']:>6d}     (paper: TP {paper['TP']}, FP {paper['FP']})",
        f"predicted failure     FN {ours['FN']:>6d}        TN {ours['TN']:>6d}     (paper: FN {paper['FN']}, TN {paper['TN']})",
        f"precision {ours['precision']:.3f}  recall {ours['recall']:.3f}  F {ours['F']:.3f}"
        f"     (paper: {paper['precision']:.3f}, {paper['recall']:.3f}, {paper['F']:.3f})",
        f"accuracy {verdict['test_accuracy'] or 0.0:.3f} (95 % {low:.3f}-{high:.3f}) against {verdict['constant_accuracy']:.3f} "
        f"for a constant answer (F {verdict['constant_F'] or 0.0:.3f} calling all a success): {said}",
    ]
    return "\n".join(rows)


def training_config(name: str) -> dict:
    """A bundled training configuration (``configs/NAME.yaml``: ``cpu-small``, ``paper``, ``demo``)
    as the mapping ``warpick-train fit --config`` reads."""
    from importlib.resources import files

    import yaml

    path = files("warpick.configs") / f"{name}.yaml"
    if not path.is_file():
        known = sorted(p.name[: -len(".yaml")] for p in files("warpick.configs").iterdir() if p.name.endswith(".yaml"))
        raise WarpickError(f"no training configuration {name!r}; bundled: {', '.join(known)}")
    return yaml.safe_load(path.read_text())


def main(args: list[str] | None = None) -> None:
    """``warpick-train``: LightningCLI over :class:`GraspModule` and :class:`GraspDataModule`.

    Bad input (no or unreadable shards, one class only, a checkpoint that is not there) prints
    one line ``warpick-train: error: ...`` and exits with status 2.
    """
    def run() -> None:
        try:
            run_cli(args)
        except FileNotFoundError as exc:  # e.g. test --ckpt_path of a missing file
            raise WarpickError(f"{exc.filename or str(exc).splitlines()[0]}: file not found") from None

    status = run_reporting_errors(run, prog="warpick-train")
    if status:
        raise SystemExit(status)


def run_cli(args: list[str] | None = None):
    """Run ``warpick-train`` with ``args`` (a subcommand and its options); returns the LightningCLI."""
    from lightning.pytorch.cli import LightningCLI

    from .data import GraspDataModule

    class CLI(LightningCLI):
        def add_arguments_to_parser(self, parser):
            parser.link_arguments("data.input_px", "model.input_px")

        def after_fit(self):
            # With a held-out test set, report Table II on it with the best checkpoint right away.
            if self.datamodule.hparams.test_paths and not self.trainer.interrupted:
                best = getattr(self.trainer.checkpoint_callback, "best_model_path", "")
                if not best:  # the monitored metric was never logged: no "best" to load
                    print("warpick-train: no best checkpoint (the validation piles gave no monitored metric; "
                          f"{len(self.datamodule.val_indices)} validation samples after balancing): "
                          "testing the last weights", flush=True)
                self.trainer.test(self.model, datamodule=self.datamodule, ckpt_path="best" if best else None)

    return CLI(GraspModule, GraspDataModule, args=args, save_config_kwargs={"overwrite": True})


if __name__ == "__main__":
    main()
