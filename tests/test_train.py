"""Training: Table I's structure, overfitting, augmentation = rendering the turned scene, split, CLI."""

from __future__ import annotations

import json
import math
import subprocess

import numpy as np
import pytest
import torch
import trimesh

from warpick import WarpickError
from warpick.camera import DepthRenderer, OrthoCamera
from warpick.data import GraspDataModule, balance, load_trials, split_by_pile
from warpick.features import DIHEDRAL, GRASP_FRAME_SYMMETRIES, FeatureConfig, augment_images, depth_crops, despeckled_m, gripper_images, rotate_yaw
from warpick.grasps import descent_rule
from warpick.gripper import Gripper
from warpick.log import ShardWriter
from warpick.pick import TrialConfig
from warpick.model import CPU_SMALL, PAPER, GraspCNN, MaxPool2, NetConfig
from warpick.stats import learned, wilson_interval
from warpick.train import GraspModule, confusion_table, format_table_ii, main

from conftest import ROOT

TINY = NetConfig(input_px=32, kernels=(5, 3, 3, 3), strides=(1, 1, 1, 1), paddings=(0, 0, 1, 1),
                 channels=(4, 8, 8, 8), fc=16, dropout=0.0)


def write_shard(path, *, piles=6, trials=10, size=128, labels=None, schema_shift=0, prefix="p", gripper=Gripper(),
                opening_m=0.04, trial=None):
    """A synthetic shard: random-box depth images, trials with alternating (or given) labels
    (``trial``: the run's trial settings as logged, a dict; None: none logged)."""
    rng = np.random.default_rng(0)
    camera = OrthoCamera(size, size, 0.002).to_dict()
    config = {"gripper": gripper.to_dict()} if trial is None else {"gripper": gripper.to_dict(), "trial": trial}
    with ShardWriter(path, metadata={"config": config}) as w:
        for p in range(piles):
            depth = np.full((size, size), 0.5, np.float32)
            for _ in range(5):
                u, v = rng.integers(0, size - 20, 2)
                depth[v : v + 20, u : u + 12] = rng.uniform(0.45, 0.49)
            w.write_pile(f"{prefix}{p}", depth, {"camera": camera, "tray": {}, "parts": []}, time_ns=p)
            for k in range(trials):
                ok = bool((k + p) % 2) if labels is None else labels
                w.write_trial({"pile_id": f"{prefix}{p}", "x_m": 0.0, "y_m": 0.0, "u_px": float(rng.uniform(20, size - 20)),
                               "v_px": float(rng.uniform(20, size - 20)), "yaw_rad": float(rng.uniform(0, math.pi)),
                               "opening_m": opening_m, "success": ok, "kind": "success" if ok else "miss",
                               "trial_index": k, "grasp_source": "graspability" if k < 3 else "sampled"}, time_ns=p)
    return path


def test_layer_structure_follows_table_i():
    net = GraspCNN(PAPER)
    convs = {name: m for name, m in net.named_modules() if isinstance(m, torch.nn.Conv2d)}
    shapes = [(m.in_channels, m.out_channels, m.kernel_size) for m in convs.values()]
    assert shapes == [(1, 32, (16, 16)), (32, 64, (8, 8)), (1, 32, (16, 16)), (32, 64, (8, 8)),
                      (128, 64, (5, 5)), (64, 64, (3, 3))]  # 1A, 2A, 1B, 2B, 3 (after the merge), 4
    pools = [m for m in net.modules() if isinstance(m, MaxPool2)]
    assert len(pools) == 6
    for shape in ((3, 4, 9, 9), (2, 1, 10, 7)):  # odd sides floor, as nn.MaxPool2d(2)
        x = torch.randn(*shape)
        torch.testing.assert_close(pools[0].eval()(x), torch.nn.MaxPool2d(2)(x), atol=0, rtol=0)
    fcs = [m for m in net.modules() if isinstance(m, torch.nn.Linear)]
    assert [(f.in_features, f.out_features) for f in fcs] == [(4 * 4 * 64, 1024), (1024, 1024), (1024, 2)]
    assert [m.p for m in net.modules() if isinstance(m, torch.nn.Dropout)] == [0.5, 0.5]
    assert net.layer_sizes() == [59, 26, 11, 4]  # paper: 55, 24, 10, 4
    out = net(torch.zeros(2, 1, 250, 250), torch.zeros(2, 1, 250, 250))
    assert out.shape == (2, 2)
    small = GraspCNN(CPU_SMALL)
    assert small(torch.zeros(1, 1, 125, 125), torch.zeros(1, 1, 125, 125)).shape == (1, 2)
    scripted = torch.jit.script(small.eval())
    x = torch.rand(3, 1, 125, 125)
    torch.testing.assert_close(scripted(x, x), small(x, x))


