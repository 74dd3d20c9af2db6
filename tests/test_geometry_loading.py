"""End-to-end checks of the geometry loader: STL/OBJ/PLY (trimesh), gmsh CAD, meshio meshes, bad input.

Every test writes its own small files to ``tmp_path`` and asserts numbers (volumes, areas,
normals, facet counts, tags, error messages).
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import trimesh

import cutcell_pic as cp

GEOMETRIES = __import__("pathlib").Path(__file__).resolve().parent.parent / "geometries"


# ----------------------------------------------------------------------------- helpers

def icosphere(radius=0.05, subdivisions=2, centre=(0.01, 0.02, 0.03)):
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    m.apply_translation(centre)
    return m


def box(extents=(0.25, 0.5, 1.0), centre=(0.125, -0.25, 2.0)):
    # extents and centre are powers of two: the corners are exact in float32, so binary files are exact
    m = trimesh.creation.box(extents=extents)
    m.apply_translation(centre)
    return m


def rel(a, b):
    return abs(a - b) / abs(b)


def unit_cross_normals(tri):
    c = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    return c / np.linalg.norm(c, axis=1)[:, None]


def outward_dots(geom, centre):
    """(centroid - centre) . normal per facet: > 0 for outward normals of a convex body around centre."""
    return np.einsum("ij,ij->i", geom.triangles.mean(axis=1) - np.asarray(centre), geom.normals)


def assert_consistent(geom):
    """Normals are unit, finite, and agree with the vertex winding (what the volume sums use)."""
    assert np.all(np.isfinite(geom.normals))
    np.testing.assert_allclose(np.linalg.norm(geom.normals, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(geom.normals, unit_cross_normals(geom.triangles), atol=1e-9)


def assert_closed_vertices(geom):
    """facet_vertices numbers the corners consistently (one index, one point, and the other way round),
    and on a closed, consistently wound surface every edge is run once each way."""
    fv = geom.facet_vertices
    assert fv.shape == (geom.n_facets, 3) and fv.dtype == np.int64 and fv.min() >= 0
    pos = np.full((fv.max() + 1, 3), np.nan)
    pos[fv.ravel()] = geom.triangles.reshape(-1, 3)
    np.testing.assert_array_equal(pos[fv], geom.triangles)
    used = np.unique(fv)
    assert len(np.unique(pos[used], axis=0)) == len(used)
    directed = np.concatenate([fv[:, [0, 1]], fv[:, [1, 2]], fv[:, [2, 0]]])
    _, counts = np.unique(directed, axis=0, return_counts=True)
    assert np.all(counts == 1)
    _, counts = np.unique(np.sort(directed, axis=1), axis=0, return_counts=True)
    assert np.all(counts == 2)


def open_edge_count(faces):
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    return int((counts == 1).sum())


def gmsh_session():
    import gmsh

    gmsh.initialize(readConfigFiles=False)
    gmsh.option.setNumber("General.Terminal", 0)
    return gmsh


def _garbage(path):
    path.write_bytes(b"hello\n")
    return path


def kuhn_cube_tets():
    """The unit cube as 6 tetrahedra (one per axis permutation); point index 4x + 2y + z."""
    pts = np.array(list(itertools.product([0, 1], [0, 1], [0, 1])), dtype=float)
    tets = []
    for perm in itertools.permutations(range(3)):
        p = [0, 0, 0]
        chain = [0]
        for a in perm:
            p[a] = 1
            chain.append(4 * p[0] + 2 * p[1] + p[2])
        tets.append(chain)
    return pts, np.array(tets)


def hex_block(n=2):
    """n x n x n unit hexahedra, VTK node order; point index (n+1)^2 x + (n+1) y + z."""
    m = n + 1
    pts = np.array(list(itertools.product(range(m), range(m), range(m))), dtype=float)
    idx = lambda x, y, z: (x * m + y) * m + z  # noqa: E731
    hexes = [[idx(x, y, z), idx(x + 1, y, z), idx(x + 1, y + 1, z), idx(x, y + 1, z),
              idx(x, y, z + 1), idx(x + 1, y, z + 1), idx(x + 1, y + 1, z + 1), idx(x, y + 1, z + 1)]
             for x in range(n) for y in range(n) for z in range(n)]
    return pts, np.array(hexes)


# ----------------------------------------------------------------------------- trimesh formats

TRIMESH_WRITES = [
    ("ascii.stl", {"file_type": "stl_ascii"}),
    ("binary.stl", {"file_type": "stl"}),
    ("mesh.obj", {}),
    ("binary.ply", {}),
    ("ascii.ply", {"encoding": "ascii"}),
]


@pytest.mark.parametrize("fname,kw", TRIMESH_WRITES, ids=[w[0] for w in TRIMESH_WRITES])
@pytest.mark.parametrize("shape", ["icosphere", "box"])
def test_trimesh_formats_volume_area_outward(tmp_path, fname, kw, shape):
    mesh = icosphere() if shape == "icosphere" else box()
    path = tmp_path / fname
    mesh.export(path, **kw)
    on_disk = trimesh.load(path, force="mesh")  # what the file really holds (float32 for binary formats)

    g = cp.load_geometry(path)
    assert g.n_facets == len(mesh.faces)
    assert rel(g.enclosed_fluid_volume, on_disk.volume) < 1e-12
    assert rel(g.area, on_disk.area) < 1e-12
    assert rel(g.enclosed_fluid_volume, mesh.volume) < 1e-6  # float32 / 8-digit text round-off only
    if shape == "box":  # power-of-two corners: every format is exact
        assert rel(g.enclosed_fluid_volume, 0.125) < 1e-12
        assert rel(g.area, 2 * (0.125 + 0.25 + 0.5)) < 1e-12
    assert_consistent(g)
    assert_closed_vertices(g)
    assert np.all(outward_dots(g, mesh.vertices.mean(axis=0)) > 0)
    assert g.fluid_at_infinity == 0.0
    assert g.tag_names == (path.stem,)
    assert np.all(g.facet_tag == 0)
    assert g.parts == (cp.Part(path.stem, "inside", slice(0, g.n_facets)),)

    o = cp.load_geometry(path, fluid="outside", name="ball")
    assert o.n_facets == g.n_facets
    assert rel(o.enclosed_fluid_volume, -on_disk.volume) < 1e-12
    assert rel(o.area, on_disk.area) < 1e-12
    assert o.fluid_at_infinity == 1.0
    assert_consistent(o)
    assert np.all(outward_dots(o, mesh.vertices.mean(axis=0)) < 0)
    assert o.tag_names == ("ball",)
    assert o.parts[0].fluid == "outside" and o.parts[0].name == "ball"


def test_partly_inverted_winding_is_fixed(tmp_path):
    mesh = icosphere()
    faces = mesh.faces.copy()
    flip = [0, 5, 17, 100, 251]
    faces[flip] = faces[flip][:, ::-1]
    bad = trimesh.Trimesh(mesh.vertices, faces, process=False)
    assert not bad.is_winding_consistent
    bad.export(tmp_path / "partly_flipped.stl")

    g = cp.load_geometry(tmp_path / "partly_flipped.stl")
    ref = trimesh.load(tmp_path / "partly_flipped.stl", force="mesh")
    assert g.n_facets == len(faces)
    assert rel(g.enclosed_fluid_volume, abs(icosphere().volume)) < 1e-6
    assert rel(g.area, ref.area) < 1e-12
    assert_consistent(g)
    assert np.all(outward_dots(g, mesh.vertices.mean(axis=0)) > 0)


def test_fully_inverted_winding_is_fixed(tmp_path):
    mesh = icosphere()
    inv = trimesh.Trimesh(mesh.vertices, mesh.faces[:, ::-1], process=False)
    assert inv.volume < 0
    inv.export(tmp_path / "inverted.stl", file_type="stl_ascii")

    g = cp.load_geometry(tmp_path / "inverted.stl")
    assert rel(g.enclosed_fluid_volume, mesh.volume) < 1e-12
    assert_consistent(g)
    assert np.all(outward_dots(g, mesh.vertices.mean(axis=0)) > 0)
    o = cp.load_geometry(tmp_path / "inverted.stl", fluid="outside")
    assert rel(o.enclosed_fluid_volume, -mesh.volume) < 1e-12
    assert np.all(outward_dots(o, mesh.vertices.mean(axis=0)) < 0)


def test_inverted_body_far_from_the_origin():
    """A unit sphere 1e6 m from the origin, written inside out: oriented by its own centred volume."""
    m = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    g = cp.surface_geometry(m.vertices + 1e6, m.faces[:, ::-1])
    assert np.all(outward_dots(g, (1e6, 1e6, 1e6)) > 0)
    assert rel(g.enclosed_fluid_volume, m.volume) < 1e-9


def test_scale_multiplies_coordinates(tmp_path):
    mesh = icosphere(radius=50.0, centre=(10.0, 20.0, 30.0))  # "millimetres"
    mesh.export(tmp_path / "mm.stl", file_type="stl_ascii")
    g1 = cp.load_geometry(tmp_path / "mm.stl")
    gm = cp.load_geometry(tmp_path / "mm.stl", scale=1e-3)
    assert rel(gm.enclosed_fluid_volume, g1.enclosed_fluid_volume * 1e-9) < 1e-12
    assert rel(gm.enclosed_fluid_volume, mesh.volume * 1e-9) < 1e-12
    assert rel(gm.area, g1.area * 1e-6) < 1e-12
    np.testing.assert_allclose(gm.triangles, g1.triangles * 1e-3, rtol=1e-15, atol=0)
    np.testing.assert_allclose(gm.bounds, mesh.bounds * 1e-3, rtol=1e-12)
    np.testing.assert_allclose(gm.normals, g1.normals, atol=1e-12)


def test_nanometre_scale_loads(tmp_path):
    """Vertices merge relative to the model size: a unit sphere scaled to 1e-8 m keeps all its vertices."""
    m = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    m.export(tmp_path / "unit.stl")
    on_disk = trimesh.load(tmp_path / "unit.stl", force="mesh")
    g = cp.load_geometry(tmp_path / "unit.stl", scale=1e-8)
    assert g.n_facets == len(m.faces)
    assert len(np.unique(g.facet_vertices)) == len(m.vertices)
    assert rel(g.enclosed_fluid_volume, on_disk.volume * 1e-24) < 1e-12
    assert_consistent(g)
    assert_closed_vertices(g)


@pytest.mark.parametrize("size", [1e-8, 1.0, 1e5])
def test_merge_tolerance_is_relative(size):
    """A corner written twice 1e-12 of the model size apart is one vertex; 1e-6 apart it is a hole, at any size."""
    b = trimesh.creation.box(extents=(2.0, 1.0, 1.0))
    V, F = b.vertices * size, b.faces.copy()
    corner = F[0, 0]
    for offset, closed in ((1e-12, True), (1e-6, False)):
        W = np.vstack([V, V[corner] + offset * 2.0 * size * np.array([1.0, -0.5, 0.25])])
        G = F.copy()
        G[0, 0] = len(V)  # one facet uses the copy
        if closed:
            g = cp.surface_geometry(W, G)
            assert g.n_facets == 12 and len(np.unique(g.facet_vertices)) == 8
            np.testing.assert_array_equal(g.triangles[0, 0], V[corner])  # the first copy's coordinates stay
            assert rel(g.enclosed_fluid_volume, 2.0 * size ** 3) < 1e-9
        else:
            with pytest.raises(cp.GeometryError, match="open"):
                cp.surface_geometry(W, G)


# ----------------------------------------------------------------------------- degenerate facets

def box_with_exact_degenerate_facet():
    """A closed box with one axis edge split at its (exact) midpoint and closed by a zero-area facet.

    Face (a, c, x) becomes (a, m, x) + (m, c, x); the facet (a, c, m) of three collinear vertices
    closes the T-junction, so the surface stays watertight and consistently wound.
    """
    b = trimesh.creation.box(extents=(2.0, 2.0, 2.0))
    V, F = b.vertices.copy(), b.faces.copy()
    for fi, f in enumerate(F):
        for k in range(3):
            a, c, x = f[k], f[(k + 1) % 3], f[(k + 2) % 3]
            if np.count_nonzero(V[a] != V[c]) == 1:  # an axis-aligned edge: its midpoint is exact
                mid = len(V)
                V = np.vstack([V, 0.5 * (V[a] + V[c])])
                faces = [g for i, g in enumerate(F) if i != fi] + [[a, mid, x], [mid, c, x], [a, c, mid]]
                return V, np.array(faces)
    raise AssertionError("no axis edge")


def test_degenerate_collinear_facet_is_dropped(tmp_path):
    V, F = box_with_exact_degenerate_facet()
    t = V[F[-1]]
    assert np.all(np.cross(t[1] - t[0], t[2] - t[0]) == 0.0)  # exactly zero area
    tm = trimesh.Trimesh(V, F, process=False)
    assert tm.is_watertight and tm.is_winding_consistent
    tm.export(tmp_path / "degenerate.stl", file_type="stl_ascii")

    for g in (cp.surface_geometry(V, F), cp.load_geometry(tmp_path / "degenerate.stl")):
        assert g.n_facets == len(F) - 1 == 13
        assert g.enclosed_fluid_volume == pytest.approx(8.0, rel=1e-12)
        assert g.area == pytest.approx(24.0, rel=1e-12)
        assert np.all(g.facet_areas > 0)
        assert_consistent(g)
        assert np.all(outward_dots(g, (0, 0, 0)) > 0)
        assert len(g.facet_tag) == g.n_facets


def test_degenerate_facet_drop_keeps_surface_connected():
    """The facets around the dropped T-junction facet share vertices, so the wall stays one sheet in every cell."""
    V, F = box_with_exact_degenerate_facet()
    g = cp.surface_geometry(V, F)
    a, c, m = F[-1]  # the dropped facet's corners keep their (merged) numbers in the facets around it
    fv = g.facet_vertices
    assert {a, c, m} <= set(fv.ravel()) and fv.max() == len(V) - 1
    assert sum(1 for f in fv if {a, c} <= set(f)) == 1  # the long edge a-c is left with one facet
    grid = cp.Grid((-1.5,) * 3, (1.5,) * 3, (3, 3, 3))
    cc = cp.cut_cells(grid, g)
    assert cc.volume_fraction.sum() * grid.cell_volume == pytest.approx(8.0, rel=1e-12)
    assert cc.wall_sheets.max() == 1


def test_rounding_sliver_keeps_volume():
    """A T-junction closed by a float midpoint: the facet has ~1e-20 area (not exactly zero); volume is unchanged."""
    m = icosphere(centre=(0, 0, 0))
    V, F = m.vertices.copy(), m.faces.copy()
    a, c, x = F[0]
    mid = len(V)
    V = np.vstack([V, 0.5 * (V[a] + V[c])])
    F = np.vstack([F[1:], [[a, mid, x], [mid, c, x], [a, c, mid]]])
    g = cp.surface_geometry(V, F)
    assert rel(g.enclosed_fluid_volume, m.volume) < 1e-12
    assert rel(g.area, m.area) < 1e-12
    assert g.n_facets in (len(F), len(F) - 1)
    assert np.all(np.isfinite(g.normals))


def test_repeated_vertex_facet_is_dropped():
    """(a, b, b) runs edge a-b there and back: topologically empty, dropped before the closedness check."""
    m = icosphere()
    a, b = m.faces[0, 0], m.faces[0, 1]
    F = np.vstack([m.faces, [[a, b, b]], [[a, a, a]]])
    tags = np.r_[np.zeros(len(m.faces)), 1, 1]
    g = cp.surface_geometry(m.vertices, F, facet_tag=tags, tag_names=("sphere", "junk"))
    assert g.n_facets == len(m.faces)
    assert rel(g.enclosed_fluid_volume, m.volume) < 1e-12
    assert np.all(g.facet_tag == 0)  # tags stay with their facets
    assert_closed_vertices(g)

    # a repeated corner that appears only once vertices are merged: b's copy lies 1e-13 away
    V = np.vstack([m.vertices, m.vertices[b] + 1e-13])
    g = cp.surface_geometry(V, np.vstack([m.faces, [[a, b, len(V) - 1]]]))
    assert g.n_facets == len(m.faces)


def test_cavity_in_one_file_keeps_its_orientation(tmp_path):
    outer = icosphere(radius=0.05, centre=(0, 0, 0))
    inner = icosphere(radius=0.02, subdivisions=1, centre=(0, 0, 0))
    inner.invert()
    shell = trimesh.util.concatenate([outer, inner])
    expected = outer.volume - abs(inner.volume)
    assert rel(shell.volume, expected) < 1e-12
    shell.export(tmp_path / "shell.stl", file_type="stl_ascii")
    g = cp.load_geometry(tmp_path / "shell.stl")
    assert rel(g.enclosed_fluid_volume, expected) < 1e-12
    cavity = slice(len(outer.faces), None)
    assert np.all(outward_dots(g, (0, 0, 0))[cavity] < 0)  # the cavity's normals point out of the fluid
    grid = cp.Grid((-0.06,) * 3, (0.06,) * 3, (9, 9, 9))
    cc = cp.cut_cells(grid, g)
    assert rel(cc.fluid_volume.sum(), expected) < 1e-10

    # the same file with the cavity written outward, as many exporters do: still a cavity
    trimesh.util.concatenate([outer, icosphere(radius=0.02, subdivisions=1, centre=(0, 0, 0))]).export(
        tmp_path / "shell_outward.stl", file_type="stl_ascii")
    assert rel(cp.load_geometry(tmp_path / "shell_outward.stl").enclosed_fluid_volume, expected) < 1e-12
    o = cp.load_geometry(tmp_path / "shell.stl", fluid="outside")  # a hollow obstacle: fluid outside and in the void
    assert rel(o.enclosed_fluid_volume, -expected) < 1e-12


def test_nested_bodies_alternate_fluid_and_solid():
    """Depth 0 and 2 are bodies, depth 1 a cavity; bodies side by side or in a torus' hole are not nested."""
    r = (0.05, 0.03, 0.01)
    spheres = [icosphere(radius=x, subdivisions=2, centre=(0, 0, 0)) for x in r]
    g = cp.surface_geometry(*_concatenated(spheres))
    assert rel(g.enclosed_fluid_volume, spheres[0].volume - spheres[1].volume + spheres[2].volume) < 1e-12

    vessel = trimesh.creation.box(extents=(0.3, 0.3, 0.3))
    ball = icosphere(radius=0.05, centre=(0.01, 0.02, -0.03))
    v = cp.surface_geometry(*_concatenated([vessel, ball]), name="vessel with ball")
    assert rel(v.enclosed_fluid_volume, vessel.volume - ball.volume) < 1e-12

    apart = [icosphere(radius=0.02, centre=(x, 0, 0)) for x in (-0.05, 0.0, 0.05)]
    assert rel(cp.surface_geometry(*_concatenated(apart)).enclosed_fluid_volume, 3 * apart[0].volume) < 1e-12

    torus = trimesh.creation.torus(major_radius=0.1, minor_radius=0.03)
    hole_ball = icosphere(radius=0.02, centre=(0, 0, 0))  # its bounding box lies in the torus', the ball does not
    t = cp.surface_geometry(*_concatenated([torus, hole_ball]))
    assert rel(t.enclosed_fluid_volume, torus.volume + hole_ball.volume) < 1e-12


