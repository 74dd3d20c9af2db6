"""Where a bed's weight goes: the time-averaged vertical force of A_coll against the gas's share.

A time-averaged steady bed carries its weight W (per area) by the gas (the pressure drop Δp) and
by what the solid-stress model adds to the parcels' momentum: Garg's rules and the Snider /
mfix-exa push are not momentum-conserving, so their net impulse is a force on the solids that
only a wall could give.  Each step the script repeats the parcel update from the same state
without A_coll (V = Ṽ), on a copy of the parcels, and records Σ m_p (V − Ṽ) / Δt (vertical, per
bed area); for exa-garg also with the push alone (mfix-exa), splitting that into the push,
Σ m_p (V_push − Ṽ) / Δt, and Garg's rules, Σ m_p (V − V_push) / Δt; where the model has them, also
without ``eps_max``'s rebound, without case 1a and without "slow down" (e2 = 1):
Σ m_p (V − V_without) / Δt is what that rule adds to A_coll's force in the step, all else (the
state, the other rules) as it is.  What Δp/W and A_coll leave over is what the floor carries (the
side walls are free-slip for the solids).  One parcel update per variant per step: 2–5× the run's
parcel cost.  With ``--rows N`` it also gives A_coll's force in N height bands, from the parcels in
packs a wall holds (and the cells next to them: where case 1a acts) and from the rest — what a
pack resting on nothing carries, which only a wall could give.  With ``--walls`` it bins A_coll's force
and the parcels' mass by their distance from the nearer side wall, per horizontal axis, in quarter
cells up to two cells (the walls: the geometry's bounds, or the grid's for a box-face scene) — in an
aligned box, whether the force sits in the wall cells.

    python benchmarks/stress_budget.py examples/kuipers_jet.py --t-end 3 --from 1.5 [--seed N] [--set parcels=18240]
    python benchmarks/stress_budget.py examples/uniform_bed.py --restart out/uniform_bed/checkpoint.npz --t-end 8.7 --from 7.2 --rows 10
    python benchmarks/stress_budget.py examples/uniform_bed.py --restart out/uniform_bed/checkpoint.npz --t-end 10.3 --from 10 --walls
"""

import argparse
import copy
import dataclasses
import os
import sys
import tempfile

import numpy as np

