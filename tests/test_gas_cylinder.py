"""Validation of the gas solver: steady flow past a circular cylinder in a channel.

Schäfer & Turek (1996), "Benchmark computations of laminar flow around a cylinder", case 2D-1
(Re = U_mean D / ν = 20): channel H = 0.41 m, L = 2.2 m, cylinder D = 0.1 m centred at
(0.2, 0.2), ν = 1e-3 m²/s, ρ = 1, parabolic inflow U(y) = 4 U_max y (H − y) / H² with
U_max = 0.3 m/s (U_mean = 0.2 m/s), no-slip walls at y = 0 and H, pressure outlet at x = L.
Reference C_D = 5.57953 (their bounds 5.57–5.59), C_L = 0.010618 (0.0104–0.0110).

The 2D case runs in a slab one cell thick and periodic in z; the cylinder is a faceted
obstacle (128 sections) longer than the slab.  The run goes to a steady state (relative drag
change per unit time below 1e-5) on h = D/10, and from there (interpolated, "grid sequencing",
which only saves time) on h = D/20; the drag comes from the control-volume momentum balance
(`cutcell_pic.diagnostics.control_volume_force`).  The whole file runs in about 35 s.
"""

import numpy as np
import pytest
import trimesh
from scipy.interpolate import RegularGridInterpolator

import cutcell_pic as cp
from cutcell_pic.diagnostics import control_volume_force, drag_coefficient

D, H, L = 0.1, 0.41, 2.2
CENTRE = (0.2, 0.2)
NU, RHO = 1e-3, 1.0
U_MAX = 0.3
U_MEAN = 2.0 * U_MAX / 3.0
CD_REF, CL_REF = 5.57953, 0.010618
CV_LO, CV_HI = (0.1, 0.1), (0.35, 0.3)  # control volume around the cylinder (x, y)


def inflow_profile(y):
    return 4.0 * U_MAX * y * (H - y) / H ** 2


def cylinder_case(n_per_d: int, sections: int = 128):
    """Solver for the 2D-1 case on square cells h = D / n_per_d (n_per_d a multiple of 10: h divides H)."""
    h = D / n_per_d
    nx, ny = int(round(L / h)), int(round(H / h))
    assert abs(nx * h - L) < 1e-9 and abs(ny * h - H) < 1e-9
    grid = cp.Grid((0.0, 0.0, -0.5 * h), (L, H, 0.5 * h), (nx, ny, 1))
    mesh = trimesh.creation.cylinder(radius=0.5 * D, height=10 * h, sections=sections)
    mesh.apply_translation((CENTRE[0], CENTRE[1], 0.0))
    geom = cp.surface_geometry(mesh.vertices, mesh.faces, fluid="outside", name="cylinder")
    cells = cp.cut_cells(grid, geom)
    boundaries = [cp.Inflow("x-", velocity=lambda pts: inflow_profile(pts[:, 1])), cp.PressureOutlet("x+", 0.0),
                  cp.Wall("y-"), cp.Wall("y+")]
    return cp.GasSolver(cells, geom, cp.GasProperties(density=RHO, viscosity=RHO * NU), gravity=(0, 0, 0),
                        boundaries=boundaries, periodic=("z",))


def poiseuille_state(solver):
    """The undisturbed channel profile on every open x-face (the cylinder's faces stay closed)."""
    state = solver.initial_state()
    y = solver.grid.cell_centers(1)
    state.u[0][...] = np.where(solver.active[0], inflow_profile(y)[None, :, None], state.u[0])
    return state


def _face_coordinates(grid, d):
    c = [grid.cell_centers(a) for a in range(2)]
    if d < 2:
        c[d] = grid.node_coordinates(d)
    return c


def prolong_state(coarse_solver, coarse_state, fine_solver):
    """Bilinear interpolation of a slab state (u_x, u_y, p) onto a finer grid of the same box."""
    state = fine_solver.initial_state()
    for d, (src, dst) in enumerate(((coarse_state.u[0], state.u[0]), (coarse_state.u[1], state.u[1]), (None, None))):
        if src is None:
            f = RegularGridInterpolator(_face_coordinates(coarse_solver.grid, 2), coarse_state.p[:, :, 0],
                                        bounds_error=False, fill_value=None)
            X, Y = np.meshgrid(*_face_coordinates(fine_solver.grid, 2), indexing="ij")
            state.p[...] = f(np.stack([X, Y], axis=-1))[:, :, None]
            continue
        f = RegularGridInterpolator(_face_coordinates(coarse_solver.grid, d), src[:, :, 0], bounds_error=False,
                                    fill_value=None)
        X, Y = np.meshgrid(*_face_coordinates(fine_solver.grid, d), indexing="ij")
        dst[...] = np.where(fine_solver.active[d], f(np.stack([X, Y], axis=-1))[:, :, None], dst)
    return state