def _concatenated(meshes):
    m = trimesh.util.concatenate(meshes)
    return m.vertices, m.faces


# ----------------------------------------------------------------------------- gmsh

def test_gmsh_geo_cylinder_volume_and_tags():
    g = cp.load_geometry(GEOMETRIES / "cylinder.geo", mesh_size=0.01)
    v = math.pi * 0.05 ** 2 * 0.4
    assert rel(g.enclosed_fluid_volume, v) < 0.02
    assert g.enclosed_fluid_volume < v  # inscribed facets
    assert rel(g.area, 2 * math.pi * 0.05 * 0.4 + 2 * math.pi * 0.05 ** 2) < 0.02
    assert {"inlet", "outlet", "wall"} <= set(g.tag_names)
    assert len(g.facet_tag) == g.n_facets
    assert_consistent(g)
    assert_closed_vertices(g)
    assert g.parts[0].name == "cylinder" and g.parts[0].fluid == "inside"

    def sel(name):
        s = g.facet_tag == g.tag_names.index(name)
        assert s.sum() > 10
        return s

    inlet, outlet, wall = sel("inlet"), sel("outlet"), sel("wall")
    assert inlet.sum() + outlet.sum() + wall.sum() == g.n_facets
    np.testing.assert_allclose(g.normals[inlet], np.tile([0.0, 0.0, -1.0], (inlet.sum(), 1)), atol=1e-9)
    np.testing.assert_allclose(g.triangles[inlet][..., 2], 0.0, atol=1e-12)
    np.testing.assert_allclose(g.normals[outlet], np.tile([0.0, 0.0, 1.0], (outlet.sum(), 1)), atol=1e-9)
    np.testing.assert_allclose(g.triangles[outlet][..., 2], 0.4, atol=1e-12)
    # the side: radial outward normals, nothing at the ends
    c = g.triangles[wall].mean(axis=1)
    radial = np.einsum("ij,ij->i", c[:, :2], g.normals[wall][:, :2])
    assert np.all(radial > 0)
    # discs carry their analytic area to the polygon's accuracy
    assert rel(g.facet_areas[inlet].sum(), math.pi * 0.05 ** 2) < 0.01

    coarse = cp.load_geometry(GEOMETRIES / "cylinder.geo", mesh_size=0.04)
    assert coarse.n_facets < g.n_facets  # mesh_size reaches gmsh
    assert rel(coarse.enclosed_fluid_volume, v) < 0.1


