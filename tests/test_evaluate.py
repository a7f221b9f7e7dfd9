"""Closed-loop picking: tray runs, the store of finished tasks, worker processes, bad input."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from warpick import WarpickError
from warpick.cli import main
from warpick.evaluate import ClosedLoopConfig, closed_loop
from warpick.stats import wilson_interval
from warpick.policies import TopMostPolicy, View

from conftest import parts_named


def test_closed_loop_removes_picked_parts_and_counts_consistently(tmp_path, capsys):
    """A tray of 2 parts, 3 attempts, the top-most policy: the CLI path, with its files."""
    out, depth = tmp_path / "loop.json", tmp_path / "first.npy"
    assert main(["evaluate", "--parts", *[str(p.source) for p in parts_named("hex_prism", "l_bracket")], "--part-count", "2",
                 "--trays", "1", "--attempts", "3", "--baselines", "top_most", "graspability", "--proxy", "boxes", "--seed", "3",
                 "--out", str(out), "--save-depth", str(depth), "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "top_most" in printed and "first-attempt" in printed
    doc = json.loads(out.read_text())
    m = doc["policies"]["top_most"]
    (tray,) = m["trays"]
    assert 1 <= len(tray["kinds"]) <= 3 and m["attempts"] == len(tray["kinds"])
    assert tray["picked"] == tray["kinds"].count("success") == m["successes"]
    assert m["clearance"] == pytest.approx(tray["picked"] / 2, abs=1e-3)
    assert tray["removed"] >= tray["picked"]
    # One part of each type; every part picked is counted with its type.
    assert tray["type_counts"] == [1, 1] and len(tray["picked_types"]) == tray["picked"]
    assert set(tray["picked_types"]) <= {0, 1} and len(set(tray["picked_types"])) == len(tray["picked_types"])
    by_type = m["picked_by_type"]
    assert list(by_type) == ["hex_prism", "l_bracket"] and [c["parts"] for c in by_type.values()] == [1, 1]
    assert sum(c["picked"] for c in by_type.values()) == tray["picked"]
    assert all(c["picked"] <= c["parts"] for c in by_type.values())
    assert "picked by part type: hex_prism" in printed
    # Every attempt aimed at the part seen under its grasp point (the top-most part's centre).
    assert len(tray["aimed_types"]) == len(tray["kinds"]) and set(tray["aimed_types"]) <= {-1, 0, 1}
    assert tray["aimed_types"][0] >= 0
    aimed = m["success_by_aimed_type"]
    assert sum(c["attempts"] for c in aimed.values()) == m["attempts"]
    assert sum(c["successes"] for c in aimed.values()) == m["successes"]
    assert "by the part type aimed at: hex_prism" in printed
    if tray["ended"] == "empty":
        assert tray["removed"] == 2
    else:
        assert tray["ended"] in ("budget", "failures") and len(tray["kinds"]) == 3
    assert m["intervals"]["successes_per_attempt"]["n"] == m["attempts"]
    assert "95 % Wilson" in printed and "trays ended" in printed and "with trays resampled" in printed
    lo, hi = m["intervals"]["successes_per_attempt"]["ci95_trays"]
    assert 0.0 <= lo <= m["successes_per_attempt"] <= hi <= 1.0
    first = np.load(depth)
    assert first.shape == (500, 500) and np.isfinite(first).all()
    # The workload: the tray's pile before its first pick, the same for both policies, summarised and printed.
    stats = tray["pile_stats"]
    assert stats == doc["policies"]["graspability"]["trays"][0]["pile_stats"] and stats["part_count"] == 2
    assert 0.0 < stats["floor_coverage"] < 0.2 and 0.0 < stats["height_m"] < 0.1 and stats["visible_count"] <= 2
    assert doc["piles"]["trays"] == doc["piles"]["trays_with_statistics"] == doc["piles"]["piles"] == 1
    assert doc["piles"]["floor_coverage"]["median"] == stats["floor_coverage"]
    assert "trays' piles (median of 1): 2 parts" in printed
    # The index scores its choices: each attempt's graspability kept and binned, and printed.
    (scored,) = doc["policies"]["graspability"]["trays"]
    assert len(scored["scores"]) == len(scored["kinds"]) and all(0.0 <= s <= 1.0 for s in scored["scores"])
    assert doc["policies"]["graspability"]["success_by_score"]["attempts"] == len(scored["kinds"])
    assert "graspability: successes / attempts by its own score for them: " in printed


def test_policies_face_the_same_trays_and_names_must_differ():
    config = ClosedLoopConfig(piles=1, part_count=1, max_attempts=1, proxy="boxes", seed=5)
    parts = parts_named("hex_prism")
    report = closed_loop(parts, [TopMostPolicy()], config, progress=False)
    again = closed_loop(parts, [TopMostPolicy()], config, progress=False)
    np.testing.assert_array_equal(report.first_depths[0], again.first_depths[0])
    timings = ("wall_s", "decision_s_per_attempt")
    untimed = lambda r: {k: v for k, v in r.metrics["policies"]["top_most"].items() if k not in timings}  # noqa: E731
    assert untimed(report) == untimed(again)  # same seeds, same trays, same picks on the CPU
    with pytest.raises(WarpickError, match="policy names must differ"):
        closed_loop(parts, [TopMostPolicy(), TopMostPolicy()], config, progress=False)


def test_the_stores_code_digest_ignores_docstrings_comments_and_layout_not_code():
    from warpick.evaluate import code_digest

    base = code_digest("def f(x):\n    return x + 1\n")
    described = code_digest('"""A module."""\n\n\ndef f(x):  # adds\n    """Adds one."""\n\n    return (x +\n            1)\n')
    assert described == base
    assert code_digest("def f(x):\n    return x + 2\n") != base
    assert code_digest("def f(x):\n    return 'x + 1'\n") != base  # a string that is a value is code
    assert code_digest('class A:\n    """Only a docstring."""\n') == code_digest("class A:\n    pass\n")


def test_the_store_keys_on_the_simulators_versions(tmp_path, monkeypatch):
    """A task stored under one Newton or Warp release is not served under another: they settle and
    label the same seeded trays differently."""
    from warpick import _runs
    from warpick.evaluate import TaskStore

    parts = parts_named("hex_prism", "l_bracket")
    config = ClosedLoopConfig(piles=2, part_count=2)
    key = TaskStore(tmp_path, parts, config).key(TopMostPolicy(), [0])
    assert TaskStore(tmp_path, parts, config).key(TopMostPolicy(), [0]) == key
    installed = _runs.run_versions()
    for package in ("newton", "warp-lang"):
        monkeypatch.setattr(_runs, "run_versions", lambda: {**installed, package: "0.0.1"})
        assert TaskStore(tmp_path, parts, config).key(TopMostPolicy(), [0]) != key, package


class _MissEveryTime:
    """A policy that grasps the empty floor opposite the tray's part."""

    name = "floor"

    def check(self, *, gripper, camera) -> None:
        return None

    def __call__(self, view: View):
        from warpick.grasps import Grasp

        xy = view.pile.poses[view.pile.present][0, :2]
        return Grasp(float(-0.06 * np.sign(xy[0])), float(-0.06 * np.sign(xy[1])), 0.0, view.scene.opening_m)


