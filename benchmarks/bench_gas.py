"""Benchmark of the gas solver `cutcell_pic.GasSolver`: accuracy on a cylinder and cost per step.

What it measures
----------------
(a) Accuracy: Schäfer & Turek (1996) case 2D-1, steady flow past a circular cylinder at
    Re = 20 (channel 2.2 m x 0.41 m, D = 0.1 m at (0.2, 0.2), ν = 1e-3 m²/s, ρ = 1, parabolic
    inflow U_max = 0.3 m/s, no-slip walls, pressure outlet), in a slab one cell thick and
    periodic in z, the cylinder a faceted obstacle of 128 sections.  Square cells h = D/10,
    D/20, D/40 (h must divide H = 0.41 m).  The coarsest grid starts from the undisturbed
    Poiseuille profile; each finer grid starts from the previous steady state interpolated
    onto it (grid sequencing, which only saves time: the steady state does not depend on the
    start).  Δt = 0.85 x the convective limit (`stable_time_step(cfl=1)`), held fixed so the LU
    factors are reused (reset only when the limit falls below Δt/0.95 or, at a check, exceeds Δt/0.7).  Steady = relative change of C_D per unit time below 1e-5 on two checks
    0.25 s apart.  C_D and C_L come from the control-volume momentum balance
    (`cutcell_pic.diagnostics.control_volume_force`) on the box [0.1, 0.35] x [0.1, 0.3];
    ``cd_spread`` is the largest relative difference to two other boxes (the evaluation's own
    error).  Reported per grid: C_D, C_L, error vs C_D = 5.57953, the observed order from the
    previous grid, wall and CPU seconds of that grid's run, steps, max continuity residual; and
    the reference-free order from the three grids (Richardson), with the extrapolated C_D.
(b) Cost: `solver.step` on a plain box (the whole 1 m³ grid box is the vessel: inflow 1 m/s at
    x-, pressure outlet at x+, no-slip walls, ρ = 1, μ = 1e-3) on n³ cells, two variants:
    ``constant`` (ε_g = 1, no drag, Δt = h/4 s fixed: the matrices never change, so whatever the
    solver factorises on the first step it reuses), and ``mppic`` (a nonuniform ε_g field,
    0.5..0.9, that moves every step, and the Ergun drag coefficient β it implies for 1 mm
    particles at rest, passed to `step` as in an MPPIC coupling, so every matrix changes every
    step; Δt = min(h/4, 0.8 x the convective limit)).  How the solver copes is its business (at
    f34275d: a fresh sparse LU of all four systems, three momentum components and the pressure,
    every step; since f1e2bcd: Gauss–Seidel for the momentum, with LU only as the fallback, and
    conjugate gradients preconditioned by the last pressure LU, refactorised only when CG
    fails); ``lus_first_step`` and ``lus_per_later_step`` count the factorisations (new objects
    in the solver's private factor cache).  ONE core: NUMBA_NUM_THREADS and the BLAS/OpenMP
    threads are set to 1 before numpy/numba are imported, and each case runs in a fresh
    subprocess (pinned to one CPU where the OS allows) that warms the JIT up on an 8³ grid
    first.  Per case: the first step (with the factorisations), then the mean of the next
    steps, split into momentum (assembly and solve of the three components), pressure assembly
    and pressure solve, with its LU where one is built (``info['momentum_seconds']``,
    ``info['assembly_seconds']``, ``info['solve_seconds']``); cell-steps per second; peak RSS
    (VmHWM of the case process, reset after the warm-up; for a killed case the largest VmRSS the
    driver saw); the fill nnz(L + U) summed over the cached factors.  A case that exceeds its
    time limit (``--limit``) or memory (address space capped at 85 % of RAM) is recorded as
    failed with the reason and the memory it had reached; a larger grid is then not run, and
    its row carries the time and memory that power laws fitted to the grids that ran predict.
    Exponents: least-squares fits seconds ~ cells^a (per step, first step, pressure solve,
    nnz(L + U), memory).

Outputs (in ``benchmarks/results/``; with ``--quick`` in ``benchmarks/results/quick/``):
``gas_cylinder.csv``, ``gas_cylinder.png`` (C_D error vs h, C_D history per grid),
``gas_cylinder_history.csv`` (C_D, C_L at every check),
``gas_throughput.csv``, ``gas_throughput.png`` (seconds per step vs cells, share of the parts,
peak memory).  Rows carry machine, CPU count, versions and date.  The machine may be shared:
CPU seconds (``cpu_s``) are reported beside wall seconds.

How to run
----------
    python benchmarks/bench_gas.py                 # full: D/10, D/20, D/40; 16³ .. 48³, 64³ and 128³ tried
    python benchmarks/bench_gas.py --quick         # D/10, D/20; 16³, 24³ (about 2 min)
    python benchmarks/bench_gas.py --part cylinder # only (a); --part throughput: only (b)

    # against a clean commit while others edit the working tree:
    mkdir -p /tmp/cc && git archive HEAD cutcell_pic | tar -x -C /tmp/cc
    CUTCELL_BENCH_CODE_LABEL=$(git rev-parse --short HEAD) PYTHONPATH=/tmp/cc python benchmarks/bench_gas.py
"""

