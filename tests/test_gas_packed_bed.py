"""Fixed packed bed: the pressure drop of a uniform bed against the Ergun equation.

Bed: ε_g = 0.4 everywhere, particles of diameter d, air (ρ = 1.2 kg/m³, μ = 1.8e-5 Pa s) at
superficial velocity U.  β on every face from Ergun's form with the interstitial speed U/ε,

    β = 150 μ (1−ε)² / (ε d²) + 1.75 ρ (1−ε) (U/ε) / d,

so that the steady momentum balance ε ∂p/∂s = −β U/ε of uniform flow is Ergun's

    Δp/L = 150 μ (1−ε)² U / (ε³ d²) + 1.75 ρ (1−ε) U² / (ε³ d).

(a) a square column along z on the grid box (inflow through the z- box face, pressure outlet at
z+, free-slip side walls); (b) the same column tilted 20° about y inside a larger grid box, its
bottom and top facets selected by plane as `SurfaceInflow` / `SurfaceOutlet`, free-slip embedded
walls.  Uniform flow along the column is an exact discrete solution in both (the open face areas
close every cut cell, so ∇·u = 0 holds cell by cell for any uniform u parallel to the walls), so
without small-cell merging the fitted gradient matches Ergun to ~1e-7.  With the default merging
of small cut cells it is 0.8 % low at 16 cells across (see `test_tilted_bed_with_small_cell_merging`).
"""

import numpy as np
import pytest
import trimesh

import cutcell_pic as cp

EPS, RHO, MU = 0.4, 1.2, 1.8e-5
W, L = 0.02, 0.10  # column width and length [m]
TILT = np.radians(20.0)


def ergun(u_sup, d_p):
    return (150 * MU * (1 - EPS) ** 2 * u_sup / (EPS ** 3 * d_p ** 2)
            + 1.75 * RHO * (1 - EPS) * u_sup ** 2 / (EPS ** 3 * d_p))


def ergun_beta(grid, u_sup, d_p):
    value = 150 * MU * (1 - EPS) ** 2 / (EPS * d_p ** 2) + 1.75 * RHO * (1 - EPS) * (u_sup / EPS) / d_p
    return tuple(np.full(tuple(n + (a == d) for a, n in enumerate(grid.shape)), value) for d in range(3))


def run_bed(solver, u_sup, d_p, n_steps):
    grid = solver.grid
    eps_g, beta = np.full(grid.shape, EPS), ergun_beta(grid, u_sup, d_p)
    state = solver.initial_state(eps_g=eps_g)
    # a fixed step (one factorisation): half the advective limit h/|u| of uniform flow, which
    # leaves room for the faster gas along the walls of the merged-cell runs
    dt = 0.5 * min(grid.spacing) / (u_sup / EPS)
    for _ in range(n_steps):
        info = solver.step(state, dt, eps_g=eps_g, beta=beta)
        assert info["continuity_residual"] < 1e-10
    return state


# ------------------------------------------------------------------------ (a) aligned column
def aligned_column(n_across=8, n_along=40):
    """A vessel whose side walls lie on the grid's x/y box faces, open at both z ends of the grid."""
    grid = cp.Grid((0.0, 0.0, 0.0), (W, W, L), (n_across, n_across, n_along))
    box = trimesh.creation.box(extents=(W, W, 3 * L))
    box.apply_translation((W / 2, W / 2, L / 2))
    geom = cp.surface_geometry(box.vertices, box.faces, name="column")
    return grid, cp.cut_cells(grid, geom), geom


