"""The paper's experiments and the closed-loop evaluation: ``warpick experiment NAME``.

- ``boxes``: calculation time against the number of boxes per part (the paper's trade-off
  figure): the same pick workload with 1, 2, 5, 10 and 20 boxes per part, with convex hulls and
  with the high-fidelity reference decomposition; wall time per trial and success rate.
- ``table2``: the confusion matrix of a CNN trained from scratch here, on a balanced held-out
  set of fresh piles, beside the paper's Table II, with the training wall time.
- ``approximation`` (Section VI-C (a)): successful isolated-part picks in the box simulation
  whose fingers closed on box volume the exact part lacks, and the CNN's score on them.
- ``closed-loop``: policies empty trays simulated with the reference geometry (see
  :mod:`warpick.evaluate`): random, top-most part, graspability index, the CNN trained on box
  data and the CNN trained on reference-geometry data.

Each writes ``NAME.json`` and ``NAME.png`` into the output folder. Data sets and models go to
``OUT/work/`` with the settings that made them; a later run with the same settings reuses them,
so ``warpick experiment all`` regenerates everything and ``--report`` writes ``docs/results.md``.
Sizes: ``quick`` (minutes; a smoke run) and ``full`` (what docs/results.md reports).
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np

from .errors import WarpickError

PILE_PARTS = ("hex_prism", "elliptic_cylinder", "hex_nut", "l_bracket", "pipe_tee")
"""Bundled parts of the experiments' piles (the paper's two shapes and three harder ones)."""


@dataclass(frozen=True)
class Sizes:
    """How big each experiment is."""

    part_count: int = 15
    workers: int = 2
    boxes_piles: int = 24
    boxes_trials: int = 8
    train_piles: int = 300
    test_piles: int = 120
    trials_per_pile: int = 16
    test_per_class: int | None = 600
    epochs: int = 15
    reference_train_piles: int = 100
    isolated_successes: int = 200
    loop_trays: int = 6
    loop_parts: int = 8
    loop_attempts: int = 12
    single_trays: int = 150
    """Training trays of one part per round in the share study, box and exact alike."""
    single_min_exact_successes: int = 600
    """The share study adds rounds of training trays (box and exact, the same seeds) until the
    exact-shape trays hold this many successes: a part whose exact grasps rarely succeed (the
    elliptic cylinder: 184 in a round's 2,400 trials) needs several for any model to learn."""
    single_train_rounds: int = 3
    """Most rounds of training trays per part."""
    single_max_per_class: int = 1200
    """A share's model trains on at most this many trials of each class (a round's trials can hold
    no more, so one-round data sets are never cut): a box-heavy share of several rounds has
    thousands of box successes, and this keeps its training time at one round's."""
    single_trials: int = 16
    """Trials per single-part tray."""
    single_test_trays: int = 60
    """Fresh exact-shape trays each share's model is tested on."""
    single_epochs: int = 5
    """Epochs of each share's model (the exact-shape hex prism model's validation accuracy is 0.89 after 4)."""
    probes: int = 100
    """Box-only probes to find per part (at least; whole rounds are kept)."""
    probe_trays: int = 40
    """Trays per round of the probe search."""
    probe_rounds: int = 10
    """Most rounds the probe search runs."""
    probe_jitter_runs: int = 3
    """Exact-shape runs of each probe with its grasp jittered (1 mm, 2 degrees): a probe none of whose
    runs succeeds is a *consistent* one, not a grasp whose exact outcome turns on a millimetre."""
    replay_successes: int = 48
    """Successes of each approximated proxy in ``boxes`` run again with the exact shapes."""
    network: str = "cpu-small"
    """The training configuration of every model (``configs/NAME.yaml``)."""


SIZES = {
    "full": Sizes(),
    "quick": Sizes(part_count=6, boxes_piles=4, boxes_trials=4, train_piles=12, test_piles=6, trials_per_pile=8,
                   test_per_class=None, epochs=2, reference_train_piles=8, isolated_successes=12, loop_trays=2,
                   loop_parts=3, loop_attempts=3, single_trays=4, single_trials=8, single_test_trays=4, single_epochs=1,
                   probes=4, probe_trays=4, probe_rounds=2, probe_jitter_runs=2, replay_successes=4),
}


TRAIN_RANDOM_SHARE = 0.2
"""Share of uniformly random grasps in the training data, beside the paper's top-most-part grasps:
the planner scores positions all over the image, so the CNN must have seen grasps off the parts.
Test sets are the paper's grasps only (``random_share=0``), so Table II compares like with like."""

LOOP_GRID = (8, 24, 24)
"""The closed loop's candidate grid (yaws, rows, columns): 5 mm between positions, as the
training grasps' scatter, where the paper's 6 x 6 grid leaves 4 cm."""


class Context:
    """Where an experiment writes, at which sizes, and the shared steps (simulate, train, export)."""

    def __init__(self, out: str | Path, sizes: Sizes, *, progress: bool = True, seed: int = 0, gripper=None):
        from .gripper import Gripper

        self.out, self.sizes, self.progress, self.seed = Path(out), sizes, progress, seed
        self.gripper = Gripper() if gripper is None else gripper
        """The gripper every simulation and the closed loop use."""
        self.work = self.out / "work"
        self.work.mkdir(parents=True, exist_ok=True)

    def key(self, doc) -> str:
        """:func:`_key` of ``doc`` with every path in it written relative to the work folder: the same
        key whether ``out`` was given relative or absolute, from any directory, in any checkout."""
        work = self.work.resolve()

        def portable(x):
            if isinstance(x, dict):
                return {k: portable(v) for k, v in x.items()}
            if isinstance(x, (list, tuple)):
                return [portable(v) for v in x]
            if isinstance(x, Path) or (isinstance(x, str) and x.endswith(".mcap")):
                return Path(os.path.relpath(Path(x).resolve(), work)).as_posix()
            return x

        return _key(portable(doc))

    def parts(self, names=PILE_PARTS):
        from .mesh import bundled_parts

        found = {p.name: p for p in bundled_parts()}
        return [found[n] for n in names]

    def say(self, text: str) -> None:
        if self.progress:
            print(f"[experiment] {text}", flush=True)

    def dataset(self, name: str, parts, config) -> list[Path]:
        """Simulated shards of ``config`` (a SimulateConfig), reused when an earlier run made them."""
        from .simulate import shard_paths, simulate

        key = _key({"parts": [p.sha256 for p in parts], "config": config.to_dict()})
        folder = self.work / f"{name}-{key}"
        paths = shard_paths(folder / "trials.mcap", config.workers)
        done = folder / "done.json"
        if done.exists():
            self.say(f"{name}: reusing {folder}")
            return paths
        self.say(f"{name}: simulating {config.piles} piles x {config.trials_per_pile} trials ({config.proxy})")
        report = simulate(parts, folder / "trials.mcap", config, overwrite=True, progress=self.progress)
        if report.interrupted:
            raise KeyboardInterrupt
        done.write_text(json.dumps({"trials": report.trials, "successes": report.successes, "wall_s": report.wall_s,
                                    "timings_s": report.timings_s}))
        return paths

    def dataset_report(self, paths: list[Path]) -> dict:
        return json.loads((paths[0].parent / "done.json").read_text())

    def train_config(self, train_paths, test_paths, *, epochs: int, test_per_class: int | None) -> dict:
        """The ``warpick-train fit`` configuration of a model: ``configs/{sizes.network}.yaml``, its
        model and data settings kept, the run's own (seed, paths, epochs, one best checkpoint, no
        logger) over it."""
        from .train import training_config

        config = training_config(self.sizes.network)
        config["seed_everything"] = self.seed
        config["trainer"] = {**config.get("trainer", {}), "max_epochs": epochs, "logger": False,
                             "enable_progress_bar": self.progress,
                             "callbacks": [{"class_path": "lightning.pytorch.callbacks.ModelCheckpoint",
                                            "init_args": {"monitor": "val/f1", "mode": "max", "save_top_k": 1,
                                                          "filename": "best"}}]}
        config["trainer"].pop("default_root_dir", None)
        config["data"] = {**config.get("data", {}), "paths": [str(p) for p in train_paths],
                          "test_paths": [str(p) for p in test_paths], "test_per_class": test_per_class,
                          "seed": self.seed}
        return config

    def train(self, name: str, train_paths, test_paths, *, epochs: int, test_per_class: int | None,
              max_per_class: int | None = None) -> dict:
        """Train a model (:meth:`train_config`), test it on ``test_paths``; reused when done.
        ``max_per_class``: at most this many training trials of each class (``--data.max_per_class``)."""
        config = self.train_config(train_paths, test_paths, epochs=epochs, test_per_class=test_per_class)
        if max_per_class is not None:  # only when given: the models trained before it existed keep their keys
            config["data"]["max_per_class"] = max_per_class
        # The key leaves out whether bars are shown (kept at True, as the first runs hashed it).
        folder = self.work / f"{name}-{self.key({**config, 'trainer': {**config['trainer'], 'enable_progress_bar': True}})}"
        done = folder / "done.json"
        if done.exists():
            self.say(f"{name}: reusing the model in {folder}")
            return json.loads(done.read_text())
        folder.mkdir(parents=True, exist_ok=True)
        config["trainer"]["default_root_dir"] = str(folder)
        (folder / "config.yaml").write_text(json.dumps(config, indent=1))  # JSON is YAML
        self.say(f"{name}: training the {self.sizes.network} CNN for {epochs} epochs")
        from .train import run_cli

        tick = time.perf_counter()
        cli = run_cli(["fit", "--config", str(folder / "config.yaml")])
        wall_s = time.perf_counter() - tick
        if cli.trainer.interrupted:
            raise KeyboardInterrupt
        best = cli.trainer.checkpoint_callback.best_model_path
        table = json.loads((folder / "table_ii.json").read_text())["ours"]
        dm = cli.datamodule
        result = {"checkpoint": best, "train_wall_s": round(wall_s, 1), "table": table, "epochs": epochs,
                  "train_trials": int(len(dm.train_indices)), "val_trials": int(len(dm.val_indices)),
                  "test_trials": int(len(dm.test_indices)), "augment": config["data"].get("augment")}
        done.write_text(json.dumps(result, indent=1))
        return result

    def planner(self, trained: dict, grid=None) -> Path:
        """The checkpoint's exported planner (the paper's grid, or ``grid``)."""
        from .export import CandidateGrid, export_planner

        grid = grid or CandidateGrid()
        path = Path(trained["checkpoint"]).with_suffix(f".planner-{grid.yaws}x{grid.rows}x{grid.cols}.pt")
        if not path.exists():
            export_planner(trained["checkpoint"], path, grid=grid)
        return path

    def simulate_config(self, **changes):
        """Training data by default: the paper's grasps plus ``TRAIN_RANDOM_SHARE`` uniformly random ones."""
        from .simulate import SimulateConfig

        s = self.sizes
        base = SimulateConfig(piles=s.train_piles, trials_per_pile=s.trials_per_pile, seed=self.seed + 1,
                              workers=s.workers, part_count=s.part_count, random_share=TRAIN_RANDOM_SHARE,
                              gripper=self.gripper)
        return replace(base, **changes)

    def write(self, name: str, result: dict) -> Path:
        result = {"experiment": name, "sizes": asdict(self.sizes), "machine": _machine(), **result}
        path = self.out / f"{name}.json"
        path.write_text(json.dumps(result, indent=1, default=_json_default) + "\n")
        self.say(f"wrote {path} and {path.with_suffix('.png')}")
        return path


# --- 1. calculation time against the number of boxes ----------------------------------------


def boxes(ctx: Context) -> dict:
    """Same piles and trial rule with 1, 2, 5, 10, 20 boxes per part (the paper's), 5, 10, 20 refined
    boxes, hulls and the reference; with each variant's mean excess over the pile's part types and,
    for the approximations, the share of their successes that fail when the same grasp is run
    again with the exact shapes from the same pose (:func:`warpick.replay.replay_trials`)."""
    from .proxy import REFERENCE_MAX_PARTS, Proxy, proxy_approximation
    from .replay import replay_trials
    from .viz import save_tradeoff_picture

    parts, s = ctx.parts(), ctx.sizes
    _warm_up(ctx, parts)
    rows = []
    variants = ([("boxes", n) for n in (1, 2, 5, 10, 20)] + [("refined", n) for n in (5, 10, 20)]
                + [("hulls", 10), ("reference", REFERENCE_MAX_PARTS)])
    for proxy, n in variants:
        config = ctx.simulate_config(piles=s.boxes_piles, trials_per_pile=s.boxes_trials, proxy=proxy, max_boxes=n,
                                     random_share=0.0, seed=ctx.seed + 10, workers=1)
        paths = ctx.dataset(f"boxes-{proxy}{n}", parts, config)
        done = ctx.dataset_report(paths)
        approximations = [proxy_approximation(p.mesh, proxy, max_boxes=n) for p in parts]
        shapes = [a.shape_count for a in approximations]
        label = f"{proxy} <= {n}" if Proxy(proxy).collides_boxes else proxy
        exact = {}
        if proxy != "reference":
            again = replay_trials(paths, parts, limit=s.replay_successes, gripper=ctx.gripper)
            failed = sum(not ok for _, ok in again)
            exact = {"replayed_successes": len(again), "exact_failures": failed,
                     "exact_fail_share": round(failed / len(again), 3) if again else None,
                     "exact_fail_ci95": _ci95(failed, len(again))}
        rows.append({**exact, "proxy": proxy, "max_shapes": n, "label": label, "shapes_per_part": dict(zip(PILE_PARTS, shapes)),
                     "mean_shapes": round(float(np.mean(shapes)), 2),
                     "mean_excess": round(float(np.mean([a.excess for a in approximations])), 3), "trials": done["trials"],
                     "success_rate": round(done["successes"] / max(done["trials"], 1), 3),
                     "pick_s_per_trial": round(done["timings_s"]["pick"] / max(done["trials"], 1), 4),
                     "settle_s_per_pile": round(done["timings_s"]["settle"] / s.boxes_piles, 3)})
    groups: dict[str, list[dict]] = {}
    for r in rows:
        groups.setdefault(r["proxy"], []).append({"label": f"{r['label']}, excess {r['mean_excess']:.2f}",
                                                  "x": r["mean_shapes"],
                                                  "seconds": r["pick_s_per_trial"], "success": r["success_rate"]})
    save_tradeoff_picture(ctx.out / "boxes.png", groups, xlabel="collision shapes per part (mean over the pile's part types)",
                          title=f"{s.boxes_piles} piles x {s.boxes_trials} trials, {s.part_count} parts, one core")
    return {"rows": rows, "parts": list(PILE_PARTS)}


def _warm_up(ctx: Context, parts) -> None:
    """One tiny untimed run, so loading Warp's kernels counts against no variant."""
    import tempfile

    from .simulate import simulate

    with tempfile.TemporaryDirectory() as tmp:
        simulate(parts, Path(tmp) / "warm.mcap", ctx.simulate_config(piles=1, trials_per_pile=1, workers=1),
                 progress=False)


# --- 2. Table II --------------------------------------------------------------------------------


def _table2_models(ctx: Context) -> tuple[dict, dict, list[Path]]:
    parts, s = ctx.parts(), ctx.sizes
    train = ctx.dataset("train-boxes", parts, ctx.simulate_config())
    test = ctx.dataset("test-boxes", parts, ctx.simulate_config(piles=s.test_piles, seed=ctx.seed + 2, random_share=0.0))
    trained = ctx.train("cnn-boxes", train, test, epochs=s.epochs, test_per_class=s.test_per_class)
    return trained, {"train": ctx.dataset_report(train), "test": ctx.dataset_report(test)}, test


def table2(ctx: Context) -> dict:
    from .stats import learned
    from .train import PAPER_TABLE_II, format_table_ii
    from .viz import save_confusion_picture

    trained, data, _ = _table2_models(ctx)
    save_confusion_picture(ctx.out / "table2.png", trained["table"], PAPER_TABLE_II)
    print(format_table_ii(trained["table"]))
    return {"ours": trained["table"], **learned(trained["table"]), "paper": PAPER_TABLE_II, "train_wall_s": trained["train_wall_s"],
            "model": "cpu-small", "epochs": trained["epochs"], "train_trials": trained["train_trials"],
            "test_trials": trained["test_trials"], "simulation": data, "checkpoint": trained["checkpoint"]}


# --- 3. the approximation analysis (a) ----------------------------------------------------------


def approximation(ctx: Context) -> dict:
    """Isolated hex prisms and elliptic cylinders in the box simulation: unrealistic successes."""
    from .replay import replay, unrealistic_grips
    from .train import GraspModule, cnn_scores
    from .viz import save_bars_picture

    s = ctx.sizes
    trained, _, _ = _table2_models(ctx)
    module = GraspModule.load_from_checkpoint(trained["checkpoint"], map_location="cpu").eval()
    results = {}
    for name in ("hex_prism", "elliptic_cylinder"):
        part = ctx.parts([name])
        piles = max(4, int(np.ceil(s.isolated_successes / 4)))  # ~50 % success, 8 trials per tray
        config = ctx.simulate_config(piles=piles, trials_per_pile=8, part_count=1, seed=ctx.seed + 3, random_share=0.0)
        shards = ctx.dataset(f"isolated-{name}", part, config)
        found = unrealistic_grips(shards, {name: part[0]})[: s.isolated_successes]
        exact = replay(part[0], found, gripper=ctx.gripper)
        grips = []
        for (g, _), exact_success, p in zip(found, exact, cnn_scores(module, found)):
            g.update(cnn_p_success=round(p, 4), exact_success=exact_success)
            g.pop("camera")
            grips.append(g)
        results[name] = {"successes": len(grips), "box_only": _scored(grips, lambda g: not g["exact_success"]),
                         "phantom_grip": _scored(grips, lambda g: g["unrealistic"]), "grips": grips}
    save_bars_picture(ctx.out / "approximation.png",
                      {n: {"box-only successes": r["box_only"]["mean_p"] or 0.0,
                           "also with the exact shape": r["box_only"]["mean_p_others"] or 0.0,
                           "phantom grips": r["phantom_grip"]["mean_p"] or 0.0} for n, r in results.items()},
                      title="CNN p(success) on successful box-simulation picks of an isolated part", ylabel="p(success)")
    return {"paper": {"successes": 200, "unrealistic": 15, "note": "most scored low by the CNN"}, "parts": results}


def _scored(grips: list[dict], chosen) -> dict:
    """Count and CNN scores of the chosen grips (and the mean score of the others)."""
    picked = [g["cnn_p_success"] for g in grips if chosen(g)]
    others = [g["cnn_p_success"] for g in grips if not chosen(g)]
    return {"count": len(picked), "scored_below_0_5": sum(p < 0.5 for p in picked),
            "mean_p": round(float(np.mean(picked)), 3) if picked else None,
            "mean_p_others": round(float(np.mean(others)), 3) if others else None}


# --- 3 (b). the share of approximated objects -------------------------------------------------


SHARES = (0, 10, 20, 30, 40, 50, 70, 100)
"""Shares [%] of box-approximated trays in the training data (the paper's x axis: every 10 % up to
half, where the paper's turn at about 30 % lies, then 70 and 100 %)."""


def approximation_share(ctx: Context) -> dict:
    """A single part on the tray; the CNN trained with a share of box-approximated trays scores
    grasps that succeeded only on the box's phantom volume (the paper: right below ~30 %).

    Per part: box and exact training trays (the same seeds), fresh exact-shape test trays, and
    box-only *probes*: successes on fresh box-simulated trays that fail when run again with the
    exact shape from the same pose, searched in rounds of trays until ``Sizes.probes`` are found.
    Each share's model is reported with the share of probes it scores below 0.5 (95 % Wilson
    interval over the probes, for that one trained model) and whether it learned at all: its
    accuracy on the balanced exact-shape test, whose interval must lie above chance (0.5)."""
    from .log import mix_shards
    from .stats import learned
    from .train import GraspModule, cnn_scores
    from .viz import save_curve_picture

    s = ctx.sizes
    curves, intervals, unlearned, results = {}, {}, {}, {}
    for name in ("hex_prism", "elliptic_cylinder"):
        part = ctx.parts([name])
        single = dict(trials_per_pile=s.single_trials, part_count=1, max_boxes=1, random_share=0.0)
        box, exact, training = _training_rounds(ctx, part, single)
        exact_test = ctx.dataset(f"single-exact-test-{name}", part, ctx.simulate_config(
            piles=s.single_test_trays, seed=ctx.seed + 7, proxy="reference", **single))
        probes, search = _box_only_probes(ctx, part[0], single)
        jittered = _jittered_exact_successes(ctx, part[0], probes)
        consistent = [j == 0 for j in jittered]
        search.update(jitter_runs=s.probe_jitter_runs, consistent=int(sum(consistent)),
                      jittered_exact_success=round(float(np.mean(jittered)) / s.probe_jitter_runs, 3) if probes else None)
        rows = []
        for share in SHARES:
            mixed = ctx.work / f"mixed-{name}-{share:03d}-{ctx.key([box, exact])}.mcap"
            if not mixed.exists():
                mix_shards(box, exact, share / 100, mixed.with_suffix(".part"), ctx.seed).rename(mixed)
            trained = ctx.train(f"cnn-single-{name}-{share:03d}", [mixed], exact_test, epochs=s.single_epochs,
                                test_per_class=None,
                                max_per_class=s.single_max_per_class if training["train_rounds"] > 1 else None)
            module = GraspModule.load_from_checkpoint(trained["checkpoint"], map_location="cpu").eval()
            p = cnn_scores(module, probes)
            rows.append({"share_percent": share, "mean_p": round(float(np.mean(p)), 3) if p else None,
                         **_called_failures(p), **_called_failures([x for x, c in zip(p, consistent) if c], "consistent_"),
                         "exact_test": trained["table"], **learned(trained["table"])})
        results[name] = {"rows": rows, "probes": len(probes), "probe_search": search, **training}
        for label, prefix in (("", ""), (", consistent probes", "consistent_")):
            curves[name + label] = ([r["share_percent"] for r in rows], [r[f"{prefix}correct_share"] or 0.0 for r in rows])
            intervals[name + label] = [tuple(r[f"{prefix}correct_ci95"] or (0.0, 0.0)) for r in rows]
            unlearned[name + label] = [not r["learned"] for r in rows]
    save_curve_picture(ctx.out / "approximation-share.png", curves, xlabel="box-approximated trays in training [%]",
                       ylabel="box-only probes scored < 0.5", threshold=0.5, intervals=intervals, hollow=unlearned,
                       title="share of probes a model calls failures (95 % Wilson); hollow: the model did not learn")
    return {"paper": "prediction correct (score < 0.5) while the approximated share is below about 30 %",
            "parts": results}


def _training_rounds(ctx: Context, part: list, single: dict) -> tuple[list, list, dict]:
    """A part's box and exact-shape training shards, in rounds of ``Sizes.single_trays`` trays (round
    ``k``: seed + 5 + 100 k, the same for both) until the exact ones hold
    ``Sizes.single_min_exact_successes`` successes or ``Sizes.single_train_rounds`` are spent; with
    the rounds, trials and successes of each."""
    s, name = ctx.sizes, part[0].name
    box, exact, made = [], [], {"box": [], "exact": []}
    for k in range(s.single_train_rounds):
        if k and sum(r["successes"] for r in made["exact"]) >= s.single_min_exact_successes:
            break
        suffix = f"-round{k}" if k else ""  # round 0 keeps the name the one-round study gave its data
        config = dict(piles=s.single_trays, seed=ctx.seed + 5 + 100 * k, **single)
        box_round = ctx.dataset(f"single-box-{name}{suffix}", part, ctx.simulate_config(**config))
        exact_round = ctx.dataset(f"single-exact-{name}{suffix}", part, ctx.simulate_config(proxy="reference", **config))
        box, exact = box + box_round, exact + exact_round
        made["box"].append(ctx.dataset_report(box_round))
        made["exact"].append(ctx.dataset_report(exact_round))
    return box, exact, {"train_rounds": len(made["exact"]),
                        "train_trials": {k: sum(r["trials"] for r in v) for k, v in made.items()},
                        "train_successes": {k: sum(r["successes"] for r in v) for k, v in made.items()}}


def _ci95(successes: int, trials: int) -> list[float] | None:
    """The 95 % Wilson interval of ``successes`` of ``trials``, rounded for the JSON; None without trials."""
    from .stats import wilson_interval

    return [round(x, 3) for x in wilson_interval(successes, trials)] if trials else None


def _called_failures(p: list[float], prefix: str = "") -> dict:
    """How many of these probes' scores are below 0.5, with the share and its 95 % Wilson interval."""
    correct = int(sum(x < 0.5 for x in p))
    return {f"{prefix}probes": len(p), f"{prefix}correct": correct,
            f"{prefix}correct_share": round(correct / len(p), 3) if p else None,
            f"{prefix}correct_ci95": _ci95(correct, len(p))}


def _jittered_exact_successes(ctx: Context, part, probes: list) -> list[int]:
    """For each probe, its successes in ``Sizes.probe_jitter_runs`` exact-shape runs with the grasp
    jittered (:func:`~warpick.replay.jittered_grasps`, seeded by the probe's trial); kept in the work
    folder by the probes they were run for."""
    import zlib

    from .replay import jittered_grasps, replay

    k = ctx.sizes.probe_jitter_runs
    path = ctx.work / f"probe-jitter-{part.name}-{_key([[g['pile_id'], g['trial_index']] for g, _ in probes] + [k])}.json"
    if path.exists():
        return json.loads(path.read_text())
    runs = []
    for g, depth in probes:
        rng = np.random.default_rng([ctx.seed, zlib.crc32(str(g["pile_id"]).encode()), int(g["trial_index"])])
        runs += [(j, depth) for j in jittered_grasps(g, rng, k)]
    ok = np.array(replay(part, runs, gripper=ctx.gripper), dtype=int).reshape(len(probes), k)
    counts = ok.sum(axis=1).tolist()
    path.write_text(json.dumps(counts))
    return counts


def _box_only_probes(ctx: Context, part, single: dict) -> tuple[list, dict]:
    """Box-only successes of ``part`` on fresh one-box trays, searched round by round (each round
    ``Sizes.probe_trays`` trays of its own seed, its replays kept beside its data) until
    ``Sizes.probes`` are found or ``Sizes.probe_rounds`` are spent; with the search's counts."""
    from .replay import replay, unrealistic_grips

    s = ctx.sizes
    probes, trials, successes = [], 0, 0
    rounds = 0
    for k in range(s.probe_rounds):
        if len(probes) >= s.probes:
            break
        rounds += 1
        shards = ctx.dataset(f"single-box-probe-{part.name}-{k}", [part], ctx.simulate_config(
            piles=s.probe_trays, seed=ctx.seed + 6 + 100 * k, **single))
        candidates = unrealistic_grips(shards, {part.name: part})
        kept = shards[0].parent / "exact_replay.json"
        if kept.exists():
            exact_ok = json.loads(kept.read_text())
        else:
            exact_ok = replay(part, candidates, gripper=ctx.gripper)
            kept.write_text(json.dumps(exact_ok))
        if len(exact_ok) != len(candidates):
            raise WarpickError(f"{kept} does not match its data set's successes; delete it to replay them again")
        probes += [c for c, ok in zip(candidates, exact_ok) if not ok]
        trials += ctx.dataset_report(shards)["trials"]
        successes += len(candidates)
    found = len(probes)
    if found < s.probes:
        import warnings

        warnings.warn(f"{part.name}: {found} box-only probes after {rounds} rounds of {s.probe_trays} trays, fewer than "
                      f"the {s.probes} asked for (Sizes.probes); more rounds: Sizes.probe_rounds", UserWarning, stacklevel=2)
    return probes, {"rounds": rounds, "trays": rounds * s.probe_trays, "trials": trials, "box_successes": successes,
                    "box_only": found, "box_only_share": round(found / successes, 3) if successes else None,
                    "box_only_ci95": _ci95(found, successes)}


# --- 4. closed-loop picking ---------------------------------------------------------------------


def closed_loop_experiment(ctx: Context) -> dict:
    from .evaluate import ClosedLoopConfig, closed_loop
    from .metrics import headline, headline_intervals
    from .export import CandidateGrid
    from .policies import GraspabilityPolicy, PlannerPolicy, RandomPolicy, TopMostPolicy
    from .viz import save_bars_picture

    s = ctx.sizes
    parts = ctx.parts()
    boxes_model, _, _ = _table2_models(ctx)
    reference_train = ctx.dataset("train-reference", parts,
                                  ctx.simulate_config(piles=s.reference_train_piles, proxy="reference"))
    reference_test = ctx.dataset("test-reference", parts, ctx.simulate_config(
        piles=max(2, s.test_piles // 4), proxy="reference", seed=ctx.seed + 2, random_share=0.0))
    reference_model = ctx.train("cnn-reference", reference_train, reference_test, epochs=s.epochs,
                                test_per_class=None)
    grid = CandidateGrid(*LOOP_GRID)
    policies = [RandomPolicy(), TopMostPolicy(), GraspabilityPolicy(),
                PlannerPolicy(ctx.planner(boxes_model, grid), name="cnn_boxes"),
                PlannerPolicy(ctx.planner(reference_model, grid), name="cnn_reference")]
    config = ClosedLoopConfig(piles=s.loop_trays, part_count=s.loop_parts, max_attempts=s.loop_attempts,
                              proxy="reference", seed=ctx.seed + 4, gripper=ctx.gripper)
    ctx.say(f"closed loop: {len(policies)} policies x {s.loop_trays} trays of {s.loop_parts} parts")
    report = closed_loop(parts, policies, config, progress=ctx.progress)
    metrics = report.metrics
    save_bars_picture(ctx.out / "closed-loop.png",
                      headline(metrics), intervals=headline_intervals(metrics),
                      title=f"{s.loop_trays} trays x {s.loop_parts} parts, reference geometry, "
                            f"<= {s.loop_attempts} attempts", ylabel="share")
    metrics["models"] = {"cnn_boxes": {k: boxes_model[k] for k in ("table", "train_wall_s", "train_trials")},
                         "cnn_reference": {k: reference_model[k] for k in ("table", "train_wall_s", "train_trials")}}
    return metrics


EXPERIMENTS: dict[str, Callable[[Context], dict]] = {
    "boxes": boxes, "table2": table2, "approximation": approximation, "approximation-share": approximation_share,
    "closed-loop": closed_loop_experiment,
}


def run(names, *, out: str | Path = "out/experiments", size: str = "full", progress: bool = True,
        gripper=None) -> list[Path]:
    """Run experiments by name (``all``: every one, in order) with ``gripper`` (a
    :class:`~warpick.gripper.Gripper`; default the default one); returns the JSON files written."""
    if size not in SIZES:
        raise WarpickError(f"unknown size {size!r}; use one of {', '.join(SIZES)}")
    names = list(EXPERIMENTS) if "all" in names else list(names)
    unknown = [n for n in names if n not in EXPERIMENTS]
    if unknown:
        raise WarpickError(f"unknown experiment {unknown[0]!r}; use one of {', '.join(EXPERIMENTS)} or all")
    ctx = Context(out, SIZES[size], progress=progress, gripper=gripper)
    written = []
    for name in names:
        tick = time.perf_counter()
        result = EXPERIMENTS[name](ctx)
        result["wall_s"] = round(time.perf_counter() - tick, 1)
        result["size"] = size
        written.append(ctx.write(name, result))
    return written


def _key(doc) -> str:
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()[:10]


def _machine() -> dict:
    import os

    return {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(), "python": platform.python_version()}


def _json_default(value):
    if isinstance(value, (np.integer, np.floating, np.bool_)):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return str(value)
