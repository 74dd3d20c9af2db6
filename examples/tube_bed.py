"""A fluidized bed with an immersed horizontal tube (geometries/tube.stl): Δp against the bed weight.

A 10 × 2 × 50 cm slab (x wide, y deep, z up; 20 × 4 × 100 cells), the uniform bed's 1 mm glass
beads (ρ_p = 2500 kg/m³) settled 20 cm deep at ε_s = 0.58, air at 0.8 m/s through the whole bottom
face, free-slip walls, Gidaspow drag and Garg's model as in examples/uniform_bed.py.  A tube of
3 cm diameter crosses the slab along y at 15 cm height (moved half a cell in x and z onto a cell centre; the
grid clips the tube's ends), free-slip
for the gas; no parcel may enter it.  A fluidized bed that holds the tube carries its own weight
plus the suspension the tube displaces: Δp ≈ (W/A)(1 + V_tube/(A H)), 1.035 × W/A with H the settled
height (the expanded bed gives a little less).

    cutcell-pic run examples/tube_bed.py --t-end 3
"""

import dataclasses
import os
import sys

import numpy as np
import trimesh

import cutcell_pic as cp

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import uniform_bed  # noqa: E402  (the same beads, gas and models)

TUBE = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "geometries", "tube.stl")
WIDTH, DEPTH, HEIGHT = 0.10, 0.02, 0.50
TUBE_RADIUS = 0.015
BED_HEIGHT = 0.20


def build(refine=1, parcels=23000, t_end=3.0, height=HEIGHT, bed_height=BED_HEIGHT):
    bed = uniform_bed.build(parcels=parcels, t_end=t_end)
    h = WIDTH / (20 * refine)
    # the tube's axis through cell centres: no small cut cells (the gas is unstable in those under dense parcels)
    tube = cp.load_geometry(TUBE, fluid="outside").transformed(trimesh.transformations.translation_matrix((h / 2, 0, h / 2)))
    walls = [cp.Wall(face, slip=True) for face in ("x-", "x+", "y-", "y+")]
    return dataclasses.replace(
        bed, name="tube_bed", description=__doc__.split("\n")[0],
        grid=cp.Grid((-WIDTH / 2, -DEPTH / 2, 0.0), (WIDTH / 2, DEPTH / 2, height),
                     (20 * refine, 4 * refine, int(round(height / h)))),
        geometry=tube, gravity=(0.0, 0.0, -9.81),
        boundaries=walls + [cp.Inflow("z-", velocity=0.8), cp.PressureOutlet("z+", 0.0)], embedded_wall="free-slip",
        solids=dataclasses.replace(bed.solids, region=((-WIDTH / 2, -DEPTH / 2, 0.0), (WIDTH / 2, DEPTH / 2, bed_height)),
                                   solids_fraction=uniform_bed.EPS_BED),
        references={"expected_pressure_drop_over_bed_weight":
                    1.0 + np.pi * TUBE_RADIUS ** 2 * DEPTH / (WIDTH * DEPTH * bed_height)})


scene = build()

if __name__ == "__main__":
    from cutcell_pic.cli import main

    sys.exit(main(["run", __file__, *sys.argv[1:]]))
