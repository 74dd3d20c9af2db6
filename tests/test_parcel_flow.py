"""Parcels entering through inlets at a solids mass flow and leaving through outlets.

Ballistic parcels (no drag) in still gas: the injected mass must equal mass flow × time to within
one parcel, every parcel must stay in the fluid, and mass in = mass out + mass held exactly.
"""

import numpy as np

import cutcell_pic as cp


def zero_gas(cells):
    grid = cells.grid
    return ([np.zeros(a.shape) for a in cells.area_fraction], np.zeros(grid.shape), np.zeros(grid.shape),
            np.zeros(grid.shape + (3,)))


def run(phase, parcels, cells, dt, steps, rng):
    u, p, eps_s, v_s = zero_gas(cells)
    left_mass = 0.0
    for _ in range(steps):
        phase.inject(parcels, dt, rng)
        before = parcels.mass.sum()
        phase.advance(parcels, dt, u, p, eps_s, v_s, 1.2, 1.8e-5, (0.0, 0.0, -9.81))
        parcels.compact()
        left_mass += before - parcels.mass.sum()
    return left_mass


def test_box_inlet_delivers_its_mass_flow_and_the_open_face_lets_parcels_out():
    grid = cp.Grid((0, 0, 0), (0.1, 0.1, 0.2), (5, 5, 10))
    geom = cp.empty_geometry()
    cells = cp.cut_cells(grid, geom)
    inlet = cp.ParcelInlet(mass_flow=0.02, diameter=1e-3, density=2500.0, weight=10.0, velocity=(0, 0, -0.5),
                           face="z+", region=((0.02, 0.02), (0.08, 0.08)))
    settings = cp.ParticleSettings(drag_law="none", stress=cp.StressModel("none"), inlets=(inlet,),
                                   box_faces={"z-": "open"})
    phase = cp.ParticlePhase(cells, geom, settings)
    parcels = cp.Parcels(np.zeros((0, 3)), np.zeros((0, 3)), 1e-3, 2500.0, 10.0)
    dt, steps = 1e-3, 400
    left = run(phase, parcels, cells, dt, steps, np.random.default_rng(2))
    parcel_mass = 10.0 * 2500.0 * np.pi * 1e-9 / 6
    injected = left + parcels.mass.sum()
    assert abs(injected - 0.02 * dt * steps) <= parcel_mass * (1 + 1e-9)
    assert left > 0.3 * injected  # a free fall of 0.2 m takes ~0.17 s: most of it has left
    assert cp.points_in_fluid(cells, geom, parcels.position).all()
    xy = parcels.position[:, :2]
    assert (xy >= 0.02 - 1e-12).all() and (xy <= 0.08 + 1e-12).all()  # no tangential motion: stays over the patch


def test_hopper_surface_inlet_and_outlet_facets():
    geom = cp.load_geometry("geometries/hopper.stl")
    lo, hi = geom.bounds
    grid = cp.Grid(lo - 0.01, hi + 0.01, (12, 12, 22))
    cells = cp.cut_cells(grid, geom)
    top = cp.select_facets(geom, plane=((0, 0, hi[2]), (0, 0, 1)))
    bottom = cp.select_facets(geom, plane=((0, 0, lo[2]), (0, 0, 1)))
    inlet = cp.ParcelInlet(mass_flow=0.05, diameter=1e-3, density=2500.0, weight=20.0, velocity=(0, 0, -0.2),
                           facets=top)
    settings = cp.ParticleSettings(drag_law="none", stress=cp.StressModel("none"), inlets=(inlet,),
                                   outlet_facets=bottom, restitution_normal=0.5)
    phase = cp.ParticlePhase(cells, geom, settings)
    parcels = cp.Parcels(np.zeros((0, 3)), np.zeros((0, 3)), 1e-3, 2500.0, 20.0)
    dt, steps = 5e-4, 1200
    left = run(phase, parcels, cells, dt, steps, np.random.default_rng(3))
    parcel_mass = 20.0 * 2500.0 * np.pi * 1e-9 / 6
    assert abs(left + parcels.mass.sum() - 0.05 * dt * steps) <= parcel_mass * (1 + 1e-9)
    assert left > 0  # parcels found the outlet
    assert cp.points_in_fluid(cells, geom, parcels.position).all()