import os

for _var in ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
             "NUMEXPR_NUM_THREADS", "VECLIB_MAXIMUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import csv  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import resource  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)

# ------------------------------------------------------------------------------ (a) cylinder
D, H, L = 0.1, 0.41, 2.2
CENTRE = (0.2, 0.2)
NU, RHO = 1e-3, 1.0
U_MAX = 0.3
U_MEAN = 2.0 * U_MAX / 3.0
CD_REF, CL_REF = 5.57953, 0.010618
CV_BOXES = [((0.1, 0.1), (0.35, 0.3)), ((0.12, 0.12), (0.3, 0.28)), ((0.08, 0.05), (0.5, 0.36))]


def inflow_profile(y):
    return 4.0 * U_MAX * y * (H - y) / H ** 2


def cylinder_case(n_per_d, sections=128):
    import trimesh

    import cutcell_pic as cp

    h = D / n_per_d
    nx, ny = int(round(L / h)), int(round(H / h))
    assert abs(nx * h - L) < 1e-9 and abs(ny * h - H) < 1e-9, "h must divide L and H"
    grid = cp.Grid((0.0, 0.0, -0.5 * h), (L, H, 0.5 * h), (nx, ny, 1))
    mesh = trimesh.creation.cylinder(radius=0.5 * D, height=10 * h, sections=sections)
    mesh.apply_translation((CENTRE[0], CENTRE[1], 0.0))
    geom = cp.surface_geometry(mesh.vertices, mesh.faces, fluid="outside", name="cylinder")
    cells = cp.cut_cells(grid, geom)
    boundaries = [cp.Inflow("x-", velocity=lambda pts: inflow_profile(pts[:, 1])), cp.PressureOutlet("x+", 0.0),
                  cp.Wall("y-"), cp.Wall("y+")]
    return cp.GasSolver(cells, geom, cp.GasProperties(density=RHO, viscosity=RHO * NU), boundaries=boundaries,
                        periodic=("z",))


def poiseuille_state(solver):
    state = solver.initial_state()
    y = solver.grid.cell_centers(1)
    state.u[0][...] = np.where(solver.active[0], inflow_profile(y)[None, :, None], state.u[0])
    return state


def _face_coordinates(grid, d):
    c = [grid.cell_centers(a) for a in range(2)]
    if d < 2:
        c[d] = grid.node_coordinates(d)
    return c


def prolong_state(coarse_solver, coarse_state, fine_solver):
    """Bilinear interpolation of a slab state (u_x, u_y, p) onto another grid of the same box."""
    from scipy.interpolate import RegularGridInterpolator

    state = fine_solver.initial_state()
    for d in range(2):
        f = RegularGridInterpolator(_face_coordinates(coarse_solver.grid, d), coarse_state.u[d][:, :, 0],
                                    bounds_error=False, fill_value=None)
        X, Y = np.meshgrid(*_face_coordinates(fine_solver.grid, d), indexing="ij")
        state.u[d][...] = np.where(fine_solver.active[d], f(np.stack([X, Y], axis=-1))[:, :, None], state.u[d])
    f = RegularGridInterpolator(_face_coordinates(coarse_solver.grid, 2), coarse_state.p[:, :, 0],
                                bounds_error=False, fill_value=None)
    X, Y = np.meshgrid(*_face_coordinates(fine_solver.grid, 2), indexing="ij")
    state.p[...] = f(np.stack([X, Y], axis=-1))[:, :, None]
    return state


def force_coefficients(solver, state, box=CV_BOXES[0]):
    from cutcell_pic.diagnostics import control_volume_force, drag_coefficient

    g = solver.grid
    (x0, y0), (x1, y1) = box
    force = control_volume_force(solver, state, (x0, y0, g.lo[2]), (x1, y1, g.hi[2]))
    return drag_coefficient(force, RHO, U_MEAN, D, g.spacing[2])