def test_tiny_synthetic_set_is_overfitted():
    torch.manual_seed(0)
    net = GraspCNN(TINY)
    depth, gripper = torch.rand(16, 1, 32, 32), torch.rand(16, 1, 32, 32)
    label = torch.arange(16) % 2
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    for _ in range(300):
        opt.zero_grad()
        loss = torch.nn.functional.cross_entropy(net(depth, gripper), label)
        loss.backward()
        opt.step()
    assert loss.item() < 0.02


@pytest.mark.parametrize(("turns", "flip"), DIHEDRAL)
def test_turned_gripper_image_is_the_turned_yaw(turns, flip):
    cfg = FeatureConfig(crop_px=64, input_px=64, pixel_size_m=0.001)
    yaw, opening = torch.tensor([0.3, 1.2, 2.9]), torch.tensor([0.03, 0.04, 0.02])
    turned = augment_images(gripper_images(yaw, opening, cfg), turns, flip)
    torch.testing.assert_close(turned, gripper_images(rotate_yaw(yaw, turns, flip), opening, cfg))


@pytest.mark.parametrize("turns", [1, 2, 3])
def test_turned_depth_crop_is_the_render_of_the_turned_scene(turns):
    """Turning the crop by k quarter turns = rendering the scene turned k x 90 deg about the grasp."""
    camera = OrthoCamera(96, 96, 0.002, position_m=(0.0, 0.0, 0.5))
    u, v = 47.5, 50.5  # an even crop's centre lies between pixels: turn the scene about that point
    grasp = camera.pixel_to_world(u, v, 0.5)
    scene = _boxes_scene(1)
    turned = scene.copy().apply_transform(
        trimesh.transformations.rotation_matrix(turns * math.pi / 2, [0, 0, 1], point=[grasp[0], grasp[1], 0]))
    cfg = FeatureConfig(crop_px=64, input_px=64, pixel_size_m=0.002)
    render = lambda mesh: torch.from_numpy(DepthRenderer(camera, [mesh], [0]).render())  # noqa: E731
    at = (torch.tensor([u]), torch.tensor([v]))
    crop = depth_crops(render(scene), *at, cfg)
    crop_of_turned = depth_crops(render(turned), *at, cfg)
    same = (augment_images(crop, turns, False) - crop_of_turned).abs() < 1e-4
    assert same.float().mean() > 0.99
    # ... and the yaw turns with it: a world turn of +90 deg is rotate_yaw(turns=1).
    assert float(rotate_yaw(torch.tensor([0.2]), turns, False)) == pytest.approx((0.2 + turns * math.pi / 2) % math.pi)


def _boxes_scene(seed: int):
    rng = np.random.default_rng(seed)
    boxes = []
    for _ in range(6):
        box = trimesh.creation.box(extents=rng.uniform(0.01, 0.04, 3),
                                   transform=trimesh.transformations.euler_matrix(*rng.uniform(0, 3, 3)))
        box.apply_translation([*rng.uniform(-0.05, 0.05, 2), 0.02])
        boxes.append(box)
    return trimesh.util.concatenate(boxes)


@pytest.mark.parametrize("yaw", [0.6, 2.2])
def test_a_grasp_frame_crop_is_the_image_crop_of_the_scene_turned_into_the_grasp_frame(yaw):
    """Reference: render the scene turned by -yaw about the grasp (its closing axis then along the
    image's u) and cut the image-frame crop; the grasp-frame crop of the unturned scene at ``yaw``
    is that (to the nearest pixel). At yaw 0 it is the image-frame crop exactly, half a turn on it
    is the crop turned by 180 deg, and the gripper is drawn at yaw 0."""
    camera = OrthoCamera(96, 96, 0.002, position_m=(0.0, 0.0, 0.5))
    u, v = 47.5, 50.5  # an even crop's centre lies between pixels: turn the scene about that point
    grasp = camera.pixel_to_world(u, v, 0.5)
    scene = _boxes_scene(2)
    turned = scene.copy().apply_transform(
        trimesh.transformations.rotation_matrix(-yaw, [0, 0, 1], point=[grasp[0], grasp[1], 0]))
    image, grasp_frame = (FeatureConfig(crop_px=64, input_px=64, pixel_size_m=0.002, frame=f) for f in ("image", "grasp"))
    render = lambda mesh: torch.from_numpy(DepthRenderer(camera, [mesh], [0]).render())  # noqa: E731
    at = (torch.tensor([u]), torch.tensor([v]))
    depth = render(scene)
    ours = depth_crops(depth, *at, grasp_frame, yaw_rad=torch.tensor([yaw]))
    reference = depth_crops(render(turned), *at, image)
    # Heights within 2 mm (0.04 of the 50 mm scale) on nearly all pixels: nearest-pixel resampling and
    # the two renders' own sampling of sloped faces differ by a pixel at edges (turning the other way
    # agrees on under half).
    assert ((ours - reference).abs() < 0.04).float().mean() > 0.93
    assert not torch.allclose(ours, depth_crops(depth, *at, image))  # the turn is not a no-op
    torch.testing.assert_close(depth_crops(depth, *at, grasp_frame, yaw_rad=torch.tensor([0.0])),
                               depth_crops(depth, *at, image), rtol=0, atol=0)
    half_turn = depth_crops(depth, *at, grasp_frame, yaw_rad=torch.tensor([yaw + math.pi]))
    assert (augment_images(ours, 2, False) == half_turn).float().mean() > 0.99
    opening = torch.tensor([0.03])
    torch.testing.assert_close(gripper_images(torch.tensor([yaw]), opening, grasp_frame),
                               gripper_images(torch.tensor([0.0]), opening, image))
    with pytest.raises(WarpickError, match="need the grasps' yaws"):
        depth_crops(depth, *at, grasp_frame)


