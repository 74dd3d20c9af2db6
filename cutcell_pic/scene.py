"""A scene: everything a case states — geometry, grid, gas, boundaries, solids and the models it needs.

A scene builds only what it uses: without ``solids`` there is no parcel machinery; a dilute scene
can set ``stress=StressModel("none")``.  `Simulation` runs a scene.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .boundary import BoundaryError
from .coupling import MPPIC
from .cutcell import cut_cells
from .gas import GasProperties, GasSolver
from .geometry import Geometry, empty_geometry
from .grid import Grid
from .particles import ParcelError, ParticlePhase, ParticleSettings, points_in_fluid, seed_parcels
from .stress import StressModel


@dataclass(frozen=True)
class Solids:
    """The initial bed: ``region`` ((lo, hi) box or a callable mask) filled to ``solids_fraction``
    with particles of ``diameter`` [m] and ``density`` [kg/m^3], as ``parcels`` parcels in all
    (or ``parcels_per_cell``)."""

    region: object
    solids_fraction: float
    diameter: float
    density: float
    parcels: int | None = None
    parcels_per_cell: float | None = None
    velocity: tuple = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Scene:
    """One case.  ``pressure_taps`` = two points whose cell pressures give the monitored pressure
    drop (default: the mean of the lowest and of the highest fluid cell layer along gravity)."""

    name: str
    grid: Grid
    geometry: Geometry | None = None
    gas: GasProperties = GasProperties()
    gravity: tuple = (0.0, 0.0, -9.81)
    boundaries: tuple = ()
    periodic: tuple = ()
    embedded_wall: str = "no-slip"
    solids: Solids | None = None
    particles: ParticleSettings = field(default_factory=lambda: ParticleSettings(stress=StressModel("garg")))
    t_end: float = 1.0
    dt_max: float = 1e-3
    cfl: float = 0.5
    parcel_cfl: float = 0.3
    output_interval: float = 0.1
    snapshots: int = 4
    pressure_taps: tuple | None = None
    seed: int = 0
    description: str = ""

    def build(self):
        """(cells, gas solver, MPPIC or None, parcels or None), checking the scene as a user would want."""
        geom = self.geometry if self.geometry is not None else empty_geometry()
        cells = cut_cells(self.grid, geom)
        gas = GasSolver(cells, geom, self.gas, gravity=self.gravity, boundaries=self.boundaries,
                        periodic=self.periodic, embedded_wall=self.embedded_wall)
        if self.solids is None:
            return cells, gas, None, None
        s = self.solids
        parcels = seed_parcels(cells, geom, s.region, s.solids_fraction, s.diameter, s.density,
                               parcels_per_cell=s.parcels_per_cell, n_parcels=s.parcels,
                               rng=np.random.default_rng(self.seed), velocity=s.velocity,
                               eps_cp=self.particles.stress.eps_cp)
        phase = ParticlePhase(cells, geom, self.particles, periodic=self.periodic)
        for inlet in self.particles.inlets:
            if inlet.face is None:
                continue
            axis = "xyz".index(inlet.face[0])
            if np.take(cells.area_fraction[axis], 0 if inlet.face[1] == "-" else -1, axis=axis).max() <= 0:
                raise BoundaryError(f"the parcel inlet on {inlet.face} lies outside the fluid (its box face is closed)")
        if not points_in_fluid(cells, geom, parcels.position).all():
            raise ParcelError("seeded parcels outside the fluid")
        return cells, gas, MPPIC(gas, phase, parcels, parcel_cfl=self.parcel_cfl, seed=self.seed), parcels

    def pressure_tap_cells(self, cells) -> tuple[np.ndarray, np.ndarray]:
        """Masks of the cells averaged for the low and the high pressure of the monitored drop."""
        fluid = cells.volume_fraction > 0
        if self.pressure_taps is not None:
            masks = []
            for point in self.pressure_taps:
                idx = np.clip(((np.asarray(point) - np.asarray(self.grid.lo)) / np.asarray(self.grid.spacing)).astype(int),
                              0, np.asarray(self.grid.shape) - 1)
                m = np.zeros(self.grid.shape, dtype=bool)
                m[tuple(idx)] = True
                masks.append(m & fluid)
            return masks[0], masks[1]
        axis = int(np.argmax(np.abs(self.gravity)))
        layers = np.flatnonzero(np.any(fluid, axis=tuple(a for a in range(3) if a != axis)))
        low, high = (layers[0], layers[-1]) if self.gravity[axis] < 0 else (layers[-1], layers[0])
        masks = []
        for layer in (low, high):
            m = np.zeros(self.grid.shape, dtype=bool)
            sl = [slice(None)] * 3
            sl[axis] = layer
            m[tuple(sl)] = True
            masks.append(m & fluid)
        return masks[0], masks[1]
