"""The planner's descent check: the policy's, the artefact's (TorchScript) and Planner.plan's, each
against the simulator's rule (warpick.grasps.descent_blockage_m)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from warpick import WarpickError
from warpick.cli import main
from warpick.export import STATUS, export_planner
from warpick.gripper import Gripper
from warpick.planner import Planner

from conftest import ROOT
from test_planner import LATTICE_FEATURES, LATTICE_NET, _save_checkpoint, _shelf_depth


def test_a_planner_with_the_descent_check_skips_the_candidates_whose_fingers_land_on_what_it_sees(tmp_path):
    """descent_check: the most probable candidate whose descent the depth does not show blocked
    (descent_blockage_m, by the planner's recorded rule); all blocked: the most probable untried one."""
    import pickle

    from warpick.camera import OrthoCamera, heights_from_depth
    from warpick.grasps import Grasp, descent_blockage_m
    from warpick.policies import PlannerPolicy, View, policy_identity
    from warpick.tray import Tray

    path = _save_checkpoint(tmp_path / "m.ckpt", LATTICE_NET, LATTICE_FEATURES, opening_m=0.03)
    export_planner(path, tmp_path / "p.pt", image_hw=(96, 96))
    camera = OrthoCamera(96, 96, 0.002)
    depth = np.full((96, 96), 0.5, np.float32)
    depth[44:52, 44:52] = 0.48  # a 2 cm tall part at the image centre, 16 mm square
    depth[40:56, 56:60] = 0.47  # a taller one beside it, under the +x finger of a grasp at yaw 0
    points = heights_from_depth(depth, camera)

    class _Scene:
        tray, gripper, opening_m = Tray(), Gripper(), 0.03

    centre = points[48, 48, :2]
    candidates = np.array([[centre[0], centre[1], 0.0], [centre[0], centre[1], np.pi / 2], [-0.03, -0.03, 0.0]])
    rule = Planner.load(tmp_path / "p.pt").metadata["descent"]
    blockage = [descent_blockage_m(points, Grasp(*c, 0.03), _Scene(), **rule) for c in candidates]
    assert blockage[0] > 0.0 >= max(blockage[1:])  # yaw 0 lands on the neighbour; across it, clear; the floor, clear

    def view(failed=()):
        return View(depth, camera, points, None, _Scene(), np.random.default_rng(0), list(failed))

    def chosen(policy, p, failed=()):
        policy.ranked = lambda v: (candidates, np.array(p))  # the network's scores, fixed
        seen = view(failed)
        g = policy(seen)
        k = int(np.flatnonzero((np.abs(candidates - [g.x_m, g.y_m, g.yaw_rad]) < 1e-9).all(axis=1))[0])
        assert seen.score == p[k]  # its own p for the grasp it answered, kept by the closed loop
        return k

    checked, plain = PlannerPolicy(tmp_path / "p.pt", descent_check=True), PlannerPolicy(tmp_path / "p.pt")
    assert chosen(plain, [0.9, 0.6, 0.1]) == 0 and chosen(checked, [0.9, 0.6, 0.1]) == 1
    assert chosen(checked, [0.9, 0.6, 0.95]) == 2  # the most probable clear one
    tried = [Grasp(*candidates[1], 0.03)]
    assert chosen(checked, [0.9, 0.6, 0.1], tried) == 2  # the clear one failed already: the next clear one
    everything = [Grasp(*candidates[k], 0.03) for k in (1, 2)]
    assert chosen(checked, [0.9, 0.6, 0.1], everything) == 0  # nothing clear untried: the most probable untried
    assert checked.name == "cnn:p+dc" and plain.name == "cnn:p"
    assert pickle.loads(pickle.dumps(checked)).descent_check  # a worker process checks too
    assert policy_identity(checked)["settings"]["descent_check"] is True
    assert "descent_check" not in policy_identity(plain)["settings"]  # the keys of earlier runs stay as they were


def _reference_blockage(planner, depth, u_px, v_px, yaw_rad, wall_height_m=0.08, check="descent"):
    """warpick.grasps.descent_blockage_m of each candidate on the despeckled map, the map a bin's
    interior; ``check="grip"``: closing_contacts' width instead."""
    from warpick.camera import heights_from_depth
    from warpick.features import despeckled_m
    from warpick.grasps import Grasp, closing_contacts, descent_blockage_m
    from warpick.tray import Tray

    grid = planner.grid_camera()
    h, w = depth.shape

    class _Scene:
        tray = Tray(inner_x_m=w * grid.pixel_size_m, inner_y_m=h * grid.pixel_size_m, wall_height_m=wall_height_m)
        gripper, opening_m = Gripper(), float(planner.metadata["opening_m"])

    points = heights_from_depth(despeckled_m(torch.from_numpy(depth)).numpy(), grid)
    out = []
    for u, v, yaw in zip(u_px, v_px, yaw_rad):
        x, y, _ = grid.pixel_to_world(float(u), float(v), grid.position_m[2])
        grasp = Grasp(float(x), float(y), float(yaw), _Scene.opening_m)
        out.append(descent_blockage_m(points, grasp, _Scene(), **planner.descent_rule) if check == "descent"
                   else closing_contacts(points, grasp, _Scene(), **planner.descent_rule)[0])
    return np.array(out)


def test_the_planners_descent_check_equals_the_simulators_rule(tmp_path):
    """PlannerModule.descent_blockage_m (TorchScript, in the artefact) = warpick.grasps.descent_blockage_m
    on the despeckled map, at random positions (some beyond the map: over the walls) and yaws."""
    path = _save_checkpoint(tmp_path / "m.ckpt", LATTICE_NET, LATTICE_FEATURES, opening_m=0.03)
    export_planner(path, tmp_path / "p.pt", image_hw=(96, 96))
    planner = Planner.load(tmp_path / "p.pt")
    depth = _shelf_depth()
    rng = np.random.default_rng(1)
    u, v = (np.concatenate([rng.uniform(-4, 99, 40), rng.uniform(24, 72, 160)]).astype(np.float32) for _ in "uv")
    yaw = rng.uniform(0, np.pi, 200).astype(np.float32)
    found = planner.module.descent_blockage_m(torch.from_numpy(depth), *map(torch.from_numpy, (u, v, yaw)), 0.08)
    expected = _reference_blockage(planner, depth, u, v, yaw)
    assert (expected > 0).sum() >= 20 and (expected <= 0).sum() >= 20  # both kinds among them
    assert found.numpy() == pytest.approx(expected, abs=1e-6)
    taller = planner.module.descent_blockage_m(torch.from_numpy(depth), *map(torch.from_numpy, (u, v, yaw)), 0.5)
    assert (taller.numpy() >= found.numpy() - 1e-7).all() and (taller.numpy() > found.numpy() + 1e-3).any()


def test_the_planners_grip_check_equals_closing_contacts_and_answers_the_best_narrow_clear_grip(tmp_path, monkeypatch,
                                                                                               capsys):
    """PlannerModule.grip_width_m (TorchScript) = closing_contacts' width on the despeckled map; with
    both checks, forward's best is the most probable clear candidate whose width is at most the
    metadata's max_width_m (brute force over its candidates), none such: the most probable clear one;
    Planner.plan ranks the narrow clear ones first. An artefact without the check is refused."""
    path = _save_checkpoint(tmp_path / "m.ckpt", LATTICE_NET, LATTICE_FEATURES, opening_m=0.03)
    export_planner(path, tmp_path / "p.pt", image_hw=(96, 96))
    planner = Planner.load(tmp_path / "p.pt")
    assert planner.metadata["grip_check"]["max_width_m"] == pytest.approx(0.015)
    depth = _shelf_depth()
    depth[60:66, 20:40] = 0.485  # a 12 mm wide bar, 15 mm high: narrow grips across it
    rng = np.random.default_rng(2)
    u, v = (rng.uniform(8, 88, 200).astype(np.float32) for _ in "uv")
    yaw = rng.uniform(0, np.pi, 200).astype(np.float32)
    found = planner.module.grip_width_m(torch.from_numpy(depth), *map(torch.from_numpy, (u, v, yaw))).numpy()
    expected = _reference_blockage(planner, depth, u, v, yaw, check="grip")
    assert np.isnan(expected).sum() >= 20 and (expected <= 0.015).sum() >= 10 and (expected > 0.015).sum() >= 20
    np.testing.assert_array_equal(np.isnan(found), np.isnan(expected))
    assert found[~np.isnan(found)] == pytest.approx(expected[~np.isnan(expected)], abs=1e-6)

    out = planner(torch.from_numpy(depth), descent_check=True, grip_check=True)
    g = out["grasps"].double().numpy()
    blockage = _reference_blockage(planner, depth, g[:, 0], g[:, 1], g[:, 2])
    width = _reference_blockage(planner, depth, g[:, 0], g[:, 1], g[:, 2], check="grip")
    clear, narrow = blockage <= 0.0, (blockage <= 0.0) & (width <= 0.015)
    assert narrow.any() and (clear & ~narrow).any()
    assert out["best"].tolist() == g[np.flatnonzero(narrow)[np.argmax(g[narrow, 3])]].astype(np.float32).tolist()
    np.testing.assert_array_equal(np.isnan(out["grip_width_m"].numpy()), np.isnan(width))
    plain = planner(torch.from_numpy(depth), descent_check=True)
    assert plain["grip_width_m"].numel() == 0
    assert plain["best"].tolist() == g[np.flatnonzero(clear)[np.argmax(g[clear, 3])]].astype(np.float32).tolist()
    floor = np.full((96, 96), 0.5, np.float32)  # nothing to close on anywhere: every descent clear, no grip narrow
    out = planner(torch.from_numpy(floor), descent_check=True, grip_check=True)
    assert np.isnan(out["grip_width_m"].numpy()).all()
    assert out["best"].tolist() == planner(torch.from_numpy(floor), descent_check=True)["best"].tolist()

    checked = planner.plan(depth, descent_check=True, grip_check=True)
    assert checked.status == "grasp" and checked.best["grip_width_m"] <= 0.015
    ranks = [(c["descent_blockage_m"] > 0.0, not (c["grip_width_m"] is not None and c["grip_width_m"] <= 0.015))
             for c in checked.ranked]
    assert ranks == sorted(ranks)  # clear and narrow first, then clear, then blocked
    assert "grip_width_m" not in planner.plan(depth, descent_check=True).best
    with pytest.raises(WarpickError, match="give descent_check=True"):
        planner.plan(depth, grip_check=True)
    np.save(tmp_path / "d.npy", depth)
    assert main(["plan", str(tmp_path / "p.pt"), str(tmp_path / "d.npy"), "--descent-check", "--grip-check",
                 "--json"]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["grip_width_m"] <= 0.015

    class _Old(torch.nn.Module):  # an artefact exported before the grip check
        def __init__(self, module):
            super().__init__()
            self.inner = module

        def forward(self, depth_m, min_p: float = 0.0, descent_check: bool = False, wall_height_m: float = 0.08):
            return self.inner(depth_m, min_p, descent_check, wall_height_m)

        def descent_blockage_m(self, *args):
            return self.inner.descent_blockage_m(*args)

    monkeypatch.setattr(planner, "module", _Old(planner.module))
    with pytest.raises(WarpickError, match="exported before the grip check"):
        planner.plan(depth, descent_check=True, grip_check=True)


def test_plan_with_the_descent_check_never_answers_a_candidate_it_sees_blocked(tmp_path, monkeypatch, capsys):
    """Planner.plan(descent_check=True): each candidate's descent_blockage_m (the module's, as the
    simulator's rule on the despeckled map), the most probable clear one the best; none clear: ``blocked``."""
    path = _save_checkpoint(tmp_path / "m.ckpt", LATTICE_NET, LATTICE_FEATURES, opening_m=0.03)
    export_planner(path, tmp_path / "p.pt", image_hw=(96, 96))
    planner = Planner.load(tmp_path / "p.pt")
    depth = _shelf_depth()
    raw = planner(torch.from_numpy(depth))["grasps"].double().numpy()
    reference = _reference_blockage(planner, depth, raw[:, 0], raw[:, 1], raw[:, 2])
    expected = {(u, v, round(yaw, 6)): b for (u, v, yaw, _), b in zip(raw.tolist(), reference)}
    blocked = [k for k, b in expected.items() if b > 0.0]
    clear = [k for k, b in expected.items() if b <= 0.0]
    assert blocked and clear
    favoured = {blocked[0]: 0.9, clear[-1]: 0.7}  # fixed scores: a blocked candidate the most probable

    class _Scored(torch.nn.Module):  # the planner's module with fixed p
        def __init__(self, module):
            super().__init__()
            self.inner = module

        def forward(self, depth_m, min_p: float = 0.0, descent_check: bool = False, wall_height_m: float = 0.08):
            out = dict(self.inner(depth_m, min_p, descent_check, wall_height_m))
            g = out["grasps"].clone()
            for i, (u, v, yaw) in enumerate(g[:, :3].double().tolist()):
                g[i, 3] = favoured.get((u, v, round(yaw, 6)), 0.5)
            out["grasps"] = g
            return out

        def descent_blockage_m(self, *args):
            return self.inner.descent_blockage_m(*args)

    real = planner.module
    monkeypatch.setattr(planner, "module", _Scored(real))
    plain, checked = planner.plan(depth), planner.plan(depth, descent_check=True)
    assert (plain.best["u_px"], plain.best["v_px"]) == blocked[0][:2] and "descent_blockage_m" not in plain.best
    assert (checked.best["u_px"], checked.best["v_px"], checked.best["yaw_rad"]) == pytest.approx(clear[-1])
    assert checked.status == "grasp" and checked.best["descent_blockage_m"] <= 0.0
    for c in checked.ranked:
        assert c["descent_blockage_m"] == pytest.approx(expected[(c["u_px"], c["v_px"], c["yaw_rad"])], abs=1e-6)
    shown = [c["descent_blockage_m"] > 0.0 for c in checked.ranked]
    assert shown == sorted(shown)  # the clear ones first
    monkeypatch.setattr(planner, "module", real)

    shelf = np.full((96, 96), 0.43, np.float32)  # a flat 70 mm top: every descent lands on it
    assert planner.plan(shelf).status == "grasp" and planner.plan(shelf, descent_check=True).status == "blocked"
    assert int(planner(torch.from_numpy(shelf), descent_check=True)["status"]) == STATUS.index("blocked")
    np.save(tmp_path / "shelf.npy", shelf)
    assert main(["plan", str(tmp_path / "p.pt"), str(tmp_path / "shelf.npy"), "--descent-check"]) == 0
    assert "nothing to pick: every candidate's descent" in capsys.readouterr().out
    assert main(["plan", str(tmp_path / "p.pt"), str(tmp_path / "shelf.npy"), "--descent-check", "--json"]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["status"] == "blocked"
    with pytest.raises(WarpickError, match="wall_height_m must be a height >= 0 m"):
        planner.plan(shelf, descent_check=True, wall_height_m=-0.01)


def test_the_planner_descends_by_its_training_trials_rule_and_refuses_trials_of_another(tmp_path, capsys):
    """The checkpoint's recorded descent rule (the training trials') goes into the metadata and the
    artefact's check, as the simulator's rule at that depth; export can set another depth; a
    planner policy refuses trials that aim the tips otherwise (its labels assumed its depth)."""
    from warpick.camera import OrthoCamera
    from warpick.grasps import descent_rule
    from warpick.pick import TrialConfig
    from warpick.policies import PlannerPolicy

    deep = descent_rule(TrialConfig(grasp_depth_m=0.025))
    path = _save_checkpoint(tmp_path / "m.ckpt", LATTICE_NET, LATTICE_FEATURES, opening_m=0.03, descent=deep)
    export_planner(path, tmp_path / "deep.pt", image_hw=(96, 96))
    export_planner(path, tmp_path / "shallow.pt", image_hw=(96, 96), grasp_depth_m=0.015)
    planner, shallow = Planner.load(tmp_path / "deep.pt"), Planner.load(tmp_path / "shallow.pt")
    assert planner.descent_rule == deep and shallow.descent_rule == descent_rule()
    depth = _shelf_depth()
    rng = np.random.default_rng(2)
    u, v = (rng.uniform(24, 72, 120).astype(np.float32) for _ in "uv")
    yaw = rng.uniform(0, np.pi, 120).astype(np.float32)
    at = [torch.from_numpy(depth), *map(torch.from_numpy, (u, v, yaw)), 0.08]
    found, found_shallow = planner.module.descent_blockage_m(*at).numpy(), shallow.module.descent_blockage_m(*at).numpy()
    assert found == pytest.approx(_reference_blockage(planner, depth, u, v, yaw), abs=1e-6)
    assert found_shallow == pytest.approx(_reference_blockage(shallow, depth, u, v, yaw), abs=1e-6)
    assert (found >= found_shallow - 1e-7).all() and (found > found_shallow + 1e-3).any()  # deeper tips land sooner

    camera, gripper = OrthoCamera(96, 96, 0.002), Gripper()
    policy = PlannerPolicy(tmp_path / "deep.pt", descent_check=True)
    policy.check(gripper=gripper, camera=camera, trial=TrialConfig(grasp_depth_m=0.025))
    with pytest.raises(WarpickError, match=r"deep.pt: its descent rule differs from the trials' \(grasp_depth_m 25 mm "
                                           r"against 15 mm.*--grasp-depth-mm"):
        policy.check(gripper=gripper, camera=camera, trial=TrialConfig())
    PlannerPolicy(tmp_path / "shallow.pt").check(gripper=gripper, camera=camera, trial=None)  # None: the defaults

    assert main(["export", str(path), "--out", str(tmp_path / "p20.pt"), "--height-px", "96", "--width-px", "96",
                 "--grasp-depth-mm", "20"]) == 0
    assert "finger tips 20 mm below the surface" in capsys.readouterr().out
    assert Planner.load(tmp_path / "p20.pt").descent_rule["grasp_depth_m"] == pytest.approx(0.02)
    with pytest.raises(WarpickError, match="finger tips 60 mm below the surface reach past the fingers' length"):
        export_planner(path, tmp_path / "p60.pt", image_hw=(96, 96), grasp_depth_m=0.06)
    assert not (tmp_path / "p60.pt").exists()


def test_evaluate_and_simulate_refuse_a_planner_whose_descent_is_not_the_trials(tmp_path, capsys):
    """--grasp-depth-mm sets the trials' depth; a planner trained (or exported) for another is refused
    before anything is simulated, with the fix in the message; a depth past the fingers, too."""
    path = _save_checkpoint(tmp_path / "m.ckpt", LATTICE_NET, LATTICE_FEATURES, opening_m=0.03)
    export_planner(path, tmp_path / "p.pt", image_hw=(96, 96))  # 15 mm: no rule recorded, the defaults
    part = str(ROOT / "data" / "parts" / "l_bracket.obj")
    assert main(["evaluate", "--parts", part, "--baselines", "--planner", f"r={tmp_path / 'p.pt'}",
                 "--grasp-depth-mm", "25", "--quiet"]) == 2
    assert "grasp_depth_m 15 mm against 25 mm" in capsys.readouterr().err
    assert main(["simulate", "--parts", part, "--piles", "1", "--policy", str(tmp_path / "p.pt"),
                 "--grasp-depth-mm", "25", "--out", str(tmp_path / "s.mcap"), "--quiet"]) == 2
    assert "grasp_depth_m 15 mm against 25 mm" in capsys.readouterr().err
    assert not list(tmp_path.glob("s*.mcap"))
    assert main(["evaluate", "--parts", part, "--baselines", "graspability", "--grasp-depth-mm", "60", "--quiet"]) == 2
    assert "reach past the fingers' length (60 mm)" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["evaluate", "--parts", part, "--baselines", "graspability", "--grasp-depth-mm", "-2"])
    assert "--grasp-depth-mm: must be >= 0" in capsys.readouterr().err
