"""VTK time series (.vtr/.vtp + .pvd index) read back with pyvista, the snapshot picture and the pressure-drop plot."""

import os

import numpy as np
import pytest

import cutcell_pic as cp
from cutcell_pic.gas import GasState
from cutcell_pic.output import (VTKSeries, _running_mean, cell_centred_velocity, plot_pressure_drop, read_series,
                                second_half_mean, snapshot_png, time_average)

pv = pytest.importorskip("pyvista")
pv.OFF_SCREEN = True

HERE = os.path.dirname(os.path.abspath(__file__))
GEOMETRIES = os.path.join(os.path.dirname(HERE), "geometries")
SPHERE = os.path.join(GEOMETRIES, "sphere.stl")
BOX = os.path.join(GEOMETRIES, "box.stl")


def _state(cells, seed, time=0.0):
    """A GasState with random face velocities and pressure, so that every value written is checkable."""
    rng = np.random.default_rng(seed)
    shape = cells.grid.shape
    u = [rng.normal(size=tuple(n + (a == d) for a, n in enumerate(shape))) for d in range(3)]
    p = rng.uniform(-100.0, 100.0, size=shape)
    eps_s = np.where(cells.volume_fraction > 0, rng.uniform(0.0, 0.6, size=shape), 0.0)
    return GasState(u=u, p=p, eps_g=1.0 - eps_s, time=time), eps_s


@pytest.fixture(scope="module")
def scene():
    geom = cp.load_geometry(SPHERE)
    grid = cp.Grid(lo=(-0.06,) * 3, hi=(0.06,) * 3, shape=(10, 10, 10))
    cells = cp.cut_cells(grid, geom)
    parcels = cp.seed_parcels(cells, geom, ((-0.06,) * 3, (0.06, 0.06, 0.0)), 0.1, 1e-3, 2500.0,
                              parcels_per_cell=2, rng=0)
    parcels.velocity[:] = np.random.default_rng(5).normal(size=parcels.velocity.shape)
    return geom, cells, parcels


def _cut_cell(cells):
    """A cut cell (0 < κ < 1) whose C-order and VTK-order indices differ, and its VTK index."""
    nx, ny, nz = cells.grid.shape
    i, j, k = 2, 3, 7
    assert 0.0 < cells.volume_fraction[i, j, k] < 1.0
    n = i + nx * (j + ny * k)
    assert n != (i * ny + j) * nz + k
    return (i, j, k), n


def test_series_round_trip(scene, tmp_path):
    _, cells, parcels = scene
    nx, ny, nz = cells.grid.shape
    out = tmp_path / "run"
    series = VTKSeries(out, cells)
    state0, eps0 = _state(cells, 1, time=0.0)
    state1, eps1 = _state(cells, 2, time=0.25)
    paths0 = series.write(0.0, state0, eps_s=eps0, parcels=parcels)
    paths1 = series.write(0.25, state1, eps_s=eps1, parcels=parcels)
    assert [os.path.basename(p) for p in paths0 + paths1] == [
        "grid_00000.vtr", "parcels_00000.vtp", "grid_00001.vtr", "parcels_00001.vtp"]
    assert all(os.path.isfile(p) for p in paths0 + paths1)
    assert series.times == [0.0, 0.25]

    # the index: relative names, one entry per file with its time and part
    entries = read_series(out / "series.pvd")
    assert [t for t, _ in entries] == [0.0, 0.0, 0.25, 0.25]
    assert [os.path.realpath(p) for _, p in entries] == [os.path.realpath(p) for p in paths0 + paths1]
    text = (out / "series.pvd").read_text()
    assert 'part="0" file="grid_00000.vtr"' in text and 'part="1" file="parcels_00001.vtp"' in text
    assert str(tmp_path) not in text

    (i, j, k), n = _cut_cell(cells)
    for path, state, eps in ((paths0[0], state0, eps0), (paths1[0], state1, eps1)):
        mesh = pv.read(path)
        assert mesh.n_cells == nx * ny * nz
        assert {"volume_fraction", "cell_type", "solids_fraction", "gas_fraction", "gas_velocity",
                "pressure"} <= set(mesh.cell_data.keys())
        assert mesh.field_data["TimeValue"][0] == state.time
        np.testing.assert_allclose(mesh.cell_centers().points[n], cells.grid.cell_center_points()[i, j, k],
                                   rtol=0, atol=1e-12)
        assert mesh.cell_data["volume_fraction"][n] == cells.volume_fraction[i, j, k]
        assert mesh.cell_data["pressure"][n] == state.p[i, j, k]
        assert mesh.cell_data["solids_fraction"][n] == eps[i, j, k]
        assert mesh.cell_data["gas_fraction"][n] == state.eps_g[i, j, k]
        u = state.u
        want = 0.5 * np.array([u[0][i, j, k] + u[0][i + 1, j, k], u[1][i, j, k] + u[1][i, j + 1, k],
                               u[2][i, j, k] + u[2][i, j, k + 1]])
        np.testing.assert_allclose(mesh.cell_data["gas_velocity"][n], want, rtol=1e-15, atol=0)
        # whole arrays in VTK order, and no velocity in covered cells
        np.testing.assert_array_equal(mesh.cell_data["pressure"], state.p.ravel(order="F"))
        covered = mesh.cell_data["volume_fraction"] == 0
        assert covered.any()
        assert np.all(mesh.cell_data["gas_velocity"][covered] == 0.0)

    cloud = pv.read(paths1[1])
    assert cloud.n_points == len(parcels) and cloud.n_verts == len(parcels)
    assert {"velocity", "diameter", "weight"} <= set(cloud.point_data.keys())
    np.testing.assert_array_equal(cloud.points[7], parcels.position[7])
    np.testing.assert_array_equal(cloud.point_data["velocity"][7], parcels.velocity[7])
    assert cloud.point_data["diameter"][7] == parcels.diameter[7]
    assert cloud.point_data["weight"][7] == parcels.weight[7]

    # ParaView's view of it: one series, two parts per time
    reader = pv.PVDReader(str(out / "series.pvd"))
    assert list(reader.time_values) == [0.0, 0.25]
    reader.set_active_time_value(0.25)
    blocks = reader.read()
    assert len(blocks) == 2
    grid_block = next(b for b in blocks if isinstance(b, pv.RectilinearGrid))
    cloud_block = next(b for b in blocks if isinstance(b, pv.PolyData))
    assert grid_block.cell_data["pressure"][n] == state1.p[i, j, k]
    assert cloud_block.n_points == len(parcels)


