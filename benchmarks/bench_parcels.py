"""Throughput of the whole particle phase: parcel-steps per second at 10⁴, 10⁵ and 10⁶ parcels.

One step = interpolation, implicit drag, Garg's frictional correction, the move and the facet/box
wall collisions (`ParticlePhase.advance`, which scatters each moved parcel at its new position) +
the deposited fields (ε_s, v_s, drag to the faces: ``deposit(parcels, appended=0)``) — everything
the parcels cost in an MPPIC step except the gas solve, in `MPPIC.step`'s order.  Two scenes: a box (no cut cells) and the conical hopper
(geometries/hopper.stl, parcels against cut walls).  One core (NUMBA_NUM_THREADS=1, the process
pinned to one CPU), after JIT warm-up, parcels sorted by cell once before timing; the gas is at
rest with hydrostatic pressure.  Wall-clock and CPU (process) seconds are both recorded: on a
shared machine the CPU time is the steadier of the two.  ``--threads K`` runs the parcel kernels on
K threads (`ParticlePhase`), the process pinned to K CPUs; its CPU time is the sum over them.
The grid is 32 × 32 × 64 cells at every parcel count (0.3 / 3 / 30 parcels per filled cell);
``--per-cell P`` instead scales it, m × m × 2m cells with m = (parcels / P)^⅓, so that every count
runs at about P parcels per filled cell, as a scene would (m = 32 at 10⁶ and P = 30).

    python benchmarks/bench_parcels.py [--quick] [--cpu N] [--threads K] [--per-cell P] [--instructions | --transfers]

Writes benchmarks/results/parcels_throughput.csv (_threadsK for K > 1, _per_cellP with --per-cell) and
the .png of all of them; prints the table and the fitted exponent of time per step against parcel count.  ``--instructions`` instead counts the instructions
and cycles per parcel-step with Linux `perf stat` (two runs per case, k and k + K steps, the
difference over K: the set-up cancels), into parcels_instructions.csv: on a shared machine whose
timings scatter by ±15 % the instruction count repeats to ~1 % (the cycles scatter as the
times do).  ``--transfers`` times what the step cannot do without, the trilinear gather of the five
packs and the scatter to the four sums for the parcels in interior cells, with no physics
(`_transfers_only`), into parcels_transfers.csv: the ceiling those transfers alone set.
"""

import os

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import csv  # noqa: E402
import datetime  # noqa: E402
import platform  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
from numba import njit  # noqa: E402

import cutcell_pic as cp  # noqa: E402
from cutcell_pic.interpolate import grid_coordinates  # noqa: E402
from cutcell_pic.particles import _gather_plain_all, _parcel_volume, _scatter_plain_all  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
RESULTS = os.path.join(HERE, "results")


def scene(name, shape=(32, 32, 64)):
    if name == "box":
        geom = cp.empty_geometry()
        grid = cp.Grid((0, 0, 0), (0.2, 0.2, 0.4), shape)
        region = ((0, 0, 0), (0.2, 0.2, 0.2))
    else:
        geom = cp.load_geometry(os.path.join(HERE, "..", "geometries", "hopper.stl"))
        lo, hi = geom.bounds
        grid = cp.Grid(lo - 0.005, hi + 0.005, shape)
        region = (lo, (hi[0], hi[1], 0.25))
    return geom, grid, cp.cut_cells(grid, geom), region


def prepared(name, n_parcels, threads=1, shape=(32, 32, 64)):
    """The scene's parcels (sorted by cell) and phase after one step (JIT warm-up), the gas at rest
    with hydrostatic pressure: (grid, parcels, phase, advance, deposit), the last two the step's two
    halves (`ParticlePhase.advance`, then ``deposit(parcels, appended=0)``)."""
    geom, grid, cells, region = scene(name, shape)
    rng = np.random.default_rng(0)
    fluid_cells = float(cells.volume_fraction.sum())
    parcels = cp.seed_parcels(cells, geom, region, 0.4, 1e-3, 2500.0, parcels_per_cell=n_parcels / (fluid_cells / 2),
                              rng=rng, velocity=(0.0, 0.0, -0.1))
    parcels.velocity += rng.normal(0, 0.05, parcels.velocity.shape)
    phase = cp.ParticlePhase(cells, geom, cp.ParticleSettings(drag_law="gidaspow", stress=cp.StressModel("garg")),
                             threads=threads)
    u = [np.zeros(a.shape) for a in cells.area_fraction]
    p = -1.2 * 9.81 * grid.cell_center_points()[..., 2]
    parcels.sort_by_cell(grid)
    dt = 2e-4
    fields = list(phase.deposit(parcels)[:2])

    def advance():
        phase.advance(parcels, dt, u, p, fields[0], fields[1], 1.2, 1.8e-5, (0, 0, -9.81))

    def deposit():
        fields[:] = phase.deposit(parcels, appended=0)[:2]

    advance()  # warm-up / JIT
    deposit()
    return grid, parcels, phase, advance, deposit


