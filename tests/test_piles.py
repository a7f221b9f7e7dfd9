"""Piles: the column drop, fill levels, settling stacked heaps, and pile statistics against brute force."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial import ConvexHull
from scipy.spatial.transform import Rotation

import warpick
from warpick import WarpickError
from warpick.camera import OrthoCamera
from warpick.piles import (PileConfig, PileStatistics, count_for_fill, drop_poses, hull_shadow_area_m2,
                           mean_shadow_area_m2, settle)
from warpick.scene import Scene
from warpick.tray import Tray

from conftest import posed, trimesh_depth

SMALL_TRAY = Tray(inner_x_m=0.1, inner_y_m=0.1)
"""A bin for tiny stacked piles: eight prisms cover its floor and have to lie on each other."""


@pytest.fixture(scope="module")
def parts():
    return {p.name: p for p in warpick.bundled_parts()}


@pytest.fixture(scope="module")
def stacked(parts):
    """Two settled worlds of eight hex prisms and two hex nuts in the small tray."""
    scene = Scene([parts["hex_prism"], parts["hex_nut"]], counts=[8, 2], worlds=2, tray=SMALL_TRAY)
    return scene, settle(scene, [11, 12])


def _aabbs(scene: Scene, poses: np.ndarray) -> np.ndarray:
    """World bounding boxes [N, 2, 3] of each part's collision proxy at ``poses``."""
    out = []
    for t, pose in zip(scene.part_types, poses):
        p = Rotation.from_quat(pose[3:]).apply(scene.proxy_shapes[t].points()) + pose[:3]
        out.append([p.min(axis=0), p.max(axis=0)])
    return np.array(out)


def test_column_start_poses_do_not_overlap_and_stay_in_the_bin(stacked):
    scene, _ = stacked
    config = PileConfig()
    poses = drop_poses(scene, 5, config)
    np.testing.assert_array_equal(poses, drop_poses(scene, 5, config))  # seeded
    assert not np.array_equal(poses, drop_poses(scene, 6, config))
    np.testing.assert_allclose(np.linalg.norm(poses[:, 3:], axis=1), 1.0, atol=1e-12)
    boxes = _aabbs(scene, poses)
    half = np.array([SMALL_TRAY.inner_x_m, SMALL_TRAY.inner_y_m]) / 2 - config.xy_margin_m
    assert (boxes[:, 0, :2] >= -half - 1e-9).all() and (boxes[:, 1, :2] <= half + 1e-9).all()
    assert (boxes[:, 0, 2] >= config.gap_m - 1e-9).all()
    for i in range(len(boxes)):  # brute force: no two proxies' boxes overlap
        for j in range(i + 1, len(boxes)):
            apart = (boxes[i, 1] <= boxes[j, 0] + 1e-9) | (boxes[j, 1] <= boxes[i, 0] + 1e-9)
            assert apart.any(), f"parts {i} and {j} start overlapping"
    # Ten parts over a 10 cm square stack: some start above others.
    assert boxes[:, 0, 2].max() > 0.01


def test_an_overflowing_bin_names_how_many_fit(parts):
    scene = Scene([parts["hex_prism"]], part_count=40, worlds=1, tray=SMALL_TRAY)
    with pytest.raises(WarpickError, match=r"the bin overflows: 40 parts stack higher than 0.1 m .* about \d+ fit"):
        drop_poses(scene, 0, PileConfig(max_column_m=0.1))
    big = Tray(inner_x_m=0.03, inner_y_m=0.03)
    with pytest.raises(WarpickError, match="does not fit the drop area"):
        drop_poses(Scene([parts["pipe_tee"]], part_count=1, worlds=1, tray=big), 0)


def test_bad_pile_configs_are_named():
    with pytest.raises(WarpickError, match="unknown drop method 'pour'"):
        PileConfig(method="pour")
    with pytest.raises(WarpickError, match="drop area fraction"):
        PileConfig(drop_area_fraction=0.0)
    with pytest.raises(WarpickError, match="fill must be > 0"):
        count_for_fill([], -1.0)


def _union_area_m2(vertices_2d: np.ndarray, faces: np.ndarray, pixel_m: float = 0.0002) -> float:
    """Brute force: the area of the union of 2-D triangles, by point-in-triangle tests on a fine grid."""
    lo, hi = vertices_2d.min(axis=0), vertices_2d.max(axis=0)
    xs = np.arange(lo[0], hi[0], pixel_m) + pixel_m / 2
    ys = np.arange(lo[1], hi[1], pixel_m) + pixel_m / 2
    gx, gy = np.meshgrid(xs, ys)
    points = np.column_stack([gx.ravel(), gy.ravel()])
    covered = np.zeros(len(points), dtype=bool)
    for a, b, c in vertices_2d[faces]:
        d = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
        if abs(d) < 1e-14:
            continue
        u = ((b[0] - points[:, 0]) * (c[1] - points[:, 1]) - (b[1] - points[:, 1]) * (c[0] - points[:, 0])) / d
        v = ((c[0] - points[:, 0]) * (a[1] - points[:, 1]) - (c[1] - points[:, 1]) * (a[0] - points[:, 0])) / d
        covered |= (u >= 0) & (v >= 0) & (u + v <= 1)
    return covered.sum() * pixel_m * pixel_m


