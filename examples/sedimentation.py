"""The seed's sedimentation in a vertical channel: the case a frictional model must survive.

Glass beads (d_p = 0.5 mm, ρ_p = 2500 kg/m³) start uniformly dispersed at ε_s = 0.3 in the middle
of a closed 4 × 20 cm channel (8 × 40 × 1 cells, air, pressure outlet on top) and settle.  Garg's
model with the case 1a fix holds close packing (ε_cp = 0.6) and the bed settles to
inventory / (ε_cp × cross-section) = 5 cm; without the fix (``--set case_1a=0``) or with Snider's
limiter (``--set model=snider``) the bed overpacks far beyond ε_cp.  The step is held to Δt ≤ 1 ms
(``--set dt_max=S``): case 1a rebounds what a resting parcel gains in a step, so the pack rattles at
e1 g Δt; once landed its fullest cell stays within 1 % of ε_cp at 1 ms, and reached 1.13 ε_cp at 2 ms.
About a minute for 5 s:

    cutcell-pic run examples/sedimentation.py
"""

import cutcell_pic as cp

WIDTH, HEIGHT, DEPTH, EPS_CP = 0.04, 0.2, 0.005, 0.6


def build(model="garg", case_1a=1, t_end=5.0, parcels_per_cell=40, dt_max=1e-3):
    walls = [cp.Wall(face, slip=True) for face in ("x-", "x+", "y-", "z-", "z+")]
    return cp.Scene(
        name="sedimentation",
        description=__doc__.split("\n")[0],
        grid=cp.Grid((0, 0, 0), (WIDTH, HEIGHT, DEPTH), (8, 40, 1)),
        gas=cp.GasProperties(density=1.2, viscosity=1.8e-5),
        gravity=(0.0, -9.81, 0.0),
        boundaries=walls + [cp.PressureOutlet("y+", 0.0)],
        solids=cp.Solids(region=((0, 0.05, 0), (WIDTH, 0.15, DEPTH)), solids_fraction=0.3, diameter=5e-4,
                         density=2500.0, parcels_per_cell=parcels_per_cell),
        particles=cp.ParticleSettings(drag_law="gidaspow", restitution_normal=0.3,
                                      stress=cp.StressModel(model, eps_cp=EPS_CP, e1=0.3, e2=0.5,
                                                            case_1a=bool(case_1a))),
        # Garg's model corrects a parcel only once its cell has packed: keep the moves small.  And case 1a
        # rebounds the step's own gravity increment, so a resting pack rattles at e1 g Δt (2.9 mm/s at 1 ms),
        # its cells' ε_s stepping together; at 2 ms that crowded a wall cell to 1.13 ε_cp (docs/measurements.md)
        t_end=t_end, dt_max=dt_max, parcel_cfl=0.05, output_interval=0.25, snapshots=4,
    )


scene = build()

if __name__ == "__main__":
    import sys

    from cutcell_pic.cli import main

    sys.exit(main(["run", __file__, *sys.argv[1:]]))
