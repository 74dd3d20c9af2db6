"""The geometry-driven scenes of examples/, short: small grids, few parcels, a fraction of a second.

Each run must conserve the solids inventory to round-off (parcels held + parcels out = parcels
seeded), keep every parcel in the fluid, and close the gas's continuity in every cell after every
step; then each scene's own physics: the rotated bed's pressure drop against the aligned bed's,
the beds' pressure drop against their weight, the hopper's discharge against Beverloo.
"""

import dataclasses
import os

import numpy as np
import pytest
import trimesh

import cutcell_pic as cp
from cutcell_pic.cli import load_scene

EXAMPLES = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "examples")


def run_scene(name, out, t_end, seed=None, **options):
    """Run examples/NAME.py (built with ``options``; its own seed unless ``seed``) to ``t_end`` with
    one output at the end."""
    scene = load_scene(os.path.join(EXAMPLES, f"{name}.py"), options)
    scene = dataclasses.replace(scene, output_interval=t_end, snapshots=1, seed=scene.seed if seed is None else seed)
    sim = cp.Simulation(scene, str(out), progress=False)
    seeded = float(sim.parcels.mass.sum())
    summary = sim.run(t_end=t_end)
    rows = np.genfromtxt(os.path.join(str(out), "monitors.csv"), delimiter=",", names=True)
    held = float(sim.parcels.mass.sum())
    assert held + summary["solids_mass_out"] == pytest.approx(seeded, rel=1e-12, abs=0)
    assert cp.points_in_fluid(sim.cells, scene.geometry, sim.parcels.position).all()
    assert rows["continuity_residual"].max() < 1e-10
    return sim, summary, rows


def window_mean(rows, t0, column="pressure_drop"):
    """Time-weighted mean of a monitor (the pressure drop) over t ≥ t0."""
    sel = rows["time"] >= t0
    return float(np.average(rows[column][sel], weights=rows["dt"][sel]))


def momentum_residual(sim, summary, rows):
    """What the run's books leave of the parcels' momentum along −g, over W A T: the gas (the monitored Δp),
    the solid-stress model and the walls (`stress_support`, `wall_support`) less the buoyant weight W, each
    integrated over the run from rest, against the parcels' momentum at its end."""
    area = sim.scene.bed_cross_section(sim.cells)
    g = np.asarray(sim.scene.gravity, dtype=float)
    momentum = float(sim.parcels.mass @ (sim.parcels.velocity @ (-g / np.linalg.norm(g))))
    books = sum(float(rows[key] @ rows["dt"]) for key in ("pressure_drop", "stress_support", "wall_support"))
    weight = summary["bed_weight_per_area"] * summary["time"]
    return ((books - weight) * area - momentum) / (weight * area)


def test_rotated_bed_carries_the_aligned_beds_pressure_drop(tmp_path):
    """The bed turned 30° about the vertical against the aligned one, over its first 40 ms, while
    the gas lifts the packed bed (no bubbles yet, so no bubbling noise): the pressure drops over
    20–40 ms agree within 3 % (a bound, not yet set against the seed-to-seed scatter), and the
    rotated bed's inflow is U × the bottom's area (float32 corners of box.stl).  In both the books close:
    the monitored Δp, the solid-stress model's and the walls' support (−0.21 W here, as the gas lifts the
    packed bed at 1.3 W) less the weight, over the 40 ms, give the parcels' momentum within 2 % of W A T
    (measured −0.6 / −0.9 %; −0.1 / −0.2 % and +0.2 / +0.2 % at Δt ≤ 0.5 / 0.25 ms): the monitor is the gas's
    share also over a floor on a grid plane whose lowest layer holds merged cut cells (the rotated bed)."""
    t_end = 0.04
    sim, summary, aligned = run_scene("uniform_bed", tmp_path / "aligned", t_end)
    assert abs(momentum_residual(sim, summary, aligned)) < 0.02
    sim, summary, rotated = run_scene("uniform_bed_rotated", tmp_path / "rotated", t_end)
    assert abs(momentum_residual(sim, summary, rotated)) < 0.02
    target = sim.cells.merge_target
    merged = (target >= 0) & (target != np.arange(target.size).reshape(target.shape))
    axis, floor, _ = sim.scene.end_layers(sim.cells)
    assert np.take(merged, floor, axis=axis).sum() > 10  # 38 merged cells in the lowest layer
    assert sim.gas.surface_inflow.sum() == pytest.approx(0.8 * 0.10 * 0.02, rel=1e-6)  # float32 box corners
    ratio = window_mean(rotated, 0.02) / window_mean(aligned, 0.02)
    assert abs(ratio - 1) < 0.03, f"rotated / aligned pressure drop {ratio:.4f}"