def measure(name, n_parcels, steps, threads=1, shape=(32, 32, 64)):
    grid, parcels, phase, advance, deposit = prepared(name, n_parcels, threads, shape)
    wall = np.zeros(2)  # deposit (the fields from the advance's sums), advance
    cpu = np.zeros(2)
    for _ in range(steps):
        w0, c0 = time.perf_counter(), time.process_time()
        advance()
        w1, c1 = time.perf_counter(), time.process_time()
        deposit()
        w2, c2 = time.perf_counter(), time.process_time()
        wall += (w2 - w1, w1 - w0)
        cpu += (c2 - c1, c1 - c0)
    n = len(parcels)
    return {"scene": name, "parcels": n, "cells": grid.n_cells, "steps": steps,
            "seconds_per_step": wall.sum() / steps, "cpu_seconds_per_step": cpu.sum() / steps,
            "deposit_share": wall[0] / wall.sum(), "deposit_share_cpu": cpu[0] / cpu.sum(),
            "parcel_steps_per_second": n * steps / wall.sum(), "parcel_steps_per_cpu_second": n * steps / cpu.sum()}


@njit(cache=True, error_model="numpy")
def _transfers_only(position, velocity, weight, diameter, drag, lo, inv_h, shape, interior, pack_c, pack_g, pack_x,
                    pack_y, pack_z, cell_sums, face_sums, gather, scatter):
    """What every parcel in an interior cell costs before any physics: the plain trilinear gather of
    the five packs `_advance` reads (ε_s and v_s, ∇p, and per axis u_d, ∂τ/∂x_d, ∂χ/∂x_d) and the
    scatter to the cell and face sums it adds to, with the kernels' own helpers; the parcels stay
    where they are.  Returns the parcels counted."""
    dims = (shape[0], shape[1], shape[2])
    counted = 0
    for n in range(position.shape[0]):
        s0, s1, s2, ci, cj, ck = grid_coordinates(position[n, 0], position[n, 1], position[n, 2], lo, inv_h, dims)
        if not interior[ci, cj, ck]:
            continue
        counted += 1
        if gather:  # every value the physics reads, so that none is optimized away
            (es, vs0, vs1, vs2), (dpx, dpy, dpz, _), (ux, _, tx, cx), (uy, _, ty, cy), (uz, _, tz, cz) = \
                _gather_plain_all(pack_c, pack_g, pack_x, pack_y, pack_z, s0, s1, s2, dims, False)
            velocity[n, 0] = es * vs0 + dpx + ux + tx + cx
            velocity[n, 1] = vs1 + dpy + uy + ty + cy
            velocity[n, 2] = vs2 + dpz + uz + tz + cz
        if scatter:
            vp = _parcel_volume(weight[n], diameter[n])
            v = (velocity[n, 0], velocity[n, 1], velocity[n, 2])
            _scatter_plain_all(cell_sums, face_sums, s0, s1, s2, dims, vp, drag[n] * vp, v, False)
    return counted


