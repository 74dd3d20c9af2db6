"""Whether a run's parcels collect on the grid's cell faces, and how fast they still move.

For each parcel output of a run (its ``vtk/series.pvd``): per axis, the share of parcels within a
tenth of a cell of a cell face (0.2 for positions spread evenly over the cells), and the mean |v|
per axis.  The uniformly fluidized bed with Garg's rules (seed 0, 10 s) goes from 0.20 at the
start to 0.52 on the y-faces at 10 s while its parcels slow from ~1.5 cm/s to 2–3 mm/s: the bed
freezes onto the grid in one-cell stripes (README, the uniform bed's row).

    python benchmarks/lattice_pinning.py OUT_DIR [--every S]
"""

import argparse
import os
import sys

import numpy as np
import pyvista as pv

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from cutcell_pic.output import PVD_NAME, read_series  # noqa: E402

NEAR = 0.1  # of a cell


def near_face_share(points, lo, spacing):
    """Per axis, the share of points within NEAR · h of a cell face of the lattice lo + i h."""
    frac = ((points - lo) / spacing) % 1.0
    return ((frac < NEAR) | (frac > 1.0 - NEAR)).mean(axis=0)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("out_dir")
    ap.add_argument("--every", type=float, default=1.0, help="seconds between the outputs shown")
    args = ap.parse_args(argv)
    series = read_series(os.path.join(args.out_dir, "vtk", PVD_NAME))
    grid = pv.read(next(path for _, path in series if path.endswith(".vtr")))
    lo = np.array([grid.x[0], grid.y[0], grid.z[0]])
    spacing = np.array([grid.x[1] - grid.x[0], grid.y[1] - grid.y[0], grid.z[1] - grid.z[0]])
    print(f"{'t [s]':>7} {'near x-faces':>13} {'y-faces':>8} {'z-faces':>8}   mean |v| x, y, z [m/s]")
    shown = -np.inf
    for time, path in series:
        if not path.endswith(".vtp") or time < shown + args.every - 1e-9:
            continue
        shown = time
        parcels = pv.read(path)
        share = near_face_share(np.asarray(parcels.points), lo, spacing)
        speed = np.abs(np.asarray(parcels.point_data["velocity"])).mean(axis=0)
        print(f"{time:7.2f} {share[0]:13.3f} {share[1]:8.3f} {share[2]:8.3f}   "
              + ", ".join(f"{s:.4f}" for s in speed))


if __name__ == "__main__":
    sys.exit(main())