def run_to_steady(solver, state, tol=1e-5, check_every=0.25, t_max=40.0, safety=0.85):
    dt = safety * solver.stable_time_step(state, cfl=1.0)
    t_check, previous, calm, max_residual, history = state.time + check_every, None, 0, 0.0, []
    n_dt_changes = 0
    while True:
        limit = solver.stable_time_step(state, cfl=1.0)
        if dt > 0.95 * limit:
            dt = safety * limit
            n_dt_changes += 1
        info = solver.step(state, dt)
        max_residual = max(max_residual, info["continuity_residual"])
        if state.time < t_check:
            continue
        limit = solver.stable_time_step(state, cfl=1.0)
        if dt < 0.7 * limit:  # the start-up transient has passed: take the larger step (rarely)
            dt = safety * limit
            n_dt_changes += 1
        c = force_coefficients(solver, state)
        history.append((state.time, c[0], c[1]))
        if previous is not None:
            rate = abs(c[0] - previous[1]) / abs(c[0]) / (state.time - previous[0])
            calm = calm + 1 if rate < tol else 0
            if calm >= 2 or state.time > t_max:
                return dict(cd=c[0], cl=c[1], rate=rate, steps=state.n_steps, time=state.time, dt=dt,
                            max_residual=max_residual, history=history, converged=calm >= 2,
                            dt_changes=n_dt_changes)
        previous = (state.time, c[0])
        t_check = state.time + check_every


def bench_cylinder(grids, out, meta):
    rows, histories = [], {}
    previous = None
    for n in grids:
        t0, c0 = time.perf_counter(), time.process_time()
        solver = cylinder_case(n)
        state = poiseuille_state(solver) if previous is None else prolong_state(previous[0], previous[1], solver)
        setup_s = time.perf_counter() - t0
        r = run_to_steady(solver, state)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        cds = [force_coefficients(solver, state, box)[0] for box in CV_BOXES]
        spread = max(abs(c - r["cd"]) for c in cds) / r["cd"]
        err = (r["cd"] - CD_REF) / CD_REF
        row = dict(n_per_D=n, h=D / n, cells=solver.grid.n_cells, start="poiseuille" if previous is None else "previous grid",
                   steps=r["steps"], sim_time=r["time"], dt=r["dt"], converged=r["converged"], final_rate=r["rate"],
                   cd=r["cd"], cd_err_rel=err, cl=r["cl"], cl_err_abs=r["cl"] - CL_REF, cd_spread=spread,
                   max_continuity_residual=r["max_residual"], dt_changes=r["dt_changes"], setup_s=setup_s, wall_s=wall, cpu_s=cpu,
                   s_per_step=(wall - setup_s) / r["steps"], cpu_s_per_step=cpu / r["steps"])
        if rows:
            prev = rows[-1]
            row["order_vs_ref"] = np.log(abs(prev["cd_err_rel"]) / abs(err)) / np.log(prev["h"] / row["h"])
        else:
            row["order_vs_ref"] = float("nan")
        rows.append(row)
        histories[n] = r["history"]
        print(f"  D/{n}: {solver.grid.shape} C_D = {r['cd']:.5f} (err {100 * err:+.3f} %), C_L = {r['cl']:.5f}, "
              f"{r['steps']} steps to t = {r['time']:.2f} s, dt = {r['dt']:.4g}, wall {wall:.1f} s (cpu {cpu:.1f} s), "
              f"order {row['order_vs_ref']:.2f}, CV spread {spread:.1e}, residual {r['max_residual']:.1e}", flush=True)
        previous = (solver, state)
    rich = dict(order=float("nan"), cd_extrapolated=float("nan"))
    if len(rows) >= 3:
        c1, c2, c3 = (rows[-3]["cd"], rows[-2]["cd"], rows[-1]["cd"])
        ratio = rows[-3]["h"] / rows[-2]["h"]
        if (c1 - c2) * (c2 - c3) > 0:
            p = np.log((c1 - c2) / (c2 - c3)) / np.log(ratio)
            rich = dict(order=p, cd_extrapolated=c3 + (c3 - c2) / (ratio ** p - 1))
        print(f"  three-grid (Richardson) order {rich['order']:.2f}, extrapolated C_D {rich['cd_extrapolated']:.5f}")
    for row in rows:
        row["richardson_order"] = rich["order"]
        row["cd_extrapolated"] = rich["cd_extrapolated"]
        row.update(meta)
    write_csv(os.path.join(out, "gas_cylinder.csv"), rows)
    write_csv(os.path.join(out, "gas_cylinder_history.csv"),
              [dict(n_per_D=n, time=t, cd=cd, cl=cl) for n, hist in histories.items() for t, cd, cl in hist])
    plot_cylinder(os.path.join(out, "gas_cylinder.png"), rows, histories)
    return rows


