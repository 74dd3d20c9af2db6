"""The seed's spouted bed (MFIX-PIC sample problem 1, after Kuipers): a central jet into a bed.

A 57 × 100 × 1.5 cm slab (31 × 60 × 1 cells, as in the seed), glass beads d_p = 0.5 mm,
ρ_p = 2600 kg/m³, a 50 cm bed at ε_s = 0.6 carried by 4,560 parcels (~8,600 particles each),
air at minimum fluidization (0.25 m/s) through the bottom with a central 1.5 cm jet at 10 m/s,
no-slip gas walls and free-slip solids walls, Gidaspow drag (Wen & Yu / Ergun), the exa-garg
solid stress: MFIX-Exa's push (P_s = 100 Pa, β = 3, ε_cp = 0.6, e = 0: a slow parcel is brought up
to the local mean velocity, not past it) and Garg's rules with e1 = 0.3, e2 = 0.5 and the case 1a
fix from ε_hold = 0.64.  Bubbles form at the jet, detach and rise.
MFIX-PIC took 80 min on one core for 3 s.

    cutcell-pic run examples/kuipers_jet.py --t-end 3     (finer grid: --set refine=2)

``--set stress=garg`` runs Garg's model alone, as MFIX-PIC did: the jet becomes a standing spout
and the bed carries ~0.85 of its weight (MFIX-PIC: −15 %).
"""

import cutcell_pic as cp

WIDTH, HEIGHT, DEPTH = 0.57, 1.00, 0.015
JET = 0.015


def build(refine=1, parcels=4560, t_end=3.0, stress="exa-garg"):
    jet = cp.Inflow("y-", velocity=10.0, region=((WIDTH / 2 - JET / 2, 0.0), (WIDTH / 2 + JET / 2, DEPTH)))
    return cp.Scene(
        name="kuipers_jet",
        description=__doc__.split("\n")[0],
        grid=cp.Grid((0, 0, 0), (WIDTH, HEIGHT, DEPTH), (round(31 * refine), round(60 * refine), 1)),
        gas=cp.GasProperties(density=1.2, viscosity=1.8e-5),
        gravity=(0.0, -9.81, 0.0),
        boundaries=(cp.Wall("x-"), cp.Wall("x+"), cp.Wall("z-", slip=True), cp.Wall("z+", slip=True),
                    cp.Inflow("y-", velocity=0.25), jet, cp.PressureOutlet("y+", 0.0)),
        solids=cp.Solids(region=((0, 0, 0), (WIDTH, 0.5, DEPTH)), solids_fraction=0.6, diameter=5e-4,
                         density=2600.0, parcels=round(parcels * refine ** 2)),
        particles=cp.ParticleSettings(drag_law="gidaspow", restitution_normal=0.3, restitution_tangential=1.0,
                                      stress=cp.StressModel(stress, eps_cp=0.6, e1=0.3, e2=0.5, case_1a=True,
                                                            eps_hold=0.64, restitution=0.0)),
        t_end=t_end, dt_max=1e-3, parcel_cfl=0.2, output_interval=0.05, snapshots=6,
    )


scene = build()

if __name__ == "__main__":
    import sys

    from cutcell_pic.cli import main

    sys.exit(main(["run", __file__, *sys.argv[1:]]))