def _write_occ_box(path, origin=(0.1, 0.2, 0.3), size=(0.3, 0.2, 0.1)):
    gmsh = gmsh_session()
    try:
        gmsh.model.add("box")
        gmsh.model.occ.addBox(*origin, *size)
        gmsh.model.occ.synchronize()
        gmsh.write(str(path))
    finally:
        gmsh.finalize()


@pytest.mark.parametrize("suffix", [".step", ".brep"])
def test_gmsh_cad_box(tmp_path, suffix):
    path = tmp_path / f"b{suffix}"
    _write_occ_box(path)
    for mesh_size in (None, 0.05):
        g = cp.load_geometry(path, mesh_size=mesh_size)
        assert rel(g.enclosed_fluid_volume, 0.3 * 0.2 * 0.1) < 1e-9
        assert rel(g.area, 2 * (0.06 + 0.03 + 0.02)) < 1e-9
        np.testing.assert_allclose(g.bounds, [[0.1, 0.2, 0.3], [0.4, 0.4, 0.4]], atol=1e-12)
        assert_consistent(g)
        assert_closed_vertices(g)
        assert np.all(outward_dots(g, (0.25, 0.3, 0.35)) > 0)
        assert g.tag_names == ("b",)  # no physical groups: the part name
    gs = cp.load_geometry(path, scale=1e-3, fluid="outside")
    assert rel(gs.enclosed_fluid_volume, -0.006 * 1e-9) < 1e-9