def replot_cylinder(out):
    """Redraw gas_cylinder.png from the two CSV files in ``out``."""
    with open(os.path.join(out, "gas_cylinder.csv")) as fh:
        rows = [{k: (float(v) if k in ("h", "cd", "cd_err_rel", "cd_spread", "cpu_s") else v) for k, v in r.items()}
                for r in csv.DictReader(fh)]
    histories = {}
    with open(os.path.join(out, "gas_cylinder_history.csv")) as fh:
        for r in csv.DictReader(fh):
            histories.setdefault(r["n_per_D"], []).append((float(r["time"]), float(r["cd"]), float(r["cl"])))
    plot_cylinder(os.path.join(out, "gas_cylinder.png"), rows, histories)


def plot_cylinder(path, rows, histories):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
    h = np.array([r["h"] for r in rows])
    err = np.abs([r["cd_err_rel"] for r in rows])
    ax[0].loglog(h, err, "o-", label="|C_D − 5.57953| / 5.57953")
    ax[0].loglog(h, [max(r["cd_spread"], 1e-12) for r in rows], "s--", label="control-volume spread")
    for p, style in ((1, ":"), (2, "-.")):
        ax[0].loglog(h, err[0] * (h / h[0]) ** p, "k" + style, lw=0.8, label=f"slope {p}")
    ax[0].axhline(0.01 / 5.58, color="grey", lw=0.8)
    ax[0].text(h[0] * 2.1, 0.01 / 5.58 * 1.1, "half-width of the S&T bounds", fontsize=7, color="grey", ha="right", va="bottom")
    for r in rows:
        ax[0].annotate(f"D/{r['n_per_D']}: C_D {r['cd']:.4f}\n{r['cpu_s']:.0f} s CPU", (r["h"], abs(r["cd_err_rel"])),
                       textcoords="offset points", xytext=(7, -16), fontsize=7, ha="left")
    ax[0].set_xlim(h[-1] / 1.4, h[0] * 2.2)
    ax[0].set_ylim(min(np.min(err), min(r["cd_spread"] for r in rows)) / 3, np.max(err) * 3)
    ax[0].set_xlabel("h [m]")
    ax[0].set_ylabel("relative error")
    ax[0].set_title("Schäfer–Turek 2D-1 (Re 20): drag coefficient")
    ax[0].legend(fontsize=7)
    for n, hist in histories.items():
        hist = np.array(hist)
        ax[1].plot(hist[:, 0], hist[:, 1], label=f"D/{n}")
    ax[1].axhspan(5.57, 5.59, color="green", alpha=0.2, label="S&T bounds")
    lo = min(r["cd"] for r in rows)
    hi = max(r["cd"] for r in rows)
    ax[1].set_ylim(min(lo, 5.57) - 0.1, hi + 0.15)
    ax[1].set_xlabel("simulated time of each grid's run [s]\n(each finer grid starts from the coarser one)")
    ax[1].set_ylabel("C_D")
    ax[1].set_title("approach to the steady state")
    ax[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


# ------------------------------------------------------------------------------ (b) throughput
def box_case(n, merge=True, pressure_solver="auto"):
    import trimesh

    import cutcell_pic as cp

    grid = cp.Grid((0.0, 0.0, 0.0), (1.0, 1.0, 1.0), (n, n, n))
    if hasattr(cp, "empty_geometry"):  # the box itself is the vessel
        geom = cp.empty_geometry()
    else:  # older versions: a vessel open beyond x = 0 and x = 1 (the inlet and outlet), walls on y, z box faces
        vessel = trimesh.creation.box(extents=(1.2, 1.0, 1.0))
        vessel.apply_translation((0.5, 0.5, 0.5))
        geom = cp.surface_geometry(vessel.vertices, vessel.faces, fluid="inside", name="vessel")
    cells = cp.cut_cells(grid, geom)
    return cp.GasSolver(cells, geom, cp.GasProperties(density=1.0, viscosity=1e-3),
                        boundaries=[cp.Inflow("x-", 1.0), cp.PressureOutlet("x+", 0.0)], merge_small_cells=merge,
                        **({} if pressure_solver == "auto" else dict(pressure_solver=pressure_solver)))


def mppic_fields(solver, t):
    """A gas-fraction field that moves with time and the drag coefficient β on the faces it implies."""
    g = solver.grid
    x, y, z = np.meshgrid(*(g.cell_centers(a) for a in range(3)), indexing="ij")
    eps = 0.7 + 0.2 * np.sin(2 * np.pi * (x - 0.5 * t)) * np.sin(2 * np.pi * y) * np.cos(2 * np.pi * z)
    beta = []
    for d in range(3):
        pad = np.concatenate([np.take(eps, [0], axis=d), eps, np.take(eps, [-1], axis=d)], axis=d)
        n = g.shape[d]
        ef = 0.5 * (np.take(pad, np.arange(n + 1), axis=d) + np.take(pad, np.arange(1, n + 2), axis=d))
        beta.append(150.0 * 1e-3 * (1 - ef) ** 2 / (ef * (1e-3) ** 2) + 1.75 * 1.0 * (1 - ef) / 1e-3)  # Ergun, d_p 1 mm
    return eps, tuple(beta)


def throughput_case(n, variant, steps):
    """One (grid, variant) case, in this process: returns a dict of timings."""
    import cutcell_pic as cp  # noqa: F401

    warm = box_case(8)
    st = warm.initial_state(velocity=(1.0, 0.0, 0.0))
    warm.step(st, 0.25 / 8)
    eps, beta = mppic_fields(warm, 0.0)
    st = warm.initial_state(velocity=(1.0, 0.0, 0.0), eps_g=eps)
    eps, beta = mppic_fields(warm, 0.25 / 8)
    warm.step(st, min(0.25 / 8, 0.8 * warm.stable_time_step(st, cfl=1.0)), eps_g=eps, beta=beta)
    _reset_peak_rss()  # ru_maxrss would start at the parent's peak (inherited through fork)
    rss0 = _proc_status_mb("VmRSS")
    t0 = time.perf_counter()
    solver = box_case(n, pressure_solver="direct" if variant == "mppic-direct" else "auto")
    variant = variant.split("-")[0]
    setup_s = time.perf_counter() - t0
    eps0 = mppic_fields(solver, 0.0)[0] if variant == "mppic" else None
    state = solver.initial_state(velocity=(1.0, 0.0, 0.0), eps_g=eps0)
    dt = 0.25 / n  # half the convective limit at the fastest interstitial speed U / ε_g ≈ 2 m/s
    records, seen = [], {}
    for k in range(steps):
        kwargs = {}
        if variant == "mppic":  # the factors are rebuilt anyway: follow the convective limit
            dt = min(0.25 / n, 0.8 * solver.stable_time_step(state, cfl=1.0))
            eps, beta = mppic_fields(solver, state.time + dt)
            kwargs = dict(eps_g=eps, beta=beta)
        c0 = time.process_time()
        t1 = time.perf_counter()
        info = solver.step(state, dt, **kwargs)
        print(f"STEP {k + 1}", flush=True)
        factors = {name: id(f[1]) for name, f in solver._factors.items()}  # new LU objects = refactorised
        factors.update({("amg", name): id(h[0]) for name, h in solver._hierarchies.items() if h})  # rebuilt AMG
        factors.update({("band", name): id(b[1]) for name, b in solver._bands.items()})  # new banded Cholesky
        refactored = sum(1 for name, i in factors.items() if seen.get(name) != i)
        seen.update(factors)
        records.append(dict(refactored=refactored, wall=time.perf_counter() - t1, cpu=time.process_time() - c0,
                            momentum=info["momentum_seconds"], assembly=info["assembly_seconds"],
                            solve=info["solve_seconds"], residual=info["continuity_residual"]))
    lu_nnz = int(sum(f[1].L.nnz + f[1].U.nnz for f in solver._factors.values()))
    first, rest = records[0], records[1:] or records[:1]
    mean = {k: float(np.mean([r[k] for r in rest])) for k in rest[0]}
    return dict(cells=solver.grid.n_cells, steps=steps, pressure_solver=solver.pressure_solver, setup_s=setup_s, first_step_s=first["wall"],
                step_s=mean["wall"], step_cpu_s=mean["cpu"], momentum_s=mean["momentum"], assembly_s=mean["assembly"],
                solve_s=mean["solve"], other_s=mean["wall"] - mean["momentum"] - mean["assembly"] - mean["solve"],
                cell_steps_per_s=solver.grid.n_cells / mean["wall"], max_residual=max(r["residual"] for r in records),
                first_step_cpu_s=first["cpu"], lus_first_step=first["refactored"],
                lus_per_later_step=mean["refactored"], n_factors=len(solver._factors),
                lu_nnz=lu_nnz, peak_rss_mb=_proc_status_mb("VmHWM"), rss_before_mb=rss0)


def _proc_status_mb(key, pid="self"):
    """VmRSS / VmHWM [MB] from /proc (nan where there is none)."""
    try:
        with open(f"/proc/{pid}/status") as fh:
            for line in fh:
                if line.startswith(key + ":"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return float("nan")


def _reset_peak_rss():
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
    except OSError:
        pass


def run_case_subprocess(n, variant, steps, limit_s):
    mem = _total_memory_bytes()
    cmd = [sys.executable, os.path.abspath(__file__), "--case", f"{n},{variant},{steps}"]

    def limits():
        if mem:
            cap = int(0.85 * mem)
            resource.setrlimit(resource.RLIMIT_AS, (cap, cap))
        if hasattr(os, "sched_setaffinity"):
            try:
                os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[-1]})
            except OSError:
                pass

    t0 = time.perf_counter()
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        proc = subprocess.Popen(cmd, stdout=out, stderr=err, text=True, preexec_fn=limits)
        max_rss, killed = 0.0, False
        while proc.poll() is None:  # watch the child's resident memory (it is lost once the child is killed)
            rss = _proc_status_mb("VmRSS", proc.pid)
            max_rss = max(max_rss, rss) if np.isfinite(rss) else max_rss
            if time.perf_counter() - t0 > limit_s:
                proc.kill()
                proc.wait()
                killed = True
                break
            time.sleep(0.5)
        out.seek(0)
        err.seek(0)
        stdout, stderr = out.read(), err.read()
    wall = time.perf_counter() - t0
    cpu = resource.getrusage(resource.RUSAGE_CHILDREN).ru_utime - before.ru_utime
    progress = " ".join(ln for ln in stdout.splitlines() if ln.startswith("STEP "))
    if killed:
        stage = "first step (the LU factorisations)" if "STEP 1" not in stdout else "later steps"
        return dict(status="failed", reason=f"time: killed after {limit_s:.0f} s wall ({cpu:.0f} s CPU) in the "
                                            f"{stage}; resident memory had reached {max_rss:.0f} MB",
                    wall_total_s=wall, peak_rss_mb=max_rss, stdout_tail=progress)
    lines = [ln for ln in stdout.splitlines() if ln.startswith("RESULT ")]
    if proc.returncode != 0 or not lines:
        tail = (stderr or stdout).strip().splitlines()[-1:] or ["?"]
        reason = ("memory: " if "Memory" in stderr else f"exit {proc.returncode}: ") + tail[0]
        stage = "in the first step" if "STEP 1" not in stdout else "after " + progress.split()[-1] + " steps"
        return dict(status="failed", reason=reason + f" ({stage}, after {wall:.0f} s; resident memory up to "
                                                     f"{max_rss:.0f} MB)",
                    wall_total_s=wall, peak_rss_mb=max_rss, stdout_tail=progress)
    out = json.loads(lines[-1][len("RESULT "):])
    out.update(status="ok", reason="", wall_total_s=wall)
    return out


