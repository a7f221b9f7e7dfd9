"""Part meshes: loading any format trimesh reads, validation and repair, parts and catalogues.

Every mesh warpick returns is a closed, consistently wound ``trimesh.Trimesh`` in metres. Bad
input raises :class:`~warpick.errors.MeshError` with one line naming the file and the problem;
changes made on load (degenerate faces dropped, holes closed, normals flipped) are reported as a
:class:`~warpick.errors.MeshRepairWarning`.
"""

from __future__ import annotations

import hashlib
import json
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from .errors import MeshError, MeshRepairWarning

UNITS_M = {"m": 1.0, "cm": 1e-2, "mm": 1e-3, "in": 0.0254}
"""Metres per file unit for the ``units=`` names :func:`load_mesh` accepts."""

MIN_EXTENT_M = 1e-3
MAX_EXTENT_M = 1.0
"""Largest-extent range accepted without an explicit ``units=`` or ``scale=`` [m]."""

DEFAULT_DENSITY_KG_M3 = 7850.0
"""Density of a part whose density is not given: steel [kg/m^3]."""


def bundled_catalog() -> Path:
    """Path of the bundled parts catalogue (``data/parts/parts.json``, installed as ``warpick.parts_data``)."""
    from importlib.resources import files

    return Path(str(files("warpick.parts_data") / "parts.json"))


def load_mesh(path: str | Path, *, units: str | None = None, scale: float | None = None) -> trimesh.Trimesh:
    """Load a part mesh from any format trimesh reads (OBJ, STL, PLY, GLB, OFF, ...).

    Args:
        path: the mesh file; several bodies in one file are merged into one mesh.
        units: the file's length unit, one of ``m`` (the default), ``cm``, ``mm``, ``in``.
        scale: metres per file unit (e.g. ``0.001`` for millimetres); overrides ``units``.

    When neither ``units`` nor ``scale`` is given the mesh is taken to be in metres and its
    largest extent must lie in 1 mm ... 1 m, which catches files in millimetres.

    Returns:
        A closed, consistently wound mesh in metres (see :func:`validate_mesh`).
    """
    path = Path(path)
    if not path.exists():
        raise MeshError(f"{path}: file not found")
    if not path.is_file():
        raise MeshError(f"{path}: not a file")
    factor = _scale_factor(path, units, scale)
    try:
        loaded = trimesh.load(path, force="mesh", process=False)
    except Exception as exc:  # trimesh raises many types for unreadable bytes
        detail = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise MeshError(f"{path}: not a mesh trimesh can read ({detail})") from None
    if not isinstance(loaded, trimesh.Trimesh):
        raise MeshError(f"{path}: not a mesh trimesh can read (got {type(loaded).__name__})")
    if len(loaded.faces) == 0:
        raise MeshError(f"{path}: empty mesh (no triangles in the file; is it a mesh file?)")
    vertices = np.asarray(loaded.vertices, dtype=np.float64) * factor
    return validate_mesh(
        vertices, np.asarray(loaded.faces), source=str(path), check_extent=units is None and scale is None
    )


def _scale_factor(path: Path, units: str | None, scale: float | None) -> float:
    if scale is not None:
        if not np.isfinite(scale) or scale <= 0:
            raise MeshError(f"{path}: scale must be a positive number of metres per file unit, got {scale}")
        return float(scale)
    if units is None:
        return 1.0
    if units not in UNITS_M:
        raise MeshError(f"{path}: unknown units {units!r}; use one of {', '.join(UNITS_M)} or give scale=")
    return UNITS_M[units]


