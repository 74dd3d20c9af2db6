"""The seed's spouted bed (the Kuipers jet), full size and length: 31 × 60 cells, 4,560 parcels, 3 s.

A file of its own so that pytest-xdist (``--dist loadfile``) runs it beside the other scenes.
"""

import numpy as np

from test_scenes import run_scene, window_mean

SEEDS = (0, 1, 2, 3, 4)


def test_kuipers_jet_carries_its_weight(tmp_path):
    """Five seeds (~20 s each): every run completes 3 s, and the pressure drop time-averaged over
    1.5–3 s and over the seeds is within 5 % of the bed weight per area, the issue's bound.  One run
    scatters by sd ~0.05 about the mean (README: ten CLI seeds 0.933–1.110, mean 0.988; seeds 0–2
    here 1.003 / 1.039 / 0.997 on an earlier machine, and seeds 0–4 0.947 / 0.961 / 0.969 / 0.960 / 1.098
    on another, mean 0.987, where three seeds' mean was 0.959), so a single seed would test the draw
    more than the model, and five give the mean to ~±2 %;
    summary.json records the stress model.  What scatters is the solid-stress model's net force on the
    parcels (`stress_support`, −0.06 to +0.05 of the weight in 3 s runs), not the coupling: in each run
    the gas, that force and the walls together carry the weight within 2 % (measured 0.1–0.5 %; the
    rest is the bed's change of momentum over the window)."""
    ratios = []
    for seed in SEEDS:
        _, summary, rows = run_scene("kuipers_jet", tmp_path / f"seed{seed}", 3.0, seed=seed)
        assert summary["status"] == "completed"
        weight = summary["bed_weight_per_area"]
        ratios.append(window_mean(rows, 1.5) / weight)
        carried = ratios[-1] + sum(window_mean(rows, 1.5, key) for key in ("stress_support", "wall_support")) / weight
        assert abs(carried - 1) < 0.02, f"seed {seed}: gas {ratios[-1]:.3f}, with the stress and walls {carried:.3f}"
        assert summary["solids"]["stress"] == {**summary["solids"]["stress"], "name": "exa-garg",
                                               "restitution": 0.0, "eps_hold": 0.64}
    mean = float(np.mean(ratios))
    assert abs(mean - 1) < 0.05, f"pressure drop / bed weight {mean:.3f} (seeds {SEEDS}: {np.round(ratios, 3)})"
