"""Cut-cell fractions: exact sums, per-cell closure, degenerate placements, thin walls, oracles.

References: the polyhedron's own volume and area (trimesh), trimesh's plane slicing with caps
(an independent boolean of the surface with the box or one cell), and extruded polygons whose
clipped volume is area × length.
"""

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

import cutcell_pic as cp

RNG = np.random.default_rng(20261213)


def random_rigid(rng, shift_scale=0.01):
    m = np.eye(4)
    m[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    m[:3, 3] = rng.uniform(-shift_scale, shift_scale, 3)
    return m


def mesh_geometry(mesh, fluid="inside", name="body"):
    return cp.surface_geometry(mesh.vertices, mesh.faces, fluid=fluid, name=name)


def clip_to_box(mesh, lo, hi, cap=True):
    """trimesh's own plane slicing (with caps): the independent reference for clipped volume/area."""
    for d in range(3):
        for point, normal in ((lo, np.eye(3)[d]), (hi, -np.eye(3)[d])):
            mesh = mesh.slice_plane(np.asarray(point, float), normal, cap=cap)
            if len(mesh.faces) == 0:
                return mesh
    return mesh


def convex_clip_volume(mesh, lo, hi):
    """Volume of a convex mesh ∩ box as an intersection of half-spaces (scipy/qhull)."""
    from scipy.spatial import ConvexHull, HalfspaceIntersection

    halfspaces = [np.append(n, -n @ tri[0]) for tri, n in zip(mesh.triangles, mesh.face_normals)]
    for d in range(3):
        e = np.eye(3)[d]
        halfspaces += [np.append(-e, lo[d]), np.append(e, -hi[d])]
    interior = np.clip(mesh.centroid, np.asarray(lo) + 1e-3, np.asarray(hi) - 1e-3)
    return ConvexHull(HalfspaceIntersection(np.array(halfspaces), interior).intersections).volume


def assert_exact_invariants(cells, volume, area, rtol=1e-12):
    h = np.asarray(cells.grid.spacing)
    total = cells.fluid_volume.sum()
    assert abs(total - volume) <= rtol * abs(volume), (total, volume)
    assert abs(cells.wall_area.sum() - area) <= rtol * area, (cells.wall_area.sum(), area)
    assert np.abs(cells.closure_residual()).max() <= 1e-12 * h.min() ** 2
    assert cells.volume_fraction.min() >= 0.0 and cells.volume_fraction.max() <= 1.0
    for a in cells.area_fraction:
        assert a.min() >= 0.0 and a.max() <= 1.0


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_rotated_sphere_inside_grid_is_exact(seed):
    rng = np.random.default_rng(seed)
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=0.4)
    mesh.apply_transform(random_rigid(rng, 0.05))
    geom = mesh_geometry(mesh)
    grid = cp.Grid((-0.5, -0.5, -0.5), (0.5, 0.5, 0.5), (13, 11, 9))
    cells = cp.cut_cells(grid, geom)
    assert_exact_invariants(cells, mesh.volume, mesh.area)
    assert cells.axis_volume_mismatch < 1e-12


@pytest.mark.parametrize("seed", [4, 5])
def test_rotated_box_leaving_the_grid_matches_trimesh_clip(seed):
    rng = np.random.default_rng(seed)
    mesh = trimesh.creation.box(extents=(0.9, 0.5, 0.7))
    mesh.apply_transform(random_rigid(rng, 0.1))
    lo, hi = np.array([-0.3, -0.35, -0.25]), np.array([0.35, 0.3, 0.3])  # cuts through the box
    grid = cp.Grid(lo, hi, (10, 12, 7))
    cells = cp.cut_cells(grid, mesh_geometry(mesh))
    clipped = clip_to_box(mesh, lo, hi)
    inside_area = clip_to_box(mesh, lo, hi, cap=False).area
    convex = convex_clip_volume(mesh, lo, hi)  # a second, independent reference (qhull)
    assert abs(clipped.volume - convex) <= 1e-12 * convex
    assert_exact_invariants(cells, convex, inside_area)


