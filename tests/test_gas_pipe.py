"""Hagen–Poiseuille flow in a round pipe that no grid axis is aligned with (``geometries/pipe.geo``).

The pipe (diameter 0.02 m, length 0.1 m, axis (1, 0.3, 0.2)/|.|) is cut from a grid of 16
cells across its diameter; gas enters through the ``inlet`` disc at a uniform superficial
velocity U (`SurfaceInflow`) and leaves through the ``outlet`` disc (`SurfaceOutlet`) at
Re = ρ U D / μ = 1.  In steady state the middle third of the pipe carries fully developed
Poiseuille flow, so the axial pressure gradient G fitted there must give back, through
Hagen–Poiseuille, Q_HP = π R⁴ G / (8 μ), the volume flow Q = U × (inlet area) that was imposed.
R is the radius of the circle with the faceted pipe's mean cross-section (its volume over its
length; 0.12 % less area than the nominal circle at this surface mesh).  Measured on the
development machine (pressure not merged over small cells, the default): Q_HP / Q − 1 = +0.47 %.
"""

import numpy as np
import pytest

import cutcell_pic as cp

GEOMETRY = "geometries/pipe.geo"
D, L = 0.02, 0.10
AXIS = np.array([1.0, 0.3, 0.2]) / np.linalg.norm([1.0, 0.3, 0.2])
RHO, MU = 1.0, 0.01  # ν = 0.01 m²/s: R²/ν = 0.01 s
REYNOLDS = 1.0
U = REYNOLDS * MU / (RHO * D)  # 0.5 m/s superficial = mean velocity
N_ACROSS = 16


@pytest.fixture(scope="module")
def developed_pipe(request):
    root = request.config.rootpath
    geom = cp.load_geometry(root / GEOMETRY, mesh_size=0.001)
    h = D / N_ACROSS
    lo = geom.bounds[0] - 1.5 * h
    shape = tuple(int(np.ceil((geom.bounds[1][d] + 1.5 * h - lo[d]) / h)) for d in range(3))
    grid = cp.Grid(tuple(lo), tuple(lo + h * np.array(shape)), shape)
    cells = cp.cut_cells(grid, geom)
    solver = cp.GasSolver(cells, geom, cp.GasProperties(density=RHO, viscosity=MU),
                          boundaries=[cp.SurfaceInflow("inlet", velocity=U), cp.SurfaceOutlet("outlet", pressure=0.0)],
                          embedded_wall="no-slip")
    state = solver.initial_state()
    # viscous terms are implicit, so Δt is set by how fast the lagged pressure settles (≈ R²/(20ν));
    # 200 steps are 10 viscous times R²/ν, far past the development of the flow
    dt_cap = 0.05 * (D / 2) ** 2 * RHO / MU
    history = []
    for n in range(200):
        dt = min(dt_cap, 0.9 * solver.stable_time_step(state, cfl=1.0))
        info = solver.step(state, dt)
        assert info["continuity_residual"] < 1e-10
        if n >= 180:
            history.append(pressure_gradient(solver, state))
    return geom, grid, cells, solver, state, np.array(history)


def pressure_gradient(solver, state):
    """−dp/ds from a least-squares line through the regular fluid cells of the middle third."""
    cells = solver.cells
    s = cells.fluid_centroid.reshape(-1, 3) @ AXIS
    sel = (solver.unknown.ravel() >= 0) & (cells.volume_fraction.ravel() == 1.0) & (np.abs(s) < L / 6)
    return -np.polyfit(s[sel], state.p.ravel()[sel], 1)[0]


def imposed_flow(geom):
    return U * geom.facet_areas[cp.select_facets(geom, tag="inlet")].sum()


def test_pipe_reached_steady_state(developed_pipe):
    """The fitted gradient changed by less than 1e-4 (relative) over the last 20 steps: far below
    the 2 % the flow-rate test allows."""
    history = developed_pipe[-1]
    assert np.ptp(history) < 1e-4 * history[-1]