class _ScoredMiss(_MissEveryTime):
    """The floor, each grasp a little further round and scored by the policy: what it answered is kept."""

    name = "scored floor"

    def __init__(self):
        self.answers = []

    def __call__(self, view: View):
        grasp = replace(super().__call__(view), yaw_rad=0.3 * len(self.answers))
        view.score = 0.9 - 0.2 * len(self.answers)
        self.answers.append((grasp, view.score))
        return grasp


def test_a_tray_run_ends_after_three_failures_in_a_row_and_a_non_policy_is_refused():
    config = ClosedLoopConfig(piles=1, part_count=1, max_attempts=6, proxy="boxes", seed=5)
    parts = parts_named("hex_prism")
    scored = _ScoredMiss()
    report = closed_loop(parts, [_MissEveryTime(), scored], config, progress=False).metrics["policies"]
    m = report["floor"]
    (tray,) = m["trays"]
    assert tray["kinds"] == ["miss"] * 3 and tray["ended"] == "failures"
    # Each attempt's grasp and the policy's own score for it are kept; a policy that scores nothing keeps None.
    assert tray["scores"] == [None] * 3 and m["success_by_score"] is None and len(tray["grasps"]) == 3
    (kept,) = report["scored floor"]["trays"]
    assert kept["scores"] == [s for _, s in scored.answers] and len(scored.answers) == 3
    assert kept["grasps"] == [[g.x_m, g.y_m, g.yaw_rad, g.opening_m] for g, _ in scored.answers]
    by_score = report["scored floor"]["success_by_score"]
    assert by_score["attempts"] == 3 and by_score["auc"] is None and [b["successes"] for b in by_score["bins"]] == [0] * 3
    assert m["ended"] == {"failures": 1} and m["failures"] == {"miss": 3}
    assert m["intervals"]["successes_per_attempt"] == {"value": 0.0, "ci95": [0.0, round(wilson_interval(0, 3)[1], 3)],
                                                       "n": 3, "ci95_trays": [0.0, 0.0]}
    assert m["unstable_reasons"] == {} and "aimed_types" in tray and tray["aimed_types"] == [-1] * 3  # the floor
    with pytest.raises(WarpickError, match="is not a policy"):
        closed_loop(parts, [lambda view: None], config, progress=False)
    # Every overlap counted as too deep: each attempt unstable, the reason counted per tray and policy.
    strict = replace(config, trial=replace(config.trial, penetration_m=-0.05))
    m = closed_loop(parts, [TopMostPolicy()], strict, progress=False).metrics["policies"]["top_most"]
    (tray,) = m["trays"]
    n = len(tray["kinds"])
    assert n >= 1 and tray["kinds"] == ["unstable"] * n and tray["unstable_reasons"] == ["penetration"] * n
    assert m["unstable_reasons"] == {"penetration": n} and m["failures"] == {"unstable": n}