def test_grasp_frame_training_samples_keep_the_closing_axis_along_the_columns(tmp_path):
    """In the grasp frame the data module augments with the 4 symmetries that keep the closing axis
    (the gripper channel is the same image in every sample) and refuses more."""
    shard = write_shard(tmp_path / "a.mcap", piles=4, trials=6)
    dm = GraspDataModule([str(shard)], augment=4, crop_px=64, input_px=32, crop_frame="grasp", balance="none")
    dm.setup()
    assert dm.features.frame == "grasp"
    samples = [dm.train_dataloader().dataset[i] for i in range(8)]
    grippers = torch.stack([g for _, g, _ in samples])
    assert (grippers == grippers[0]).all()
    t, i = dm.table, int(dm.train_indices[0])
    crop = depth_crops(t.depths[t.pile[i]], torch.tensor([t.u_px[i]]), torch.tensor([t.v_px[i]]), dm.features,
                       yaw_rad=torch.tensor([t.yaw_rad[i]], dtype=torch.float32))[0]
    for k, (turns, flip) in enumerate(GRASP_FRAME_SYMMETRIES):
        torch.testing.assert_close(samples[k][0], augment_images(crop, turns, flip))
    with pytest.raises(WarpickError, match="augment must be 1..4"):
        GraspDataModule([str(shard)], augment=5, crop_frame="grasp")
    with pytest.raises(WarpickError, match="crop_frame must be one of"):
        GraspDataModule([str(shard)], crop_frame="gripper")


def test_max_per_class_caps_each_class_of_the_training_trials(tmp_path):
    shard = write_shard(tmp_path / "a.mcap", piles=10, trials=10)
    full = GraspDataModule([str(shard)], balance="none", crop_px=64, input_px=32)
    full.setup()
    labels = full.table.label
    counts = np.bincount(labels[full.train_indices], minlength=2)
    cap = int(counts.min()) - 2
    capped = GraspDataModule([str(shard)], balance="none", crop_px=64, input_px=32, max_per_class=cap)
    capped.setup()
    assert np.bincount(labels[capped.train_indices], minlength=2).tolist() == [cap, cap]
    assert set(capped.train_indices) <= set(full.train_indices)
    np.testing.assert_array_equal(capped.val_indices, full.val_indices)  # validation is not cut
    loose = GraspDataModule([str(shard)], balance="none", crop_px=64, input_px=32, max_per_class=10_000)
    loose.setup()
    np.testing.assert_array_equal(loose.train_indices, full.train_indices)
    with pytest.raises(WarpickError, match="max_per_class must be >= 1"):
        GraspDataModule([str(shard)], max_per_class=0)


def test_split_keeps_piles_whole_and_balance(tmp_path):
    table = load_trials([write_shard(tmp_path / "a.mcap", piles=20)])
    assert table.trial_index[:12].tolist() == list(range(10)) + [0, 1]  # each pile's trials in the order tried
    assert table.grasp_source[:4].tolist() == ["graspability"] * 3 + ["sampled"]
    train, val = split_by_pile(table, 0.1, seed=3)
    assert set(table.pile[train]).isdisjoint(table.pile[val]) and len(val) > 0
    assert sorted(np.concatenate([train, val]).tolist()) == list(range(len(table.label)))
    assert split_by_pile(table, 0.1, seed=3)[1].tolist() == val.tolist()
    kept = balance(train, table.label, 0)
    assert (table.label[kept] == 1).sum() == (table.label[kept] == 0).sum()


def test_datamodule_batches(tmp_path):
    write_shard(tmp_path / "a.mcap")
    dm = GraspDataModule([str(tmp_path / "*.mcap")], batch_size=4, crop_px=64, input_px=32, augment=8)
    dm.setup("fit")
    depth, gripper, label = next(iter(dm.train_dataloader()))
    assert depth.shape == gripper.shape == (4, 1, 32, 32) and label.dtype == torch.int64
    assert 0.0 <= depth.min() and depth.max() <= dm.features.depth_clip
    assert dm.features.floor_depth_m == OrthoCamera().position_m[2] and dm.features.despeckle
    raw = GraspDataModule([str(tmp_path / "*.mcap")], batch_size=4, crop_px=64, input_px=32, despeckle=False)
    raw.setup("fit")
    assert not raw.features.despeckle
    assert len(dm.train_dataloader().dataset) == 8 * len(dm.train_indices)
    assert dm.pile_keys(dm.train_indices).isdisjoint(dm.pile_keys(dm.val_indices))