def test_obstacle_torus_in_a_box_vessel():
    rng = np.random.default_rng(7)
    torus = trimesh.creation.torus(major_radius=0.25, minor_radius=0.08, major_sections=40, minor_sections=16)
    torus.apply_transform(random_rigid(rng, 0.03))
    vessel = trimesh.creation.box(extents=(0.9, 0.9, 0.9))
    vessel.apply_transform(random_rigid(rng, 0.01))
    geom = mesh_geometry(vessel, name="vessel") + mesh_geometry(torus, fluid="outside", name="torus")
    grid = cp.Grid((-0.8,) * 3, (0.8,) * 3, (16, 16, 16))
    cells = cp.cut_cells(grid, geom)
    assert_exact_invariants(cells, vessel.volume - torus.volume, vessel.area + torus.area)


def test_extruded_obstacle_through_a_one_cell_slab():
    """A faceted cylinder along z through a slab one cell thick: clipped volume = polygon area × thickness."""
    radius, n_sides, thickness = 0.05, 48, 0.01
    cyl = trimesh.creation.cylinder(radius=radius, height=0.1, sections=n_sides)
    cyl.apply_translation([0.2, 0.205, 0.0])
    grid = cp.Grid((0.0, 0.0, -0.5 * thickness), (2.2, 0.41, 0.5 * thickness), (110, 21, 1))
    cells = cp.cut_cells(grid, mesh_geometry(cyl, fluid="outside", name="cylinder"))
    polygon_area = 0.5 * n_sides * radius ** 2 * np.sin(2 * np.pi / n_sides)
    perimeter = 2 * n_sides * radius * np.sin(np.pi / n_sides)
    box_volume = 2.2 * 0.41 * thickness
    assert_exact_invariants(cells, box_volume - polygon_area * thickness, perimeter * thickness)
    # the slab's z-faces are open exactly where the fluid is: aperture = κ in a one-cell slab
    np.testing.assert_allclose(cells.area_fraction[2][:, :, 0], cells.volume_fraction[:, :, 0], atol=1e-12)


def test_cells_against_per_cell_boolean_oracle():
    """κ, fluid centroid and wall area of individual cut cells against trimesh's cell-box slicing."""
    rng = np.random.default_rng(11)
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=0.37)
    mesh.apply_transform(random_rigid(rng, 0.05))
    grid = cp.Grid((-0.5,) * 3, (0.5,) * 3, (7, 8, 6))
    cells = cp.cut_cells(grid, mesh_geometry(mesh))
    cut = np.argwhere(cells.cell_type == cp.CUT)
    planes = [grid.node_coordinates(d) for d in range(3)]
    for i, j, k in cut[rng.choice(len(cut), 12, replace=False)]:
        lo = np.array([planes[0][i], planes[1][j], planes[2][k]])
        hi = np.array([planes[0][i + 1], planes[1][j + 1], planes[2][k + 1]])
        piece = clip_to_box(mesh, lo, hi)
        assert abs(cells.fluid_volume[i, j, k] - piece.volume) <= 1e-12 * grid.cell_volume
        np.testing.assert_allclose(cells.fluid_centroid[i, j, k], piece.center_mass, atol=1e-11)
        wall = clip_to_box(mesh, lo, hi, cap=False)
        assert abs(cells.wall_area[i, j, k] - wall.area) <= 1e-12 * grid.face_areas[0]