def test_pipe_flow_rate_matches_hagen_poiseuille(developed_pipe):
    """Q_HP = π R⁴ G / (8 μ) from the fitted gradient equals the imposed U × inlet area within 2 %.

    With R from the faceted mean cross-section (exact for this polygonal pipe up to the
    polygon's shape factor, 1e-4 here) and, less strictly, with the nominal R = D/2.
    """
    geom, solver, state = developed_pipe[0], developed_pipe[3], developed_pipe[4]
    q = imposed_flow(geom)
    g = pressure_gradient(solver, state)
    area = geom.enclosed_fluid_volume / L  # the pipe's ends are planar discs normal to its axis
    r_eff = np.sqrt(area / np.pi)
    q_hp = np.pi * r_eff ** 4 * g / (8 * MU)
    assert abs(q_hp / q - 1) < 0.02, f"Q_HP/Q - 1 = {q_hp / q - 1:.4%}"
    q_nominal = np.pi * (D / 2) ** 4 * g / (8 * MU)
    assert abs(q_nominal / q - 1) < 0.02, f"(nominal R) Q_HP/Q - 1 = {q_nominal / q - 1:.4%}"


def test_pipe_conserves_mass(developed_pipe):
    """Inflow source = U × inlet area; flow out of the outlet facets and through a grid plane
    across the middle of the pipe (x-faces, which cut it whole) equal it to round-off."""
    geom, grid, solver, state = developed_pipe[0], developed_pipe[1], developed_pipe[3], developed_pipe[4]
    q = imposed_flow(geom)
    assert solver.surface_inflow.sum() == pytest.approx(q, rel=1e-12)
    out = np.sum(solver.outlet_area * state.eps_g.ravel()[solver.outlet_cells] * state.outlet_velocity)
    assert out == pytest.approx(q, rel=1e-10)
    assert solver.flow_rate(state, 0, grid.shape[0] // 2) == pytest.approx(q, rel=1e-10)


def test_pipe_velocity_profile_is_parabolic(developed_pipe):
    """x-velocity at the x-face centres in the fluid of the middle third vs the Poiseuille profile
    2 U_m (1 − r²/R²) a_x (U_m = Q / area, a_x the axis' x-component): within 3 % of the
    centreline value anywhere, 1 % in the core r < 0.7 R (measured: 1.0 % and 0.26 %)."""
    geom, grid, solver, state = developed_pipe[0], developed_pipe[1], developed_pipe[3], developed_pipe[4]
    area = geom.enclosed_fluid_volume / L
    r_eff, u_mean = np.sqrt(area / np.pi), imposed_flow(geom) / area
    x, y, z = np.meshgrid(grid.node_coordinates(0), grid.cell_centers(1), grid.cell_centers(2), indexing="ij")
    points = np.stack([x, y, z], axis=-1)
    s = points @ AXIS
    r = np.linalg.norm(points - s[..., None] * AXIS, axis=-1)
    where = (np.abs(s) < L / 6) & solver.inside[0] & solver.active[0]
    centre = 2 * u_mean * AXIS[0]
    exact = centre * (1 - (r / r_eff) ** 2)
    error = np.abs(state.u[0] - exact)
    assert where.sum() > 1000
    assert error[where].max() < 0.03 * centre
    assert error[where & (r < 0.7 * r_eff)].max() < 0.01 * centre


def test_pipe_outlet_pressure_continues_the_developed_gradient(developed_pipe):
    """The cells cut by the outlet disc sit on the developed pressure line p = p0 − G s, i.e. the
    outlet adds no pressure drop of its own: mean (p − line) over them within 1 % of the pipe's
    drop G L (measured −0.13 %; it was −13.7 % when the momentum equations saw the outlet
    facets as a no-slip wall, an error growing like μU/h under refinement)."""
    geom, grid, cells, solver, state = developed_pipe[:5]
    s = cells.fluid_centroid.reshape(-1, 3) @ AXIS
    sel = (solver.unknown.ravel() >= 0) & (cells.volume_fraction.ravel() == 1.0) & (np.abs(s) < L / 6)
    line = np.polyfit(s[sel], state.p.ravel()[sel], 1)
    piece_cell = np.repeat(np.arange(grid.n_cells), np.diff(cells.facet_ptr))
    outlet = np.unique(piece_cell[cp.select_facets(geom, tag="outlet")[cells.facet_index]])
    offset = np.mean(state.p.ravel()[outlet] - np.polyval(line, s[outlet]))
    assert abs(offset) < 0.01 * (-line[0] * L), offset / (-line[0] * L)