def _total_memory_bytes():
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return 0


def fit_exponent(cells, seconds):
    cells, seconds = np.asarray(cells, float), np.asarray(seconds, float)
    ok = np.isfinite(seconds) & (seconds > 0)
    if ok.sum() < 2:
        return float("nan"), float("nan")
    a, b = np.polyfit(np.log(cells[ok]), np.log(seconds[ok]), 1)
    return float(a), float(np.exp(b))


# constant ε_g (factorised once) and MPPIC-like changing ε_g, β with the default pressure solver
# (AMG above GasSolver.AMG_THRESHOLD unknowns), and MPPIC with the direct (stale-LU CG) solver forced
VARIANTS = ("constant", "mppic", "mppic-direct")


def bench_throughput(sizes, try_sizes, out, meta, limit_s):
    rows = []
    steps_for = {"constant": 5, "mppic": 8, "mppic-direct": 8}
    for variant in VARIANTS:
        # the direct solver's 3-D LU fill grows as N^{4/3}: beyond 40^3 it only shows what AMG avoids
        for n in (list(sizes) + list(try_sizes) if variant != "mppic-direct" else [n for n in sizes if n <= 40]):
            done = [r for r in rows if r["variant"] == variant and r["status"] == "ok"]
            predicted = _predict(done, n)
            row = dict(variant=variant, n=n, cells=n ** 3, predicted_first_step_s=predicted["first"],
                       predicted_peak_rss_mb=predicted["rss"])
            mem_mb = _total_memory_bytes() / 2 ** 20
            failed_first = [r for r in rows if r["variant"] == "constant" and r["n"] == n and r["status"] == "failed"
                            and "STEP 1" not in r.get("stdout_tail", "")]
            if variant.startswith("mppic") and failed_first:
                row.update(status="skipped", reason="its first step (the same factorisations) failed in the constant "
                                                    "variant (" + failed_first[0]["reason"].split(":")[0] + ")")
            elif n in try_sizes and any(r["variant"] == variant and r["status"] != "ok" and r["n"] < n for r in rows):
                row.update(status="skipped", reason=f"a smaller grid already failed; predicted (fit on the grids that "
                                                    f"ran) peak {predicted['rss'] / 1024:.0f} GB vs "
                                                    f"{mem_mb / 1024:.0f} GB RAM, first step {predicted['first']:.3g} s")
            else:
                steps = steps_for[variant] if n <= 32 else (3 if variant == "constant" else 5)
                print(f"  {variant} {n}^3: running (limit {limit_s:.0f} s; predicted first step "
                      f"{predicted['first']:.0f} s, peak {predicted['rss']:.0f} MB)", flush=True)
                row.update(run_case_subprocess(n, variant, steps, limit_s))
            rows.append(row)
            if row["status"] == "ok":
                print(f"  {variant} {n}^3: first step {row['first_step_s']:.2f} s, then {row['step_s']:.3f} s/step "
                      f"({row['cell_steps_per_s']:.3g} cell-steps/s): momentum {row['momentum_s']:.3f}, "
                      f"p-assembly {row['assembly_s']:.3f}, p-solve {row['solve_s']:.3f} s; "
                      f"peak RSS {row['peak_rss_mb']:.0f} MB, nnz(L+U) {row['lu_nnz']:.3g}, LUs {row['lus_first_step']} "
                      f"then {row['lus_per_later_step']:.2f} per step", flush=True)
            else:
                print(f"  {variant} {n}^3: {row['status']}: {row['reason']}", flush=True)
    fits = {}
    for variant in VARIANTS:
        ok = [r for r in rows if r["variant"] == variant and r["status"] == "ok"]
        cells = [r["cells"] for r in ok]
        fits[variant] = dict(step=fit_exponent(cells, [r["step_s"] for r in ok]),
                             first=fit_exponent(cells, [r["first_step_s"] for r in ok]),
                             solve=fit_exponent(cells, [r["solve_s"] for r in ok]),
                             rss=fit_exponent(cells, [r["peak_rss_mb"] - r["rss_before_mb"] for r in ok]),
                             nnz=fit_exponent(cells, [r["lu_nnz"] for r in ok]))
        print(f"  {variant}: seconds/step ~ cells^{fits[variant]['step'][0]:.2f}, first step ~ cells^"
              f"{fits[variant]['first'][0]:.2f}, nnz(L+U) ~ cells^{fits[variant]['nnz'][0]:.2f}")
    for row in rows:
        f = fits[row["variant"]]
        row.update(exp_step=f["step"][0], exp_first_step=f["first"][0], exp_solve=f["solve"][0],
                   exp_lu_nnz=f["nnz"][0], exp_rss=f["rss"][0])
        if row["status"] == "ok":
            row["pressure_solve_share"] = row["solve_s"] / row["step_s"]
            row["pressure_share"] = (row["solve_s"] + row["assembly_s"]) / row["step_s"]
            row["first_step_pressure_share"] = float("nan")
        row.update(meta)
    write_csv(os.path.join(out, "gas_throughput.csv"), rows)
    plot_throughput(os.path.join(out, "gas_throughput.png"), rows, fits)
    return rows