def test_grid_aligned_box_gives_exact_zero_or_one():
    grid = cp.Grid((0.0, 0.0, 0.0), (1.0, 0.7, 0.5), (10, 7, 5))
    planes = [grid.node_coordinates(d) for d in range(3)]
    lo = [planes[0][2], planes[1][1], planes[2][0]]  # one box face on the grid boundary
    hi = [planes[0][7], planes[1][6], planes[2][3]]
    box = trimesh.creation.box(bounds=[lo, hi])
    cells = cp.cut_cells(grid, mesh_geometry(box))
    assert set(np.unique(cells.volume_fraction)) == {0.0, 1.0}
    for a in cells.area_fraction:
        assert set(np.unique(a)) <= {0.0, 1.0}
    assert cells.volume_fraction[2:7, 1:6, 0:3].all() and cells.volume_fraction.sum() == 5 * 5 * 3
    # walls on grid planes close the face between fluid and solid, and sit in the fluid cell
    assert cells.area_fraction[0][7, 3, 1] == 0.0 and cells.area_fraction[0][6, 3, 1] == 1.0
    assert cells.wall_area[6, 3, 1] > 0 and cells.wall_area[7, 3, 1] == 0
    np.testing.assert_allclose(cells.wall_normal[6, 3, 1], [1, 0, 0], atol=1e-12)
    assert np.abs(cells.closure_residual()).max() <= 1e-12 * 0.1 ** 2