def validate_mesh(
    vertices: np.ndarray, faces: np.ndarray, *, source: str = "<mesh>", check_extent: bool = True
) -> trimesh.Trimesh:
    """Check and repair a triangle mesh given as arrays in metres; return a closed trimesh.

    Args:
        vertices: vertex positions [m], shape [vertex_count, 3].
        faces: vertex indices, shape [face_count, 3].
        source: the name used in messages (usually the file path).
        check_extent: refuse a largest extent outside 1 mm ... 1 m.

    Refused (:class:`MeshError`): no faces, NaN or infinite vertices, faces indexing missing
    vertices, every face degenerate, an extent out of range, a mesh that is not closed and that
    trimesh cannot close. Repaired with a :class:`MeshRepairWarning`: zero-area faces (dropped),
    duplicate vertices, small holes, inconsistent or inverted winding.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3:
        raise MeshError(f"{source}: not a triangle mesh (vertices {vertices.shape}, faces {faces.shape})")
    if len(faces) == 0 or len(vertices) == 0:
        raise MeshError(f"{source}: empty mesh (no faces)")
    bad = ~np.isfinite(vertices).all(axis=1)
    if bad.any():
        raise MeshError(f"{source}: {int(bad.sum())} of {len(vertices)} vertices are NaN or infinite")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise MeshError(f"{source}: faces index vertices that do not exist")
    faces = faces.astype(np.int64)

    used = vertices[np.unique(faces)]
    extent_m = float((used.max(axis=0) - used.min(axis=0)).max())
    tri = vertices[faces]
    area2 = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    degenerate = area2 <= 1e-12 * max(extent_m, 1e-300) ** 2
    if degenerate.all():
        raise MeshError(f"{source}: all {len(faces)} faces are degenerate (zero area)")
    if check_extent and not (MIN_EXTENT_M <= extent_m <= MAX_EXTENT_M):
        raise MeshError(
            f"{source}: largest extent {extent_m:.4g} is outside 1 mm ... 1 m when read as metres; "
            f"give the file's units (units='mm', CLI --units mm) or scale="
        )
    changes = []
    if degenerate.any():
        faces = faces[~degenerate]
        changes.append(f"dropped {int(degenerate.sum())} degenerate (zero-area) faces")

    mesh = trimesh.Trimesh(vertices, faces, process=True)  # merges duplicate vertices
    mesh.remove_unreferenced_vertices()
    if not mesh.is_watertight:
        open_edges = _open_edge_count(mesh)
        trimesh.repair.fill_holes(mesh)
        if not mesh.is_watertight:
            raise MeshError(
                f"{source}: not watertight ({open_edges} open edges) and trimesh could not close it; "
                "repair it in a mesh or CAD tool"
            )
        changes.append(f"closed {open_edges} open edges")
    if not mesh.is_winding_consistent or mesh.volume < 0:
        trimesh.repair.fix_normals(mesh)
        changes.append("fixed face winding")
    if not mesh.is_volume or mesh.volume <= 0:
        raise MeshError(f"{source}: does not enclose a volume (self-intersecting or inside-out)")
    if changes:
        warnings.warn(f"{source}: repaired: {'; '.join(changes)}", MeshRepairWarning, stacklevel=2)
    return mesh


def _open_edge_count(mesh: trimesh.Trimesh) -> int:
    edges = np.sort(mesh.edges, axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    return int((counts == 1).sum())


def mesh_sha256(mesh: trimesh.Trimesh) -> str:
    """Content hash of a mesh's vertices [m] and faces (not of its file bytes)."""
    h = hashlib.sha256(b"warpick-mesh-v1")
    h.update(np.ascontiguousarray(mesh.vertices, dtype="<f8").tobytes())
    h.update(np.ascontiguousarray(mesh.faces, dtype="<i8").tobytes())
    return h.hexdigest()


def mesh_contains(mesh: trimesh.Trimesh, points_m: np.ndarray, *, device=None) -> np.ndarray:
    """Which points lie inside a closed mesh (generalised winding number, a Warp kernel).

    Args:
        mesh: a closed mesh [m].
        points_m: query points [m], shape [point_count, 3].
        device: Warp device; ``None`` is Warp's default.

    Returns:
        bool array, shape [point_count].
    """
    points_m = np.asarray(points_m, dtype=np.float32).reshape(-1, 3)
    if len(points_m) == 0:
        return np.zeros(0, dtype=bool)
    from . import _warp

    wp = _warp.init()
    from .kernels.inside import points_inside_mesh

    with wp.ScopedDevice(device):
        wmesh = wp.Mesh(
            points=wp.array(np.asarray(mesh.vertices, dtype=np.float32), dtype=wp.vec3),
            indices=wp.array(np.asarray(mesh.faces, dtype=np.int32).ravel(), dtype=wp.int32),
        )
        points = wp.array(points_m, dtype=wp.vec3)
        inside = wp.zeros(len(points_m), dtype=wp.int32)
        max_dist = float(np.linalg.norm(mesh.extents)) * 10.0 + 1.0
        wp.launch(points_inside_mesh, dim=len(points_m), inputs=[wmesh.id, points, max_dist], outputs=[inside])
        return inside.numpy().astype(bool)