def test_shards_of_two_grippers_or_two_openings_are_refused(tmp_path):
    write_shard(tmp_path / "a.mcap")
    write_shard(tmp_path / "b.mcap", prefix="q", gripper=Gripper(grip_force_n=40.0))
    with pytest.raises(WarpickError, match="b.mcap: simulated with another gripper .*one gripper"):
        GraspDataModule([str(tmp_path / "a.mcap"), str(tmp_path / "b.mcap")]).setup("fit")
    write_shard(tmp_path / "c.mcap", prefix="r", opening_m=0.05)
    with pytest.raises(WarpickError, match="open the gripper 2 ways"):
        GraspDataModule([str(tmp_path / "a.mcap"), str(tmp_path / "c.mcap")]).setup("fit")
    with pytest.raises(WarpickError, match="test shards were simulated with another gripper"):
        GraspDataModule([str(tmp_path / "a.mcap")], test_paths=[str(tmp_path / "b.mcap")]).setup("fit")
    dm = GraspDataModule([str(tmp_path / "a.mcap")], crop_px=64, input_px=32)
    dm.setup("fit")
    assert dm.gripper == {"gripper": Gripper().to_dict(), "sha256": Gripper().sha256(), "opening_m": 0.04,
                          "descent": descent_rule()}  # a shard that logs no trial settings: the defaults


def test_the_training_trials_descent_rule_is_recorded_and_shards_of_two_rules_are_refused(tmp_path):
    """The trials' finger-tip target rule travels with the gripper record (the planner's descent
    check and the closed loop read it); shards that aim the tips at other depths do not mix."""
    from dataclasses import asdict

    deep = asdict(TrialConfig(grasp_depth_m=0.025))
    write_shard(tmp_path / "a.mcap", trial=deep)
    write_shard(tmp_path / "b.mcap", prefix="q", trial={"grasp_depth_m": 0.025})  # fields it lacks: the defaults
    dm = GraspDataModule([str(tmp_path / "a.mcap"), str(tmp_path / "b.mcap")], crop_px=64, input_px=32)
    dm.setup("fit")
    assert dm.gripper["descent"] == descent_rule(TrialConfig(grasp_depth_m=0.025))
    assert dm.gripper["descent"]["grasp_depth_m"] == 0.025
    write_shard(tmp_path / "c.mcap", prefix="r")  # logs no trial settings: 15 mm
    with pytest.raises(WarpickError, match=r"c.mcap: its trials aim the finger tips otherwise than .*a.mcap's "
                                           r"\(grasp_depth_m 25 mm against 15 mm.*one descent rule"):
        GraspDataModule([str(tmp_path / "a.mcap"), str(tmp_path / "c.mcap")]).setup("fit")
    with pytest.raises(WarpickError, match="test shards' trials aim the finger tips otherwise"):
        GraspDataModule([str(tmp_path / "a.mcap")], test_paths=[str(tmp_path / "c.mcap")]).setup("fit")


def test_held_out_test_set_of_fresh_piles(tmp_path):
    train = write_shard(tmp_path / "train.mcap")
    test = write_shard(tmp_path / "test.mcap", piles=4, prefix="t")  # 20 successes, 20 failures
    dm = GraspDataModule([str(train)], test_paths=[str(test)], test_per_class=10, crop_px=64, input_px=32)
    dm.setup("fit")
    labels = dm.test_table.label[dm.test_indices]
    assert (labels == 1).sum() == (labels == 0).sum() == 10
    assert {dm.test_table.pile_keys[dm.test_table.pile[i]].split(":")[0] for i in dm.test_indices} == {str(test)}
    assert len(dm.test_dataloader().dataset) == 20
    with pytest.raises(WarpickError, match="20 successes and 20 failures; 21 of each were asked for"):
        GraspDataModule([str(train)], test_paths=[str(test)], test_per_class=21).setup("fit")
    with pytest.raises(WarpickError, match="6 test piles are also training piles .* another --seed"):
        GraspDataModule([str(train)], test_paths=[str(train)]).setup("fit")


def test_bad_training_input(tmp_path):
    with pytest.raises(WarpickError, match="no MCAP files given"):
        GraspDataModule([])
    with pytest.raises(WarpickError, match="none-.*: no files match"):
        GraspDataModule([str(tmp_path / "none-*.mcap")]).setup("fit")
    one_class = write_shard(tmp_path / "ones.mcap", labels=True)
    with pytest.raises(WarpickError, match="only successes in .*ones.mcap"):
        load_trials([one_class])
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap")
    with pytest.raises(WarpickError, match="junk.mcap: not a warpick MCAP shard"):
        load_trials([junk])
    good = write_shard(tmp_path / "good.mcap")
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(good.read_bytes()[: int(good.stat().st_size * 0.7)])
    with pytest.warns(UserWarning, match="cut.mcap: truncated"):
        table = load_trials([cut])
    assert 0 < len(table.label) < 60


