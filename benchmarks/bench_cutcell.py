"""Benchmark of the exact cut-cell step `cutcell_pic.cut_cells`: time, memory, cost exponents, accuracy.

What it measures
----------------
1. Timing and memory, on ONE core (NUMBA_NUM_THREADS, OMP/OPENBLAS/MKL threads = 1, set before
   numpy/numba are imported; each case process is also pinned to one CPU where the OS allows).
   Surfaces: tori built with ``trimesh.creation.torus`` (major radius 0.3 m, minor 0.12 m) with
   about 1k, 20k and 200k facets, rotated by a fixed random rotation and shifted off-centre, so
   no facet is aligned with the grid.  Grids: 32^3, 64^3, 128^3 on the box [-0.5, 0.5]^3 m.
   Every (grid, surface) case runs in a fresh subprocess (the surface is built and stored by
   another one), which warms up the JIT on a tiny grid, then reads
   ``resource.getrusage(RUSAGE_SELF).ru_maxrss`` before and after its first ``cut_cells`` call
   (numba's allocations are invisible to tracemalloc, so RSS is used) and reports the peak RSS and
   its increase in MB; as a cross-check, the kernel's VmHWM is reset just before the call
   (/proc/self/clear_refs) and read after it.  The driver does not import numba/trimesh before
   these cases run: a child's ru_maxrss starts at its parent's RSS on Linux.  Wall seconds are the
   best of 3 runs after that first one; the first ("cold") one, which also pays the page faults
   of its fresh arrays, is reported as ``cold_s``.
   ``clip_s`` is the best time of the facet-clipping kernel alone (``_clip.clip_surface``), so
   the rest of ``cut_s`` is the per-cell numpy post-processing (fractions, normals, centroids,
   CSR lists, sheets, small-cell merging).
2. Cost exponents: least-squares fits in log-log of seconds ~ cells^a at fixed facets and
   seconds ~ facets^b at fixed cells (and one joint fit seconds ~ cells^a facets^b).
3. Accuracy per second on grids 16^3 .. 128^3, for the same tori and an icosphere (radius 0.4 m,
   20480 facets): relative volume error |sum(kappa V) - V_exact| / V_exact and relative wall-area
   error (sum(wall_area) - A) / A, for the exact cut cells and for the staircase
   (`cutcell_pic.staircase_cells`: a cell is fluid iff its centre is inside), with wall times
   (best of 3, in one warm process).  V_exact and A are those of the faceted surface itself
   (``geom.enclosed_fluid_volume``, ``geom.area``), so the cut cells should be exact to round-off;
   a cut-cell error of exactly 0 is plotted at 1e-17.

Outputs (in ``benchmarks/results/``; with ``--quick`` in ``benchmarks/results/quick/``, not tracked):
``cutcell_timing.csv``, ``cutcell_accuracy.csv``, ``cutcell_exponents.csv`` (each row carries the
machine, CPU count, numba/numpy versions and date), ``cutcell_timing.png`` (seconds vs cells per
facet count, log-log, and peak RSS) and ``cutcell_accuracy.png`` (volume and area error vs wall
time, log-log, points labelled by grid size).

How to run
----------
    python benchmarks/bench_cutcell.py            # full benchmark, a few minutes
    python benchmarks/bench_cutcell.py --quick    # smoke test: grids 16^3, 32^3; ~1k, ~5k facets (< 1 min)

    # against a clean commit while others edit the working tree:
    mkdir -p /tmp/cc && git archive HEAD cutcell_pic | tar -x -C /tmp/cc
    CUTCELL_BENCH_CODE_LABEL=$(git rev-parse --short HEAD) PYTHONPATH=/tmp/cc python benchmarks/bench_cutcell.py

The target is 128^3 cells x 200k facets in under 10 s; the script prints whether it is met.
"""

import os

for _var in ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
             "NUMEXPR_NUM_THREADS", "VECLIB_MAXIMUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import csv  # noqa: E402