def test_gmsh_loader_leaves_callers_session_alone(tmp_path):
    """A caller's open gmsh session keeps its current model, its entities and the options the loader sets."""
    path = tmp_path / "b.step"
    _write_occ_box(path)
    gmsh = gmsh_session()
    try:
        gmsh.model.add("mine")
        gmsh.model.occ.addSphere(0, 0, 0, 1)
        gmsh.model.occ.synchronize()
        gmsh.option.setNumber("Mesh.MeshSizeMax", 0.7)
        models = gmsh.model.list()
        g = cp.load_geometry(path, mesh_size=0.05)
        assert rel(g.enclosed_fluid_volume, 0.006) < 1e-9
        assert gmsh.isInitialized()
        assert gmsh.model.getCurrent() == "mine" and gmsh.model.list() == models
        assert gmsh.model.getEntities(3) == [(3, 1)]
        assert gmsh.option.getNumber("Mesh.MeshSizeMax") == 0.7
        assert gmsh.option.getNumber("General.Terminal") == 0
        with pytest.raises(cp.GeometryError):
            cp.load_geometry(_garbage(tmp_path / "bad.step"))
        assert gmsh.model.getCurrent() == "mine" and gmsh.model.list() == models
    finally:
        if gmsh.isInitialized():
            gmsh.finalize()


# ----------------------------------------------------------------------------- meshio