@dataclass(frozen=True, eq=False)
class Part:
    """One part type: its exact mesh [m] (rendered, and the source of mass) and material."""

    name: str
    mesh: trimesh.Trimesh
    density_kg_m3: float = DEFAULT_DENSITY_KG_M3
    material: str = ""
    source: Path | None = None

    def __post_init__(self) -> None:
        density = self.density_kg_m3
        if isinstance(density, bool) or not isinstance(density, (int, float, np.number)) or not (
                np.isfinite(density) and density > 0):
            raise MeshError(f"part {self.name!r}: density must be a positive number of kg/m^3, got {density!r}")
        object.__setattr__(self, "density_kg_m3", float(density))  # a numpy scalar would reach Warp's kernels

    @property
    def mass_kg(self) -> float:
        return float(self.mesh.volume * self.density_kg_m3)

    @property
    def sha256(self) -> str:
        return mesh_sha256(self.mesh)


CATALOG_NAME = "parts.json"
"""A mesh file listed in a catalogue of this name in its own folder takes that entry's name,
density, material and units (:func:`load_part`), as ``data/parts`` and ``make_parts.py``'s output."""


def load_part(
    path: str | Path,
    *,
    name: str | None = None,
    density_kg_m3: float | None = None,
    material: str | None = None,
    units: str | None = None,
    scale: float | None = None,
) -> Part:
    """Load a part from a mesh file. What is not given comes from the file's entry in the catalogue
    beside it (:data:`CATALOG_NAME`, :func:`load_catalog`'s format; a file it does not list, or no
    catalogue: ``name`` the file's stem, density steel's [kg/m^3], no material, units metres)."""
    path = Path(path)
    entry = _catalog_entry(path) if density_kg_m3 is None or material is None or name is None else None
    if entry is not None:
        name = entry["name"] if name is None else name
        density_kg_m3 = entry["density_kg_m3"] if density_kg_m3 is None else density_kg_m3
        material = entry["material"] if material is None else material
        units = entry["units"] if units is None and scale is None else units
    density_kg_m3 = DEFAULT_DENSITY_KG_M3 if density_kg_m3 is None else density_kg_m3
    if not np.isfinite(density_kg_m3) or density_kg_m3 <= 0:
        raise MeshError(f"{path}: density must be a positive number of kg/m^3, got {density_kg_m3}")
    mesh = load_mesh(path, units=units, scale=scale)
    return Part(name or path.stem, mesh, float(density_kg_m3), material or "", path)


def _catalog_entry(path: Path) -> dict | None:
    """The entry of ``path`` in the catalogue beside it (name, density_kg_m3, material, units), or None."""
    catalog = path.parent / CATALOG_NAME
    if not catalog.is_file():
        return None
    doc, entries = _read_catalog(catalog)
    for name, file, density, material in entries:
        if (catalog.parent / file).resolve() == path.resolve():
            return {"name": name, "density_kg_m3": density, "material": material, "units": doc.get("units", "m")}
    return None


def _read_catalog(path: Path) -> tuple[dict, list[tuple[str, str, float, str]]]:
    """A catalogue's document and its (name, file, density, material) entries; a clear error if it is not one."""
    try:
        doc = json.loads(path.read_text())
        if doc.get("format") != "warpick.parts":
            raise ValueError(f"format is {doc.get('format')!r}, expected 'warpick.parts'")
        return doc, [(e["name"], e["file"], float(e["density_kg_m3"]), e.get("material", "")) for e in doc["parts"]]
    except FileNotFoundError:
        raise MeshError(f"{path}: file not found") from None
    except (ValueError, KeyError, TypeError, AttributeError) as exc:
        raise MeshError(f"{path}: not a warpick parts catalogue ({exc})") from None


def load_catalog(path: str | Path) -> list[Part]:
    """Load every part of a catalogue JSON (the format of ``data/parts/parts.json``).

    The document is ``{"format": "warpick.parts", "version": 1, "units": "m", "parts": [...]}``
    where each part is ``{"name", "file" (relative to the catalogue), "density_kg_m3",
    "material"?, "description"?}``; ``units`` (m, cm, mm, in) applies to every file.
    """
    path = Path(path)
    doc, entries = _read_catalog(path)
    units = doc.get("units", "m")
    return [
        load_part(path.parent / file, name=name, density_kg_m3=density, material=material, units=units)
        for name, file, density, material in entries
    ]


def bundled_parts() -> list[Part]:
    """The parts shipped in ``data/parts`` (regenerate them with ``data/parts/make_parts.py``)."""
    return load_catalog(bundled_catalog())
