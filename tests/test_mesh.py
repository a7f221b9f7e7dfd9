"""Mesh loading: formats, units, validation messages, repair, the Warp inside test, bundled parts."""

from __future__ import annotations

import json
import subprocess
import sys
import warnings

import numpy as np
import pytest
import trimesh

import warpick
from warpick import MeshError, MeshRepairWarning, load_mesh, validate_mesh
from warpick.mesh import load_catalog, mesh_contains, mesh_sha256

from conftest import ROOT


@pytest.mark.parametrize("ext", ["obj", "stl", "ply", "glb", "off"])
def test_every_format_loads_to_the_same_solid(tmp_path, box_mesh, ext):
    path = tmp_path / f"part.{ext}"
    box_mesh.export(path)
    mesh = load_mesh(path)
    assert mesh.is_watertight
    np.testing.assert_allclose(mesh.volume, box_mesh.volume, rtol=1e-5)
    np.testing.assert_allclose(mesh.bounds, box_mesh.bounds, atol=1e-6)


def test_units_and_scale(tmp_path, box_mesh):
    path = tmp_path / "mm.stl"
    box_mesh.copy().apply_scale(1000.0).export(path)  # the same box in millimetres
    with pytest.raises(MeshError, match=r"mm\.stl: largest extent .* outside 1 mm \.\.\. 1 m .*units='mm'"):
        load_mesh(path)
    for mesh in (load_mesh(path, units="mm"), load_mesh(path, scale=1e-3)):
        np.testing.assert_allclose(mesh.volume, box_mesh.volume, rtol=1e-5)
    with pytest.raises(MeshError, match="unknown units 'furlong'"):
        load_mesh(path, units="furlong")
    with pytest.raises(MeshError, match="scale must be a positive number"):
        load_mesh(path, scale=-1.0)


def test_tiny_mesh_needs_explicit_scale(tmp_path, box_mesh):
    path = tmp_path / "tiny.obj"
    box_mesh.copy().apply_scale(1e-3).export(path)  # 30 micrometres
    with pytest.raises(MeshError, match="tiny.obj: largest extent 3.*e-05 is outside"):
        load_mesh(path)


def test_missing_file(tmp_path):
    with pytest.raises(MeshError, match=r"nope\.obj: file not found"):
        load_mesh(tmp_path / "nope.obj")
    with pytest.raises(MeshError, match="not a file"):
        load_mesh(tmp_path)


def test_bytes_that_are_not_a_mesh(tmp_path):
    stl = tmp_path / "noise.stl"
    stl.write_bytes(np.random.default_rng(0).bytes(300))
    # With charset_normalizer installed (Ray brings it) trimesh reads the bytes as an empty ASCII STL.
    with pytest.raises(MeshError, match=r"noise\.stl: (not a mesh trimesh can read|empty mesh \(no triangles)"):
        load_mesh(stl)
    txt = tmp_path / "notes.txt"
    txt.write_text("hello")
    with pytest.raises(MeshError, match=r"notes\.txt: not a mesh trimesh can read"):
        load_mesh(txt)


def test_empty_mesh(tmp_path):
    path = tmp_path / "empty.obj"
    path.write_text("# nothing here\n")
    with pytest.raises(MeshError, match=r"empty\.obj: empty mesh \(no triangles in the file"):
        load_mesh(path)
    with pytest.raises(MeshError, match="empty mesh"):
        validate_mesh(np.zeros((0, 3)), np.zeros((0, 3), dtype=int))


def test_nan_vertices(tmp_path, box_mesh):
    path = tmp_path / "nan.obj"
    lines = box_mesh.export(file_type="obj").splitlines()
    first_v = next(i for i, line in enumerate(lines) if line.startswith("v "))
    lines[first_v] = "v nan 0.0 inf"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(MeshError, match=r"nan\.obj: 1 of 8 vertices are NaN or infinite"):
        load_mesh(path)


def test_degenerate_faces():
    vertices = np.array([[0, 0, 0], [0.01, 0, 0], [0.02, 0, 0], [0.03, 0, 0]], dtype=float)
    faces = np.array([[0, 1, 2], [1, 2, 3], [0, 0, 3]])
    with pytest.raises(MeshError, match="flat.obj: all 3 faces are degenerate"):
        validate_mesh(vertices, faces, source="flat.obj")


def test_some_degenerate_faces_are_dropped(box_mesh):
    faces = np.vstack([box_mesh.faces, [[0, 0, 1], [2, 3, 3]]])
    with pytest.warns(MeshRepairWarning, match="dropped 2 degenerate"):
        mesh = validate_mesh(box_mesh.vertices, faces)
    assert len(mesh.faces) == 12 and mesh.is_watertight