@pytest.mark.parametrize("fname", ["cube.msh", "cube.vtu", "cube.vtk"])
def test_meshio_tetra_boundary(tmp_path, fname):
    import meshio

    pts, tets = kuhn_cube_tets()
    size, origin = np.array([0.2, 0.3, 0.5]), np.array([0.1, -0.2, 0.3])
    kw = {"file_format": "gmsh22", "binary": False} if fname.endswith(".msh") else {}
    meshio.write(tmp_path / fname, meshio.Mesh(pts * size + origin, [("tetra", tets)]), **kw)

    g = cp.load_geometry(tmp_path / fname)
    assert g.n_facets == 12  # two triangles per cube side; the 6 inner faces are gone
    assert rel(g.enclosed_fluid_volume, 0.03) < 1e-12
    assert rel(g.area, 2 * (0.06 + 0.1 + 0.15)) < 1e-12
    assert trimesh.Trimesh(g.triangles.reshape(-1, 3), np.arange(3 * g.n_facets).reshape(-1, 3)).is_watertight
    assert_consistent(g)
    assert_closed_vertices(g)
    assert np.all(outward_dots(g, origin + size / 2) > 0)


def test_meshio_hex_block_drops_internal_quads(tmp_path):
    import meshio

    pts, hexes = hex_block(2)
    meshio.write(tmp_path / "hex.vtu", meshio.Mesh(pts * 0.1, [("hexahedron", hexes)]))
    g = cp.load_geometry(tmp_path / "hex.vtu")
    assert g.n_facets == 24 * 2  # 24 boundary quads, two triangles each
    assert rel(g.enclosed_fluid_volume, 0.2 ** 3) < 1e-12
    assert rel(g.area, 6 * 0.2 ** 2) < 1e-12
    assert_consistent(g)
    assert_closed_vertices(g)
    assert np.all(outward_dots(g, (0.1, 0.1, 0.1)) > 0)


def _write_gmsh_box_mesh(path, dim, mesh_size, groups=None):
    """The box (0, 0, 0) + (0.3, 0.2, 0.1) meshed by gmsh to dimension ``dim`` and written to ``path``;
    ``groups(gmsh)``, when given, adds physical groups after meshing."""
    gmsh = gmsh_session()
    try:
        gmsh.model.add("b")
        gmsh.model.occ.addBox(0, 0, 0, 0.3, 0.2, 0.1)
        gmsh.model.occ.synchronize()
        gmsh.option.setNumber("Mesh.MeshSizeMax", mesh_size)
        gmsh.model.mesh.generate(dim)
        if groups is not None:
            groups(gmsh)
        gmsh.write(str(path))
    finally:
        gmsh.finalize()


def test_gmsh_volume_mesh_with_physical_volume(tmp_path):
    # only tetrahedra are saved
    _write_gmsh_box_mesh(tmp_path / "b.msh", 3, 0.1, lambda gmsh: gmsh.model.addPhysicalGroup(3, [1], name="fluid"))
    g = cp.load_geometry(tmp_path / "b.msh")
    assert rel(g.enclosed_fluid_volume, 0.006) < 1e-12
    assert rel(g.area, 0.22) < 1e-12
    assert_closed_vertices(g)


def test_volume_mesh_that_also_stores_boundary_triangles(tmp_path):
    import meshio

    pts, tets = kuhn_cube_tets()
    tri = np.concatenate([tets[:, [0, 2, 1]], tets[:, [0, 1, 3]], tets[:, [0, 3, 2]], tets[:, [1, 2, 3]]])
    key = np.sort(tri, axis=1)
    _, inv, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    boundary = tri[cnt[inv.ravel()] == 1]
    assert len(boundary) == 12
    meshio.write(tmp_path / "both.vtu", meshio.Mesh(pts, [("triangle", boundary), ("tetra", tets)]))
    g = cp.load_geometry(tmp_path / "both.vtu")
    assert rel(g.enclosed_fluid_volume, 1.0) < 1e-12
    assert g.n_facets == 12
    # gmsh's own default: no physical groups, so every element (points, lines, triangles, tetrahedra) is saved
    _write_gmsh_box_mesh(tmp_path / "all.msh", 3, 0.05)
    assert {"triangle", "tetra"} <= {b.type for b in meshio.read(tmp_path / "all.msh").cells}
    g = cp.load_geometry(tmp_path / "all.msh")
    assert rel(g.enclosed_fluid_volume, 0.006) < 1e-12
    assert rel(g.area, 0.22) < 1e-12
    assert_closed_vertices(g)


def test_hexes_in_two_blocks(tmp_path):
    gmsh = gmsh_session()
    try:
        gmsh.model.add("h")
        gmsh.model.occ.addBox(0, 0, 0, 0.1, 0.2, 0.2)
        gmsh.model.occ.addBox(0.1, 0, 0, 0.1, 0.2, 0.2)
        gmsh.model.occ.fragment([(3, 1)], [(3, 2)])
        gmsh.model.occ.synchronize()
        for _, c in gmsh.model.getEntities(1):
            gmsh.model.mesh.setTransfiniteCurve(c, 3)
        for _, s in gmsh.model.getEntities(2):
            gmsh.model.mesh.setTransfiniteSurface(s)
            gmsh.model.mesh.setRecombine(2, s)
        for _, v in gmsh.model.getEntities(3):
            gmsh.model.mesh.setTransfiniteVolume(v)
        gmsh.model.mesh.generate(3)
        gmsh.model.addPhysicalGroup(3, [1, 2], name="fluid")
        gmsh.write(str(tmp_path / "hex2.msh"))
    finally:
        gmsh.finalize()
    import meshio

    assert len([b for b in meshio.read(tmp_path / "hex2.msh").cells if b.type == "hexahedron"]) == 2
    g = cp.load_geometry(tmp_path / "hex2.msh")
    assert rel(g.enclosed_fluid_volume, 0.2 ** 3) < 1e-12
    assert rel(g.area, 2 * 0.2 * 0.2 + 4 * 0.2 * 0.2) < 1e-12
    assert g.n_facets == 2 * (2 * 4 + 4 * 8)  # 2x2 quads on the x ends, 4x2 on the four long sides
    assert_closed_vertices(g)


