"""Speed against accuracy, and stability where methods fail: every chart from real runs.

Four sweeps, each a CSV (one row per run: its inputs, outcome, wall time and the machine) and a
PNG drawn from that CSV only:

  accuracy   uniformly fluidized bed and Kuipers jet over grid refinement × parcel count:
             |Δp/W − 1| (against the bed weight), bed height and the time-averaged ε_s profile
             (against the finest run of the sweep) versus wall time, Pareto front marked
  staircase  cylindrical bed and hopper with exact cut cells and with a staircase (cells in or
             out by their centre) at several resolutions: error in held volume, pressure drop and
             discharge rate versus wall time
  stability  sedimentation and the uniform bed for each solid-stress model (Snider, Garg without
             case 1a, Garg with case 1a, the MFIX/MFiX-Exa limiter, exa-garg) over time step × e1
             (Garg) or P_s (Snider, mfix-exa, exa-garg): completed or blown up, and the largest
             ε_s / ε_cp − 1 (exa-garg holds its packs at ε_hold = 0.64: +6.7 % by design)
  scaling    wall seconds per step against cells (fixed parcels) and against parcels (fixed
             grid) over two decades, with fitted exponents

    python benchmarks/charts.py                      # all, default settings (each sweep < 1 h, one core)
    python benchmarks/charts.py --quick              # small settings: minutes (tests/test_charts.py)
    python benchmarks/charts.py --only stability scaling --out DIR

Results go to benchmarks/results/charts/ (quick: benchmarks/results/charts_quick/).
"""

from __future__ import annotations

import os

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import csv  # noqa: E402
import dataclasses  # noqa: E402
import importlib.util  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, HERE)

import cutcell_pic as cp  # noqa: E402
from bench_gas import fit_exponent, machine_meta, write_csv  # noqa: E402
from cutcell_pic.simulation import read_monitors  # noqa: E402

SWEEPS = ("accuracy", "staircase", "stability", "scaling")
JOURNAL = []  # [path]: every run's row is appended there as it finishes (runs.jsonl), so a long sweep cut short keeps them


