"""The speed/accuracy and stability charts (benchmarks/charts.py) end to end at their quick setting.

Every point must come from a run recorded in its CSV (inputs, outcome, wall time, machine), every
PNG must show something, and the outcomes the seed reports must appear even in these short runs:
Snider's limiter lets the settling bed overpack (> 25% above ε_cp, or blow up) while Garg's model
with case 1a completes at the smaller time step, and exact cut cells hold the vessel volume better
than the staircase does.
"""

import csv
import os
import sys

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope="module")
def charts(tmp_path_factory):
    sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
    import charts as module

    out = tmp_path_factory.mktemp("charts")
    module.main(["--quick", "--out", str(out)])
    return out


def rows_of(out, name):
    with open(out / f"{name}.csv") as fh:
        return list(csv.DictReader(fh))


@pytest.mark.parametrize("name", ["accuracy", "staircase", "stability", "scaling"])
def test_every_point_is_a_recorded_run_and_every_chart_shows_it(charts, name):
    import matplotlib.image

    import json

    rows = rows_of(charts, name)
    assert rows
    with open(charts / "runs.jsonl") as fh:
        journal = [json.loads(line) for line in fh]
    recorded = {(j["sweep"], j.get("scene"), f"{j['wall_time']:.6g}") for j in journal}  # as the CSV writes it
    for r in rows:
        assert float(r["wall_time"]) > 0 and float(r["cpu_time"]) > 0
        assert r["status"] in ("completed", "blown up") and r["machine"] and r["date"] and r["code_commit"]
        assert (r["sweep"], r.get("scene"), r["wall_time"]) in recorded, r  # the run as it finished
    image = matplotlib.image.imread(str(charts / f"{name}.png"))
    assert image.shape[0] > 200 and image[..., :3].std() > 0.05  # not a blank canvas


def test_stability_map_shows_snider_failing_and_garg_case_1a_holding(charts):
    rows = rows_of(charts, "stability")
    snider = [r for r in rows if r["model"] == "snider"]
    assert snider and all(r["status"] == "blown up" or float(r["overshoot"]) > 0.25 for r in snider)
    smallest = min(float(r["dt"]) for r in rows)
    garg = [r for r in rows if r["model"] == "garg + case 1a" and float(r["dt"]) == smallest]
    assert garg and all(r["status"] == "completed" and float(r["overshoot"]) < 0.25 for r in garg)


def test_cut_cells_hold_the_vessel_volume_better_than_the_staircase(charts):
    rows = rows_of(charts, "staircase")
    for scene, cell in {(r["scene"], r["cell"]) for r in rows}:
        error = {r["cut_cells"]: float(r["volume_error"]) for r in rows if (r["scene"], r["cell"]) == (scene, cell)}
        assert error["exact"] < 0.5 * error["staircase"], (scene, cell, error)
        if scene == "hopper":  # an STL polyhedron: exact cut cells hold the volume it encloses to round-off
            assert error["exact"] < 1e-12, error


def test_accuracy_rows_carry_errors_and_scaling_an_exponent(charts):
    accuracy = [r for r in rows_of(charts, "accuracy") if r["status"] == "completed"]
    assert len(accuracy) >= 4 and all(np.isfinite(float(r["dp_error"])) for r in accuracy)
    for r in accuracy:
        if r["bed_height_error"] != "":  # every completed run but each scene's reference (its finest)
            assert np.isfinite(float(r["bed_height_error"])) and np.isfinite(float(r["profile_error"])), r
    assert sum(r["bed_height_error"] != "" for r in accuracy) >= len(accuracy) - 2
    scaling = rows_of(charts, "scaling")
    for kind in ("cells", "parcels"):  # 8x the cells (parcels fixed) or 16x the parcels (grid fixed), each timed
        # (which costs more is a timing, for the benchmark to show, not for a test to assert: on a fresh
        # machine the quick sweep's 16x the parcels once came out faster per step, 0.074 against 0.107 s)
        mine = sorted((r for r in scaling if r["varied"] == kind), key=lambda r: float(r[kind]))
        assert len(mine) >= 2 and float(mine[-1][kind]) > float(mine[0][kind]), kind
        assert all(np.isfinite(float(r["seconds_per_step"])) and float(r["seconds_per_step"]) > 0 for r in mine), kind
        assert np.isfinite(float(mine[0]["exponent"]))