def test_bad_evaluation_input_is_named(tmp_path, capsys):
    part = str(parts_named("hex_prism")[0].source)
    assert main(["evaluate", "--parts", part, "--baselines", "oracle", "--quiet"]) == 2
    assert "unknown baseline 'oracle'; use any of random, top_most, graspability, graspability+dc" in capsys.readouterr().err
    assert main(["evaluate", "--parts", part, "--baselines", "--planner", str(tmp_path / "none.pt")]) == 2
    assert "none.pt: file not found" in capsys.readouterr().err
    assert main(["evaluate", "--parts", part, "--baselines", "graspability", "--proposals", "4", "--quiet"]) == 2
    assert "--proposals 4 is for planners to rank" in capsys.readouterr().err  # not silently ignored
    (tmp_path / "taken").write_text("a file, not a folder")
    assert main(["evaluate", "--parts", part, "--baselines", "random", "--store", str(tmp_path / "taken"),
                 "--part-count", "1", "--trays", "1", "--quiet"]) == 2
    assert "taken: cannot make the store folder" in capsys.readouterr().err
    assert (tmp_path / "taken").read_text() == "a file, not a folder"
    assert main(["experiment", "tabel2", "--out", str(tmp_path)]) == 2
    assert "unknown experiment 'tabel2'; use one of boxes, table2" in capsys.readouterr().err


def test_a_settle_after_a_pick_that_fails_with_sleepers_is_run_again_awake(monkeypatch):
    """The failed tray settles again from the same poses with every part awake and its run goes on;
    a second failure ends the run with its reason."""
    import warpick.evaluate as evaluate
    import warpick.pick as pick

    calls, real = [], evaluate.settle

    def settle(scene, seeds, **kwargs):
        piles = real(scene, seeds, **kwargs)
        asleep = kwargs.get("asleep")
        calls.append(None if asleep is None else asleep.copy())
        if asleep is not None and (asleep[0].any() or fail_awake) and len(calls) <= fail_first:
            piles[0].ok, piles[0].reason = False, "penetration 9.9 mm between collision shapes (more than 1 mm)"
        return piles

    monkeypatch.setattr(evaluate, "settle", settle)  # the first settle
    monkeypatch.setattr(pick, "settle", settle)  # those after each pick (settle_after_picks)
    config = ClosedLoopConfig(piles=1, part_count=3, max_attempts=2, proxy="boxes", seed=5, max_failures_in_row=None)
    parts = parts_named("hex_prism")
    fail_first, fail_awake = 2, False  # the first settle after the pick fails with sleepers; the awake one passes
    (tray,) = closed_loop(parts, [_MissEveryTime()], config, progress=False).metrics["policies"]["floor"]["trays"]
    assert calls[0] is None and calls[1][0].any() and not calls[2][0].any(), "settled again with every part awake"
    assert tray["settle_retries"] >= 1 and len(tray["kinds"]) == 2 and tray["ended"] == "budget"
    calls.clear()
    fail_first, fail_awake = 99, True  # it fails awake too: the run ends with the pile's reason
    (tray,) = closed_loop(parts, [_MissEveryTime()], config, progress=False).metrics["policies"]["floor"]["trays"]
    assert tray["ended"] == "pile failed: penetration 9.9 mm between collision shapes (more than 1 mm)"
    assert tray["settle_retries"] == 1 and len(tray["kinds"]) == 1


