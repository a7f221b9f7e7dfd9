"""The ``warpick`` command line: decompose's table, JSON and preview; one-line errors."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from warpick.cli import main

from conftest import ROOT

PARTS = ROOT / "data" / "parts"


def test_decompose_table_json_and_preview(tmp_path, cache_dir, capsys):
    out, png = tmp_path / "res" / "boxes.json", tmp_path / "preview.png"
    rc = main(["decompose", str(PARTS / "l_bracket.obj"), str(PARTS / "hex_prism.obj"), "--max-boxes", "4",
               "--out", str(out), "--preview", str(png)])
    assert rc == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split() == ["part", "boxes", "coverage", "excess", "seconds"]
    rows = {line.split()[0]: line.split() for line in lines[1:3]}
    assert set(rows) == {"l_bracket", "hex_prism"}
    assert int(rows["l_bracket"][1]) >= 2 and float(rows["l_bracket"][2]) >= 0.95
    doc = json.loads(out.read_text())
    assert doc["format"] == "warpick.decomposition"
    part = doc["parts"][0]
    assert part["name"] == "l_bracket" and part["params"]["max_boxes"] == 4 and part["quaternion_order"] == "xyzw"
    assert len(part["boxes"]) == int(rows["l_bracket"][1])
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # The second run is served from the cache and says so.
    assert main(["decompose", str(PARTS / "l_bracket.obj"), "--max-boxes", "4"]) == 0
    assert "(cached)" in capsys.readouterr().out
    # --method paper is the paper's boxes by name: the same entry, the same row.
    assert main(["decompose", str(PARTS / "l_bracket.obj"), "--max-boxes", "4", "--method", "paper"]) == 0
    again = capsys.readouterr().out.splitlines()[1]
    assert "(cached)" in again and again.split()[:4] == rows["l_bracket"][:4]


def test_hulls_table_header(cache_dir, capsys):
    assert main(["decompose", str(PARTS / "l_bracket.obj"), "--method", "hulls"]) == 0
    assert capsys.readouterr().out.split()[1] == "hulls"


def test_bad_mesh_is_one_line_and_nothing_is_written(tmp_path, cache_dir, capsys):
    bad = tmp_path / "broken.stl"
    bad.write_bytes(b"\x00garbage" * 20)
    out = tmp_path / "keep.json"
    out.write_text("previous results\n")
    rc = main(["decompose", str(PARTS / "l_bracket.obj"), str(bad), "--out", str(out)])
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"warpick: error: {bad}: ")
    assert "empty mesh" in err[0] or "not a mesh" in err[0]
    assert out.read_text() == "previous results\n"


def test_millimetre_file_hint_and_units_flag(tmp_path, cache_dir, capsys, box_mesh):
    path = tmp_path / "mm.obj"
    box_mesh.copy().apply_scale(1000).export(path)
    assert main(["decompose", str(path)]) == 2
    assert "--units mm" in capsys.readouterr().err
    assert main(["decompose", str(path), "--units", "mm"]) == 0


def test_repair_is_reported(tmp_path, cache_dir, capsys, box_mesh):
    import trimesh

    path = tmp_path / "holed.stl"
    trimesh.Trimesh(box_mesh.vertices, box_mesh.faces[1:]).export(path)
    assert main(["decompose", str(path)]) == 0
    assert f"warpick: warning: {path}: repaired: closed 3 open edges" in capsys.readouterr().err


def test_output_folder_is_refused(tmp_path, capsys):
    assert main(["decompose", str(PARTS / "l_bracket.obj"), "--out", str(tmp_path)]) == 2
    assert "is a folder" in capsys.readouterr().err


@pytest.mark.parametrize("flag", [["--max-boxes", "0"], ["--method", "spheres"]])
def test_bad_flags_exit_with_usage(flag, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["decompose", str(PARTS / "l_bracket.obj"), *flag])
    assert exc.value.code == 2
    assert "error: argument" in capsys.readouterr().err


@pytest.mark.parametrize("command, flag", [("evaluate", "--proposals"), ("simulate", "--policy-proposals")])
def test_a_negative_proposal_count_exits_with_usage(command, flag, capsys):
    with pytest.raises(SystemExit) as exc:
        main([command, "--parts", str(PARTS / "l_bracket.obj"), flag, "-1"])
    assert exc.value.code == 2
    assert f"error: argument {flag}" in capsys.readouterr().err


def test_console_script_runs():
    result = subprocess.run([sys.executable, "-m", "warpick.cli", "--version"], capture_output=True, text=True)
    assert result.returncode == 0 and result.stdout.startswith("warpick ")


@pytest.mark.parametrize("command", ["simulate", "evaluate"])
def test_a_bad_gripper_file_is_one_line_and_nothing_is_written(tmp_path, capsys, command):
    import yaml

    from warpick.gripper import Gripper

    bad = tmp_path / "gripper.yaml"
    bad.write_text(yaml.safe_dump({**Gripper().to_dict(), "grip_force_n": -5.0}))
    out = tmp_path / "run.mcap"
    args = {"simulate": ["--piles", "1", "--out", str(out)], "evaluate": ["--out", str(tmp_path / "loop.json")]}[command]
    assert main([command, "--parts", str(PARTS / "hex_prism.obj"), "--gripper", str(bad), *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"warpick: error: {bad}: ") and "grip_force_n must be a number > 0" in err[0]
    assert list(tmp_path.iterdir()) == [bad]


@pytest.mark.parametrize("flags, message", [
    (["--random-share", "5"], "random share must lie between 0 and 1"),
    (["--random-share", "-1"], "random share must lie between 0 and 1"),
    (["--piles", "1", "--workers", "2"], "2 workers for 1 piles: .* use at most 1 workers"),
])
def test_simulate_refuses_shares_and_workers_that_make_no_sense(tmp_path, capsys, flags, message):
    import re

    args = ["simulate", "--parts", str(PARTS / "hex_prism.obj"), "--out", str(tmp_path / "run.mcap"), "--piles", "2"]
    assert main(args + flags) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and re.search(message, err[0])
    assert not list(tmp_path.iterdir()), "nothing written"


def test_a_part_wider_than_the_gripper_opens_is_warned_about():
    import trimesh

    from warpick.errors import UngraspableWarning
    from warpick.gripper import Gripper
    from warpick.mesh import Part
    from warpick.simulate import _warn_ungraspable

    crate = Part("crate", trimesh.creation.box((0.08, 0.09, 0.1)))
    with pytest.warns(UngraspableWarning, match=r"crate: its narrowest side \(80 mm\) is wider than the gripper opens \(70 mm\)"):
        _warn_ungraspable([crate], Gripper())
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _warn_ungraspable([crate], Gripper(max_opening_m=0.085))  # opens wider: no warning


def test_a_full_contact_buffer_names_the_command_line_option(tmp_path, capsys):
    out = tmp_path / "run.mcap"
    assert main(["simulate", "--parts", str(PARTS / "hex_nut.obj"), "--part-count", "3", "--piles", "1",
                 "--trials-per-pile", "1", "--worlds", "1", "--contacts-per-body", "1", "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("warpick: error: the contact buffer is full") and "--contacts-per-body N" in err[-1]


def test_a_target_excess_without_the_refined_method_is_one_line_before_any_output(tmp_path, capsys):
    out = tmp_path / "boxes.json"
    for flags, message in [
        (["--target-excess", "0.1"], "--target-excess applies to the refined method (--method refined), not 'boxes'"),
        (["--method", "refined", "--target-excess", "1.5"], "--target-excess must be a share in [0, 1), got 1.5"),
    ]:
        assert main(["decompose", str(PARTS / "hex_prism.obj"), "--out", str(out), *flags]) == 2
        captured = capsys.readouterr()
        assert captured.out == "" and captured.err.strip() == f"warpick: error: {message}"
    assert not out.exists()


@pytest.mark.parametrize("script, args", [("bench_top_pick.py", ["missing.pt", "missing.mcap"]),
                                          ("bench_crop_frame.py", ["missing.mcap"]),
                                          ("bench_grip_rule.py", ["missing.mcap", "--source", "graspability"]),
                                          ("bench_checks.py", ["missing.mcap"]),
                                          ("compare_closed_loop.py", ["a=missing.store:x", "b=missing.store:y"])])
def test_benchmarks_answer_bad_input_in_one_line(tmp_path, script, args):
    result = subprocess.run([sys.executable, str(ROOT / "benchmarks" / script), *args], capture_output=True, text=True,
                            cwd=tmp_path)
    err = result.stderr.strip().splitlines()
    assert result.returncode == 2 and len(err) == 1, result.stderr
    assert err[0].startswith(f"{script}: error: missing.") and "Traceback" not in result.stderr


def test_label_noise_bench_refuses_a_negative_descent_depth():
    result = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_label_noise.py"), "missing.mcap",
                             "--grasp-depth-mm", "-5"], capture_output=True, text=True)
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert result.stderr.strip().splitlines()[-1].endswith(
        "error: --grasp-depth-mm must be a depth >= 0 below the surface, got -5")


@pytest.mark.parametrize("setting, message", [("30,relax", "expected ITER[,relax=R][,unweighted]"),
                                              ("thirty", "expected ITER[,relax=R][,unweighted]"),
                                              ("30,relax=2.5", "iterations must be >= 1 and relax in (0, 2)")])
def test_overlap_bench_names_a_solver_setting_it_cannot_read(setting, message):
    result = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_trial_overlap.py"), "--iterations", "60",
                             setting], capture_output=True, text=True)
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert f"error: setting {setting!r}: {message}" in result.stderr.strip().splitlines()[-1]


def test_grip_rule_bench_refuses_a_steepness_that_is_not_an_angle_of_a_slope():
    result = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_grip_rule.py"), "missing.mcap",
                             "--source", "graspability", "--min-steepness-deg", "95"], capture_output=True, text=True)
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert result.stderr.strip().splitlines()[-1].endswith("error: --min-steepness-deg must be an angle in [0, 90], got 95")


def test_grip_rule_bench_picks_per_pile_the_first_candidate_whose_contacts_are_steep(tmp_path):
    """Two piles of one lying cylinder (r = 12 mm, tips under its axis: its sides, steep): on the
    first, the source's first candidate closes on the bare floor (logged a miss) and its second on
    the cylinder (a success), so the rule takes the second; on the other the first is on the cylinder."""
    import json

    from warpick.camera import OrthoCamera
    from warpick.log import ShardWriter
    from warpick.tray import Tray

    from test_pick import _lying_cylinder_depth

    camera = OrthoCamera(400, 400, 0.00025)
    depth = _lying_cylinder_depth(camera, 0.012, 0.0)
    info = {"camera": camera.to_dict(), "tray": Tray().to_dict(), "parts": []}
    on_floor = {"x_m": -0.04, "y_m": 0.035, "kind": "miss", "success": False, "grip_opening_m": 0.0}
    on_cylinder = {"x_m": 0.0, "y_m": 0.0, "kind": "success", "success": True, "grip_opening_m": 0.0235}
    with ShardWriter(tmp_path / "s.mcap", metadata={"config": {}}) as writer:
        for pile, trials in (("p0", [on_floor, on_cylinder]), ("p1", [on_cylinder, on_floor])):
            writer.write_pile(pile, depth, info, time_ns=0)
            for i, t in enumerate(trials):
                writer.write_trial({"pile_id": pile, "trial_index": i, "yaw_rad": 0.0, "opening_m": 0.04,
                                    "grasp_source": "policy", **t}, time_ns=0)
    result = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_grip_rule.py"), str(tmp_path / "s.mcap"),
                             "--source", "policy"], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    figures = json.loads(result.stdout.strip().splitlines()[-1])
    first = figures["first_choice"]
    assert (first["source"]["k"], first["rule"]["k"], first["better"], first["worse"]) == (1, 2, 1, 0)
    assert figures["trials"] == 4 and figures["width_vs_grip"]["trials"] == 2
    assert abs(figures["width_vs_grip"]["median_abs_diff_m"] - 0.0005) < 0.0008  # 24 mm seen, 23.5 mm logged
    (steep,) = [b for b in figures["by_steepness_deg"] if b["range"][0] == 75]
    assert steep["success"]["k"] == steep["success"]["n"] == 2


def test_the_checks_bench_makes_the_whole_image_scans_choices(tmp_path):
    """bench_checks.py on a logged pile of a lying cylinder and a box: first_clear's +dc and +dc+gw
    choices are the whole-image reference loop's."""
    import json

    from warpick.camera import OrthoCamera
    from warpick.log import ShardWriter
    from warpick.tray import Tray

    from test_pick import _lying_cylinder_depth

    camera = OrthoCamera(200, 200, 0.0008)
    info = {"camera": camera.to_dict(), "tray": Tray().to_dict(), "parts": []}
    with ShardWriter(tmp_path / "s.mcap", metadata={"config": {}}) as writer:
        writer.write_pile("p0", _lying_cylinder_depth(camera, 0.012, 0.4), info, time_ns=0)
        writer.write_trial({"pile_id": "p0", "trial_index": 0, "x_m": 0.0, "y_m": 0.0, "yaw_rad": 0.0, "opening_m": 0.04,
                            "kind": "success", "success": True, "grip_opening_m": 0.02, "grasp_source": "policy"},
                           time_ns=0)
    result = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_checks.py"), str(tmp_path / "s.mcap")],
                            capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    figures = json.loads(result.stdout.strip().splitlines()[-1])
    assert figures["piles"] == 1 and figures["choices_differing"] == 0 and figures["image_px"] == [200, 200]