def test_cell_centred_velocity_is_the_face_mean(scene):
    _, cells, _ = scene
    nx, ny, nz = cells.grid.shape
    # u_x = x on the faces: the centre value is the cell-centre x; likewise y, z
    u = [np.broadcast_to(cells.grid.node_coordinates(0)[:, None, None], (nx + 1, ny, nz)),
         np.broadcast_to(cells.grid.node_coordinates(1)[None, :, None], (nx, ny + 1, nz)),
         np.broadcast_to(cells.grid.node_coordinates(2)[None, None, :], (nx, ny, nz + 1))]
    v = cell_centred_velocity(cells, u)
    fluid = cells.volume_fraction > 0
    np.testing.assert_allclose(v[fluid], cells.grid.cell_center_points()[fluid], rtol=0, atol=1e-15)
    assert np.all(v[~fluid] == 0.0)
    with pytest.raises(ValueError, match="one more face"):
        cell_centred_velocity(cells, [u[1], u[1], u[2]])


def test_index_is_valid_after_every_write_and_times_increase(scene, tmp_path):
    _, cells, _ = scene
    series = VTKSeries(tmp_path, cells)
    assert read_series(tmp_path / "series.pvd") == []  # a valid, empty index before the first write
    state, _ = _state(cells, 3)
    series.write(0.1, state)  # no eps_s: 1 − ε_g; no parcels: no parcel file
    assert [t for t, _ in read_series(tmp_path / "series.pvd")] == [0.1]
    assert not list(tmp_path.glob("parcels_*"))
    mesh = pv.read(tmp_path / "grid_00000.vtr")
    np.testing.assert_allclose(mesh.cell_data["solids_fraction"], (1.0 - state.eps_g).ravel(order="F"), atol=1e-15)
    assert list(pv.PVDReader(str(tmp_path / "series.pvd")).time_values) == [0.1]
    with pytest.raises(ValueError, match="increasing"):
        series.write(0.1, state)
    with pytest.raises(ValueError, match="one value per cell"):
        series.write(0.2, state, eps_s=np.zeros(3))
    assert [t for t, _ in read_series(tmp_path / "series.pvd")] == [0.1]  # refused writes leave the index alone


