"""Bad input to the gas solver gives clear errors, and every step keeps discrete continuity.

Error cases: a box inflow the geometry closes, a forced time step above the stability limit,
inflow with no outlet, a NaN in the state or in the coupling inputs, a periodic axis the
geometry does not repeat along, a grid whose cells open to no other, an unknown box face, an unknown facet tag, inputs of the wrong
shape or range.  Continuity: after each step on cut-cell geometries with inflow and outflow
(surface patches on the pipe; box patches around an obstacle), with ε_g changing in time and a
non-uniform drag, the largest per-cell imbalance Σ A|f| ε_f u_f − source is ≤ 1e-10 of the
largest cell flux.
"""

import numpy as np
import pytest
import trimesh

import cutcell_pic as cp

PROPS = cp.GasProperties(density=1.0, viscosity=0.01)


@pytest.fixture(scope="module")
def pipe(request):
    """geometries/pipe.geo on a coarse grid (8 cells across), padded so no box face is open."""
    geom = cp.load_geometry(request.config.rootpath / "geometries/pipe.geo", mesh_size=0.002)
    h = 0.02 / 8
    lo = geom.bounds[0] - 1.5 * h
    shape = tuple(int(np.ceil((geom.bounds[1][d] + 1.5 * h - lo[d]) / h)) for d in range(3))
    grid = cp.Grid(tuple(lo), tuple(lo + h * np.array(shape)), shape)
    return geom, cp.cut_cells(grid, geom)


@pytest.fixture(scope="module")
def obstacle():
    """A sphere obstacle (d 0.04) that the x- face of a 0.1 × 0.06 × 0.06 box cuts through."""
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.02)
    sphere.apply_translation((0.005, 0.0, 0.0))
    geom = cp.surface_geometry(sphere.vertices, sphere.faces, fluid="outside", name="sphere")
    grid = cp.Grid((0.0, -0.03, -0.03), (0.1, 0.03, 0.03), (20, 12, 12))
    return geom, cp.cut_cells(grid, geom)


def pipe_solver(pipe, **kwargs):
    geom, cells = pipe
    kwargs.setdefault("boundaries", [cp.SurfaceInflow("inlet", velocity=0.01), cp.SurfaceOutlet("outlet")])
    return cp.GasSolver(cells, geom, PROPS, **kwargs)


# ------------------------------------------------------------------------- boundary errors
def test_inflow_closed_by_the_geometry(obstacle):
    """An Inflow region on x- that lies inside the sphere's footprint selects no open face."""
    geom, cells = obstacle
    assert (cells.area_fraction[0][0] == 0).any()
    region = ((-0.005, -0.005), (0.005, 0.005))  # (y, z) around the sphere's axis, inside the solid
    with pytest.raises(cp.BoundaryError, match=r"Inflow patch on x- selects no open face"):
        cp.GasSolver(cells, geom, PROPS, boundaries=[cp.Inflow("x-", 0.1, region=region), cp.PressureOutlet("x+")])


def test_box_inflow_on_a_face_the_pipe_does_not_reach(pipe):
    with pytest.raises(cp.BoundaryError, match=r"selects no open face: the geometry closes"):
        pipe_solver(pipe, boundaries=[cp.Inflow("z-", 0.1), cp.SurfaceOutlet("outlet")])


def test_inflow_without_outlet(pipe, obstacle):
    with pytest.raises(cp.BoundaryError, match=r"no pressure outlet.*PressureOutlet or SurfaceOutlet"):
        pipe_solver(pipe, boundaries=[cp.SurfaceInflow("inlet", velocity=0.01)])
    geom, cells = obstacle
    with pytest.raises(cp.BoundaryError, match="outlet"):
        cp.GasSolver(cells, geom, PROPS, boundaries=[cp.Inflow("x+", 0.1)])


def test_a_grid_whose_cells_open_to_no_other_cell():
    """One cell, walled or periodic along x and y: no face joins two cells (a wrap joins the cell to itself)."""
    cells = cp.cut_cells(cp.Grid((0, 0, 0), (0.1, 0.1, 0.1), (1, 1, 1)), cp.empty_geometry())
    for periodic in ((), ("x", "y")):
        with pytest.raises(cp.BoundaryError, match="nothing for the gas to flow through"):
            cp.GasSolver(cells, cp.empty_geometry(), PROPS, periodic=periodic)