def test_bad_face_indices(box_mesh):
    with pytest.raises(MeshError, match="faces index vertices that do not exist"):
        validate_mesh(box_mesh.vertices, box_mesh.faces + 100)


def test_open_mesh_is_repaired_or_refused(box_mesh):
    with pytest.warns(MeshRepairWarning, match="holed: repaired: closed 3 open edges"):
        mesh = validate_mesh(box_mesh.vertices, box_mesh.faces[1:], source="holed")
    np.testing.assert_allclose(mesh.volume, box_mesh.volume, rtol=1e-9)

    tube = trimesh.creation.cylinder(0.01, 0.03, sections=24)
    sides = np.abs(tube.face_normals[:, 2]) < 0.5
    with pytest.raises(MeshError, match=r"tube: not watertight \(48 open edges\) and trimesh could not close it"):
        validate_mesh(tube.vertices, tube.faces[sides], source="tube")


def test_inverted_mesh_is_turned_outwards(box_mesh):
    with pytest.warns(MeshRepairWarning, match="fixed face winding"):
        mesh = validate_mesh(box_mesh.vertices, box_mesh.faces[:, ::-1])
    assert mesh.volume > 0


def test_clean_mesh_loads_without_warnings(tmp_path, box_mesh):
    path = tmp_path / "clean.obj"
    box_mesh.export(path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load_mesh(path)


def test_mesh_contains_matches_trimesh():
    """The Warp winding-number kernel against trimesh's ray-parity reference (rtree)."""
    mesh = load_mesh(ROOT / "data" / "parts" / "hex_nut.obj")
    points = np.random.default_rng(1).uniform(mesh.bounds[0] * 1.1, mesh.bounds[1] * 1.1, size=(4000, 3))
    ours = mesh_contains(mesh, points)
    reference = mesh.contains(points)
    assert ours.any() and not ours.all()
    assert np.mean(ours == reference) >= 0.999  # points within float32 of a face may differ


def test_sha256_is_content_not_file(tmp_path, box_mesh):
    a = tmp_path / "a.obj"
    box_mesh.export(a)
    b = tmp_path / "elsewhere" / "renamed.obj"
    b.parent.mkdir()
    b.write_bytes(a.read_bytes() + b"# a comment changes the bytes, not the mesh\n")
    assert mesh_sha256(load_mesh(a)) == mesh_sha256(load_mesh(b))
    assert mesh_sha256(load_mesh(a)) != mesh_sha256(trimesh.creation.icosphere(1, 0.01))


def test_bundled_parts():
    parts = warpick.bundled_parts()
    names = {p.name for p in parts}
    assert len(parts) >= 8
    assert {"hex_prism", "elliptic_cylinder", "l_bracket", "hex_nut", "pipe_tee", "pipe_elbow"} <= names
    for part in parts:
        extent_m = part.mesh.extents.max()
        assert 0.02 <= extent_m <= 0.06, part.name
        assert part.mesh.is_watertight and part.mesh.volume > 0
        assert part.density_kg_m3 > 0 and part.material
        np.testing.assert_allclose(part.mesh.center_mass, 0.0, atol=1e-6)


@pytest.mark.parametrize("which", ["bundled", "heldout"])
def test_parts_regenerate_from_the_script(tmp_path, which):
    subprocess.run(
        [sys.executable, str(ROOT / "data" / "parts" / "make_parts.py"), "--set", which, "--out", str(tmp_path)],
        check=True,
        capture_output=True,
    )
    catalog = warpick.bundled_catalog() if which == "bundled" else ROOT / "data" / "heldout" / "parts.json"
    committed = {p.name: p for p in load_catalog(catalog)}
    fresh = load_catalog(tmp_path / "parts.json")
    assert [p.name for p in fresh] == list(committed)
    for part in fresh:
        ref = committed[part.name]
        assert len(part.mesh.faces) == len(ref.mesh.faces)
        np.testing.assert_allclose(part.mesh.bounds, ref.mesh.bounds, atol=1e-8)
        np.testing.assert_allclose(part.mesh.volume, ref.mesh.volume, rtol=1e-7)
        assert part.density_kg_m3 == ref.density_kg_m3


def test_user_catalog(tmp_path, box_mesh):
    box_mesh.copy().apply_scale(1000.0).export(tmp_path / "block.stl")
    doc = {"format": "warpick.parts", "version": 1, "units": "mm",
           "parts": [{"name": "block", "file": "block.stl", "density_kg_m3": 2700}]}
    (tmp_path / "mine.json").write_text(json.dumps(doc))
    (part,) = load_catalog(tmp_path / "mine.json")
    assert part.name == "block"
    np.testing.assert_allclose(part.mass_kg, box_mesh.volume * 2700, rtol=1e-5)
    (tmp_path / "bad.json").write_text('{"format": "other"}')
    with pytest.raises(MeshError, match=r"bad\.json: not a warpick parts catalogue"):
        load_catalog(tmp_path / "bad.json")
    with pytest.raises(MeshError, match="density must be a positive number"):
        warpick.load_part(tmp_path / "block.stl", units="mm", density_kg_m3=0)


def test_a_mesh_file_takes_its_entry_in_the_catalogue_beside_it(tmp_path, box_mesh):
    """load_part (what `warpick simulate --parts FILE ...` calls) gives a catalogued file its entry's
    name, density, material and units, as load_catalog does; what is given wins; an unlisted file
    or one without a catalogue is steel, named by its stem."""
    for bundled in warpick.bundled_parts():
        part = warpick.load_part(bundled.source)
        assert (part.name, part.density_kg_m3, part.material) == (bundled.name, bundled.density_kg_m3, bundled.material)
        np.testing.assert_allclose(part.mesh.vertices, bundled.mesh.vertices)
    box_mesh.copy().apply_scale(1000.0).export(tmp_path / "block.stl")
    box_mesh.export(tmp_path / "other.stl")
    doc = {"format": "warpick.parts", "version": 1, "units": "mm",
           "parts": [{"name": "blk", "file": "block.stl", "density_kg_m3": 2700, "material": "aluminium"}]}
    (tmp_path / "parts.json").write_text(json.dumps(doc))
    part = warpick.load_part(tmp_path / "block.stl")
    assert (part.name, part.material) == ("blk", "aluminium")
    np.testing.assert_allclose(part.mass_kg, box_mesh.volume * 2700, rtol=1e-5)  # millimetres, as the catalogue says
    mine = warpick.load_part(tmp_path / "block.stl", name="mine", density_kg_m3=1000.0, units="mm")
    assert (mine.name, mine.density_kg_m3, mine.material) == ("mine", 1000.0, "aluminium")
    unlisted = warpick.load_part(tmp_path / "other.stl")
    assert (unlisted.name, unlisted.density_kg_m3, unlisted.material) == ("other", 7850.0, "")
    (tmp_path / "parts.json").write_text('{"format": "warpick.parts", "parts": [{"file": "block.stl"}]}')
    with pytest.raises(MeshError, match=r"parts\.json: not a warpick parts catalogue"):
        warpick.load_part(tmp_path / "block.stl")


def test_random_parts_are_closed_seeded_and_sized_as_stated(tmp_path):
    """make_parts.py --set random: closed solids of the stated extent range, the same parts for the
    same seed, other parts for another."""
    def generate(seed, out):
        subprocess.run([sys.executable, str(ROOT / "data" / "parts" / "make_parts.py"), "--set", "random", "--count",
                        "6", "--seed", str(seed), "--out", str(out)], check=True, capture_output=True)
        return load_catalog(out / "parts.json")

    first, again, other = generate(3, tmp_path / "a"), generate(3, tmp_path / "b"), generate(4, tmp_path / "c")
    assert [p.name for p in first] == [f"random_3_{k:03d}" for k in range(6)]
    for part, twin in zip(first, again):
        assert part.mesh.is_watertight and part.mesh.volume > 0
        assert 0.015 <= part.mesh.extents.max() <= 0.050
        np.testing.assert_allclose(part.mesh.center_mass, 0.0, atol=1e-6)
        np.testing.assert_allclose(part.mesh.vertices, twin.mesh.vertices)
        assert part.density_kg_m3 == twin.density_kg_m3
    assert not any(np.isclose(p.mesh.volume, q.mesh.volume) for p, q in zip(first, other))
    bad = subprocess.run([sys.executable, str(ROOT / "data" / "parts" / "make_parts.py"), "--set", "random",
                          "--count", "0", "--out", str(tmp_path / "d")], capture_output=True, text=True)
    assert bad.returncode != 0 and "--count must be >= 1" in bad.stderr


def test_a_part_takes_a_numpy_density_as_a_float_and_refuses_a_bad_one():
    import trimesh

    from warpick.mesh import Part

    part = Part("block", trimesh.creation.box((0.01, 0.02, 0.03)), np.float64(2700.0) / np.float64(2.0))
    assert type(part.density_kg_m3) is float and part.density_kg_m3 == 1350.0
    for bad in (0.0, -1.0, float("nan"), "steel", True):
        with pytest.raises(MeshError, match="density must be a positive number"):
            Part("block", trimesh.creation.box((0.01, 0.02, 0.03)), bad)