def test_no_parcels_gives_an_empty_point_file_and_left_parcels_are_not_written(scene, tmp_path):
    _, cells, parcels = scene
    state, eps = _state(cells, 4)
    none = cp.Parcels(np.empty((0, 3)), np.empty((0, 3)), 1e-3, 2500.0, 1.0)
    some = cp.Parcels(parcels.position.copy(), parcels.velocity.copy(), parcels.diameter, parcels.density,
                      parcels.weight)
    some.status[::2] = 1  # PARCEL_LEFT: out of the domain, not yet compacted
    series = VTKSeries(tmp_path, cells)
    empty_path = series.write(0.0, state, eps_s=eps, parcels=none)[1]
    half_path = series.write(1.0, state, eps_s=eps, parcels=some)[1]
    empty = pv.read(empty_path)
    assert empty.n_points == 0
    assert {"velocity", "diameter", "weight"} <= set(empty.point_data.keys())
    half = pv.read(half_path)
    assert half.n_points == len(parcels) - len(parcels.position[::2])
    np.testing.assert_array_equal(half.point_data["velocity"][0], parcels.velocity[1])
    reader = pv.PVDReader(str(tmp_path / "series.pvd"))
    assert list(reader.time_values) == [0.0, 1.0]
    reader.set_active_time_value(0.0)
    assert len(reader.read()) == 2


def _image(path):
    import matplotlib.image

    return matplotlib.image.imread(str(path))[..., :3]


