"""Wall time of a scene's run with the banded-Cholesky pressure solver against the choice "auto"
made before it (sparse LU below `GasSolver.AMG_THRESHOLD` unknowns, AMG above), in one process,
alternating, so that both see the same machine.

    python benchmarks/bench_pressure_solvers.py [SCENE ...] [--t-end T] [--repeat N]

e.g. ``kuipers_jet --t-end 3`` (README: 19.9 / 17.9 s against 28.1 / 27.6 s on one core, measured
before the warm-up run was added, so the first 19.9 s included loading the kernels).  The
scenes run with their own seed and one output at the end; the two solvers give the same physics
to round-off, and Garg's sign tests on a bed at rest turn that into other realizations within a
few steps, so the step counts differ a little.
"""

import argparse
import dataclasses
import os
import sys
import tempfile
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import cutcell_pic as cp  # noqa: E402
from cutcell_pic.cli import load_scene  # noqa: E402
from cutcell_pic.gas import GasSolver  # noqa: E402

EXAMPLES = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "examples")


def timed_run(name, t_end, banded_work):
    GasSolver.BANDED_WORK = banded_work
    scene = load_scene(os.path.join(EXAMPLES, f"{name}.py"), {})
    scene = dataclasses.replace(scene, output_interval=t_end, snapshots=0)
    sim = cp.Simulation(scene, tempfile.mkdtemp(), progress=False)
    t0, c0 = time.perf_counter(), time.process_time()
    sim.run(t_end=t_end)
    return sim.gas.pressure_solver, time.perf_counter() - t0, time.process_time() - c0, sim.state.n_steps


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("scenes", nargs="*", default=["kuipers_jet"])
    ap.add_argument("--t-end", type=float, default=0.5)
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args()
    default = GasSolver.BANDED_WORK
    for name in args.scenes:
        timed_run(name, 0.01, default)  # loads numba's kernels: the first run would pay for it
        for _ in range(args.repeat):
            for work in (default, 0.0):
                solver, wall, cpu, steps = timed_run(name, args.t_end, work)
                print(f"{name:22s} {solver:7s} {wall:8.1f} s wall {cpu:8.1f} s CPU  {steps} steps", flush=True)
    GasSolver.BANDED_WORK = default


if __name__ == "__main__":
    main()