def test_worker_processes_and_a_store_give_the_same_trays_and_a_stopped_run_resumes(tmp_path, monkeypatch):
    """Two trays, one per task: two worker processes writing a store give the metrics of a plain
    in-process run; a rerun reuses every stored task; a corrupt task file is run again (warned);
    a run stopped after its first task resumes from it; another config is not served stored tasks."""
    import warpick.evaluate as evaluate

    parts = parts_named("hex_prism", "l_bracket")
    config = ClosedLoopConfig(piles=2, part_count=2, max_attempts=2, proxy="boxes", seed=7, trays_per_run=1)
    timings = ("wall_s", "decision_s_per_attempt")
    untimed = lambda r: {k: v for k, v in r.metrics["policies"]["top_most"].items() if k not in timings}  # noqa: E731
    plain = closed_loop(parts, [TopMostPolicy()], config, progress=False)
    together = closed_loop(parts, [TopMostPolicy()], replace(config, trays_per_run=2),
                           progress=False)
    assert untimed(together) == untimed(plain), "a tray's run does not depend on the trays simulated beside it"
    store = tmp_path / "store"
    parallel = closed_loop(parts, [TopMostPolicy()], config, workers=2, store=store, progress=False)
    assert untimed(parallel) == untimed(plain)
    assert len(list(store.glob("*.json"))) == len(list(store.glob("*.npz"))) == 2

    real, calls = evaluate._run_task, []

    def counted(*args, **kwargs):
        calls.append(args[1])  # the task's trays
        if stop_at is not None and len(calls) == stop_at:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(evaluate, "_run_task", counted)
    stop_at = None
    again = closed_loop(parts, [TopMostPolicy()], config, store=store, progress=False)
    assert calls == [] and untimed(again) == untimed(plain)
    for mine, theirs in zip(again.first_depths, plain.first_depths):
        np.testing.assert_array_equal(mine, theirs)
    broken = sorted(store.glob("*trays1-1-*.json"))[0]
    broken.write_text('{"format": "warpick.closed_loop_task", "trays": [')  # cut short, as by a full disk
    with pytest.warns(UserWarning, match="not reused"):
        repaired = closed_loop(parts, [TopMostPolicy()], config, store=store, progress=False)
    assert calls == [[1]] and untimed(repaired) == untimed(plain)
    assert json.loads(broken.read_text())["trays_index"] == [1]
    calls.clear()
    sorted(store.glob("*trays0-0-*.npz"))[0].write_bytes(b"PK\x03\x04 not a zip")  # damaged depths
    with pytest.warns(UserWarning, match="not reused"):
        repaired = closed_loop(parts, [TopMostPolicy()], config, store=store, progress=False)
    assert calls == [[0]] and untimed(repaired) == untimed(plain)
    calls.clear()
    more = closed_loop(parts, [TopMostPolicy()], replace(config, piles=3), store=store, progress=False)
    assert calls == [[2]], "more trays: only the new one runs"
    assert more.metrics["policies"]["top_most"]["trays"][:2] == plain.metrics["policies"]["top_most"]["trays"]

    calls.clear()
    fresh, stop_at = tmp_path / "stopped", 2
    with pytest.raises(KeyboardInterrupt):
        closed_loop(parts, [TopMostPolicy()], config, store=fresh, progress=False)
    assert len(list(fresh.glob("*.json"))) == 1, "the finished task was kept"
    calls.clear()
    stop_at = None
    resumed = closed_loop(parts, [TopMostPolicy()], config, store=fresh, progress=False)
    assert calls == [[1]] and untimed(resumed) == untimed(plain)
    calls.clear()
    other = replace(config, seed=8)
    closed_loop(parts, [TopMostPolicy()], other, store=fresh, progress=False)
    assert calls == [[0], [1]], "another seed: nothing stored is reused"