def _predict(done, n):
    """First-step seconds and peak RSS at n³ from power laws fitted to the finished cases."""
    if len(done) < 2:
        return dict(first=float("nan"), rss=float("nan"))
    cells = [r["cells"] for r in done]
    a, c = fit_exponent(cells, [r["first_step_s"] for r in done])
    b, m = fit_exponent(cells, [max(r["peak_rss_mb"] - r["rss_before_mb"], 1.0) for r in done])
    base = done[-1]["rss_before_mb"]
    return dict(first=c * (n ** 3) ** a, rss=base + m * (n ** 3) ** b)


def plot_throughput(path, rows, fits):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(15, 4.4))
    colours = {"constant": "C0", "mppic": "C3", "mppic-direct": "C2"}
    for variant in VARIANTS:
        ok = [r for r in rows if r["variant"] == variant and r["status"] == "ok"]
        if not ok:
            continue
        cells = np.array([r["cells"] for r in ok])
        a = fits[variant]["step"][0]
        ax[0].loglog(cells, [r["step_s"] for r in ok], "o-", color=colours[variant],
                     label=f"{variant}: later steps, ~cells^{a:.2f}")
        if variant == "constant":
            ax[0].loglog(cells, [r["first_step_s"] for r in ok], "^--", color=colours[variant],
                         label=f"constant: first step (factorisations), ~cells^{fits[variant]['first'][0]:.2f}")
        ax[0].loglog(cells, [r["solve_s"] for r in ok], "x:", color=colours[variant], label=f"{variant}: pressure solve")
        ax[2].loglog(cells, [r["peak_rss_mb"] for r in ok], "o-", color=colours[variant], label=f"{variant}")
        for r in ok:
            ax[0].annotate(f"{r['n']}³\n{r['cell_steps_per_s']:.2g}/s", (r["cells"], r["step_s"]), fontsize=6,
                           textcoords="offset points", xytext=(3, -10))
    for r in rows:
        if r["status"] != "ok":
            ax[0].axvline(r["cells"], color="grey", lw=0.6, ls="--")
            ax[0].text(r["cells"], ax[0].get_ylim()[0] * 1.5, f"{r['variant']} {r['n']}³ {r['status']}",
                       rotation=90, fontsize=6, color="grey", va="bottom")
    ax[0].set_xlabel("cells")
    ax[0].set_ylabel("wall seconds (one core)")
    ax[0].set_title("cost of GasSolver.step, one core", fontsize=10)
    ax[0].legend(fontsize=6)
    labels, mom, asm, sol, oth = [], [], [], [], []
    for r in rows:
        if r["status"] != "ok":
            continue
        labels.append(f"{r['variant'][:5]}\n{r['n']}³")
        mom.append(r["momentum_s"] / r["step_s"])
        asm.append(r["assembly_s"] / r["step_s"])
        sol.append(r["solve_s"] / r["step_s"])
        oth.append(max(r["other_s"], 0) / r["step_s"])
    x = np.arange(len(labels))
    bottom = np.zeros(len(labels))
    for vals, name, col in ((mom, "momentum (3 components)", "C1"), (asm, "pressure assembly", "C2"),
                            (sol, "pressure solve", "C0"), (oth, "rest of step", "C7")):
        ax[1].bar(x, vals, bottom=bottom, color=col, label=name)
        bottom += np.array(vals)
    ax[1].set_xticks(x, labels, fontsize=7)
    ax[1].set_ylabel("share of a step")
    ax[1].set_title("where a step goes")
    ax[1].legend(fontsize=7)
    for r in rows:
        if r["status"] == "failed" and np.isfinite(r.get("peak_rss_mb", float("nan"))):
            ax[2].loglog([r["cells"]], [r["peak_rss_mb"]], "^", mfc="none", color=colours[r["variant"]],
                         label=f"{r['variant']} {r['n']}³ when killed (≥)")
    ax[2].set_xlabel("cells")
    ax[2].set_ylabel("peak RSS [MB]")
    ax[2].set_title("memory (LU factors held)")
    ax[2].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


