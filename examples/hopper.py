"""Discharge of a conical-bottom hopper (geometries/hopper.stl) under gravity, against Beverloo.

A 20 cm cylinder on a cone (half-angle 28°) narrowing to a 4 cm outlet disc at z = 0, filled 25 cm
deep with 2 mm glass beads (ρ_p = 2500 kg/m³) at ε_s = 0.58, at rest; the parcels leave through the
outlet facets, and the air follows them freely (pressure outlets on the outlet disc and on the
top disc at 40 cm).  Garg's model holds the packing (the parcels in the cells the outlet cuts
fall out without A_coll; case 1a acts along the cone's normal, and not over the outlet, so the
pack slides down the cone as a whole: mass flow); no wall friction.  The mean discharge rate over the second half of the run, in summary.json
("solids_outflow_rate"), is compared with Beverloo, Leniger & van de Velde (1961, Chem. Eng. Sci.
15, 260): W = C ρ_b √g (D_o − k d_p)^{5/2}, C = 0.58, k = 1.4, ρ_b = ε_s ρ_p (0.70 kg/s here;
their flat-bottomed bins; a cone discharges somewhat faster).

    cutcell-pic run examples/hopper.py --t-end 4
    cutcell-pic run examples/hopper.py --t-end 1 --set stress=exa-garg   (the Kuipers jet's push + Garg; e = 0)
"""

import os
import sys

import numpy as np

import cutcell_pic as cp
from cutcell_pic.scene import grid_around

STL = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "geometries", "hopper.stl")
D_VESSEL, D_OUTLET = 0.20, 0.04
D_P, RHO_P, EPS_FILL = 2e-3, 2500.0, 0.58
C_BEVERLOO, K_BEVERLOO = 0.58, 1.4


def beverloo(d_outlet=D_OUTLET, d_p=D_P, bulk_density=EPS_FILL * RHO_P, g=9.81):
    """W = C ρ_b √g (D_o − k d_p)^{5/2} [kg/s] (Beverloo et al. 1961)."""
    return C_BEVERLOO * bulk_density * np.sqrt(g) * (d_outlet - K_BEVERLOO * d_p) ** 2.5


def build(cell=0.01, fill=0.25, parcels_per_cell=6, t_end=4.0, stress="garg"):
    geom = cp.load_geometry(STL)
    outlet = cp.select_facets(geom, plane=((0, 0, 0), (0, 0, -1)))
    top = cp.select_facets(geom, plane=(geom.bounds[1], (0, 0, 1)))
    return cp.Scene(
        name="hopper", description=__doc__.split("\n")[0],
        grid=grid_around(*geom.bounds, cell, on_planes=(False, False, True), offset=0.5), geometry=geom,
        gas=cp.GasProperties(density=1.2, viscosity=1.8e-5), gravity=(0.0, 0.0, -9.81),
        boundaries=(cp.SurfaceOutlet(outlet, 0.0), cp.SurfaceOutlet(top, 0.0)), embedded_wall="no-slip",
        solids=cp.Solids(region=((-D_VESSEL / 2, -D_VESSEL / 2, 0.0), (D_VESSEL / 2, D_VESSEL / 2, fill)),
                         solids_fraction=EPS_FILL, diameter=D_P, density=RHO_P, parcels_per_cell=parcels_per_cell),
        particles=cp.ParticleSettings(drag_law="gidaspow", restitution_normal=0.3, outlet_facets=outlet,
                                      stress=cp.StressModel(stress, eps_cp=0.6, e1=0.3, e2=0.5, case_1a=True,
                                                            restitution=0.0)),
        t_end=t_end, dt_max=1e-3, parcel_cfl=0.2, output_interval=0.1, snapshots=4,
        references={"beverloo_discharge_rate": beverloo(),
                    "beverloo": f"C = {C_BEVERLOO}, k = {K_BEVERLOO}, rho_b = {EPS_FILL * RHO_P:g} kg/m^3, "
                                f"D_o = {D_OUTLET} m, d_p = {D_P} m (Beverloo, Leniger & van de Velde 1961)"},
    )


scene = build()

if __name__ == "__main__":
    from cutcell_pic.cli import main

    sys.exit(main(["run", __file__, *sys.argv[1:]]))