def test_the_policies_of_a_run_start_from_one_settle(monkeypatch):
    """Each run of trays is dropped and settled once; every policy starts from that (its own copy),
    and their results are those of each policy run alone."""
    import warpick.evaluate as evaluate

    config = ClosedLoopConfig(piles=1, part_count=2, max_attempts=2, proxy="boxes", seed=5)
    parts = parts_named("hex_prism")
    alone = {p.name: closed_loop(parts, [p], config, progress=False).metrics["policies"][p.name]["trays"]
             for p in (TopMostPolicy(), _MissEveryTime())}
    drops, real = [], evaluate.settle

    def settle(scene, seeds, **kwargs):
        drops.append(kwargs.get("poses") is None)
        return real(scene, seeds, **kwargs)

    monkeypatch.setattr(evaluate, "settle", settle)
    report = closed_loop(parts, [TopMostPolicy(), _MissEveryTime()], config, progress=False)
    both = report.metrics["policies"]
    assert drops.count(True) == 1, "one drop and settle for both policies"
    assert {name: m["trays"] for name, m in both.items()} == alone
    (pair,) = report.metrics["paired"].items()
    assert pair[0] == "floor vs top_most" and pair[1]["trays"] == 1
    from warpick.report import _closed_loop_section

    section = "\n".join(_closed_loop_section(report.metrics))
    d = pair[1]["difference"]
    assert f"- floor vs top_most: successes / attempt {d['value']:+.3f} (95 % {d['ci95'][0]:+.3f} to" in section
    lo, hi = both["floor"]["intervals"]["successes_per_attempt"]["ci95_trays"]
    assert f"; {lo:.2f}–{hi:.2f})" in section


def test_the_closed_loops_picks_simulate_every_part_in_the_tray(monkeypatch):
    """A pick's end is the next pick's pile: no part of the tray is parked out of a pick (near-only
    trials let the parts a pick moves pass through the parked ones)."""
    from warpick.pick import TrialRunner

    kept, real = [], TrialRunner._prepare

    def prepare(self, pile, grasp, points):
        queued = real(self, pile, grasp, points)
        kept.append((queued[-1].copy(), pile.present.copy()))
        return queued

    monkeypatch.setattr(TrialRunner, "_prepare", prepare)
    parts = parts_named("hex_prism", "l_bracket")
    closed_loop(parts, [_MissEveryTime()], ClosedLoopConfig(piles=1, part_count=6, max_attempts=2, proxy="boxes", seed=4),
                progress=False)
    assert len(kept) == 2 and all((k == present).all() and present.sum() >= 5 for k, present in kept)


class _DiesInAWorker:
    """The top-most policy, except that a worker process picking tray 1 dies on the spot."""

    name = "dies"

    def __init__(self, seed: int):
        self.seed = seed

    def check(self, *, gripper, camera) -> None:
        return None

    def __call__(self, view: View):
        import multiprocessing
        import os

        if multiprocessing.current_process().name != "MainProcess" and view.pile.seed == self.seed:
            os._exit(3)  # killed: no exception, no answer
        return TopMostPolicy()(view)


def test_a_killed_worker_is_named_and_its_finished_tasks_are_kept(tmp_path, monkeypatch):
    import warpick.evaluate as evaluate
    from warpick.simulate import pile_seed

    parts = parts_named("hex_prism")
    config = ClosedLoopConfig(piles=2, part_count=1, max_attempts=1, proxy="boxes", seed=7, trays_per_run=1)
    store = tmp_path / "store"
    with pytest.raises(WarpickError, match=r"workers stopped \(exit codes .*3.*\) with 1 tasks unfinished; "
                                           "finished tasks are kept"):
        closed_loop(parts, [_DiesInAWorker(pile_seed(7, 1))], config, workers=2, store=store, progress=False)
    assert len(list(store.glob("*.json"))) == 1
    real, calls = evaluate._run_task, []
    monkeypatch.setattr(evaluate, "_run_task", lambda *a, **k: calls.append(a[1]) or real(*a, **k))
    report = closed_loop(parts, [_DiesInAWorker(pile_seed(7, 1))], config, store=store, progress=False)
    assert calls == [[1]] and report.metrics["policies"]["dies"]["attempts"] == 2


def _stored(folder, policy, trial, trays, runs):
    """A store folder holding ``runs`` (TrayRuns of ``trays``) of ``policy`` under the trial settings ``trial``."""
    from warpick.evaluate import TaskStore, _TaskResult

    config = ClosedLoopConfig(piles=len(trays), part_count=3, trial=trial)
    store = TaskStore(folder, parts_named("hex_prism", "l_bracket"), config)
    for k in range(0, len(trays), 2):
        store.save(policy, trays[k:k + 2], _TaskResult(runs[k:k + 2], [None] * len(runs[k:k + 2]), 1.0, 2, 3.0))
    return store


