"""Two-way coupling of the gas and the parcels: one MPPIC time step in the seed's order.

    1. backward estimation: parcels → ε_s, v_s per cell, drag β and β v_s per face
    2. gas: ε_g = 1 − ε_s, solve with the drag implicit (`GasSolver.step`)
    3–7. parcels: interpolation, drag and body force, A_coll, move, walls (`ParticlePhase.advance`)

One drag, two sides: the gas feels β_f (v_s,f − u_f) with β_f = Σ_p w_pf β̃_p V_p / V_f from the same
face weights w_pf the parcels use to read u_g.  One pressure force, two sides: the parcels read ∇p
at cell centres, ½ (g_lo + g_hi) per axis, with the cell weights they deposit ε_s with, so Σ_p V_p ∇p
equals the solids' share Σ_f (1 − ε_g,f) g_f V_f of the gas's faces on the interior faces (not next to
box faces, closed faces or merged small cells: `_pack_cell_gradient`).
"""

from __future__ import annotations

import numpy as np

from .errors import CutCellPicError
from .gas import GasSolver, GasState
from .particles import Parcels, ParticlePhase

MIN_GAS_FRACTION = 0.05  # the gas sees at least this much room; the solids' own fraction is kept exactly
# a cell full of solids (no gas left) to round-off: a cut cell the parcels overfill passes its excess
# to its neighbours up to ε_s = 1 and ends at 1 ± the round-off of what it held (1 + 1e-12 for a sliver
# that held 1,500 times its volume)
FULL = 1.0 - 1e-9


class CouplingError(CutCellPicError, RuntimeError):
    """The coupled run cannot go on (e.g. the solids overfill the cells)."""


class MPPIC:
    """Gas solver + particle phase + parcels, advanced together."""

    def __init__(self, gas: GasSolver, particles: ParticlePhase, parcels: Parcels, parcel_cfl: float = 0.3,
                 seed: int = 0):
        self.gas = gas
        self.particles = particles
        self.parcels = parcels
        self.parcel_cfl = parcel_cfl
        self.fields = None
        self.rng = np.random.default_rng(seed)
        self.eps_dt = None  # the step over which the deposited ε_s last changed

    def stable_time_step(self, state: GasState, cfl: float = 0.5, dt_max: float = np.inf) -> float:
        """Smallest of the gas limit and the parcel limit |v_p| Δt ≤ parcel_cfl · h."""
        dt = self.gas.stable_time_step(state, cfl, dt_max)
        if len(self.parcels):
            speed = np.max(np.abs(self.parcels.velocity) / np.asarray(self.gas.grid.spacing))
            if speed > 0:
                dt = min(dt, self.parcel_cfl / speed)
        return dt

    def initial_state(self, **kwargs) -> GasState:
        """Gas state whose ε_g already holds the parcels, so the first step sees no sudden ∂ε_g/∂t.
        Raises `CouplingError` when the seeded parcels already overfill a cell (too few of them)."""
        eps_s = self.deposit()[0]
        if eps_s.size and eps_s.max() >= FULL:  # nothing has moved yet: the parcels are too heavy for the cells
            where = tuple(int(v) for v in np.unravel_index(np.argmax(eps_s), eps_s.shape))
            cell_volume = float(self.particles.cells.fluid_volume[where])
            raise CouplingError(
                f"solids fraction {eps_s.max():.3g} ≥ 1 in cell {where} before the first step: the seeded parcels "
                f"are too few for the grid (a parcel holds {float(np.max(self.parcels.volume)):.3g} m^3 of solids, "
                f"that cell {cell_volume:.3g} m^3 of fluid); seed more parcels per cell (at least ~3 per bed cell)")
        return self.gas.initial_state(eps_g=np.clip(1.0 - eps_s, MIN_GAS_FRACTION, 1.0), **kwargs)

    def deposit(self, appended: int | None = None):
        """The fields of the parcels (`ParticlePhase.deposit`; ``appended``: complete the last advance's sums)."""
        eps_s, v_s, beta, beta_vs = self.particles.deposit(self.parcels, appended)
        with np.errstate(invalid="ignore", divide="ignore"):
            v_face = [np.where(b > 0, bv / np.where(b > 0, b, 1.0), 0.0) for b, bv in zip(beta, beta_vs)]
        self.fields = (eps_s, v_s, beta, v_face)
        return self.fields

    def step(self, state: GasState, dt: float) -> dict:
        """Advance gas and parcels by ``dt``; raises `CouplingError` when a cell is full of solids (ε_s ≥ 1
        to round-off: `FULL`)."""
        eps_s, v_s, beta, v_face = self.fields if self.fields is not None else self.deposit()
        if eps_s.size and eps_s.max() >= FULL:
            where = tuple(int(v) for v in np.unravel_index(np.argmax(eps_s), eps_s.shape))
            raise CouplingError(f"solids fraction {eps_s.max():.3g} ≥ 1 in cell {where} at t = {state.time:.6g} s: "
                                f"the solid-stress model did not hold the packing (the run blew up)")
        eps_g = np.clip(1.0 - eps_s, MIN_GAS_FRACTION, 1.0)
        info = self.gas.step(state, dt, eps_g=eps_g, beta=beta, v_s=v_face, eps_dt=self.eps_dt)
        self.eps_dt = dt
        left = self.particles.advance(self.parcels, dt, state.u, state.p, eps_s, v_s, self.gas.rho, self.gas.mu,
                                      self.gas.gravity)
        if left:
            self.parcels.compact()
        added = self.particles.inject(self.parcels, dt, self.rng)
        self.deposit(appended=added)  # the advance scattered the parcels it moved
        info["parcels_added"] = added
        info["parcels_left"] = left
        info["stress_impulse"], info["wall_impulse"] = self.particles.impulses
        info["mass_left"] = self.particles.mass_left
        info["max_solids_fraction"] = float(self.fields[0].max()) if self.fields[0].size else 0.0
        return info