def test_rendered_mean_shadow_is_the_average_projection_of_concave_parts(parts):
    """The rendered shadow against brute-force projections of the exact mesh at the same rotations;
    for a convex part it is Cauchy's (the hull's area / 4), for an L-bracket less."""
    part = parts["l_bracket"]
    rotations = Rotation.random(16, random_state=3)
    vertices = np.asarray(part.mesh.vertices)
    reference = np.mean([_union_area_m2(r.apply(vertices)[:, :2], np.asarray(part.mesh.faces)) for r in rotations])
    assert mean_shadow_area_m2(part, orientations=16, seed=3) == pytest.approx(reference, rel=0.02)
    assert mean_shadow_area_m2(part) < 0.9 * hull_shadow_area_m2(part)
    assert mean_shadow_area_m2(parts["hex_prism"]) == pytest.approx(hull_shadow_area_m2(parts["hex_prism"]), rel=0.02)


def test_mean_shadow_is_the_average_projection(parts):
    """Cauchy's formula for the hull against brute force: project the hull at many random orientations."""
    for name in ("hex_prism", "l_bracket"):
        part = parts[name]
        vertices = np.asarray(part.mesh.convex_hull.vertices)
        rotations = Rotation.random(800, random_state=0).as_matrix()
        areas = [ConvexHull((vertices @ r.T)[:, :2]).volume for r in rotations]  # 2-D "volume" is the area
        assert hull_shadow_area_m2(part) == pytest.approx(np.mean(areas), rel=0.03)
    tray = Tray()
    n = count_for_fill([parts["hex_prism"]], 1.0, tray=tray)
    assert n * mean_shadow_area_m2(parts["hex_prism"]) == pytest.approx(tray.floor_area_m2, rel=0.02)
    assert count_for_fill([parts["hex_prism"]], 0.5) == pytest.approx(n / 2, abs=1)


def test_stacked_piles_settle_with_honest_contacts(stacked):
    scene, piles = stacked
    for pile in piles:
        assert pile.ok, pile.reason
        assert pile.min_separation_m >= -PileConfig().penetration_m
        # What stays in the tray lies inside it; a part that went over a wall is parked and counted.
        assert Tray.inside_xy(SMALL_TRAY, pile.poses[pile.present, :3]).all()
        assert pile.spilled == int((~pile.present).sum()) <= 1
        assert (pile.poses[~pile.present, 2] < -10.0).all()
    stats = PileStatistics(scene)
    assert max(stats(p.poses).resting_share for p in piles) > 0.2  # parts lie on parts
    for pile in piles:  # the contact graph: what rests on what sits higher
        i, j = np.nonzero(pile.resting_on)
        assert len(i) > 0 and not pile.resting_on.diagonal().any()
        assert np.mean(pile.poses[i, 2] > pile.poses[j, 2]) > 0.9
        assert (pile.contact_count[pile.present] > 0).all()  # every part in the tray touches the floor or a part


def test_statistics_match_brute_force(stacked):
    scene, piles = stacked
    pile = next(p for p in piles if p.present.all())  # a pile with no part spilled over a wall
    stats = PileStatistics(scene, pixel_m=0.001)(pile.poses, resting_on=pile.resting_on)
    exact = [posed(scene.parts[t].mesh, pose) for t, pose in zip(scene.part_types, pile.poses)]
    lows = np.array([m.vertices[:, 2].min() for m in exact])
    assert stats.part_count == 10
    assert stats.supported_share == pytest.approx(pile.resting_on.any(axis=1).mean())
    assert stats.supported_share >= stats.resting_share - 0.1  # what lies on parts is held up by them
    assert stats.resting_share == pytest.approx(np.mean(lows > 0.003), abs=1e-4)  # both parts are thicker than 6 mm
    assert stats.height_m == pytest.approx(max(m.vertices[:, 2].max() for m in exact), abs=1e-5)
    camera = OrthoCamera(100, 100, 0.001, position_m=(0.0, 0.0, 1.0))
    depth = trimesh_depth(camera, trimesh.util.concatenate(exact))
    assert stats.floor_coverage == pytest.approx(np.isfinite(depth).mean(), abs=0.01)
    # Visible parts: each part's own pixels in the pile's image, by trimesh's first hit.
    ids = _first_hit_ids(camera, exact)
    area = np.bincount(ids[ids >= 0], minlength=10) * 1e-6
    assert abs(stats.visible_count - int((area >= PileConfig().visible_area_m2).sum())) <= 1
    # Parked parts do not count.
    present = np.ones(10, dtype=bool)
    present[:3] = False
    assert PileStatistics(scene)(pile.poses, present).part_count == 7


def _first_hit_ids(camera, meshes) -> np.ndarray:
    depths = np.stack([trimesh_depth(camera, m) for m in meshes])
    nearest = np.where(np.isfinite(depths), depths, np.inf).argmin(axis=0)
    return np.where(np.isfinite(depths).any(axis=0), nearest, -1)