def test_confusion_table():
    t = confusion_table(torch.tensor([[466, 134], [164, 436]]))
    assert (t["TP"], t["FP"], t["FN"], t["TN"]) == (436, 134, 164, 466)
    assert (t["precision"], t["recall"], t["F"]) == (0.765, 0.727, 0.745)  # the paper's Table II


def test_cli_fit_one_step(tmp_path):
    shard = write_shard(tmp_path / "a.mcap")
    main(["fit", "--config", str(ROOT / "configs" / "cpu-small.yaml"), f"--data.paths=[{shard}]",
          "--trainer.max_steps=1", "--trainer.logger=false", f"--trainer.default_root_dir={tmp_path / 'run'}",
          "--data.batch_size=4"])
    (ckpt,) = (tmp_path / "run" / "checkpoints").glob("last.ckpt")
    saved = torch.load(ckpt, weights_only=False)
    assert saved["warpick_features"]["input_px"] == 125 and saved["warpick_features"]["pixel_size_m"] == 0.002
    assert saved["warpick_gripper"] == {"gripper": Gripper().to_dict(), "sha256": Gripper().sha256(), "opening_m": 0.04,
                                        "descent": descent_rule()}
    from warpick.weights import checkpoint_weights, weights_sha256

    assert saved["warpick_weights_sha256"] == weights_sha256(checkpoint_weights(saved["state_dict"]))
    module = GraspModule.load_from_checkpoint(ckpt)
    assert module.features.crop_px == 250


def numpy_median_3x3(image: np.ndarray) -> np.ndarray:
    """Brute force: each pixel's 3 × 3 window (edges replicated) sorted, NaN as the farthest, the 5th."""
    far = np.where(np.isnan(image), np.inf, image)
    padded = np.pad(far, 1, mode="edge")
    h, w = image.shape
    windows = np.stack([padded[i : i + h, j : j + w] for i in range(3) for j in range(3)], axis=-1)
    median = np.sort(windows, axis=-1)[..., 4]
    return np.where(np.isinf(median), np.nan, median).astype(np.float32)


def test_despeckle_is_the_3x3_median_with_no_return_as_farthest():
    rng = np.random.default_rng(5)
    image = rng.uniform(0.4, 0.5, (23, 31)).astype(np.float32)
    image[rng.random(image.shape) < 0.3] = np.nan
    image[0, :] = np.nan  # an edge of holes
    ours = despeckled_m(torch.from_numpy(image)).numpy()
    np.testing.assert_array_equal(np.isnan(ours), np.isnan(numpy_median_3x3(image)))
    np.testing.assert_array_equal(np.nan_to_num(ours), np.nan_to_num(numpy_median_3x3(image)))


@pytest.mark.parametrize("reference", ["image", "crop"])
@pytest.mark.parametrize("despeckle", [False, True])
def test_depth_crop_matches_numpy_slicing(reference, despeckle):
    rng = np.random.default_rng(2)
    raw = rng.uniform(0.4, 0.5, (40, 50)).astype(np.float32)
    raw[3, 7] = 0.35  # the image's highest point, far from most crops (a speckle the median removes)
    raw[30:33, 20:24] = np.nan
    cfg = FeatureConfig(crop_px=16, input_px=16, pixel_size_m=0.001, depth_scale_m=0.04, depth_reference=reference,
                        despeckle=despeckle)
    u = np.array([25.2, 0.0, 49.0, -3.0, 10.6])
    v = np.array([20.0, 0.4, 39.0, 5.0, 44.0])
    ours = depth_crops(torch.from_numpy(raw), torch.from_numpy(u), torch.from_numpy(v), cfg)
    image = numpy_median_3x3(raw) if despeckle else raw
    padded = np.pad(image, 16, constant_values=np.nan)
    for k in range(len(u)):
        top, left = int(round(v[k] - 7.5)), int(round(u[k] - 7.5))
        ref = padded[top + 16 : top + 32, left + 16 : left + 32]
        surface = np.nanmin(image) if reference == "image" else np.nanmin(ref)
        expected = np.nan_to_num(np.clip((ref - surface) / 0.04, 0.0, 2.0), nan=2.0)
        np.testing.assert_allclose(ours[k, 0].numpy(), expected, atol=1e-5)


def test_other_schema_version_is_refused_by_name(tmp_path, monkeypatch):
    import warpick.log as log

    shard = write_shard(tmp_path / "old.mcap", piles=2, trials=2)
    monkeypatch.setattr(log, "SCHEMA_VERSION", log.SCHEMA_VERSION + 1)
    with pytest.raises(WarpickError, match=r"old.mcap: schema version 1, this warpick reads 2"):
        GraspDataModule([str(shard)]).setup("fit")