def test_facets_on_planes_and_vertices_on_nodes_match_a_tiny_shift():
    """An octahedron with every vertex on a grid node (faces through nodes, edges along grid lines)."""
    grid = cp.Grid((-1.0, -1.0, -1.0), (1.0, 1.0, 1.0), (8, 8, 8))
    octa = trimesh.Trimesh(vertices=[[0.5, 0, 0], [-0.5, 0, 0], [0, 0.5, 0], [0, -0.5, 0], [0, 0, 0.75], [0, 0, -0.5]],
                           faces=[[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])
    octa.fix_normals()
    exact = cp.cut_cells(grid, mesh_geometry(octa))
    shift = 1e-9 * grid.spacing[0]
    moved = cp.cut_cells(grid, mesh_geometry(octa).transformed(_translation([shift, -0.7 * shift, 0.3 * shift])))
    assert_exact_invariants(exact, octa.volume, octa.area)
    assert abs(moved.fluid_volume.sum() - exact.fluid_volume.sum()) <= 1e-12 * octa.volume
    np.testing.assert_allclose(moved.volume_fraction, exact.volume_fraction, atol=1e-7)
    for a, b in zip(moved.area_fraction, exact.area_fraction):
        np.testing.assert_allclose(a, b, atol=1e-7)
    np.testing.assert_allclose(moved.wall_area, exact.wall_area, atol=1e-7 * grid.face_areas[0])


def test_thin_plate_keeps_its_volume_and_reports_both_walls():
    grid = cp.Grid((0.0, 0.0, 0.0), (1.0, 1.0, 1.0), (10, 10, 10))
    thickness = 0.03  # 0.3 cells
    plate = trimesh.creation.box(bounds=[[0.22, 0.21, 0.532], [0.78, 0.77, 0.532 + thickness]])
    plate.apply_transform(trimesh.transformations.rotation_matrix(0.05, [1, 0.3, 0], point=[0.5, 0.5, 0.5]))
    vessel = trimesh.creation.box(bounds=[[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]])
    geom = mesh_geometry(vessel, name="vessel") + mesh_geometry(plate, fluid="outside", name="plate")
    cells = cp.cut_cells(grid, geom)
    assert_exact_invariants(cells, 1.0 - plate.volume, vessel.area + plate.area)
    # cells in the plate's interior hold both faces of the plate: two sheets, opposite normals
    i, j = 5, 5
    k = int(np.argmax(cells.wall_sheets[i, j]))
    assert cells.wall_sheets[i, j, k] == 2
    normals = cp_normals(geom, cells.facets_of(i, j, k))
    assert normals[:, 2].max() > 0.99 and normals[:, 2].min() < -0.99
    # the plate (normal tilted by 0.05 rad) covers the cell's whole cross-section: two faces of h²/cos θ
    assert abs(cells.wall_area[i, j, k] - 2 * 0.01 / np.cos(0.05)) <= 1e-12 * 0.01
    assert abs(cells.volume_fraction[i, j, k] - (1 - thickness / (0.1 * np.cos(0.05)))) <= 1e-12
    facet_areas = cells.facet_area[cells.facet_ptr[(i * 10 + j) * 10 + k]:cells.facet_ptr[(i * 10 + j) * 10 + k + 1]]
    assert abs(facet_areas.sum() - cells.wall_area[i, j, k]) <= 1e-15
    assert np.linalg.norm(cells.wall_normal[i, j, k]) < 1e-6  # the two sides cancel in the mean normal


def test_narrow_gap_cells_are_cut_twice():
    grid = cp.Grid((0.0, 0.0, 0.0), (1.0, 1.0, 1.0), (8, 8, 8))
    left = trimesh.creation.box(bounds=[[0.05, 0.05, 0.05], [0.48, 0.95, 0.95]])
    right = trimesh.creation.box(bounds=[[0.52, 0.05, 0.05], [0.95, 0.95, 0.95]])
    vessel = trimesh.creation.box(bounds=[[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]])
    geom = mesh_geometry(vessel, name="vessel") + mesh_geometry(left, "outside", "left") + mesh_geometry(right, "outside", "right")
    cells = cp.cut_cells(grid, geom)
    assert_exact_invariants(cells, 1.0 - left.volume - right.volume, vessel.area + left.area + right.area)
    gap = cells.volume_fraction[3, 2:6, 2:6]  # the cell column holding x in [0.375, 0.5]: gap 0.48..0.5
    np.testing.assert_allclose(gap, (0.5 - 0.48) / 0.125, atol=1e-12)
    both = cells.wall_sheets[4, 2:6, 2:6]  # x in [0.5, 0.625] holds the right box's face only
    assert (both == 1).all()
    two = np.argwhere(cells.wall_sheets >= 2)
    assert len(two) == 0 or (cells.volume_fraction[tuple(two.T)] > 0).all()


def test_overlapping_bodies_are_an_error():
    grid = cp.Grid((-1.0,) * 3, (1.0,) * 3, (8, 8, 8))
    vessel = trimesh.creation.box(extents=(1.2, 1.2, 1.2))
    obstacle = trimesh.creation.icosphere(2, radius=0.3)
    obstacle.apply_translation([0.6, 0, 0])  # pokes through the vessel wall
    geom = mesh_geometry(vessel) + mesh_geometry(obstacle, fluid="outside", name="ball")
    with pytest.raises(cp.GeometryError, match="overlap"):
        cp.cut_cells(grid, geom)


def test_open_surface_built_by_hand_is_detected_by_the_axis_volumes():
    mesh = trimesh.creation.icosphere(2, radius=0.4)
    geom = mesh_geometry(mesh)
    keep = np.ones(geom.n_facets, bool)
    keep[17] = False
    holed = cp.Geometry(geom.triangles[keep], geom.normals[keep], geom.facet_vertices[keep], geom.facet_tag[keep],
                        geom.tag_names, geom.parts, geom.fluid_at_infinity)
    with pytest.raises(cp.GeometryError, match="not closed"):
        cp.cut_cells(cp.Grid((-0.5,) * 3, (0.5,) * 3, (6, 6, 6)), holed)


def test_geometry_missing_the_grid_and_wrong_units():
    sphere = mesh_geometry(trimesh.creation.icosphere(2, radius=0.1))
    with pytest.raises(cp.GridError, match="misses the grid"):
        cp.cut_cells(cp.Grid((1.0, 1.0, 1.0), (2.0, 2.0, 2.0), (4, 4, 4)), sphere)
    tiny = mesh_geometry(trimesh.creation.icosphere(2, radius=1e-5))
    with pytest.raises(cp.GridError, match="units"):
        cp.cut_cells(cp.Grid((-0.5,) * 3, (0.5,) * 3, (4, 4, 4)), tiny)
    huge = mesh_geometry(trimesh.creation.icosphere(2, radius=100.0))  # in mm, read as metres
    with pytest.raises(cp.GridError, match="scale=1e-3"):
        cp.cut_cells(cp.Grid((-0.5,) * 3, (0.5,) * 3, (4, 4, 4)), huge)


def test_small_cells_are_merged_into_a_neighbour_across_an_open_face():
    rng = np.random.default_rng(3)
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=0.41)
    mesh.apply_transform(random_rigid(rng, 0.02))
    grid = cp.Grid((-0.5,) * 3, (0.5,) * 3, (12, 12, 12))
    cells = cp.cut_cells(grid, mesh_geometry(mesh), small_cell_threshold=0.5)
    kappa = cells.volume_fraction.ravel()
    target = cells.merge_target.ravel()
    small = (kappa > 0) & (kappa < 0.5)
    assert small.sum() > 20
    assert (target[kappa == 0] == -1).all()
    assert (target[kappa >= 0.5] == np.flatnonzero(kappa >= 0.5)).all()
    assert (kappa[target[small]] >= 0.5).all()  # every group ends at a cell that stands alone
    assert abs(cells.merged_volume.sum() - cells.fluid_volume.sum()) <= 1e-12 * cells.fluid_volume.sum()
    assert (cells.merged_volume.ravel()[target[small]] >= 0.5 * grid.cell_volume).all()
    # direct merges go through an open face of the small cell
    shape = grid.shape
    for c in np.flatnonzero(small)[:50]:
        t = target[c]
        a, b = np.array(np.unravel_index(c, shape)), np.array(np.unravel_index(t, shape))
        if np.abs(a - b).sum() == 1 and kappa[t] >= 0.5:
            d = int(np.argmax(np.abs(a - b)))
            face = list(a)
            face[d] = max(a[d], b[d])
            assert cells.area_fraction[d][tuple(face)] > 0
    assert "small cells" in cells.report