@pytest.mark.parametrize("name, tilt", [("uniform_bed_rotated", 1e-12), ("cylinder_bed", 0.03)])
def test_vertical_side_walls_hold_no_pack(tmp_path, name, tilt):
    """Garg's case 1a acts in packs that rest on a wall.  The rotated bed's four side walls and the gmsh
    cylinder's wall are vertical, as the aligned bed's box walls are, and hold nothing up: a pack along
    them, above the floor, is not held; joined to a pack on the floor, it is.  Their cut pieces' unit
    normals have g-components up to ~2e-15 (rotated box) and 0.02 (the cylinder's triangles, tilted by
    the faceting): counted as seats they held 142 cells up the rotated bed's sides and 5.8 % of the
    cylinder bed's weight (`benchmarks/stress_budget.py`)."""
    scene = load_scene(os.path.join(EXAMPLES, name + ".py"), {})
    sim = cp.Simulation(scene, str(tmp_path), progress=False)
    phase, cells = sim.mppic.particles, sim.cells
    axis = int(np.argmax(np.abs(scene.gravity)))
    layer = np.indices(cells.grid.shape)[axis]
    floor = int(np.flatnonzero(cells.volume_fraction.any(axis=tuple(a for a in range(3) if a != axis)))[0])
    walls = (cells.wall_area > 0) & (layer >= floor + 3) & (layer <= floor + 10)
    assert walls.sum() > 100
    assert np.abs(cells.wall_normal[walls] @ np.eye(3)[axis]).max() < tilt  # vertical, to the faceting
    assert not phase.wall_supported_packs(walls, scene.gravity).any()
    bottom = (cells.volume_fraction > 0) & (layer <= floor + 3)
    assert phase.wall_supported_packs(walls | bottom, scene.gravity)[walls].all()


def test_cylinder_bed_from_gmsh_carries_its_weight(tmp_path):
    """gmsh-meshed cylinder, inlet and outlet by physical group, 8 cells across: inflow = U × the
    inlet facets' area; the pressure drop over 0.1–0.2 s (the lifted bed) within 25 % of the bed
    weight per inlet area (it starts above the weight: the packed bed's drag exceeds it at
    0.8 m/s)."""
    sim, summary, rows = run_scene("cylinder_bed", tmp_path, 0.2, cell=0.0125, parcels=3000)
    area = sim.scene.cross_section
    assert area == pytest.approx(np.pi * 0.05 ** 2, rel=0.01)  # the faceted disc
    assert sim.gas.surface_inflow.sum() == pytest.approx(0.8 * area, rel=1e-12)
    ratio = window_mean(rows, 0.1) / summary["bed_weight_per_area"]
    assert 0.75 < ratio < 1.25, f"Δp / bed weight {ratio:.3f}"


