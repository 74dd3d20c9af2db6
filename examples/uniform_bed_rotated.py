"""The seed's uniformly fluidized bed (examples/uniform_bed.py) in a box rotated 30° against the grid.

The same 10 × 50 × 2 cm bed, 1 mm beads, 0.8 m/s, Gidaspow drag, Garg's model and ~16,000
parcels, in geometries/box.stl turned 30° about the vertical (gravity stays along −y): the physics
is the aligned bed's, only the grid sees the four side walls at an angle, so they cut cells all
round the bed (the 2 cm depth is four cells across at 30°).  Gas enters through the box's bottom
facets (`SurfaceInflow`) and leaves through its top facets (`SurfaceOutlet`); gas and parcels slip
on the facets.  The pressure drop is measured as in the aligned bed (the default taps: the lowest
and highest fluid layers, gas head taken off); its bottom face is closed to the parcels, as the
aligned bed's box inlet is, so the taps carry the lowest layer out by the parcels' pressure force
alone, ½ ε_s (p_0 − p_1) (`Scene.pressure_drop_monitor`), and its top, with no solids there, not at all.
Must carry the aligned bed's time-averaged pressure drop within 2 % (3 s, seeds 0–3: 0.985 / 0.983 /
0.990 / 0.983 against 0.998 / 0.993 / 0.999 / 0.999 × bed weight, −1.3 / −1.0 / −0.9 / −1.6 %).
(Tilting the box in its 10 × 50 plane with gravity instead puts the inlet facets across cells,
where the gas solver is unstable: see tests/test_scenes.py.)

    cutcell-pic run examples/uniform_bed_rotated.py --t-end 2      (--set angle=0: the box on the grid)
"""

import dataclasses
import os
import sys

import numpy as np
import trimesh

import cutcell_pic as cp
from cutcell_pic.scene import grid_around

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import uniform_bed  # noqa: E402  (the aligned bed this one rotates)

ANGLE = 30.0  # degrees
BOX = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "geometries", "box.stl")


def build(angle=ANGLE, refine=1, parcels=16000, t_end=3.0):
    aligned = uniform_bed.build(refine=refine, parcels=parcels, t_end=t_end)
    width, height, depth = aligned.grid.hi
    h = aligned.grid.spacing[0]
    rotation = trimesh.transformations.rotation_matrix(np.radians(angle), (0, 1, 0))
    across, up, deep = rotation[:3, 0], rotation[:3, 1], rotation[:3, 2]
    geom = cp.load_geometry(BOX).transformed(rotation)
    inflow = next(b for b in aligned.boundaries if isinstance(b, cp.Inflow))
    bed_height = aligned.solids.region[1][1]

    def bed(points):  # the aligned bed's region in the box's own coordinates
        a, s, c = points @ across, points @ up, points @ deep
        return (a >= 0) & (a <= width) & (s >= 0) & (s <= bed_height) & (c >= 0) & (c <= depth)

    return dataclasses.replace(
        aligned, name="uniform_bed_rotated", description=__doc__.split("\n")[0], geometry=geom,
        grid=grid_around(*geom.bounds, h, on_planes=(False, True, False)),
        boundaries=(cp.SurfaceInflow(cp.select_facets(geom, plane=((0, 0, 0), up)), inflow.velocity),
                    cp.SurfaceOutlet(cp.select_facets(geom, plane=(height * up, up)), 0.0)),
        embedded_wall="free-slip", solids=dataclasses.replace(aligned.solids, region=bed), cross_section=width * depth)


scene = build()

if __name__ == "__main__":
    from cutcell_pic.cli import main

    sys.exit(main(["run", __file__, *sys.argv[1:]]))
