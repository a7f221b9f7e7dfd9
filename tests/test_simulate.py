"""Generation runs: shards, same seed -> same records, progress, the simulate and inspect commands."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

import warpick
from warpick.cli import main
from warpick.log import read_shard
from warpick.simulate import SimulateConfig, shard_paths, simulate

from conftest import ROOT

TINY = SimulateConfig(piles=2, trials_per_pile=2, worlds=2, part_count=3, image_px=64)


@pytest.fixture(scope="module")
def parts():
    by_name = {p.name: p for p in warpick.bundled_parts()}
    return [by_name["hex_prism"], by_name["hex_nut"]]


def _strip(record: dict) -> dict:
    return {k: v for k, v in record.items() if k != "timings"}


def test_run_logs_every_trial_and_repeats(tmp_path, parts):
    a = simulate(parts, tmp_path / "a.mcap", TINY, progress=False)
    b = simulate(parts, tmp_path / "b.mcap", TINY, progress=False)
    assert a.piles == b.piles == 2 and a.trials + 2 * sum(a.discarded.values()) == 4 and b.trials == a.trials
    assert set(a.timings_s) == {"settle", "prepick", "render", "stats", "pick", "write"} and a.timings_s["pick"] > 0
    assert a.timings_s["prepick"] == 0.0
    sa, sb = read_shard(tmp_path / "a.mcap"), read_shard(tmp_path / "b.mcap")
    assert not sa.truncated and len(sa.trials) == a.trials
    assert [_strip(t) for t in sa.trials] == [_strip(t) for t in sb.trials]
    trial = sa.trials[0]
    assert {"x_m", "y_m", "u_px", "v_px", "yaw_rad", "opening_m", "descent_depth_m", "success", "lifted_count",
            "kind", "proxy", "timings"} <= set(trial)
    info = sa.piles[trial["pile_id"]]["info"]
    assert info["camera"]["kind"] == "orthographic" and len(info["parts"]) == 3
    assert all(len(p["mesh_sha256"]) == 64 and len(p["quat_xyzw"]) == 4 for p in info["parts"])
    assert info["drop"] == "column" and info["spilled"] == 0 and all(p["present"] for p in info["parts"])
    stats = info["stats"]
    assert stats["part_count"] == 3 and 0.0 <= stats["resting_share"] <= 1.0 and 0.0 < stats["floor_coverage"] < 1.0
    assert stats in a.pile_stats
    depth = sa.piles[trial["pile_id"]]["depth"]
    assert depth.shape == (64, 64) and depth.dtype == np.float32
    # u, v of the grasp is where the camera sees x, y.
    cam = TINY.camera()
    np.testing.assert_allclose(cam.world_to_pixel(np.array([trial["x_m"], trial["y_m"], 0.0])),
                               [trial["u_px"], trial["v_px"]], atol=1e-6)


def test_prepicked_piles_are_the_fresh_ones_less_what_their_picks_lifted(tmp_path, parts):
    """The same seeds with and without prepicks: a pile picked 0 times is the fresh pile; one picked
    once by the top-most rule lost the fresh pile's highest part (its centre is aimed at), and its
    statistics count what is left."""
    config = SimulateConfig(piles=3, trials_per_pile=1, worlds=3, part_count=4, image_px=64, seed=2,
                            prepick_policy="top_most")
    fresh = read_shard(simulate(parts, tmp_path / "a.mcap", config, progress=False).paths[0])
    report = simulate(parts, tmp_path / "b.mcap", replace(config, prepicks=1), progress=False)
    assert report.timings_s["prepick"] > 0
    picked = read_shard(report.paths[0])
    attempts, tops_lifted = [], 0
    for pile_id, pile in picked.piles.items():
        info, before = pile["info"], fresh.piles[pile_id]["info"]
        done = info["prepicks"]
        attempts.append(done["attempts"])
        present = [q["present"] for q in info["parts"]]
        assert info["stats"]["part_count"] == sum(present) == 4 - done["removed"]
        if done["attempts"] == 0:
            assert info["parts"] == before["parts"]
            np.testing.assert_array_equal(pile["depth"], fresh.piles[pile_id]["depth"])
        elif done["picked"] == 1:
            top = int(np.argmax([q["position_m"][2] for q in before["parts"]]))
            assert not present[top] and done["removed"] >= 1
            tops_lifted += 1
    assert sorted(attempts) == [0, 1, 1]  # the seeded counts of seed 2 (0 to 1 each)
    assert tops_lifted >= 1, "a pick lifted the top-most part"
    assert all(p["info"]["prepicks"] is None for p in fresh.piles.values())
    with pytest.raises(warpick.WarpickError, match="prepicks must be >= 0"):
        simulate(parts, tmp_path / "c.mcap", replace(config, prepicks=-1), progress=False)


def test_a_pile_discarded_after_a_prepick_records_its_prepicks(tmp_path, parts, monkeypatch):
    """A heap that fails to settle again after a prepick is discarded, counted under the pick that
    broke it, and its info still says what picked it (injected: every prepicked heap fails)."""
    import warpick.policies as policies

    real = policies.pick_round

    def failing(*args, **kwargs):
        picks = real(*args, **kwargs)
        for w in args[4]:  # the worlds that picked
            picks.piles[w].ok, picks.piles[w].reason = False, "blew up (injected)"
        return picks

    monkeypatch.setattr(policies, "pick_round", failing)
    config = SimulateConfig(piles=3, trials_per_pile=1, worlds=3, part_count=4, image_px=64, seed=2,
                            prepick_policy="top_most", prepicks=1)
    report = simulate(parts, tmp_path / "a.mcap", config, progress=False)
    infos = [p["info"] for p in read_shard(report.paths[0]).piles.values()]
    assert report.discarded == {"settling after pick 1: blew up (injected)": 2}  # seed 2 picks two of its piles once
    assert report.trials == 1
    for info in infos:
        assert info["ok"] == (info["prepicks"]["attempts"] == 0)
        if not info["ok"]:
            assert info["reason"] == "settling after pick 1: blew up (injected)" and info["stats"] is None


def test_a_last_batch_with_idle_worlds_logs_only_its_own_piles(tmp_path, parts):
    """3 piles in batches of 2 worlds: the second batch fills its idle world with a settled pile that is
    neither rendered nor logged (it once crashed the run: its pile index was looked up)."""
    config = SimulateConfig(piles=3, trials_per_pile=1, worlds=2, part_count=1, image_px=32, seed=4)
    report = simulate(parts[:1], tmp_path / "a.mcap", config, progress=False)
    shard = read_shard(tmp_path / "a.mcap")
    assert report.piles == 3 and sorted(shard.piles) == [f"4-{i:06d}" for i in range(3)]
    assert len(shard.trials) == report.trials == 3 - sum(report.discarded.values())


def test_existing_output_is_kept(tmp_path, parts):
    out = tmp_path / "keep.mcap"
    out.write_bytes(b"precious")
    with pytest.raises(warpick.WarpickError, match="keep.mcap: exists"):
        simulate(parts, out, TINY, progress=False)
    assert out.read_bytes() == b"precious"


def test_shard_names():
    assert shard_paths("runs/x.mcap", 1) == [shard_paths("runs/x.mcap", 1)[0]]
    assert [p.name for p in shard_paths("runs/x.mcap", 2)] == ["x-w0.mcap", "x-w1.mcap"]


def test_simulate_and_inspect_commands(tmp_path, capsys):
    out, png = tmp_path / "run.mcap", tmp_path / "pile.png"
    prism = str(ROOT / "data" / "parts" / "hex_prism.obj")
    rc = main(["simulate", "--parts", prism, "--part-count", "2", "--piles", "2", "--trials-per-pile", "2",
               "--worlds", "2", "--image-px", "48", "--out", str(out), "--quiet"])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "trials" in printed and f"wrote {out}" in printed and "resting on others" in printed
    assert main(["inspect", str(out), "--png", str(png)]) == 0
    printed = capsys.readouterr().out
    assert "complete" in printed and "outcomes:" in printed
    assert "piles (median of 2): 2 parts" in printed and "of the floor covered" in printed
    assert png.read_bytes()[:4] == b"\x89PNG"
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(out.read_bytes()[: out.stat().st_size // 2])
    assert main(["inspect", str(cut)]) == 0
    assert "TRUNCATED" in capsys.readouterr().out
    assert main(["simulate", "--parts", prism, "--piles", "1", "--counts", "1", "2", "--out", str(tmp_path / "x.mcap")]) == 2
    assert "2 --counts for 1 --parts" in capsys.readouterr().err
    assert main(["simulate", "--parts", prism, "--piles", "1", "--part-count", "3", "--fill", "0.5",
                 "--out", str(tmp_path / "x.mcap")]) == 2
    assert "--part-count and --fill both say how many parts a pile has; give one" in capsys.readouterr().err
    with pytest.raises(SystemExit) as stop:  # argparse's own usage error
        main(["simulate", "--parts", prism, "--piles", "1", "--fill", "-1", "--out", str(tmp_path / "x.mcap")])
    assert stop.value.code == 2 and "argument --fill: must be > 0, got -1" in capsys.readouterr().err
    assert not (tmp_path / "x.mcap").exists()


def test_two_workers_write_two_shards(tmp_path, parts):
    config = SimulateConfig(piles=2, trials_per_pile=1, worlds=1, workers=2, part_count=2, image_px=32)
    report = simulate(parts, tmp_path / "run.mcap", config, progress=False)
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["run-w0.mcap", "run-w1.mcap"]
    shards = [read_shard(tmp_path / n) for n in names]
    assert sum(len(s.trials) for s in shards) == report.trials
    assert [len(s.piles) for s in shards] == [1, 1]
    # The same piles as a one-worker run: pile i's seed does not depend on the split.
    single = simulate(parts, tmp_path / "one.mcap", SimulateConfig(**{**config.__dict__, "workers": 1}), progress=False)
    one = read_shard(tmp_path / "one.mcap")
    first = {k: v["info"]["parts"] for k, v in shards[0].piles.items()}
    assert all(one.piles[k]["info"]["parts"] == v for k, v in first.items())
    assert single.piles == 2


def test_fill_sets_the_part_count(parts):
    from warpick.piles import count_for_fill

    resolved = SimulateConfig(fill=0.5).for_parts(parts)
    assert resolved.part_count == count_for_fill(parts, 0.5) and resolved.fill == 0.5
    assert SimulateConfig().for_parts(parts).part_count == count_for_fill(parts, 1.0)  # the stacked default
    assert SimulateConfig(part_count=7, fill=3.0).for_parts(parts).part_count == 7


def test_an_overflowing_bin_stops_before_any_work(tmp_path, capsys):
    prism = str(ROOT / "data" / "parts" / "hex_prism.obj")
    out = tmp_path / "full.mcap"
    assert main(["simulate", "--parts", prism, "--part-count", "3000", "--piles", "1", "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "the bin overflows: 3000 parts stack higher than 0.6 m" in err and "fit" in err
    assert not out.exists()


def test_overwrite_removes_every_shard_of_the_old_run_and_a_second_run_is_refused(tmp_path, parts):
    from warpick._runs import run_lock

    out = tmp_path / "run.mcap"
    for name in ("run-w0.mcap", "run-w1.mcap", "run-w1.mcap.partial", "run-w1-notes.mcap", "other.mcap"):
        (tmp_path / name).write_bytes(b"old")
    with pytest.raises(warpick.WarpickError, match="run-w0.mcap: exists; .* --overwrite \\(which removes every shard"):
        simulate(parts, out, TINY, progress=False)
    for name in ("run-w0.mcap", "run-w1.mcap"):
        (tmp_path / name).unlink()
    with pytest.raises(warpick.WarpickError, match="run-w1.mcap.partial: left by a run that did not finish"):
        simulate(parts, out, TINY, progress=False)
    with run_lock(out):  # another run holds the lock: refused before anything is touched
        with pytest.raises(warpick.WarpickError, match="run.mcap.lock: another warpick run is writing these shards"):
            simulate(parts, out, TINY, progress=False, overwrite=True)
    assert (tmp_path / "run-w1.mcap.partial").read_bytes() == b"old"
    report = simulate(parts, out, TINY, progress=False, overwrite=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["other.mcap", "run-w1-notes.mcap", "run.mcap"]
    assert report.paths == [out] and len(read_shard(out).trials) == report.trials


def _simulate_process(out, *flags):
    import subprocess
    import sys

    prism = str(ROOT / "data" / "parts" / "hex_prism.obj")
    return subprocess.Popen([sys.executable, "-m", "warpick.cli", "simulate", "--parts", prism, "--part-count", "2",
                             "--piles", "60", "--trials-per-pile", "2", "--worlds", "1", "--image-px", "48",
                             "--out", str(out), "--quiet", *flags], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def _wait_for_piles(paths, proc, count=1, timeout_s=240.0):
    """Until every shard (read while being written) holds ``count`` piles."""
    import time

    start = time.monotonic()
    while time.monotonic() - start < timeout_s:
        assert proc.poll() is None, proc.communicate()
        try:
            if all(len(read_shard(p).piles) >= count for p in paths):
                return
        except warpick.WarpickError:  # nothing written yet
            pass
        time.sleep(0.5)
    raise AssertionError(f"no {count} piles in {paths} after {timeout_s} s")


def _whole_piles(shard, trials_per_pile):
    counts = {pid: sum(t["pile_id"] == pid for t in shard.trials) for pid in shard.piles}
    return all("depth" in p and p["info"] is not None for p in shard.piles.values()), counts


def test_a_killed_run_keeps_whole_piles_and_refuses_a_concurrent_writer(tmp_path, capsys):
    import signal

    from mcap.reader import NonSeekingReader

    from warpick.log import partial_path

    out = tmp_path / "run.mcap"
    proc = _simulate_process(out)
    try:
        _wait_for_piles([partial_path(out)], proc)
        # A second run to the same --out, even with --overwrite, is refused and harms nothing.
        prism = str(ROOT / "data" / "parts" / "hex_prism.obj")
        assert main(["simulate", "--parts", prism, "--part-count", "2", "--piles", "1", "--out", str(out),
                     "--overwrite", "--quiet"]) == 2
        assert "another warpick run is writing these shards now" in capsys.readouterr().err
        assert proc.poll() is None
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        proc.kill()
    assert not out.exists()  # never renamed: no glob of complete shards picks it up
    shard = read_shard(partial_path(out))
    whole, counts = _whole_piles(shard, 2)
    assert shard.truncated and whole and len(shard.piles) >= 1 and set(counts.values()) == {2}
    topics = []
    with open(partial_path(out), "rb") as f:  # the standard reader, up to the last whole chunk
        try:
            for _, channel, _ in NonSeekingReader(f).iter_messages(log_time_order=False):
                topics.append(channel.topic)
        except Exception:
            pass
    assert topics.count("/trial") == len(shard.trials) and topics.count("/pile/depth") == len(shard.piles)
    assert main(["simulate", "--parts", str(ROOT / "data" / "parts" / "hex_prism.obj"), "--piles", "1",
                 "--out", str(out), "--quiet"]) == 2
    assert "run.mcap.partial: left by a run that did not finish" in capsys.readouterr().err


def test_sigterm_reaches_every_worker_which_finishes_its_shard(tmp_path):
    import signal

    from warpick.log import partial_path

    out = tmp_path / "run.mcap"
    proc = _simulate_process(out, "--workers", "2")
    shards = [partial_path(p) for p in shard_paths(out, 2)]
    try:
        _wait_for_piles(shards, proc)
        proc.send_signal(signal.SIGTERM)  # to the parent only, as a scheduler does
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 130 and "interrupted" in err
    for path in shards:  # each worker stopped early and finished its file, which keeps its .partial name
        shard = read_shard(path)
        whole, counts = _whole_piles(shard, 2)
        assert not shard.truncated and whole and 1 <= len(shard.piles) < 30
        assert sorted(counts.values())[1:] == [2] * (len(counts) - 1)  # at most the pile in progress is short


def test_piles_seen_through_a_sensor_are_its_reprojected_noisy_view(tmp_path, capsys):
    """--camera: each pile's image is the sensor's render, made noisy and reprojected (rebuilt here)."""
    from warpick.camera import BinPose, Camera, DepthRenderer
    from warpick.sensor import DepthNoise, reproject
    from warpick.tray import Tray

    out, camera_file = tmp_path / "sensor.mcap", ROOT / "examples" / "python" / "camera.json"
    prism = str(ROOT / "data" / "parts" / "hex_prism.obj")
    assert main(["simulate", "--parts", prism, "--part-count", "3", "--piles", "1", "--trials-per-pile", "1",
                 "--worlds", "1", "--image-px", "64", "--camera", str(camera_file), "--depth-noise", "stereo",
                 "--out", str(out), "--quiet"]) == 0
    capsys.readouterr()
    assert main(["inspect", str(out)]) == 0
    assert "seen through a 848 x 480 px pinhole sensor in 1 piles" in capsys.readouterr().out
    shard = read_shard(out)
    (pile_id, pile), = shard.piles.items()
    info = pile["info"]
    assert 0.0 < info["sensor"]["filled_share"] < 0.5 and info["sensor"]["view_share"] == 1.0
    sensor = Camera.from_file(camera_file).in_bin_frame(BinPose.from_file(camera_file))
    part = warpick.load_part(prism)
    tray = Tray().meshes()
    renderer = DepthRenderer(sensor, [part.mesh, *tray], [0, 0, 0, *range(1, len(tray) + 1)],
                             instance_body=[0, 1, 2, *([-1] * len(tray))])
    poses = np.array([[*p["position_m"], *p["quat_xyzw"]] for p in info["parts"]])
    image = DepthNoise.preset("stereo").apply(renderer.render(poses), np.random.default_rng([0, 0, 2]))
    expected = reproject(image, sensor, SimulateConfig(image_px=64).camera()).depth_m
    np.testing.assert_allclose(pile["depth"], expected, atol=1e-6)
    ortho = tmp_path / "ortho.json"
    ortho.write_text(json.dumps(warpick.OrthoCamera().to_dict()))
    assert main(["simulate", "--parts", prism, "--piles", "1", "--camera", str(ortho),
                 "--out", str(tmp_path / "x.mcap")]) == 2
    assert "--camera simulates a pinhole depth sensor" in capsys.readouterr().err


def test_a_policy_aims_its_share_of_the_trials_at_its_best_distinct_candidates(tmp_path, capsys):
    """``--policy planner.pt``: the planner's best candidate first, then the best that is no repeat
    of it (checked against the planner's raw scores on the logged image); the rest sampled."""
    import math

    import torch

    from warpick.features import FeatureConfig
    from warpick.export import export_planner
    from warpick.planner import Planner

    from test_sensor import _height_seeking_checkpoint

    features = FeatureConfig(crop_px=32, input_px=32, pixel_size_m=0.25 / 64, floor_depth_m=0.5)
    planner_path = tmp_path / "p.pt"
    export_planner(_height_seeking_checkpoint(tmp_path / "m.ckpt", features), planner_path, image_hw=(64, 64))
    out, nut = tmp_path / "run.mcap", str(ROOT / "data" / "parts" / "hex_nut.obj")
    args = ["simulate", "--parts", nut, "--part-count", "4", "--piles", "1", "--trials-per-pile", "4", "--worlds", "1",
            "--image-px", "64", "--quiet"]
    assert main([*args, "--out", str(out), "--policy", str(planner_path)]) == 0
    printed = capsys.readouterr().out
    shard = read_shard(out)
    policy = json.loads(shard.metadata["policy"])
    assert policy["name"] == "cnn:p" and len(policy["weights_sha256"]) == 64
    trials = sorted(shard.trials, key=lambda t: t["trial_index"])
    assert [t["grasp_source"] for t in trials] == ["cnn:p", "cnn:p", "sampled", "sampled"]
    # The run's summary and inspect both split success by what aimed the trials.
    counts = {s: sum(t["success"] for t in trials if t["grasp_source"] == s) for s in ("cnn:p", "sampled")}
    line = f"success by grasp source: cnn:p {counts['cnn:p']}/2 ({counts['cnn:p'] / 2:.0%}), " \
           f"sampled {counts['sampled']}/2 ({counts['sampled'] / 2:.0%})"
    assert line in printed.splitlines()
    assert main(["inspect", str(out)]) == 0
    assert line in capsys.readouterr().out.splitlines()
    depth = shard.piles[trials[0]["pile_id"]]["depth"]
    raw = Planner.load(planner_path)(torch.from_numpy(depth))["grasps"].numpy()  # u, v, yaw, p per candidate
    order = np.argsort(-raw[:, 3], kind="stable")
    best = raw[order[0]]
    assert (trials[0]["u_px"], trials[0]["v_px"]) == pytest.approx((best[0], best[1]), abs=0.6)
    assert trials[0]["yaw_rad"] == pytest.approx(best[2])
    pixel = 0.25 / 64
    distinct = [c for c in raw[order[1:]] if math.hypot(c[0] - best[0], c[1] - best[1]) * pixel > 0.01
                or abs((c[2] - best[2] + math.pi / 2) % math.pi - math.pi / 2) > math.pi / 16]
    assert (trials[1]["u_px"], trials[1]["v_px"], trials[1]["yaw_rad"]) == pytest.approx(tuple(distinct[0][:3]), abs=0.6)
    # Bad policies: one line naming the problem, nothing written.
    assert main([*args, "--out", str(tmp_path / "x.mcap"), "--policy", "nonsense"]) == 2
    assert "policy 'nonsense' is neither a baseline (random, top_most, graspability, graspability+dc, graspability+dc+gw) nor a planner file" in (
        capsys.readouterr().err)
    assert main([*args[:-3], "--image-px", "32", "--quiet", "--out", str(tmp_path / "x.mcap"),
                 "--policy", str(planner_path)]) == 2
    assert "made for [64, 64] px images" in capsys.readouterr().err
    assert main([*args, "--out", str(tmp_path / "x.mcap"), "--policy", "random", "--policy-share", "1.5"]) == 2
    assert "policy share must lie between 0 and 1" in capsys.readouterr().err
    assert main([*args, "--out", str(tmp_path / "x.mcap"), "--policy", "graspability", "--policy-proposals", "4"]) == 2
    assert "the baseline 'graspability' takes none" in capsys.readouterr().err
    assert main([*args, "--out", str(tmp_path / "x.mcap"), "--prepick-policy", "top_most"]) == 2
    assert "--prepick-policy top_most picks before the trials only with --prepicks N" in capsys.readouterr().err
    assert main([*args, "--out", str(tmp_path / "x.mcap"), "--prepicks", "2", "--prepick-policy", "nonsense"]) == 2
    assert "policy 'nonsense' is neither a baseline" in capsys.readouterr().err
    assert main([*args, "--out", str(tmp_path / "x.mcap"), "--policy", "graspability", "--policy-descent-check"]) == 2
    assert "the baseline 'graspability' takes none (the index with the check is graspability+dc)" in (
        capsys.readouterr().err)
    assert main([*args, "--out", str(tmp_path / "x.mcap"), "--policy-descent-check"]) == 2
    assert "the policy descent check is for a planner as policy; no policy is given" in capsys.readouterr().err
    assert main([*args, "--out", str(tmp_path / "x.mcap"), "--policy", "graspability", "--policy-grip-check"]) == 2
    assert "the baseline 'graspability' takes none (the index with both checks is graspability+dc+gw)" in (
        capsys.readouterr().err)
    assert main([*args, "--out", str(tmp_path / "x.mcap"), "--policy-grip-check"]) == 2
    assert "the policy grip check is for a planner as policy; no policy is given" in capsys.readouterr().err
    assert main([*args, "--out", str(tmp_path / "x.mcap"), "--policy-checked-proposals"]) == 2
    assert "the policy's checked proposals are for a planner as policy" in capsys.readouterr().err
    assert main([*args, "--out", str(tmp_path / "x.mcap"), "--policy", str(planner_path), "--policy-proposals", "4",
                 "--policy-checked-proposals"]) == 2  # no check for the proposals to pass
    assert "checked proposals are the index's best candidates that pass the checks" in capsys.readouterr().err
    assert not (tmp_path / "x.mcap").exists()
    # The checked planner aims the trials; a baseline picking before them takes no proposals.
    from warpick._shard import _policies
    from warpick.simulate import SimulateConfig

    config = SimulateConfig(policy=str(planner_path), policy_proposals=4, policy_descent_check=True, prepicks=2)
    policy, prepick = _policies(config)
    assert (policy.name, policy.proposals, policy.descent_check) == ("cnn:p+g4+dc", 4, True)
    assert prepick.name == "graspability" and config.to_dict()["policy_descent_check"] is True
    assert "policy_descent_check" not in SimulateConfig().to_dict()  # the keys of earlier runs stay as they were
    config = SimulateConfig(policy=str(planner_path), policy_proposals=4, policy_descent_check=True,
                            policy_grip_check=True)
    policy, _ = _policies(config)
    assert (policy.name, policy.grip_check) == ("cnn:p+g4+dc+gw", True) and config.to_dict()["policy_grip_check"]
    assert "policy_grip_check" not in SimulateConfig().to_dict()
    config = SimulateConfig(policy=str(planner_path), policy_proposals=4, policy_descent_check=True,
                            policy_grip_check=True, policy_checked_proposals=True)
    policy, _ = _policies(config)
    assert (policy.name, policy.checked_proposals) == ("cnn:p+cg4+dc+gw", True)
    assert config.to_dict()["policy_checked_proposals"] and "policy_checked_proposals" not in SimulateConfig().to_dict()