@pytest.mark.parametrize("config", [TINY, CPU_SMALL], ids=["tiny", "cpu-small"])
def test_grid_logits_equal_forward_on_every_pair(config):
    torch.manual_seed(3)
    net = GraspCNN(config).eval()
    n = config.input_px
    depth, gripper = torch.rand(5, 1, n, n), torch.rand(3, 1, n, n)
    pairs = net(depth.repeat(3, 1, 1, 1), gripper.repeat_interleave(5, dim=0))  # yaw-major
    torch.testing.assert_close(net.grid_logits(depth, gripper), pairs, atol=1e-5, rtol=1e-5)
    scripted = torch.jit.script(net)
    torch.testing.assert_close(scripted.grid_logits(depth, gripper), pairs, atol=1e-5, rtol=1e-5)


def test_ddp_on_two_cpu_processes(tmp_path):
    """warpick-train with trainer.strategy=ddp, devices=2 (gloo): both processes train, rank 0 writes."""
    import subprocess
    import sys

    train = write_shard(tmp_path / "train.mcap", piles=8)
    test = write_shard(tmp_path / "test.mcap", piles=2, prefix="t")
    run = tmp_path / "run"
    cmd = [sys.executable, "-m", "warpick.train", "fit", "--config", str(ROOT / "configs" / "cpu-small.yaml"),
           f"--data.paths=[{train}]", f"--data.test_paths=[{test}]", "--data.batch_size=4", "--data.augment=1",
           "--trainer.strategy=ddp", "--trainer.devices=2", "--trainer.accelerator=cpu", "--trainer.max_epochs=1",
           "--trainer.logger=false", f"--trainer.default_root_dir={run}", "--trainer.enable_progress_bar=false"]
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    assert "Initializing distributed: GLOBAL_RANK: 1, MEMBER: 2/2" in result.stderr + result.stdout
    assert (run / "checkpoints" / "last.ckpt").exists()
    written = json.loads((run / "table_ii.json").read_text())
    table = written["ours"]
    assert table["TP"] + table["FP"] + table["FN"] + table["TN"] == 20  # the whole test set, summed over ranks
    assert written["learned"] == learned(table)["learned"] and written["constant_accuracy"] == 0.5  # balanced


def test_a_model_that_answers_one_class_is_not_learned():
    """Against the constant answer's accuracy: 0.5 on a balanced test, the larger class's share otherwise."""
    constant = {"TP": 96, "FP": 96, "FN": 0, "TN": 0}  # calls everything a success: F 0.667, accuracy 0.5
    assert learned(constant)["learned"] is False and learned(constant)["test_accuracy"] == 0.5
    assert learned(constant)["constant_F"] == 0.667
    weak = {"TP": 55, "FP": 45, "FN": 45, "TN": 55}  # 0.55 on 200: its interval still reaches 0.5
    assert wilson_interval(110, 200)[0] < 0.5 and learned(weak)["learned"] is False
    good = {"TP": 70, "FP": 30, "FN": 30, "TN": 70}
    assert learned(good) == {"test_accuracy": 0.7, "test_accuracy_ci95": [round(x, 3) for x in wilson_interval(140, 200)],
                             "constant_accuracy": 0.5, "constant_F": 0.667, "learned": True}
    # 160 of 200 fail: 0.82 is only 0.02 above calling every grasp a failure, within the interval
    unbalanced = {"TP": 10, "FP": 6, "FN": 30, "TN": 154}
    assert wilson_interval(164, 200)[0] > 0.5 and learned(unbalanced)["constant_accuracy"] == 0.8
    assert learned(unbalanced)["learned"] is False
    printed = format_table_ii({**constant, **confusion_table(torch.tensor([[0, 96], [0, 96]]))})
    assert "NOT LEARNED" in printed and "against 0.500 for a constant answer" in printed
    assert "NOT LEARNED" not in format_table_ii({**good, **confusion_table(torch.tensor([[70, 30], [30, 70]]))})


def test_fit_without_a_best_checkpoint_tests_the_last_weights(tmp_path, monkeypatch, capsys):
    """Validation piles of one class leave nothing after balancing: no val metric, no "best"."""
    import warpick.data as data

    original = data.balance
    calls = []

    def no_validation(indices, labels, seed):
        calls.append(seed)
        return indices[:0] if len(calls) == 2 else original(indices, labels, seed)  # the second: validation

    monkeypatch.setattr(data, "balance", no_validation)
    shard, test = write_shard(tmp_path / "a.mcap"), write_shard(tmp_path / "t.mcap", piles=2, prefix="t")
    main(["fit", "--config", str(ROOT / "configs" / "cpu-small.yaml"), f"--data.paths=[{shard}]",
          f"--data.test_paths=[{test}]", "--trainer.max_steps=1", "--trainer.logger=false",
          f"--trainer.default_root_dir={tmp_path / 'run'}", "--data.batch_size=4"])
    out = capsys.readouterr().out
    assert "no best checkpoint" in out and "0 validation samples" in out
    assert "precision" in out  # Table II on the test piles, from the last weights


