"""The experiments (docs/results.md): their configs, keys, data rounds, learned-or-not, and the report's sections."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from warpick import WarpickError
from warpick.cli import main

from conftest import parts_named


def test_report_needs_results(tmp_path, capsys):
    assert main(["experiment", "--out", str(tmp_path), "--report", str(tmp_path / "results.md")]) == 2
    assert "no experiment results in" in capsys.readouterr().err
    assert main(["experiment", "--out", str(tmp_path)]) == 2
    assert "name an experiment (or all), or give --report" in capsys.readouterr().err


def test_the_experiments_networks_come_from_the_bundled_configs(tmp_path):
    from dataclasses import replace

    from warpick.experiments import SIZES, Context
    from warpick.train import training_config

    for network in ("cpu-small", "paper"):
        ctx = Context(tmp_path, replace(SIZES["quick"], network=network), progress=False, seed=3)
        config = ctx.train_config(["a.mcap"], ["b.mcap"], epochs=2, test_per_class=None)
        bundled = training_config(network)
        assert config["model"] == bundled["model"] and config["seed_everything"] == 3
        assert config["data"] == {**bundled["data"], "paths": ["a.mcap"], "test_paths": ["b.mcap"],
                                  "test_per_class": None, "seed": 3}
        assert config["trainer"]["max_epochs"] == 2 and config["trainer"]["logger"] is False
    with pytest.raises(WarpickError, match="no training configuration 'tiny'; bundled: cpu-small, demo, paper"):
        training_config("tiny")


def test_the_probe_search_runs_rounds_until_enough_box_only_grasps_and_keeps_their_replays(tmp_path, monkeypatch):
    """Fakes for the simulation and the exact replay: each round's data set yields 5 successes, 2 of them
    box-only; 4 probes take 2 rounds; a rerun replays nothing; a replay file of another length is named."""
    from dataclasses import replace

    import warpick.replay
    from warpick.experiments import SIZES, Context, _box_only_probes

    ctx = Context(tmp_path, replace(SIZES["quick"], probes=4, probe_trays=3, probe_rounds=5), progress=False)
    made, replays = [], []

    def dataset(name, parts, config):
        folder = tmp_path / name
        folder.mkdir(exist_ok=True)
        (folder / "done.json").write_text(json.dumps({"trials": 24, "successes": 5}))
        made.append((name, config.seed, config.piles))
        return [folder / "trials-w0.mcap"]

    def grips(shards, parts_by_name):
        return [({"round": shards[0].parent.name, "i": i}, None) for i in range(5)]

    def replay(part, found, gripper=None):
        replays.append(len(found))
        return [g["i"] >= 2 for g, _ in found]  # the first two fail with the exact shape

    monkeypatch.setattr(ctx, "dataset", dataset)
    monkeypatch.setattr(warpick.replay, "unrealistic_grips", grips)
    monkeypatch.setattr(warpick.replay, "replay", replay)
    part = parts_named("hex_prism")[0]
    probes, search = _box_only_probes(ctx, part, {})
    assert [m[1] for m in made] == [ctx.seed + 6, ctx.seed + 106] and all(m[2] == 3 for m in made)
    assert len(probes) == 4 and all(g["i"] < 2 for g, _ in probes) and replays == [5, 5]
    assert search == {"rounds": 2, "trays": 6, "trials": 48, "box_successes": 10, "box_only": 4, "box_only_share": 0.4,
                      "box_only_ci95": search["box_only_ci95"]}
    again, _ = _box_only_probes(ctx, part, {})
    assert again == probes and replays == [5, 5]  # the kept replays
    few = Context(tmp_path, replace(SIZES["quick"], probes=9, probe_trays=3, probe_rounds=2), progress=False)
    monkeypatch.setattr(few, "dataset", dataset)
    with pytest.warns(UserWarning, match="hex_prism: 4 box-only probes after 2 rounds of 3 trays, fewer than the 9"):
        assert len(_box_only_probes(few, part, {})[0]) == 4
    (tmp_path / "single-box-probe-hex_prism-1" / "exact_replay.json").write_text("[true]")
    with pytest.raises(WarpickError, match="exact_replay.json does not match its data set's successes; delete it"):
        _box_only_probes(ctx, part, {})


def test_experiment_keys_do_not_depend_on_how_the_output_folder_is_spelt(tmp_path, monkeypatch):
    """A rerun with ``--out`` relative instead of absolute, or from another directory, finds the
    models and mixed shards it finished: their keys hold paths relative to the work folder."""
    from warpick.experiments import SIZES, Context

    monkeypatch.chdir(tmp_path)
    relative = Context("out", SIZES["quick"], progress=False)
    absolute = Context(tmp_path / "out", SIZES["quick"], progress=False)
    shard = absolute.work / "mixed-a.mcap"
    config = {"data": {"paths": [str(shard)], "test_paths": ["out/work/t/trials-w0.mcap"]}, "seed_everything": 0}
    spelt_relative = {"data": {"paths": ["out/work/mixed-a.mcap"], "test_paths": [str(tmp_path / "out/work/t/trials-w0.mcap")]},
                      "seed_everything": 0}
    key = absolute.key(config)
    assert relative.key(config) == absolute.key(spelt_relative) == key
    assert absolute.key([[shard], [shard]]) == relative.key([[Path("out/work/mixed-a.mcap")]] * 2)
    assert absolute.key({**config, "seed_everything": 1}) != absolute.key(config)
    elsewhere = tmp_path / "sub"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    assert Context(tmp_path / "out", SIZES["quick"], progress=False).key(spelt_relative | {"data": {
        "paths": [str(shard)], "test_paths": [str(tmp_path / "out/work/t/trials-w0.mcap")]}}) == key
    other = Context(tmp_path / "other", SIZES["quick"], progress=False)  # another checkout's own work folder
    moved = {"data": {"paths": [str(other.work / "mixed-a.mcap")], "test_paths": [str(other.work / "t/trials-w0.mcap")]},
             "seed_everything": 0}
    assert other.key(moved) == key


def test_training_trays_come_in_rounds_until_the_exact_shapes_hold_enough_successes(tmp_path, monkeypatch):
    """The share study's training data: box and exact rounds on the same seeds, round 0 under the
    one-round study's names, more rounds only while the exact trays hold too few successes."""
    from dataclasses import replace

    from warpick.experiments import SIZES, Context, _training_rounds

    made = []

    def dataset(name, parts, config):
        folder = tmp_path / name
        folder.mkdir(exist_ok=True)
        successes = {"reference": 250}.get(config.proxy, 900)  # the exact shape succeeds rarely
        (folder / "done.json").write_text(json.dumps({"trials": 100, "successes": successes}))
        made.append((name, config.seed, config.proxy))
        return [folder / "trials-w0.mcap"]

    part = parts_named("hex_prism")
    for needed, rounds in ((600, 3), (500, 2), (200, 1), (5000, 3)):
        ctx = Context(tmp_path, replace(SIZES["quick"], single_min_exact_successes=needed, single_train_rounds=3),
                      progress=False)
        monkeypatch.setattr(ctx, "dataset", dataset)
        made.clear()
        box, exact, counts = _training_rounds(ctx, part, {})
        assert counts == {"train_rounds": rounds, "train_trials": {"box": 100 * rounds, "exact": 100 * rounds},
                          "train_successes": {"box": 900 * rounds, "exact": 250 * rounds}}
        assert len(box) == len(exact) == rounds
        seeds = [ctx.seed + 5 + 100 * k for k in range(rounds)]
        assert [m[1] for m in made] == [seed for seed in seeds for _ in (0, 1)]  # box and exact on one seed
        assert made[0][0] == "single-box-hex_prism" and made[1][0] == "single-exact-hex_prism"
        assert all(m[0].endswith(f"-round{k // 2}") for k, m in enumerate(made) if k >= 2)