def test_gmsh_surface_msh_physical_groups(tmp_path):
    """A gmsh-written surface mesh: facets are tagged by their physical surface group."""
    ends, sides = [], []

    def groups(gmsh):  # the two x ends, and the four sides
        for _, s in gmsh.model.getEntities(2):
            box = gmsh.model.getBoundingBox(2, s)
            (ends if box[3] - box[0] < 1e-3 else sides).append(s)
        gmsh.model.addPhysicalGroup(2, ends, name="ends")
        gmsh.model.addPhysicalGroup(2, sides, name="sides")

    _write_gmsh_box_mesh(tmp_path / "surf.msh", 2, 0.05, groups)
    assert len(ends) == 2 and len(sides) == 4
    g = cp.load_geometry(tmp_path / "surf.msh")
    assert set(g.tag_names) == {"ends", "sides"}
    assert rel(g.enclosed_fluid_volume, 0.006) < 1e-12
    assert_closed_vertices(g)
    end = g.facet_tag == g.tag_names.index("ends")
    np.testing.assert_allclose(np.abs(g.normals[end][:, 0]), 1.0, atol=1e-12)
    assert rel(g.facet_areas[end].sum(), 2 * 0.2 * 0.1) < 1e-12
    assert rel(g.facet_areas[~end].sum(), 2 * (0.3 * 0.2 + 0.3 * 0.1)) < 1e-12
    o = cp.load_geometry(tmp_path / "surf.msh", fluid="outside")  # tags follow their facets through the flip
    np.testing.assert_array_equal(o.facet_tag, g.facet_tag)


