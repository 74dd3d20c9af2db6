"""End-to-end checks of the geometry loader: STL/OBJ/PLY (trimesh), gmsh CAD, meshio meshes, bad input.

Every test writes its own small files to ``tmp_path`` and asserts numbers (volumes, areas,
normals, facet counts, tags, error messages).  Known bugs are strict xfails, so they turn
into failures as soon as the library is fixed and the mark can go.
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


def assert_closed_neighbors(geom):
    """Every facet of a closed surface has three edge neighbours, and the relation is symmetric."""
    nb = geom.facet_neighbors
    assert nb.shape == (geom.n_facets, 3)
    assert np.all(nb >= 0)
    for f in range(geom.n_facets):
        for g in nb[f]:
            assert f in nb[g]


def open_edge_count(faces):
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    return int((counts == 1).sum())


def gmsh_session():
    import gmsh

    gmsh.initialize(readConfigFiles=False)
    gmsh.option.setNumber("General.Terminal", 0)
    return gmsh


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
    assert_closed_neighbors(g)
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


@pytest.mark.xfail(strict=True, reason="BUG: dropping a degenerate facet leaves -1 in facet_neighbors of its three "
                   "neighbours (the T-junction is not re-linked), so cut_cells counts two wall sheets in a cell "
                   "of a plain closed box")
def test_degenerate_facet_drop_keeps_surface_connected():
    V, F = box_with_exact_degenerate_facet()
    g = cp.surface_geometry(V, F)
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


@pytest.mark.xfail(strict=True, reason="BUG: a facet with a repeated vertex index (a, b, b) is not dropped before the "
                   "closedness check; the loader rejects a closed mesh with '1 open (boundary) edges'")
def test_repeated_vertex_facet_is_dropped():
    m = icosphere()
    a, b = m.faces[0, 0], m.faces[0, 1]
    F = np.vstack([m.faces, [[a, b, b]]])
    g = cp.surface_geometry(m.vertices, F)
    assert g.n_facets == len(m.faces)
    assert rel(g.enclosed_fluid_volume, m.volume) < 1e-12


@pytest.mark.xfail(strict=True, reason="BUG: fix_normals(multibody=True) turns a correctly inward cavity outward: "
                   "a solid-with-void file gets V_outer + V_inner, and cut_cells then reports 'bodies overlap'")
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
    assert_closed_neighbors(g)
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
        assert_closed_neighbors(g)
        assert np.all(outward_dots(g, (0.25, 0.3, 0.35)) > 0)
        assert g.tag_names == ("b",)  # no physical groups: the part name
    gs = cp.load_geometry(path, scale=1e-3, fluid="outside")
    assert rel(gs.enclosed_fluid_volume, -0.006 * 1e-9) < 1e-9


@pytest.mark.xfail(strict=True, reason="BUG: load_geometry on a gmsh format calls gmsh.initialize()/finalize() "
                   "unconditionally and so destroys a gmsh session the caller already has open")
def test_gmsh_loader_leaves_callers_session_alone(tmp_path):
    path = tmp_path / "b.step"
    _write_occ_box(path)
    gmsh = gmsh_session()
    try:
        gmsh.model.add("mine")
        gmsh.model.occ.addSphere(0, 0, 0, 1)
        gmsh.model.occ.synchronize()
        cp.load_geometry(path)
        assert gmsh.isInitialized()
        assert gmsh.model.getEntities(3) == [(3, 1)]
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
    assert_closed_neighbors(g)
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
    assert_closed_neighbors(g)
    assert np.all(outward_dots(g, (0.1, 0.1, 0.1)) > 0)


def test_gmsh_volume_mesh_with_physical_volume(tmp_path):
    gmsh = gmsh_session()
    try:
        gmsh.model.add("b")
        gmsh.model.occ.addBox(0, 0, 0, 0.3, 0.2, 0.1)
        gmsh.model.occ.synchronize()
        gmsh.option.setNumber("Mesh.MeshSizeMax", 0.1)
        gmsh.model.mesh.generate(3)
        gmsh.model.addPhysicalGroup(3, [1], name="fluid")  # only tetrahedra are saved
        gmsh.write(str(tmp_path / "b.msh"))
    finally:
        gmsh.finalize()
    g = cp.load_geometry(tmp_path / "b.msh")
    assert rel(g.enclosed_fluid_volume, 0.006) < 1e-12
    assert rel(g.area, 0.22) < 1e-12
    assert_closed_neighbors(g)


@pytest.mark.xfail(strict=True, reason="BUG: _read_meshio adds both the triangle blocks and the tetrahedra's boundary, "
                   "so a volume mesh that also stores its boundary triangles (gmsh's default .msh) has every "
                   "boundary facet twice: 'edges shared by more than two facets'")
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


@pytest.mark.xfail(strict=True, reason="BUG: _read_meshio removes internal faces per hexahedron block, so hexes split "
                   "over two blocks (two gmsh volumes) keep their interface quads: 'more than two facets'")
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
    g = cp.load_geometry(tmp_path / "hex2.msh")
    assert rel(g.enclosed_fluid_volume, 0.2 ** 3) < 1e-12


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
    _raises(tmp_path / "edge.stl", "1 edges shared by more than two facets", "non-manifold")

    m = icosphere()
    dup = np.vstack([m.faces, m.faces[:1]])
    trimesh.Trimesh(m.vertices, dup, process=False).export(tmp_path / "dup.stl")
    _raises(tmp_path / "dup.stl", "3 edges shared by more than two facets")


def test_bad_arguments(tmp_path):
    icosphere().export(tmp_path / "s.stl")
    _raises(tmp_path / "s.stl", "fluid", "'sideways'", fluid="sideways")
    for bad in (-1, 0.0, float("nan"), float("inf")):
        _raises(tmp_path / "s.stl", "scale", scale=bad)


@pytest.mark.xfail(strict=True, reason="a non-numeric scale (e.g. the string '1e-3') escapes as a raw numpy TypeError")
def test_string_scale(tmp_path):
    icosphere().export(tmp_path / "s.stl")
    _raises(tmp_path / "s.stl", "scale", scale="1e-3")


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


@pytest.mark.xfail(strict=True, reason="BUG: meshio calls sys.exit(1) on an unreadable .msh/.vtu/.vtk; load_geometry "
                   "only catches Exception, so SystemExit ends the caller's program")
@pytest.mark.parametrize("fname", ["text.msh", "text.vtu"])
def test_garbage_meshio_files(tmp_path, fname):
    (tmp_path / fname).write_bytes(b"hello\n")
    try:
        _raises(tmp_path / fname, fname)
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


def test_sub_round_off_sphere_says_no_fluid():
    """A sphere so small that kappa snaps to 0 (radius 1e-7 m in 1 cm cells): no-fluid error with a units hint."""
    m = icosphere(radius=1e-7, centre=(0.003, 0.003, 0.003))
    g = cp.surface_geometry(m.vertices, m.faces)
    grid = cp.Grid((-0.04,) * 3, (0.04,) * 3, (8, 8, 8))
    with pytest.raises(cp.GridError) as info:
        cp.cut_cells(grid, g)
    assert "holds fluid" in str(info.value) and "units" in str(info.value)


@pytest.mark.xfail(strict=True, reason="BUG: a 1e-6 m sphere in 1 cm cells returns a CutCells with one cell of "
                   "kappa 4e-12 (a 'cut', sealed, unmergeable cell) and no error; the no-fluid/units check only "
                   "fires when kappa is below the 1e-13 snap")
def test_tiny_sphere_says_no_fluid():
    m = icosphere(radius=1e-6, centre=(0.003, 0.003, 0.003))
    g = cp.surface_geometry(m.vertices, m.faces)
    grid = cp.Grid((-0.04,) * 3, (0.04,) * 3, (8, 8, 8))
    with pytest.raises(cp.CutCellPicError) as info:
        cp.cut_cells(grid, g)
    assert "fluid" in str(info.value) and "units" in str(info.value)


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
        nb = g.facet_neighbors
        assert np.all(nb[:12] < 12) and np.all(nb[12:] >= 12)  # neighbours shifted with their part
        np.testing.assert_array_equal(nb[12:] - 12, b.facet_neighbors)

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
    np.testing.assert_array_equal(t.facet_neighbors, g.facet_neighbors)

    o = cp.surface_geometry(m.vertices, m.faces, fluid="outside").transformed(rot)
    assert rel(o.enclosed_fluid_volume, -g.enclosed_fluid_volume) < 1e-12
    assert np.all(outward_dots(o, centre) < 0)

    mirror = np.diag([-1.0, 1.0, 1.0, 1.0])
    with pytest.raises(cp.GeometryError, match="orientation"):
        g.transformed(mirror)
