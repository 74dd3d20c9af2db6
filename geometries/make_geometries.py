"""Rebuild the geometry files used by the cutcell_pic scenes, then check them.

Run from the repository root (or anywhere):

    python geometries/make_geometries.py

All lengths are in metres.  In the 3D vessels the vertical axis is z.
Every STL is written as binary STL and is a single closed, consistently wound
surface with outward normals.  Facet counts below are exact for the
parameters used in this script.

STL files (written by this script with ``trimesh.creation``):

``box.stl``
    Box 0.10 (x, width) x 0.50 (y, height) x 0.02 (z, depth), spanning
    [0, 0.1] x [0, 0.5] x [0, 0.02].  Uniformly fluidized bed.  12 facets.
``cylinder.stl``
    Vertical cylinder, diameter 0.10, height 0.40, axis along z, base centre
    at the origin (z from 0 to 0.40).  128 sections around, side split into
    8 bands, each end disc into 2 rings.  2816 facets.
``hopper.stl``
    Conical-bottom hopper, axis along z through x = y = 0: flat outlet disc
    of diameter 0.04 at z = 0, frustum widening to diameter 0.20 at
    z = 0.15, cylinder of diameter 0.20 from z = 0.15 to z = 0.40, flat top
    disc at z = 0.40.  One closed surface, 128 sections around.  4352 facets.
    The bottom-disc vertices lie exactly in z = 0 and the top-disc vertices
    exactly in z = 0.40.
``tube.stl``
    Immersed tube obstacle: cylinder of diameter 0.03, length 0.12, axis
    along y, centred at (0, 0, 0.15) (y from -0.06 to 0.06, so it crosses
    the 0.10 cylindrical bed and sticks out both sides).  96 sections
    around.  1728 facets.
``torus.stl``
    Torus obstacle, major radius 0.03, minor radius 0.01, axis along z,
    centred at (0, 0, 0.20).  60 x 32 sections.  3840 facets.
``sphere.stl``
    Icosphere (4 subdivisions) of diameter 0.10 centred at the origin.
    5120 facets.

gmsh ``.geo`` files (hand written, OpenCASCADE kernel; this script only
meshes them to check them).  Each sets ``Mesh.MeshSizeMax`` from a
``DefineConstant`` named ``h_max`` (override on the command line with
``gmsh -setnumber h_max 0.005 file.geo -2``, or from Python with
``gmsh.option.setNumber("Mesh.MeshSizeMax", ...)`` after ``gmsh.open``):

``cylinder.geo``
    Same cylinder as cylinder.stl.  Physical Surfaces "inlet" (bottom disc,
    z = 0), "outlet" (top disc, z = 0.40), "wall" (side); Physical Volume
    "fluid".
``pipe.geo``
    Pipe for Hagen-Poiseuille tests: diameter 0.02, length 0.10, centred at
    the origin, axis along (1, 0.3, 0.2) normalised.  "inlet" is the end disc
    at -0.05 * axis, "outlet" the end disc at +0.05 * axis, "wall" the side;
    Physical Volume "fluid".
``hopper.geo``
    Same hopper as hopper.stl.  Physical Surfaces "outlet" (bottom disc,
    z = 0), "top" (top disc, z = 0.40), "wall" (frustum and cylinder sides);
    Physical Volume "fluid".

At the end the script checks every file (the STLs as read back from disk, the
.geo files meshed in 2D with Mesh.MeshSizeMax = 0.005) and prints facets,
volume and analytic volume; it exits with status 1 if any check fails.
"""

import math
import os
import sys

import numpy as np
import trimesh

HERE = os.path.dirname(os.path.abspath(__file__))

MAX_STL_BYTES = 300_000
VOLUME_RTOL = 0.02
GEO_CHECK_SIZE = 0.005


# ----------------------------------------------------------------------------
# Analytic volumes
# ----------------------------------------------------------------------------

def cylinder_volume(d, h):
    return math.pi * (d / 2) ** 2 * h


