"""Running scenes: outputs people use, restart that continues exactly, and clear errors."""

import json
import os

import numpy as np
import pytest

import cutcell_pic as cp
from cutcell_pic.cli import main
from cutcell_pic.output import read_series
from cutcell_pic.simulation import MONITOR_COLUMNS


def small_bed(**kw):
    """A 4 × 10 cm slab of 1 mm beads over a 0.6 m/s inflow (8 × 20 × 1 cells, 600 parcels)."""
    walls = [cp.Wall(face, slip=True) for face in ("x-", "x+", "z-", "z+")]
    args = dict(name="small_bed", grid=cp.Grid((0, 0, 0), (0.04, 0.10, 0.005), (8, 20, 1)),
                gas=cp.GasProperties(1.2, 1.8e-5), gravity=(0.0, -9.81, 0.0),
                boundaries=walls + [cp.Inflow("y-", 0.6), cp.PressureOutlet("y+", 0.0)],
                solids=cp.Solids(((0, 0, 0), (0.04, 0.03, 0.005)), 0.5, 1e-3, 2500.0, parcels=600),
                t_end=0.02, dt_max=5e-4, output_interval=0.01, snapshots=1)
    args.update(kw)
    return cp.Scene(**args)


def test_run_writes_monitors_summary_vtk_and_pictures(tmp_path):
    sim = cp.Simulation(small_bed(), str(tmp_path), progress=False)
    summary = sim.run()
    monitors = np.genfromtxt(tmp_path / "monitors.csv", delimiter=",", names=True)
    for column in ("time", "pressure_drop", "parcels", "max_solids_fraction", "wall_time", "stress_support",
                   "wall_support"):
        assert column in monitors.dtype.names
    assert monitors["time"][-1] == pytest.approx(0.02)
    assert (monitors["parcels"] == 600).all()
    saved = json.loads((tmp_path / "summary.json").read_text())
    assert saved["status"] == "completed" and saved["bed_weight_per_area"] == pytest.approx(summary["bed_weight_per_area"])
    # the bed weight per area is the buoyant weight of the parcels over the cross-section
    weight = sim.parcels.mass.sum() * (1 - 1.2 / 2500) * 9.81 / (0.04 * 0.005)
    assert saved["bed_weight_per_area"] == pytest.approx(weight, rel=1e-12)
    entries = read_series(tmp_path / "vtk" / "series.pvd")
    assert [t for t, _ in entries][::2] == pytest.approx([0.0, 0.01, 0.02])
    import pyvista as pv

    grid = pv.read(entries[-2][1])
    assert np.allclose(np.asarray(grid.cell_data["pressure"]), sim.state.p.ravel(order="F"))
    points = pv.read(entries[-1][1])
    assert points.n_points == 600
    for name in ("final.png", "pressure_drop.png", "snapshot_0000.png"):
        from matplotlib.image import imread

        img = imread(tmp_path / name)
        assert img.std() > 0.05


def fed_bed():
    """`small_bed` with parcels poured in through its top (~5 parcels a step) and an output every
    15 steps (0.0075 s), so that a checkpoint does not fall on one of the run's full deposits after
    sorting (every 20 steps)."""
    inlet = cp.ParcelInlet(mass_flow=0.13, diameter=1e-3, density=2500.0, weight=10.0, velocity=(0.0, -0.5, 0.0),
                           face="y+")
    return small_bed(particles=cp.ParticleSettings(inlets=(inlet,)), output_interval=0.0075)


@pytest.mark.parametrize("threads", [1, 2])
def test_restart_continues_exactly(tmp_path, threads):
    """With parcels poured in every step, also on two parcel threads, whose deposited sums split
    where the parcels are split: a step's ranges split the parcels it moved, a fresh deposit splits
    them with the new ones, so the run deposits afresh when it writes a checkpoint, as the restarted
    run does.  Restarting on another number of threads warns that it continues to round-off only."""
    whole = cp.Simulation(fed_bed(), str(tmp_path / "whole"), progress=False, threads=threads)
    whole.run()
    assert len(whole.parcels) > 700
    first = cp.Simulation(fed_bed(), str(tmp_path / "split"), progress=False, threads=threads)
    first.run(t_end=0.0075)
    assert first.state.n_steps % 20 != 0
    second = cp.Simulation(fed_bed(), str(tmp_path / "split"), progress=False, threads=threads)
    second.run(restart=str(tmp_path / "split" / "checkpoint.npz"))
    assert second.state.time == whole.state.time and second.state.n_steps == whole.state.n_steps
    np.testing.assert_array_equal(second.parcels.position, whole.parcels.position)
    np.testing.assert_array_equal(second.state.p, whole.state.p)
    for a, b in zip(second.state.u, whole.state.u):
        np.testing.assert_array_equal(a, b)
    assert json.loads((tmp_path / "split" / "summary.json").read_text())["threads"] == threads
    if threads > 1:
        other = cp.Simulation(fed_bed(), str(tmp_path / "other"), progress=False)
        with pytest.warns(UserWarning, match="2 parcel threads, this one has 1: it continues the run to round-off"):
            other._load_checkpoint(str(tmp_path / "split" / "checkpoint.npz"))