import cutcell_pic as cp
from cutcell_pic.cli import load_scene, parse_options


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("script")
    ap.add_argument("--t-end", type=float, required=True)
    ap.add_argument("--from", dest="t0", type=float, required=True, help="start of the time average [s]")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE")
    ap.add_argument("--seed", type=int, default=None, metavar="N", help="the scene's random seed (as cutcell-pic run --seed)")
    ap.add_argument("--restart", metavar="CHECKPOINT", help="continue a run's checkpoint.npz (a late window without its start)")
    ap.add_argument("--rows", type=int, default=0, metavar="N",
                    help="also A_coll's force in N height bands, split into parcels in packs held by a wall "
                         "(and next to them) and the rest")
    ap.add_argument("--walls", action="store_true",
                    help="also A_coll's force and the parcels' mass by distance from the side walls, in quarter cells")
    args = ap.parse_args(argv)
    scene = load_scene(args.script, parse_options(args.set))
    scene = dataclasses.replace(scene, output_interval=args.t_end, snapshots=1,
                                **({} if args.seed is None else {"seed": args.seed}))
    sim = cp.Simulation(scene, tempfile.mkdtemp(prefix="stress_budget_"), progress=False)
    phase = sim.mppic.particles
    axis = int(np.argmax(np.abs(scene.gravity)))
    up = -np.sign(scene.gravity[axis])
    advance, settings, log, bands, by_wall = phase.advance, phase.settings, [], [], []
    grid = sim.cells.grid
    stress = settings.stress
    variants = {"none": dataclasses.replace(stress, name="none")}  # V = Ṽ: A_coll's whole force
    if stress.name == "exa-garg":
        variants["Garg's rules"] = dataclasses.replace(stress, name="mfix-exa")  # V − V_push: what the rules add
    if stress.packing_rules and stress.eps_max is not None:
        variants["eps_max"] = dataclasses.replace(stress, eps_max=None)
    if stress.packing_rules and stress.case_1a:
        variants["case 1a"] = dataclasses.replace(stress, case_1a=False)
    if stress.packing_rules and stress.e2 != 1.0:
        variants["slow down"] = dataclasses.replace(stress, e2=1.0)  # V = e2 Ṽ with e2 = 1 changes nothing

    def budget_advance(parcels, dt, *fields):
        velocities = []
        for variant in variants.values():
            trial = copy.deepcopy(parcels)
            phase.settings = dataclasses.replace(settings, stress=variant)
            advance(trial, dt, *fields)
            velocities.append(trial.velocity[:, axis])
        phase.settings = settings
        start = parcels.position.copy()
        left = advance(parcels, dt, *fields)  # last: its sums are the ones the step deposits
        mass = parcels.volume * parcels.density
        log.append((sim.state.time + dt, dt, *(up * mass @ (parcels.velocity[:, axis] - v) / dt for v in velocities)))
        force = up * mass * (parcels.velocity[:, axis] - velocities[0]) / dt
        if args.rows:
            bands.append(band_forces(start, force, fields[2]))
        if args.walls:
            by_wall.append(wall_bins(start, force, mass))
        return left

    sides = [d for d in range(3) if d != axis]
    wall_lo, wall_hi = np.asarray(phase.geom.bounds if phase.geom.n_facets else (grid.lo, grid.hi), dtype=float)

    def wall_bins(start, force, mass):
        """Per side axis, A_coll's force and the mass by distance from the nearer wall (quarter cells, 0–2)."""
        distance = np.minimum(start - wall_lo, wall_hi - start) / np.asarray(grid.spacing)
        quarter = np.clip((distance[:, sides] * 4).astype(int), 0, 7)
        return np.array([[np.bincount(q, weights=w, minlength=8) for w in (force, mass)] for q in quarter.T])

    def band_forces(start, force, eps_s):
        """A_coll's force per height band (of the grid's extent along gravity), [held, free]."""
        ijk = grid.cells_of(start)
        _, chi = stress.cell_fields(eps_s)
        held = phase.wall_supported_packs(chi > 0, scene.gravity)[ijk[:, 0], ijk[:, 1], ijk[:, 2]]
        band = ijk[:, axis] * args.rows // grid.shape[axis]
        out = np.zeros((args.rows, 2))
        np.add.at(out, (band, np.where(held, 0, 1)), force)
        return out

    phase.advance = budget_advance
    try:
        status = sim.run(t_end=args.t_end, restart=args.restart)["status"]
    except cp.SimulationError as error:  # a blow-up: the budget of the window it reached
        status = str(error)
    t, dt, *forces = np.array(log).T
    rows = np.genfromtxt(os.path.join(sim.out_dir, "monitors.csv"), delimiter=",", names=True)
    sel, mon = t >= args.t0, rows["time"] >= args.t0
    bed_weight = sim.bed_weight_per_area()
    weight = bed_weight * scene.bed_cross_section(sim.cells)
    dp = np.average(rows["pressure_drop"][mon], weights=rows["dt"][mon]) / bed_weight
    share = dict(zip(variants, (np.average(f[sel], weights=dt[sel]) / weight for f in forces)))
    a_coll = share.pop("none")
    if "Garg's rules" in share:
        share = {"push": a_coll - share["Garg's rules"], **share}
    split = " (" + ", ".join(f"{name} {value:+.3f}" for name, value in share.items()) + ")" if share else ""
    walls = np.average(rows["wall_support"][mon], weights=rows["dt"][mon]) / bed_weight
    print(f"{scene.name} ({stress.name}), t ≥ {args.t0:g} s ({status} at t = {t[-1]:.4g} s), "
          f"fractions of the bed weight: gas (Δp) {dp:.3f}, A_coll {a_coll:+.3f}{split}, "
          f"left to the floor {1 - dp - a_coll:+.3f} (the walls' impulses the run booked: {walls:+.3f})")
    if args.walls:
        force, mass = np.moveaxis(np.average(np.array(by_wall)[sel], axis=0, weights=dt[sel]), 1, 0)
        print("By distance from the nearer side wall, quarter cells 0–0.25 … 1.75–2 (the last: 1.75 on): "
              "A_coll's force (fractions of the bed weight), then the share of the parcels' mass")
        for d, f, m in zip(sides, force / weight, mass / mass.sum(axis=1, keepdims=True)):
            print(f"  {'xyz'[d]}: " + " ".join(f"{v:+.4f}" for v in f))
            print("     " + " ".join(f"{v:.4f}" for v in m))
    if args.rows:
        per_band = np.average(np.array(bands)[sel], axis=0, weights=dt[sel]) / weight
        extent = grid.shape[axis] * grid.spacing[axis]
        print("A_coll by height (fractions of the bed weight): band [m]   held pack (and next to it)   other")
        for b, (held, free) in enumerate(per_band):
            print(f"  {b * extent / args.rows:.3f}–{(b + 1) * extent / args.rows:.3f}   {held:+.4f}   {free:+.4f}")


if __name__ == "__main__":
    sys.exit(main())