def test_the_share_section_marks_models_that_did_not_learn(tmp_path):
    """docs/results.md's VI-C table from an approximation-share result: intervals in every cell, an
    unlearned model named as such, the probe search's counts; the picture is drawn."""
    from warpick.report import write_report
    from warpick.viz import save_curve_picture

    def row(share, correct, learned):
        return {"share_percent": share, "mean_p": 0.3, "probes": 100, "correct": correct, "correct_share": correct / 100,
                "correct_ci95": [0.1, 0.9], "consistent_probes": 0, "consistent_correct": 0,
                "consistent_correct_share": None, "consistent_correct_ci95": None,
                "test_accuracy": 0.7 if learned else 0.5,
                "test_accuracy_ci95": [0.63, 0.76] if learned else [0.43, 0.57], "learned": learned,
                "exact_test": {"TP": 1, "FP": 1, "FN": 1, "TN": 1, "F": 0.5}}

    part = {"rows": [row(0, 81, True), row(100, 12, False)], "probes": 100,
            "probe_search": {"rounds": 3, "trays": 120, "trials": 1920, "box_successes": 700, "box_only": 100,
                             "box_only_share": 0.143, "box_only_ci95": [0.12, 0.17], "jitter_runs": 3, "consistent": 0,
                             "jittered_exact_success": 0.25},
            "train_trials": {"box": 2400, "exact": 2400}, "train_successes": {"box": 900, "exact": 400}}
    grown = {**part, "train_rounds": 3, "train_trials": {"box": 7200, "exact": 7200},
             "train_successes": {"box": 2700, "exact": 650}}
    doc = {"experiment": "approximation-share", "size": "full", "wall_s": 60.0,
           "sizes": {"probes": 100, "single_trays": 150, "single_min_exact_successes": 600, "single_max_per_class": 1200},
           "machine": {"cores": 2, "cpu": "x", "python": "3.11"}, "parts": {"hex_prism": part, "elliptic_cylinder": grown}}
    (tmp_path / "approximation-share.json").write_text(json.dumps(doc))
    save_curve_picture(tmp_path / "approximation-share.png", {"hex_prism": ([0, 100], [0.81, 0.12])}, xlabel="x",
                       ylabel="y", intervals={"hex_prism": [(0.72, 0.88), (0.07, 0.2)]},
                       hollow={"hex_prism": [False, True]})
    text = write_report(tmp_path, tmp_path / "results.md").read_text()
    assert "| 0 % | 0.70 (0.63–0.76) | 1/2 = 0.50 (0.09–0.91) | 81/100 = 0.81 (0.10–0.90) | — | 0.30 |" in text
    assert "| 100 % | 0.50 (0.43–0.57) **not learned** | 1/2 = 0.50 (0.09–0.91) | 12/100 = 0.12" in text
    assert ("**hex_prism**: 120 fresh one-box trays, 1920 trials, 700 box successes, of which 100 fail with the exact "
            "shape (0.14, 0.12–0.17)") in text
    assert "probes are consistent. Training data: 2400 box trials (900 successes)" in text  # one round: no remark
    assert ("Training data (3 rounds of 150 trays, grown until the exact shapes held 600 successes; each model trains "
            "on at most 1200 trials per class): 7200 box trials (2700 successes)") in text
    assert (tmp_path / "results" / "approximation-share.png").stat().st_size > 0