# ---------------------------------------------------------------------------------- running
def example(name):
    """The module of examples/NAME.py (its ``build`` function makes the scene)."""
    spec = importlib.util.spec_from_file_location(f"example_{name}", os.path.join(ROOT, "examples", f"{name}.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


class ProfiledRun(cp.Simulation):
    """A run that also records, for t ≥ ``t_avg``, the time average of the solids fraction per
    layer along gravity (fluid-volume weighted)."""

    def __init__(self, scene, out_dir, t_avg):
        super().__init__(scene, out_dir, progress=False)
        self.t_avg = t_avg
        self.axis = int(np.argmax(np.abs(scene.gravity)))
        self.others = tuple(a for a in range(3) if a != self.axis)
        volume = self.cells.fluid_volume
        self.layer_volume = volume.sum(axis=self.others)
        self.profile_sum = np.zeros(self.layer_volume.shape)
        self.profile_time = 0.0

    def _step(self, dt):
        info = super()._step(dt)
        if self.state.time > self.t_avg:
            solids = (self.mppic.fields[0] * self.cells.fluid_volume).sum(axis=self.others)
            self.profile_sum += dt * solids / np.maximum(self.layer_volume, 1e-300)
            self.profile_time += dt
        return info

    def profile(self):
        """(heights of the layer centres above the grid's low end along gravity, time-averaged ε_s)."""
        g = self.scene.grid
        z = g.cell_centers(self.axis) - g.lo[self.axis]
        prof = self.profile_sum / max(self.profile_time, 1e-300)
        if self.scene.gravity[self.axis] > 0:  # gravity along +axis: heights from the high end
            z, prof = (g.hi[self.axis] - g.lo[self.axis]) - z[::-1], prof[::-1]
        return z, prof


def bed_height(z, profile, fraction=0.975):
    """Height below which ``fraction`` of the time-averaged solids lie (the expanded bed's surface)."""
    total = np.cumsum(profile)
    if total[-1] <= 0:
        return float("nan")
    return float(np.interp(fraction * total[-1], total, z))


def warm_up(scene):
    """A few steps of ``scene``, not recorded: the JIT compiles (or loads its cache) before any timing."""
    with tempfile.TemporaryDirectory(prefix="cutcell_warm_") as out:
        try:
            cp.Simulation(dataclasses.replace(scene, snapshots=0), out, progress=False).run(t_end=3 * scene.dt_max)
        except cp.CutCellPicError:
            pass


def run_point(scene, t_end, t_avg, /, **inputs):
    """Run ``scene`` to ``t_end`` in a scratch folder; one CSV row with its inputs and outcome."""
    row = dict(inputs, cells=scene.grid.n_cells, t_end=t_end, t_avg=t_avg)
    with tempfile.TemporaryDirectory(prefix="cutcell_chart_") as out:
        t0 = time.perf_counter()
        c0 = time.process_time()
        sim = None
        try:
            sim = ProfiledRun(scene, out, t_avg)
            summary = sim.run(t_end=t_end)
            row.update(status="completed", message="")
        except cp.CutCellPicError as exc:  # a blow-up, a packing the coupling refuses, bad input
            summary = None
            row.update(status="blown up", message=str(exc).splitlines()[0][:200])
        row.update(total_wall_time=time.perf_counter() - t0, cpu_time=time.process_time() - c0)
        if sim is None:
            row["wall_time"] = row["total_wall_time"]
            _journal(row)
            return row, None
        row["wall_time"] = sim.wall_before  # the time loop (steps and in-run outputs), not setup and final pictures
        monitors = read_monitors(os.path.join(out, "monitors.csv"))
        t = monitors["time"]
        largest = float(monitors["max_solids_fraction"].max()) if len(t) else 0.0  # over every step that completed
        row.update(simulated_time=float(t[-1]) if len(t) else 0.0, steps=len(t), parcels=len(sim.parcels),
                   mean_dt=float(t[-1]) / len(t) if len(t) else float("nan"), max_solids_fraction=largest,
                   overshoot=largest / scene.particles.stress.eps_cp - 1.0)
        if len(t) > 8:  # seconds per step once the JIT and the first factorisations are behind
            # (over the span: each monitors row's wall time carries only four digits)
            wall = monitors["wall_time"]
            row["seconds_per_step"] = float((wall[-1] - wall[4]) / (len(wall) - 5))
        weight = sim.bed_weight_per_area()
        late = t > t_avg
        if weight and late.any():
            dp = float(np.average(monitors["pressure_drop"][late], weights=monitors["dt"][late]))
            row.update(bed_weight_per_area=weight, pressure_drop=dp, dp_over_weight=dp / weight)
        if summary is not None and summary.get("solids_outflow_rate") is not None:
            row["discharge_rate"] = summary["solids_outflow_rate"]
        row["fluid_volume"] = float(sim.cells.fluid_volume.sum())
        z, prof = sim.profile()
        if sim.profile_time > 0:
            row["bed_height"] = bed_height(z, prof)
    _journal(row)
    return row, (z, prof) if row["status"] == "completed" else None  # a blown-up run has no profile to compare


def _journal(row):
    if JOURNAL:
        with open(JOURNAL[0], "a") as fh:
            fh.write(json.dumps(row, default=float) + "\n")


def pareto_front(cost, error):
    """Indices of the points no other point beats in both cost and error, cheapest first."""
    order = np.argsort(cost, kind="stable")
    front, best = [], np.inf
    for i in order:
        if np.isfinite(error[i]) and error[i] < best:
            front.append(int(i))
            best = error[i]
    return front


def _log(msg):
    print(msg, flush=True)


def _decorate(ax, xlabel, ylabel, title, legend=True):
    ax.set_xlabel(xlabel)
    if ylabel:
        ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=9)
    if legend:
        ax.legend(fontsize=7)
    ax.grid(True, which="both", alpha=0.3)


def _save(fig, path):
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


# ---------------------------------------------------------------------------- 1. accuracy
ACCURACY = {
    # scene: (t_end, t_avg, [(refine, parcels), ...]); the last pair is the finest, the reference.
    # Every point keeps ≥ ~2.5 parcels per bed cell (see SCALING); the Kuipers jet needs ≥ 4,560 parcels
    # on its grid (fewer: a parcel's solids overfill a wall cell, ε_s > 1, and the run is refused at seeding)
    "default": {"uniform_bed": (1.2, 0.4, [(0.5, 2000), (0.5, 8000), (1, 8000), (1, 16000), (1.5, 32000)]),
                "kuipers_jet": (1.5, 0.5, [(1, 4560), (1, 9120), (1, 18240), (2, 18240), (2, 36480)])},
    "quick": {"uniform_bed": (0.15, 0.05, [(0.5, 1000), (0.5, 3000), (1, 8000)]),
              "kuipers_jet": (0.15, 0.05, [(0.5, 1140), (1, 4560)])},
}


def sweep_accuracy(setting, out, meta):
    rows = []
    for name, (t_end, t_avg, points) in ACCURACY[setting].items():
        build = example(name).build
        warm_up(build(refine=points[0][0], parcels=points[0][1], t_end=t_end))
        runs = []
        for refine, parcels in points:
            # the Kuipers scene scales its parcel count with refine² (parcels per cell fixed): undo that here
            total = parcels / refine ** 2 if name == "kuipers_jet" else parcels
            row, prof = run_point(build(refine=refine, parcels=total, t_end=t_end), t_end, t_avg,
                                  sweep="accuracy", scene=name, refine=refine, parcels_requested=parcels)
            _log(f"  accuracy {name} refine {refine} parcels {parcels}: {row['status']}, "
                 f"Δp/W {row.get('dp_over_weight', float('nan')):.3f}, {row['wall_time']:.1f} s")
            runs.append((row, prof))
        ref_row, ref_prof = runs[-1]
        for row, prof in runs:
            row["dp_error"] = abs(row.get("dp_over_weight", np.nan) - 1.0)
            if row is not ref_row:  # the finest run is the reference of these two, not a point on them
                row["bed_height_error"] = abs(row.get("bed_height", np.nan) / ref_row.get("bed_height", np.nan) - 1.0)
            if prof is not None and ref_prof is not None and row is not ref_row:
                on_ref = np.interp(ref_prof[0], prof[0], prof[1])
                row["profile_error"] = float(np.linalg.norm(on_ref - ref_prof[1]) / np.linalg.norm(ref_prof[1]))
            row["reference"] = f"refine {ref_row['refine']}, {ref_row['parcels_requested']} parcels"
            rows.append(row)
    return finish("accuracy", out, rows, meta)


def plot_accuracy(path, rows):
    metrics = (("dp_error", "|Δp / bed weight − 1|"), ("bed_height_error", "bed height vs finest run"),
               ("profile_error", "ε_s profile vs finest run (L2)"))
    plot_error_panels(path, rows, metrics, [("runs", lambda r: True, "o", "C0")],
                      lambda r: f"×{r['refine']:g}, {r['parcels']:g}p")


def plot_error_panels(path, rows, metrics, series, label_of):
    """One row of panels per scene, one panel per error metric: error against wall time for each
    series (name, row filter, marker, colour), with the Pareto front of the panel's points."""
    plt = _plt()
    scenes = list(dict.fromkeys(r["scene"] for r in rows))
    fig, axes = plt.subplots(len(scenes), len(metrics), figsize=(4.7 * len(metrics), 4 * len(scenes)), squeeze=False)
    for i, name in enumerate(scenes):
        for j, (key, label) in enumerate(metrics):
            ax = axes[i, j]
            walls, errors = [], []
            for series_name, select, marker, colour in series:
                mine = sorted((r for r in rows if r["scene"] == name and r["status"] == "completed" and select(r)),
                              key=lambda r: r["wall_time"])
                wall = np.array([r["wall_time"] for r in mine])
                err = np.array([float(r.get(key, np.nan)) for r in mine])
                # values at round-off (exact cut-cell volumes) are drawn at 1e-16 to stay on the log axis
                err = np.where(np.isfinite(err), np.maximum(err, 1e-16), np.nan)
                ax.loglog(wall, err, marker, color=colour, label=series_name)
                for r, w, e in zip(mine, wall, err):
                    if np.isfinite(e):
                        ax.annotate(label_of(r), (w, e), fontsize=6, xytext=(3, 3), textcoords="offset points")
                walls += list(wall)
                errors += list(err)
            front = pareto_front(np.array(walls), np.array(errors))
            if front:
                ax.loglog(np.array(walls)[front], np.array(errors)[front], "-", color="C3", lw=1.2, alpha=0.7,
                          label="Pareto front")
            _decorate(ax, "wall time [s], one core", label, f"{name}: {label}")
    _save(fig, path)


# --------------------------------------------------------------------------- 2. staircase
STAIRCASE = {
    # scene: (t_end, t_avg, cell sizes [m]); each with exact cut cells and with a staircase
    "default": {"cylinder_bed": (1.0, 0.4, (0.02, 0.0125, 0.01)), "hopper": (1.0, 0.3, (0.02, 0.0125, 0.01))},
    "quick": {"cylinder_bed": (0.05, 0.02, (0.02,)), "hopper": (0.05, 0.02, (0.02,))},
}


def sweep_staircase(setting, out, meta):
    rows = []
    for name, (t_end, t_avg, cell_sizes) in STAIRCASE[setting].items():
        module = example(name)
        build = module.build
        warm_up(build(cell=cell_sizes[0], t_end=t_end))
        runs = []
        for cell in cell_sizes:
            for mode in ("exact", "staircase"):
                scene = dataclasses.replace(build(cell=cell, t_end=t_end), cut_cells=mode)
                row, _ = run_point(scene, t_end, t_avg, sweep="staircase", scene=name, cell=cell, cut_cells=mode)
                _log(f"  staircase {name} cell {cell} m {mode}: {row['status']}, fluid volume "
                     f"{row.get('fluid_volume', float('nan')):.5g} m³, {row['wall_time']:.1f} s")
                runs.append(row)
        staircase_errors(runs, module, discharges=bool(module.scene.references.get("beverloo_discharge_rate")))
        rows += runs
    return finish("staircase", out, rows, meta)


def staircase_errors(runs, module, discharges):
    """Each run's errors: held volume against the vessel's (πR²H for a cylinder the example meshes at
    each cell size, else the volume the example's surface encloses, which exact cut cells hold to
    round-off), the pressure drop against the bed weight (beds) or the discharge rate against the
    finest cut-cell run (hoppers)."""
    if hasattr(module, "RADIUS") and hasattr(module, "HEIGHT"):
        vessel = np.pi * module.RADIUS ** 2 * module.HEIGHT
    else:
        vessel = module.scene.geometry.enclosed_fluid_volume
    finest = min((r for r in runs if r["cut_cells"] == "exact"), key=lambda r: r["cell"], default=None)
    for row in runs:
        row["volume_error"] = abs(row.get("fluid_volume", np.nan) / vessel - 1.0)
        if not discharges:
            row["dp_error"] = abs(row.get("dp_over_weight", np.nan) - 1.0)
        elif finest is not None and finest.get("discharge_rate") and row is not finest:
            row["discharge_error"] = abs(row.get("discharge_rate", np.nan) / finest["discharge_rate"] - 1.0)


def plot_staircase(path, rows):
    metrics = (("volume_error", "held volume error"), ("dp_error", "|Δp / bed weight − 1|"),
               ("discharge_error", "discharge rate vs finest cut-cell run"))
    series = [(mode, lambda r, m=mode: r["cut_cells"] == m, style, colour)
              for mode, style, colour in (("exact", "o-", "C0"), ("staircase", "s--", "C1"))]
    plot_error_panels(path, rows, metrics, series, lambda r: f"{r['cell']:g} m")


# --------------------------------------------------------------------------- 3. stability
MODELS = (("snider", dict(name="snider")), ("garg, no case 1a", dict(name="garg", case_1a=False)),
          ("garg + case 1a", dict(name="garg", case_1a=True)), ("mfix-exa", dict(name="mfix-exa")),
          ("exa-garg", dict(name="exa-garg")))
STABILITY = {
    # scene: (t_end, time steps [s], second parameter values: e1 for Garg, P_s [Pa] for the others)
    "default": {"sedimentation": (3.0, (5e-4, 2e-3, 8e-3), (0.3, 0.6), (10.0, 100.0)),
                "uniform_bed": (0.5, (2.5e-4, 1e-3, 4e-3), (0.3,), (100.0,))},
    "quick": {"sedimentation": (0.2, (1e-3, 8e-3), (0.3,), (100.0,))},
}


def sweep_stability(setting, out, meta):
    rows = []
    for name, (t_end, steps, e1_values, ps_values) in STABILITY[setting].items():
        base = example(name).build(t_end=t_end)
        warm_up(base)
        for label, model in MODELS:
            garg = model["name"] == "garg"
            for value in (e1_values if garg else ps_values):
                stress = dataclasses.replace(base.particles.stress, **model,
                                             **({"e1": value} if garg else {"pressure": value}))
                for dt in steps:
                    # the time step is Δt_max: the parcel CFL limit is opened so that it does not bind
                    scene = dataclasses.replace(base, dt_max=dt, parcel_cfl=5.0, output_interval=t_end / 4,
                                                particles=dataclasses.replace(base.particles, stress=stress))
                    row, _ = run_point(scene, t_end, 0.5 * t_end, sweep="stability", scene=name, model=label,
                                       parameter="e1" if garg else "P_s", value=value, dt=dt)
                    _log(f"  stability {name} {label} {row['parameter']}={value:g} dt={dt:g}: {row['status']}, "
                         f"overshoot {row.get('overshoot', float('nan')):+.3f}, {row['wall_time']:.1f} s")
                    rows.append(row)
    return finish("stability", out, rows, meta)


def plot_stability(path, rows):
    plt = _plt()
    scenes = list(dict.fromkeys(r["scene"] for r in rows))
    labels = [m[0] for m in MODELS]
    fig, axes = plt.subplots(len(scenes), len(labels), figsize=(4 * len(labels), 3.6 * len(scenes)), squeeze=False)
    for i, name in enumerate(scenes):
        for j, label in enumerate(labels):
            ax = axes[i, j]
            mine = [r for r in rows if r["scene"] == name and r["model"] == label]
            values = sorted({r["value"] for r in mine})
            for r in mine:
                y = values.index(r["value"])
                if r["status"] != "completed":
                    ax.plot(r["dt"], y, "x", color="k", ms=12, mew=2)
                    ax.annotate("blown up", (r["dt"], y), fontsize=7, xytext=(6, -10), textcoords="offset points")
                    continue
                over = r.get("overshoot", np.nan)
                colour = "C2" if over <= 0.05 else ("C1" if over <= 0.25 else "C3")
                ax.scatter([r["dt"]], [y], s=180, color=colour, edgecolor="k")
                ax.annotate(f"{100 * over:+.0f}%", (r["dt"], y), fontsize=7, xytext=(8, 4), textcoords="offset points")
            ax.set_xscale("log")
            dts = sorted({r["dt"] for r in mine})
            ax.set_xticks(dts, [f"{dt:g}" for dt in dts])
            ax.minorticks_off()
            ax.set_yticks(range(len(values)), [f"{mine[0]['parameter']} = {v:g}" for v in values] if mine else [])
            ax.set_ylim(-0.7, len(values) - 0.3)
            _decorate(ax, "Δt_max [s] (the gas CFL limit may take smaller steps)", None, f"{name}: {label}",
                      legend=False)
    fig.suptitle("max ε_s / ε_cp − 1 over the run: green ≤ 5%, orange ≤ 25%, red > 25%, × blown up", fontsize=10)
    _save(fig, path)


# ----------------------------------------------------------------------------- 4. scaling
SCALING = {
    # uniform-bed refinements at fixed parcels; parcel counts on the grid of ``parcels_refine``;
    # seconds simulated per run.  At least ~3 parcels per bed cell: with fewer, a cell's share of
    # parcels fluctuates past ε_s = 1
    # (the bed holds 3 × 10⁵ real particles: more parcels than that would weigh less than one each)
    "default": {"refine": (0.4, 0.6, 1.0, 1.5, 2.0), "parcels_fixed": 80000, "parcels_refine": 0.5,
                "parcels": (2000, 6000, 20000, 60000, 200000), "t_end": 0.04},
    "quick": {"refine": (0.5, 1.0), "parcels_fixed": 8000, "parcels_refine": 0.5, "parcels": (4000, 64000),
              "t_end": 0.02},
}


def sweep_scaling(setting, out, meta):
    cfg = SCALING[setting]
    build = example("uniform_bed").build
    warm_up(build(refine=cfg["refine"][0], parcels=cfg["parcels_fixed"], t_end=cfg["t_end"]))
    rows = []
    for kind, values in (("cells", cfg["refine"]), ("parcels", cfg["parcels"])):
        for v in values:
            refine, parcels = (v, cfg["parcels_fixed"]) if kind == "cells" else (cfg["parcels_refine"], v)
            scene = build(refine=refine, parcels=parcels, t_end=cfg["t_end"])
            scene = dataclasses.replace(scene, output_interval=cfg["t_end"])  # outputs stay out of the timing
            row, _ = run_point(scene, cfg["t_end"], cfg["t_end"], sweep="scaling", varied=kind, refine=refine,
                               parcels_requested=parcels)
            _log(f"  scaling {kind}: refine {refine} parcels {parcels}: {row.get('seconds_per_step', float('nan')):.4f}"
                 f" s/step")
            rows.append(row)
    for kind in ("cells", "parcels"):
        mine = [r for r in rows if r["varied"] == kind and "seconds_per_step" in r]
        exponent = fit_exponent([r[kind] for r in mine], [r["seconds_per_step"] for r in mine])[0]
        for r in mine:
            r["exponent"] = exponent
    return finish("scaling", out, rows, meta)


def plot_scaling(path, rows):
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, kind, fixed in ((axes[0], "cells", "parcels"), (axes[1], "parcels", "cells")):
        mine = [r for r in rows if r["varied"] == kind and "seconds_per_step" in r]
        if not mine:
            continue
        x = np.array([r[kind] for r in mine], float)
        y = np.array([r["seconds_per_step"] for r in mine])
        ax.loglog(x, y, "o-", label=f"~ {kind}^{mine[0]['exponent']:.2f}")
        for r, xi, yi in zip(mine, x, y):
            ax.annotate(f"{r[fixed]:g} {fixed}", (xi, yi), fontsize=6, xytext=(3, -9), textcoords="offset points")
        _decorate(ax, kind, "wall seconds per MPPIC step (one core)", f"uniform bed: cost against {kind}")
    _save(fig, path)


# ------------------------------------------------------------------------------------ main
RUNNERS = {"accuracy": sweep_accuracy, "staircase": sweep_staircase, "stability": sweep_stability,
           "scaling": sweep_scaling}
PLOTS = {"accuracy": plot_accuracy, "staircase": plot_staircase, "stability": plot_stability, "scaling": plot_scaling}


def finish(name, out, rows, meta):
    """Stamp the machine on every row, write the sweep's CSV and draw its PNG from those rows."""
    for row in rows:
        row.update(meta)
    write_csv(os.path.join(out, f"{name}.csv"), rows)
    PLOTS[name](os.path.join(out, f"{name}.png"), rows)
    return rows


def read_rows(path):
    """The rows of a sweep's CSV, numbers as floats (what the plots were drawn from)."""
    def value(text):
        try:
            return float(text)
        except ValueError:
            return text

    with open(path) as fh:
        return [{k: value(v) for k, v in r.items() if v != ""} for r in csv.DictReader(fh)]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="small settings (minutes), as the test runs")
    ap.add_argument("--only", nargs="+", choices=SWEEPS, default=list(SWEEPS))
    ap.add_argument("--out", default=None)
    ap.add_argument("--replot", action="store_true", help="only redraw the PNGs from the CSVs in the output folder")
    args = ap.parse_args(argv)
    setting = "quick" if args.quick else "default"
    out = args.out or os.path.join(HERE, "results", "charts_quick" if args.quick else "charts")
    os.makedirs(out, exist_ok=True)
    if args.replot:
        for name in args.only:
            if os.path.exists(os.path.join(out, f"{name}.csv")):
                PLOTS[name](os.path.join(out, f"{name}.png"), read_rows(os.path.join(out, f"{name}.csv")))
        return {}
    meta = machine_meta()
    JOURNAL[:] = [os.path.join(out, "runs.jsonl")]
    results = {}
    for name in args.only:
        t0 = time.perf_counter()
        _log(f"{name} ({setting})")
        results[name] = RUNNERS[name](setting, out, meta)
        _log(f"{name}: {len(results[name])} runs in {time.perf_counter() - t0:.0f} s -> {out}/{name}.csv, .png")
    return results


if __name__ == "__main__":
    main()