@pytest.mark.parametrize("case", ["no files", "no match", "not mcap", "one class", "missing checkpoint"])
def test_warpick_train_bad_input_is_one_line_and_status_2(tmp_path, capsys, case):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap")
    paths = {"no files": "[]", "no match": f"[{tmp_path / 'none-*.mcap'}]", "not mcap": f"[{junk}]",
             "one class": f"[{write_shard(tmp_path / 'ones.mcap', labels=True)}]",
             "missing checkpoint": f"[{write_shard(tmp_path / 'good.mcap')}]"}[case]
    command = ["test", f"--ckpt_path={tmp_path / 'absent.ckpt'}"] if case == "missing checkpoint" else ["fit"]
    with pytest.raises(SystemExit) as exc:
        main([*command, "--config", str(ROOT / "configs" / "cpu-small.yaml"), f"--data.paths={paths}",
              "--trainer.logger=false", f"--trainer.default_root_dir={tmp_path / 'run'}"])
    assert exc.value.code == 2
    err = [line for line in capsys.readouterr().err.strip().splitlines() if line.startswith("warpick-train")]
    expected = {"no files": "no MCAP files given", "no match": "no files match", "not mcap": "junk.mcap: not a warpick",
                "one class": "only successes", "missing checkpoint": "absent.ckpt: file not found"}[case]
    assert len(err) == 1 and err[0].startswith("warpick-train: error: ") and expected in err[0]


def test_cnn_scores_of_trial_records_are_the_planners_scores(tmp_path):
    """cnn_scores (the experiments' score of a logged trial) = the exported planner's p at that candidate."""
    import torch

    from warpick.export import export_planner
    from warpick.planner import Planner
    from warpick.train import GraspModule, cnn_scores

    from test_planner import FEATURES, NET, _depth, _save_checkpoint

    checkpoint = _save_checkpoint(tmp_path / "m.ckpt", NET, FEATURES)
    export_planner(checkpoint, tmp_path / "p.pt", image_hw=(64, 64))
    module = GraspModule(**{k: v for k, v in NET.to_dict().items()}).eval()
    saved = torch.load(checkpoint, weights_only=False)
    module.net.load_state_dict({k[len("net."):]: v for k, v in saved["state_dict"].items()})
    module.features = FEATURES
    depth = _depth()
    grasps = Planner.load(tmp_path / "p.pt")(depth)["grasps"].numpy()
    picked = grasps[:: 37]
    records = [({"u_px": float(u), "v_px": float(v), "yaw_rad": float(yaw), "opening_m": 0.05}, depth.numpy())
               for u, v, yaw, _ in picked]
    np.testing.assert_allclose(cnn_scores(module, records), picked[:, 3], atol=1e-5)


def test_make_rankers_training_config_trains_in_the_grasp_frame_and_exports(tmp_path, monkeypatch):
    """configs/ranker.yaml (`make ranker`): the last checkpoint at its fixed path, grasp-frame crops,
    and `warpick export --symmetries 4` takes it."""
    from warpick.cli import main as warpick_main
    from warpick.planner import Planner

    shard = write_shard(tmp_path / "a.mcap")
    monkeypatch.chdir(tmp_path)
    main(["fit", "--config", str(ROOT / "configs" / "ranker.yaml"), f"--data.paths=[{shard}]",
          "--trainer.max_steps=1", "--trainer.logger=false", "--data.batch_size=4"])
    ckpt = tmp_path / "out" / "ranker" / "train" / "last.ckpt"
    saved = torch.load(ckpt, weights_only=False)
    assert saved["warpick_features"]["frame"] == "grasp" and saved["warpick_features"]["input_px"] == 125
    assert saved["hyper_parameters"]["lr"] == 0.0005
    assert warpick_main(["export", str(ckpt), "--symmetries", "4", "--out", str(tmp_path / "p.pt"),
                         "--height-px", "96", "--width-px", "96"]) == 0
    metadata = Planner.load(tmp_path / "p.pt").metadata
    assert metadata["scoring"] == "grasp_frame" and len(metadata["symmetries"]) == 4


def test_make_ranker_trains_another_ranker_in_its_own_folder(tmp_path, monkeypatch):
    """`make ranker RANKER=DIR`: the Makefile's own training command (from `make -n`) puts the last
    checkpoint and the logs under DIR/train, not at configs/ranker.yaml's out/ranker."""
    import shlex

    folder = tmp_path / "other"
    dry = subprocess.run(["make", "-n", "-C", str(ROOT), "ranker", f"RANKER={folder}", "RANKER_SEEDS=5"],
                         check=True, capture_output=True, text=True).stdout
    command = next(line for line in dry.replace("\\\n", " ").splitlines() if "warpick-train fit" in line)
    args = shlex.split(command)
    args = args[args.index("fit") + 1:args.index("--data.paths")]  # the shards' paths are given below
    args[args.index("--config") + 1] = str(ROOT / "configs" / "ranker.yaml")
    shard = write_shard(tmp_path / "a.mcap")
    monkeypatch.chdir(tmp_path)
    main(["fit", *args, f"--data.paths=[{shard}]", "--trainer.max_steps=1", "--data.batch_size=4"])
    assert (folder / "train" / "last.ckpt").is_file()
    assert list((folder / "train" / "csv").rglob("metrics.csv"))
    assert not (tmp_path / "out" / "ranker").exists()