import datetime  # noqa: E402
import gc  # noqa: E402
import json  # noqa: E402
import pickle  # noqa: E402
import platform  # noqa: E402
import resource  # noqa: E402
import shutil  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
BOX_LO, BOX_HI = (-0.5, -0.5, -0.5), (0.5, 0.5, 0.5)
SHIFT = np.array([0.013, -0.021, 0.007])  # off-centre, so the shape is not symmetric about grid planes
ROTATION_SEED = (0.3141, 0.5926, 0.5358)  # fixed "random" rotation (uniform variates for the quaternion)
TORUS_R, TORUS_r = 0.3, 0.12
SPHERE_R = 0.4

# (label, major sections, minor sections): facets = 2 * major * minor, aspect ~ R / r = 2.5
TORI_FULL = [("torus-1k", 36, 14), ("torus-20k", 160, 64), ("torus-200k", 500, 200)]
TORI_QUICK = [("torus-1k", 36, 14), ("torus-5k", 80, 32)]
GRIDS_FULL = [32, 64, 128]
GRIDS_QUICK = [16, 32]
ACC_GRIDS_FULL = [16, 24, 32, 48, 64, 96, 128]
ACC_GRIDS_QUICK = [16, 32]
RUNS = 3  # best of 3 everywhere (the 128^3 x 200k case takes ~1-2 s a run, so 3 runs are cheap)
TARGET = (128, 200_000, 10.0)  # 128^3 cells x ~200k facets in under 10 s


# ----------------------------------------------------------------------------------------------
# shapes


def _transform():
    import trimesh

    m = trimesh.transformations.random_rotation_matrix(rand=np.array(ROTATION_SEED))
    m[:3, 3] = SHIFT
    return m


def make_shape(spec):
    """(label, vertices, faces) of a rotated, shifted torus ("torus", major, minor) or icosphere ("sphere", subdiv)."""
    import trimesh

    kind = spec[0]
    if kind == "torus":
        mesh = trimesh.creation.torus(TORUS_R, TORUS_r, major_sections=spec[1], minor_sections=spec[2])
    elif kind == "sphere":
        mesh = trimesh.creation.icosphere(subdivisions=spec[1], radius=SPHERE_R)
    else:
        raise ValueError(spec)
    mesh.apply_transform(_transform())
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


def build_geometry(spec):
    import cutcell_pic as cp

    v, f = make_shape(spec)
    return cp.surface_geometry(v, f)


def save_geometry(geom, path):
    """Store a Geometry (pickled) so a case process can rebuild it without trimesh's processing,
    which would raise the RSS peak before the cut and hide the cut's own memory."""
    with open(path, "wb") as fh:
        pickle.dump(geom, fh, protocol=pickle.HIGHEST_PROTOCOL)


def load_saved_geometry(path, spec):
    try:
        with open(path, "rb") as fh:
            return pickle.load(fh)
    except Exception:  # noqa: BLE001 - e.g. the Geometry class changed under us: build it the public way
        return build_geometry(spec)


# ----------------------------------------------------------------------------------------------
# helpers


def grid_of(n):
    import cutcell_pic as cp

    return cp.Grid(lo=BOX_LO, hi=BOX_HI, shape=(n, n, n))


def warm_up():
    """Compile (or load from numba's cache) every kernel on a tiny grid."""
    import cutcell_pic as cp

    g = build_geometry(("torus", 12, 6))
    grid = grid_of(6)
    cp.cut_cells(grid, g)
    cp.staircase_cells(grid, g)
    _clip_only(grid, g)


def _clip_only(grid, geom):
    """The facet-clipping kernel alone (private API; None if it is not there any more)."""
    try:
        from cutcell_pic._clip import clip_surface
    except ImportError:
        return None
    planes = [grid.node_coordinates(d) for d in range(3)]
    try:
        return clip_surface(geom.triangles, geom.normals, planes[0], planes[1], planes[2])
    except TypeError:  # its signature changed
        return None


def best_time(fn, runs):
    times = []
    out = None
    for _ in range(runs):
        del out
        gc.collect()
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return min(times), times, out


def maxrss_mb():
    r = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return r / 2**20 if sys.platform == "darwin" else r / 1024.0  # bytes on macOS, KiB on Linux