def _not_blank(img, min_share):
    background = img[3, img.shape[1] // 2]
    differs = np.any(np.abs(img - background) > 0.05, axis=-1)
    assert img.std() > 0.1
    assert differs.mean() > min_share
    return differs


def test_snapshot_png_shows_the_slice_parcels_and_covered_cells(scene, tmp_path):
    _, cells, parcels = scene
    state, eps = _state(cells, 6, time=0.125)
    path = snapshot_png(tmp_path / "eps.png", cells, state, eps_s=eps, parcels=parcels, title="sphere")
    assert path == str(tmp_path / "eps.png")
    img = _image(path)
    assert img.shape[:2] == (900, 1200)
    _not_blank(img, 0.35)
    grey = np.all(np.abs(img - np.array([0x9A, 0x9A, 0x9A]) / 255) < 0.02, axis=-1)
    black = np.all(img < 0.05, axis=-1)
    assert grey.mean() > 0.05, "the covered corners of the sphere's box are grey"
    assert black[150:850, 100:950].sum() > 500, "the parcels are drawn"
    # without ε_s: coloured by gas speed, no parcels
    img = _image(snapshot_png(tmp_path / "speed.png", cells, state, window_size=(800, 600)))
    assert img.shape[:2] == (600, 800)
    _not_blank(img, 0.35)


def test_snapshot_png_up_is_against_gravity(tmp_path):
    geom = cp.load_geometry(BOX)  # the quasi-2D bed: thin in z, tall in y
    cells = cp.cut_cells(cp.Grid(lo=(0, 0, 0), hi=(0.1, 0.5, 0.02), shape=(8, 40, 2)), geom)
    state, _ = _state(cells, 7)
    eps = np.where(cells.grid.cell_center_points()[..., 1] < 0.2, 0.6, 0.0)  # a settled bed at the bottom
    rows = {}
    for g in (-9.81, 9.81):
        img = _image(snapshot_png(tmp_path / f"g{g}.png", cells, state, eps_s=eps, gravity=(0, g, 0)))
        bright = img.sum(axis=-1) > 1.6  # viridis yellow-green (ε_s = 0.6), not its dark purple (0)
        column = bright[:, 520:560].mean(axis=1)  # down the middle of the slab
        filled = np.flatnonzero(column > 0.5)
        assert filled.size > 100
        rows[g] = filled.mean()
    assert rows[-9.81] > 450 > rows[9.81], "the bed is at the bottom of the picture when gravity points down"


def test_pressure_drop_plot_and_second_half_mean(tmp_path):
    t = np.linspace(0.0, 2.0, 401)
    dp = 4900.0 * (1.0 - np.exp(-t / 0.1)) + 150.0 * np.sin(40.0 * t)
    path = plot_pressure_drop(tmp_path / "dp.png", t, dp, bed_weight_per_area=4900.0, title="bed")
    img = _image(path)
    assert img.shape[:2] == (750, 1200)
    differs = _not_blank(img, 0.03)
    assert differs.mean() < 0.6
    # with what the solid-stress model and the walls carried: one more line, drawn as a running mean
    steps = np.full(t.shape, t[1] - t[0])
    booked = _image(plot_pressure_drop(tmp_path / "books.png", t, dp, 4900.0, carried=4900.0 - dp, steps=steps))
    assert (np.abs(booked - img).max(axis=-1) > 0.1).sum() > 1000
    # a per-step series 10 t_k over steps of h: its mean over the span's steps, 10 (t − span/2 + h/2)
    h, span = t[1] - t[0], 0.1
    full = t >= span - h
    assert _running_mean(t, 10.0 * t, steps, span)[full] == pytest.approx(10.0 * (t[full] - span / 2 + h / 2),
                                                                         abs=1e-12)
    # a short step's large value weighs by its length: an impulse J over Δt adds J / span to the mean
    kick = np.where(np.arange(t.size) == 200, 1.0 / 1e-9, 0.0)
    short = steps.copy()
    short[200] = 1e-9
    assert _running_mean(t, kick, short, span)[200:219].max() == pytest.approx(1.0 / span, rel=1e-9)
    # uneven sampling: the trapezoidal average of a ramp over [1, 2] is its midpoint value
    ts = np.array([0.0, 0.5, 1.0, 1.1, 1.5, 2.0])
    t_half, mean = second_half_mean(ts, 10.0 * ts)
    assert t_half == 1.0 and mean == pytest.approx(15.0, rel=1e-14)
    assert second_half_mean([3.0], [7.0]) == (3.0, 7.0)
    with pytest.raises(ValueError):
        plot_pressure_drop(tmp_path / "bad.png", [0.0, 1.0], [1.0])


def test_time_average_standard_error_covers_a_correlated_series():
    """AR(1) series x_k = φ x_(k-1) + e_k (e ~ N(0, 1)), 400 independent runs of N samples: the standard error
    must match the exact spread of the mean, Var(x̄) = σ²/N [1 + 2 Σ_k (1 − k/N) φ^k] with σ² = 1/(1 − φ²),
    and its 95 % interval (±1.96 SE) must hold the true mean 0 in ~95 % of the runs.  σ/√N, which ignores the
    correlation (τ = (1 + φ)/(1 − φ) = 19 samples), would cover ~35 %."""
    from scipy.signal import lfilter

    phi, n, runs, burn, dt = 0.9, 10_000, 400, 200, 1e-3
    rng = np.random.default_rng(7)
    x = lfilter([1.0], [1.0, -phi], rng.standard_normal((runs, n + burn)), axis=1)[:, burn:]
    t = np.arange(n) * dt
    k = np.arange(1, n)
    var_exact = (1.0 + 2.0 * np.sum((1.0 - k / n) * phi ** k)) / (1.0 - phi ** 2) / n
    results = np.array([time_average(t, row, np.ones(n)) for row in x])
    means, errors, tau = results.T
    assert np.mean(errors ** 2) == pytest.approx(var_exact, rel=0.15)
    assert np.var(means) == pytest.approx(var_exact, rel=0.2)  # the series itself: 400 runs, ±7 %
    assert np.median(tau) == pytest.approx((1 + phi) / (1 - phi) * dt, rel=0.15)
    covered = np.mean(np.abs(means) <= 1.96 * errors)
    assert 0.91 <= covered <= 0.98  # binomial sd over 400 runs: 1.1 %
    naive = np.mean(np.abs(means) <= 1.96 * x.std(axis=1) / np.sqrt(n))
    assert naive < 0.5


def test_time_average_overstates_rather_than_understates_an_oscillation():
    """A random-phase oscillation over 20 periods plus white noise, unevenly sampled: whole periods cancel, which the
    window, closed after the first lobe, cannot see, so the estimate overstates the spread of the means over 400
    runs (~9×); it must not understate it.  The means are those of np.average with the weights."""
    rng = np.random.default_rng(3)
    n, runs = 4000, 400
    t = np.sort(rng.uniform(0.0, 2.0, n))
    w = np.gradient(t)
    means, errors = [], []
    for phase in rng.uniform(0, 2 * np.pi, runs):
        v = np.sin(2 * np.pi * 10.0 * t + phase) + 0.3 * rng.standard_normal(n)
        m, se, _ = time_average(t, v, w)
        assert m == pytest.approx(np.average(v, weights=w), rel=1e-12, abs=1e-15)
        means.append(m)
        errors.append(se)
    assert np.sqrt(np.mean(np.square(errors)) / np.var(means)) >= 1.0


def test_time_average_degenerate_input():
    assert time_average([0.0, 1.0, 2.0], [5.0, 5.0, 5.0], [1.0, 1.0, 1.0]) == (5.0, 0.0, 1.0)
    assert time_average([3.0], [7.0], [1.0]) == (7.0, None, None)
    with pytest.raises(ValueError):
        time_average([0.0, 1.0], [1.0], [1.0, 1.0])
