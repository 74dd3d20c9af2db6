"""A scene: everything a case states — geometry, grid, gas, boundaries, solids and the models it needs.

A scene builds only what it uses: without ``solids`` there is no parcel machinery; a dilute scene
can set ``stress=StressModel("none")``.  `Simulation` runs a scene.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from .boundary import BoundaryError, SurfaceInflow, SurfaceOutlet, resolve_facets
from .coupling import MPPIC
from .cutcell import cut_cells, staircase_geometry
from .gas import GasProperties, GasSolver
from .geometry import Geometry, empty_geometry
from .grid import Grid
from .particles import ParcelError, ParticlePhase, ParticleSettings, points_in_fluid, seed_parcels
from .stress import StressModel


def grid_around(lo, hi, cell: float, on_planes=(False, False, False), offset: float = 0.3) -> Grid:
    """A grid of cells of side ``cell`` around the box [lo, hi] (a vessel's bounds).

    Along an axis with ``on_planes`` the box's two ends lie on grid planes, one covered layer
    beyond each, and the grid is stretched by 1e-6 cells so that a flat end (an inlet or outlet
    disc) lies just inside the fluid cells: a facet on a grid plane only up to round-off may
    otherwise land in the covered layer, and a facet across a cell leaves slivers.  The ends
    must then be a whole number of cells apart.  Along the other axes the ends lie ``offset``
    cells inside the first and the last cell, so that no wall lies on a grid plane.
    """
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    new_lo, new_hi, shape = lo.copy(), hi.copy(), []
    for d in range(3):
        span = (hi[d] - lo[d]) / cell
        if on_planes[d]:
            n = int(round(span))
            if abs(span - n) > 1e-6:
                raise BoundaryError(f"the ends along {'xyz'[d]} are {span:.6g} cells apart, not a whole number")
            nudge = 1e-6 * cell
            new_lo[d], new_hi[d] = lo[d] - cell - nudge, hi[d] + cell + nudge
            shape.append(n + 2)
        else:
            n = int(np.ceil(span + 2 * offset - 1e-9))
            new_lo[d] = lo[d] - offset * cell
            new_hi[d] = new_lo[d] + n * cell
            shape.append(n)
    return Grid(tuple(new_lo), tuple(new_hi), tuple(shape))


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
    """One case.

    ``pressure_taps`` = two points (low, high) for the monitored pressure drop: the pressure at a
    tap is the fluid-volume-weighted mean over the fluid cells whose fluid centroid lies within
    half a cell of the plane through the point normal to gravity (half a cell = ½ Σ_d |ĝ_d| h_d,
    so on a grid aligned with gravity it is one cell layer).  Default: the lowest and the highest
    fluid cell layer along gravity's main axis.  ``cross_section`` [m²] is the area that carries
    the bed's weight, W/A (default: the lowest fluid layer's mean open section).
    ``references`` holds the numbers the scene is judged against (name → value, with their
    sources as strings); they are copied into summary.json.  ``cut_cells`` = "exact" (the cut-cell
    fractions) or "staircase" (a cell is all fluid or all solid by its centre, for comparison).
    """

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
    cross_section: float | None = None
    references: dict = field(default_factory=dict)
    seed: int = 0
    description: str = ""
    cut_cells: str = "exact"

    def __post_init__(self):
        if self.cut_cells not in ("exact", "staircase"):
            raise ValueError(f"cut_cells must be 'exact' or 'staircase', not {self.cut_cells!r}")

    def build(self, threads: int = 1):
        """(cells, gas solver, MPPIC or None, parcels or None), checking the scene as a user would want;
        the parcel kernels run on ``threads`` threads (`ParticlePhase`)."""
        geom = self.geometry if self.geometry is not None else empty_geometry()
        boundaries, settings = self.boundaries, self.particles
        if self.cut_cells == "staircase" and geom.n_facets:
            original = geom
            geom, parent = staircase_geometry(self.grid, geom)
            boundaries = tuple(replace(b, facets=_on_staircase(b.facets, original, parent))
                               if isinstance(b, (SurfaceInflow, SurfaceOutlet)) else b for b in boundaries)
            if settings.outlet_facets is not None:
                settings = replace(settings, outlet_facets=_on_staircase(settings.outlet_facets, original, parent))
        cells = cut_cells(self.grid, geom)
        gas = GasSolver(cells, geom, self.gas, gravity=self.gravity, boundaries=boundaries,
                        periodic=self.periodic, embedded_wall=self.embedded_wall)
        if self.solids is None:
            return cells, gas, None, None
        s = self.solids
        parcels = seed_parcels(cells, geom, s.region, s.solids_fraction, s.diameter, s.density,
                               parcels_per_cell=s.parcels_per_cell, n_parcels=s.parcels,
                               rng=np.random.default_rng(self.seed), velocity=s.velocity,
                               eps_cp=self.particles.stress.eps_cp)
        phase = ParticlePhase(cells, geom, settings, periodic=self.periodic, threads=threads,
                              closed_faces=gas.closed_box_faces())
        for inlet in self.particles.inlets:
            if inlet.face is None:
                continue
            axis = "xyz".index(inlet.face[0])
            if np.take(cells.area_fraction[axis], 0 if inlet.face[1] == "-" else -1, axis=axis).max() <= 0:
                raise BoundaryError(f"the parcel inlet on {inlet.face} lies outside the fluid (its box face has no open area)")
        if not points_in_fluid(cells, geom, parcels.position).all():
            raise ParcelError("seeded parcels outside the fluid")
        return cells, gas, MPPIC(gas, phase, parcels, parcel_cfl=self.parcel_cfl, seed=self.seed), parcels

    def pressure_drop_monitor(self, cells, open_faces) -> "PressureDrop":
        """The monitored pressure drop, a `PressureDrop` of the cell pressures (and solids fractions).

        Each tap averages the cell pressures with fluid-volume weights (`pressure_taps`).  With the
        default taps (the lowest and the highest fluid layer along gravity) each layer's cell is carried
        out towards its outer face, p_tap = p_0 + ½ c (p_0 − p_1), where the next cell inward holds
        fluid, and the gas's own head ρ_g |g| between the taps (each ½ c h beyond its layer's centres)
        is taken off, to set what is left against the buoyant bed weight per area.  The carry c is what
        the layer's outer half cell adds to the parcels' support that p_0 − p_1 does not hold:
          * c = ε_s (the cell's solids fraction) where the face is closed to the parcels (``open_faces``:
            per axis the open areas as the parcels see them, `ParticlePhase.face_lattice`, where box
            walls and inlets are closed; in a gas-only scene the cut cells' apertures,
            `CutCells.area_fraction`), as over a box inlet or a surface inlet on a grid plane: the drag
            of the parcels in the half cell is already in p_0 − p_1 (c = 1 counted it twice: ~1 % of
            the rotated bed's weight), but they read the next face's gradient over the whole cell,
            which no gas momentum balances;
          * c = 1 where it is open, as at a box outlet under the bed: there that drag lands on the
            face, whose gas momentum takes it between p_0 and the outlet's pressure, outside the taps.
        Both are the discrete momentum balance of gas and parcels: exact for a bed held in the gas
        (tests/test_simulation.py), and the stress budget's floor share under the rotated bed's surface
        inlet went from +0.014 to +0.003 (docs/measurements.md)."""
        g = np.asarray(self.gravity, dtype=float)
        down = g / np.linalg.norm(g) if np.any(g) else np.array([1.0, 0.0, 0.0])  # as `end_layers` orders them
        taps = self.pressure_taps if self.pressure_taps is not None else self._end_layer_centres(cells)
        half = 0.5 * float(np.abs(down) @ np.asarray(self.grid.spacing))
        volume = cells.fluid_volume.ravel()
        fluid = volume > 0
        weights = []
        for point in taps:
            dist = np.zeros(volume.shape)
            dist[fluid] = (cells.fluid_centroid.reshape(-1, 3)[fluid] - np.asarray(point, dtype=float)) @ down
            w = np.where(fluid & (np.abs(dist) <= half), volume, 0.0)
            if w.sum() <= 0:
                raise BoundaryError(f"the pressure tap at {tuple(point)} lies in no fluid cell")
            weights.append((w / w.sum()).reshape(cells.volume_fraction.shape))
        low, high = weights
        if self.pressure_taps is not None or not np.any(g):
            return PressureDrop(low - high)
        axis, first, last = self.end_layers(cells)
        faces = open_faces[axis] > 0
        inward = 1 if first < last else -1
        h = cells.grid.spacing[axis]
        ends = []
        for w, step, sign in ((low, inward, 1.0), (high, -inward, -1.0)):
            carried = sign * 0.5 * w * np.roll(cells.volume_fraction > 0, -step, axis=axis)
            outer_open = faces[_layer_slice(axis, step)]  # each cell's face away from the interior
            ends.append((carried * outer_open, carried * ~outer_open, step))
        return PressureDrop(low - high, axis, tuple(ends), self.gas.density * float(np.linalg.norm(g)),
                            abs(last - first) * h, h)

    def bed_cross_section(self, cells) -> float:
        """The area [m²] that carries the bed's weight: ``cross_section``, or the lowest fluid layer's
        fluid volume over its thickness (its open section where the layer is a prism)."""
        if self.cross_section is not None:
            return float(self.cross_section)
        axis, low, _ = self.end_layers(cells)
        return float(np.take(cells.fluid_volume, low, axis=axis).sum() / cells.grid.spacing[axis])

    def end_layers(self, cells):
        """(axis of gravity, lowest and highest fluid layer index along it)."""
        axis = int(np.argmax(np.abs(self.gravity)))
        fluid = cells.volume_fraction > 0
        layers = np.flatnonzero(np.any(fluid, axis=tuple(a for a in range(3) if a != axis)))
        low, high = (layers[0], layers[-1]) if self.gravity[axis] < 0 else (layers[-1], layers[0])
        return axis, int(low), int(high)

    def _end_layer_centres(self, cells):
        axis, low, high = self.end_layers(cells)
        centre = 0.5 * (np.asarray(self.grid.lo) + np.asarray(self.grid.hi))
        points = []
        for layer in (low, high):
            point = centre.copy()
            point[axis] = self.grid.lo[axis] + (layer + 0.5) * self.grid.spacing[axis]
            points.append(point)
        return points


@dataclass(frozen=True, eq=False)
class PressureDrop:
    """Δp = Σ w p + Σ_ends q (p − p_inner) − ρ_g |g| (H + h Σ_ends |q|) [Pa], q = q_open + q_closed ε_s: the
    taps' cell weights w (+ low, − high), per end (q_open, q_closed, step) the carry weights ½ w (signed as
    w) where the outer face is open or closed (`Scene.pressure_drop_monitor`) towards the next cell
    inward, ``step`` along ``axis``; the gas's specific weight ρ_g |g|, the distance H between the end
    layers' centres and the cell height h.  Without ends (taps the scene places) Δp = Σ w p."""

    weights: np.ndarray
    axis: int = 0
    ends: tuple = ()
    specific_weight: float = 0.0
    height: float = 0.0
    cell: float = 0.0

    def __call__(self, p, eps_s=None) -> float:
        dp = float(np.sum(self.weights * p))
        distance = self.height
        for q_open, q_closed, step in self.ends:
            carry = q_open if eps_s is None else q_open + q_closed * eps_s
            dp += float(np.sum(carry * (p - np.roll(p, -step, axis=self.axis))))
            distance += self.cell * float(np.abs(carry).sum())  # a tap ½ c h beyond its layer's centre
        return dp - self.specific_weight * distance


def _layer_slice(axis: int, step: int):
    """Index of the faces of ``axis`` that bound each cell on the side opposite ``step`` (face i lies below cell i)."""
    idx = [slice(None)] * 3
    idx[axis] = slice(None, -1) if step > 0 else slice(1, None)
    return tuple(idx)


def _on_staircase(facets, geom, parent):
    """Facets of ``geom`` (a mask or a tag name) as facets of its staircase (``parent``: the original
    facet each staircase facet stands for); tag names carry over by themselves."""
    return facets if isinstance(facets, str) else resolve_facets(geom, facets)[parent]