def _proc_status_mb(key):
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith(key + ":"):
                    return float(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


def current_rss_mb():
    return _proc_status_mb("VmRSS")


def reset_hwm():
    """Reset the kernel's RSS high-water mark (VmHWM) of this process to its current RSS (Linux)."""
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
        return True
    except OSError:
        return False


def machine_info(sources):
    from importlib.metadata import version

    cpu_model = ""
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu_model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {
        "machine": platform.processor() or platform.machine(),
        "cpu_model": cpu_model,
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "numba": version("numba"),
        "date": datetime.datetime.now().isoformat(timespec="seconds"),
        "code_commit": code_version(sources)[0],
        "code_sha1": code_version(sources)[1],
    }


def measured_sources():
    """The cutcell_pic source files that ``import cutcell_pic`` loads (asked of a fresh interpreter)."""
    code = ("import sys, json, cutcell_pic; print(json.dumps(sorted(m.__file__ for n, m in list(sys.modules.items()) "
            "if n.split('.')[0] == 'cutcell_pic' and getattr(m, '__file__', None))))")
    try:
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                             cwd=tempfile.gettempdir()).stdout  # not the repo root: '' on sys.path would shadow PYTHONPATH
        return json.loads(out.strip().splitlines()[-1])
    except (OSError, subprocess.CalledProcessError, ValueError, IndexError):
        return []


def code_version(files):
    """Commit of the repository, '+dirty' when cutcell_pic/ has uncommitted changes, and a hash of
    the cutcell_pic sources actually measured (others may be editing them while this runs).

    When the package is imported from elsewhere (e.g. ``PYTHONPATH`` pointing at a clean
    ``git archive`` of a commit), the label is ``$CUTCELL_BENCH_CODE_LABEL`` or that folder."""
    import hashlib

    root = os.path.dirname(HERE)
    pkg_dirs = {os.path.dirname(os.path.dirname(os.path.realpath(f))) for f in files}
    if files and pkg_dirs != {os.path.realpath(root)}:
        commit = os.environ.get("CUTCELL_BENCH_CODE_LABEL") or "imported from " + ", ".join(sorted(pkg_dirs))
    else:
        try:
            commit = subprocess.run(["git", "-C", root, "rev-parse", "--short", "HEAD"], capture_output=True,
                                    text=True).stdout.strip() or "unknown"
            dirty = subprocess.run(["git", "-C", root, "status", "--porcelain", "--", "cutcell_pic"],
                                   capture_output=True, text=True).stdout.strip()
        except OSError:
            commit, dirty = "unknown", ""
        commit += "+dirty" if dirty else ""
    digest = hashlib.sha1()
    for path in files:
        try:
            with open(path, "rb") as fh:
                digest.update(os.path.basename(path).encode() + b"\0" + fh.read())
        except OSError:
            digest.update(b"missing " + path.encode())
    return commit, digest.hexdigest()[:12]


def pin_one_cpu():
    try:
        cpus = sorted(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpus[-1]})
        return str(cpus[-1])
    except (AttributeError, OSError):
        return "unpinned"


def write_csv(path, rows):
    if not rows:
        return
    keys = list(rows[0].keys())
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow(r)


# ----------------------------------------------------------------------------------------------
# work done in fresh processes


def make_geometry_file(arg):
    """Build a surface and store it (own process, so the driver never holds trimesh/numba memory)."""
    spec, path = json.loads(arg)
    geom = build_geometry(tuple(spec))
    save_geometry(geom, path)
    print("RESULT " + json.dumps({"facets": geom.n_facets}))


def run_case(arg):
    import cutcell_pic as cp

    case = json.loads(arg)
    cpu = pin_one_cpu()
    warm_up()
    geom = load_saved_geometry(case["geom_path"], case["spec"])
    grid = grid_of(case["n"])
    gc.collect()
    hwm_ok = reset_hwm()
    rss_now = current_rss_mb()
    before = maxrss_mb()
    t0 = time.perf_counter()
    cells = cp.cut_cells(grid, geom)
    first = time.perf_counter() - t0
    after = maxrss_mb()
    hwm = _proc_status_mb("VmHWM") if hwm_ok else float("nan")
    err = abs(cells.fluid_volume.sum() - geom.enclosed_fluid_volume) / geom.enclosed_fluid_volume
    del cells
    runs = case["runs"]
    _, times, _ = best_time(lambda: cp.cut_cells(grid, geom), runs)
    clip_best, _, out = best_time(lambda: _clip_only(grid, geom), runs)
    if out is None:
        clip_best = float("nan")
    print("RESULT " + json.dumps({
        "cut_s": min(times), "cut_runs_s": times, "cold_s": first, "clip_s": clip_best, "cpu": cpu,
        "rss_before_MB": rss_now, "maxrss_before_MB": before, "peak_rss_MB": after,
        "increase_MB": after - before, "vmhwm_MB": hwm, "vmhwm_increase_MB": hwm - rss_now,
        "rel_volume_error": err,
    }))


