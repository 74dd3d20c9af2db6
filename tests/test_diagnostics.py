"""Control-volume force: synthetic fields whose momentum balance is known in closed form.

For F_i = −∮ Π_ij n_j dA with Π_ij = ρ u_i u_j + p δ_ij − μ (∂_j u_i + ∂_i u_j), fields that are
at most linear along the directions the MAC evaluation interpolates and at most quadratic along
those it differentiates give the exact integral to round-off:

* uniform pressure gradient p = p0 − G·x:            F = G V
* shear flow u_x = a y² + b z² (u_y = u_z = 0):       F = 2 μ (a + b) V e_x   (linear shear: F = 0)
* stagnation flow u = (c x, −c y, 0):                  F = −ρ c² (Ly Lz (x1² − x0²), Lx Lz (y1² − y0²), 0) / 2
"""

import numpy as np
import pytest
import trimesh

import cutcell_pic as cp
from cutcell_pic.diagnostics import control_volume_force, drag_coefficient

RHO, MU = 1.3, 0.07


def box_solver(shape=(10, 16, 6), hi=(1.0, 0.8, 0.6), periodic_z=False, gravity=(0.0, 0.0, 0.0), obstacle=None):
    """A closed box (walls on the grid box faces; z open and periodic if asked), optionally with an obstacle."""
    grid = cp.Grid((0.0, 0.0, 0.0), hi, shape)
    ext = np.array(hi, dtype=float)
    if periodic_z:
        ext[2] *= 3.0
    vessel = trimesh.creation.box(extents=ext)
    vessel.apply_translation(0.5 * np.array(hi))
    parts = [cp.surface_geometry(vessel.vertices, vessel.faces, fluid="inside", name="vessel")]
    if obstacle is not None:
        parts.append(cp.surface_geometry(obstacle.vertices, obstacle.faces, fluid="outside", name="obstacle"))
    geom = cp.combine(*parts) if len(parts) > 1 else parts[0]
    cells = cp.cut_cells(grid, geom)
    return cp.GasSolver(cells, geom, cp.GasProperties(density=RHO, viscosity=MU), gravity=gravity,
                        periodic=("z",) if periodic_z else ())


def face_points(grid, d):
    c = [grid.cell_centers(a) for a in range(3)]
    c[d] = grid.node_coordinates(d)
    return np.meshgrid(*c, indexing="ij")


def set_fields(solver, state, velocity, pressure):
    """velocity(d, x, y, z) on the d-faces, pressure(x, y, z) at the cell centres."""
    for d in range(3):
        state.u[d][...] = velocity(d, *face_points(solver.grid, d))
    state.p[...] = pressure(*np.meshgrid(*(solver.grid.cell_centers(a) for a in range(3)), indexing="ij"))


def snapped_box(lo_idx, hi_idx, solver):
    h = np.asarray(solver.grid.spacing)
    return np.asarray(lo_idx) * h, np.asarray(hi_idx) * h


LO_IDX, HI_IDX = (2, 3, 1), (7, 12, 4)


@pytest.fixture(scope="module")
def closed():
    return box_solver()


def test_uniform_pressure_gradient(closed):
    s = closed
    state = s.initial_state()
    G = np.array([3.0, -1.5, 0.25])
    set_fields(s, state, lambda d, x, y, z: 0.0 * x, lambda x, y, z: 11.0 - G[0] * x - G[1] * y - G[2] * z)
    lo, hi = snapped_box(LO_IDX, HI_IDX, s)
    volume = np.prod(hi - lo)
    f = control_volume_force(s, state, lo, hi)
    np.testing.assert_allclose(f, G * volume, rtol=1e-12, atol=1e-14)


def test_shear_flows(closed):
    s = closed
    state = s.initial_state()
    lo, hi = snapped_box(LO_IDX, HI_IDX, s)
    volume = np.prod(hi - lo)
    # linear shear: momentum and viscous fluxes through opposite faces cancel
    set_fields(s, state, lambda d, x, y, z: (0.4 + 2.0 * y) * (d == 0), lambda x, y, z: 0.0 * x)
    np.testing.assert_allclose(control_volume_force(s, state, lo, hi), 0.0, atol=1e-14)
    a, b = 1.7, -0.6
    set_fields(s, state, lambda d, x, y, z: (0.4 + a * y ** 2 + b * z ** 2) * (d == 0), lambda x, y, z: 0.0 * x)
    f = control_volume_force(s, state, lo, hi)
    np.testing.assert_allclose(f, [2.0 * MU * (a + b) * volume, 0.0, 0.0], rtol=1e-11, atol=1e-14)


def test_stagnation_flow_momentum_flux(closed):
    s = closed
    state = s.initial_state()
    c = 0.8
    set_fields(s, state, lambda d, x, y, z: c * x * (d == 0) - c * y * (d == 1), lambda x, y, z: 0.0 * x)
    lo, hi = snapped_box(LO_IDX, HI_IDX, s)
    L = hi - lo
    expected = -0.5 * RHO * c ** 2 * np.array([L[1] * L[2] * (hi[0] ** 2 - lo[0] ** 2),
                                                L[0] * L[2] * (hi[1] ** 2 - lo[1] ** 2), 0.0])
    np.testing.assert_allclose(control_volume_force(s, state, lo, hi), expected, rtol=1e-12, atol=1e-14)


