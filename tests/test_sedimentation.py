"""The seed's sedimentation in a vertical channel: the test a frictional model must pass.

Particles (d = 0.5 mm, ρ_p = 2500 kg/m³) start uniformly dispersed at ε_s = 0.3 in the middle of a
closed 4 × 20 cm channel (8 × 40 × 1 cells, air, pressure outlet on top) and settle.  With Garg's
model and the case 1a "always rebound" fix the bed must hold close packing (largest ε_s within 5%
of ε_cp = 0.6 for 5 s) and settle to the height inventory / (ε_cp × cross-section).  Without the
fix — and with Snider's limiter at MFIX's default P_s = 100 Pa — the model cannot sustain the
packing, the failure the seed reports: the bed overpacks far beyond ε_cp when the suspension lands.
"""

import numpy as np
import pytest

import cutcell_pic as cp

WIDTH, HEIGHT, DEPTH, EPS_CP = 0.04, 0.2, 0.005, 0.6
PPC = 40


def settle(model: str, case_1a: bool, t_end: float):
    grid = cp.Grid((0, 0, 0), (WIDTH, HEIGHT, DEPTH), (8, 40, 1))
    geom = cp.empty_geometry()
    cells = cp.cut_cells(grid, geom)
    slip = [cp.Wall(face, slip=True) for face in ("x-", "x+", "y-", "z-", "z+")]
    gas = cp.GasSolver(cells, geom, cp.GasProperties(1.2, 1.8e-5), gravity=(0, -9.81, 0),
                       boundaries=slip + [cp.PressureOutlet("y+", 0.0)])
    stress = cp.StressModel(model, eps_cp=EPS_CP, e1=0.3, e2=0.5, case_1a=case_1a)
    phase = cp.ParticlePhase(cells, geom, cp.ParticleSettings(drag_law="gidaspow", stress=stress,
                                                              restitution_normal=0.3))
    parcels = cp.seed_parcels(cells, geom, ((0, 0.05, 0), (WIDTH, 0.15, DEPTH)), 0.3, 5e-4, 2500.0,
                              parcels_per_cell=PPC, rng=1)
    inventory = parcels.volume.sum()
    sim = cp.MPPIC(gas, phase, parcels, parcel_cfl=0.05)  # Garg's model acts after a cell packs: small moves
    state = sim.initial_state()
    largest = 0.0
    while state.time < t_end:
        info = sim.step(state, min(sim.stable_time_step(state, 0.5), 2e-3))
        largest = max(largest, info["max_solids_fraction"])
    return sim, cells, inventory, largest


def test_garg_with_case_1a_holds_close_packing_and_settles_to_the_inventory_height():
    sim, cells, inventory, largest = settle("garg", True, 5.0)
    assert largest <= 1.05 * EPS_CP
    eps_s = sim.fields[0]
    assert abs((eps_s * cells.fluid_volume).sum() / inventory - 1) < 1e-12  # deposition conserves volume
    profile = eps_s.mean(axis=(0, 2))
    y = cells.grid.cell_centers(1)
    # bed surface: where the layer-averaged ε_s crosses ε_cp / 2
    k = int(np.flatnonzero(profile > 0.5 * EPS_CP).max())
    frac = (profile[k] - 0.5 * EPS_CP) / (profile[k] - profile[k + 1])
    surface = y[k] + frac * (y[k + 1] - y[k])
    expected = inventory / (EPS_CP * WIDTH * DEPTH)
    assert abs(surface - expected) <= cells.grid.spacing[1]
    assert np.abs(sim.parcels.velocity).mean() < 0.01  # the bed is at rest


@pytest.mark.parametrize("model", ["garg-without-1a", "snider"])
def test_without_the_fix_the_packing_is_not_held(model):
    """Garg without case 1a, and Snider's limiter (P_s = 100 Pa, β = 3, γ = 0.85), overpack the
    bed when the falling suspension lands: ε_s climbs more than 25% above ε_cp (or overfills)."""
    name, case_1a = ("garg", False) if model == "garg-without-1a" else (model, False)
    try:
        _, _, _, largest = settle(name, case_1a, 0.6)
    except cp.CouplingError:
        return
    assert largest > 1.25 * EPS_CP