# ----------------------------------------------------------------------------------------------
# driver


def fit_power(x, y):
    """Least-squares slope and prefactor of log y = log c + p log x."""
    lx, ly = np.log(np.asarray(x, float)), np.log(np.asarray(y, float))
    p, logc = np.polyfit(lx, ly, 1)
    return float(p), float(np.exp(logc))


def _child(flag, payload):
    """Run this script with ``flag payload`` in a fresh interpreter; return its RESULT json."""
    extra = [] if payload is None else [json.dumps(payload)]
    proc = subprocess.run([sys.executable, os.path.abspath(__file__), flag] + extra, capture_output=True, text=True)
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
    if proc.returncode != 0 or not line:
        sys.stderr.write(proc.stdout + proc.stderr)
        raise RuntimeError(f"{flag} {payload} failed (exit {proc.returncode})")
    return json.loads(line[-1][len("RESULT "):])


def timing(tori, grids, tmp, info):
    """One fresh process per case.  The driver itself has not imported numba, trimesh or cutcell_pic
    yet: on Linux a child's ru_maxrss starts at the parent's RSS (it survives fork + exec), so a
    heavy driver would hide the small cases' peaks."""
    rows = []
    _child("--warm-cache", None)  # compile once into numba's cache, so no case process pays LLVM's memory
    print(f"\n== 1. cut_cells timing and memory, one core ({os.cpu_count()} CPUs on the machine) ==")
    print(f"{'surface':>11} {'facets':>7} {'grid':>5} {'cells':>9} {'cut_s':>7} {'cold_s':>7} {'clip_s':>7} "
          f"{'runs (s)':>22} {'peak MB':>8} {'incr MB':>8} {'HWM incr':>8} {'vol err':>8}")
    for label, ma, mi in tori:
        spec = ["torus", ma, mi]
        path = os.path.join(tmp, f"{label}.pkl")
        facets = _child("--make-geometry", [spec, path])["facets"]
        for n in grids:
            runs = RUNS
            r = _child("--case", {"geom_path": path, "spec": spec, "n": n, "runs": runs})
            row = {"surface": label, "facets": facets, "grid": f"{n}^3", "n": n, "cells": n ** 3,
                   "runs": runs, "cut_s": round(r["cut_s"], 4), "cold_s": round(r["cold_s"], 4),
                   "cut_runs_s": " ".join(f"{t:.4f}" for t in r["cut_runs_s"]),
                   "clip_s": round(r["clip_s"], 4), "postprocess_s": round(r["cut_s"] - r["clip_s"], 4),
                   "rss_before_MB": round(r["rss_before_MB"], 1), "maxrss_before_MB": round(r["maxrss_before_MB"], 1),
                   "peak_rss_MB": round(r["peak_rss_MB"], 1), "increase_MB": round(r["increase_MB"], 1),
                   "vmhwm_MB": round(r["vmhwm_MB"], 1), "vmhwm_increase_MB": round(r["vmhwm_increase_MB"], 1),
                   "bytes_per_cell": round(r["increase_MB"] * 2**20 / n ** 3, 1),
                   "rel_volume_error": r["rel_volume_error"], "pinned_cpu": r["cpu"], **info}
            rows.append(row)
            print(f"{label:>11} {facets:>7} {n:>4}³ {n**3:>9} {row['cut_s']:>7.3f} {row['cold_s']:>7.3f} "
                  f"{row['clip_s']:>7.3f} {row['cut_runs_s']:>22} {row['peak_rss_MB']:>8.1f} {row['increase_MB']:>8.1f} "
                  f"{row['vmhwm_increase_MB']:>8.1f} {r['rel_volume_error']:>8.1e}")
    return rows


