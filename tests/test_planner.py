"""The planner: batched scoring = naive per-candidate CNN, TorchScript = eager, refusals, standalone."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest
import torch

from warpick import WarpickError
from warpick.cli import main
from warpick.features import FeatureConfig, depth_crops, gripper_images
from warpick.gripper import Gripper
from warpick.model import GraspCNN, NetConfig
from warpick.export import STATUS, CandidateGrid, build_planner, export_planner
from warpick.planner import Planner

NET = NetConfig(input_px=32, kernels=(5, 3, 3, 3), strides=(1, 1, 1, 1), paddings=(0, 0, 1, 1),
                channels=(4, 8, 8, 8), fc=16, dropout=0.0)
FEATURES = FeatureConfig(crop_px=32, input_px=32, pixel_size_m=0.004)


# Unpadded conv 1-3 and a stride-2 conv 1: the whole-image path (lattice 8 input pixels).
LATTICE_NET = NetConfig(input_px=56, kernels=(2, 3, 3, 3), strides=(2, 1, 1, 1), paddings=(0, 0, 0, 1),
                        channels=(4, 8, 8, 8), fc=16, dropout=0.0)
LATTICE_FEATURES = FeatureConfig(crop_px=56, input_px=56, pixel_size_m=0.002)


def _save_checkpoint(path, net_config=NET, features=FEATURES, *, drop=(), opening_m=0.05, seed=0, descent=None):
    """A checkpoint as warpick-train writes it (random weights, the default gripper opened to ``opening_m``;
    ``descent``: the training trials' descent rule, None: none recorded, as before it was)."""
    torch.manual_seed(seed)
    net = GraspCNN(net_config)
    saved_features = {k: v for k, v in features.to_dict().items() if k not in drop}
    gripper = {"gripper": Gripper().to_dict(), "sha256": Gripper().sha256(), "opening_m": opening_m}
    if descent is not None:
        gripper["descent"] = descent
    saved = {"state_dict": {f"net.{k}": v for k, v in net.state_dict().items()},
             "warpick_features": saved_features, "warpick_net": net_config.to_dict(), "warpick_gripper": gripper}
    torch.save({k: v for k, v in saved.items() if k not in drop}, path)
    return path


@pytest.fixture
def checkpoint(tmp_path):
    return _save_checkpoint(tmp_path / "model.ckpt")


def _depth(seed=0, size=64) -> torch.Tensor:
    rng = np.random.default_rng(seed)
    depth = np.full((size, size), 0.5, np.float32)
    for _ in range(size // 10):
        u, v = rng.integers(0, size - 10, 2)
        depth[v : v + 10, u : u + 6] = rng.uniform(0.45, 0.49)
    return torch.from_numpy(depth)


@pytest.mark.parametrize("net_config, features, scoring", [
    (NET, FEATURES, "per_position"),  # padded conv 3: no lattice
    (NET, FeatureConfig(crop_px=32, input_px=32, pixel_size_m=0.004, depth_reference="crop"), "per_position"),
    (LATTICE_NET, LATTICE_FEATURES, "whole_image"),
    (LATTICE_NET, FeatureConfig(crop_px=112, input_px=56, pixel_size_m=0.001), "whole_image"),  # area resizing
    (LATTICE_NET, FeatureConfig(crop_px=56, input_px=56, pixel_size_m=0.002, depth_reference="crop"), "per_position"),
    (LATTICE_NET, FeatureConfig(crop_px=56, input_px=56, pixel_size_m=0.002, frame="grasp"), "grasp_frame"),
    (LATTICE_NET, FeatureConfig(crop_px=112, input_px=56, pixel_size_m=0.001, frame="grasp"), "grasp_frame"),
])
def test_batched_scores_equal_naive_per_candidate(tmp_path, net_config, features, scoring):
    planner, meta = build_planner(_save_checkpoint(tmp_path / "m.ckpt", net_config, features, opening_m=0.03),
                                  image_hw=(96, 96))
    assert meta["scoring"] == scoring and meta["opening_m"] == 0.03 and meta["gripper_sha256"] == Gripper().sha256()
    depth = _depth(size=96)
    depth[60:, :6] = float("nan")  # a few holes (2 %), which every crop must see as no return
    out = planner(depth)
    net = planner.net
    for u, v, yaw, p in out["grasps"][::5]:
        d = depth_crops(depth, u[None], v[None], features, yaw_rad=yaw[None])
        g = gripper_images(yaw[None], torch.tensor([0.03]), features)
        naive = torch.softmax(net(d, g), dim=1)[0, 1]
        assert abs(float(naive) - float(p)) <= 1e-5
    assert out["scores"].shape == (8, 6, 6) and out["grasps"].shape == (288, 4)
    best = out["grasps"][out["grasps"][:, 3].argmax()]
    torch.testing.assert_close(out["best"], best)
    np.testing.assert_allclose(sorted(set(out["grasps"][:, 2].tolist())), np.arange(8) * np.pi / 8, atol=1e-6)


@pytest.mark.parametrize("features", [LATTICE_FEATURES, FeatureConfig(crop_px=56, input_px=56, pixel_size_m=0.002,
                                                                        frame="grasp")])
def test_scoring_the_callers_own_candidates_equals_the_naive_cnn(tmp_path, features):
    """``score`` (exported) on positions and yaws off the grid = each candidate through the CNN."""
    path = _save_checkpoint(tmp_path / "m.ckpt", LATTICE_NET, features, opening_m=0.03)
    export_planner(path, tmp_path / "p.pt", image_hw=(96, 96))
    planner = Planner.load(tmp_path / "p.pt")
    eager, _ = build_planner(path, image_hw=(96, 96))
    depth = _depth(2, size=96)
    rng = np.random.default_rng(3)
    u, v = rng.uniform(-5, 100, 7), rng.uniform(-5, 100, 7)  # some crops reach outside the image
    yaw = rng.uniform(0, np.pi, 7)
    p = planner.score(depth, u, v, yaw)
    d = depth_crops(depth, torch.tensor(u, dtype=torch.float32), torch.tensor(v, dtype=torch.float32), features,
                    yaw_rad=torch.tensor(yaw, dtype=torch.float32))
    g = gripper_images(torch.tensor(yaw, dtype=torch.float32), torch.full((7,), 0.03), features)
    naive = torch.softmax(eager.net(d, g), dim=1)[:, 1].detach().numpy()
    np.testing.assert_allclose(p, naive, atol=1e-5)
    grid = planner(depth)["grasps"][::9]  # on the grid's own candidates it agrees with the grid's scores
    np.testing.assert_allclose(planner.score(depth, grid[:, 0], grid[:, 1], grid[:, 2]), grid[:, 3].numpy(), atol=1e-5)
    assert planner.score(depth, [], [], []).shape == (0,)
    with pytest.raises(WarpickError, match="score needs u_px, v_px and yaw_rad of one shape"):
        planner.score(depth, np.zeros(3), np.zeros(2), np.zeros(3))
    with pytest.raises(WarpickError, match="depth must be"):
        planner.score(depth[:50], u, v, yaw)


def test_symmetry_averaged_scores_are_the_naive_cnn_averaged_over_the_training_symmetries(tmp_path):
    """``warpick export --symmetries 4``: grid and ``score`` answers = the mean p of each candidate's
    crop and gripper image under the 4 grasp-frame symmetries, as the training data set makes them."""
    from warpick.features import augment_images, rotate_yaw

    features = FeatureConfig(crop_px=112, input_px=56, pixel_size_m=0.001, frame="grasp")
    path = _save_checkpoint(tmp_path / "m.ckpt", LATTICE_NET, features, opening_m=0.03)
    assert main(["export", str(path), "--out", str(tmp_path / "p.pt"), "--height-px", "96", "--width-px", "96",
                 "--symmetries", "4"]) == 0
    planner = Planner.load(tmp_path / "p.pt")
    assert planner.metadata["symmetries"] == [[0, False], [2, False], [0, True], [2, True]]
    eager, _ = build_planner(path, image_hw=(96, 96))
    depth = _depth(5, size=96)

    def naive(u, v, yaw):
        u, v, yaw = (torch.tensor(np.asarray(x), dtype=torch.float32) for x in (u, v, yaw))
        crops = depth_crops(depth, u, v, features, yaw_rad=yaw)
        ps = [torch.softmax(eager.net(augment_images(crops, k, flip),
                                      gripper_images(rotate_yaw(yaw, k, flip), torch.full_like(yaw, 0.03), features)),
                            dim=1)[:, 1] for k, flip in features.symmetries]
        return torch.stack(ps).mean(dim=0).detach().numpy(), ps[0].detach().numpy()

    grid = planner(depth)["grasps"][::7]
    averaged, plain = naive(grid[:, 0], grid[:, 1], grid[:, 2])
    np.testing.assert_allclose(grid[:, 3].numpy(), averaged, atol=1e-5)
    assert np.abs(averaged - plain).max() > 1e-4  # the average is not the identity's score
    rng = np.random.default_rng(6)
    u, v, yaw = rng.uniform(0, 96, 5), rng.uniform(0, 96, 5), rng.uniform(0, np.pi, 5)
    np.testing.assert_allclose(planner.score(depth, u, v, yaw), naive(u, v, yaw)[0], atol=1e-5)
    with pytest.raises(WarpickError, match="needs a grasp-frame network"):
        build_planner(_save_checkpoint(tmp_path / "i.ckpt", LATTICE_NET, LATTICE_FEATURES), image_hw=(96, 96),
                      symmetries=4)
    with pytest.raises(WarpickError, match="1 to 4 of them"):
        build_planner(path, image_hw=(96, 96), symmetries=5)


@pytest.mark.parametrize("features", [
    LATTICE_FEATURES,  # the whole-image path
    FeatureConfig(crop_px=56, input_px=56, pixel_size_m=0.002, depth_reference="crop"),  # per position
    FeatureConfig(crop_px=56, input_px=56, pixel_size_m=0.002, frame="grasp"),
])
def test_an_ensemble_planner_scores_the_mean_p_of_its_networks(tmp_path, features, capsys):
    """``warpick export A.ckpt B.ckpt C.ckpt``: grid and ``score`` answers = the mean of the three
    networks' own planners, on every scoring path, scripted."""
    paths = [_save_checkpoint(tmp_path / f"m{k}.ckpt", LATTICE_NET, features, opening_m=0.03, seed=k) for k in range(3)]
    assert main(["export", *map(str, paths), "--out", str(tmp_path / "p.pt"), "--height-px", "96",
                 "--width-px", "96"]) == 0
    assert "an ensemble of 3 networks" in capsys.readouterr().out
    planner = Planner.load(tmp_path / "p.pt")
    assert planner.metadata["ensemble"] == 3 and planner.metadata["checkpoint"] == ["m0.ckpt", "m1.ckpt", "m2.ckpt"]
    singles = [build_planner(p, image_hw=(96, 96))[0] for p in paths]
    depth = _depth(4, size=96)
    each = np.stack([s(depth)["grasps"][:, 3].numpy() for s in singles])
    assert np.ptp(each, axis=0).max() > 1e-3  # the networks differ
    np.testing.assert_allclose(planner(depth)["grasps"][:, 3].numpy(), each.mean(axis=0), atol=1e-5)
    rng = np.random.default_rng(8)
    u, v, yaw = (torch.tensor(x, dtype=torch.float32) for x in (rng.uniform(0, 96, 6), rng.uniform(0, 96, 6),
                                                                  rng.uniform(0, np.pi, 6)))
    mean = np.mean([s.score(depth, u, v, yaw).numpy() for s in singles], axis=0)
    np.testing.assert_allclose(planner.score(depth, u.numpy(), v.numpy(), yaw.numpy()), mean, atol=1e-5)


def test_networks_trained_otherwise_are_refused_as_an_ensemble(tmp_path):
    image = _save_checkpoint(tmp_path / "a.ckpt", LATTICE_NET, LATTICE_FEATURES)
    grasp = _save_checkpoint(tmp_path / "b.ckpt", LATTICE_NET, FeatureConfig(crop_px=56, input_px=56,
                                                                              pixel_size_m=0.002, frame="grasp"))
    with pytest.raises(WarpickError, match=r"b.ckpt: its input settings \(features\) differ from a.ckpt's \(frame\)"):
        build_planner([image, grasp], image_hw=(96, 96))
    wider = _save_checkpoint(tmp_path / "c.ckpt", NetConfig(**{**LATTICE_NET.to_dict(), "fc": 32}), LATTICE_FEATURES)
    with pytest.raises(WarpickError, match=r"its network config differ.*\(fc\)"):
        build_planner([image, wider], image_hw=(96, 96))
    with pytest.raises(WarpickError, match="file not found"):
        build_planner([image, tmp_path / "missing.ckpt"], image_hw=(96, 96))


def _shelf_depth(size=96):
    """A 70 mm shelf over a map's top rows, a 20 mm part on the floor and a few random blocks."""
    rng = np.random.default_rng(0)
    depth = np.full((size, size), 0.5, np.float32)
    depth[: size * 5 // 16] = 0.43
    depth[size * 5 // 8: size * 5 // 8 + 8, size // 2 - 4: size // 2 + 4] = 0.48
    for _ in range(6):
        r, c = rng.integers(0, size - 6, 2)
        depth[r: r + rng.integers(3, 12), c: c + rng.integers(3, 12)] = rng.uniform(0.42, 0.49)
    return depth


def test_snapped_positions_stay_near_the_cell_centres(tmp_path):
    planner, _ = build_planner(_save_checkpoint(tmp_path / "m.ckpt", LATTICE_NET, LATTICE_FEATURES), image_hw=(96, 96))
    assert planner.lattice_px == 8
    exact_u, exact_v = CandidateGrid(snap=False).positions_px(96, 96)
    assert (planner.u_px - exact_u.reshape(-1)).abs().max() <= 4 and (planner.v_px - exact_v.reshape(-1)).abs().max() <= 4
    assert (planner.crop_top_px % 8 == 0).all() and (planner.crop_left_px % 8 == 0).all()
    unsnapped, meta = build_planner(_save_checkpoint(tmp_path / "m.ckpt", LATTICE_NET, LATTICE_FEATURES),
                                    image_hw=(96, 96), grid=CandidateGrid(snap=False))
    assert meta["scoring"] == "per_position"
    torch.testing.assert_close(unsnapped.u_px, exact_u.reshape(-1).float())


def test_checkpoints_from_before_depth_reference_normalise_per_crop(tmp_path):
    planner, meta = build_planner(_save_checkpoint(tmp_path / "m.ckpt", drop=("depth_reference",)), image_hw=(64, 64))
    assert meta["features"]["depth_reference"] == "crop" and not planner.image_reference
    with pytest.raises(WarpickError, match="depth_reference must be one of image, crop, got 'floor'"):
        FeatureConfig(depth_reference="floor")


@pytest.mark.parametrize("frame", ["image", "grasp"])
def test_torchscript_equals_eager_and_carries_metadata(tmp_path, frame):
    checkpoint = _save_checkpoint(tmp_path / "model.ckpt", features=FeatureConfig(crop_px=32, input_px=32,
                                                                                   pixel_size_m=0.004, frame=frame))
    eager, _ = build_planner(checkpoint, image_hw=(64, 64), grid=CandidateGrid(4, 3, 5))
    export_planner(checkpoint, tmp_path / "p.pt", image_hw=(64, 64), grid=CandidateGrid(4, 3, 5))
    planner = Planner.load(tmp_path / "p.pt")
    depth = _depth(1)
    torch.testing.assert_close(planner(depth)["scores"], eager(depth)["scores"], atol=1e-6, rtol=0)
    meta = planner.metadata
    assert meta["format"] == "warpick.planner" and meta["grid"] == asdict(CandidateGrid(4, 3, 5))
    assert meta["image_hw_px"] == [64, 64] and meta["features"]["depth_scale_m"] == 0.05
    assert meta["features"]["frame"] == frame and (meta["scoring"] == "grasp_frame") == (frame == "grasp")
    assert len(meta["config_sha256"]) == 64


def test_refuses_input_it_was_not_made_for(checkpoint, tmp_path):
    export_planner(checkpoint, tmp_path / "p.pt", image_hw=(64, 64))
    planner = Planner.load(tmp_path / "p.pt")
    with pytest.raises(WarpickError, match=r"depth must be \[64, 64\] \(rows, columns\), got \[32, 64\]"):
        planner(_depth()[:32])
    with pytest.raises(WarpickError, match="depth must be float32 metres"):
        planner(_depth().double())
    holes = _depth().clone()
    holes[:20] = float("nan")
    with pytest.raises(WarpickError, match=r"31 % of the depth pixels are NaN or outside the trained range 300-700 mm"):
        planner(holes)
    with pytest.raises(WarpickError, match="outside the trained range"):
        planner(_depth() * 3.0)  # 1.5 m away: not what it was trained on
    with pytest.raises(WarpickError, match="not a planner TorchScript file"):
        Planner.load(checkpoint)


def test_artefact_runs_where_warpick_cannot_be_imported(checkpoint, tmp_path):
    export_planner(checkpoint, tmp_path / "p.pt", image_hw=(64, 64))
    np.save(tmp_path / "d.npy", _depth().numpy())
    code = (
        "import sys; sys.modules['warpick'] = None\n"  # any import of warpick now fails
        "import json, numpy, torch\n"
        "try:\n    import warpick\n    raise SystemExit('warpick importable')\nexcept ImportError:\n    pass\n"
        f"extra = {{'warpick.json': ''}}\n"
        f"m = torch.jit.load({str(tmp_path / 'p.pt')!r}, _extra_files=extra)\n"
        f"out = m(torch.from_numpy(numpy.load({str(tmp_path / 'd.npy')!r})))\n"
        "print(json.dumps({'best': out['best'].tolist(), 'grid': json.loads(extra['warpick.json'])['grid']}))\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    doc = json.loads(result.stdout.strip().splitlines()[-1])
    assert len(doc["best"]) == 4 and doc["grid"] == {"yaws": 8, "rows": 6, "cols": 6, "snap": True}


def test_export_and_plan_commands(checkpoint, tmp_path, capsys):
    out = tmp_path / "planner.pt"
    assert main(["export", str(checkpoint), "--out", str(out), "--height-px", "64", "--width-px", "64"]) == 0
    np.save(tmp_path / "d.npy", _depth().numpy())
    assert main(["plan", str(out), str(tmp_path / "d.npy"), "--json", "--out", str(tmp_path / "plan.png")]) == 0
    printed = capsys.readouterr().out.strip().splitlines()[-1]
    result = json.loads(printed)
    assert result["candidates"] == 288 and 0.0 <= result["p_success"] <= 1.0
    assert (tmp_path / "plan.png").read_bytes()[:4] == b"\x89PNG"
    from PIL import Image

    Image.fromarray((_depth().numpy() * 1000).astype(np.uint16)).save(tmp_path / "d.png")
    assert main(["plan", str(out), str(tmp_path / "d.png"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["u_px"] == pytest.approx(result["u_px"])
    assert main(["plan", str(out), str(tmp_path / "missing.npy")]) == 2
    assert "missing.npy: file not found" in capsys.readouterr().err
    assert main(["export", str(tmp_path / "d.npy"), "--out", str(tmp_path / "x.pt")]) == 2
    assert "not a" in capsys.readouterr().err


def test_cpp_example_builds_and_agrees(checkpoint, tmp_path, cpp_example):
    export_planner(checkpoint, tmp_path / "p.pt", image_hw=(64, 64))
    np.save(tmp_path / "d.npy", _depth().numpy())
    result = subprocess.run([str(cpp_example), str(tmp_path / "p.pt"), str(tmp_path / "d.npy")],
                            check=True, capture_output=True, text=True)
    cpp = json.loads(result.stdout.strip().splitlines()[-1])
    best = Planner.load(tmp_path / "p.pt")(_depth())["best"].tolist()
    assert [cpp["u_px"], cpp["v_px"]] == pytest.approx(best[:2], abs=1e-4) and cpp["candidates"] == 288
    assert cpp["yaw_rad"] == pytest.approx(best[2], abs=1e-5) and cpp["p_success"] == pytest.approx(best[3], abs=1e-5)
    assert cpp["metadata_bytes"] > 100
    bad = subprocess.run([str(cpp_example), str(tmp_path / "p.pt"), str(tmp_path / "missing.npy")],
                         capture_output=True, text=True)
    assert bad.returncode == 1 and "missing.npy: cannot open" in bad.stderr
    _flip_bytes_in(tmp_path / "p.pt", "/data/")
    corrupted = subprocess.run([str(cpp_example), str(tmp_path / "p.pt"), str(tmp_path / "d.npy")],
                               capture_output=True, text=True)
    assert corrupted.returncode == 1 and "the weights do not match their checksum" in corrupted.stderr
    # With the descent check, the module's own answer: the best clear candidate, as Planner's.
    checkpoint96 = _save_checkpoint(tmp_path / "m96.ckpt", LATTICE_NET, LATTICE_FEATURES, opening_m=0.03)
    export_planner(checkpoint96, tmp_path / "p96.pt", image_hw=(96, 96))
    np.save(tmp_path / "shelf.npy", _shelf_depth())
    result = subprocess.run([str(cpp_example), str(tmp_path / "p96.pt"), str(tmp_path / "shelf.npy"), "--descent-check"],
                            check=True, capture_output=True, text=True)
    cpp = json.loads(result.stdout.strip().splitlines()[-1])
    out = Planner.load(tmp_path / "p96.pt")(torch.from_numpy(_shelf_depth()), descent_check=True)
    assert [cpp["u_px"], cpp["v_px"], cpp["yaw_rad"]] == pytest.approx(out["best"][:3].tolist(), abs=1e-5)
    assert cpp["status"] == STATUS[int(out["status"])] and float(out["descent_blockage_m"].min()) <= 0.0
    # With the grip check too: the best clear candidate that grips narrow, as Planner's (a bar to grip across).
    barred = _shelf_depth()
    barred[60:66, 20:40] = 0.485
    np.save(tmp_path / "barred.npy", barred)
    result = subprocess.run([str(cpp_example), str(tmp_path / "p96.pt"), str(tmp_path / "barred.npy"), "--descent-check",
                             "--grip-check"], check=True, capture_output=True, text=True)
    cpp = json.loads(result.stdout.strip().splitlines()[-1])
    out = Planner.load(tmp_path / "p96.pt")(torch.from_numpy(barred), descent_check=True, grip_check=True)
    assert [cpp["u_px"], cpp["v_px"], cpp["yaw_rad"]] == pytest.approx(out["best"][:3].tolist(), abs=1e-5)
    k = int(np.flatnonzero((out["grasps"][:, :3] == out["best"][:3]).all(dim=1).numpy())[0])
    assert float(out["grip_width_m"][k]) <= Planner.load(tmp_path / "p96.pt").metadata["grip_check"]["max_width_m"]
    refused = subprocess.run([str(cpp_example), str(tmp_path / "p96.pt"), str(tmp_path / "barred.npy"), "--grip-check"],
                             capture_output=True, text=True)
    assert refused.returncode == 2 and "usage" in refused.stderr


def test_a_checkpoint_without_its_gripper_is_refused(tmp_path):
    with pytest.raises(WarpickError, match="records no gripper"):
        build_planner(_save_checkpoint(tmp_path / "m.ckpt", drop=("warpick_gripper",)), image_hw=(64, 64))


def test_the_closed_loop_refuses_a_planner_trained_with_another_gripper(checkpoint, tmp_path):
    from warpick.camera import OrthoCamera
    from warpick.policies import PlannerPolicy

    export_planner(checkpoint, tmp_path / "p.pt", image_hw=(64, 64))
    policy = PlannerPolicy(tmp_path / "p.pt")
    camera = OrthoCamera(64, 64, float(policy.planner.metadata["pixel_size_m"]))
    policy.check(gripper=Gripper(), camera=camera)
    assert policy.opening_m == 0.05
    with pytest.raises(WarpickError, match="trained with gripper .* simulates gripper"):
        policy.check(gripper=Gripper(grip_force_n=40.0), camera=camera)
    with pytest.raises(WarpickError, match="made for \\[64, 64\\] px images"):
        policy.check(gripper=Gripper(), camera=OrthoCamera())


def _flip_bytes_in(path, member_suffix: str, count: int = 4096) -> str:
    """Invert ``count`` bytes (at most the member's size) in the middle of the largest zip member
    whose name ends with ``member_suffix``, in place, as a disk or a copy would corrupt them."""
    import struct
    import zipfile

    with zipfile.ZipFile(path) as z:
        info = max((i for i in z.infolist() if i.filename.endswith(member_suffix) or member_suffix in i.filename),
                   key=lambda i: i.file_size)
    data = bytearray(Path(path).read_bytes())
    name_len, extra_len = struct.unpack("<HH", data[info.header_offset + 26 : info.header_offset + 30])
    start = info.header_offset + 30 + name_len + extra_len
    n = min(count, info.file_size)
    first = start + (info.file_size - n) // 2
    data[first : first + n] = bytes(b ^ 0xFF for b in data[first : first + n])
    Path(path).write_bytes(bytes(data))
    return info.filename


def test_a_corrupted_planner_is_refused_not_answered(checkpoint, tmp_path):
    path = tmp_path / "p.pt"
    export_planner(checkpoint, path, image_hw=(64, 64))
    assert Planner.load(path).metadata["weights_checksum"] >= 0
    _flip_bytes_in(path, "/data/")
    with pytest.raises(WarpickError, match="weights do not match their checksum: the file is corrupted"):
        Planner.load(path)
    raw = torch.jit.load(str(path))  # an app without warpick: the module itself refuses to answer
    with pytest.raises(torch.jit.Error, match="warpick planner: the weights do not match their checksum"):
        raw(_depth())


def test_export_refuses_a_checkpoint_whose_weights_do_not_match_its_hash(tmp_path):
    from warpick.weights import checkpoint_weights, weights_sha256

    path = _save_checkpoint(tmp_path / "m.ckpt")
    saved = torch.load(path, weights_only=False)
    saved["warpick_weights_sha256"] = weights_sha256(checkpoint_weights(saved["state_dict"]))
    torch.save(saved, path)
    build_planner(path, image_hw=(64, 64))  # intact: exports
    _flip_bytes_in(path, "/data/")
    with pytest.raises(WarpickError, match="do not match the hash it recorded"):
        build_planner(path, image_hw=(64, 64))


def _spiked(depth: torch.Tensor, share: float, seed: int = 3, depth_m: float = 0.35) -> torch.Tensor:
    """``depth`` with ``share`` of its pixels, drawn at random, replaced by flying pixels at ``depth_m``."""
    rng = np.random.default_rng(seed)
    out = depth.clone().reshape(-1)
    out[torch.from_numpy(rng.choice(out.numel(), max(1, int(share * out.numel())), replace=False))] = depth_m
    return out.reshape(depth.shape)


@pytest.mark.parametrize("reference", ["image", "crop"])
def test_outlier_pixels_move_neither_the_reference_nor_the_best_grasp(tmp_path, reference):
    features = FeatureConfig(crop_px=56, input_px=56, pixel_size_m=0.002, depth_reference=reference)
    depth = _depth(size=192)
    spiked = _spiked(depth, 0.001)  # 0.1 %: 36 pixels at 0.35 m, inside the accepted depth range
    planner, _ = build_planner(_save_checkpoint(tmp_path / "m.ckpt", LATTICE_NET, features), image_hw=(192, 192))
    clean, noisy = planner(depth), planner(spiked)
    assert int(clean["scores"].argmax()) == int(noisy["scores"].argmax())
    r = np.corrcoef(clean["scores"].flatten().numpy(), noisy["scores"].flatten().numpy())[0, 1]
    assert r > 0.99
    # The same network without the despeckle (as trained before it): the spikes set the reference.
    old, _ = build_planner(_save_checkpoint(tmp_path / "old.ckpt", LATTICE_NET, features, drop=("despeckle",)),
                           image_hw=(192, 192))
    assert not old.despeckle
    r_old = np.corrcoef(old(depth)["scores"].flatten().numpy(), old(spiked)["scores"].flatten().numpy())[0, 1]
    assert r_old < 0.9


def test_an_empty_tray_or_a_low_best_score_is_nothing_to_pick(tmp_path, capsys):
    floor = 0.5
    features = FeatureConfig(crop_px=32, input_px=32, pixel_size_m=0.004, floor_depth_m=floor)
    export_planner(_save_checkpoint(tmp_path / "m.ckpt", NET, features), tmp_path / "p.pt", image_hw=(64, 64))
    planner = Planner.load(tmp_path / "p.pt")
    assert planner.metadata["floor_depth_m"] == floor and planner.metadata["empty_height_m"] == 0.005
    assert planner.metadata["camera"]["v_axis_world"] == [0.0, -1.0, 0.0]
    empty = torch.full((64, 64), floor)
    noise = torch.from_numpy(np.random.default_rng(0).normal(0.0, 0.0005, (64, 64)).astype(np.float32))
    for tray in (empty, _spiked(empty + noise, 0.002)):  # flat, or sensor noise and flying pixels
        out = planner(tray)
        assert STATUS[int(out["status"])] == "empty" and float(out["top_height_m"]) < 0.005
    parts = _depth()
    out = planner(parts)
    assert STATUS[int(out["status"])] == "grasp" and float(out["top_height_m"]) == pytest.approx(floor - float(parts.min()))
    best_p = float(out["best"][3])
    assert STATUS[int(planner(parts, min_p=min(1.0, best_p + 1e-3))["status"])] == "below_min_p"
    assert STATUS[int(planner(parts, min_p=best_p)["status"])] == "grasp"
    with pytest.raises(WarpickError, match="min_p must be a probability in \\[0, 1\\], got 1.5"):
        planner(parts, min_p=1.5)
    np.save(tmp_path / "empty.npy", empty.numpy())
    assert main(["plan", str(tmp_path / "p.pt"), str(tmp_path / "empty.npy")]) == 0
    assert "nothing to pick: the tray is empty" in capsys.readouterr().out
    np.save(tmp_path / "parts.npy", parts.numpy())
    assert main(["plan", str(tmp_path / "p.pt"), str(tmp_path / "parts.npy"), "--json", "--min-p", "1"]) == 0
    assert json.loads(capsys.readouterr().out)["status"] == ("grasp" if best_p >= 1.0 else "below_min_p")
    (tmp_path / "flipped.json").write_text(json.dumps({**planner.metadata["camera"], "v_axis_world": [0, 1, 0]}))
    assert main(["plan", str(tmp_path / "p.pt"), str(tmp_path / "parts.npy"), "--camera", str(tmp_path / "flipped.json")]) == 2
    assert "flipped.json: image axes" in capsys.readouterr().err
    # A planner whose training images did not record the floor cannot call a tray empty.
    unknown, _ = build_planner(_save_checkpoint(tmp_path / "u.ckpt"), image_hw=(64, 64))
    out = unknown(empty)
    assert STATUS[int(out["status"])] == "grasp" and bool(torch.isnan(out["top_height_m"]))


def test_a_camera_description_that_differs_from_the_planners_is_refused(checkpoint, tmp_path):
    export_planner(checkpoint, tmp_path / "p.pt", image_hw=(64, 64))
    planner = Planner.load(tmp_path / "p.pt")
    ours = dict(planner.metadata["camera"])
    depth = _depth()
    assert STATUS[int(planner(depth, camera=ours)["status"])] == "grasp"
    (tmp_path / "camera.yaml").write_text("".join(f"{k}: {v}\n" for k, v in ours.items()))
    planner(depth, camera=tmp_path / "camera.yaml")  # the same, from a file
    x, y = [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]
    minus_x, minus_y = [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]
    for change, message in [
        ({"pixel_size_m": 0.002}, "pixel size 2 mm; the planner was trained on 4 mm pixels"),
        ({"width_px": 640}, "the image is 640 x 64 px; the planner reads 64 x 64 px"),
        ({"v_axis_world": y}, "flipped upside down"),
        ({"u_axis_world": minus_x}, "flipped left-right"),
        ({"u_axis_world": minus_y, "v_axis_world": x}, "transposed"),
        ({"kind": "pinhole"}, "a pinhole camera; the planner reads orthographic"),
        ({"u_axis_world": [0.0, 0.0, 0.0]}, "u_axis_world must be a nonzero direction"),
    ]:
        with pytest.raises(WarpickError, match=message):
            planner(depth, camera={**ours, **change})
    del ours["v_axis_world"]
    with pytest.raises(WarpickError, match="missing v_axis_world"):
        planner(depth, camera=ours)
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(WarpickError, match="bad.json: not a valid JSON camera description"):
        planner(depth, camera=tmp_path / "bad.json")