def test_tube_bed_keeps_parcels_out_of_the_tube(tmp_path):
    """Obstacle tube in a 30 cm slab: no parcel within the tube's radius of its axis (measured
    from the STL's own axis, independent of the cut cells).  Over 20–60 ms the gas is still lifting
    the packed bed, whose drag exceeds its weight: Ergun's Δp/L at ε_s = 0.58 and 0.8 m/s is 1.43 ×
    the weight per height, less as the bed loosens (the aligned bed: 1.26 over the same window)."""
    sim, summary, rows = run_scene("tube_bed", tmp_path, 0.06, height=0.3, parcels=12000)
    tube = trimesh.load(os.path.join(EXAMPLES, "..", "geometries", "tube.stl"))
    axis_xz = sim.scene.geometry.bounds.mean(axis=0)[[0, 2]]
    radius = 0.5 * (tube.bounds[1][0] - tube.bounds[0][0])
    distance = np.linalg.norm(sim.parcels.position[:, [0, 2]] - axis_xz, axis=1)
    assert distance.min() > radius * np.cos(np.pi / 96), f"closest parcel {distance.min():.5f} m from the axis"
    ratio = window_mean(rows, 0.02) / summary["bed_weight_per_area"]
    assert 1.0 < ratio < 1.6, f"Δp / bed weight {ratio:.3f}"


def test_hopper_reports_its_discharge_against_beverloo(tmp_path):
    """1.25 cm cells (the outlet 3.2 cells across), 0.4 s: parcels leave, the held mass never rises
    and falls by exactly the mass counted out (`run_scene`), and summary.json carries the discharge
    rate beside Beverloo's W = C ρ_b √g (D_o − k d_p)^{5/2} = 0.58 · 1450 · √9.81 · (0.04 − 1.4 ·
    0.002)^{5/2} = 0.70 kg/s.  The mean rate over 0.2–0.4 s must lie within 40 % of it: the model
    has neither wall nor inter-particle friction (which Beverloo's C carries), and the parcels fall
    freely only in the cells the outlet cuts, so the rate depends on the cell (measured with case 1a
    along the cone's normal: 0.98 / 1.06 / 1.08 × here for seeds scene / 1 / 2, 0.70 / 0.73 /
    0.65 × over 0.3–0.6 s on 1 / 0.8 / 0.625 cm; with case 1a along g,
    the cone holding its pack as a floor: 0.92–1.03 × on 2 cm, 0.55 / 0.83 × here, 0.58–0.61 × on
    1–0.625 cm).  Before the parcels in outlet cells were freed of A_coll the pack stood on the
    outlet: 0 kg/s.  And the pack slides down the frictionless cone as a whole (mass flow): in the
    cylinder, 16–24 cm up, the parcels by the wall (r > 6 cm) move down at least half as fast as
    those by the axis (r < 4 cm); measured 3.0 / 2.5 / 2.1 × as fast, against 0.36 / 0.24 × with
    case 1a along g, where a channel over the outlet drained and the rest stood (funnel flow)."""
    sim, summary, rows = run_scene("hopper", tmp_path, 0.4, cell=0.0125, parcels_per_cell=6)
    x, v = sim.parcels.position, sim.parcels.velocity
    r = np.hypot(x[:, 0], x[:, 1])
    cylinder = (x[:, 2] > 0.16) & (x[:, 2] < 0.24)
    core, wall = v[cylinder & (r < 0.04), 2].mean(), v[cylinder & (r > 0.06), 2].mean()
    assert core < 0.0 and wall < 0.5 * core, f"down by the axis {-core:.4f} m/s, by the wall {-wall:.4f} m/s"
    assert np.all(np.diff(rows["parcels"]) <= 0)
    assert np.all(np.diff(rows["solids_mass_out"]) >= 0) and summary["solids_mass_out"] > 0
    beverloo = 0.58 * 0.58 * 2500.0 * np.sqrt(9.81) * (0.04 - 1.4 * 0.002) ** 2.5
    assert summary["references"]["beverloo_discharge_rate"] == pytest.approx(beverloo, rel=1e-12)
    assert 0.6 * beverloo <= summary["solids_outflow_rate"] <= 1.4 * beverloo
