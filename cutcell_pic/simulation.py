"""Running a scene: the time loop, monitors, VTK/PNG output, checkpoints and restart.

``Simulation(scene, out_dir).run()`` writes into ``out_dir``:
``monitors.csv`` (one row per step: time, dt, pressure_drop, parcels, max_solids_fraction,
wall_time, continuity_residual, solids_mass_out, stress_support, wall_support), ``summary.json``
(inputs, bed weight per area, time-averaged pressure drop with its standard error, the shares of the
bed weight the solid-stress model and the walls carried and mean solids outflow rate
[kg/s] over the second half, the scene's reference numbers, wall time, throughput, status), a VTK series
(``series.pvd``), PNG snapshots, ``pressure_drop.png`` and ``checkpoint.npz`` (written
atomically: a failed run keeps its last good one).  ``run(restart=path)`` continues a checkpoint
exactly: the same steps, the same random numbers, the same results as an uninterrupted run (on
the same number of ``threads`` for the parcels, which sets where their sums are split).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import sys
import time
import warnings

import numpy as np

from .errors import CutCellPicError
from .gas import GasState
from .particles import Parcels

MONITOR_COLUMNS = ("time", "dt", "pressure_drop", "parcels", "max_solids_fraction", "wall_time",
                   "continuity_residual", "solids_mass_out", "stress_support", "wall_support")
PARCEL_FIELDS = ("position", "velocity", "diameter", "density", "weight", "status", "drag")


class SimulationError(CutCellPicError, RuntimeError):
    """A run that stopped: says when, where and why, and where its last good checkpoint is."""


class Simulation:
    """Runs one `Scene` and writes its outputs into ``out_dir``."""

    def __init__(self, scene, out_dir: str | None = None, progress: bool | None = None, threads: int = 1):
        self.scene = scene
        self.out_dir = out_dir or os.path.join("out", scene.name)
        self.progress = sys.stderr.isatty() if progress is None else progress
        self.threads = threads
        self.cells, self.gas, self.mppic, self.parcels = scene.build(threads=threads)
        self.state = self.mppic.initial_state() if self.mppic else self.gas.initial_state()
        self.pressure_monitor = scene.pressure_drop_monitor(
            self.cells, self.mppic.particles.face_lattice if self.mppic else self.cells.area_fraction)
        g = np.asarray(scene.gravity, dtype=float)
        # an impulse along −g per unit of time and bed cross-section: the weight per area it carries
        self.up_per_area = (-g / np.linalg.norm(g) / scene.bed_cross_section(self.cells)
                            if self.mppic and np.any(g) else np.zeros(3))
        self.step_eps_s = None  # the solids fractions the last step's gas solve used
        self.mass_out = 0.0
        self.next_output = 0.0
        self.output_index = 0
        self.wall_before = 0.0

    # ------------------------------------------------------------------ derived numbers
    def bed_weight_per_area(self) -> float | None:
        """(Σ m_p)(1 − ρ_g/ρ_p) |g| / A, with A the scene's `Scene.bed_cross_section`."""
        if self.parcels is None or not len(self.parcels):
            return None
        buoyant = self.parcels.mass * (1.0 - self.scene.gas.density / self.parcels.density)
        return float(buoyant.sum() * np.linalg.norm(self.scene.gravity) / self.scene.bed_cross_section(self.cells))

    def pressure_drop(self) -> float:
        """The monitored pressure drop [Pa] (`Scene.pressure_drop_monitor`), with the solids fractions the
        pressure was solved with (and the parcels read its gradient with)."""
        return self.pressure_monitor(self.state.p, self.step_eps_s)

    # ---------------------------------------------------------------------- the loop
    def run(self, t_end: float | None = None, restart: str | None = None) -> dict:
        os.makedirs(self.out_dir, exist_ok=True)
        t_end = self.scene.t_end if t_end is None else float(t_end)
        if restart:
            self._load_checkpoint(restart)
        from .output import VTKSeries

        self.series = VTKSeries(os.path.join(self.out_dir, "vtk"), self.cells)
        monitor_path = os.path.join(self.out_dir, "monitors.csv")
        mode = "a" if restart and os.path.exists(monitor_path) else "w"
        if mode == "a":
            _extend_monitor_columns(monitor_path)
        status, message = "completed", ""
        wall0 = time.perf_counter() - self.wall_before
        steps0 = self.state.n_steps
        parcel_steps = 0
        bar = _progress(t_end, self.state.time, self.progress)
        with open(monitor_path, mode, newline="") as f:
            writer = csv.writer(f)
            if mode == "w":
                writer.writerow(MONITOR_COLUMNS)
            try:
                if self.state.time >= self.next_output:
                    self._write_outputs(final=False)
                while self.state.time < t_end * (1 - 1e-12):
                    dt = self._time_step(t_end)
                    info = self._step(dt)
                    parcel_steps += len(self.parcels) if self.parcels is not None else 0
                    wall = time.perf_counter() - wall0
                    stress, walls = (float(info[key] @ self.up_per_area) / dt if key in info else 0.0
                                     for key in ("stress_impulse", "wall_impulse"))
                    writer.writerow([f"{self.state.time:.9g}", f"{dt:.6g}", f"{self.pressure_drop():.6g}",
                                     len(self.parcels) if self.parcels is not None else 0,
                                     f"{info.get('max_solids_fraction', 0.0):.6g}", f"{wall:.4g}",
                                     f"{info['continuity_residual']:.3g}", f"{self.mass_out:.6g}",
                                     f"{stress:.6g}", f"{walls:.6g}"])
                    if bar is not None:
                        bar.update(dt)
                        bar.set_postfix_str(f"wall {wall:.0f} s")
                    if self.state.time >= self.next_output * (1 - 1e-12):
                        f.flush()
                        self._write_outputs(final=False)
            except CutCellPicError as exc:
                status, message = "failed", str(exc)
            finally:
                if bar is not None:
                    bar.close()
        self.wall_before = time.perf_counter() - wall0
        summary = self._summary(status, message, steps0, parcel_steps)
        if status == "completed":
            self._write_outputs(final=True)
        with open(os.path.join(self.out_dir, "summary.json"), "w") as f:
            json.dump(summary, f, indent=2)
        if status != "completed":
            raise SimulationError(f"{self.scene.name} stopped at t = {self.state.time:.6g} s: {message}. "
                                  f"Last good checkpoint: {os.path.join(self.out_dir, 'checkpoint.npz')}")
        return summary

    def _time_step(self, t_end):
        limit = (self.mppic.stable_time_step(self.state, self.scene.cfl, self.scene.dt_max) if self.mppic
                 else self.gas.stable_time_step(self.state, self.scene.cfl, self.scene.dt_max))
        return min(limit, max(self.next_output - self.state.time, 1e-12), t_end - self.state.time)

    def _step(self, dt):
        if self.mppic is None:
            return self.gas.step(self.state, dt)
        self.step_eps_s = self.mppic.fields[0]  # set since `initial_state` (and a restart's deposit)
        info = self.mppic.step(self.state, dt)
        self.parcels = self.mppic.parcels
        self.mass_out += info["mass_left"]
        if self.state.n_steps % 20 == 0:
            self.parcels.sort_by_cell(self.cells.grid)  # keeps gathers and scatters in memory order
            self.mppic.deposit()  # the fields as a restart sees them: summed in the new order
        return info

    # ----------------------------------------------------------------------- outputs
    def _write_outputs(self, final: bool):
        from .output import plot_pressure_drop, snapshot_png

        eps_s = self.mppic.fields[0] if self.mppic else None
        if not final:
            self.series.write(self.state.time, self.state, eps_s, self.parcels)
            interval = self.scene.output_interval
            n_out = max(1, int(round(self.scene.t_end / interval)))
            every = max(1, n_out // max(1, self.scene.snapshots))
            if self.output_index % every == 0:
                snapshot_png(os.path.join(self.out_dir, f"snapshot_{self.output_index:04d}.png"), self.cells,
                             self.state, eps_s, self.parcels, title=f"{self.scene.name}  t = {self.state.time:.3f} s",
                             gravity=self.scene.gravity)
            self._write_checkpoint()
            self.output_index += 1
            self.next_output = self.output_index * interval
            return
        snapshot_png(os.path.join(self.out_dir, "final.png"), self.cells, self.state, eps_s, self.parcels,
                     title=f"{self.scene.name}  t = {self.state.time:.3f} s", gravity=self.scene.gravity)
        rows = read_monitors(os.path.join(self.out_dir, "monitors.csv"))
        if len(rows["time"]):
            carried = rows["stress_support"] + rows["wall_support"] if self.mppic else None
            plot_pressure_drop(os.path.join(self.out_dir, "pressure_drop.png"), rows["time"], rows["pressure_drop"],
                               self.bed_weight_per_area(), title=self.scene.name, carried=carried, steps=rows["dt"])

    def _summary(self, status, message, steps0, parcel_steps):
        from .output import time_average

        rows = read_monitors(os.path.join(self.out_dir, "monitors.csv"))
        t = rows["time"]
        second_half = t >= 0.5 * t[-1] if len(t) else np.zeros(0, bool)
        dp_avg, dp_se, dp_tau = time_average(t[second_half], rows["pressure_drop"][second_half],
                                             rows["dt"][second_half]) if second_half.any() else (None, None, None)
        # mean solids outflow over the second half: the last row before it starts the interval
        start = max(int(np.argmax(second_half)) - 1, 0) if second_half.any() else 0
        span = t[-1] - t[start] if len(t) else 0.0
        outflow = float((rows["solids_mass_out"][-1] - rows["solids_mass_out"][start]) / span) if span > 0 else None
        weight = self.bed_weight_per_area()
        # what the solid-stress model and the walls carried: with Δp (the gas) the bed's weight, less
        # the parcels' change of momentum and what parcels leaving or entering take or bring
        # (`ParticlePhase.advance`); rows of an earlier version's run, restarted, hold none (nan)
        shares = {}
        for key in ("stress_support", "wall_support"):
            booked = second_half & np.isfinite(rows[key])
            shares[f"{key}_over_bed_weight"] = (float(np.average(rows[key][booked], weights=rows["dt"][booked]) / weight)
                                                if weight and booked.any() else None)
        wall = self.wall_before
        steps = self.state.n_steps - steps0
        s = self.scene
        return {
            "scene": s.name, "description": s.description, "status": status, "message": message,
            "grid_shape": list(s.grid.shape), "grid_lo": list(s.grid.lo), "grid_hi": list(s.grid.hi),
            "gas": {"density": s.gas.density, "viscosity": s.gas.viscosity}, "gravity": list(s.gravity),
            "solids": None if s.solids is None else {
                "diameter": s.solids.diameter, "density": s.solids.density, "solids_fraction": s.solids.solids_fraction,
                "drag_law": s.particles.drag_law, "stress": dataclasses.asdict(s.particles.stress)},
            "seed": s.seed, "threads": self.threads, "time": self.state.time, "steps": self.state.n_steps,
            "wall_time": wall,
            "parcels": len(self.parcels) if self.parcels is not None else 0,
            "bed_weight_per_area": weight, "time_averaged_pressure_drop": dp_avg,
            "pressure_drop_over_bed_weight": (dp_avg / weight) if (weight and dp_avg is not None) else None,
            "pressure_drop_standard_error": dp_se, "pressure_drop_correlation_time": dp_tau,
            "pressure_drop_over_bed_weight_standard_error": (dp_se / weight) if (weight and dp_se is not None) else None,
            **shares,
            "solids_mass_out": self.mass_out, "solids_outflow_rate": outflow,
            "references": dict(s.references),
            "parcel_steps_per_second": parcel_steps / wall if wall > 0 else None,
            "cell_steps_per_second": steps * s.grid.n_cells / wall if wall > 0 else None,
        }

    # ------------------------------------------------------------------- checkpoints
    def _write_checkpoint(self):
        """Everything the next step depends on, to a temporary file renamed over the old one."""
        st = self.state
        data = {"time": st.time, "n_steps": st.n_steps, "p": st.p, "eps_g": st.eps_g,
                "outlet_velocity": st.outlet_velocity, "u0": st.u[0], "u1": st.u[1], "u2": st.u[2],
                "mass_out": self.mass_out, "next_output": self.next_output + self.scene.output_interval,
                "output_index": self.output_index + 1}
        if self.mppic is not None:
            for name in PARCEL_FIELDS:
                data["parcel_" + name] = getattr(self.parcels, name)
            data["rng_state"] = np.array(json.dumps(self.mppic.rng.bit_generator.state))
            data["inlet_carry"] = self.mppic.particles._inlet_carry
            data["eps_dt"] = np.nan if self.mppic.eps_dt is None else self.mppic.eps_dt
            data["threads"] = self.threads
            self.mppic.deposit()  # a restarted run deposits its parcels afresh, split as they are now: so does this one
        path = os.path.join(self.out_dir, "checkpoint.npz")
        tmp = path + ".tmp.npz"
        np.savez(tmp, **data)
        os.replace(tmp, path)
        self.gas.reset_factorizations()  # a restarted run starts without them: so does this one

    def _load_checkpoint(self, path):
        if not os.path.isfile(path):
            raise SimulationError(f"checkpoint not found: {path}")
        with np.load(path, allow_pickle=False) as data:
            u = [data["u0"].copy(), data["u1"].copy(), data["u2"].copy()]
            self.state = GasState(u, data["p"].copy(), data["eps_g"].copy(), float(data["time"]), int(data["n_steps"]),
                                  data["outlet_velocity"].copy())
            self.mass_out = float(data["mass_out"])
            self.next_output = float(data["next_output"])
            self.output_index = int(data["output_index"])
            if self.mppic is not None:
                fields = {name: data["parcel_" + name].copy() for name in PARCEL_FIELDS}
                self.parcels = Parcels(**fields)
                self.mppic.parcels = self.parcels
                self.mppic.rng.bit_generator.state = json.loads(str(data["rng_state"]))
                self.mppic.particles._inlet_carry = data["inlet_carry"].copy()
                eps_dt = float(data["eps_dt"])
                self.mppic.eps_dt = None if np.isnan(eps_dt) else eps_dt
                saved = int(data["threads"]) if "threads" in data else 1
                if saved != self.threads:
                    warnings.warn(f"{path} was written by a run on {saved} parcel threads, this one has "
                                  f"{self.threads}: it continues the run to round-off, not bit for bit")
                self.mppic.deposit()
        self.gas.reset_factorizations()


def _extend_monitor_columns(path):
    """Give a monitors.csv that an earlier version wrote (fewer columns) today's header, its rows nan in
    the columns they lack, so that the rows a restart appends line up with it."""
    with open(path, newline="") as f:
        if tuple(next(csv.reader(f), ())) == MONITOR_COLUMNS:
            return
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    tmp = path + ".tmp"
    with open(tmp, "w", newline="") as f:
        writer = csv.DictWriter(f, MONITOR_COLUMNS, restval="nan", extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
    os.replace(tmp, path)


def read_monitors(path) -> dict:
    """The columns of a run's monitors.csv as float arrays (`MONITOR_COLUMNS`, or those of its header:
    a run of an earlier version has fewer)."""
    with open(path) as f:
        reader = csv.DictReader(f)
        rows = list(reader)
    return {key: np.array([float(r[key]) for r in rows]) for key in reader.fieldnames or MONITOR_COLUMNS}


def _progress(t_end, t0, enabled):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=t_end, initial=t0, unit="s", unit_scale=False, desc="simulated time",
                bar_format="{desc}: {n:.3f}/{total:.3f} s |{bar}| wall {elapsed} left {remaining} {postfix}")