def frustum_volume(d1, d2, h):
    r1, r2 = d1 / 2, d2 / 2
    return math.pi * h * (r1 * r1 + r1 * r2 + r2 * r2) / 3


HOPPER_D, HOPPER_D_OUT, HOPPER_Z_CONE, HOPPER_Z_TOP = 0.20, 0.04, 0.15, 0.40

ANALYTIC = {
    "box.stl": 0.10 * 0.50 * 0.02,
    "cylinder.stl": cylinder_volume(0.10, 0.40),
    "hopper.stl": frustum_volume(HOPPER_D_OUT, HOPPER_D, HOPPER_Z_CONE)
    + cylinder_volume(HOPPER_D, HOPPER_Z_TOP - HOPPER_Z_CONE),
    "tube.stl": cylinder_volume(0.03, 0.12),
    "torus.stl": 2 * math.pi ** 2 * 0.03 * 0.01 ** 2,
    "sphere.stl": 4 / 3 * math.pi * 0.05 ** 3,
    "cylinder.geo": cylinder_volume(0.10, 0.40),
    "pipe.geo": cylinder_volume(0.02, 0.10),
}
ANALYTIC["hopper.geo"] = ANALYTIC["hopper.stl"]

# Physical groups each .geo file must define: (dim, name).
GEO_GROUPS = {
    "cylinder.geo": {(2, "inlet"), (2, "outlet"), (2, "wall"), (3, "fluid")},
    "pipe.geo": {(2, "inlet"), (2, "outlet"), (2, "wall"), (3, "fluid")},
    "hopper.geo": {(2, "outlet"), (2, "top"), (2, "wall"), (3, "fluid")},
}


# ----------------------------------------------------------------------------
# Building the STL meshes
# ----------------------------------------------------------------------------