def test_the_summary_line_counts_the_parts_left_after_prepicks():
    """simulate's pile line names the parts dropped, or (after prepicks, part_count None) the median
    of what the piles have left."""
    from warpick.piles import describe_statistics, summarize

    stats = [{"part_count": n, "resting_share": 0.5, "floor_coverage": 0.6, "height_m": 0.08, "visible_count": 20,
              "visible_share": 0.3, "top_part_resting": True} for n in (70, 75, 79)]
    assert describe_statistics(summarize(stats), None).startswith("piles (median of 3): 75 parts, 50% resting on others, ")
    assert describe_statistics(summarize(stats), 79).startswith("piles (median of 3): 79 parts, ")
    assert "no statistics" in describe_statistics(summarize([]))


def test_evaluate_runs_each_planner_once_per_descent_check_value(monkeypatch, capsys):
    """--descent-check off on: each planner twice, named apart; on alone: checked, under its name;
    on without a planner: refused, not ignored; the same for --grip-check, crossed with it."""
    import warpick.evaluate
    import warpick.policies

    made = []

    class _Planner:
        def __init__(self, path, *, name=None, proposals=0, descent_check=False, grip_check=False,
                     checked_proposals=False):
            made.append((name, proposals, descent_check, grip_check) + (("checked",) if checked_proposals else ()))

    class _Stop(Exception):
        pass

    def stop(*args, **kwargs):
        raise _Stop

    monkeypatch.setattr(warpick.policies, "PlannerPolicy", _Planner)
    monkeypatch.setattr(warpick.evaluate, "closed_loop", stop)
    base = ["evaluate", "--parts", str(PARTS / "l_bracket.obj"), "--baselines", "--planner", "r=p.pt", "--quiet"]
    with pytest.raises(_Stop):
        main([*base, "--proposals", "16", "--descent-check", "off", "on"])
    assert made == [("r", 16, False, False), ("r+dc", 16, True, False)]
    made.clear()
    with pytest.raises(_Stop):
        main([*base, "--descent-check", "on"])
    assert made == [("r", 0, True, False)]
    made.clear()
    with pytest.raises(_Stop):
        main([*base, "--descent-check", "on", "--grip-check", "off", "on"])
    assert made == [("r", 0, True, False), ("r+gw", 0, True, True)]
    for flag in ("--descent-check", "--grip-check"):
        assert main(["evaluate", "--parts", str(PARTS / "l_bracket.obj"), "--baselines", "graspability",
                     flag, "on", "--quiet"]) == 2
        assert f"{flag} on is for planners" in capsys.readouterr().err
    made.clear()
    with pytest.raises(_Stop):  # checked proposals: for the planners with proposals and the check
        main([*base, "--proposals", "0", "16", "--descent-check", "on", "--grip-check", "on", "--checked-proposals"])
    assert made == [("r", 0, True, True), ("r+cg16", 16, True, True, "checked")]
    for args in (["--proposals", "16"], ["--descent-check", "on"]):  # no check to pass, or no proposals
        assert main([*base, *args, "--checked-proposals"]) == 2
        assert "--checked-proposals are the index's best candidates" in capsys.readouterr().err