def _oriented(cell, pts, positive):
    """The cell's node list, reversed within each ring where `positive(points)` says it is inside out."""
    return cell if positive(pts[cell]) else cell[:len(cell) // 2][::-1] + cell[len(cell) // 2:][::-1]


def test_mixed_linear_cells_boundary(tmp_path):
    """An L of three unit cubes: a hexahedron, three pyramids on top of it, two wedges beside it."""
    import meshio

    pts = np.array(list(itertools.product(range(3), range(2), range(3))), dtype=float)
    p = lambda x, y, z: (x * 2 + y) * 3 + z  # noqa: E731
    hexa = [[p(0, 0, 0), p(1, 0, 0), p(1, 1, 0), p(0, 1, 0), p(0, 0, 1), p(1, 0, 1), p(1, 1, 1), p(0, 1, 1)]]
    apex = p(1, 1, 2)  # the upper cube as three pyramids: apex at one corner, bases the three faces away from it
    bases = [[p(0, 0, 1), p(0, 1, 1), p(0, 1, 2), p(0, 0, 2)],
             [p(0, 0, 1), p(1, 0, 1), p(1, 0, 2), p(0, 0, 2)],
             [p(0, 0, 1), p(1, 0, 1), p(1, 1, 1), p(0, 1, 1)]]

    def base_faces_apex(c):  # VTK: the base's right-hand normal points at the apex
        q = c[:4]
        return np.cross(q[1] - q[0], q[2] - q[0]) @ (c[4] - q[0]) > 0

    pyramids = []
    for base in bases:
        cell = base + [apex]
        if not base_faces_apex(pts[cell]):
            cell = base[::-1] + [apex]
        pyramids.append(cell)

    def bottom_faces_away(c):  # VTK: the first triangle's right-hand normal points away from the second
        return np.cross(c[1] - c[0], c[2] - c[0]) @ (c[3] - c[0]) < 0

    wedges = []  # the cube x in [1, 2] cut along its xy diagonal, extruded along z
    for tri in ([(1, 0), (2, 0), (1, 1)], [(2, 0), (2, 1), (1, 1)]):
        cell = [p(x, y, 0) for x, y in tri] + [p(x, y, 1) for x, y in tri]
        wedges.append(_oriented(cell, pts, bottom_faces_away))
    meshio.write(tmp_path / "mixed.vtu", meshio.Mesh(pts, [("hexahedron", np.array(hexa)),
                                                            ("pyramid", np.array(pyramids)),
                                                            ("wedge", np.array(wedges))]))
    g = cp.load_geometry(tmp_path / "mixed.vtu")
    assert rel(g.enclosed_fluid_volume, 3.0) < 1e-12
    assert rel(g.area, 14.0) < 1e-12  # 18 unit squares less the two interfaces, each counted twice
    assert g.n_facets == 28
    assert_closed_vertices(g)
    assert_consistent(g)


def test_higher_order_cells_are_refused(tmp_path):
    import meshio

    pts, tets = kuhn_cube_tets()
    quadratic = np.hstack([tets, tets[:, :3], tets[:, 1:4]])  # only the cell type matters here
    meshio.write(tmp_path / "t10.vtu", meshio.Mesh(pts, [("tetra", tets[:1]), ("tetra10", quadratic)]))
    _raises(tmp_path / "t10.vtu", "t10.vtu", "tetra10", "linear cells only")
    meshio.write(tmp_path / "tri6.vtu", meshio.Mesh(pts, [("triangle6", np.arange(6)[None])]))
    _raises(tmp_path / "tri6.vtu", "triangle6", "linear cells only")


# ----------------------------------------------------------------------------- bad input

def _raises(path, *substrings, **kw):
    with pytest.raises(cp.GeometryError) as info:
        cp.load_geometry(path, **kw)
    assert isinstance(info.value, ValueError) and isinstance(info.value, cp.CutCellPicError)
    msg = str(info.value)
    for s in substrings:
        assert s in msg, (s, msg)
    return msg


def test_missing_empty_unknown(tmp_path):
    _raises(tmp_path / "nope.stl", "not found", "nope.stl")
    (tmp_path / "empty.stl").write_bytes(b"")
    _raises(tmp_path / "empty.stl", "empty", "empty.stl")
    (tmp_path / "points.xyz").write_text("0 0 0\n1 0 0\n")
    _raises(tmp_path / "points.xyz", "unknown geometry format", ".xyz", ".stl")


def test_open_surface_reports_open_edges(tmp_path):
    m = icosphere()
    faces = np.delete(m.faces, [0, 100, 200], axis=0)
    n_open = open_edge_count(faces)
    assert n_open == 9  # three separate holes of three edges
    trimesh.Trimesh(m.vertices, faces, process=False).export(tmp_path / "open.stl")
    _raises(tmp_path / "open.stl", "open", f"{n_open} open", "not watertight")

    adjacent = np.delete(m.faces, [0, 1, 2], axis=0)  # whatever the holes merge into: count it
    trimesh.Trimesh(m.vertices, adjacent, process=False).export(tmp_path / "open2.stl")
    _raises(tmp_path / "open2.stl", f"{open_edge_count(adjacent)} open")


def test_non_manifold_surfaces(tmp_path):
    b1 = trimesh.creation.box(extents=(1, 1, 1))
    b2 = b1.copy()
    b2.apply_translation([1, 1, 0])  # shares the edge x = y = 0.5 with b1
    trimesh.util.concatenate([b1, b2]).export(tmp_path / "edge.stl")
    msg = _raises(tmp_path / "edge.stl", "1 edges shared by more than two facets", "non-manifold",
                  "touching along an edge", "duplicate")
    assert "fill_holes" not in msg

    m = icosphere()
    dup = np.vstack([m.faces, m.faces[:1]])
    trimesh.Trimesh(m.vertices, dup, process=False).export(tmp_path / "dup.stl")
    _raises(tmp_path / "dup.stl", "3 edges shared by more than two facets")


def test_bad_arguments(tmp_path):
    icosphere().export(tmp_path / "s.stl")
    _raises(tmp_path / "s.stl", "fluid", "'sideways'", fluid="sideways")
    for bad in (-1, 0.0, float("nan"), float("inf")):
        _raises(tmp_path / "s.stl", "scale", scale=bad)


def test_string_scale(tmp_path):
    """A scale that is not a number (a string from a config file, None, a list) is a GeometryError."""
    icosphere().export(tmp_path / "s.stl")
    for bad in ("1e-3", None, [1e-3], True):
        _raises(tmp_path / "s.stl", "scale", repr(bad), scale=bad)
    assert cp.load_geometry(tmp_path / "s.stl", scale=np.float32(0.5)).n_facets == 320
    _raises(GEOMETRIES / "cylinder.geo", "mesh_size", mesh_size="fine")


@pytest.mark.parametrize("fname,content", [
    ("text.stl", b"hello, this is not an STL file\nat all\n"),
    ("bytes.stl", bytes(range(1, 91))),
    ("text.obj", b"hello\n"),
    ("text.ply", b"hello\n"),
    ("text.step", b"hello\n"),
])
def test_garbage_files(tmp_path, fname, content):
    (tmp_path / fname).write_bytes(content)
    msg = _raises(tmp_path / fname, fname)
    assert any(s in msg for s in ("no surface triangles", "could not read")), msg


@pytest.mark.parametrize("fname", ["text.msh", "text.vtu"])
def test_garbage_meshio_files(tmp_path, fname):
    """meshio calls sys.exit on a file it cannot parse; the loader turns that into a GeometryError."""
    (tmp_path / fname).write_bytes(b"hello\n")
    try:
        _raises(tmp_path / fname, fname, "could not read")
    except SystemExit as exc:
        pytest.fail(f"load_geometry raised SystemExit({exc.code})")


# ----------------------------------------------------------------------------- units and the grid

def test_mm_file_on_m_grid_partly_overlapping_hints_at_units():
    m = icosphere(radius=50.0, subdivisions=2, centre=(50.0, 50.0, 50.0))  # a mm file read as metres
    g = cp.surface_geometry(m.vertices, m.faces, name="mm")
    grid = cp.Grid((-0.06,) * 3, (0.06,) * 3, (8, 8, 8))
    with pytest.raises(cp.GridError) as info:
        cp.cut_cells(grid, g)
    msg = str(info.value)
    assert "units" in msg and "scale=1e-3" in msg


def test_mm_sphere_enclosing_grid_hints_at_units(tmp_path):
    """Radius 50 read as metres encloses the 0.12 m grid: no facet in the box; must not pass as 'all fluid'."""
    icosphere(radius=50.0, centre=(0, 0, 0)).export(tmp_path / "sphere_mm.stl")
    g = cp.load_geometry(tmp_path / "sphere_mm.stl", scale=1.0)
    grid = cp.Grid((-0.06,) * 3, (0.06,) * 3, (8, 8, 8))
    with pytest.raises(cp.GridError) as info:
        cp.cut_cells(grid, g)
    assert "units" in str(info.value) and "scale=1e-3" in str(info.value)


def test_geometry_outside_grid():
    m = icosphere(radius=0.01, subdivisions=1, centre=(1.0, 1.0, 1.0))
    g = cp.surface_geometry(m.vertices, m.faces)
    grid = cp.Grid((-0.06,) * 3, (0.06,) * 3, (8, 8, 8))
    with pytest.raises(cp.GridError, match="misses the grid"):
        cp.cut_cells(grid, g)


def test_grid_inside_or_outside_the_geometry_without_a_facet():
    """No facet in the grid box: say whether the grid lies inside the geometry, and 'misses' only when outside."""
    grid = cp.Grid((-0.3, -0.3, -0.1), (0.3, 0.3, 0.1), (6, 6, 2))
    big = icosphere(radius=2.0, subdivisions=2, centre=(0, 0, 0))
    for fluid, state in (("inside", "all fluid"), ("outside", "all solid")):
        with pytest.raises(cp.GridError) as info:
            cp.cut_cells(grid, cp.surface_geometry(big.vertices, big.faces, fluid=fluid))
        msg = str(info.value)
        assert "inside the geometry" in msg and state in msg and "misses" not in msg, msg
    torus = trimesh.creation.torus(major_radius=1.0, minor_radius=0.2)  # the grid sits in its hole
    with pytest.raises(cp.GridError) as info:
        cp.cut_cells(grid, cp.surface_geometry(torus.vertices, torus.faces))
    msg = str(info.value)
    assert "outside the geometry" in msg and "misses the grid" in msg and "all solid" in msg, msg


def test_sub_round_off_sphere_says_no_fluid():
    """A sphere so small that kappa snaps to 0 (radius 1e-7 m in 1 cm cells): no-fluid error with a units hint."""
    m = icosphere(radius=1e-7, centre=(0.003, 0.003, 0.003))
    g = cp.surface_geometry(m.vertices, m.faces)
    grid = cp.Grid((-0.04,) * 3, (0.04,) * 3, (8, 8, 8))
    with pytest.raises(cp.GridError) as info:
        cp.cut_cells(grid, g)
    assert "fills only 0 cell volumes" in str(info.value) and "units" in str(info.value)


def test_tiny_sphere_says_no_fluid():
    m = icosphere(radius=1e-6, centre=(0.003, 0.003, 0.003))
    g = cp.surface_geometry(m.vertices, m.faces)
    grid = cp.Grid((-0.04,) * 3, (0.04,) * 3, (8, 8, 8))
    with pytest.raises(cp.GridError) as info:
        cp.cut_cells(grid, g)
    msg = str(info.value)
    assert "fills only 4.05e-12 cell volumes" in msg and "units" in msg, msg
    assert "size (2e-06, 2e-06, 2e-06) m" in msg and "cells are (0.01, 0.01, 0.01) m" in msg, msg


# ----------------------------------------------------------------------------- combine and transform

def test_combine_vessel_and_obstacle(tmp_path):
    vessel_mesh = trimesh.creation.box(extents=(0.2, 0.2, 0.2))
    ball_mesh = icosphere(radius=0.05, centre=(0.01, -0.02, 0.015))
    vessel_mesh.export(tmp_path / "vessel.stl", file_type="stl_ascii")
    ball_mesh.export(tmp_path / "ball.stl", file_type="stl_ascii")
    v = cp.load_geometry(tmp_path / "vessel.stl")
    b = cp.load_geometry(tmp_path / "ball.stl", fluid="outside")

    for g in (v + b, cp.combine(v, b)):
        assert g.n_facets == v.n_facets + b.n_facets
        assert rel(g.enclosed_fluid_volume, vessel_mesh.volume - ball_mesh.volume) < 1e-12
        assert rel(g.area, vessel_mesh.area + ball_mesh.area) < 1e-12
        assert g.fluid_at_infinity == 0.0
        assert g.parts == (cp.Part("vessel", "inside", slice(0, 12)),
                           cp.Part("ball", "outside", slice(12, 12 + b.n_facets)))
        assert g.tag_names == ("vessel", "ball")
        assert np.all(g.facet_tag[:12] == 0) and np.all(g.facet_tag[12:] == 1)
        fv = g.facet_vertices  # the ball's vertex numbers are shifted past the vessel's 8 corners
        np.testing.assert_array_equal(fv[:12], v.facet_vertices)
        np.testing.assert_array_equal(fv[12:] - 8, b.facet_vertices)
        assert_closed_vertices(g)

    grid = cp.Grid((-0.1,) * 3, (0.1,) * 3, (10, 10, 10))
    cc = cp.cut_cells(grid, v + b)
    assert rel(cc.volume_fraction.sum() * grid.cell_volume, vessel_mesh.volume - ball_mesh.volume) < 1e-10

    obstacles = b + b.transformed(np.block([[np.eye(3), np.array([[0.3], [0], [0]])], [np.zeros((1, 3)), 1]]))
    assert obstacles.fluid_at_infinity == 1.0
    assert obstacles.tag_names == ("ball",)
    assert [p.fluid for p in obstacles.parts] == ["outside", "outside"]
    assert rel(obstacles.enclosed_fluid_volume, -2 * ball_mesh.volume) < 1e-12

    with pytest.raises(cp.GeometryError):
        cp.combine()


def test_combine_keeps_gmsh_tags():
    cyl = cp.load_geometry(GEOMETRIES / "cylinder.geo", mesh_size=0.04)
    ball_mesh = icosphere(radius=0.02, subdivisions=1, centre=(0, 0, 0.2))
    ball = cp.surface_geometry(ball_mesh.vertices, ball_mesh.faces, fluid="outside", name="ball")
    g = cyl + ball
    assert g.tag_names == cyl.tag_names + ("ball",)
    np.testing.assert_array_equal(g.facet_tag[:cyl.n_facets], cyl.facet_tag)
    assert np.all(g.facet_tag[cyl.n_facets:] == len(cyl.tag_names))
    assert rel(g.enclosed_fluid_volume, cyl.enclosed_fluid_volume - ball_mesh.volume) < 1e-12


def test_transformed_keeps_volume_and_area():
    m = icosphere()
    g = cp.surface_geometry(m.vertices, m.faces)
    axis = np.array([1.0, 2.0, 3.0]) / math.sqrt(14.0)
    rot = trimesh.transformations.rotation_matrix(0.7, axis)
    rot[:3, 3] = [0.3, -0.1, 2.0]
    t = g.transformed(rot)
    assert rel(t.enclosed_fluid_volume, g.enclosed_fluid_volume) < 1e-12
    assert rel(t.area, g.area) < 1e-12
    assert t.n_facets == g.n_facets
    assert_consistent(t)
    centre = rot[:3, :3] @ m.vertices.mean(axis=0) + rot[:3, 3]
    assert np.all(outward_dots(t, centre) > 0)
    np.testing.assert_allclose(t.normals, g.normals @ rot[:3, :3].T, atol=1e-12)
    np.testing.assert_array_equal(t.facet_vertices, g.facet_vertices)

    o = cp.surface_geometry(m.vertices, m.faces, fluid="outside").transformed(rot)
    assert rel(o.enclosed_fluid_volume, -g.enclosed_fluid_volume) < 1e-12
    assert np.all(outward_dots(o, centre) < 0)

    mirror = np.diag([-1.0, 1.0, 1.0, 1.0])
    with pytest.raises(cp.GeometryError, match="orientation"):
        g.transformed(mirror)

    doubled = rot.copy()
    doubled[:3, :3] *= 2.0  # uniform scale: allowed
    assert rel(g.transformed(doubled).enclosed_fluid_volume, 8 * g.enclosed_fluid_volume) < 1e-12
    shear = np.eye(4)
    shear[0, 1] = 0.1
    for bad in (np.diag([1.0, 2.0, 1.0, 1.0]), shear, rot @ np.diag([1.0, 1.0, 1.0 + 1e-6, 1.0])):
        with pytest.raises(cp.GeometryError, match="uniform"):
            g.transformed(bad)
    with pytest.raises(cp.GeometryError, match="4x4"):
        g.transformed(np.eye(3))
