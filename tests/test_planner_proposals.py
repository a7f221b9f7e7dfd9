"""A planner ranking the graspability index's proposals: its N best distinct candidates, plain and
checked (PlannerPolicy(proposals=N, checked_proposals=...)), and bench_top_pick.py, which re-ranks
logged proposals offline."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from warpick import WarpickError
from warpick.export import export_planner
from warpick.gripper import Gripper
from warpick.planner import Planner

from test_planner import LATTICE_FEATURES, LATTICE_NET, _depth, _save_checkpoint


def test_a_planner_ranking_the_graspability_proposals_takes_the_best_scored_distinct_one(tmp_path):
    """PlannerPolicy(proposals=N): the graspability index's N best distinct candidates (a plain greedy
    pass), each scored alone; the pick is the best scored, and a failed one is not proposed again."""
    import math
    import pickle

    from warpick.camera import OrthoCamera, heights_from_depth
    from warpick.policies import GraspabilityPolicy, PlannerPolicy, View
    from warpick.tray import Tray

    path = _save_checkpoint(tmp_path / "m.ckpt", LATTICE_NET, LATTICE_FEATURES, opening_m=0.03)
    export_planner(path, tmp_path / "p.pt", image_hw=(96, 96))
    camera = OrthoCamera(96, 96, 0.002)
    depth = _depth(4, size=96).numpy()
    points = heights_from_depth(depth, camera)

    class _Scene:
        tray, gripper, opening_m = Tray(), Gripper(), 0.03

    def view(failed=()):
        return View(depth, camera, points, None, _Scene(), np.random.default_rng(0), list(failed))

    policy = PlannerPolicy(tmp_path / "p.pt", proposals=5)
    assert policy.name == "cnn:p+g5"
    candidates, _, uv = GraspabilityPolicy().ranked(view())

    def proposed(failed):
        taken = []
        for i, (x, y, yaw) in enumerate(candidates):
            def near(g):
                dyaw = abs((yaw - g[2] + math.pi / 2) % math.pi - math.pi / 2)
                return math.hypot(x - g[0], y - g[1]) <= 0.01 and dyaw <= math.pi / 16
            if any(near(f) for f in failed) or any(near(candidates[j]) for j in taken):
                continue
            taken.append(i)
            if len(taken) == 5:
                return taken
        return taken

    planner = Planner.load(tmp_path / "p.pt")
    failed = []
    for _ in range(2):
        taken = proposed([(g.x_m, g.y_m, g.yaw_rad) for g in failed])
        p = [float(planner.score(depth, uv[i:i + 1, 0], uv[i:i + 1, 1], candidates[i:i + 1, 2])[0]) for i in taken]
        best = candidates[taken[int(np.argmax(p))]]
        grasp = policy(view(failed))
        np.testing.assert_allclose([grasp.x_m, grasp.y_m, grasp.yaw_rad], best, atol=1e-6)
        assert grasp.opening_m == 0.03
        failed.append(grasp)
    assert (failed[0].x_m, failed[0].y_m, failed[0].yaw_rad) != (failed[1].x_m, failed[1].y_m, failed[1].yaw_rad)
    again = pickle.loads(pickle.dumps(policy))  # a worker process loads it again, proposals included
    assert again.proposals == 5 and again.name == policy.name
    with pytest.raises(WarpickError, match="proposals must be >= 0"):
        PlannerPolicy(tmp_path / "p.pt", proposals=-1)


BARS = ((20, 20), (20, 60), (60, 30), (66, 70))
"""Rows and columns of :func:`_bars_depth`'s bars' corners (pixels)."""


def _bars_depth(size=96) -> np.ndarray:
    """Four 6 x 14 px bars, 20 mm high, on a floor 0.5 m away: at 2 mm pixels narrow across (12 mm),
    wide along (28 mm)."""
    depth = np.full((size, size), 0.5, np.float32)
    for r, c in BARS:
        depth[r:r + 6, c:c + 14] = 0.48
    return depth


def test_checked_proposals_are_the_checked_index_choices_and_the_planner_takes_its_most_probable(tmp_path):
    """PlannerPolicy(checked_proposals=True): the proposals are the index's best distinct candidates
    that pass both checks, found by brute force over its ranked list (and equal to
    graspability+dc+gw's choices one after the other, each told the ones before failed: the order
    of on-policy trials); the pick is the most probable of them, and none failed is proposed again."""
    import math
    import pickle

    from warpick.camera import OrthoCamera, heights_from_depth
    from warpick.grasps import Grasp, closing_contacts, descent_blockage_m
    from warpick.candidates import NARROW_GRIP_SHARE, clear_distinct
    from warpick.policies import POLICIES, GraspabilityPolicy, PlannerPolicy, View
    from warpick.tray import Tray

    path = _save_checkpoint(tmp_path / "m.ckpt", LATTICE_NET, LATTICE_FEATURES, opening_m=0.03)
    export_planner(path, tmp_path / "p.pt", image_hw=(96, 96))
    planner = Planner.load(tmp_path / "p.pt")
    rule = planner.descent_rule
    camera = OrthoCamera(96, 96, 0.002)
    depth = _bars_depth()
    points = heights_from_depth(depth, camera)

    class _Scene:
        tray, gripper, opening_m = Tray(), Gripper(), 0.03

    def view(failed=()):
        return View(depth, camera, points, None, _Scene(), np.random.default_rng(0), list(failed), descent=rule)

    candidates, _, uv = GraspabilityPolicy().ranked(view())

    def near(a, b):
        dyaw = abs((a[2] - b[2] + math.pi / 2) % math.pi - math.pi / 2)
        return math.hypot(a[0] - b[0], a[1] - b[1]) <= 0.01 and dyaw <= math.pi / 16

    def passes(c):
        g = Grasp(*map(float, c), 0.03)
        return (descent_blockage_m(points, g, _Scene(), **rule) <= 0.0
                and closing_contacts(points, g, _Scene(), **rule)[0] <= NARROW_GRIP_SHARE * 0.03)

    def proposed(failed, count=5):
        taken = []
        for i, c in enumerate(candidates):
            if any(near(c, f) for f in failed) or any(near(c, candidates[j]) for j in taken) or not passes(c):
                continue
            taken.append(i)
            if len(taken) == count:
                break
        return taken

    expected = proposed([])
    assert len(expected) >= 3  # the bars give several narrow grips
    np.testing.assert_array_equal(clear_distinct(view(), candidates, 5, opening_m=0.03, rule=rule, grip=True), expected)
    index, seen, chosen = POLICIES["graspability+dc+gw"](), view(), []
    for _ in range(len(expected)):
        g = index(seen)
        chosen.append([g.x_m, g.y_m, g.yaw_rad])
        seen.failed.append(g)
    np.testing.assert_allclose(chosen, candidates[expected], atol=1e-6)

    policy = PlannerPolicy(tmp_path / "p.pt", proposals=5, descent_check=True, grip_check=True, checked_proposals=True)
    assert policy.name == "cnn:p+cg5+dc+gw"
    failed = []
    for _ in range(2):
        taken = proposed([(g.x_m, g.y_m, g.yaw_rad) for g in failed])
        p = planner.score(depth, uv[taken, 0], uv[taken, 1], candidates[taken, 2])
        grasp = policy(view(failed))
        np.testing.assert_allclose([grasp.x_m, grasp.y_m, grasp.yaw_rad], candidates[taken[int(np.argmax(p))]],
                                   atol=1e-6)
        failed.append(grasp)
    again = pickle.loads(pickle.dumps(policy))
    assert again.checked_proposals and again.name == policy.name
    with pytest.raises(WarpickError, match="checked proposals"):
        PlannerPolicy(tmp_path / "p.pt", proposals=5, checked_proposals=True)  # no check to pass
    with pytest.raises(WarpickError, match="checked proposals"):
        PlannerPolicy(tmp_path / "p.pt", descent_check=True, checked_proposals=True)  # no proposals


def test_the_top_pick_bench_takes_each_piles_most_probable_proposal_and_pairs_it_with_the_source(tmp_path):
    """bench_top_pick.py on two logged piles of three candidates each: the planner's choice per pile is
    its most probable candidate (Planner.score, brute force here), set beside the source's first
    (trial 0); the counts, wins, losses and within-pile ROC area follow from the logged outcomes;
    --checked leaves out the candidates the logged depth shows blocked."""
    from warpick.camera import OrthoCamera
    from warpick.log import ShardWriter
    from warpick.tray import Tray

    path = _save_checkpoint(tmp_path / "m.ckpt", LATTICE_NET, LATTICE_FEATURES, opening_m=0.03)
    export_planner(path, tmp_path / "p.pt", image_hw=(96, 96))
    planner = Planner.load(tmp_path / "p.pt")
    camera = OrthoCamera(96, 96, 0.002)
    depth = _bars_depth()
    info = {"camera": camera.to_dict(), "tray": Tray().to_dict(), "parts": []}
    (u0, v0), (u1, v1), (u2, v2), (u3, v3) = ((c + 7, r + 3) for r, c in BARS)  # the bars' centres
    # across a bar (pi/2: closing along v, 12 mm: passes the checks), along one (28 mm) and on the bare floor
    piles = {"p0": [(u0, v0, np.pi / 2, True), (u1, v1, 0.0, False), (48, 85, 0.0, True)],
             "p1": [(10, 48, 0.0, False), (u2, v2, np.pi / 2, True), (u3, v3, 0.0, False)]}
    with ShardWriter(tmp_path / "s.mcap", metadata={"config": {}}) as writer:
        for pile, trials in piles.items():
            writer.write_pile(pile, depth, info, time_ns=0)
            for i, (u, v, yaw, ok) in enumerate(trials):
                x, y, _ = camera.pixel_to_world(np.array(u), np.array(v), 0.5)
                writer.write_trial({"pile_id": pile, "trial_index": i, "x_m": float(x), "y_m": float(y), "u_px": u,
                                    "v_px": v, "yaw_rad": yaw, "opening_m": 0.03, "success": ok,
                                    "kind": "success" if ok else "miss", "grip_opening_m": 0.0, "grasp_source": "policy"},
                                   time_ns=0)
            writer.write_trial({"pile_id": pile, "trial_index": 3, "x_m": 0.0, "y_m": 0.0, "u_px": 48, "v_px": 48,
                                "yaw_rad": 0.0, "opening_m": 0.03, "success": True, "kind": "success",
                                "grip_opening_m": 0.0, "grasp_source": "sampled"}, time_ns=0)  # not the source's
    bench = [sys.executable, str(Path(__file__).resolve().parent.parent / "benchmarks" / "bench_top_pick.py"),
             str(tmp_path / "p.pt"), str(tmp_path / "s.mcap"), "--source", "policy"]
    result = subprocess.run(bench, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    figures = json.loads(result.stdout.strip().splitlines()[-1])
    chosen, pairs = [], []
    for trials in piles.values():
        u, v, yaw, ok = (np.array(c) for c in zip(*trials))
        p = planner.score(depth, u, v, yaw)
        chosen.append(bool(ok[int(np.argmax(p))]))
        pairs += [float(a > b) + 0.5 * float(a == b) for a, sa in zip(p, ok) for b, sb in zip(p, ok) if sa and not sb]
    assert figures["piles"] == 2 and figures["mean_proposals"] == 3
    assert figures["graspability"]["successes"] == 1 and figures["any"]["successes"] == 2
    assert figures["mean"]["share"] == pytest.approx(0.5) and figures["planner"]["successes"] == sum(chosen)
    paired = figures["paired"]
    assert (paired["only_planner"], paired["only_graspability"]) == (int(chosen[1]), int(not chosen[0]))
    assert paired["difference"] == pytest.approx((sum(chosen) - 1) / 2)
    within = figures["within_pile_auc"]
    assert within["planner"] == pytest.approx(np.mean(pairs)) and within["pairs"] == len(pairs)
    assert within["source_order"] == pytest.approx(2 / 4)  # p0: 1 of 2 pairs in order; p1: 1 of 2
    from types import SimpleNamespace

    from warpick.camera import heights_from_depth
    from warpick.grasps import Grasp, closing_contacts, descent_blockage_m, descent_rule
    from warpick.candidates import NARROW_GRIP_SHARE

    points, scene, rule = heights_from_depth(depth, camera), SimpleNamespace(gripper=Gripper(), tray=Tray(),
                                                                               opening_m=0.03), descent_rule()
    passing = []
    for trials in piles.values():
        for u, v, yaw, _ in trials:
            x, y, _ = camera.pixel_to_world(np.array(u), np.array(v), 0.5)
            g = Grasp(float(x), float(y), yaw, 0.03)
            passing.append(descent_blockage_m(points, g, scene, **rule) <= 0.0
                           and closing_contacts(points, g, scene, **rule)[0] <= NARROW_GRIP_SHARE * 0.03)
    assert passing == [True, False, False, False, True, False]
    checked = subprocess.run(bench + ["--checked"], capture_output=True, text=True)
    assert checked.returncode == 0, checked.stderr
    checked = json.loads(checked.stdout.strip().splitlines()[-1])
    assert checked["checked_share"] == pytest.approx(np.mean(passing))
    assert checked["mean_proposals"] == 1 and checked["graspability"]["successes"] == 2  # the passing one alone
    bad = subprocess.run(bench + ["--top", "0"], capture_output=True, text=True)
    assert bad.returncode == 2 and "--top must be at least 1" in bad.stderr