def test_id_render_names_the_nearest_instance(stacked):
    scene, piles = stacked
    camera = OrthoCamera(60, 60, 0.0015, position_m=(0.0, 0.0, 1.0))
    renderer = scene.depth_renderer(camera, tray=False)
    depth, ids = renderer.render(piles[1].poses, ids=True)
    np.testing.assert_array_equal(depth, renderer.render(piles[1].poses), strict=True)
    assert ((ids >= 0) == np.isfinite(depth)).all()
    exact = [posed(scene.parts[t].mesh, pose) for t, pose in zip(scene.part_types, piles[1].poses)]
    reference = _first_hit_ids(camera, exact)
    assert (ids == reference).mean() > 0.99  # ties at shared edges may differ


def test_thin_parts_rest_on_others_at_half_their_thickness(parts):
    from warpick.piles import resting_height_m, thickness_m

    assert thickness_m(parts["retaining_ring"]) == pytest.approx(0.0025, abs=1e-6)
    assert resting_height_m(parts["retaining_ring"]) == pytest.approx(0.00125, abs=1e-6)
    assert resting_height_m(parts["hex_prism"]) == 0.003


def test_near_only_trials_agree_with_simulating_every_part(stacked):
    """The near-only rule (neighbours, what rests on them, their supports) on a stacked pile."""
    from warpick.camera import heights_from_depth
    from warpick.grasps import sample_grasps
    from warpick.pick import TrialConfig, TrialRunner

    scene, piles = stacked
    camera = OrthoCamera(100, 100, 0.001)
    renderer = scene.depth_renderer(camera)
    points = [heights_from_depth(renderer.render(p.poses), camera) for p in piles]
    rng = np.random.default_rng(3)
    grasps = [sample_grasps(p, scene, 2, rng, random_share=0.5) for p in piles]
    near, full = TrialRunner(scene), TrialRunner(scene, TrialConfig(near_margin_m=None))
    kept = [near._prepare(p, g, pts)[3] for p, gs, pts in zip(piles, grasps, points) for g in gs]
    assert 0 < np.mean([k.sum() for k in kept]) < 10  # some parts are left out, not all
    # And against a trial with no shortcut: every part, woken parts stay awake, the whole lift and hold.
    plain = TrialRunner(scene, TrialConfig(near_margin_m=None, rest_speed_m_s=None, end_when_decided=False))
    a = [r.kind for k in range(2) for r in near.run(piles, [g[k] for g in grasps], points)]
    b = [r.kind for k in range(2) for r in full.run(piles, [g[k] for g in grasps], points)]
    c = [r.kind for k in range(2) for r in plain.run(piles, [g[k] for g in grasps], points)]
    assert a == b == c


def test_a_settle_that_fills_its_contact_buffer_settles_again_in_a_larger_one(parts, stacked):
    """Dropped contacts never count: the settle starts over in a larger buffer, which later piles keep."""
    _, reference = stacked
    scene = Scene([parts["hex_prism"], parts["hex_nut"]], counts=[8, 2], worlds=2, tray=SMALL_TRAY)
    scene.pile_capacity = 8
    piles = settle(scene, [11, 12])
    assert scene.pile_capacity > 8 and scene.peak_contacts < scene.pile_capacity
    for pile, ref in zip(piles, reference):
        assert pile.ok == ref.ok and pile.settle_s == ref.settle_s
        np.testing.assert_allclose(pile.poses, ref.poses, atol=1e-6)
    scene.pile_capacity = scene.settle_capacity = 8  # and with no larger buffer allowed, an error naming the setting
    with pytest.raises(WarpickError, match="contact buffer is full.*contacts-per-body"):
        settle(scene, [11, 12])


def test_a_heap_settling_again_with_its_resting_parts_asleep_moves_only_what_is_disturbed(stacked):
    """After a pick, what it left at rest sleeps: a part dropped back onto the heap lands, the rest hold."""
    scene, piles = stacked
    poses = np.stack([p.poses for p in piles])
    present = np.stack([p.present for p in piles])
    top = int(np.argmax(np.where(present[0], poses[0, :, 2], -np.inf)))
    moved = poses.copy()
    moved[0, top, 2] += 0.03  # world 0's top part, 3 cm up: it falls back onto the heap
    asleep = present.copy()
    asleep[0, top] = False
    again = settle(scene, [11, 12], poses=moved, parked=~present, asleep=asleep)
    assert all(p.ok for p in again), [p.reason for p in again]
    assert again[0].poses[top, 2] < moved[0, top, 2] - 0.02, "the dropped part fell"
    np.testing.assert_array_equal(again[1].poses[present[1]], poses[1][present[1]])  # untouched: held exactly
    still = present[0].copy()
    still[top] = False
    shift = np.linalg.norm(again[0].poses[still, :3] - poses[0, still, :3], axis=1)
    assert (shift == 0.0).any(), "a part the fall did not reach stayed asleep, where it was"
    assert shift.max() < 0.01, "what it woke settled where it lay (nudged by the fall at most)"
    assert not scene.sleeping, "settle leaves every part awake"