def _dry_run_rounds(target: str, folder, *variables: str):
    """`make -n TARGET` with ``variables``: each round's `warpick simulate` command that writes into
    ``folder``, parsed as simulate's arguments; the training's `warpick-train fit` argv and the
    shards it trains on; and every line (continuations joined)."""
    import shlex

    from warpick._arguments import build_parser

    dry = subprocess.run(["make", "-n", "-C", str(ROOT), target, *variables],
                         check=True, capture_output=True, text=True).stdout
    lines = dry.replace("\\\n", " ").splitlines()
    rounds = [shlex.split(line) for line in lines if "simulate" in line and str(folder) in line]
    rounds = [build_parser().parse_args(argv[argv.index("simulate"):]) for argv in rounds]
    (train,) = [shlex.split(line) for line in lines if "warpick-train fit" in line and str(folder) in line]
    shards = train[train.index("--data.paths") + 1].strip("[]").split(",")
    return rounds, train, shards, lines


def test_make_ranker_onpolicy_aims_its_rounds_with_the_ranker_and_trains_on_both_rounds(tmp_path):
    """`make ranker-onpolicy`: from `make -n`, each round empties its bins with the ranker of `make
    ranker` and aims with it, checked (the commands parse as `warpick simulate`'s); the training
    takes `make ranker`'s shards and the rounds' and writes under its own folder."""
    ranker, onpolicy = tmp_path / "ranker", tmp_path / "onpolicy"
    rounds, train, shards, lines = _dry_run_rounds("ranker-onpolicy", onpolicy, f"RANKER={ranker}", "RANKER_SEEDS=5",
                                                   "RANKER_PREPICK_SEEDS=6", f"RANKER_ONPOLICY={onpolicy}",
                                                   "RANKER_ONPOLICY_SEEDS=7 8")
    assert len(rounds) == 2
    for seed, args in zip((7, 8), rounds):
        assert str(args.policy) == str(args.prepick_policy) == str(ranker / "planner.pt")
        assert args.policy_descent_check and args.policy_proposals == 16 and args.prepicks == 9
        assert args.seed == seed and str(args.out) == str(onpolicy / f"prepick{seed}.mcap")
    assert train[train.index("--trainer.default_root_dir") + 1] == str(onpolicy / "train")
    assert shards == [f"{ranker}/round5-w*.mcap", f"{ranker}/prepick6-w*.mcap", f"{onpolicy}/prepick7-w*.mcap",
                      f"{onpolicy}/prepick8-w*.mcap"]
    assert any(f"export {onpolicy}/train/last.ckpt --symmetries 4 --out {onpolicy}/planner.pt" in line for line in lines)


def test_make_ranker_checked_aims_its_rounds_with_the_checked_index_and_trains_on_both(tmp_path):
    """`make ranker-checked`: from `make -n`, each round empties its bins with graspability+dc+gw and
    aims with it (the commands parse as `warpick simulate`'s, and the policy is the baseline, with no
    proposals to rank); the training takes `make ranker`'s shards and the rounds' under its own folder."""
    from warpick.policies import POLICIES

    ranker, checked = tmp_path / "ranker", tmp_path / "checked"
    rounds, train, shards, lines = _dry_run_rounds("ranker-checked", checked, f"RANKER={ranker}", "RANKER_SEEDS=5",
                                                   "RANKER_PREPICK_SEEDS=6", f"RANKER_CHECKED={checked}",
                                                   "RANKER_CHECKED_SEEDS=7 8")
    assert len(rounds) == 2
    for seed, args in zip((7, 8), rounds):
        assert args.policy == args.prepick_policy == "graspability+dc+gw" and args.policy in POLICIES
        assert args.policy_proposals == 0 and not args.policy_descent_check and args.prepicks == 9
        assert args.policy_share == 0.8 and args.seed == seed and str(args.out) == str(checked / f"prepick{seed}.mcap")
    assert train[train.index("--trainer.default_root_dir") + 1] == str(checked / "train")
    assert shards == [f"{ranker}/round5-w*.mcap", f"{ranker}/prepick6-w*.mcap", f"{checked}/prepick7-w*.mcap",
                      f"{checked}/prepick8-w*.mcap"]
    assert any(f"export {checked}/train/last.ckpt --symmetries 4 --out {checked}/planner.pt" in line for line in lines)
