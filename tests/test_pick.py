"""Pick trials: a centred grasp on a lone part succeeds, a far one misses, walls block, repeatable."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import warpick
from warpick.camera import OrthoCamera
from warpick.camera import heights_from_depth
from warpick.grasps import Grasp, descent_blockage_m, footprint_heights, plan_descent, sample_grasps
from warpick.pick import TrialRunner, TrialConfig
from warpick.piles import settle
from warpick.scene import Scene


@pytest.fixture(scope="module")
def lone():
    """Two worlds, each one hex prism settled on the floor, with depth points and a trial runner.

    The settled prisms are slid (still at rest on the floor) to where the palm clears the walls.
    """
    parts = {p.name: p for p in warpick.bundled_parts()}
    scene = Scene([parts["hex_prism"]], part_count=1, worlds=2)
    piles = settle(scene, [0, 1])
    for pile, xy in zip(piles, [(0.01, -0.015), (0.03, 0.02)]):
        pile.poses[0, :2] = xy
    camera = OrthoCamera(125, 125, 0.002)
    renderer = scene.depth_renderer(camera)
    points = [heights_from_depth(renderer.render(p.poses), camera) for p in piles]
    return scene, piles, points, TrialRunner(scene)


def _across(pile) -> Grasp:
    """A grasp at the prism's centre, closing across its long axis."""
    axis = Rotation.from_quat(pile.poses[0, 3:]).apply([0.0, 0.0, 1.0])
    return Grasp(float(pile.poses[0, 0]), float(pile.poses[0, 1]), float(np.arctan2(axis[1], axis[0]) + np.pi / 2))


def test_centred_grasp_succeeds_and_far_grasp_misses(lone):
    scene, piles, points, runner = lone
    part_xy = piles[1].poses[0, :2]
    away = part_xy - 0.1 * part_xy / np.linalg.norm(part_xy)  # 10 cm off, towards the open middle
    results = runner.run(piles, [_across(piles[0]), Grasp(float(away[0]), float(away[1]), 0.3)], points)
    hit, miss = results
    assert hit.success and hit.kind == "success" and hit.lifted_count == 1
    assert hit.grip_opening_m == pytest.approx(0.024, abs=0.003)  # across the corners, 24 mm
    assert not miss.success and miss.kind == "miss" and miss.lifted_count == 0
    # The descent rule: tips aim grasp_depth below the surface at the grasp point.
    h = scene.parts[0].mesh.extents.min()
    assert hit.z_target_m == pytest.approx(h - TrialConfig().grasp_depth_m, abs=0.002)
    assert hit.z_stop_m == pytest.approx(hit.z_target_m, abs=1e-4) and not hit.blocked


def test_idle_worlds_and_same_records(lone):
    _, piles, points, runner = lone
    grasps = [_across(piles[0]), None]
    first = runner.run(piles, grasps, points)
    again = runner.run(piles, grasps, points)
    assert first[1] is None and again[1] is None
    arrays = ("final_poses", "lifted")
    drop_wall = lambda r: {k: v for k, v in dataclasses.asdict(r).items() if k not in ("wall_s", *arrays)}  # noqa: E731
    assert drop_wall(first[0]) == drop_wall(again[0])
    for name in arrays:
        np.testing.assert_array_equal(getattr(first[0], name), getattr(again[0], name))
    assert first[0].final_poses.shape == (1, 7) and first[0].lifted.tolist() == [first[0].success]


def test_finger_over_a_wall_is_blocked(lone):
    scene, piles, points, _ = lone
    near_wall = Grasp(scene.tray.inner_x_m / 2 - 0.035, 0.0, 0.0, 0.07)  # the +x finger comes down on the wall
    z_start, z_target, _ = plan_descent(points[0], near_wall, scene, TrialConfig())
    assert z_start >= scene.tray.wall_height_m and z_target < 0.01
    runner = TrialRunner(scene, TrialConfig(lift_m=0.02, hold_s=0.05))
    result = runner.run(piles, [near_wall, None], points)[0]
    assert result.blocked and result.kind == "blocked"
    assert result.z_stop_m == pytest.approx(scene.tray.wall_height_m, abs=0.002)
    rule = {k: getattr(TrialConfig(), k) for k in ("grasp_depth_m", "centre_radius_m", "min_tip_height_m")}
    assert descent_blockage_m(points[0], near_wall, scene, **rule) == pytest.approx(
        scene.tray.wall_height_m - z_target)  # the check a planner makes sees it coming
    assert descent_blockage_m(points[0], _across(piles[0]), scene, **rule) <= 0.0  # the centred grasp: clear