def _local_slope(x, y):
    order = np.argsort(x)
    x, y = np.asarray(x, float)[order], np.asarray(y, float)[order]
    return float(np.log(y[-1] / y[-2]) / np.log(x[-1] / x[-2]))


def exponents(rows, info):
    out = []
    print("\n== 2. cost exponents (least squares in log-log) ==")
    facets = sorted({r["facets"] for r in rows})
    cells = sorted({r["cells"] for r in rows})
    for f in facets:
        sel = [r for r in rows if r["facets"] == f]
        a, c = fit_power([r["cells"] for r in sel], [r["cut_s"] for r in sel])
        out.append({"fit": "seconds ~ cells^a", "fixed": f"facets={f}", "exponent": round(a, 3), "prefactor": c, **info})
        local = _local_slope([r["cells"] for r in sel], [r["cut_s"] for r in sel])
        out.append({"fit": "seconds ~ cells^a (two largest grids)", "fixed": f"facets={f}", "exponent": round(local, 3),
                    "prefactor": float("nan"), **info})
        print(f"  seconds ~ cells^a   at {f:>7} facets:      a = {a:.3f}   (between the two largest grids: {local:.3f})")
    for n in cells:
        sel = [r for r in rows if r["cells"] == n]
        b, c = fit_power([r["facets"] for r in sel], [r["cut_s"] for r in sel])
        out.append({"fit": "seconds ~ facets^b", "fixed": f"cells={n}", "exponent": round(b, 3), "prefactor": c, **info})
        local = _local_slope([r["facets"] for r in sel], [r["cut_s"] for r in sel])
        out.append({"fit": "seconds ~ facets^b (two largest surfaces)", "fixed": f"cells={n}", "exponent": round(local, 3),
                    "prefactor": float("nan"), **info})
        print(f"  seconds ~ facets^b  at {n:>9} cells ({round(n ** (1 / 3))}³): b = {b:.3f}   "
              f"(between the two largest surfaces: {local:.3f})")
    X = np.column_stack([np.ones(len(rows)), np.log([r["cells"] for r in rows]), np.log([r["facets"] for r in rows])])
    coef, *_ = np.linalg.lstsq(X, np.log([r["cut_s"] for r in rows]), rcond=None)
    out.append({"fit": "seconds ~ cells^a facets^b (joint)", "fixed": f"a={coef[1]:.3f}", "exponent": round(float(coef[2]), 3),
                "prefactor": float(np.exp(coef[0])), **info})
    print(f"  joint fit seconds ~ cells^a facets^b:     a = {coef[1]:.3f}, b = {coef[2]:.3f}")
    # the same for the clipping kernel alone
    for f in facets:
        sel = [r for r in rows if r["facets"] == f]
        a, c = fit_power([r["cells"] for r in sel], [r["clip_s"] for r in sel])
        out.append({"fit": "clip seconds ~ cells^a", "fixed": f"facets={f}", "exponent": round(a, 3), "prefactor": c, **info})
    for n in cells:
        sel = [r for r in rows if r["cells"] == n]
        b, c = fit_power([r["facets"] for r in sel], [r["clip_s"] for r in sel])
        out.append({"fit": "clip seconds ~ facets^b", "fixed": f"cells={n}", "exponent": round(b, 3), "prefactor": c, **info})
    print("  (clipping kernel alone: " + ", ".join(f"{o['fit'].split('~')[1].strip()} {o['fixed']}: {o['exponent']}"
                                                 for o in out if o["fit"].startswith("clip")) + ")")
    return out


