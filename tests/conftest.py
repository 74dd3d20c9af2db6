"""The suite's order: the longest test files first, so that `pytest -n auto --dist loadfile` hands them
out before the short ones and no worker is left running a long file alone at the end.

pytest-xdist queues the files by their number of tests unless told not to (``--no-loadscope-reorder``,
in pyproject.toml's addopts): that put the Kuipers jet's single 160 s test and the sedimentation
file's four (~170 s) last.  Measured one-worker seconds per file (warm, 2026-12-22) set the order here.
"""

LONGEST_FIRST = ("test_sedimentation.py", "test_kuipers_jet.py", "test_charts.py", "test_gas_cylinder.py",
                 "test_scenes.py", "test_gas_pipe.py", "test_parcels.py", "test_parcel_flow.py", "test_simulation.py")


def pytest_collection_modifyitems(items):
    rank = {name: k for k, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(LONGEST_FIRST)))  # stable: the rest keep their order
