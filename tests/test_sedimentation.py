"""The seed's sedimentation in a vertical channel (examples/sedimentation.py): the test a
frictional model must pass.

With Garg's model and the case 1a "always rebound" fix the bed must hold close packing and settle to
the height inventory / (ε_cp × cross-section).  The largest ε_s stays within 5 % of ε_cp = 0.6 for
5 s (the peak is the landing of the falling suspension, at 0.13–0.17 s: 0.6185 in this test's
realization, 0.615–0.632 over seeds 0–7) and within 2 % once it has landed (t ≥ 0.5 s: 0.6052–0.6059
over seeds 0–7), at the scene's Δt ≤ 1 ms.  At 2 ms case 1a's rebound of each step's gravity
increment rattled the pack at e1 g Δt, its cells' ε_s stepping together by 0.0027 a step, and this
realization crowded the wall cell (0, 4) to 0.677 (1.13 ε_cp) at 5 s (docs/measurements.md).
Without the fix — and with Snider's limiter at MFIX-PIC's defaults
(P_s = 100 Pa, β = 3, γ = 0.85) — the model cannot sustain the packing, the failure the seed
reports: the bed overpacks far beyond ε_cp when the falling suspension lands.  The exa-garg
combination (MFIX-Exa's push, then Garg's rules from ε_hold = 0.64) holds the packing too.
"""

import json

import numpy as np
import pytest

import cutcell_pic as cp
from cutcell_pic.cli import load_scene

EPS_CP = 0.6


def settle(tmp_path, t_end, **options):
    scene = load_scene("examples/sedimentation.py", dict(t_end=t_end, **options))
    scene = cp.Scene(**{**scene.__dict__, "output_interval": t_end, "snapshots": 1})
    sim = cp.Simulation(scene, str(tmp_path), progress=False)
    try:
        sim.run()
    except cp.SimulationError:
        pass
    monitors = np.genfromtxt(tmp_path / "monitors.csv", delimiter=",", names=True)
    return sim, monitors, json.loads((tmp_path / "summary.json").read_text())


def test_garg_with_case_1a_holds_close_packing_and_settles_to_the_inventory_height(tmp_path):
    sim, monitors, summary = settle(tmp_path, 5.0)
    assert summary["status"] == "completed" and monitors["time"][-1] == pytest.approx(5.0)
    assert monitors["max_solids_fraction"].max() <= 1.05 * EPS_CP
    assert monitors["max_solids_fraction"][monitors["time"] >= 0.5].max() <= 1.02 * EPS_CP
    eps_s = sim.mppic.fields[0]
    inventory = sim.parcels.volume.sum()
    assert abs((eps_s * sim.cells.fluid_volume).sum() / inventory - 1) < 1e-12  # deposition conserves volume
    profile = eps_s.mean(axis=(0, 2))
    y = sim.cells.grid.cell_centers(1)
    k = int(np.flatnonzero(profile > 0.5 * EPS_CP).max())  # bed surface: layer mean crosses ε_cp / 2
    surface = y[k] + (profile[k] - 0.5 * EPS_CP) / (profile[k] - profile[k + 1]) * (y[k + 1] - y[k])
    width, depth = sim.cells.grid.hi[0], sim.cells.grid.hi[2]
    assert abs(surface - inventory / (EPS_CP * width * depth)) <= sim.cells.grid.spacing[1]
    assert np.abs(sim.parcels.velocity).mean() < 0.01  # the bed is at rest


@pytest.mark.parametrize("options,t_end", [(dict(case_1a=0), 3.0), (dict(model="snider"), 1.0)],
                         ids=["garg-without-1a", "snider"])
def test_without_the_fix_the_packing_is_not_held(tmp_path, options, t_end):
    """Snider's limiter overpacks as the suspension lands (0.974 at 0.19 s); Garg without case 1a later,
    as its pack fills (past 1.25 ε_cp at 2.46 s, 0.805)."""
    _, monitors, _ = settle(tmp_path, t_end, parcels_per_cell=10, **options)
    assert monitors["max_solids_fraction"].max() > 1.25 * EPS_CP


def test_exa_garg_holds_the_packing_and_comes_to_rest(tmp_path):
    """exa-garg: the largest ε_s stays within 10 % of ε_hold (Garg's rules) for 5 s and the bed comes
    to rest; the push (τ → ∞ at ε_cp) holds it looser than ε_cp (measured: layers 0.58 at the floor
    down to 0.42 at the surface), so no settled-height check against ε_cp.  The landing peaks at
    0.643–0.646 (seeds 1–4, Δt ≤ 1 ms); this realization's peak comes later, 0.678 (1.06 ε_hold) at
    2.4 s in the wall cell (7, 4), as a void opens under it in the wall column (0.41 in (7, 3)); at
    2 ms it peaked at the landing, 0.645."""
    sim, monitors, summary = settle(tmp_path, 5.0, model="exa-garg")
    assert summary["status"] == "completed" and monitors["time"][-1] == pytest.approx(5.0)
    assert monitors["max_solids_fraction"].max() <= 1.1 * 0.64
    assert sim.mppic.fields[0].max() <= EPS_CP
    assert np.abs(sim.parcels.velocity).mean() < 0.01