def _segment(p0, p1, n):
    """n equal pieces from p0 to p1 in the (r, z) plane, p0 excluded."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    t = np.arange(1, n + 1)[:, None] / n
    pts = p0 + t * (p1 - p0)
    pts[-1] = p1  # keep the end point exact
    return pts


def profile(corners, pieces):
    """Polyline through corners (r, z), edge i split into pieces[i] parts."""
    out = [np.asarray(corners[0], float)[None]]
    for (a, b), n in zip(zip(corners[:-1], corners[1:]), pieces):
        out.append(_segment(a, b, n))
    return np.vstack(out)


def solid_of_revolution(corners, pieces, sections):
    """Closed surface obtained by revolving a profile about the z axis.

    The profile must start and end on the axis (r = 0) and run bottom to top
    on the outside, which gives outward normals.  trimesh drops the
    zero-area triangles next to the axis.
    """
    mesh = trimesh.creation.revolve(profile(corners, pieces), sections=sections)
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def make_box():
    return trimesh.creation.box(bounds=[[0.0, 0.0, 0.0], [0.10, 0.50, 0.02]])


def make_cylinder():
    r, h = 0.05, 0.40
    return solid_of_revolution(
        [(0, 0), (r, 0), (r, h), (0, h)], pieces=[2, 8, 2], sections=128)


def make_hopper():
    R, r = HOPPER_D / 2, HOPPER_D_OUT / 2
    return solid_of_revolution(
        [(0, 0), (r, 0), (R, HOPPER_Z_CONE), (R, HOPPER_Z_TOP), (0, HOPPER_Z_TOP)],
        pieces=[1, 6, 8, 3], sections=128)


def make_tube():
    r, length = 0.015, 0.12
    mesh = solid_of_revolution(
        [(0, -length / 2), (r, -length / 2), (r, length / 2), (0, length / 2)],
        pieces=[2, 6, 2], sections=96)
    # Proper rotation taking the z axis onto the y axis: (x, y, z) -> (x, z, -y).
    rot = np.array([[1.0, 0.0, 0.0, 0.0],
                    [0.0, 0.0, 1.0, 0.0],
                    [0.0, -1.0, 0.0, 0.0],
                    [0.0, 0.0, 0.0, 1.0]])
    mesh.apply_transform(rot)
    mesh.apply_translation([0.0, 0.0, 0.15])
    return mesh


def make_torus():
    mesh = trimesh.creation.torus(0.03, 0.01, major_sections=60, minor_sections=32)
    mesh.apply_translation([0.0, 0.0, 0.20])
    return mesh


def make_sphere():
    return trimesh.creation.icosphere(subdivisions=4, radius=0.05)


STL_BUILDERS = {
    "box.stl": make_box,
    "cylinder.stl": make_cylinder,
    "hopper.stl": make_hopper,
    "tube.stl": make_tube,
    "torus.stl": make_torus,
    "sphere.stl": make_sphere,
}


def write_stls():
    for name, build in STL_BUILDERS.items():
        mesh = build()
        mesh.export(os.path.join(HERE, name), file_type="stl")


# ----------------------------------------------------------------------------
# Checks
# ----------------------------------------------------------------------------

def geo_surface_mesh(path, size=GEO_CHECK_SIZE):
    """Mesh a .geo file in 2D with gmsh; return (trimesh, physical groups, note).

    The surface triangles of the single volume are taken as gmsh wrote them.
    If they are not consistently wound with outward normals they are
    reoriented with trimesh (note says so); the volume check then still tells
    whether the surface is closed and has the right size.
    """
    import gmsh

    gmsh.initialize(interruptible=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.open(path)
        gmsh.option.setNumber("Mesh.MeshSizeMax", size)
        gmsh.model.mesh.generate(2)

        groups = set()
        surf_owner = {}
        for dim, tag in gmsh.model.getPhysicalGroups():
            name = gmsh.model.getPhysicalName(dim, tag)
            ents = gmsh.model.getEntitiesForPhysicalGroup(dim, tag)
            if len(ents) == 0:
                continue  # an empty group counts as missing
            groups.add((dim, name))
            if dim == 2:
                for e in ents:
                    if int(e) in surf_owner:
                        raise RuntimeError(f"{path}: surface {e} in both "
                                           f"{surf_owner[int(e)]!r} and {name!r}")
                    surf_owner[int(e)] = name

        node_tags, coords, _ = gmsh.model.mesh.getNodes()
        coords = coords.reshape(-1, 3)
        index = np.full(int(node_tags.max()) + 1, -1, dtype=np.int64)
        index[node_tags.astype(np.int64)] = np.arange(len(node_tags))

        volumes = gmsh.model.getEntities(3)
        if len(volumes) != 1:
            raise RuntimeError(f"{path}: expected one volume, got {volumes}")
        boundary = gmsh.model.getBoundary(volumes, oriented=False)
        if sorted(surf_owner) != sorted(abs(t) for _, t in boundary):
            raise RuntimeError(f"{path}: physical surfaces {surf_owner} do not "
                               "cover the volume boundary exactly")
        faces = []
        for dim, stag in boundary:
            _, elem_nodes = gmsh.model.mesh.getElementsByType(2, abs(stag))
            faces.append(index[elem_nodes.astype(np.int64)].reshape(-1, 3))
        faces = np.vstack(faces)
        # Triangles of the check are exactly the gmsh type-2 elements.
        n_all = len(gmsh.model.mesh.getElementsByType(2)[0])
        if n_all != len(faces):
            raise RuntimeError(f"{path}: {n_all} triangles but {len(faces)} "
                               "on the volume boundary")
    finally:
        gmsh.finalize()

    mesh = trimesh.Trimesh(vertices=coords, faces=faces, process=False)
    mesh.remove_unreferenced_vertices()
    note = ""
    if not (mesh.is_winding_consistent and mesh.volume > 0):
        trimesh.repair.fix_normals(mesh)
        note = " (gmsh triangles reoriented)"
    return mesh, groups, note


def check_mesh(name, mesh, analytic):
    """Return a list of problems with a closed surface mesh (empty if fine)."""
    problems = []
    if not mesh.is_watertight:
        problems.append("not watertight")
    if not mesh.is_winding_consistent:
        problems.append("winding not consistent")
    vol = mesh.volume
    if not vol > 0:
        problems.append(f"volume {vol:g} not positive (normals inward?)")
    if abs(vol - analytic) > VOLUME_RTOL * analytic:
        problems.append(f"volume {vol:.6e} off analytic {analytic:.6e} by more than 2%")
    # Degenerate faces: zero area, or a vertex almost on the opposite edge.
    areas = mesh.area_faces
    edges = mesh.vertices[mesh.faces[:, [1, 2, 0]]] - mesh.vertices[mesh.faces]
    longest = np.linalg.norm(edges, axis=2).max(axis=1)
    heights = 2 * areas / longest
    if (heights < 1e-6 * longest).any() or (areas <= 0).any():
        problems.append(f"{int((heights < 1e-6 * longest).sum())} degenerate faces")
    if len(np.unique(np.sort(mesh.faces, axis=1), axis=0)) != len(mesh.faces):
        problems.append("duplicate faces")
    # Outward normals: from each face centroid, a small step along the normal
    # leaves the solid (checked on a sample of faces with ray casting).
    rng = np.random.default_rng(0)
    sample = rng.choice(len(mesh.faces), size=min(200, len(mesh.faces)), replace=False)
    step = 1e-4 * mesh.scale
    outside = mesh.triangles_center[sample] + step * mesh.face_normals[sample]
    inside = mesh.triangles_center[sample] - step * mesh.face_normals[sample]
    if mesh.contains(outside).any() or not mesh.contains(inside).all():
        problems.append("normals not outward")
    return problems


def check_all():
    """Check every STL and .geo file; print a table; return True if all pass."""
    ok = True
    print(f"{'file':<14}{'facets':>8}{'volume m^3':>15}{'analytic m^3':>15}"
          f"{'rel.err':>10}{'bytes':>9}  result")
    for name in list(STL_BUILDERS) + list(GEO_GROUPS):
        path = os.path.join(HERE, name)
        problems = []
        note = ""
        size = os.path.getsize(path) if os.path.exists(path) else 0
        if not os.path.exists(path):
            print(f"{name:<14} missing")
            ok = False
            continue
        if name.endswith(".stl"):
            with open(path, "rb") as f:
                head = f.read(84)
            n_binary = int.from_bytes(head[80:84], "little")
            if size != 84 + 50 * n_binary:
                problems.append("not a binary STL")
            if size >= MAX_STL_BYTES:
                problems.append(f"{size} bytes, limit {MAX_STL_BYTES}")
            mesh = trimesh.load(path, file_type="stl", force="mesh")
            if name == "hopper.stl":
                # STL stores float32: "exactly 0.40" means float32(0.40).
                z_top = float(np.float32(HOPPER_Z_TOP))
                z = mesh.vertices[:, 2]
                tz = mesh.triangles[:, :, 2]
                bottom = tz.max(axis=1) == 0.0
                top = tz.min(axis=1) == z_top
                if z.min() != 0.0 or z.max() != z_top:
                    problems.append("hopper z range not exactly [0, 0.40]")
                if bottom.sum() != 128 or top.sum() != 3 * 128 * 2 - 128:
                    problems.append("hopper end discs not exactly at z = 0 / 0.40")
        else:
            mesh, groups, note = geo_surface_mesh(path)
            missing = GEO_GROUPS[name] - groups
            if missing:
                problems.append(f"missing physical groups {sorted(missing)}")
        analytic = ANALYTIC[name]
        problems += check_mesh(name, mesh, analytic)
        rel = (mesh.volume - analytic) / analytic
        result = ("ok" + note) if not problems else "FAIL: " + "; ".join(problems)
        ok = ok and not problems
        print(f"{name:<14}{len(mesh.faces):>8}{mesh.volume:>15.6e}{analytic:>15.6e}"
              f"{rel:>10.2e}{size:>9}  {result}")
    return ok


def main():
    write_stls()
    ok = check_all()
    if not ok:
        print("some checks FAILED")
        sys.exit(1)
    print("all checks passed")


if __name__ == "__main__":
    main()
