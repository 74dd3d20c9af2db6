"""The ``cutcell-pic`` command line.

    cutcell-pic show GEOMETRY --shape NX NY NZ --out FILE.png [--scale S] [--fluid inside|outside]
                     [--mesh-size H] [--lo X Y Z --hi X Y Z] [--pad FRAC] [--slice-axis x|y|z]

    cutcell-pic run examples/NAME.py [--t-end T] [--out DIR] [--restart CHECKPOINT] [--set NAME=VALUE ...] [--seed N] [--threads N]

``run`` loads a scene script (it defines ``scene``, or ``build(**options)`` taking the ``--set``
values) and runs it (see `cutcell_pic.simulation`); ``python examples/NAME.py`` does the same.
``show`` loads the geometry, cuts it on the grid, prints the cut-cell report and writes a
picture (see `cutcell_pic.visual.render_cut_cells`).  Errors in the input (a missing or open
surface, a grid that misses it, ...) print ``error: <message>`` and exit with status 2.
Each subcommand is a ``_cmd_<name>(args)`` function registered in `build_parser`.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

import numpy as np

from . import __version__
from .errors import CutCellPicError, GridError

EXIT_INPUT_ERROR = 2
DEFAULT_PAD = 0.05


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="cutcell-pic",
        description="Cut-cell MPPIC on Cartesian grids cut by real geometry.")
    parser.add_argument("--version", action="version", version=f"cutcell-pic {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    show = sub.add_parser(
        "show", help="cut a geometry on a grid and write a picture of the cut cells",
        description="Load GEOMETRY, compute its cut cells on a Cartesian grid, print the report and write a PNG: "
                    "the surface with the cut cells coloured by volume fraction, and a slice through the middle "
                    "of the grid with the grid lines and the surface's intersection.")
    show.add_argument("geometry", metavar="GEOMETRY",
                      help="closed surface: STL/OBJ/PLY, gmsh .geo/.step, or a .msh/.vtu mesh")
    show.add_argument("--shape", type=int, nargs=3, metavar=("NX", "NY", "NZ"), required=True,
                      help="cells per axis")
    show.add_argument("--out", required=True, metavar="FILE.png", help="picture to write (PNG)")
    show.add_argument("--scale", type=float, default=1.0, metavar="S",
                      help="factor from file units to metres (1e-3 for a file in mm; default 1)")
    show.add_argument("--fluid", choices=("inside", "outside"), default="inside",
                      help="fluid inside the surface (a vessel, default) or outside it (an obstacle)")
    show.add_argument("--mesh-size", type=float, default=None, metavar="H",
                      help="largest surface element for gmsh formats [file units]")
    show.add_argument("--lo", type=float, nargs=3, metavar=("X", "Y", "Z"), help="grid box low corner [m]")
    show.add_argument("--hi", type=float, nargs=3, metavar=("X", "Y", "Z"), help="grid box high corner [m]")
    show.add_argument("--pad", type=float, default=DEFAULT_PAD, metavar="FRAC",
                      help=f"without --lo/--hi: pad the geometry's bounds by FRAC of their extent on each side "
                           f"(default {DEFAULT_PAD})")
    show.add_argument("--slice-axis", choices=tuple("xyz"), default=None,
                      help="normal of the slice picture (default: the axis of the box's smallest extent)")
    show.set_defaults(func=_cmd_show)

    run = sub.add_parser("run", help="run a scene script", description="Run the scene defined in SCRIPT and write "
                         "monitors.csv, summary.json, a VTK series, PNG pictures and checkpoints into --out.")
    run.add_argument("script", metavar="SCRIPT", help="a scene script, e.g. examples/kuipers_jet.py")
    run.add_argument("--t-end", type=float, default=None, metavar="T", help="simulated time to reach [s]")
    run.add_argument("--out", default=None, metavar="DIR", help="output folder (default out/<scene name>)")
    run.add_argument("--restart", default=None, metavar="CHECKPOINT", help="continue from a checkpoint.npz")
    run.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                     help="option passed to the script's build() (numbers are converted), e.g. --set refine=2")
    run.add_argument("--seed", type=int, default=None, metavar="N",
                     help="random seed of the parcels' seeding and injection (the scene's seed; default its own)")
    run.add_argument("--threads", type=int, default=1, metavar="N",
                     help="run the parcel kernels on N threads (default 1; the deposited sums then differ by "
                          "round-off, and a restart continues bit for bit with the same N)")
    run.add_argument("--no-progress", action="store_true", help="no progress bar")
    run.set_defaults(func=_cmd_run)
    return parser


def load_scene(script: str, options: dict):
    """The scene a script defines: ``build(**options)`` if it has one, else its ``scene``."""
    import importlib.util
    import os

    if not os.path.isfile(script):
        raise CutCellPicError(f"scene script not found: {script}")
    spec = importlib.util.spec_from_file_location("cutcell_pic_scene", script)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    if hasattr(module, "build"):
        return module.build(**options)
    if options:
        raise CutCellPicError(f"{script} has no build() function to take the options {sorted(options)}")
    if not hasattr(module, "scene"):
        raise CutCellPicError(f"{script} defines neither build() nor scene")
    return module.scene


def parse_options(pairs):
    """The ``--set NAME=VALUE`` pairs as build() options (int, else float, else the text)."""
    options = {}
    for pair in pairs:
        if "=" not in pair:
            raise CutCellPicError(f"--set needs NAME=VALUE, not {pair!r}")
        name, value = pair.split("=", 1)
        for convert in (int, float):
            try:
                value = convert(value)
                break
            except ValueError:
                continue
        options[name] = value
    return options


def _cmd_run(args: argparse.Namespace) -> int:
    from .simulation import Simulation

    scene = load_scene(args.script, parse_options(args.set))
    if args.seed is not None:  # an ensemble of runs: the same scene with other random numbers
        scene = dataclasses.replace(scene, seed=args.seed)
    sim = Simulation(scene, args.out, progress=False if args.no_progress else None, threads=args.threads)
    summary = sim.run(t_end=args.t_end, restart=args.restart)
    print(f"{scene.name}: reached t = {summary['time']:.4g} s in {summary['steps']} steps, wall {summary['wall_time']:.1f} s")
    if summary.get("bed_weight_per_area"):
        se = summary["pressure_drop_over_bed_weight_standard_error"]
        print(f"time-averaged pressure drop {summary['time_averaged_pressure_drop']:.1f} Pa, "
              f"bed weight per area {summary['bed_weight_per_area']:.1f} Pa "
              f"(ratio {summary['pressure_drop_over_bed_weight']:.3f}"
              + (f" ± {se:.3f}, one standard error" if se is not None else "") + ")")
        if summary.get("stress_support_over_bed_weight") is not None:
            print(f"carried besides the gas (fractions of the bed weight): the solid-stress model "
                  f"{summary['stress_support_over_bed_weight']:+.3f}, the walls {summary['wall_support_over_bed_weight']:+.3f}")
    if summary.get("solids_outflow_rate"):
        rate = summary["solids_outflow_rate"]
        line = f"mean solids outflow over the second half {rate:.4g} kg/s"
        for name, value in summary["references"].items():
            if name.endswith("_discharge_rate") and value:
                line += f", {name.removesuffix('_discharge_rate')} {value:.4g} kg/s (ratio {rate / value:.3f})"
        print(line)
    print(f"outputs in {sim.out_dir}")
    return 0


def grid_box(bounds: np.ndarray, pad: float) -> tuple[np.ndarray, np.ndarray]:
    """The geometry's bounds padded by ``pad`` of their extent on each side.

    An axis on which the geometry is flat is padded by ``pad`` of the largest extent.
    """
    if not (np.isfinite(pad) and pad >= 0):
        raise GridError(f"--pad must be a number >= 0, not {pad!r}")
    lo, hi = np.asarray(bounds[0], dtype=float), np.asarray(bounds[1], dtype=float)
    extent = hi - lo
    largest = float(extent.max()) if extent.max() > 0 else 1.0
    extent = np.where(extent > 0, extent, largest)
    return lo - pad * extent, hi + pad * extent


def _cmd_show(args: argparse.Namespace) -> int:
    import cutcell_pic as cp
    from .visual import render_cut_cells

    if (args.lo is None) != (args.hi is None):
        raise GridError("give both --lo and --hi for the grid box, or neither (then the geometry's padded bounds)")
    if not args.out.lower().endswith(".png"):
        raise CutCellPicError(f"--out must name a .png file, not {args.out}")
    geom = cp.load_geometry(args.geometry, scale=args.scale, fluid=args.fluid, mesh_size=args.mesh_size)
    if args.lo is None:
        lo, hi = grid_box(geom.bounds, args.pad)
    else:
        lo, hi = np.asarray(args.lo), np.asarray(args.hi)
    grid = cp.Grid(lo=tuple(lo), hi=tuple(hi), shape=tuple(args.shape))
    cells = cp.cut_cells(grid, geom)
    print(cells.report)
    try:
        out = render_cut_cells(geom, cells, args.out, slice_axis=args.slice_axis)
    except OSError as exc:
        raise CutCellPicError(f"could not write {args.out}: {exc}") from exc
    print(f"wrote {out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit status (0 ok, 2 bad input)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except CutCellPicError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_INPUT_ERROR


if __name__ == "__main__":
    sys.exit(main())
