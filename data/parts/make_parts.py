"""Generate warpick's bundled industrial parts (watertight meshes in metres).

Run:  python data/parts/make_parts.py [--out DIR]
      python data/parts/make_parts.py --set heldout [--out DIR]
      python data/parts/make_parts.py --set random [--count N] [--seed S] [--out DIR]

Writes one OBJ per part and ``parts.json`` (name, file, material, density, description) into DIR
(default: the folder of this script, ``data/heldout`` for the held-out set, ``data/random`` for
random parts). The held-out parts are never used to choose a default or tune a setting: every
goal is reported on them beside the bundled parts, as a check on parts the project has not seen.
The random set (:func:`random_part`) is a seeded family of prismatic parts for training a planner on
more shapes than the nine bundled ones; the same seed and count give the same parts. Every size below is in millimetres and converted to metres
on export; each mesh is translated so that its centre of mass is the origin. Change a size here
and rerun to get a variant; nothing in warpick treats these parts specially.

Needs ``manifold3d`` (``pip install warpick[parts]``): its booleans always return closed,
manifold meshes, which is what the simulator and the approximation need.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import manifold3d as mf
import numpy as np
import trimesh

SEGMENTS = 48  # facets on a full circle: smooth enough for grasping, a few thousand faces a part
MM = 1e-3

# Densities [kg/m^3] of the materials used below.
DENSITY_KG_M3 = {"steel": 7850.0, "aluminium": 2700.0, "brass": 8500.0, "pvc": 1380.0, "nylon": 1150.0}


def _polygon(radius: float, sides: int, *, phase_rad: float = 0.0) -> list[list[float]]:
    angles = phase_rad + 2.0 * math.pi * np.arange(sides) / sides
    return [[radius * math.cos(a), radius * math.sin(a)] for a in angles]


def _prism(outline_mm, height_mm: float) -> mf.Manifold:
    """Extrude a 2D outline (list of [x, y] mm, counter-clockwise) along +Z by ``height_mm``."""
    return mf.Manifold.extrude(mf.CrossSection([outline_mm]), height_mm)


def _tube_z(outer_r_mm: float, length_mm: float) -> mf.Manifold:
    """Solid cylinder along +Z from z=0 to z=length_mm."""
    return mf.Manifold.cylinder(length_mm, outer_r_mm, outer_r_mm, SEGMENTS)


def hex_prism() -> mf.Manifold:
    # The paper's hexagonal prism: 24 mm across corners, 40 mm long.
    return _prism(_polygon(12.0, 6), 40.0)


def elliptic_cylinder() -> mf.Manifold:
    # The paper's elliptic cylinder: semi-axes 15 x 9 mm, 40 mm long.
    t = 2.0 * math.pi * np.arange(SEGMENTS) / SEGMENTS
    return _prism([[15.0 * math.cos(a), 9.0 * math.sin(a)] for a in t], 40.0)


def l_bracket() -> mf.Manifold:
    # Legs 40 and 30 mm, 4 mm thick, 25 mm wide.
    outline = [[0, 0], [40, 0], [40, 4], [4, 4], [4, 30], [0, 30]]
    return _prism(outline, 25.0)


def t_bracket() -> mf.Manifold:
    # 50 x 5 mm flange with a 5 mm web standing 30 mm, extruded 20 mm.
    outline = [[-25, 0], [25, 0], [25, 5], [2.5, 5], [2.5, 30], [-2.5, 30], [-2.5, 5], [-25, 5]]
    return _prism(outline, 20.0)


def hex_nut() -> mf.Manifold:
    # M16 nut: 24 mm across flats, 13 mm thick, 16 mm bore.
    across_corners = 24.0 / math.cos(math.pi / 6.0)
    body = _prism(_polygon(across_corners / 2.0, 6), 13.0)
    bore = mf.Manifold.cylinder(15.0, 8.0, 8.0, SEGMENTS).translate([0, 0, -1.0])
    return body - bore


def pipe_tee() -> mf.Manifold:
    # Equal tee: 16 mm outer, 11 mm inner diameter, 48 mm run along X, 24 mm branch along +Y.
    ro, ri = 8.0, 5.5
    run_outer = _tube_z(ro, 48.0).translate([0, 0, -24.0]).rotate([0, 90, 0])
    branch_outer = _tube_z(ro, 24.0).rotate([-90, 0, 0])
    run_inner = _tube_z(ri, 50.0).translate([0, 0, -25.0]).rotate([0, 90, 0])
    branch_inner = _tube_z(ri, 25.0).rotate([-90, 0, 0])
    return (run_outer + branch_outer) - (run_inner + branch_inner)


def pipe_elbow() -> mf.Manifold:
    # 90-degree elbow: 16 mm outer, 11 mm inner diameter, 16 mm bend radius, 8 mm straight ends.
    ro, ri, bend, straight = 8.0, 5.5, 16.0, 8.0

    def swept(r: float, extra: float) -> mf.Manifold:
        arc = mf.Manifold.revolve(mf.CrossSection.circle(r, SEGMENTS).translate([bend, 0]), SEGMENTS // 4, 90.0)
        # Straight ends: the arc starts in the y=0 plane at x=bend and ends in the x=0 plane at y=bend.
        end_a = _tube_z(r, straight + extra).rotate([90, 0, 0]).translate([bend, 0, 0])
        end_b = _tube_z(r, straight + extra).rotate([0, -90, 0]).translate([0, bend, 0])
        return arc + end_a + end_b

    return swept(ro, 0.0) - swept(ri, 1.0)


def retaining_ring() -> mf.Manifold:
    # External retaining ring (C-clip): 40 mm outer, 30 mm inner diameter, 2.5 mm thick, 60-degree gap.
    ring = mf.CrossSection.circle(20.0, 2 * SEGMENTS) - mf.CrossSection.circle(15.0, 2 * SEGMENTS)
    gap = mf.CrossSection([[[0, 0], [30, -17.3], [30, 17.3]]])  # wedge of +-30 degrees about +X
    return mf.Manifold.extrude(ring - gap, 2.5)


def flanged_bushing() -> mf.Manifold:
    # Flanged sleeve bearing: 18 mm shaft bore, 24 mm sleeve, 36 mm flange; 26 mm long.
    profile = mf.CrossSection([[[9, 0], [18, 0], [18, 4], [12, 4], [12, 26], [9, 26]]])
    return mf.Manifold.revolve(profile, 2 * SEGMENTS, 360.0)


def spur_gear() -> mf.Manifold:
    # 14 teeth, 36 mm tip diameter, 28 mm root diameter, 10 mm wide, 8 mm bore.
    teeth, tip, root = 14, 18.0, 14.0
    outline = []
    for k in range(teeth):
        a = 2.0 * math.pi * k / teeth
        for da, r in ((-0.30, root), (-0.12, tip), (0.12, tip), (0.30, root)):
            angle = a + da * 2.0 * math.pi / teeth
            outline.append([r * math.cos(angle), r * math.sin(angle)])
    return _prism(outline, 10.0) - mf.Manifold.cylinder(12.0, 4.0, 4.0, SEGMENTS).translate([0, 0, -1.0])


def hex_bolt() -> mf.Manifold:
    # M10 x 40 hex bolt: 16 mm across flats, 6.4 mm head, 10 mm shank.
    head = _prism(_polygon(16.0 / math.cos(math.pi / 6.0) / 2.0, 6), 6.4)
    shank = _tube_z(5.0, 40.0).translate([0, 0, 6.4])
    return head + shank


def u_channel() -> mf.Manifold:
    # U-channel: 30 mm wide, 20 mm high, 3 mm walls, 45 mm long.
    outline = [[-15, 0], [15, 0], [15, 20], [12, 20], [12, 3], [-12, 3], [-12, 20], [-15, 20]]
    return _prism(outline, 45.0)


def flanged_spacer() -> mf.Manifold:
    # Stepped spacer: 30 mm disc, 5 mm thick, on a 14 mm sleeve 22 mm long, 6 mm bore.
    profile = mf.CrossSection([[[3, 0], [15, 0], [15, 5], [7, 5], [7, 27], [3, 27]]])
    return mf.Manifold.revolve(profile, 2 * SEGMENTS, 360.0)


HELDOUT = [
    ("spur_gear", spur_gear, "steel", "spur gear, 14 teeth, 36 mm, 10 mm wide, 8 mm bore"),
    ("hex_bolt", hex_bolt, "steel", "M10 x 40 hex bolt"),
    ("u_channel", u_channel, "aluminium", "U-channel, 30 x 20 mm, 3 mm walls, 45 mm long"),
    ("flanged_spacer", flanged_spacer, "brass", "stepped spacer, 30 mm flange, 27 mm long"),
]
"""Parts the project never tunes on (written to ``data/heldout``)."""

PARTS = [
    # name, builder, material, description
    ("hex_prism", hex_prism, "aluminium", "hexagonal prism, 24 mm across corners x 40 mm (paper)"),
    ("elliptic_cylinder", elliptic_cylinder, "aluminium", "elliptic cylinder, 30 x 18 mm x 40 mm (paper)"),
    ("l_bracket", l_bracket, "steel", "L-bracket, 40 x 30 mm legs, 4 mm thick, 25 mm wide"),
    ("t_bracket", t_bracket, "aluminium", "T-bracket, 50 mm flange, 30 mm web, 20 mm wide"),
    ("hex_nut", hex_nut, "steel", "M16 hex nut, 24 mm across flats, 13 mm thick"),
    ("pipe_tee", pipe_tee, "brass", "equal pipe tee, 16 mm tube, 48 x 32 mm"),
    ("pipe_elbow", pipe_elbow, "pvc", "90-degree pipe elbow, 16 mm tube, 16 mm bend radius"),
    ("retaining_ring", retaining_ring, "steel", "C-clip retaining ring, 40 mm, 2.5 mm thick, 60-degree gap"),
    ("flanged_bushing", flanged_bushing, "nylon", "flanged bushing, 36 mm flange, 26 mm long"),
]


RANDOM_PROFILES = ("rectangle", "polygon", "ellipse", "l", "t")
"""Outlines a random part is extruded from (:func:`random_part`)."""
RANDOM_EXTENT_MM = (15.0, 50.0)
"""A random part's largest extent lies in this range [mm] (the bundled parts': 27-50 mm)."""


def _random_profile(rng: np.random.Generator, kind: str, size_mm: float) -> tuple[list, float]:
    """An outline (counter-clockwise, centred near the origin) about ``size_mm`` across, and the
    radius of the largest circle about the origin inside it (0: no hole fits)."""
    half = size_mm / 2.0
    if kind == "rectangle":
        a, b = half, half * rng.uniform(0.35, 1.0)
        return [[-a, -b], [a, -b], [a, b], [-a, b]], b
    if kind == "polygon":
        sides = int(rng.integers(3, 9))
        return _polygon(half, sides, phase_rad=rng.uniform(0, math.pi)), half * math.cos(math.pi / sides)
    if kind == "ellipse":
        a, b = half, half * rng.uniform(0.4, 1.0)
        t = 2.0 * math.pi * np.arange(SEGMENTS) / SEGMENTS
        return [[a * math.cos(x), b * math.sin(x)] for x in t], b
    wall = float(rng.uniform(3.0, max(3.5, 0.3 * half)))
    if kind == "l":
        leg = half * rng.uniform(0.5, 1.0)
        return [[-half, -leg], [half, -leg], [half, -leg + wall], [-half + wall, -leg + wall], [-half + wall, leg],
                [-half, leg]], 0.0
    stem = half * rng.uniform(0.5, 1.0)  # "t"
    return [[-half, -stem], [half, -stem], [half, -stem + wall], [wall / 2, -stem + wall], [wall / 2, stem],
            [-wall / 2, stem], [-wall / 2, -stem + wall], [-half, -stem + wall]], 0.0


def random_part(rng: np.random.Generator) -> tuple[mf.Manifold, str]:
    """One random part and its description: an outline (:data:`RANDOM_PROFILES`) extruded to a
    height, half of the time stacked with a second, coaxial extrusion of another outline and size (a
    head, a flange, a step), and 40 % of the time bored through along the axis where every layer
    leaves a wall of at least 2 mm. Sizes in mm."""
    layers, words = [], []
    for k in range(2 if rng.random() < 0.5 else 1):
        kind = str(rng.choice(RANDOM_PROFILES))
        size = float(rng.uniform(12.0, 48.0))
        height = float(rng.uniform(3.0, 45.0) if k == 0 else rng.uniform(2.0, 25.0))
        outline, inner = _random_profile(rng, kind, size)
        layers.append((outline, inner, height))
        words.append(f"{kind} {size:.0f} mm x {height:.0f} mm")
    part, z = None, 0.0
    for outline, _, height in layers:
        layer = _prism(outline, height).translate([0, 0, z])
        part = layer if part is None else part + layer
        z += height
    inner = min(i for _, i, _ in layers)
    if inner - 2.0 >= 2.0 and rng.random() < 0.4:
        radius = float(rng.uniform(2.0, inner - 2.0))
        part = part - mf.Manifold.cylinder(z + 2.0, radius, radius, SEGMENTS).translate([0, 0, -1.0])
        words.append(f"{2 * radius:.0f} mm bore")
    return part, ", ".join(words)


def random_parts(count: int, seed: int) -> list[tuple[str, object, str, str]]:
    """``count`` random parts (:func:`random_part`) whose largest extent is within
    :data:`RANDOM_EXTENT_MM`, as (name, builder, material, description) like :data:`PARTS`."""
    rng = np.random.default_rng(seed)
    materials = sorted(DENSITY_KG_M3)
    chosen = []
    while len(chosen) < count:
        part, description = random_part(rng)
        material = str(rng.choice(materials))
        name = f"random_{seed}_{len(chosen):03d}"
        try:
            extent = float(build(lambda: part).extents.max()) / MM
        except RuntimeError:  # not a closed solid after all: draw another
            continue
        if not RANDOM_EXTENT_MM[0] <= extent <= RANDOM_EXTENT_MM[1]:
            continue
        chosen.append((name, (lambda p=part: p), material, description))
    return chosen


def build(builder) -> trimesh.Trimesh:
    """Run one builder and return its mesh in metres with the centre of mass at the origin."""
    m = builder().to_mesh()
    mesh = trimesh.Trimesh(np.asarray(m.vert_properties)[:, :3] * MM, np.asarray(m.tri_verts), process=True)
    if not mesh.is_watertight or mesh.volume <= 0:
        raise RuntimeError(f"{getattr(builder, '__name__', 'part')}: generated mesh is not a closed solid")
    mesh.apply_translation(-mesh.center_mass)
    return mesh


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--set", choices=["bundled", "heldout", "random"], default="bundled",
                        help="which parts (bundled)")
    parser.add_argument("--count", type=int, default=40, help="with --set random: how many parts (40)")
    parser.add_argument("--seed", type=int, default=0, help="with --set random: the generator's seed (0)")
    parser.add_argument("--out", type=Path, help="output folder (default: data/parts, data/heldout or data/random)")
    args = parser.parse_args(argv)
    if args.count < 1:
        parser.error(f"--count must be >= 1, got {args.count}")
    here = Path(__file__).resolve().parent
    sets = {"bundled": (here, PARTS), "heldout": (here.parent / "heldout", HELDOUT)}
    if args.set == "random":
        sets["random"] = (here.parent / "random", random_parts(args.count, args.seed))
    default_out, chosen = sets[args.set]
    out = args.out or default_out
    out.mkdir(parents=True, exist_ok=True)
    catalog = []
    for name, builder, material, description in chosen:
        mesh = build(builder)
        file = f"{name}.obj"
        mesh.export(out / file, file_type="obj", digits=9, include_normals=False, include_texture=False)
        extents_mm = ", ".join(f"{e / MM:.1f}" for e in mesh.extents)
        print(f"{name:18s} {len(mesh.faces):6d} faces  extents [{extents_mm}] mm  {material}")
        catalog.append(
            {"name": name, "file": file, "material": material, "density_kg_m3": DENSITY_KG_M3[material],
             "description": description}
        )
    doc = {"format": "warpick.parts", "version": 1, "units": "m", "parts": catalog}
    (out / "parts.json").write_text(json.dumps(doc, indent=2) + "\n")


if __name__ == "__main__":
    main()
