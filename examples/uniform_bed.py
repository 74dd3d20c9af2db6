"""The seed's uniformly fluidized bed (MFIX-PIC sample problem 2).

A 10 × 50 × 2 cm box (20 × 100 × 4 cells), glass beads d_p = 1 mm, ρ_p = 2500 kg/m³, air at
0.8 m/s superficial velocity through the whole bottom face, free-slip walls for gas and solids,
Gidaspow drag ("Wen & Yu / Ergun"), Garg's frictional model (e1 = 0.3, e2 = 0.5 as in the seed,
``--set e1=E``, ``--set e2=E`` to change them; case 1a, rebound along every direction above ε_s = 0.64),
~16,000 parcels (~19 particles each), bed weight 1.96 kPa.  The time-averaged pressure drop
must carry the bed's weight.  A few minutes on one core for 3 s:

    cutcell-pic run examples/uniform_bed.py --t-end 3      (or python examples/uniform_bed.py)
"""

import cutcell_pic as cp

WIDTH, HEIGHT, DEPTH = 0.10, 0.50, 0.02
BED_WEIGHT = 1960.0  # Pa
EPS_BED = 0.58
EPS_MAX = 0.64  # above it any parcel moving into denser packing rebounds: without it a cell overfilled at 7.57 s


def build(refine=1, parcels=16000, t_end=3.0, stress="garg", e1=0.3, e2=0.5):
    bed_height = BED_WEIGHT * WIDTH * DEPTH / 9.81 / 2500.0 / (EPS_BED * WIDTH * DEPTH)
    walls = [cp.Wall(face, slip=True) for face in ("x-", "x+", "z-", "z+")]
    return cp.Scene(
        name="uniform_bed",
        description=__doc__.split("\n")[0],
        grid=cp.Grid((0, 0, 0), (WIDTH, HEIGHT, DEPTH), tuple(max(1, round(n * refine)) for n in (20, 100, 4))),
        gas=cp.GasProperties(density=1.2, viscosity=1.8e-5),
        gravity=(0.0, -9.81, 0.0),
        boundaries=walls + [cp.Inflow("y-", velocity=0.8), cp.PressureOutlet("y+", 0.0)],
        solids=cp.Solids(region=((0, 0, 0), (WIDTH, bed_height, DEPTH)), solids_fraction=EPS_BED,
                         diameter=1e-3, density=2500.0, parcels=parcels),
        particles=cp.ParticleSettings(drag_law="gidaspow", restitution_normal=0.3,
                                      stress=cp.StressModel(stress, eps_cp=0.6, e1=e1, e2=e2, case_1a=True,
                                                            eps_max=EPS_MAX)),
        t_end=t_end, dt_max=1e-3, parcel_cfl=0.2, output_interval=0.05,
    )


scene = build()

if __name__ == "__main__":
    import sys

    from cutcell_pic.cli import main

    sys.exit(main(["run", __file__, *sys.argv[1:]]))