def test_staircase_agrees_with_cut_cells_on_regular_and_covered_cells_and_converges():
    rng = np.random.default_rng(5)
    mesh = trimesh.creation.icosphere(subdivisions=4, radius=0.4)
    mesh.apply_transform(random_rigid(rng, 0.03))
    geom = mesh_geometry(mesh)
    errors = []
    for n in (8, 16, 32):
        grid = cp.Grid((-0.5,) * 3, (0.5,) * 3, (n, n, n))
        exact = cp.cut_cells(grid, geom)
        stair = cp.staircase_cells(grid, geom)
        assert (stair.volume_fraction[exact.cell_type == cp.REGULAR] == 1).all()
        assert (stair.volume_fraction[exact.cell_type == cp.COVERED] == 0).all()
        assert np.abs(stair.closure_residual()).max() <= 1e-12 * grid.spacing[0] ** 2
        errors.append(abs(stair.fluid_volume.sum() / mesh.volume - 1))
    assert errors[-1] < 0.03 and errors[-1] < errors[0]


def cp_normals(geom, facets):
    return geom.normals[facets]


def _translation(v):
    m = np.eye(4)
    m[:3, 3] = v
    return m


@pytest.mark.parametrize("fluid", ["inside", "outside"])
def test_staircase_geometry_cuts_into_the_staircase_cells(fluid):
    """The staircase surface (cell faces between centre-in and centre-out cells), cut like any
    surface, gives exactly the fractions of `staircase_cells` (0 or 1, the same open faces) and
    the same wall areas; every facet lies on a grid plane, and its tag is an original facet's."""
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=0.3)
    mesh.apply_transform(random_rigid(np.random.default_rng(7), 0.03))
    geom = cp.surface_geometry(mesh.vertices, mesh.faces, fluid=fluid)
    grid = cp.Grid((-0.43, -0.41, -0.37), (0.39, 0.45, 0.42), (17, 19, 15))
    stair, parent = cp.staircase_geometry(grid, geom)
    exact = cp.cut_cells(grid, stair)
    reference = cp.staircase_cells(grid, geom)
    assert np.array_equal(exact.volume_fraction, reference.volume_fraction)
    for d in range(3):
        assert np.array_equal(exact.area_fraction[d], reference.area_fraction[d])
    assert np.allclose(exact.wall_area, reference.wall_area, rtol=1e-13, atol=0)
    on_plane = [np.isin(stair.triangles[:, :, d], grid.node_coordinates(d)).all(axis=1) for d in range(3)]
    assert np.all(on_plane[0] | on_plane[1] | on_plane[2])
    assert parent.shape == (stair.n_facets,) and np.array_equal(stair.facet_tag, geom.facet_tag[parent])