def test_periodic_axis_the_geometry_does_not_repeat(obstacle):
    """The sphere closes part of the x- face but none of x+: x cannot be periodic (y and z can)."""
    geom, cells = obstacle
    with pytest.raises(cp.BoundaryError, match=r"axis x is periodic but the geometry is not"):
        cp.GasSolver(cells, geom, PROPS, periodic=("x",))
    cp.GasSolver(cells, geom, PROPS, periodic=("y", "z"))


def test_periodic_axis_with_a_patch_on_it(obstacle):
    geom, cells = obstacle
    with pytest.raises(cp.BoundaryError, match="periodic"):
        cp.GasSolver(cells, geom, PROPS, periodic=("y",), boundaries=[cp.Wall("y-", slip=True)])


@pytest.mark.parametrize("patch", [cp.Wall("top"), cp.Inflow("z", 0.1), cp.PressureOutlet("X+")])
def test_unknown_box_face(obstacle, patch):
    geom, cells = obstacle
    with pytest.raises(cp.BoundaryError, match=r"unknown box face .*'x-', 'x\+', 'y-', 'y\+', 'z-', 'z\+'"):
        cp.GasSolver(cells, geom, PROPS, boundaries=[patch])


def test_unknown_pressure_solver(obstacle):
    geom, cells = obstacle
    with pytest.raises(cp.SolverError, match=r"pressure_solver must be 'auto', 'banded', 'direct' or 'amg', not 'gmres'"):
        cp.GasSolver(cells, geom, PROPS, boundaries=[cp.PressureOutlet("x+", 0.0)], pressure_solver="gmres")


def test_unknown_facet_tag_lists_the_tags(pipe):
    geom, _ = pipe
    with pytest.raises(cp.BoundaryError, match=r"no facet tag 'inflow'.*\['inlet', 'outlet', 'wall'\]"):
        cp.select_facets(geom, tag="inflow")
    with pytest.raises(cp.BoundaryError, match=r"'inflow'.*'inlet'"):
        pipe_solver(pipe, boundaries=[cp.SurfaceInflow("inflow", 0.01), cp.SurfaceOutlet("outlet")])


@pytest.mark.parametrize("region", [None, ((0.0, -0.0255), (0.03, -0.0195))])  # whole face; a strip 1.2 cells wide
def test_box_inflow_by_mass_flow(obstacle, region):
    """Inflow(mass_flow=ṁ) on the x- face the sphere partly closes: the gas entering is ṁ / ρ_g to
    round-off (the velocity is spread over the open face area only) and leaves at x+ at that rate."""
    geom, cells = obstacle
    mass_flow = 2e-4  # kg/s
    solver = cp.GasSolver(cells, geom, PROPS, boundaries=[cp.Inflow("x-", region=region, mass_flow=mass_flow),
                                                          cp.PressureOutlet("x+", 0.0)])
    state = solver.initial_state()
    for _ in range(3):
        solver.step(state, 1e-3)
    assert solver.flow_rate(state, 0, 0) == pytest.approx(mass_flow / PROPS.density, rel=1e-12)
    assert solver.flow_rate(state, 0, cells.grid.shape[0]) == pytest.approx(mass_flow / PROPS.density, rel=1e-10)


def test_surface_inflow_by_mass_flow(pipe):
    """SurfaceInflow(mass_flow=ṁ) on the pipe's inlet disc: the volume flow entering is ṁ / ρ_g."""
    mass_flow = 3e-5
    solver = pipe_solver(pipe, boundaries=[cp.SurfaceInflow("inlet", mass_flow=mass_flow), cp.SurfaceOutlet("outlet")])
    assert solver.surface_inflow.sum() == pytest.approx(mass_flow / PROPS.density, rel=1e-12)


@pytest.mark.parametrize("make", [lambda: cp.Inflow("x-"), lambda: cp.Inflow("x-", 1.0, mass_flow=1.0),
                                  lambda: cp.SurfaceInflow("inlet"), lambda: cp.SurfaceInflow("inlet", 1.0, 1.0)])