def test_the_table_ii_section_says_when_the_model_did_not_learn():
    from warpick.report import _table2_section

    sim = {"train": {"trials": 100, "wall_s": 60.0}, "test": {"trials": 50}}
    doc = {"train_wall_s": 60.0, "epochs": 1, "train_trials": 40, "test_trials": 192, "simulation": sim,
           "paper": {k: 0 for k in ("TP", "FP", "FN", "TN", "precision", "recall", "F")}}
    everything = {"TP": 96, "FP": 96, "FN": 0, "TN": 0, "precision": 0.5, "recall": 1.0, "F": 0.667}
    section = "\n".join(_table2_section({**doc, "ours": everything}))
    assert "| accuracy (95 %), against 0.50 for a constant answer | 0.500 (0.430–0.570) **not learned**: no result |" in section
    good = {"TP": 80, "FP": 16, "FN": 16, "TN": 80, "precision": 0.833, "recall": 0.833, "F": 0.833}
    assert "0.833 (0.774–0.879) | — |" in "\n".join(_table2_section({**doc, "ours": good}))


def test_the_closed_loop_section_reads_results_written_before_the_paired_statistics_and_parts_by_type():
    from warpick.report import _closed_loop_section

    policy = {"first_attempt_success": 0.5, "successes_per_attempt": 0.4, "clearance": 0.1, "attempts": 5,
              "decision_s_per_attempt": 0.1, "outcomes": {"success": 2, "miss": 3}}
    doc = {"config": {"piles": 2, "part_count": 3, "max_attempts": 4}, "policies": {"a": policy}}
    section = "\n".join(_closed_loop_section(doc))
    assert "| a | 0.500 | 0.400 | 0.100 | 5 | 0.100 |" in section and "Paired by tray" not in section
    policy["intervals"] = {"successes_per_attempt": {"ci95": [0.1, 0.7]}}
    assert "| a | 0.500 | 0.400 (0.10–0.70) | 0.100 |" in "\n".join(_closed_loop_section(doc))
    assert "picked one at a time by type" not in section
    policy["picked_by_type"] = {"gear": {"picked": 1, "parts": 3}, "bolt": {"picked": 0, "parts": 3}}
    assert "a: gear 1 / 3, bolt 0 / 3." in "\n".join(_closed_loop_section(doc))