def measure_transfers(name, n_parcels, repeats=15):
    """ns per interior parcel of `_transfers_only`: gather and scatter together, and each alone
    (medians of ``repeats`` passes), on a copy of the parcels' velocities and of the sums after one
    real step."""
    _, parcels, phase, _, _ = prepared(name, n_parcels)
    packs, pack_c, pack_g = phase._packs
    cell_sums = np.zeros_like(phase._sums[0][0])
    face_sums = tuple(np.zeros_like(a) for a in phase._sums[0][1])
    velocity = parcels.velocity.copy()
    row = {"scene": name, "parcels": len(parcels), "interior_parcels": None}
    for key, gather, scatter in (("both", True, True), ("gather", True, False), ("scatter", False, True)):
        args = (parcels.position, velocity, parcels.weight, parcels.diameter, parcels.drag, phase.lo, phase.inv_h,
                phase.shape, phase.interior, pack_c, pack_g, packs[0], packs[1], packs[2], cell_sums, face_sums,
                gather, scatter)
        row["interior_parcels"] = _transfers_only(*args)  # the first pass compiles and warms the caches
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            _transfers_only(*args)
            times.append(time.perf_counter() - t0)
        row[f"{key}_ns_per_parcel"] = float(np.median(times)) / row["interior_parcels"] * 1e9
    row["ceiling_parcel_steps_per_second"] = 1e9 / row["both_ns_per_parcel"]
    return row


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="10³–10⁴ parcels, a few steps (smoke test)")
    ap.add_argument("--cpu", type=int, default=None, help="the CPU to pin to (default: the last one allowed)")
    ap.add_argument("--threads", type=int, default=1, help="parcel kernel threads (pinned to that many CPUs)")
    ap.add_argument("--per-cell", type=float, default=None, metavar="P",
                    help="scale the grid with the parcel count: about P parcels per filled cell")
    ap.add_argument("--instructions", action="store_true", help="instructions and cycles per parcel-step (perf stat)")
    ap.add_argument("--transfers", action="store_true",
                    help="ns per parcel of the trilinear gather and scatter alone (the ceiling they set)")
    ap.add_argument("--case", nargs=3, metavar=("SCENE", "PARCELS", "STEPS"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if (args.instructions or args.transfers) and (args.threads != 1 or args.per_cell is not None):
        ap.error("--instructions and --transfers measure one thread on the fixed grid: no --threads or --per-cell")
    allowed = sorted(os.sched_getaffinity(0))
    cpu = args.cpu if args.cpu is not None else allowed[-1]
    if args.threads > len(allowed):
        sys.exit(f"--threads {args.threads}: only {len(allowed)} CPUs allowed")
    pinned = {cpu} if args.threads == 1 else set(allowed[-args.threads:])
    os.sched_setaffinity(0, pinned)
    if args.case:  # one measurement, for `count_instructions`' perf stat
        print(measure(args.case[0], int(args.case[1]), int(args.case[2]))["parcels"])
        return
    counts = (1_000, 10_000) if args.quick else (10_000, 100_000, 1_000_000)
    if args.instructions:
        count_instructions(counts, cpu, write=not args.quick)
        return
    if args.transfers:
        rows = [measure_transfers(name, n) for name in ("box", "hopper") for n in counts]
        for row in rows:
            print(f"{row['scene']:7s} {row['parcels']:>9d} parcels ({row['interior_parcels']} in interior cells): "
                  f"gather {row['gather_ns_per_parcel']:.0f} + scatter {row['scatter_ns_per_parcel']:.0f} -> both "
                  f"{row['both_ns_per_parcel']:.0f} ns per parcel, at most "
                  f"{row['ceiling_parcel_steps_per_second']:.3g} parcel-steps/s")
        if not args.quick:
            write_rows("parcels_transfers.csv", [dict(row, date=datetime.date.today().isoformat(),
                                                      machine=platform.processor() or platform.machine())
                                                 for row in rows])
        return
    rows = []
    for name in ("box", "hopper"):
        for n in counts:
            steps = max(3, min(50, int(2e6 / n)))
            m = 32 if args.per_cell is None else max(2, round((n / args.per_cell) ** (1 / 3)))
            row = measure(name, n, steps, args.threads, (m, m, 2 * m))
            row.update({"per_cell": args.per_cell or "", "machine": platform.processor() or platform.machine(),
                        "cpus": os.cpu_count(), "pinned_cpu": " ".join(map(str, sorted(pinned))),
                        "threads": args.threads, "date": datetime.date.today().isoformat()})
            rows.append(row)
            print(f"{name:7s} {row['parcels']:>9d} parcels  {row['parcel_steps_per_second']:.3g} parcel-steps/s wall, "
                  f"{row['parcel_steps_per_cpu_second']:.3g} per CPU second  "
                  f"({row['seconds_per_step'] * 1e3:.2f} ms/step wall, {row['cpu_seconds_per_step'] * 1e3:.2f} CPU; "
                  f"deposit {100 * row['deposit_share_cpu']:.0f}% of the CPU time)")
    for name in ("box", "hopper"):
        sel = [r for r in rows if r["scene"] == name]
        for key in ("seconds_per_step", "cpu_seconds_per_step"):
            slope = np.polyfit(np.log([r["parcels"] for r in sel]), np.log([r[key] for r in sel]), 1)[0]
            print(f"{name}: {key.replace('_', ' ')} ∝ parcels^{slope:.2f}")
    if args.quick:
        return
    suffix = ("" if args.threads == 1 else f"_threads{args.threads}") + \
        ("" if args.per_cell is None else f"_per_cell{args.per_cell:g}")
    write_rows(f"parcels_throughput{suffix}.csv", rows)
    plot()


def count_instructions(counts, cpu, write=True, base_steps=2):
    """Per scene and parcel count: `perf stat` of `measure` with base_steps and base_steps + K steps;
    (instructions, cycles) of the difference / (K · parcels)."""
    rows = []
    for name in ("box", "hopper"):
        for n in counts:
            extra = max(20, min(40, int(4e6 / n)))
            totals = []
            for steps in (base_steps, base_steps, base_steps + extra):  # the first fills numba's cache
                cmd = ["perf", "stat", "-x,", "-e", "instructions,cycles", sys.executable, os.path.abspath(__file__),
                       "--cpu", str(cpu), "--case", name, str(n), str(steps)]
                run = subprocess.run(cmd, capture_output=True, text=True, check=True)
                counted = {f[2].split(":")[0]: float(f[0]) for f in (line.split(",") for line in run.stderr.splitlines())
                           if len(f) > 2 and f[0].replace(".", "", 1).isdigit()}
                totals.append((counted["instructions"], counted["cycles"]))
                parcels = int(run.stdout.split()[-1])
            per = [(b - a) / (extra * parcels) for a, b in zip(*totals[1:])]
            row = {"scene": name, "parcels": parcels, "steps": extra, "instructions_per_parcel_step": per[0],
                   "cycles_per_parcel_step": per[1], "instructions_per_cycle": per[0] / per[1],
                   "machine": platform.processor() or platform.machine(), "pinned_cpu": cpu,
                   "date": datetime.date.today().isoformat()}
            rows.append(row)
            print(f"{name:7s} {parcels:>9d} parcels  {per[0]:7.0f} instructions and {per[1]:7.0f} cycles per parcel-step "
                  f"({row['instructions_per_cycle']:.2f} per cycle)")
    if write:
        write_rows("parcels_instructions.csv", rows)


def write_rows(name, rows):
    """The rows (dicts with the same keys) to results/NAME as CSV."""
    os.makedirs(RESULTS, exist_ok=True)
    with open(os.path.join(RESULTS, name), "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def plot():
    """Throughput against parcel count from the CSVs in results/ (one thread: CPU and wall-clock
    seconds; K threads: wall clock), to results/parcels_throughput.png."""
    import glob

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    for path in sorted(glob.glob(os.path.join(RESULTS, "parcels_throughput*.csv"))):
        with open(path) as f:
            rows = list(csv.DictReader(f))
        threads = int(rows[0].get("threads") or 1)
        per_cell = rows[0].get("per_cell")
        for name, colour in (("box", "C0"), ("hopper", "C1")):
            sel = [r for r in rows if r["scene"] == name]
            parcels = [float(r["parcels"]) for r in sel]
            wall = [float(r["parcel_steps_per_second"]) for r in sel]
            if per_cell:
                ax.loglog(parcels, wall, "d-.", color=colour, label=f"{name}, ~{float(per_cell):g} per cell, "
                          f"{'one thread' if threads == 1 else f'{threads} threads'} (wall)")
            elif threads == 1:
                ax.loglog(parcels, [float(r["parcel_steps_per_cpu_second"]) for r in sel], "o-", color=colour,
                          label=f"{name}, one thread (CPU time)")
                ax.loglog(parcels, wall, "s:", color=colour, label=f"{name}, one thread (wall clock)")
            else:
                ax.loglog(parcels, wall, "^--", color=colour,
                          label=f"{name}, {threads} threads on {threads} cores (wall)")
    ax.axhline(1e7, color="grey", ls="--", label="target 10⁷ (one core)")
    ax.set_xlabel("parcels")
    ax.set_ylabel("parcel-steps per second")
    ax.set_title("particle phase: deposit, drag, stress, move, walls")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(os.path.join(RESULTS, "parcels_throughput.png"), dpi=120)


if __name__ == "__main__":
    main()
