"""A cylindrical fluidized bed meshed by gmsh (geometries/cylinder.geo): Δp against the bed weight.

A 10 cm × 40 cm vertical cylinder (axis z) holding the uniform bed's charge per area: 1 mm glass
beads, ρ_p = 2500 kg/m³, bed weight 1.96 kPa (settled 13.8 cm at ε_s = 0.58), air at 0.8 m/s through
the bottom disc (gmsh group "inlet", `SurfaceInflow`), pressure outlet on the top disc ("outlet",
`SurfaceOutlet`), free-slip wall; Gidaspow drag and Garg's model as in examples/uniform_bed.py,
16,000 parcels on 1 cm cells (10 across).  The time-averaged pressure drop between the lowest
and the highest cell layer must carry the bed's weight per inlet area.

    cutcell-pic run examples/cylinder_bed.py --t-end 3
"""

import dataclasses
import os
import sys

import cutcell_pic as cp
from cutcell_pic.scene import grid_around

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import uniform_bed  # noqa: E402  (the same beads, gas and models)

GEO = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "geometries", "cylinder.geo")
RADIUS, HEIGHT = 0.05, 0.40  # geometries/cylinder.geo


def build(cell=0.01, parcels=16000, t_end=3.0):
    bed = uniform_bed.build(parcels=parcels, t_end=t_end)
    geom = cp.load_geometry(GEO, mesh_size=cell)
    bed_height = bed.solids.region[1][1]
    return dataclasses.replace(
        bed, name="cylinder_bed", description=__doc__.split("\n")[0], geometry=geom,
        grid=grid_around(*geom.bounds, cell, on_planes=(False, False, True), offset=0.5),
        gravity=(0.0, 0.0, -9.81), boundaries=(cp.SurfaceInflow("inlet", 0.8), cp.SurfaceOutlet("outlet", 0.0)),
        embedded_wall="free-slip",
        solids=dataclasses.replace(bed.solids, region=((-RADIUS, -RADIUS, 0.0), (RADIUS, RADIUS, bed_height))),
        cross_section=float(geom.facet_areas[cp.select_facets(geom, tag="inlet")].sum()))


scene = build()

if __name__ == "__main__":
    from cutcell_pic.cli import main

    sys.exit(main(["run", __file__, *sys.argv[1:]]))
