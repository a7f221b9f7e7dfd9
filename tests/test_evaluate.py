"""Closed-loop picking, the baselines, and the experiments' geometric check, against references."""

from __future__ import annotations

import json
from pathlib import Path
import math
from dataclasses import replace

import numpy as np
import pytest
import torch
import torch.nn.functional as F

import warpick
from warpick import WarpickError
from warpick.camera import OrthoCamera, heights_from_depth
from warpick.cli import main
from warpick.evaluate import ClosedLoopConfig, closed_loop
from warpick.stats import wilson_interval
from warpick.policies import GraspabilityPolicy, TopMostPolicy, View
from warpick.gripper import Gripper
from warpick.pick import TrialConfig
from warpick.log import ShardWriter
from warpick.replay import unrealistic_grips
from warpick.tray import Tray


def _parts(*names):
    found = {p.name: p for p in warpick.bundled_parts()}
    return [found[n] for n in names]


def test_closed_loop_removes_picked_parts_and_counts_consistently(tmp_path, capsys):
    """A tray of 2 parts, 3 attempts, the top-most policy: the CLI path, with its files."""
    out, depth = tmp_path / "loop.json", tmp_path / "first.npy"
    assert main(["evaluate", "--parts", *[str(p.source) for p in _parts("hex_prism", "l_bracket")], "--part-count", "2",
                 "--trays", "1", "--attempts", "3", "--baselines", "top_most", "--proxy", "boxes", "--seed", "3",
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


def test_policies_face_the_same_trays_and_names_must_differ():
    config = ClosedLoopConfig(piles=1, part_count=1, max_attempts=1, proxy="boxes", seed=5)
    parts = _parts("hex_prism")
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


class _MissEveryTime:
    """A policy that grasps the empty floor opposite the tray's part."""

    name = "floor"

    def check(self, *, gripper, camera) -> None:
        return None

    def __call__(self, view: View):
        from warpick.grasps import Grasp

        xy = view.pile.poses[view.pile.present][0, :2]
        return Grasp(float(-0.06 * np.sign(xy[0])), float(-0.06 * np.sign(xy[1])), 0.0, view.scene.opening_m)


def test_a_tray_run_ends_after_three_failures_in_a_row_and_a_non_policy_is_refused():
    config = ClosedLoopConfig(piles=1, part_count=1, max_attempts=6, proxy="boxes", seed=5)
    parts = _parts("hex_prism")
    m = closed_loop(parts, [_MissEveryTime()], config, progress=False).metrics["policies"]["floor"]
    (tray,) = m["trays"]
    assert tray["kinds"] == ["miss"] * 3 and tray["ended"] == "failures"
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


def _brute_force_level(policy: GraspabilityPolicy, gripper: Gripper, opening_m: float, hz: np.ndarray, level: float,
                       yaw_index: int, row: int, col: int, wall_m: float) -> float:
    """The index at one cell by explicit geometry: every cell's centre tested against the
    closing rectangle and the finger rectangles at this yaw."""
    cell = policy.cell_m
    rows, cols = hz.shape
    vv, uu = np.mgrid[-rows:2 * rows, -cols:2 * cols]
    heights = np.full(vv.shape, wall_m)  # outside the image: the walls
    heights[rows:2 * rows, cols:2 * cols] = hz
    du, dv = (uu - col) * cell, (vv - row) * cell
    phi = -yaw_index * math.pi / policy.yaws
    along, across = du * math.cos(phi) + dv * math.sin(phi), -du * math.sin(phi) + dv * math.cos(phi)
    in_width = np.abs(across) <= gripper.finger_width_m / 2
    closing = (np.abs(along) <= opening_m / 2) & in_width
    reach = opening_m / 2 + gripper.finger_thickness_m
    fingers = (np.abs(along) > opening_m / 2 - cell / 2) & (np.abs(along) <= reach + cell / 2) & in_width
    contact = (heights[closing] >= level).mean()
    collision = (heights[fingers] > level - policy.grasp_depth_m).any()
    centre = level <= hz[row, col] < level + policy.level_step_m
    return float(contact * (not collision) * centre)


def test_graspability_convolution_equals_explicit_geometry():
    rng = np.random.default_rng(0)
    hz = np.zeros((40, 40), np.float32)
    for _ in range(5):  # a few blocks of 8-30 mm
        r, c = rng.integers(0, 34, 2)
        hz[r : r + rng.integers(4, 12), c : c + rng.integers(4, 12)] = rng.uniform(0.008, 0.03)
    policy, gripper, opening = GraspabilityPolicy(), Gripper(), 0.03
    contact_t, collision_t = policy.templates(gripper, opening)
    pad = contact_t.shape[-1] // 2
    wall = 0.08
    padded = F.pad(torch.from_numpy(hz)[None, None], (pad, pad, pad, pad), value=wall)
    for level in (0.03, 0.02, 0.012):
        maps = policy.level_map(padded, torch.from_numpy(hz), level, contact_t, collision_t).numpy()
        for yaw_index, row, col in [(0, 20, 20), (3, 10, 30), (5, 30, 8), *zip(rng.integers(0, 8, 12),
                                                                                rng.integers(0, 40, 12),
                                                                                rng.integers(0, 40, 12))]:
            expected = _brute_force_level(policy, gripper, opening, hz, level, int(yaw_index), int(row), int(col), wall)
            assert maps[yaw_index, row, col] == pytest.approx(expected, abs=1e-5)


def test_graspability_picks_a_lone_block_across_its_narrow_side():
    """A 20 x 60 mm block, 20 mm high, in the middle of an empty tray: grasp it across 20 mm."""
    camera = OrthoCamera(250, 250, 0.001)
    depth = np.full((250, 250), 0.5, np.float32)
    depth[115:135, 95:155] = 0.48  # v (rows) 20 mm, u (columns) 60 mm: the long axis along world x
    points = heights_from_depth(depth, camera)

    class _Scene:
        tray, gripper, opening_m = Tray(), Gripper(), 0.05

    grasp = GraspabilityPolicy()(View(depth, camera, points, None, _Scene(), np.random.default_rng(0)))
    assert abs(grasp.x_m) <= 0.025 and abs(grasp.y_m) <= 0.004
    assert abs(math.sin(grasp.yaw_rad)) == pytest.approx(1.0, abs=0.1)  # closing along world y


def _shard_with_one_success(path, part, pose, grip_opening_m):
    """One isolated part and one successful trial closing along world x at its centre."""
    with ShardWriter(path, metadata={"config": {}}) as writer:
        info = {"camera": {"kind": "orthographic", "pixel_size_m": 0.0005}, "tray": {},
                "parts": [{"name": part.name, "position_m": pose[:3], "quat_xyzw": pose[3:]}]}
        writer.write_pile("p0", np.full((8, 8), 0.5, np.float32), info, time_ns=0)
        writer.write_trial({"pile_id": "p0", "trial_index": 0, "x_m": pose[0], "y_m": pose[1], "u_px": 4.0,
                            "v_px": 4.0, "yaw_rad": 0.0, "opening_m": 0.05, "grip_opening_m": grip_opening_m,
                            "z_stop_m": 0.0, "success": True, "kind": "success"}, time_ns=0)


@pytest.mark.parametrize("extra_m, unrealistic", [(0.0, False), (0.001, False), (0.006, True)])
def test_unrealistic_grip_is_a_grip_wider_than_the_exact_part(tmp_path, extra_m, unrealistic):
    (cylinder,) = _parts("elliptic_cylinder")
    # Lying on its side (turned about x): the 40 mm axis (mesh z) along world y, so closing along
    # x meets the 30 x 18 mm ellipse's 30 mm axis everywhere along the fingers.
    pose = [0.01, -0.02, 0.02, math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5)]
    exact_width = 0.030
    _shard_with_one_success(tmp_path / "s.mcap", cylinder, pose, exact_width + extra_m)
    ((grip, depth),) = unrealistic_grips([tmp_path / "s.mcap"], {cylinder.name: cylinder})
    assert grip["exact_width_m"] == pytest.approx(exact_width, abs=5e-4)
    assert grip["unrealistic"] is unrealistic and depth.shape == (8, 8)


def test_bad_evaluation_input_is_named(tmp_path, capsys):
    part = str(_parts("hex_prism")[0].source)
    assert main(["evaluate", "--parts", part, "--baselines", "oracle", "--quiet"]) == 2
    assert "unknown baseline 'oracle'; use any of random, top_most, graspability" in capsys.readouterr().err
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


def test_replay_with_the_exact_shape_repeats_a_grasp_from_the_same_pose():
    from scipy.spatial.transform import Rotation

    from warpick.replay import replay
    from warpick.piles import settle
    from warpick.scene import Scene

    (prism,) = _parts("hex_prism")
    scene = Scene([prism], part_count=1, worlds=1)
    (pile,) = settle(scene, [3])
    camera = OrthoCamera()
    depth = scene.depth_renderer(camera).render(pile.poses)
    axis = Rotation.from_quat(pile.poses[0, 3:]).apply([0.0, 0.0, 1.0])  # the prism's long axis
    across = float(np.arctan2(axis[1], axis[0]) + np.pi / 2)
    x, y = (float(c) for c in pile.poses[0, :2])
    record = {"pose": pile.poses[0].tolist(), "camera": camera.to_dict(), "yaw_rad": across, "opening_m": 0.04}
    grips = [({**record, "x_m": x, "y_m": y}, depth), ({**record, "x_m": x + 0.06, "y_m": y}, depth)]
    assert replay(prism, grips) == [True, False]  # centred across the prism holds it; 6 cm off misses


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


def test_replaying_logged_trials_with_their_own_geometry_repeats_their_outcomes(tmp_path):
    """replay_trials on whole piles: the same proxy gives the logged outcomes back; the parts must be the run's."""
    from warpick.replay import replay_trials
    from warpick.simulate import SimulateConfig, simulate

    parts = [p for p in warpick.bundled_parts() if p.name in ("hex_prism", "hex_nut")]
    config = SimulateConfig(piles=2, trials_per_pile=4, worlds=2, part_count=4, image_px=64, seed=5)
    simulate(parts, tmp_path / "run.mcap", config, progress=False)
    again = replay_trials([tmp_path / "run.mcap"], parts, proxy="boxes", select=lambda t: True, worlds=4)
    assert len(again) == 8
    assert all(t["success"] == ok for t, ok in again)  # the same physics from the same state
    assert any(ok for _, ok in again) and any(t["success"] for t, _ in again)
    assert replay_trials([tmp_path / "run.mcap"], parts, select=lambda t: False) == []
    # Variants: each trial's own grasp and the same grasp turned by a quarter turn, every part simulated.
    turned = lambda t: [t, {**t, "yaw_rad": t["yaw_rad"] + math.pi / 2}]  # noqa: E731
    both = replay_trials([tmp_path / "run.mcap"], parts, proxy="boxes", select=lambda t: True, worlds=4,
                         trial=TrialConfig(near_margin_m=None), variants=turned)
    assert [t for t, _ in both] == [t for t, _ in again for _ in range(2)]
    assert [ok for _, ok in both[::2]] == [t["success"] for t, _ in again]  # 4 parts: every one was near
    assert [ok for _, ok in both[1::2]] != [ok for _, ok in both[::2]]
    with pytest.raises(WarpickError, match="give the run's parts in its order"):
        replay_trials([tmp_path / "run.mcap"], parts[::-1], proxy="boxes", limit=1)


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
    parts = _parts("hex_prism")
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

    parts = _parts("hex_prism", "l_bracket")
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
    parts = _parts("hex_prism")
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
    parts = _parts("hex_prism", "l_bracket")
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

    parts = _parts("hex_prism")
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


def test_a_model_that_answers_one_class_is_not_learned():
    from warpick.experiments import learned

    constant = {"TP": 96, "FP": 96, "FN": 0, "TN": 0}  # calls everything a success: F 0.667, accuracy 0.5
    assert learned(constant)["learned"] is False and learned(constant)["test_accuracy"] == 0.5
    weak = {"TP": 55, "FP": 45, "FN": 45, "TN": 55}  # 0.55 on 200: its interval still reaches 0.5
    assert wilson_interval(110, 200)[0] < 0.5 and learned(weak)["learned"] is False
    good = {"TP": 70, "FP": 30, "FN": 30, "TN": 70}
    assert learned(good) == {"test_accuracy": 0.7, "test_accuracy_ci95": [round(x, 3) for x in wilson_interval(140, 200)],
                             "learned": True}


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
    part = _parts("hex_prism")[0]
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

    part = _parts("hex_prism")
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


def test_jittered_grasps_move_position_and_yaw_by_the_given_spreads():
    from warpick.replay import jittered_grasps

    record = {"x_m": 0.1, "y_m": -0.2, "yaw_rad": 1.0, "opening_m": 0.04, "trial_index": 7}
    moved = jittered_grasps(record, np.random.default_rng(3), 4000, position_sd_m=0.002, yaw_sd_rad=0.05)
    offsets = np.array([[g["x_m"] - 0.1, g["y_m"] + 0.2, g["yaw_rad"] - 1.0] for g in moved])
    np.testing.assert_allclose(offsets.std(axis=0), [0.002, 0.002, 0.05], rtol=0.05)
    assert np.all(np.abs(offsets.mean(axis=0)) < 3 * np.array([0.002, 0.002, 0.05]) / np.sqrt(4000))  # 3 standard errors
    assert all(g["opening_m"] == 0.04 and g["trial_index"] == 7 for g in moved) and record["x_m"] == 0.1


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
