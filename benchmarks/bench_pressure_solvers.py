"""Wall time of a scene's run with the banded-Cholesky pressure solver against the choice "auto"
made before it (sparse LU below `GasSolver.AMG_THRESHOLD` unknowns, AMG above), in one process,
alternating, so that both see the same machine.

    python benchmarks/bench_pressure_solvers.py [SCENE ...] [--t-end T] [--repeat N]

e.g. ``kuipers_jet --t-end 3`` (README: 19.9 / 17.9 s against 28.1 / 27.6 s on one core, measured
before the warm-up run was added, so the first 19.9 s included loading the kernels).  The
scenes run with their own seed and one output at the end; the two solvers give the same physics
to round-off, and Garg's sign tests on a bed at rest turn that into other realizations within a
few steps, so the step counts differ a little.

``--factorizations`` instead times LAPACK's banded Cholesky (pbtrf) of a scene's pressure matrix
after 0.01 s, in the lower band storage the solver uses and in the upper one, alternating
(medians of ``--rounds``): the reason the solver stores the lower band.
"""

import argparse
import dataclasses
import os
import sys
import tempfile
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import numpy as np  # noqa: E402
import scipy.linalg as sla  # noqa: E402
from threadpoolctl import threadpool_limits  # noqa: E402

import cutcell_pic as cp  # noqa: E402
from cutcell_pic._gas_kernels import lower_band  # noqa: E402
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


def factorization_times(name, rounds):
    """(unknowns, half-bandwidth, median seconds of pbtrf on the lower band, on the upper band) for
    the scene's last pressure matrix of a 0.01 s run."""
    captured = []
    factorize = GasSolver._band_cholesky

    def kept(solver, matrix):
        captured.append((solver, matrix.copy()))
        return factorize(solver, matrix)

    GasSolver._band_cholesky = kept
    try:
        timed_run(name, 0.01, GasSolver.BANDED_WORK)
    finally:
        GasSolver._band_cholesky = factorize
    if not captured:
        raise SystemExit(f"{name}: its pressure solver is not the banded one")
    solver, matrix = captured[-1]
    n, w = matrix.shape[0], solver.band_width
    lower = np.zeros((w + 1, n))
    lower_band(matrix.indptr, matrix.indices, matrix.data, solver._band_position, lower)
    upper = np.zeros_like(lower)  # upper[w + i - j, j] = a_ij = a_ji = lower[j - i, i]
    for offset in range(w + 1):
        upper[w - offset, offset:] = lower[offset, :n - offset]
    times = {True: [], False: []}
    with threadpool_limits(limits=1, user_api="blas"):
        for _ in range(rounds):
            for is_lower, band in ((True, lower), (False, upper)):
                work = band.copy()
                t0 = time.perf_counter()
                sla.cholesky_banded(work, overwrite_ab=True, lower=is_lower, check_finite=False)
                times[is_lower].append(time.perf_counter() - t0)
    return n, w, float(np.median(times[True])), float(np.median(times[False]))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("scenes", nargs="*", default=["kuipers_jet"])
    ap.add_argument("--t-end", type=float, default=0.5)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--factorizations", action="store_true", help="pbtrf on the lower against the upper band")
    ap.add_argument("--rounds", type=int, default=30)
    args = ap.parse_args()
    if args.factorizations:
        for name in args.scenes:
            n, w, lower, upper = factorization_times(name, args.rounds)
            print(f"{name:22s} N = {n}, b = {w}: lower band {lower * 1e3:.2f} ms, upper band {upper * 1e3:.2f} ms "
                  f"(median of {args.rounds})", flush=True)
        return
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