def test_restart_into_an_earlier_versions_monitors_keeps_its_rows(tmp_path):
    """A run whose monitors.csv an earlier version wrote, without the stress and wall columns, restarted:
    its rows are kept (nan in the columns they lack) and the new rows line up under today's header;
    the summary's shares come from the rows that have them."""
    first = cp.Simulation(small_bed(), str(tmp_path), progress=False)
    first.run(t_end=0.01)
    path = tmp_path / "monitors.csv"
    old = [line.split(",")[:8] for line in path.read_text().splitlines()]
    path.write_text("\n".join(",".join(fields) for fields in old) + "\n")
    second = cp.Simulation(small_bed(), str(tmp_path), progress=False)
    summary = second.run(restart=str(tmp_path / "checkpoint.npz"))
    rows = np.genfromtxt(path, delimiter=",", names=True)
    assert rows.dtype.names == MONITOR_COLUMNS and len(rows) == second.state.n_steps
    earlier = rows["time"] <= 0.01 + 1e-12
    np.testing.assert_array_equal(rows["pressure_drop"][earlier], [float(f[2]) for f in old[1:]])
    assert np.isnan(rows["stress_support"][earlier]).all() and np.isfinite(rows["stress_support"][~earlier]).all()
    assert summary["stress_support_over_bed_weight"] is not None


def test_bad_input_is_a_clear_error(tmp_path, capsys):
    assert main(["run", str(tmp_path / "missing.py"), "--no-progress"]) == 2
    assert "scene script not found" in capsys.readouterr().err
    outside = small_bed(solids=cp.Solids(((1.0, 1.0, 1.0), (2.0, 2.0, 2.0)), 0.5, 1e-3, 2500.0, parcels=10))
    with pytest.raises(cp.ParcelError, match="no fluid"):
        cp.Simulation(outside, str(tmp_path), progress=False)


def test_a_blow_up_stops_with_time_cell_and_field_and_keeps_the_checkpoint(tmp_path):
    sim = cp.Simulation(small_bed(t_end=0.03), str(tmp_path), progress=False)
    sim.run(t_end=0.01)
    sim.state.p[3, 5, 0] = np.nan  # what a diverging run looks like
    with pytest.raises(cp.SimulationError, match=r"not finite.*index \(3, 5, 0\).*checkpoint"):
        sim.run(t_end=0.03)
    saved = json.loads((tmp_path / "summary.json").read_text())
    assert saved["status"] == "failed"
    with np.load(tmp_path / "checkpoint.npz") as data:
        assert float(data["time"]) == pytest.approx(0.01) and np.isfinite(data["p"]).all()
    assert os.path.getsize(tmp_path / "checkpoint.npz") > 0


def test_too_few_parcels_for_the_grid_is_named_before_the_first_step(tmp_path):
    """20 parcels for the 8 × 6 bed cells: each carries more solids than a cell holds, so the first
    deposit exceeds ε_s = 1; the error says so (and how to fix it) when the run is set up, before any
    output is written, not that the stress model failed."""
    few = small_bed(solids=cp.Solids(((0, 0, 0), (0.04, 0.03, 0.005)), 0.5, 1e-3, 2500.0, parcels=20))
    with pytest.raises(cp.CouplingError, match=r"before the first step: the seeded parcels are too few .*seed more"):
        cp.Simulation(few, str(tmp_path), progress=False)
    assert not os.listdir(tmp_path)


def test_cli_seed_gives_other_random_numbers_and_repeats_itself(tmp_path):
    """``cutcell-pic run SCRIPT --seed N`` replaces the scene's seed: the same seed repeats a run
    bit for bit (parcels and gas after 0.01 s of steps, the checkpoint written at the end), another
    seeds other parcel positions; summary.json records it, and ``--threads 2`` as its threads."""
    script = tmp_path / "bed.py"
    script.write_text("import sys\nsys.path.insert(0, %r)\nfrom test_simulation import small_bed\n"
                      "scene = small_bed(t_end=0.01)\n" % os.path.dirname(os.path.abspath(__file__)))
    runs = {}
    for name, seed in (("a", 3), ("b", 3), ("c", 4)):
        out = tmp_path / name
        assert main(["run", str(script), "--out", str(out), "--seed", str(seed), "--no-progress"]) == 0
        assert json.loads((out / "summary.json").read_text())["seed"] == seed
        with np.load(out / "checkpoint.npz") as data:
            assert float(data["time"]) == pytest.approx(0.01) and int(data["n_steps"]) > 10
            runs[name] = {key: data[key].copy() for key in ("parcel_position", "parcel_velocity", "p", "u1")}
    for key in runs["a"]:
        np.testing.assert_array_equal(runs["a"][key], runs["b"][key])
    assert runs["a"]["parcel_position"].shape == runs["c"]["parcel_position"].shape
    assert not np.allclose(runs["a"]["parcel_position"], runs["c"]["parcel_position"])
    out = tmp_path / "d"
    assert main(["run", str(script), "--out", str(out), "--seed", "3", "--threads", "2", "--no-progress"]) == 0
    saved = json.loads((out / "summary.json").read_text())
    assert saved["threads"] == 2 and saved["status"] == "completed"