def accuracy(shapes, grids, info):
    import cutcell_pic as cp

    pin_one_cpu()
    warm_up()
    rows = []
    print("\n== 3. accuracy per second: exact cut cells vs staircase ==")
    print(f"{'surface':>11} {'facets':>7} {'grid':>5} {'method':>9} {'seconds':>8} {'rel vol err':>12} {'rel area err':>13}")
    for label, spec in shapes:
        geom = build_geometry(spec)
        v_exact, a_exact = geom.enclosed_fluid_volume, geom.area
        for n in grids:
            grid = grid_of(n)
            runs = RUNS
            for method, fn in (("cutcell", cp.cut_cells), ("staircase", cp.staircase_cells)):
                t, _, res = best_time(lambda: fn(grid, geom), runs)
                vol = float(res.fluid_volume.sum())
                wall = float(res.wall_area.sum())
                ev = abs(vol - v_exact) / v_exact
                ea = (wall - a_exact) / a_exact
                rows.append({"surface": label, "facets": geom.n_facets, "grid": f"{n}^3", "n": n, "cells": n ** 3,
                             "method": method, "runs": runs, "seconds": round(t, 4), "fluid_volume": vol,
                             "exact_volume": v_exact, "rel_volume_error": ev, "wall_area": wall, "exact_area": a_exact,
                             "rel_area_error": ea, **info})
                print(f"{label:>11} {geom.n_facets:>7} {n:>4}³ {method:>9} {t:>8.3f} {ev:>12.3e} {ea:>+13.3e}")
                del res
    return rows


