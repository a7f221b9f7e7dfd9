"""The box-compound approximation: exact fits, concave parts, determinism, cache, quality figures."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from warpick import Approximation, Method, WarpickError, approximate, load_mesh
from warpick.approximation import quality
from warpick.boxfit import fit_box

from conftest import ROOT, extrude


def _box_approx(centers, halves, quats=None, method=Method.BOXES) -> Approximation:
    centers = np.asarray(centers, dtype=float).reshape(-1, 3)
    halves = np.asarray(halves, dtype=float).reshape(-1, 3)
    quats = np.tile([0.0, 0.0, 0.0, 1.0], (len(centers), 1)) if quats is None else np.asarray(quats, float)
    hulls = tuple(
        (trimesh.creation.box(extents=2 * h).vertices + c, trimesh.creation.box().faces) for c, h in zip(centers, halves)
    )
    return Approximation(method, centers, quats, halves, hulls, 0.0, 0.0, 0.0, "", {})


def test_box_fits_back_to_itself(box_mesh, cache_dir):
    approx = approximate(box_mesh)
    assert approx.box_count == 1
    np.testing.assert_allclose(np.sort(approx.half_extents_m[0]), [0.005, 0.01, 0.015], atol=1e-6)
    np.testing.assert_allclose(approx.centers_m[0], box_mesh.centroid, atol=1e-6)
    # The fitted box, drawn from its centre and quaternion [x, y, z, w], is the input box.
    fitted = approx.box_meshes()[0]
    np.testing.assert_allclose(
        np.sort(np.round(fitted.vertices, 7), axis=0), np.sort(np.round(box_mesh.vertices, 7), axis=0), atol=1e-6
    )
    assert approx.coverage == pytest.approx(1.0, abs=1e-3)
    assert approx.excess == pytest.approx(0.0, abs=1e-3)


def test_l_shape_needs_two_boxes(l_mesh, cache_dir):
    approx = approximate(l_mesh)
    assert approx.box_count >= 2
    assert approx.coverage >= 0.95
    assert approx.excess <= 0.05
    single = approximate(l_mesh, max_boxes=1)
    assert single.box_count == 1
    # One box over the L's 40 x 30 mm bounds: the L is 600 of 1200 mm^2, so about half is excess.
    assert single.excess == pytest.approx(0.5, abs=0.02)


def test_every_hull_lies_in_its_box(cache_dir):
    """Checks quaternion order and box frames: each convex part is inside the box fitted to it."""
    approx = approximate(load_mesh(ROOT / "data" / "parts" / "hex_nut.obj"))
    for (vertices, _), centre, rot, half in zip(
        approx.hulls, approx.centers_m, approx.box_rotations(), approx.half_extents_m
    ):
        local = (vertices - centre) @ rot
        assert (np.abs(local) <= half + 1e-9).all()
        assert np.isclose(np.linalg.det(rot), 1.0)
    np.testing.assert_allclose(np.linalg.norm(approx.quats_xyzw, axis=1), 1.0)


def test_same_seed_same_boxes(l_mesh, tmp_path):
    a = approximate(l_mesh, seed=3, cache=False)
    b = approximate(l_mesh, seed=3, cache=False)
    np.testing.assert_array_equal(a.centers_m, b.centers_m)
    np.testing.assert_array_equal(a.quats_xyzw, b.quats_xyzw)
    np.testing.assert_array_equal(a.half_extents_m, b.half_extents_m)
    assert (a.coverage, a.excess) == (b.coverage, b.excess)


def test_cache_hit_is_used(l_mesh, cache_dir, monkeypatch):
    first = approximate(l_mesh)
    assert not first.from_cache
    assert len(list((cache_dir / "approx").glob("*.json"))) == 1
    import coacd

    def no_coacd(*args, **kwargs):
        raise AssertionError("CoACD ran although the cache had the result")

    monkeypatch.setattr(coacd, "run_coacd", no_coacd)
    again = approximate(l_mesh)
    assert again.from_cache
    np.testing.assert_array_equal(again.centers_m, first.centers_m)
    assert again.coverage == first.coverage and again.seconds == first.seconds
    with pytest.raises(AssertionError, match="CoACD ran"):
        approximate(l_mesh, seed=1)  # another parameter is another key


def test_corrupt_cache_entry_is_recomputed(l_mesh, cache_dir):
    first = approximate(l_mesh)
    (entry,) = (cache_dir / "approx").glob("*.json")
    entry.write_text('{"format": "warpick.approximation", "version": 1, "boxes": [')
    with pytest.warns(UserWarning, match="corrupt approximation cache entry"):
        again = approximate(l_mesh)
    assert not again.from_cache
    np.testing.assert_array_equal(again.centers_m, first.centers_m)
    assert json.loads(entry.read_text())["format"] == "warpick.approximation"  # rewritten whole
    assert approximate(l_mesh).from_cache


def test_hulls_method(l_mesh, cache_dir):
    approx = approximate(l_mesh, method="hulls")
    assert approx.method is Method.HULLS and approx.shape_count == len(approx.hulls) >= 2
    assert approx.coverage >= 0.95
    for vertices, faces in approx.hulls:
        assert trimesh.Trimesh(vertices, faces).is_convex


def test_more_parts_than_max_boxes_are_merged(l_mesh, cache_dir, monkeypatch):
    """If CoACD returns more parts than allowed, the cheapest pairs are merged."""
    import coacd

    cubes = []
    for x in range(4):
        cube = trimesh.creation.box(extents=(0.01, 0.01, 0.01))
        cube.apply_translation([0.01 * x + 0.005, 0.005, 0.005])
        cubes.append((cube.vertices, cube.faces))
    monkeypatch.setattr(coacd, "run_coacd", lambda *a, **k: cubes)
    approx = approximate(l_mesh, max_boxes=2, cache=False)
    assert approx.box_count == 2
    # Four cubes in a row merge into two 20 x 10 x 10 mm boxes.
    np.testing.assert_allclose(np.sort(approx.half_extents_m, axis=1), [[0.005, 0.005, 0.01]] * 2, atol=1e-9)


def test_quality_against_analytic_volumes(box_mesh):
    """Coverage and excess of hand-made proxies of a 2 x 1 x 1 cm block, by exact volume ratios."""
    block = trimesh.creation.box(extents=(0.02, 0.01, 0.01))
    half_inside = _box_approx([[-0.005, 0, 0]], [[0.005, 0.005, 0.005]])
    cov, exc = quality(block, half_inside, samples=20_000, seed=0)
    assert cov == pytest.approx(0.5, abs=0.015) and exc == pytest.approx(0.0, abs=1e-9)
    # A proxy 3 x 1 x 1 cm: covers all, a third of it is excess; two overlapping boxes count once.
    overlapping = _box_approx([[-0.005, 0, 0], [0.005, 0, 0]], [[0.01, 0.005, 0.005], [0.01, 0.005, 0.005]])
    cov, exc = quality(block, overlapping, samples=20_000, seed=0)
    assert cov == pytest.approx(1.0, abs=1e-9) and exc == pytest.approx(1 / 3, abs=0.015)


@pytest.mark.parametrize(
    ("name", "expected_excess"),
    [
        ("hex_prism", 1 - 0.75),  # a regular hexagon fills 3/4 of its across-corners x across-flats box
        ("elliptic_cylinder", 1 - np.pi / 4),  # an ellipse fills pi/4 of its bounding rectangle
    ],
)
def test_paper_parts_in_one_box(name, expected_excess, cache_dir):
    approx = approximate(load_mesh(ROOT / "data" / "parts" / f"{name}.obj"), max_boxes=1)
    assert approx.box_count == 1
    assert approx.excess == pytest.approx(expected_excess, abs=0.015)
    assert approx.coverage == pytest.approx(1.0, abs=1e-3)


def test_round_trip_through_json(l_mesh, cache_dir):
    approx = approximate(l_mesh)
    doc = json.loads(json.dumps(approx.to_dict()))
    assert doc["quaternion_order"] == "xyzw" and doc["units"] == "m"
    back = Approximation.from_dict(doc)
    np.testing.assert_array_equal(back.quats_xyzw, approx.quats_xyzw)
    assert back.method is approx.method and back.coverage == approx.coverage


def test_bad_parameters(l_mesh):
    with pytest.raises(WarpickError, match="max_boxes must be a whole number >= 1, got 0"):
        approximate(l_mesh, max_boxes=0)
    with pytest.raises(WarpickError, match="unknown method 'spheres'; use one of boxes, refined, hulls"):
        approximate(l_mesh, method="spheres")
    with pytest.raises(WarpickError, match="threshold must be in"):
        approximate(l_mesh, threshold=0)


def test_fit_box_is_minimal_for_a_rotated_box():
    rot = trimesh.transformations.euler_matrix(0.1, 0.2, 0.3)[:3, :3]
    corners = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T * [0.01, 0.02, 0.03]
    centre, quat, half = fit_box(corners @ rot.T + [0.1, 0.2, 0.3])
    np.testing.assert_allclose(np.sort(half), [0.01, 0.02, 0.03], atol=1e-9)
    np.testing.assert_allclose(centre, [0.1, 0.2, 0.3], atol=1e-9)
    assert quat[3] >= 0


def test_fit_box_holds_the_points_and_is_no_larger_than_trimesh_oriented_bounds():
    from warpick.boxfit import quat_xyzw_to_matrix

    rng = np.random.default_rng(3)
    clouds = [rng.normal(size=(n, 3)) * rng.uniform(0.005, 0.03, size=3) for n in (5, 12, 40, 200)]
    t = np.linspace(0, np.pi, 72, endpoint=False)  # a half tube: many faces, thinned directions
    ring = np.column_stack([np.cos(t), np.sin(t)])
    clouds.append(np.concatenate([np.column_stack([r * ring, np.full(len(t), z)]) for r in (0.008, 0.0055)
                                  for z in (0.0, 0.02)]))
    for points in clouds:
        points = points @ trimesh.transformations.random_rotation_matrix(rng.uniform(size=3))[:3, :3].T
        centre, quat, half = fit_box(points)
        rot = quat_xyzw_to_matrix(quat[None])[0]
        assert np.isclose(np.linalg.det(rot), 1.0) and np.all(np.diff(half) >= 0)
        local = (points - centre) @ rot
        assert (np.abs(local) <= half + 1e-9).all()  # every point inside
        _, extents = trimesh.bounds.oriented_bounds(points)
        assert np.prod(2 * half) <= np.prod(extents) * (1 + 1e-6)


def test_fit_box_of_flat_or_tiny_point_sets():
    square = np.array([[0, 0, 0], [0.01, 0, 0], [0.01, 0.02, 0], [0, 0.02, 0], [0.005, 0.01, 0]])
    centre, quat, half = fit_box(square)
    np.testing.assert_allclose(half, [0.0, 0.005, 0.01], atol=1e-9)
    np.testing.assert_allclose(centre, [0.005, 0.01, 0.0], atol=1e-9)
    centre, quat, half = fit_box(np.array([[0, 0, 0], [0.01, 0.01, 0.01], [0.02, 0.0, 0.0], [0.0, 0.0, 0.03]]))
    assert np.prod(half) > 0


def test_concave_parts_get_several_boxes(cache_dir):
    u = extrude(np.array([[0, 0], [30, 0], [30, 30], [20, 30], [20, 10], [10, 10], [10, 30], [0, 30]]) * 1e-3, 0.01)
    approx = approximate(u)
    assert approx.box_count >= 3 and approx.coverage >= 0.95 and approx.excess <= 0.1


def test_refined_boxes_spend_the_budget_where_the_phantom_volume_is(cache_dir):
    from warpick.approximation import _inside_count
    from warpick.mesh import mesh_contains

    mesh = load_mesh(ROOT / "data" / "parts" / "hex_prism.obj")
    paper = approximate(mesh, max_boxes=10)
    refined = approximate(mesh, max_boxes=10, method="refined")
    assert paper.box_count == 1 and 1 < refined.box_count <= 10 and refined.method is Method.REFINED
    assert refined.coverage >= 0.999 and refined.excess < 0.5 * paper.excess
    # Brute force against the exact mesh: points inside the part are inside some box, and the
    # boxes' union has less volume outside the part than the paper's one box.
    rng = np.random.default_rng(7)
    lo, hi = mesh.bounds
    points = rng.uniform(lo - 0.002, hi + 0.002, size=(20_000, 3))
    inside = mesh_contains(mesh, points)
    assert (_inside_count(refined, points[inside]) > 0).mean() >= 0.999
    outside_refined = ((_inside_count(refined, points) > 0) & ~inside).sum()
    outside_paper = ((_inside_count(paper, points) > 0) & ~inside).sum()
    assert outside_refined < 0.5 * outside_paper
    for (vertices, _), centre, rot, half in zip(refined.hulls, refined.centers_m, refined.box_rotations(),
                                                refined.half_extents_m):
        assert (np.abs((vertices - centre) @ rot) <= half + 1e-7).all()  # each piece lies in its box
    assert Approximation.from_dict(json.loads(json.dumps(refined.to_dict()))).method is Method.REFINED


def test_refined_boxes_overlap_coacd_and_leave_the_papers_boxes_cached(l_mesh, cache_dir, tmp_path, monkeypatch):
    import threading

    import warpick.approximation as approximation
    from warpick.refine import refined_boxes

    threads = []
    decompose = approximation._decompose
    monkeypatch.setattr(approximation, "_decompose",
                        lambda *a, **k: (threads.append(threading.current_thread()), decompose(*a, **k))[1])
    refined = approximate(l_mesh, max_boxes=10, method="refined")
    assert threads and threads[0] is not threading.main_thread()  # CoACD ran beside the refined split
    paper = approximate(l_mesh, max_boxes=10)
    assert paper.from_cache and len(threads) == 1  # the refined run left the paper's boxes in the cache
    fresh = approximate(l_mesh, max_boxes=10, cache_dir=tmp_path / "other")
    for name in ("centers_m", "quats_xyzw", "half_extents_m"):
        np.testing.assert_allclose(getattr(paper, name), getattr(fresh, name))
    assert 0 < paper.seconds <= refined.seconds + 1.0
    # The same boxes as the refined split given the paper's boxes themselves, not a callable.
    hulls, (centres, quats, halves), figures = refined_boxes(l_mesh, max_boxes=10, target_excess=None, paper=paper,
                                                             samples=20_000, seed=0)
    np.testing.assert_allclose(np.sort(halves.ravel()), np.sort(refined.half_extents_m.ravel()))
    assert figures[1] == pytest.approx(refined.excess)


def test_refined_boxes_are_no_looser_than_the_papers_on_a_tight_part(l_mesh, cache_dir):
    paper = approximate(l_mesh, max_boxes=10)
    refined = approximate(l_mesh, max_boxes=10, method="refined")
    assert refined.box_count <= paper.box_count + 1 and refined.excess <= paper.excess + 0.01


def test_a_target_excess_stops_early_or_warns(cache_dir):
    from warpick.errors import ApproximationWarning

    mesh = load_mesh(ROOT / "data" / "parts" / "hex_prism.obj")
    full = approximate(mesh, max_boxes=10, method="refined")
    early = approximate(mesh, max_boxes=10, method="refined", target_excess=0.15)
    assert early.box_count < full.box_count and early.excess <= 0.15
    with pytest.warns(ApproximationWarning, match="target excess 0.01 not reached with at most 3 boxes: the best"):
        approximate(mesh, max_boxes=3, method="refined", target_excess=0.01)
    with pytest.raises(WarpickError, match="target_excess applies to the refined method"):
        approximate(mesh, target_excess=0.1)
    with pytest.raises(WarpickError, match="target_excess must be a share in \\[0, 1\\)"):
        approximate(mesh, method="refined", target_excess=1.5)


def test_phantom_points_are_the_proxy_outside_the_part(box_mesh, cache_dir):
    from warpick.approximation import phantom_points
    from warpick.mesh import mesh_contains

    exact = approximate(box_mesh)
    assert len(phantom_points(box_mesh, exact, count=2000)) <= 20  # a box is its own proxy
    prism = load_mesh(ROOT / "data" / "parts" / "hex_prism.obj")
    approx = approximate(prism)
    points = phantom_points(prism, approx, count=4000)
    assert approx.contains(points).all() and not mesh_contains(prism, points).any()
    assert len(points) / 4000 == pytest.approx(approx.excess, abs=0.03)


def test_the_refined_curve_falls_with_boxes_and_matches_the_method(cache_dir):
    from warpick.refine import refined_curve

    mesh = load_mesh(ROOT / "data" / "parts" / "hex_prism.obj")
    curve = refined_curve(mesh, max_boxes=6, samples=5000)
    counts = [n for n, _, _ in curve]
    assert counts == list(range(1, 7)) and all(c >= 0.999 for _, c, _ in curve)
    excess = [e for _, _, e in curve]
    assert excess[-1] < 0.7 * excess[0] and excess[0] == pytest.approx(approximate(mesh).excess, abs=0.02)


def test_a_ring_is_cut_into_sectors_around_its_hole(l_mesh, cache_dir):
    """A ring's axis is found (an L's is not), and its refined boxes are sectors whose union
    leaves little phantom volume: brute force against the exact ring, and the union volume of
    boxes against an analytic case."""
    from warpick.approximation import _inside_count
    from warpick.mesh import mesh_contains
    from warpick.refine import hole_axes, union_volume

    ring = trimesh.creation.annulus(r_min=0.010, r_max=0.020, height=0.008, sections=64)
    (point, axis), = hole_axes(ring)
    np.testing.assert_allclose(point, 0.0, atol=1e-6)
    assert abs(abs(axis[2]) - 1.0) < 1e-6
    assert hole_axes(l_mesh) == []
    refined = approximate(ring, max_boxes=8, method="refined")
    assert refined.box_count <= 8
    rng = np.random.default_rng(3)
    points = rng.uniform(ring.bounds[0] - 0.001, ring.bounds[1] + 0.001, size=(40_000, 3))
    inside = mesh_contains(ring, points)
    in_boxes = _inside_count(refined, points) > 0
    assert in_boxes[inside].mean() >= 0.999
    # Eight sectors of this ring, one box each, leave 0.09 of their union outside it (computed on
    # a fine grid in the plane).
    assert (in_boxes & ~inside).sum() / in_boxes.sum() < 0.13
    cube = (np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]), np.full(3, 0.5))
    shifted = (np.array([0.5, 0.0, 0.0]), np.array([0.0, 0.0, 0.0, 1.0]), np.full(3, 0.5))
    assert union_volume([cube, shifted]) == pytest.approx(1.5, rel=0.01)


def test_a_flanged_tube_is_cut_in_layers_then_sectors():
    """A tube with a flange: the cut across the axis at the flange, then sectors in each layer,
    cover the whole part (brute force) and beat the plane cuts alone at the same budget."""
    from warpick.approximation import _inside_count
    from warpick.mesh import mesh_contains
    from warpick.refine import refined_boxes, refined_curve

    tube = trimesh.creation.annulus(r_min=0.006, r_max=0.010, height=0.020, sections=24)
    flange = trimesh.creation.annulus(r_min=0.006, r_max=0.018, height=0.004, sections=24)
    flange.apply_translation([0.0, 0.0, -0.008])
    bushing = trimesh.boolean.union([tube, flange], engine="manifold")
    lo, hi = bushing.bounds
    one_box = _box_approx((lo + hi) / 2, (hi - lo) / 2)  # the paper's start: here the part's bounding box (no CoACD)
    _, (centres, quats, halves), _ = refined_boxes(bushing, max_boxes=10, target_excess=None, paper=one_box,
                                                   samples=20_000, seed=0)
    refined = _box_approx(centres, halves, quats, method=Method.REFINED)
    rng = np.random.default_rng(5)
    points = rng.uniform(bushing.bounds[0] - 0.001, bushing.bounds[1] + 0.001, size=(60_000, 3))
    inside = mesh_contains(bushing, points)
    in_boxes = _inside_count(refined, points) > 0
    assert in_boxes[inside].mean() >= 0.999, "the layers and their sectors make up the part"
    excess = (in_boxes & ~inside).sum() / in_boxes.sum()
    planes_only = [e for n, _, e in refined_curve(bushing, max_boxes=10) if n == refined.box_count][0]
    assert excess < 0.75 * planes_only


def test_the_curve_picture_gives_every_curve_its_own_colour_and_dashes_the_named_ones(tmp_path, monkeypatch):
    """bench_boxes draws 13 parts' curves: none may share a colour (tab10 has ten), held-out ones dashed."""
    import warpick.viz as viz

    drawn = {}
    monkeypatch.setattr(viz, "_save", lambda fig, path: drawn.setdefault("fig", fig))
    curves = {f"part{k}": ([1, 2, 3], [0.5, 0.4 - 0.01 * k, 0.3]) for k in range(13)}
    viz.save_curve_picture(tmp_path / "curve.png", curves, xlabel="boxes", ylabel="excess",
                           dashed=["part11", "part12"])
    lines = {line.get_label(): line for line in drawn["fig"].axes[0].get_lines() if line.get_label() in curves}
    assert set(lines) == set(curves)
    assert len({tuple(line.get_color()) for line in lines.values()}) == 13
    assert {name for name, line in lines.items() if line.get_linestyle() == "--"} == {"part11", "part12"}