@pytest.mark.parametrize("u_sup, d_p, g", [(0.05, 1e-3, 0.0), (0.2, 1e-3, 0.0), (0.1, 0.5e-3, 0.0), (0.1, 1e-3, 9.81)])
def test_aligned_bed_matches_ergun(u_sup, d_p, g):
    """−dp/dz fitted over the middle third (minus the hydrostatic ρ g where gravity is on)
    equals Ergun within 0.5 %; the gas moves at U/ε everywhere and leaves at the rate it entered."""
    grid, cells, geom = aligned_column()
    walls = [cp.Wall(face, slip=True) for face in ("x-", "x+", "y-", "y+")]
    solver = cp.GasSolver(cells, geom, cp.GasProperties(density=RHO, viscosity=MU), gravity=(0.0, 0.0, -g),
                          boundaries=[cp.Inflow("z-", velocity=u_sup), cp.PressureOutlet("z+", pressure=0.0)] + walls,
                          embedded_wall="free-slip")
    state = run_bed(solver, u_sup, d_p, n_steps=60)
    z = grid.cell_centers(2)
    middle = (z > L / 3) & (z < 2 * L / 3)
    drop = -np.polyfit(z[middle], state.p.mean(axis=(0, 1))[middle], 1)[0] - RHO * g
    assert abs(drop / ergun(u_sup, d_p) - 1) < 5e-3, f"Δp/L / Ergun - 1 = {drop / ergun(u_sup, d_p) - 1:.3e}"
    assert np.ptp(state.p[:, :, grid.shape[2] // 2]) < 1e-9 * ergun(u_sup, d_p) * L  # flat across the column
    assert np.allclose(state.u[2], u_sup / EPS, rtol=1e-9)
    assert np.abs(state.u[0]).max() < 1e-9 * u_sup and np.abs(state.u[1]).max() < 1e-9 * u_sup
    q = u_sup * W * W
    assert solver.flow_rate(state, 2, grid.shape[2]) == pytest.approx(q, rel=1e-10)


# ------------------------------------------------------------------------- (b) tilted column
AXIS = np.array([np.sin(TILT), 0.0, np.cos(TILT)])  # z rotated by 20° about y


@pytest.fixture(scope="module")
def tilted_column():
    box = trimesh.creation.box(extents=(W, W, L))
    box.apply_transform(trimesh.transformations.rotation_matrix(TILT, (0, 1, 0)))
    geom = cp.surface_geometry(box.vertices, box.faces, name="column")
    return geom


def tilted_grid(geom, n_across):
    """Grid of W/n_across cells around the column, offset so that no wall lies on a grid plane."""
    h = W / n_across
    lo = geom.bounds[0] - 1.3 * h
    shape = tuple(int(np.ceil((geom.bounds[1][d] - lo[d]) / h + 1.2)) for d in range(3))
    return cp.Grid(tuple(lo), tuple(lo + h * np.array(shape)), shape)


def tilted_bed(geom, n_across, merge, u_sup=0.1, d_p=1e-3, pressure_solver="auto"):
    grid = tilted_grid(geom, n_across)
    cells = cp.cut_cells(grid, geom)
    bottom = cp.select_facets(geom, plane=(-0.5 * L * AXIS, AXIS))
    top = cp.select_facets(geom, plane=(0.5 * L * AXIS, AXIS))
    solver = cp.GasSolver(cells, geom, cp.GasProperties(density=RHO, viscosity=MU),
                          boundaries=[cp.SurfaceInflow(bottom, velocity=u_sup), cp.SurfaceOutlet(top, pressure=0.0)],
                          embedded_wall="free-slip", merge_small_cells=merge, pressure_solver=pressure_solver)
    state = run_bed(solver, u_sup, d_p, n_steps=25)
    return solver, state, u_sup * geom.facet_areas[bottom].sum()


def fitted_gradient(solver, state):
    """∇p from a least-squares plane through the regular fluid cells of the middle third."""
    cells = solver.cells
    centroid = cells.fluid_centroid.reshape(-1, 3)
    sel = ((solver.unknown.ravel() >= 0) & (cells.volume_fraction.ravel() == 1.0)
           & (np.abs(centroid @ AXIS) < L / 6))
    design = np.c_[centroid[sel], np.ones(sel.sum())]
    return np.linalg.lstsq(design, state.p.ravel()[sel], rcond=None)[0][:3]


def test_tilted_bed_matches_ergun(tilted_column):
    """Without small-cell merging: the pressure gradient along the column axis equals Ergun
    within 0.5 % (measured 5e-8), points along the axis (sin of the angle < 1e-4), and the gas
    leaves through the top facets at the rate it entered through the bottom ones."""
    solver, state, q = tilted_bed(tilted_column, 16, merge=False)
    grad = fitted_gradient(solver, state)
    along = -grad @ AXIS
    assert abs(along / ergun(0.1, 1e-3) - 1) < 5e-3, f"{along / ergun(0.1, 1e-3) - 1:.3e}"
    assert np.linalg.norm(np.cross(grad, AXIS)) < 1e-4 * np.linalg.norm(grad)
    assert solver.surface_inflow.sum() == pytest.approx(q, rel=1e-12)
    out = np.sum(solver.outlet_area * EPS * state.outlet_velocity)
    assert out == pytest.approx(q, rel=1e-10)


def test_the_three_pressure_solvers_agree(tilted_column):
    """The AMG-preconditioned CG (default above `GasSolver.AMG_THRESHOLD` unknowns), the direct
    LU solve (with its stale-LU CG) and the banded Cholesky give the same field: the iterations
    converge to 1e-13 of |rhs| and the Cholesky is exact to round-off, so the pressures agree to
    ~1e-9 of the drop across the column and continuity holds to 1e-10 (checked in `run_bed`)."""
    fields = {}
    for name in ("direct", "amg", "banded"):
        solver, state, _ = tilted_bed(tilted_column, 8, merge=False, pressure_solver=name)
        assert solver.pressure_solver == name
        fields[name] = state
    drop = ergun(0.1, 1e-3) * L
    for name in ("amg", "banded"):
        assert np.max(np.abs(fields[name].p - fields["direct"].p)) < 1e-9 * drop
        for d in range(3):
            assert np.max(np.abs(fields[name].u[d] - fields["direct"].u[d])) < 1e-9 * 0.1


def test_multigrid_runs_repeat_bit_for_bit(tilted_column):
    """pyamg draws unseeded random vectors while it builds a hierarchy (the spectral radius of
    the smoother): without a fixed seed two runs differ at round-off and a bubbling bed's
    realizations drift apart.  Built from a seeded state, the same run gives the same field bit
    for bit whatever the global numpy random state, and that state is left as the caller had it."""
    fields = []
    for seed in (1, 2):
        np.random.seed(seed)
        expected = np.random.rand()
        np.random.seed(seed)
        _, state, _ = tilted_bed(tilted_column, 8, merge=False, pressure_solver="amg")
        assert np.random.rand() == expected  # the caller's random state, untouched
        fields.append(state)
    np.testing.assert_array_equal(fields[0].p, fields[1].p)
    for d in range(3):
        np.testing.assert_array_equal(fields[0].u[d], fields[1].u[d])


@pytest.fixture(scope="module")
def merged_errors(tilted_column):
    """Relative error of the axial gradient vs Ergun with the default merging, at 8 and 16 cells across."""
    errors = {}
    for n in (8, 16):
        solver, state, _ = tilted_bed(tilted_column, n, merge=True)
        errors[n] = -fitted_gradient(solver, state) @ AXIS / ergun(0.1, 1e-3) - 1
    return errors


def test_tilted_bed_merging_error_is_first_order(merged_errors):
    """With the pressure merged over small-cell groups (an option, off by default) the gradient
    error is O(h): −1.7 % at 8 and −0.82 % at 16 cells across
    (ratio 2 ± 0.5), and below 2 % at both (a bound that catches a regression)."""
    e8, e16 = merged_errors[8], merged_errors[16]
    assert abs(e8) < 0.02 and abs(e16) < 0.02, (e8, e16)
    assert 1.5 < e8 / e16 < 2.5, (e8, e16)


def test_tied_small_cell_faces_move_as_one_face(tilted_column):
    """Free-slip walls tie the faces between small cells to the face between their merge targets
    (`_small_cell_face_ties`): after `_tie_faces` every tied set has one velocity, their gas-mass
    weighted mean, so Σ ε V u over the faces is unchanged (to 1e-14 of Σ ε V |u|), and one
    projection coefficient ε/a = Σ ε V / Σ a V; untied faces are left as they were."""
    from cutcell_pic.gas import _tie_faces

    grid = tilted_grid(tilted_column, 16)
    cells = cp.cut_cells(grid, tilted_column)
    solver = cp.GasSolver(cells, tilted_column, cp.GasProperties(density=RHO, viscosity=MU), embedded_wall="free-slip")
    rng = np.random.default_rng(3)
    for d in range(3):
        child, parents, slot, v_child, v_parent = solver.face_ties[d]
        assert len(child) > 100 and not np.isin(child, parents).any()
        u, a, e = rng.normal(size=(3,) + solver.active[d].shape)
        a, e = 1.0 + np.abs(a), 0.3 + 0.7 * np.abs(np.tanh(e))
        u0, a0 = u.copy(), a.copy()
        _tie_faces(u, a, e, child, parents, slot, v_child, v_parent)
        flat_u, flat_e, flat_a = u.ravel(), e.ravel(), a.ravel()
        volume = np.concatenate([v_child, v_parent])
        faces = np.concatenate([child, parents])
        before = np.sum(flat_e[faces] * volume * u0.ravel()[faces])
        after = np.sum(flat_e[faces] * volume * flat_u[faces])
        assert abs(after - before) < 1e-14 * np.sum(flat_e[faces] * volume * np.abs(u0.ravel()[faces]))
        assert np.array_equal(flat_u[child], flat_u[parents][slot])
        coef = flat_e / flat_a
        assert np.allclose(coef[child], coef[parents][slot], rtol=1e-14, atol=0)
        untied = np.ones(u.size, bool)
        untied[faces] = False
        assert np.array_equal(flat_u[untied], u0.ravel()[untied]) and np.array_equal(flat_a[untied], a0.ravel()[untied])
    no_slip = cp.GasSolver(cells, tilted_column, cp.GasProperties(density=RHO, viscosity=MU), embedded_wall="no-slip")
    assert no_slip.face_ties == [None, None, None]  # a no-slip wall's shear sets a sliver's gas speed


@pytest.mark.parametrize("shape, periodic, width, solver", [((31, 60, 1), (), 31, "banded"),
                                                           ((20, 100, 4), (), 80, "banded"),
                                                           ((20, 100, 4), ("y",), 160, "direct"),
                                                           ((24, 24, 24), (), None, "amg")])
def test_auto_takes_the_banded_cholesky_where_the_band_is_narrow(shape, periodic, width, solver):
    """The reverse Cuthill–McKee order of a box's unknowns leaves a half-bandwidth of about one
    cross-section (the smallest, nz·nx, a level set of the breadth-first order; periodic along
    the long axis, twice that: the ring's two fronts), and "auto" takes the banded Cholesky where N b² ≤
    `GasSolver.BANDED_WORK`: the Kuipers jet's and the uniform bed's grids; not the bed periodic
    in y (8,000 · 165² = 2.2e8: the sparse LU below `AMG_THRESHOLD` unknowns) nor a 24³ cube (AMG)."""
    grid = cp.Grid((0, 0, 0), (1, 1, 1), shape)
    solver_ = cp.GasSolver(cp.cut_cells(grid, cp.empty_geometry()), cp.empty_geometry(), cp.GasProperties(1.2, 1.8e-5),
                           boundaries=[cp.PressureOutlet("x+", 0.0)], periodic=periodic)
    if width is not None:  # a cube's breadth-first levels are diagonal planes: 444 here, not 576
        assert width <= solver_.band_width <= 1.05 * width + 1  # RCM is a heuristic: 165 for the ring
    assert solver_.pressure_solver == solver


def test_the_gas_step_runs_blas_on_one_thread(monkeypatch):
    """The solves of a step are milliseconds each: shared out, OpenBLAS's spinning threads made two
    runs on two cores 3.6× slower (`gas._serial_blas`).  Every BLAS library is on one thread while
    the banded Cholesky factorizes, and back at its own count after the step."""
    import scipy.linalg
    from threadpoolctl import ThreadpoolController

    controller = ThreadpoolController()
    before = [lib["num_threads"] for lib in controller.info()]
    seen = []
    factorize = scipy.linalg.cholesky_banded

    def watched(*args, **kwargs):
        seen.append([lib["num_threads"] for lib in ThreadpoolController().info() if lib["user_api"] == "blas"])
        return factorize(*args, **kwargs)

    monkeypatch.setattr(scipy.linalg, "cholesky_banded", watched)
    grid = cp.Grid((0, 0, 0), (0.1, 0.3, 0.02), (8, 24, 2))
    solver = cp.GasSolver(cp.cut_cells(grid, cp.empty_geometry()), cp.empty_geometry(), cp.GasProperties(1.2, 1.8e-5),
                          gravity=(0, -9.81, 0), boundaries=[cp.Inflow("y-", 0.5), cp.PressureOutlet("y+", 0.0)])
    assert solver.pressure_solver == "banded"
    solver.step(solver.initial_state(), 1e-3)
    assert seen and all(threads == [1] * len(threads) for threads in seen)
    assert [lib["num_threads"] for lib in controller.info()] == before


# ------------------------------------------------------- (c) parcels leaving through the outlet
def test_outlets_take_the_drag_of_parcels_leaving_through_them(tilted_column):
    """Gas at rest (a closed bottom, an outlet on top) with parcels streaming at V = 0.5 m/s along the
    column towards the outlet: β uniform on every face, v_s = V along the axis.  At rest the gas holds
    ε ∇p = β v_s, so p = p_out − (β V/ε)(s_out − s) at the cell centres, s along the axis, up to the
    outlet itself: the outlet's face (a box `PressureOutlet`, aligned column) or virtual face
    (`SurfaceOutlet`, tilted column, no merging) takes the drag of the cell before it, as an interior
    face does, and the gas stays at rest; both to 1e-12.  Without β v_s at the outlets the aligned
    column's field sat ½ cell of the gradient high (1.25 % of β V L/ε), and the tilted one's drove
    0.41 m/s through its outlet cells (out through some, in through others); with β v_s over the
    distance δ from the centroids instead of the lever from the centres, 0.26 m/s."""
    speed, beta_value = 0.5, 2e4
    scale = beta_value * speed / EPS * L
    props = cp.GasProperties(density=RHO, viscosity=MU)
    grid, cells, geom = aligned_column()
    walls = [cp.Wall(face, slip=True) for face in ("x-", "x+", "y-", "y+", "z-")]
    aligned = cp.GasSolver(cells, geom, props, boundaries=walls + [cp.PressureOutlet("z+", pressure=0.0)],
                           embedded_wall="free-slip")
    column_grid = tilted_grid(tilted_column, 8)
    top = cp.select_facets(tilted_column, plane=(0.5 * L * AXIS, AXIS))
    tilted = cp.GasSolver(cp.cut_cells(column_grid, tilted_column), tilted_column, props,
                          boundaries=[cp.SurfaceOutlet(top, pressure=0.0)], embedded_wall="free-slip",
                          merge_small_cells=False)
    for solver, axis, s_out, tol in ((aligned, np.array([0.0, 0.0, 1.0]), L, 1e-12),
                                     (tilted, AXIS, 0.5 * L, 1e-12)):
        shape = solver.grid.shape
        eps_g = np.full(shape, EPS)
        beta = [np.full(tuple(n + (a == d) for a, n in enumerate(shape)), beta_value) for d in range(3)]
        v_s = [np.full(b.shape, speed * axis[d]) for d, b in enumerate(beta)]
        state = solver.initial_state(eps_g=eps_g)
        for _ in range(3):
            solver.step(state, 1e-3, eps_g=eps_g, beta=beta, v_s=v_s)
        assert max(np.abs(u).max() for u in state.u) < 1e-9 * speed
        fluid = solver.unknown.ravel() >= 0
        s = solver.grid.cell_center_points().reshape(-1, 3)[fluid] @ axis
        expected = -beta_value * speed / EPS * (s_out - s)
        assert np.abs(state.p.ravel()[fluid] - expected).max() < tol * scale