def force_coefficients(solver, state):
    g = solver.grid
    force = control_volume_force(solver, state, (CV_LO[0], CV_LO[1], g.lo[2]), (CV_HI[0], CV_HI[1], g.hi[2]))
    return drag_coefficient(force, RHO, U_MEAN, D, g.spacing[2])


def run_to_steady(solver, state, tol=1e-5, check_every=0.25, t_max=40.0, safety=0.85):
    """Step until |ΔC_D| / C_D per unit time < tol on two checks in a row; returns a summary dict.

    Δt = safety × the convective limit, held fixed (so the LU factors are reused): cut again
    when the limit falls below Δt / 0.95, raised at a check when it exceeds Δt / 0.7.
    """
    dt = safety * solver.stable_time_step(state, cfl=1.0)
    t_check, previous, calm, max_residual, history = state.time + check_every, None, 0, 0.0, []
    while True:
        limit = solver.stable_time_step(state, cfl=1.0)
        if dt > 0.95 * limit:
            dt = safety * limit
        info = solver.step(state, dt)
        max_residual = max(max_residual, info["continuity_residual"])
        if state.time < t_check:
            continue
        limit = solver.stable_time_step(state, cfl=1.0)
        if dt < 0.7 * limit:  # the start-up transient has passed: take the larger step (rarely)
            dt = safety * limit
        c = force_coefficients(solver, state)
        history.append((state.time, c[0], c[1]))
        if previous is not None:
            rate = abs(c[0] - previous[1]) / abs(c[0]) / (state.time - previous[0])
            calm = calm + 1 if rate < tol else 0
            if calm >= 2 or state.time > t_max:
                return dict(cd=c[0], cl=c[1], rate=rate, steps=state.n_steps, time=state.time, dt=dt,
                            max_residual=max_residual, history=history, converged=calm >= 2)
        previous = (state.time, c[0])
        t_check = state.time + check_every


@pytest.fixture(scope="module")
def sequence():
    coarse = cylinder_case(10)
    coarse_state = poiseuille_state(coarse)
    r10 = run_to_steady(coarse, coarse_state)
    fine = cylinder_case(20)
    fine_state = prolong_state(coarse, coarse_state, fine)
    r20 = run_to_steady(fine, fine_state)
    return dict(coarse=(coarse, coarse_state, r10), fine=(fine, fine_state, r20))


def test_drag_matches_schaefer_turek(sequence):
    _, _, r10 = sequence["coarse"]
    _, _, r20 = sequence["fine"]
    assert r10["converged"] and r20["converged"]
    err10 = abs(r10["cd"] - CD_REF) / CD_REF
    err20 = abs(r20["cd"] - CD_REF) / CD_REF
    print(f"C_D(D/10) = {r10['cd']:.4f} ({100 * err10:.2f} %), C_D(D/20) = {r20['cd']:.4f} ({100 * err20:.2f} %), "
          f"C_L(D/20) = {r20['cl']:.4f}, steps {r10['steps']} + {r20['steps']}")
    assert abs(r20["cd"] - 5.58) / 5.58 < 0.03
    assert err20 < err10  # refinement moves toward the reference


def test_lift_is_small(sequence):
    _, _, r20 = sequence["fine"]
    # the reference lift (0.0106) is 0.2 % of the drag; the sign and size of ours are close to it
    assert abs(r20["cl"]) < 0.01 * r20["cd"]
    assert abs(r20["cl"] - CL_REF) < 0.01


def test_continuity_and_mass_balance(sequence):
    for key in ("coarse", "fine"):
        solver, state, r = sequence[key]
        assert r["max_residual"] <= 1e-10
        q_in = solver.flow_rate(state, 0, 0)
        q_out = solver.flow_rate(state, 0, solver.grid.shape[0])
        q_cyl = solver.flow_rate(state, 0, int(round(CENTRE[0] / solver.grid.spacing[0])))
        assert abs(q_out - q_in) <= 1e-10 * abs(q_in)
        assert abs(q_cyl - q_in) <= 1e-10 * abs(q_in)
        # the discrete inflow is the midpoint rule of the parabola: U_mean H depth to O(h²)
        assert abs(q_in / (U_MEAN * H * solver.grid.spacing[2]) - 1) < 1e-3


def test_drag_independent_of_control_volume(sequence):
    solver, state, r20 = sequence["fine"]
    g = solver.grid
    for lo, hi in (((0.12, 0.12), (0.3, 0.28)), ((0.08, 0.05), (0.5, 0.36))):
        f = control_volume_force(solver, state, (lo[0], lo[1], g.lo[2]), (hi[0], hi[1], g.hi[2]))
        cd = drag_coefficient(f, RHO, U_MEAN, D, g.spacing[2])[0]
        assert abs(cd - r20["cd"]) / r20["cd"] < 5e-3