def plot_timing(rows, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4.6))
    for f in sorted({r["facets"] for r in rows}):
        sel = sorted((r for r in rows if r["facets"] == f), key=lambda r: r["cells"])
        x = [r["cells"] for r in sel]
        line, = ax.loglog(x, [r["cut_s"] for r in sel], "o-", label=f"cut_cells, {f:,} facets")
        ax.loglog(x, [r["cold_s"] for r in sel], "^--", color=line.get_color(), alpha=0.6, ms=4,
                  label=f"first call in the process, {f:,} facets")
        ax.loglog(x, [r["clip_s"] for r in sel], "x:", color=line.get_color(), alpha=0.8,
                  label=f"clipping kernel only, {f:,} facets")
        ax2.loglog(x, [r["peak_rss_MB"] for r in sel], "o-", color=line.get_color(), label=f"peak RSS, {f:,} facets")
        ax2.loglog(x, [max(r["increase_MB"], 0.1) for r in sel], "x:", color=line.get_color(),
                   label=f"RSS increase in cut, {f:,} facets")
    cells = sorted({r["cells"] for r in rows})
    if TARGET[0] ** 3 in cells:
        ax.axhline(TARGET[2], color="red", lw=1, ls="--", label=f"target {TARGET[2]:g} s at {TARGET[0]}³ × 200k")
    for a in (ax, ax2):
        a.set_xticks(cells)
        a.set_xticklabels([f"{round(c ** (1 / 3))}³" for c in cells])
        a.minorticks_off()
        a.set_xlabel("grid cells")
        a.grid(True, which="major", alpha=0.3)
    ax.set_ylabel("wall seconds (one core)")
    ax.set_title("cut_cells wall time vs cells (solid: best of 3 warm runs)")
    ax2.set_ylabel("MB")
    ax2.set_title("memory (RSS, fresh process per case)")
    ax.legend(fontsize=7)
    ax2.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def plot_accuracy(rows, path, main_label):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    floor = 1e-17
    fig, axes = plt.subplots(1, 2, figsize=(12, 5))
    styles = {"cutcell": ("tab:blue", "o", "exact cut cells"), "staircase": ("tab:orange", "s", "staircase")}
    surfaces = list(dict.fromkeys(r["surface"] for r in rows))
    for ax, key, ylabel in ((axes[0], "rel_volume_error", "relative volume error |ΣκV − V| / V"),
                            (axes[1], "rel_area_error", "relative wall-area error |ΣA_wall − A| / A")):
        for surface in surfaces:
            main = surface == main_label
            for method, (color, marker, name) in styles.items():
                sel = sorted((r for r in rows if r["surface"] == surface and r["method"] == method), key=lambda r: r["n"])
                if not sel:
                    continue
                x = [r["seconds"] for r in sel]
                y = [max(abs(r[key]), floor) for r in sel]
                facets = sel[0]["facets"]
                ax.loglog(x, y, marker=marker, ls="-" if main else ":", color=color, lw=2 if main else 0.8,
                          ms=6 if main else 3, alpha=1.0 if main else 0.45,
                          label=f"{name}, {surface} ({facets:,} facets)")
                if main:
                    for xi, yi, r in zip(x, y, sel):
                        ax.annotate(f"{r['n']}³", (xi, yi), textcoords="offset points", xytext=(4, 5), fontsize=8,
                                    color=color)
        ax.axhline(floor, color="gray", lw=0.6, ls="--")
        ax.text(0.02, floor * 1.6, "exactly 0 (plotted at 1e-17)", transform=ax.get_yaxis_transform(), fontsize=7,
                color="gray")
        ax.set_xlabel("wall seconds (one core)")
        ax.set_ylabel(ylabel)
        ax.grid(True, which="major", alpha=0.3)
    axes[0].set_title("volume error vs cost (reference: polyhedron volume)")
    axes[1].set_title("wall-area error vs cost (reference: surface area)")
    axes[0].legend(fontsize=7, loc="center right")
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="tiny smoke-test version (grids 16³, 32³; ~1k, ~5k facets)")
    ap.add_argument("--out", default=None, help="output folder (default benchmarks/results, or results/quick with --quick)")
    ap.add_argument("--case", default=None, help=argparse.SUPPRESS)  # internal: one timing case in a fresh process
    ap.add_argument("--warm-cache", action="store_true", help=argparse.SUPPRESS)  # internal: fill numba's cache
    ap.add_argument("--make-geometry", default=None, help=argparse.SUPPRESS)  # internal: build and store a surface
    args = ap.parse_args()
    if args.case is not None:
        run_case(args.case)
        return
    if args.warm_cache:
        warm_up()
        print("RESULT {}")
        return
    if args.make_geometry is not None:
        make_geometry_file(args.make_geometry)
        return

    t_start = time.perf_counter()
    out = args.out or os.path.join(HERE, "results", "quick" if args.quick else "")
    os.makedirs(out, exist_ok=True)
    tori = TORI_QUICK if args.quick else TORI_FULL
    grids = GRIDS_QUICK if args.quick else GRIDS_FULL
    acc_grids = ACC_GRIDS_QUICK if args.quick else ACC_GRIDS_FULL
    sources = measured_sources()
    info = machine_info(sources)
    print(f"machine: {info['machine']} / {info['cpu_model']}, {info['cpu_count']} CPUs; python {info['python']}, "
          f"numpy {info['numpy']}, numba {info['numba']}; {info['date']}")
    print(f"cutcell_pic: commit {info['code_commit']}, sha1 {info['code_sha1']} of the {len(sources)} source files "
          f"it imports")
    print(f"load average before: {os.getloadavg()}")

    tmp = tempfile.mkdtemp(prefix="bench_cutcell_")
    try:
        trows = timing(tori, grids, tmp, info)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    erows = exponents(trows, info)
    shapes = [(label, ("torus", ma, mi)) for label, ma, mi in tori]
    shapes.append(("sphere-1k" if args.quick else "sphere-20k", ("sphere", 3 if args.quick else 5)))
    arows = accuracy(shapes, acc_grids, info)

    write_csv(os.path.join(out, "cutcell_timing.csv"), trows)
    write_csv(os.path.join(out, "cutcell_exponents.csv"), erows)
    write_csv(os.path.join(out, "cutcell_accuracy.csv"), arows)
    plot_timing(trows, os.path.join(out, "cutcell_timing.png"))
    plot_accuracy(arows, os.path.join(out, "cutcell_accuracy.png"), tori[1][0] if len(tori) > 1 else tori[0][0])

    n_t, f_t, s_t = TARGET
    big = [r for r in trows if r["n"] == n_t and r["facets"] >= 0.5 * f_t]
    if big:
        r = big[0]
        verdict = "UNDER" if r["cut_s"] < s_t else "OVER"
        print(f"\ntarget: {n_t}³ cells × {r['facets']:,} facets took {r['cut_s']:.3f} s (peak RSS {r['peak_rss_MB']:.0f} MB) "
              f"-> {verdict} the {s_t:g} s target")
    if code_version(sources)[1] != info["code_sha1"]:
        print("WARNING: cutcell_pic's sources changed while the benchmark ran; rerun for consistent numbers")
    print(f"load average after: {os.getloadavg()}")
    print(f"results in {out}; total {time.perf_counter() - t_start:.0f} s")


if __name__ == "__main__":
    main()