def test_inflow_needs_velocity_or_mass_flow(make):
    with pytest.raises(cp.BoundaryError, match=r"give either velocity \[m/s\] or mass_flow \[kg/s\], not (both|neither)"):
        make()


def test_embedded_wall_option(pipe):
    with pytest.raises(cp.BoundaryError, match="no-slip' or 'free-slip'"):
        pipe_solver(pipe, embedded_wall="slip")


# --------------------------------------------------------------------------- solver errors
def test_time_step_above_the_limit_names_the_limit(pipe):
    """Moving gas (1 m/s along x): a forced Δt of 1 s is refused, quoting the limit it exceeds."""
    solver = pipe_solver(pipe)
    state = solver.initial_state(velocity=(1.0, 0.0, 0.0))
    limit = solver.stable_time_step(state, cfl=1.0)
    assert 0 < limit < 1.0
    with pytest.raises(cp.SolverError, match=rf"exceeds the convective stability limit {limit:.4g} s"):
        solver.step(state, 1.0)
    assert state.n_steps == 0 and state.time == 0.0
    solver.step(state, limit)  # the limit itself is allowed


@pytest.mark.parametrize("dt", [0.0, -1e-3, np.nan, np.inf])
def test_time_step_must_be_positive(pipe, dt):
    solver = pipe_solver(pipe)
    with pytest.raises(cp.SolverError, match="positive"):
        solver.step(solver.initial_state(), dt)