@pytest.mark.parametrize("down", [-1, 1])
@pytest.mark.parametrize("floor", ["inlet", "wall", "outlet"])
def test_pressure_drop_is_the_weight_the_gas_carries(floor, down):
    """Parcels held on a lattice (2 per cell and axis, the lowest 4 of 8 layers, ε_s = 0.29) fall at 1 m/s
    through gas at rest over a box inlet at 0 m/s, a wall, or a pressure outlet (then under a wall), with
    gravity along −y or +y: their drag is the same in every column, so the gas stays at rest and its pressure
    balances that drag and its own weight.  The gas field carries Σ_p β̃_p V_p · 1 m/s (drag) + Σ_c D_c G_c
    (the pressure force the parcels read: D_c their solids volume in cell c, G_c = −∂p/∂x_up as the mean of
    its open faces' differences, the lowest layer's from its one interior face) − ρ_g |g| Σ_p V_p (buoyancy:
    the bed weight is buoyant); the monitored Δp (`Scene.pressure_drop_monitor`, as `Simulation` builds it)
    is that over the section to 1e-9.  The inlet and the wall are closed to the parcels: the lowest cell's
    drag is already in p_0 − p_1 and the carry is ½ ε_s (p_0 − p_1), the pressure force alone (carried in
    full, Δp reads 12.9 % high here; not carried, 5.3 % low).  The outlet is open: an eighth of the drag
    (half the lowest cell's) lies on its faces, which take it between p_0 and the outlet, outside the
    taps, and the taps carry the lowest layer out by ½ (p_0 − p_1) for it and for the parcels' pressure
    force in the half cell: with the lattice uniform in each cell, exactly (read as closed,
    ½ ε_s (p_0 − p_1), 9.1 % low)."""
    low, high = ("y-", "y+") if down < 0 else ("y+", "y-")
    floor_bc, top_bc = {"inlet": (cp.Inflow(low, 0.0), cp.PressureOutlet(high, 0.0)),
                        "wall": (cp.Wall(low, slip=True), cp.PressureOutlet(high, 0.0)),
                        "outlet": (cp.PressureOutlet(low, 0.0), cp.Wall(high, slip=True))}[floor]
    bed = ((0, 0, 0), (0.04, 0.04, 0.03)) if down < 0 else ((0, 0.04, 0), (0.04, 0.08, 0.03))
    scene = small_bed(grid=cp.Grid((0, 0, 0), (0.04, 0.08, 0.03), (4, 8, 3)), gravity=(0.0, down * 9.81, 0.0),
                      boundaries=[cp.Wall(face, slip=True) for face in ("x-", "x+", "z-", "z+")] + [floor_bc, top_bc],
                      solids=cp.Solids(bed, 0.3, 1e-3, 2500.0, parcels_per_cell=8))
    sim = cp.Simulation(scene, progress=False)
    cells, gas, mppic = sim.cells, sim.gas, sim.mppic
    floor_faces = mppic.particles.face_lattice[1][:, 0 if down < 0 else -1, :]
    assert (floor_faces > 0).all() if floor == "outlet" else not floor_faces.any()
    h = np.asarray(cells.grid.spacing)
    sub = [(np.arange(2 * n) + 0.5) * s / 2 for n, s in zip((4, 4, 3), h)]
    sub[1] = sub[1] + (0.0 if down < 0 else 0.04)
    points = np.stack(np.meshgrid(*sub, indexing="ij"), axis=-1).reshape(-1, 3)
    parcels = cp.Parcels(points, np.tile([0.0, down * 1.0, 0.0], (len(points), 1)), 1e-3, 2500.0, 70.0)
    parcels.drag[:] = 2e4
    mppic.parcels = parcels
    eps_s, _, beta, v_face = mppic.deposit()
    state = gas.initial_state(eps_g=1.0 - eps_s)
    for _ in range(3):
        gas.step(state, 1e-3, eps_g=1.0 - eps_s, beta=beta, v_s=v_face, eps_dt=1e-3)
    assert np.abs(state.u[1]).max() < 1e-9
    p_up = state.p if down < 0 else state.p[:, ::-1]  # along the upward direction
    face_gradient = (p_up[:, :-1] - p_up[:, 1:]) / h[1]  # −∂p/∂x_up on the interior y-faces
    cell_gradient = np.concatenate([face_gradient[:, :1], 0.5 * (face_gradient[:, :-1] + face_gradient[:, 1:]),
                                    face_gradient[:, -1:]], axis=1)
    solids = (eps_s * cells.fluid_volume) if down < 0 else (eps_s * cells.fluid_volume)[:, ::-1]
    carried = (float((parcels.drag * parcels.volume).sum()) * 1.0 + float((solids * cell_gradient).sum())
               - scene.gas.density * 9.81 * float(parcels.volume.sum())) / (0.04 * 0.03)
    assert sim.pressure_monitor(state.p, eps_s) == pytest.approx(carried, rel=1e-9)