def test_runs_kept_under_other_trial_settings_are_paired_by_tray(tmp_path):
    """Two stores of one policy at two descent depths (their keys differ, so one run cannot pair
    them): the tool reads each folder's trays and pairs them as compare_policies does in memory."""
    import subprocess
    import sys

    from conftest import ROOT
    from warpick.evaluate import TrayRun, stored_tray_runs
    from warpick.metrics import compare_policies
    from warpick.pick import TrialConfig

    rng = np.random.default_rng(3)
    kinds = [["success"] * int(k) + ["miss"] * int(3 - k) for k in rng.integers(0, 4, size=8)]
    stats = lambda i: {"part_count": 3, "resting_share": 0.1 * i, "floor_coverage": 0.5, "height_m": 0.05,  # noqa: E731
                       "visible_count": 3, "visible_share": 1.0, "top_part_resting": False, "supported_share": None}
    shallow = [TrayRun(pile_seed=100 + i, parts=3, kinds=k, picked=k.count("success"), pile_stats=stats(i))
               for i, k in enumerate(kinds)]
    deep = [TrayRun(pile_seed=100 + i, parts=3, kinds=k[::-1][:2] + ["blocked"], picked=k[::-1][:2].count("success"))
            for i, k in enumerate(kinds)]
    _stored(tmp_path / "a", TopMostPolicy(), TrialConfig(near_margin_m=None), list(range(8)), shallow)
    _stored(tmp_path / "b", TopMostPolicy(), TrialConfig(near_margin_m=None, grasp_depth_m=0.025), list(range(2, 8)),
            deep[2:])
    got = stored_tray_runs(tmp_path / "a", "top_most")
    assert list(got) == list(range(8)) and got[5] == shallow[5]
    script = [sys.executable, str(ROOT / "benchmarks" / "compare_closed_loop.py")]
    out = subprocess.run(script + [f"d15={tmp_path / 'a'}:top_most", f"d25={tmp_path / 'b'}:top_most"],
                         capture_output=True, text=True, check=True).stdout
    figures = json.loads(out.strip().splitlines()[-1])
    assert figures["trays"] == 6  # trays 2-7, the ones both ran
    # Their piles (kept by the first store only): trays 2-7's resting shares 0.2-0.7, median 0.45.
    assert figures["piles"]["trays_with_statistics"] == 6 and figures["piles"]["resting_share"]["median"] == 0.45
    assert "trays' piles (median of 6): 3 parts, 45% resting on others" in out
    alone = subprocess.run(script + [f"x={tmp_path / 'b'}:top_most", f"y={tmp_path / 'b'}:top_most"],
                           capture_output=True, text=True, check=True).stdout
    assert "trays' piles: no statistics (none of the 6 trays kept them" in alone
    assert figures["runs"]["d15"]["successes"] == sum(r.picked for r in shallow[2:])
    assert figures["paired"]["d25 vs d15"] == json.loads(json.dumps(compare_policies(shallow[2:], deep[2:])))

    # Another store's tray 4 was another bin: refused, naming the tray; an unknown name lists those kept.
    other = [replace(r, pile_seed=r.pile_seed + (i == 2)) for i, r in enumerate(deep[2:])]
    _stored(tmp_path / "c", TopMostPolicy(), TrialConfig(near_margin_m=None), list(range(2, 8)), other)
    result = subprocess.run(script + [f"a={tmp_path / 'a'}:top_most", f"c={tmp_path / 'c'}:top_most"],
                            capture_output=True, text=True)
    assert result.returncode != 0 and "tray 4" in result.stderr and "Traceback" not in result.stderr
    with pytest.raises(WarpickError, match="policies stored: top_most"):
        stored_tray_runs(tmp_path / "a", "graspability")

    # A damaged file is left out with a warning; the same tray kept twice (two builds) is refused.
    damaged = sorted((tmp_path / "b").glob("*.json"))[0]
    damaged.write_text("{cut")
    with pytest.warns(UserWarning, match="not read"):
        assert sorted(stored_tray_runs(tmp_path / "b", "top_most")) == [4, 5, 6, 7]
    _stored(tmp_path / "a", TopMostPolicy(), TrialConfig(near_margin_m=None, hold_s=0.2), [0, 1], shallow[:2])
    with pytest.raises(WarpickError, match="tray 0 .* stored twice"):
        stored_tray_runs(tmp_path / "a", "top_most")