# ------------------------------------------------------------------------------ common
def machine_meta():
    import numba

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    try:
        import cutcell_pic

        code_path = os.path.dirname(cutcell_pic.__file__)
    except ImportError:
        code_path = "?"
    try:
        commit = subprocess.run(["git", "-C", ROOT, "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                                timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "-C", ROOT, "status", "--porcelain", "--", "cutcell_pic"], capture_output=True,
                               text=True, timeout=10).stdout.strip()
        commit += "+dirty" if dirty else ""
    except (OSError, subprocess.SubprocessError):
        commit = "?"
    commit = os.environ.get("CUTCELL_BENCH_CODE_LABEL", commit)
    import scipy

    return dict(machine=platform.machine(), cpu_model=cpu, cpu_count=os.cpu_count(), python=platform.python_version(),
                numpy=np.__version__, scipy=scipy.__version__, numba=numba.__version__,
                date=datetime.datetime.now().isoformat(timespec="seconds"), code_commit=commit,
                code_path=code_path)


def write_csv(path, rows):
    keys = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="smoke test: grids D/10, D/20 and 16³, 24³")
    ap.add_argument("--part", choices=("all", "cylinder", "throughput"), default="all")
    ap.add_argument("--out", default=None, help="output folder (default benchmarks/results, or results/quick)")
    ap.add_argument("--limit", type=float, default=None, help="seconds per throughput case (default 900, quick 120)")
    ap.add_argument("--replot", action="store_true", help="only redraw gas_cylinder.png from the CSV files")
    ap.add_argument("--case", default=None, help=argparse.SUPPRESS)  # internal: one throughput case
    args = ap.parse_args()
    if args.case:
        n, variant, steps = args.case.split(",")
        print("RESULT " + json.dumps(throughput_case(int(n), variant, int(steps))), flush=True)
        return
    out = args.out or os.path.join(HERE, "results", "quick" if args.quick else "")
    os.makedirs(out, exist_ok=True)
    if args.replot:
        replot_cylinder(out)
        return
    meta = machine_meta()
    t0 = time.perf_counter()
    if args.part in ("all", "cylinder"):
        grids = (10, 20) if args.quick else (10, 20, 40)
        print(f"(a) Schäfer–Turek 2D-1 cylinder, grids {', '.join(f'D/{n}' for n in grids)}", flush=True)
        bench_cylinder(grids, out, meta)
    if args.part in ("all", "throughput"):
        sizes = (16, 24) if args.quick else (16, 24, 32, 40, 48)
        try_sizes = () if args.quick else (64, 128)
        limit = args.limit or (120.0 if args.quick else 900.0)
        print(f"(b) step throughput on {', '.join(f'{n}^3' for n in sizes + try_sizes)} (one core)", flush=True)
        bench_throughput(sizes, try_sizes, out, meta, limit)
    print(f"done in {time.perf_counter() - t0:.0f} s; results in {out}")


if __name__ == "__main__":
    main()