def test_grasp_depth_reaches_the_trials_of_simulate_and_evaluate(monkeypatch, tmp_path):
    """--grasp-depth-mm [mm] is the trials' TrialConfig.grasp_depth_m [m] in both commands (the shards
    log it: training and the planner read it back); the rest of the trial settings stay."""
    import warpick.evaluate
    import warpick.simulate

    seen = []

    class _Stop(Exception):
        pass

    def stop(parts, out_or_policies, config, **kwargs):
        seen.append(config.trial)
        raise _Stop

    monkeypatch.setattr(warpick.simulate, "simulate", stop)
    monkeypatch.setattr(warpick.evaluate, "closed_loop", stop)
    part = str(PARTS / "l_bracket.obj")
    with pytest.raises(_Stop):
        main(["simulate", "--parts", part, "--piles", "1", "--grasp-depth-mm", "25", "--out", str(tmp_path / "s.mcap"),
              "--quiet"])
    with pytest.raises(_Stop):
        main(["evaluate", "--parts", part, "--baselines", "graspability+dc", "--grasp-depth-mm", "25", "--quiet"])
    assert [t.grasp_depth_m for t in seen] == [0.025, 0.025]
    assert seen[0].near_margin_m is not None and seen[1].near_margin_m is None  # each command's own defaults kept
