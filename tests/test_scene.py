"""Piles on Newton: settling, discarding blow-ups, exact-mesh depth of the settled poses."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

import warpick
from warpick import WarpickError
from warpick.camera import OrthoCamera
from warpick.piles import PileConfig, drop_poses, settle
from warpick.proxy import Proxy
from warpick.scene import Scene, expand_counts
from warpick.tray import Tray

from conftest import posed, trimesh_depth


@pytest.fixture(scope="module")
def parts():
    return {p.name: p for p in warpick.bundled_parts()}


@pytest.fixture(scope="module")
def three_part_scene(parts):
    return Scene([parts["hex_prism"], parts["l_bracket"]], counts=[2, 1], worlds=2)


def test_lone_part_settles_on_the_floor(parts):
    scene = Scene([parts["hex_prism"]], part_count=1, worlds=1)
    (pile,) = settle(scene, [3])
    assert pile.ok and pile.settled and pile.reason == ""
    # It rests on the floor: its lowest vertex at z = 0 (within the solver's contact tolerance),
    # on a stable face: the centre 10.4 mm (half across flats) or 20 mm (half its length) up.
    lowest = posed(parts["hex_prism"].mesh, pile.poses[0]).vertices[:, 2].min()
    assert lowest == pytest.approx(0.0, abs=0.0008)
    assert min(abs(pile.poses[0, 2] - h) for h in (0.012 * np.cos(np.pi / 6), 0.02)) < 0.001
    assert pile.max_speed_m_s < 0.02 and abs(pile.min_separation_m) < 0.002
    assert Tray().inside_xy(pile.poses[:, :3]).all()


def test_exploding_starts_are_discarded_with_a_reason(parts):
    scene = Scene([parts["hex_prism"]], part_count=2, worlds=3)
    fine = drop_poses(scene, 0, PileConfig(method="layers"))
    overlapping = fine.copy()
    overlapping[1] = overlapping[0]  # two parts in one place
    sunk = fine.copy()
    sunk[0, 2] = -0.004  # half inside the floor
    piles = settle(scene, [0, 1, 2], poses=np.stack([fine, overlapping, sunk]))
    assert piles[0].ok
    for pile in piles[1:]:
        assert not pile.ok
        assert any(word in pile.reason for word in ("exploded", "fell out", "penetration", "NaN"))


def test_depth_of_the_settled_pile_is_the_exact_meshes(three_part_scene, parts):
    scene = three_part_scene
    piles = settle(scene, [0, 1])
    assert all(p.ok for p in piles)
    camera = OrthoCamera(100, 100, 0.0025)
    renderer = scene.depth_renderer(camera)
    for pile in piles:
        depth = renderer.render(pile.poses)
        exact = [posed(scene.parts[t].mesh, pose) for t, pose in zip(pile.part_types, pile.poses)]
        ref = trimesh_depth(camera, trimesh.util.concatenate(exact + scene.tray.meshes()))
        close = np.abs(depth - ref) <= 1e-4
        assert close.mean() >= 0.999
        # The collision boxes are not what the camera sees: their raycast differs somewhere.
        boxes = []
        for t, pose in zip(pile.part_types, pile.poses):
            approx = warpick.approximate(scene.parts[t].mesh)
            boxes += [posed(b, pose) for b in approx.box_meshes()]
        box_ref = trimesh_depth(camera, trimesh.util.concatenate(boxes + scene.tray.meshes()))
        assert (np.abs(depth - box_ref) > 1e-3).sum() > 20


def test_same_seed_same_pile(three_part_scene):
    a = settle(three_part_scene, [5, 6])
    b = settle(three_part_scene, [5, 6])
    for p, q in zip(a, b):
        np.testing.assert_array_equal(p.poses, q.poses)


def test_piles_settle_with_the_settles_solver_settings_whatever_the_trials_use(parts, three_part_scene):
    """``PileConfig.solver_iterations`` and ``solver_relaxation`` settle the pile; the scene's own
    (the trials') come back after it."""
    from warpick.scene import SolverConfig

    trials = SolverConfig(iterations=12, rigid_contact_relaxation=1.5)
    scene = Scene([parts["hex_prism"], parts["l_bracket"]], counts=[2, 1], worlds=2, solver=trials)
    a, b = settle(scene, [5, 6]), settle(three_part_scene, [5, 6])
    for p, q in zip(a, b):
        np.testing.assert_array_equal(p.poses, q.poses)
    assert (scene.solver.iterations, scene.solver.rigid_contact_relaxation) == (12, 1.5)


def test_worlds_are_independent_piles(three_part_scene):
    piles = settle(three_part_scene, [7, 8])
    assert [p.part_names for p in piles] == [["hex_prism", "hex_prism", "l_bracket"]] * 2
    assert not np.allclose(piles[0].poses, piles[1].poses)


def test_bad_inputs(parts, three_part_scene):
    with pytest.raises(WarpickError, match="2 counts given for 1 part types"):
        expand_counts([parts["hex_prism"]], [1, 2], 0)
    with pytest.raises(WarpickError, match="unknown proxy 'spheres'"):
        Scene([parts["hex_prism"]], proxy="spheres")
    with pytest.raises(WarpickError, match="1 seeds given for 2 worlds"):
        settle(three_part_scene, [1])
    from warpick.piles import PileConfig
    from warpick.scene import SolverConfig
    with pytest.raises(WarpickError, match=r"XPBD contact relaxation must be in \(0, 2\), got 2.0"):
        SolverConfig(rigid_contact_relaxation=2.0)
    with pytest.raises(WarpickError, match="XPBD iterations must be >= 1, got 0"):
        SolverConfig(iterations=0)
    with pytest.raises(WarpickError, match="physics step must be > 0 s"):
        SolverConfig(dt_s=0.0)
    with pytest.raises(WarpickError, match=r"settling needs >= 1 XPBD iterations and a relaxation in \(0, 2\)"):
        PileConfig(solver_relaxation=0.0)
    assert [p.value for p in Proxy] == ["boxes", "refined", "hulls", "reference"]
    from warpick.proxy import proxy_shapes

    refined = proxy_shapes(parts["hex_prism"].mesh, "refined")
    assert refined.kind == "box" and refined.shape_count > proxy_shapes(parts["hex_prism"].mesh, "boxes").shape_count


@pytest.mark.parametrize("proxy", ["hulls", "reference"])
def test_convex_hull_proxies_settle(parts, proxy):
    boxes = Scene([parts["l_bracket"]], part_count=2, worlds=1)
    scene = Scene([parts["l_bracket"]], part_count=2, worlds=1, proxy=proxy)
    assert scene.model.shape_count > boxes.model.shape_count - 2  # hulls replace the boxes
    (pile,) = settle(scene, [0])
    assert pile.ok and pile.min_separation_m > -0.002


def test_full_contact_buffer_is_an_error(parts):
    from warpick.scene import SolverConfig

    scene = Scene([parts["hex_nut"]], part_count=3, worlds=1, solver=SolverConfig(contacts_per_body=1))
    with pytest.raises(WarpickError, match=r"contact buffer is full .* raise SolverConfig.contacts_per_body "
                                           r"\(warpick simulate --contacts-per-body N\)"):
        settle(scene, [0])


def test_unavailable_device_is_named():
    import warpick
    from warpick import WarpickError

    part = warpick.bundled_parts()[0]
    with pytest.raises(WarpickError, match=r"Warp device 'cuda:7' is not available here \(available: .*cpu"):
        Scene([part], part_count=1, device="cuda:7")