def test_nan_in_the_state_names_field_index_and_time(pipe):
    """A NaN written into one face velocity is reported with its field, face index and the time,
    before the step spreads it (through the linear solves) to the whole grid."""
    solver = pipe_solver(pipe)
    state = solver.initial_state()
    for _ in range(3):
        solver.step(state, 1e-3)
    faces = np.argwhere(solver.active[1])
    where = tuple(int(v) for v in faces[len(faces) // 2])
    state.u[1][where] = np.nan
    with pytest.raises(cp.SolverError) as err:
        solver.step(state, 1e-3)
    message = str(err.value)
    assert "u_y" in message and f"index {where}" in message and "t = 0.003 s" in message
    assert "step 4" in message


def test_nan_in_the_coupling_inputs(pipe):
    solver = pipe_solver(pipe)
    grid = solver.grid
    state = solver.initial_state()
    beta = [np.zeros(tuple(n + (a == d) for a, n in enumerate(grid.shape))) for d in range(3)]
    beta[2][3, 4, 5] = np.nan
    with pytest.raises(cp.SolverError, match=r"beta\[2\] passed to step is not finite at index \(3, 4, 5\)"):
        solver.step(state, 1e-3, beta=beta)
    eps = np.ones(grid.shape)
    eps[1, 2, 3] = np.inf
    with pytest.raises(cp.SolverError, match=r"eps_g passed to step is not finite at index \(1, 2, 3\)"):
        solver.step(state, 1e-3, eps_g=eps)


def test_bad_coupling_inputs(pipe):
    solver = pipe_solver(pipe)
    grid = solver.grid
    state = solver.initial_state()
    with pytest.raises(cp.SolverError, match="eps_g has shape"):
        solver.step(state, 1e-3, eps_g=np.ones((3, 3, 3)))
    eps = np.ones(grid.shape)
    fluid = tuple(int(v) for v in np.argwhere(cells_fluid(solver))[0])
    eps[fluid] = 0.0
    with pytest.raises(cp.SolverError, match=r"eps_g must lie in \(0, 1\]"):
        solver.step(state, 1e-3, eps_g=eps)
    with pytest.raises(cp.SolverError, match=r"beta\[0\] \(x-faces\) has shape"):
        solver.step(state, 1e-3, beta=[np.zeros(grid.shape)] * 3)
    beta = [-np.ones(tuple(n + (a == d) for a, n in enumerate(grid.shape))) for d in range(3)]
    with pytest.raises(cp.SolverError, match="negative"):
        solver.step(state, 1e-3, beta=beta)
    assert state.n_steps == 0


def cells_fluid(solver):
    return solver.unknown >= 0


# ------------------------------------------------------------------------------ continuity
def test_continuity_residual_every_step_pipe(pipe):
    """Surface inflow/outlet on the pipe; ε_g varying in space and time (a travelling wave,
    0.5–0.9) and a non-uniform β: the continuity residual is ≤ 1e-10 after every step."""
    solver = pipe_solver(pipe, boundaries=[cp.SurfaceInflow("inlet", velocity=0.05), cp.SurfaceOutlet("outlet")])
    grid = solver.grid
    centres = grid.cell_center_points()
    state = solver.initial_state(eps_g=np.full(grid.shape, 0.7))
    rng = np.random.default_rng(3)
    beta = tuple(rng.uniform(0.0, 50.0, tuple(n + (a == d) for a, n in enumerate(grid.shape))) for d in range(3))
    dt = 2e-3
    for n in range(12):
        eps = 0.7 + 0.2 * np.sin(300.0 * centres[..., 0] - 20.0 * (n + 1) * dt)
        info = solver.step(state, dt, eps_g=eps, beta=beta)
        assert info["continuity_residual"] <= 1e-10, (n, info["continuity_residual"])
    assert np.abs(state.u[0]).max() > 0.01  # the gas moves


def test_continuity_residual_every_step_box_patches(obstacle):
    """Box Inflow on x- (around the sphere, which closes part of it) and PressureOutlet on x+,
    free-slip y/z walls, no-slip sphere: residual ≤ 1e-10 after every step."""
    geom, cells = obstacle
    walls = [cp.Wall(face, slip=True) for face in ("y-", "y+", "z-", "z+")]
    solver = cp.GasSolver(cells, geom, PROPS, boundaries=[cp.Inflow("x-", 0.2), cp.PressureOutlet("x+")] + walls)
    state = solver.initial_state()
    for n in range(10):
        dt = solver.stable_time_step(state, cfl=0.5, dt_max=5e-3)
        info = solver.step(state, dt)
        assert info["continuity_residual"] <= 1e-10, (n, info["continuity_residual"])
    inflow = 0.2 * np.sum(cells.area_fraction[0][0]) * cells.grid.face_areas[0]
    assert solver.flow_rate(state, 0, cells.grid.shape[0]) == pytest.approx(inflow, rel=1e-10)


@pytest.mark.parametrize("angle", [0.0, 30.0])
def test_gas_at_rest_stays_at_rest_with_an_outlet_across_cut_cells(angle):
    """Hydrostatics with a surface outlet: a 10 × 50 × 2 cm box turned about z, gravity along its
    axis, pressure outlet on its top facets (which cut cells, some shared with the side walls).
    The outlet sees the exact hydrostatic head between each cell centre and its outlet facets,
    so gas at rest stays at rest (|u| ≤ 1e-12 m/s after 40 steps; it reached 0.9 m/s without)."""
    rot = trimesh.transformations.rotation_matrix(np.radians(angle), (0, 0, 1))
    box = trimesh.creation.box(extents=(0.1, 0.5, 0.02))
    box.apply_transform(rot)
    geom = cp.surface_geometry(box.vertices, box.faces)
    axis = rot[:3, :3] @ np.array([0.0, 1.0, 0.0])
    h = 0.008
    lo = geom.bounds[0] - 1.3 * h
    shape = tuple(int(np.ceil((geom.bounds[1][d] - lo[d]) / h + 1.3)) for d in range(3))
    grid = cp.Grid(tuple(lo), tuple(lo + h * np.array(shape)), shape)
    top = cp.select_facets(geom, plane=(0.25 * axis, axis))
    solver = cp.GasSolver(cp.cut_cells(grid, geom), geom, cp.GasProperties(1.2, 1.8e-5), gravity=tuple(-9.81 * axis),
                          boundaries=[cp.SurfaceOutlet(top, 0.0)], embedded_wall="free-slip")
    state = solver.initial_state()
    for _ in range(40):
        solver.step(state, 1e-3)
    assert max(np.abs(u).max() for u in state.u) < 1e-12