def _inside(points_xy: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """Which points lie in the convex polygon ``corners`` [4, 2] (counter-clockwise), edges included."""
    inside = np.ones(len(points_xy), dtype=bool)
    for a, b in zip(corners, np.roll(corners, -1, axis=0)):
        cross = (b[0] - a[0]) * (points_xy[:, 1] - a[1]) - (b[1] - a[1]) * (points_xy[:, 0] - a[0])
        inside &= cross >= -1e-12
    return inside


def test_footprint_heights_are_the_highest_pixels_inside_the_rotated_footprints():
    """Against explicit geometry: each footprint's corners rotated into the world, every pixel
    tested against its edges; and the blockage is what rises above the descent rule's tip target."""
    from types import SimpleNamespace

    from warpick.gripper import Gripper
    from warpick.grasps import gripper_rects
    from warpick.tray import Tray

    rng = np.random.default_rng(3)
    camera = OrthoCamera(96, 96, 0.002)
    depth = np.full((96, 96), 0.5, np.float32)
    for _ in range(14):
        u, v = rng.integers(0, 86, 2)
        depth[v:v + rng.integers(3, 12), u:u + rng.integers(3, 12)] = rng.uniform(0.44, 0.49)
    points = heights_from_depth(depth, camera)
    scene = SimpleNamespace(gripper=Gripper(), tray=Tray(), opening_m=0.03)
    z = points[..., 2].reshape(-1)
    xy = points[..., :2].reshape(-1, 2)
    fingers, palm = gripper_rects(scene.gripper, 0.03)
    signs = set()
    for _ in range(40):
        grasp = Grasp(*rng.uniform(-0.06, 0.06, 2), rng.uniform(0, np.pi), 0.03)
        c, s = np.cos(grasp.yaw_rad), np.sin(grasp.yaw_rad)

        def world(rect):
            a0, a1, c0, c1 = rect
            local = np.array([[a0, c0], [a1, c0], [a1, c1], [a0, c1]])
            return np.column_stack([grasp.x_m + local[:, 0] * c - local[:, 1] * s, grasp.y_m + local[:, 0] * s + local[:, 1] * c])

        under_fingers = _inside(xy, world(fingers[0])) | _inside(xy, world(fingers[1]))
        under_palm = _inside(xy, world(palm))
        centre = np.hypot(xy[:, 0] - grasp.x_m, xy[:, 1] - grasp.y_m) <= 0.003
        expected = [z[m].max(initial=0.0) for m in (centre, under_fingers, under_palm)]
        got = footprint_heights(points, grasp, scene, 0.03, centre_radius_m=0.003)
        np.testing.assert_allclose(got, expected, atol=1e-9)
        tip = max(expected[0] - 0.015, 0.002)
        blockage = descent_blockage_m(points, grasp, scene, grasp_depth_m=0.015, centre_radius_m=0.003,
                                      min_tip_height_m=0.002)
        assert blockage == pytest.approx(max(expected[1], expected[2] - scene.gripper.palm_underside_m) - tip)
        signs.add(blockage > 0)
    assert signs == {True, False}  # blocked descents and clear ones among the grasps


def test_the_pixel_index_reads_every_pixel_near_a_grasp_and_the_checks_agree_on_what_it_reads():
    """PixelIndex.near against a scan of every pixel: all pixels within the window, nothing that is
    not a pixel, none without x and y; and the descent and grip checks on what it returns equal the
    same checks on the whole image (what first_clear relies on)."""
    from types import SimpleNamespace

    from warpick.gripper import Gripper
    from warpick.grasps import PixelIndex, closing_contacts, footprint_reach_m
    from warpick.tray import Tray

    rng = np.random.default_rng(5)
    camera = OrthoCamera(120, 100, 0.0015)
    depth = np.full((100, 120), 0.5, np.float32)
    for _ in range(20):
        u, v = rng.integers(0, 110, 2)
        depth[v:v + rng.integers(3, 15), u:u + rng.integers(3, 15)] = rng.uniform(0.45, 0.49)
    depth[rng.integers(0, 100, 30), rng.integers(0, 120, 30)] = np.nan  # pixels with no return
    points = heights_from_depth(depth, camera)
    points[3, :7, :2] = np.nan  # pixels without a place in the plane: never near anything
    pixels = PixelIndex(points, cell_m=0.007)
    flat = points.reshape(-1, 3)
    key = {tuple(p[:2]) for p in flat if np.isfinite(p[:2]).all()}
    scene = SimpleNamespace(gripper=Gripper(), tray=Tray(), opening_m=0.03)
    rule = {"grasp_depth_m": 0.015, "centre_radius_m": 0.003, "min_tip_height_m": 0.002}
    half = footprint_reach_m(scene.gripper, 0.03) + rule["centre_radius_m"]
    widths = []
    for _ in range(60):
        x, y = rng.uniform(-0.11, 0.11), rng.uniform(-0.09, 0.09)
        got = pixels.near(x, y, half)
        window = (np.abs(flat[:, 0] - x) <= half) & (np.abs(flat[:, 1] - y) <= half)
        assert {tuple(p[:2]) for p in flat[window]} <= {tuple(p[:2]) for p in got} <= key
        grasp = Grasp(x, y, rng.uniform(0, np.pi), 0.03)
        assert footprint_heights(got, grasp, scene, 0.03, centre_radius_m=0.003) == footprint_heights(
            points, grasp, scene, 0.03, centre_radius_m=0.003)
        assert descent_blockage_m(got, grasp, scene, **rule) == descent_blockage_m(points, grasp, scene, **rule)
        whole = closing_contacts(points, grasp, scene, **rule)
        np.testing.assert_array_equal(closing_contacts(got, grasp, scene, **rule), whole)
        widths.append(whole[0])
    assert np.isnan(widths).any() and np.isfinite(widths).any()  # grips on nothing and on something
    assert len(pixels.near(1.0, 1.0, 0.01)) == 0  # far outside the image


def _lying_cylinder_depth(camera, radius_m: float, yaw_rad: float) -> np.ndarray:
    """Depth [m] of a cylinder lying on the floor (0.5 m from the camera), its axis at ``yaw_rad`` + pi/2
    through the origin: across the axis, the visible top is ``r + sqrt(r^2 - d^2)``; a box 30 x 30 x
    16 mm stands beside it, out of the fingers' strip."""
    points = heights_from_depth(np.zeros((camera.height_px, camera.width_px), np.float32), camera)
    x, y = points[..., 0], points[..., 1]
    d = x * np.cos(yaw_rad) + y * np.sin(yaw_rad)  # distance across the cylinder's axis
    height = np.where(np.abs(d) <= radius_m, radius_m + np.sqrt(np.clip(radius_m**2 - d**2, 0.0, None)), 0.0)
    height = np.where((np.abs(x - 0.035) <= 0.015) & (np.abs(y + 0.03) <= 0.015), 0.016, height)
    return (0.5 - height).astype(np.float32)


@pytest.mark.parametrize("yaw_rad", [0.0, 0.7, np.pi / 2])
def test_closing_contacts_find_the_grip_width_and_the_slope_the_fingers_meet(yaw_rad):
    """Against the geometry of a lying cylinder (r = 12 mm), closing across its axis: tips below its
    widest section meet its side, steep, at the full diameter; tips above it meet the dome where
    r + sqrt(r^2 - x0^2) is the tips' height, and the surface climbs 5 mm over x0 - x1 inward."""
    from types import SimpleNamespace

    from warpick.grasps import closing_contacts
    from warpick.gripper import Gripper
    from warpick.tray import Tray

    r, px = 0.012, 0.00025
    camera = OrthoCamera(400, 400, px)
    points = heights_from_depth(_lying_cylinder_depth(camera, r, yaw_rad), camera)
    scene = SimpleNamespace(gripper=Gripper(), tray=Tray(), opening_m=0.04)
    grasp = Grasp(0.0, 0.0, yaw_rad, 0.04)
    rule = {"centre_radius_m": 0.003, "min_tip_height_m": 0.002}
    # Tips at 24 - 15 = 9 mm, under the axis (12 mm): the fingers meet the side where it overhangs.
    width, steep = closing_contacts(points, grasp, scene, grasp_depth_m=0.015, **rule)
    assert width == pytest.approx(2 * r, abs=3 * px) and np.degrees(steep) > 80.0
    # Tips at 24 - 8 = 16 mm, above it: the dome.
    width, steep = closing_contacts(points, grasp, scene, grasp_depth_m=0.008, **rule)
    x0, x1 = np.sqrt(r**2 - (0.016 - r) ** 2), np.sqrt(r**2 - (0.021 - r) ** 2)
    assert width == pytest.approx(2 * x0, abs=3 * px)
    assert np.degrees(steep) == pytest.approx(np.degrees(np.arctan2(0.005, x0 - x1)), abs=3.0)
    # Nothing between the fingers above the tips: a floor, or a surface too low for the rule.
    flat = heights_from_depth(np.full((400, 400), 0.5, np.float32), camera)
    assert all(np.isnan(closing_contacts(flat, grasp, scene, grasp_depth_m=0.015, **rule)))


def test_sampled_grasps_aim_at_the_top_part(lone):
    scene, piles, _, _ = lone
    rng = np.random.default_rng(0)
    grasps = sample_grasps(piles[0], scene, 50, rng, position_noise_m=0.002)
    xy = np.array([[g.x_m, g.y_m] for g in grasps])
    assert np.linalg.norm(xy.mean(axis=0) - piles[0].poses[0, :2]) < 0.002
    assert all(0.0 <= g.yaw_rad < np.pi for g in grasps)
    assert grasps[0].opening_m == pytest.approx(scene.parts[0].mesh.extents.max() + 0.01)
    spread = sample_grasps(piles[0], scene, 200, rng, random_share=1.0)
    assert np.ptp([g.x_m for g in spread]) > 0.15


def test_near_parts_keep_neighbours_what_rests_on_them_and_their_supports():
    from warpick.piles import Pile

    parts = {p.name: p for p in warpick.bundled_parts()}
    scene = Scene([parts["hex_prism"]], part_count=5, worlds=1)
    # Upright prisms (24 mm across corners, 40 mm tall); the grasp at the origin closes along x,
    # its open fingers' outer faces at x = +-0.038 m.
    xy_z = [(0.0, 0.0, 0.02),  # A: under the grasp
            (0.085, 0.0, 0.02),  # B: 35 mm beyond the fingers: not near, but C stands on it
            (0.065, 0.0, 0.0605),  # C: 15 mm beyond the fingers (near), on top of B
            (0.065, 0.0, 0.101),  # E: on top of C
            (0.0, 0.1, 0.02)]  # D: far away
    poses = np.array([[x, y, z, 0, 0, 0, 1] for x, y, z in xy_z])
    pile = Pile(0, 0, ["hex_prism"] * 5, np.zeros(5, dtype=int), poses)
    runner = TrialRunner(scene)
    assert runner._near_parts(pile, Grasp(0.0, 0.0, 0.0), 0.06, 0.005).tolist() == [True, True, True, True, False]
    # Turned a quarter, the fingers close along y: C is then far from their strip.
    assert runner._near_parts(pile, Grasp(0.0, 0.0, np.pi / 2), 0.06, 0.005).tolist() == [True] + [False] * 4
    # Below the fingers' reach in z (the target above the parts' tops): nothing is near.
    assert not runner._near_parts(pile, Grasp(0.0, 0.0, 0.0), 0.06, 0.2).any()
    # A settled pile's contact graph decides instead of the boxes: without it B holds up nothing.
    pile.resting_on = np.zeros((5, 5), dtype=bool)
    assert runner._near_parts(pile, Grasp(0.0, 0.0, 0.0), 0.06, 0.005).tolist() == [True, False, True, True, False]
    assert TrialRunner(scene, TrialConfig(near_margin_m=None)).config.near_margin_m is None


def test_a_decided_trial_ends_early_with_the_full_trials_outcome(lone):
    """Holding nothing with nothing up, a trial ends early; its judgement is that of the full lift and hold."""
    scene, piles, points, _ = lone
    part_xy = piles[1].poses[0, :2]
    away = part_xy - 0.1 * part_xy / np.linalg.norm(part_xy)
    grasps = [_across(piles[0]), Grasp(float(away[0]), float(away[1]), 0.3)]
    early = TrialRunner(scene).run(piles, grasps, points)
    full = TrialRunner(scene, TrialConfig(end_when_decided=False)).run(piles, grasps, points)
    assert [r.kind for r in early] == [r.kind for r in full] == ["success", "miss"]
    assert early[0].sim_s == pytest.approx(full[0].sim_s, abs=0.06), "a held part's lift and hold are never cut"
    assert early[1].sim_s < full[1].sim_s - 0.3, "the empty lift ended once it could lift nothing"
    assert early[1].asleep.tolist() == [True], "the part nobody touched is at rest when the trial ends"
    assert early[0].asleep.tolist() == [False], "the lifted part is not"


def test_a_full_contact_buffer_starts_the_running_trials_over_in_a_larger_one(lone, monkeypatch):
    """Steps that drop contacts never count: the trials then running are run again, with the same results."""
    import warpick.pick as pick

    scene, piles, points, _ = lone
    grasps = [_across(piles[0]), _across(piles[1])]
    reference = TrialRunner(scene).run(piles, grasps, points)
    monkeypatch.setattr(pick, "MIN_TRIAL_CONTACTS", 4)
    monkeypatch.setattr(pick, "GRIPPER_CONTACTS", 0)
    tight = TrialRunner(scene, TrialConfig(contact_headroom=1e-3))  # starts with 4 contacts for both worlds
    results = tight.run(piles, grasps, points)
    assert tight.restarts >= 2
    assert [r.kind for r in results] == [r.kind for r in reference]
    np.testing.assert_array_equal([r.final_poses for r in results], [r.final_poses for r in reference])
    monkeypatch.setattr(scene, "settle_capacity", 4)  # no larger buffer allowed: an error naming the settings
    with pytest.raises(warpick.WarpickError, match="contact buffer is full.*contact-headroom"):
        TrialRunner(scene, TrialConfig(contact_headroom=1e-3)).run(piles, grasps, points)


def test_trials_find_contacts_within_their_own_gap_and_give_the_settles_back(lone):
    from warpick.scene import SolverConfig

    scene, piles, points, _ = lone
    runner = TrialRunner(scene, TrialConfig(contact_gap_m=0.002))
    runner.run(piles, [_across(piles[0]), None], points)
    assert scene.contact_gap_m == SolverConfig().rigid_gap_m
    np.testing.assert_allclose(scene.model.shape_gap.numpy(), SolverConfig().rigid_gap_m)
    with pytest.raises(warpick.WarpickError, match="contact gap must be >"):
        scene.use_contact_gap(0.0005)


def test_recorded_steps_replay_the_same_physics():
    """Steps replayed from a recorded launch list (``SolverConfig.capture_steps``) are the steps
    Python launches one by one, bit for bit: a stacked settle, queued trials with sleeping and
    near-only parts (new buffers, a new gripper callable each run), and a settle after a pick.
    Plain steps change the solver's settings between them: each is recorded anew."""
    from warpick.scene import SolverConfig

    parts = {p.name: p for p in warpick.bundled_parts()}
    camera = OrthoCamera(100, 100, 0.0025)

    def run(capture: bool):
        scene = Scene([parts["hex_nut"], parts["l_bracket"]], part_count=4, worlds=2,
                      solver=SolverConfig(capture_steps=capture))
        piles = settle(scene, [3, 4])
        # plain steps after a settle (its 30 iterations), then other iterations, relaxations, weightings
        for iterations, relaxation, weighted in ((10, 0.8, True), (10, 0.8, True), (30, 0.8, True), (30, 1.5, True),
                                                 (10, 0.8, False), (10, 0.8, True)):
            scene.solver.iterations = iterations
            scene.solver.rigid_contact_relaxation = relaxation
            scene.solver.rigid_contact_con_weighting = weighted
            scene.step()
        stepped = scene.state.body_q.numpy().copy()
        renderer = scene.depth_renderer(camera)
        points = [heights_from_depth(renderer.render(p.poses), camera) for p in piles]
        rng = np.random.default_rng(0)
        queues = [sample_grasps(p, scene, 2, rng, position_noise_m=0.004) for p in piles]
        runner = TrialRunner(scene)
        results = sorted(runner.run_queues(piles, queues, points), key=lambda r: r[:2])
        first = [r for w, k, r in results if k == 0]
        again = runner.run(piles, [queues[0][0], None], points)  # another run: a new gripper callable
        poses = np.stack([r.final_poses for r in first])
        resettled = settle(scene, [3, 4], poses=poses, asleep=np.stack([r.asleep for r in first]))
        return piles, [r for *_, r in results], again[0], resettled, stepped

    replayed, launched = run(True), run(False)
    for a, b in zip(replayed[0] + replayed[3], launched[0] + launched[3]):
        assert a.ok and b.ok
        np.testing.assert_array_equal(a.poses, b.poses)
    assert len(replayed[1]) == len(launched[1]) == 4
    for a, b in zip(replayed[1] + [replayed[2]], launched[1] + [launched[2]]):
        assert (a.kind, a.sim_s, a.lifted_count) == (b.kind, b.sim_s, b.lifted_count)
        np.testing.assert_array_equal(a.final_poses, b.final_poses)
    assert replayed[2].kind == replayed[1][0].kind
    np.testing.assert_array_equal(replayed[4], launched[4])


def test_an_unstable_trial_says_why_and_its_record_keeps_it(lone):
    """A penetration bound below any contact's (every overlap counts) makes the trial unstable for
    that reason alone; a stable trial gives none; the logged record carries the reason."""
    from warpick.pick import UNSTABLE_REASONS
    from warpick._shard import _trial_record
    from warpick.simulate import SimulateConfig

    scene, piles, points, runner = lone
    strict = TrialRunner(scene, dataclasses.replace(TrialConfig(), penetration_m=-0.05))
    grasps = [_across(piles[0]), None]
    (bad, _), (good, _) = strict.run(piles, grasps, points), runner.run(piles, grasps, points)
    assert bad.kind == "unstable" and not bad.success and bad.unstable_reason == "penetration"
    assert good.kind == "success" and good.unstable_reason == ""
    assert UNSTABLE_REASONS[-1] == "penetration"
    camera = OrthoCamera(125, 125, 0.002)
    assert _trial_record("p", 0, bad, camera, SimulateConfig(), "sampled")["unstable_reason"] == "penetration"
    assert "unstable_reason" not in _trial_record("p", 0, good, camera, SimulateConfig(), "sampled")


def test_a_finger_pressed_into_a_part_counts_as_overlap(lone):
    """The deepest overlap a trial is judged by includes the fingers': a finger tip placed 3 mm
    inside a part's collision boxes from above reads as -3 mm, against the boxes' own top."""
    from warpick.piles import posed_bounds
    from warpick.scene import gripper_poses

    scene, piles, _, _ = lone
    poses = np.stack([p.poses for p in piles])
    scene.set_part_poses(poses)
    _, top = posed_bounds(scene.proxy_points, scene.part_types, piles[0].poses)
    g = scene.gripper
    opening = 0.05
    x, y = piles[0].poses[0, :2]
    # The +1 finger's centre over the part's centre: the grasp centre half an opening and half a
    # finger away along the closing axis (yaw 0: x).
    q = scene.state.body_q.numpy()
    q[scene.gripper_bodies[0]] = gripper_poses(g, float(x) - opening / 2 - g.finger_thickness_m / 2, float(y), 0.0,
                                               float(top[0, 2]) - 0.003, opening)
    scene.state.body_q.assign(q)
    scene.reset_separations(worlds=True)
    scene.step()
    sep = scene.world_part_sep.numpy()
    assert sep[0] == pytest.approx(-0.003, abs=0.0005)
    assert sep[1] > -0.0005  # the other world's part lies alone on the floor
    scene.set_part_poses(poses)