def test_superposition_and_snapping(closed):
    s = closed
    state = s.initial_state()
    c, a, G = 0.8, 1.7, np.array([3.0, -1.5, 0.0])

    def vel(d, x, y, z):
        return (c * x + a * z ** 2) * (d == 0) - c * y * (d == 1)

    set_fields(s, state, vel, lambda x, y, z: 5.0 - G[0] * x - G[1] * y)
    lo, hi = snapped_box(LO_IDX, HI_IDX, s)
    L = hi - lo
    volume = np.prod(L)
    # the cross term 2 ρ c x · a z² in ρ u_x² cancels between the x-faces only on average; u_x u_z
    # is zero, and u_x u_y picks up −ρ c y a z²: the y-faces give ρ c a Ly ∫z² over the face
    z2 = np.sum(s.grid.cell_centers(2)[LO_IDX[2]:HI_IDX[2]] ** 2) * s.grid.spacing[2]
    expected = G * volume + np.array([2.0 * MU * a * volume, 0.0, 0.0])
    expected += -0.5 * RHO * c ** 2 * np.array([L[1] * L[2] * (hi[0] ** 2 - lo[0] ** 2),
                                                 L[0] * L[2] * (hi[1] ** 2 - lo[1] ** 2), 0.0])
    expected[0] += -RHO * 2 * c * a * L[1] * (hi[0] - lo[0]) * z2 + RHO * c * a * L[1] * (hi[0] - lo[0]) * z2
    f = control_volume_force(s, state, lo, hi)
    np.testing.assert_allclose(f, expected, rtol=1e-11, atol=1e-13)
    # corners up to (not including) half a spacing off the grid planes snap to the same box
    h = np.asarray(s.grid.spacing)
    np.testing.assert_array_equal(control_volume_force(s, state, lo + 0.4 * h, hi - 0.3 * h), f)


def test_periodic_slab_has_no_control_surface_across_it():
    s = box_solver(shape=(12, 10, 1), hi=(1.2, 1.0, 0.1), periodic_z=True)
    state = s.initial_state()
    c = 0.5
    set_fields(s, state, lambda d, x, y, z: c * x * (d == 0) - c * y * (d == 1), lambda x, y, z: 2.0 - x)
    lo, hi = np.array([0.2, 0.3, 0.0]), np.array([0.9, 0.7, 0.1])
    L = hi - lo
    expected = np.array([np.prod(L), 0.0, 0.0])  # pressure gradient 1 along x: G V
    expected += -0.5 * RHO * c ** 2 * np.array([L[1] * L[2] * (hi[0] ** 2 - lo[0] ** 2),
                                                 L[0] * L[2] * (hi[1] ** 2 - lo[1] ** 2), 0.0])
    np.testing.assert_allclose(control_volume_force(s, state, lo, hi), expected, rtol=1e-12, atol=1e-14)


def test_bad_control_volumes(closed):
    s = closed
    state = s.initial_state()
    h = np.asarray(s.grid.spacing)
    with pytest.raises(ValueError, match="inside the grid box"):
        control_volume_force(s, state, (0.0, 0.2, 0.2), (0.5, 0.5, 0.4))
    with pytest.raises(ValueError, match="empty"):
        control_volume_force(s, state, (0.3, 0.2, 0.2), (0.3 + 0.2 * h[0], 0.5, 0.4))
    state.eps_g[5, 8, 3] = 0.6
    with pytest.raises(ValueError, match="pure gas"):
        control_volume_force(s, state, (0.2, 0.2, 0.1), (0.7, 0.4, 0.4))


def test_hydrostatic_buoyancy_of_a_sphere():
    """At rest under gravity the force on an obstacle is its buoyancy −ρ g V_solid (as the cut cells see V)."""
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.15)
    sphere.apply_translation((0.49, 0.51, 0.5))
    g = np.array([0.0, 0.0, -9.81])
    n = 16
    s = box_solver(shape=(n, n, n), hi=(1.0, 1.0, 1.0), gravity=g, obstacle=sphere)
    z = s.grid.cell_center_points()[..., 2]
    # start from the hydrostatic pressure: from p = 0 the incremental projection needs many steps
    # to shed the start-up currents (and with merge_small_cells=True a spurious current of
    # ~0.03 m/s stays for good, inside the merged groups); this test of the diagnostic sidesteps both
    state = s.initial_state(pressure=-RHO * 9.81 * z)
    for _ in range(3):
        info = s.step(state, 0.01)
    assert info["continuity_residual"] < 1e-12
    assert max(float(np.abs(u).max()) for u in state.u) < 1e-12  # the solver keeps the hydrostatic balance
    lo, hi = np.array([3, 3, 3]) / n, np.array([13, 13, 13]) / n
    f = control_volume_force(s, state, lo, hi)
    v_solid = float(np.sum((1.0 - s.cells.volume_fraction[3:13, 3:13, 3:13]) * s.grid.cell_volume))
    assert v_solid == pytest.approx(float(sphere.volume), rel=1e-9)  # the cut cells are exact
    np.testing.assert_allclose(f, -RHO * g * v_solid, rtol=1e-8, atol=1e-8 * RHO * 9.81 * v_solid)
    # without the gas weight, −∮ p n dA alone is the buoyancy of the whole box volume
    f_no_g = control_volume_force(s, state, lo, hi, include_gravity=False)
    np.testing.assert_allclose(f_no_g, -RHO * g * np.prod(hi - lo), rtol=1e-8, atol=1e-12)
    with pytest.raises(ValueError, match="lie in the fluid"):
        control_volume_force(s, state, (6 / n, lo[1], lo[2]), hi)


def test_drag_coefficient():
    assert drag_coefficient(2.0, 1.0, 0.2, 0.1, 0.01) == pytest.approx(2 * 2.0 / (1.0 * 0.04 * 0.1 * 0.01))
    np.testing.assert_allclose(drag_coefficient(np.array([1.0, -0.5, 0.0]), 2.0, 1.0, 0.5, 2.0), [1.0, -0.5, 0.0])
