"""The dispersed phase: parcels as a structure of arrays, seeding, and one MPPIC parcel step.

A parcel stands for ``weight`` real particles of diameter d and density ρ_p; its volume is
V_p = weight · π d³ / 6.  One step, in the seed's order:

1. drag and body force, drag implicit (τ_p = ρ_p / β̃, β̃ = β/ε_s from `drag`):
       Ṽ = (V^n + Δt (g − ∇p/ρ_p + u_g/τ_p)) / (1 + Δt/τ_p)
2. A_coll: Ṽ → V^{n+1} by the solid-stress model (`stress`);
3. X^{n+1} = X^n + Δt V^{n+1};
4. wall BC: specular reflection off the facets crossed (`walls`).

u_g, ∇p, ε_g, v_s and the stress gradient come from the grid by `interpolate`'s weights;
`deposit` sends parcel volume, momentum and drag back with the same weights.  `advance` scatters
each parcel at its new position as it moves it, so the deposition after a step
(``deposit(parcels, appended=k)``) needs no second pass over the parcels.

``ParticlePhase(..., threads=K)`` runs both passes on K threads, each over one contiguous range of
the parcels into sums of its own, added in thread order: each parcel moves as on one thread, bit
for bit; the deposited sums differ from one thread's by round-off where two ranges meet.  The
face kernels of the three axes (the packs `advance` reads, the drag fields `deposit` returns) run
side by side on those threads, with the same results as one after the other.
"""

from __future__ import annotations

import warnings
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from .cutcell import REGULAR, CutCells
from .drag import drag_law_id, drag_per_volume
from .errors import CutCellPicError
from .interpolate import (counts_all_nodes, gather_plain, gather_rows, grid_coordinates, interior_cells, node_masks,
                          plain_corner, plain_weight, trilinear_node, trilinear_total, wall_stencil)
from .stress import StressModel, corrected_component, sloped_case_1a, stress_scale
from .walls import (BOX_OPEN, BOX_PERIODIC, BOX_WALL, PARCEL_ACTIVE, count_crossings, meets_no_wall, periodic_image,
                    wall_clearance, wall_step)


MIN_SEED_FRACTION = 0.05  # cells with less fluid get no parcel at seeding
STRESS_FREE = 2  # `_advance` mode of a cell cut by an outlet
OVERPACKED = 3  # `_advance` mode of a cell at ε_s ≥ eps_max
SLOPED = 4  # `_advance` mode of a held cell a sloped seat cuts: case 1a along the seat's normal
SEAT_SLOPE = 0.05  # least component along g of a wall's unit normal for a pack to rest on it (~3° off vertical)
FLAT_SEAT = 1e-9  # a seat with a facet of unit normal n, 1 − n·ĝ ≤ this, is a floor: case 1a along g


class ParcelError(CutCellPicError, ValueError):
    """Parcels that cannot be placed or moved as asked (no fluid there, weight below one, ...)."""


@dataclass
class Parcels:
    """Structure of arrays, one row per parcel."""

    position: np.ndarray
    velocity: np.ndarray
    diameter: np.ndarray
    density: np.ndarray
    weight: np.ndarray
    status: np.ndarray = field(default=None)
    drag: np.ndarray = field(default=None)  # β̃ of the last step [kg/m^3/s]

    def __post_init__(self):
        n = len(self.position)
        self.position = np.ascontiguousarray(self.position, dtype=float).reshape(n, 3)
        self.velocity = np.ascontiguousarray(self.velocity, dtype=float).reshape(n, 3)
        self.diameter = np.broadcast_to(np.asarray(self.diameter, dtype=float), (n,)).copy()
        self.density = np.broadcast_to(np.asarray(self.density, dtype=float), (n,)).copy()
        self.weight = np.broadcast_to(np.asarray(self.weight, dtype=float), (n,)).copy()
        if np.any(self.weight < 1.0):
            raise ParcelError(f"statistical weight below one (min {self.weight.min():.4g}): a parcel must stand "
                              f"for at least one real particle")
        self.status = np.zeros(n, dtype=np.int64) if self.status is None else self.status
        self.drag = np.zeros(n) if self.drag is None else self.drag

    def __len__(self):
        return len(self.position)

    @property
    def volume(self) -> np.ndarray:
        return self.weight * np.pi * self.diameter ** 3 / 6.0

    @property
    def mass(self) -> np.ndarray:
        return self.volume * self.density

    def compact(self) -> None:
        """Drop the parcels that left the domain."""
        keep = self.status == PARCEL_ACTIVE
        for name in ("position", "velocity", "diameter", "density", "weight", "status", "drag"):
            setattr(self, name, np.ascontiguousarray(getattr(self, name)[keep]))

    def sort_by_cell(self, grid) -> None:
        """Order parcels by cell so gathers and scatters walk memory in order (faster kernels)."""
        ijk = grid.cells_of(self.position)
        order = np.argsort((ijk[:, 0] * grid.shape[1] + ijk[:, 1]) * grid.shape[2] + ijk[:, 2], kind="stable")
        for name in ("position", "velocity", "diameter", "density", "weight", "status", "drag"):
            setattr(self, name, np.ascontiguousarray(getattr(self, name)[order]))


def points_in_fluid(cells: CutCells, geom, points: np.ndarray) -> np.ndarray:
    """True where a point lies in the fluid: in a regular cell, or in a cut cell on the fluid
    side of its walls (no net crossing of the segment to the centre of a nearby regular cell).
    Points whose test is ambiguous (segment through a facet edge) count as not in the fluid.
    """
    grid = cells.grid
    h = np.asarray(grid.spacing)
    lo = np.asarray(grid.lo)
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    inside_box = np.all((points >= lo) & (points <= np.asarray(grid.hi)), axis=1)
    ijk = grid.cells_of(points)
    kind = cells.cell_type[ijk[:, 0], ijk[:, 1], ijk[:, 2]]
    result = inside_box & (kind == REGULAR)
    cut = np.flatnonzero(inside_box & (kind != REGULAR) & (cells.volume_fraction[ijk[:, 0], ijk[:, 1], ijk[:, 2]] > 0))
    if len(cut):
        targets = _nearby_regular_centres(cells, ijk[cut])
        has = np.isfinite(targets[:, 0])
        crossings = count_crossings(points[cut[has]], targets[has], geom.triangles, geom.normals, cells.facet_ptr,
                                    cells.facet_index, lo, h, np.asarray(grid.shape))
        result[cut[has]] = crossings == 0
    return result


def _nearby_regular_centres(cells: CutCells, ijk: np.ndarray) -> np.ndarray:
    """Centre of the nearest regular cell within two cells of each index (NaN where none)."""
    grid = cells.grid
    shape = np.asarray(grid.shape)
    best = np.full((len(ijk), 3), np.nan)
    best_d = np.full(len(ijk), np.inf)
    offsets = np.array([(a, b, c) for a in range(-2, 3) for b in range(-2, 3) for c in range(-2, 3)])
    for off in offsets[np.argsort(np.abs(offsets).sum(axis=1))]:
        nb = ijk + off
        ok = np.all((nb >= 0) & (nb < shape), axis=1)
        nb = np.clip(nb, 0, shape - 1)
        reg = ok & (cells.cell_type[nb[:, 0], nb[:, 1], nb[:, 2]] == REGULAR)
        dist = np.abs(off).sum()
        take = reg & (dist < best_d)
        best[take] = np.asarray(grid.lo) + (nb[take] + 0.5) * np.asarray(grid.spacing)
        best_d[take] = dist
    return best


def seed_parcels(cells: CutCells, geom, region, solids_fraction: float, diameter: float, density: float,
                 parcels_per_cell: float | None = None, weight: float | None = None, eps_cp: float = 0.64,
                 velocity=(0.0, 0.0, 0.0), rng=None, n_parcels: int | None = None) -> Parcels:
    """Fill the fluid part of ``region`` (a (lo, hi) box or a callable mask of points) to
    ``solids_fraction`` with parcels at seeded random positions, none outside the fluid.

    Give one of ``parcels_per_cell``, ``n_parcels`` (the weight follows) or the statistical
    ``weight``.  Every
    cell gets its share of parcels (systematic sampling of the cells' fluid volumes in the
    region, so counts differ from the share by less than one), placed at random in the cell's
    fluid part: the seeded ε_s is uniform up to one parcel per cell, not Poisson-noisy.
    Raises `ParcelError` for a region without fluid, a fraction above close packing or a
    weight below one.
    """
    rng = np.random.default_rng(rng)
    if not 0 < solids_fraction <= eps_cp:
        raise ParcelError(f"solids fraction {solids_fraction} must lie in (0, ε_cp = {eps_cp}]: above close packing "
                          f"the frictional model cannot hold the bed")
    if sum(v is not None for v in (parcels_per_cell, weight, n_parcels)) != 1:
        raise ParcelError("give exactly one of parcels_per_cell, n_parcels and weight")
    grid = cells.grid
    volume = _cell_fluid_volumes(cells, geom, region, rng)
    total = float(volume.sum())
    if total <= 0:
        raise ParcelError(f"the seeding region {region!r} holds no fluid of the grid")
    n_particles = solids_fraction * total / (np.pi * diameter ** 3 / 6.0)
    if parcels_per_cell is not None:
        n_parcels = max(1, int(round(parcels_per_cell * total / grid.cell_volume)))
    elif weight is not None:
        n_parcels = max(1, int(round(n_particles / weight)))
    weight = n_particles / n_parcels
    if weight < 1.0:
        raise ParcelError(f"statistical weight {weight:.4g} below one: fewer real particles than parcels")
    # cells with little fluid get no parcel of their own (rejection sampling there is hopeless and
    # the deposition merges them anyway): their share goes to the other cells
    volume = np.where(cells.volume_fraction.ravel() >= MIN_SEED_FRACTION, volume, 0.0)
    if volume.sum() <= 0:
        raise ParcelError(f"the seeding region {region!r} holds no cell with fluid fraction ≥ {MIN_SEED_FRACTION}")
    edges = np.floor(np.cumsum(volume) / volume.sum() * n_parcels + rng.random())
    counts = np.diff(np.concatenate([[np.floor(rng.random())], edges])).astype(np.int64)
    counts[-1] += n_parcels - counts.sum()
    positions = _sample_in_cells(cells, geom, region, counts, rng)
    vel = np.broadcast_to(np.asarray(velocity, dtype=float), (n_parcels, 3)).copy()
    return Parcels(positions, vel, diameter, density, weight)


def _region_mask(region, points):
    if callable(region):
        return np.asarray(region(points), dtype=bool)
    lo, hi = (np.asarray(v, dtype=float) for v in region)
    return np.all((points >= lo) & (points <= hi), axis=1)


def _cell_fluid_volumes(cells, geom, region, rng, samples_per_cell=64):
    """Fluid volume of the region in each cell: exact κV where a box region covers the whole cell,
    sampled (``samples_per_cell`` points) where the region or the wall cuts it."""
    grid = cells.grid
    h = np.asarray(grid.spacing)
    centres = grid.cell_center_points().reshape(-1, 3)
    kappa = cells.volume_fraction.ravel()
    volume = np.zeros(grid.n_cells)
    if not callable(region):
        lo, hi = (np.asarray(v, dtype=float) for v in region)
        overlap = np.prod(np.clip(np.minimum(centres + h / 2, hi) - np.maximum(centres - h / 2, lo), 0, None), axis=1)
        whole = overlap >= np.prod(h) * (1 - 1e-12)
        volume[whole] = kappa[whole] * np.prod(h)
        regular = kappa == 1.0
        part_box = (overlap > 0) & ~whole & regular
        volume[part_box] = overlap[part_box]
        partial = np.flatnonzero((overlap > 0) & ~whole & ~regular & (kappa > 0))
    else:
        partial = np.flatnonzero(kappa > 0)
    if len(partial):
        pts = centres[partial, None, :] + (rng.random((len(partial), samples_per_cell, 3)) - 0.5) * h
        flat = pts.reshape(-1, 3)
        ok = _region_mask(region, flat) & points_in_fluid(cells, geom, flat)
        volume[partial] = ok.reshape(len(partial), samples_per_cell).mean(axis=1) * np.prod(h)
    return volume


def _sample_in_cells(cells, geom, region, counts, rng):
    """``counts[c]`` uniform random points in the fluid part of cell c inside the region."""
    grid = cells.grid
    h = np.asarray(grid.spacing)
    lower = grid.cell_center_points().reshape(-1, 3) - 0.5 * h
    owner = np.repeat(np.arange(grid.n_cells), counts)
    points = np.empty((len(owner), 3))
    todo = np.arange(len(owner))
    for _ in range(1000):
        if not len(todo):
            return points
        cand = lower[owner[todo]] + rng.random((len(todo), 3)) * h
        ok = _region_mask(region, cand) & points_in_fluid(cells, geom, cand)
        points[todo[ok]] = cand[ok]
        todo = todo[~ok]
    raise ParcelError(f"could not place {len(todo)} parcels in the fluid of the region")


@dataclass(frozen=True)
class ParcelInlet:
    """Parcels entering at a solids mass flow [kg/s] through a box-face patch or surface facets.

    ``face`` ("z-", …) with an optional ``region = ((a_lo, b_lo), (a_hi, b_hi))`` in the face's
    tangential coordinates, or ``facets`` (a mask or tag name).  New parcels carry ``weight``
    particles of ``diameter`` and ``density`` and start with ``velocity`` (into the domain),
    at a random depth within one step's travel behind the inlet.
    """

    mass_flow: float
    diameter: float
    density: float
    weight: float
    velocity: tuple = (0.0, 0.0, 0.0)
    face: str | None = None
    region: tuple | None = None
    facets: object = None


@dataclass(frozen=True)
class ParticleSettings:
    """Choices of the particle phase: drag law, solid stress, wall restitution, box faces.

    box_faces: per box face (``"x-"`` …) "wall", "open" (parcels leave) or "periodic".
    """

    drag_law: str = "gidaspow"
    stress: StressModel = StressModel()
    restitution_normal: float = 0.9
    restitution_tangential: float = 1.0
    box_faces: dict = field(default_factory=dict)
    outlet_facets: object = None
    inlets: tuple = ()


class ParticlePhase:
    """The parcel step on a cut-cell grid: deposition, interpolation, drag, stress, walls; on
    ``threads`` threads (see the module's docstring: one thread by default)."""

    def __init__(self, cells: CutCells, geom, settings: ParticleSettings = ParticleSettings(), periodic=(),
                 threads: int = 1, closed_faces=None):
        if int(threads) != threads or threads < 1:
            raise ValueError(f"threads must be a whole number of at least 1, not {threads!r}")
        self.threads = int(threads)
        self._pool = ThreadPoolExecutor(self.threads) if self.threads > 1 else None
        self.cells = cells
        self.geom = geom
        self.grid = grid = cells.grid
        self.settings = settings
        self.drag_id = drag_law_id(settings.drag_law)
        self.lo = np.asarray(grid.lo)
        self.hi = np.asarray(grid.hi)
        self.h = np.asarray(grid.spacing)
        self.inv_h = 1.0 / self.h
        self.shape = np.asarray(grid.shape)
        self.kappa = cells.volume_fraction
        self.fluid_volume = cells.fluid_volume
        self.aperture = cells.area_fraction
        self.face_lattice = self._face_lattices(closed_faces)
        self.nodes = node_masks(self.kappa, *self.face_lattice)
        self.interior = interior_cells(self.kappa, *self.aperture)
        self.clearance = wall_clearance(cells.facet_ptr, self.kappa)
        self.everywhere = np.ones(self.kappa.shape, dtype=np.bool_)  # case 1a unrestricted (or not used)
        self._no_slope = np.zeros((1, 1, 1, 3))  # read only in `SLOPED` cells, which then there are none of
        self._seats = {}  # gravity → `_Seats`: where a pack can rest, and the slopes case 1a acts along
        nx, ny, nz = grid.shape
        # Σ w V_p, Σ w V_p v_p per cell and Σ w β̃ V_p, Σ w β̃ V_p v_p,d per d-face, filled by `advance` or
        # `deposit`: one set per thread
        self._sums = [(np.zeros((nx * ny * nz, 4)),
                       (np.zeros(((nx + 1) * ny * nz, 2)), np.zeros((nx * (ny + 1) * nz, 2)),
                        np.zeros((nx * ny * (nz + 1), 2))))
                      for _ in range(self.threads)]
        self._advanced = False  # the sums hold the parcels the last advance moved
        self.impulses = np.zeros((2, 3))  # the last advance's A_coll and wall impulses (`advance`)
        self.mass_left = 0.0  # and the mass of the parcels that left in it
        # what `advance` reads per node: u_d and the stress gradients per d-face; ε_s, v_s and ∇p per cell
        # (the ∇p pack's fourth column stays zero: it only pads a row to 32 bytes)
        self._packs = ([np.empty((a.size, 4)) for a in self.aperture], np.empty((nx * ny * nz, 4)),
                       np.zeros((nx * ny * nz, 4)))
        self.box_kind = np.full((3, 2), BOX_WALL, dtype=np.int64)
        names = {"wall": BOX_WALL, "open": BOX_OPEN, "periodic": BOX_PERIODIC}
        for face, kind in settings.box_faces.items():
            self.box_kind["xyz".index(face[0]), "-+".index(face[1])] = names[kind]
        for d in range(3):
            if "xyz"[d] in periodic:
                self.box_kind[d, :] = BOX_PERIODIC
        if periodic and settings.stress.packing_rules:
            warnings.warn(f"{settings.stress.name}'s packing rules on periodic axes {tuple(periodic)}: ε_s and v_s are "
                          "deposited and read on a cell lattice that stops at the wrap plane while ∂χ wraps across it; "
                          "the uniform bed with z periodic overfilled a cell at the wrap plane at 4.46 s (docs/measurements.md)",
                          stacklevel=2)
        self.outlet_facet = np.zeros(geom.n_facets, dtype=np.bool_)
        if settings.outlet_facets is not None:
            from .boundary import resolve_facets

            self.outlet_facet = resolve_facets(geom, settings.outlet_facets)
        # cells an outlet cuts: the solids there leave freely, so they hold no stress (see `advance`)
        self._piece_cell = np.repeat(np.arange(grid.n_cells), np.diff(cells.facet_ptr))  # cell of each facet piece
        self.outlet_cell = np.zeros(grid.n_cells, dtype=bool)
        self.outlet_cell[self._piece_cell[self.outlet_facet[cells.facet_index]]] = True
        self.outlet_cell = self.outlet_cell.reshape(grid.shape)
        self.has_outlet_cells = bool(self.outlet_cell.any())
        self._inlet_carry = np.zeros(len(settings.inlets))
        for inlet in settings.inlets:
            if inlet.weight < 1.0:
                raise ParcelError(f"inlet statistical weight {inlet.weight} below one")
            if (inlet.face is None) == (inlet.facets is None):
                raise ParcelError("a ParcelInlet needs exactly one of face and facets")
        self.face_volume = [cells.face_volume(d) for d in range(3)]
        self.inv_face_volume = [np.where(v > 0, 1.0 / np.where(v > 0, v, 1.0), 0.0) for v in self.face_volume]
        # small-cell groups: each cell's merge target and its group's fluid volume
        self.target = cells.merge_target.ravel().astype(np.int64)
        fluid = self.target >= 0
        group = np.bincount(self.target[fluid], weights=cells.fluid_volume.ravel()[fluid], minlength=grid.n_cells)
        self.group_fluid = np.where(fluid, group[np.maximum(self.target, 0)], 0.0)
        self.groups = _merged_groups(self.target)
        # a group's drag goes back to the faces open to the parcels only: a closed face's control volume
        # (a floor face under a cut cell, ½ κ V) took its share, which no gas momentum felt
        self.drag_pools = [_drag_pool(self.groups[0], np.where(self.face_lattice[d] > 0, self.face_volume[d], 0.0), d,
                                      "xyz"[d] in periodic) for d in range(3)]

    def _face_lattices(self, closed_faces):
        """The open areas of the faces the parcels read and deposit on.  ``closed_faces`` (per axis a mask
        of the box faces where the gas's velocity is given, walls and inlets: `GasSolver.closed_box_faces`)
        are closed, as an embedded wall's faces and a surface inlet's are, except on an axis one cell
        across (2-D: the gas has no momentum along it).  So the gas takes all the drag the parcels feel,
        as in a cell-centred coupling (MPPICFoam); a parcel in the half cell next to such a face reads and
        feeds the next interior face instead.  Open, a wall face took the drag of the parcels in its cell,
        1 − s of it at s cells from the wall, and the parcels read u = 0 there: the uniform bed, 4 cells
        deep, has half its cells against a z wall; closing its walls took its 3 s Δp over t ≥ 1.5 s from
        0.977 to 0.997 (four seeds).  Closing its inlet as well left that at 0.997 and its mean over
        5–10 s went from 0.964 to 0.973 (four seeds; it still sinks): see docs/measurements.md."""
        if closed_faces is None:  # a bare phase (tests, benchmarks): every box face open
            return self.aperture
        return [np.where(closed, 0.0, a) if n > 1 else a for a, closed, n in zip(self.aperture, closed_faces, self.shape)]

    def inject(self, parcels: Parcels, dt: float, rng) -> int:
        """Add the parcels the inlets deliver during ``dt`` (fractional parcels carry over)."""
        added = 0
        for n, inlet in enumerate(self.settings.inlets):
            parcel_mass = inlet.weight * inlet.density * np.pi * inlet.diameter ** 3 / 6.0
            self._inlet_carry[n] += inlet.mass_flow * dt / parcel_mass
            count = int(self._inlet_carry[n])
            if count == 0:
                continue
            pts = self._inlet_points(inlet, count, dt, rng)
            self._inlet_carry[n] -= len(pts)
            vel = np.broadcast_to(np.asarray(inlet.velocity, dtype=float), (len(pts), 3))
            new = Parcels(pts, vel, inlet.diameter, inlet.density, inlet.weight)
            for name in ("position", "velocity", "diameter", "density", "weight", "status", "drag"):
                setattr(parcels, name, np.concatenate([getattr(parcels, name), getattr(new, name)]))
            added += len(pts)
        return added

    def _inlet_points(self, inlet, count, dt, rng):
        speed = float(np.linalg.norm(inlet.velocity))
        depth = max(speed * dt, 1e-6 * float(self.h.min()))
        pts = np.zeros((0, 3))
        for _ in range(100):
            if inlet.face is not None:
                axis, side = "xyz".index(inlet.face[0]), "-+".index(inlet.face[1])
                tang = [a for a in range(3) if a != axis]
                lo_t = [self.lo[a] for a in tang]
                hi_t = [self.hi[a] for a in tang]
                if inlet.region is not None:
                    lo_t = np.maximum(lo_t, inlet.region[0])
                    hi_t = np.minimum(hi_t, inlet.region[1])
                cand = np.zeros((2 * count, 3))
                for c, a in enumerate(tang):
                    cand[:, a] = lo_t[c] + rng.random(2 * count) * (hi_t[c] - lo_t[c])
                inward = 1.0 if side == 0 else -1.0
                cand[:, axis] = (self.lo[axis] if side == 0 else self.hi[axis]) + inward * rng.random(2 * count) * depth
            else:
                from .boundary import resolve_facets

                mask = resolve_facets(self.geom, inlet.facets)
                tri = self.geom.triangles[mask]
                area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
                pick = rng.choice(len(tri), 2 * count, p=area / area.sum())
                r1, r2 = rng.random(2 * count), rng.random(2 * count)
                flip = r1 + r2 > 1
                r1[flip], r2[flip] = 1 - r1[flip], 1 - r2[flip]
                t = tri[pick]
                cand = t[:, 0] + r1[:, None] * (t[:, 1] - t[:, 0]) + r2[:, None] * (t[:, 2] - t[:, 0])
                cand -= self.geom.normals[mask][pick] * (rng.random(2 * count) * depth + 1e-9 * float(self.h.min()))[:, None]
            ok = points_in_fluid(self.cells, self.geom, cand)
            pts = np.concatenate([pts, cand[ok]])
            if len(pts) >= count:
                return pts[:count]
        raise ParcelError(f"the inlet {inlet} has no fluid next to it: could place only {len(pts)} of {count} parcels")

    def check_inside(self, parcels: Parcels) -> None:
        """Raise `ParcelError` if any parcel lies outside the fluid."""
        ok = points_in_fluid(self.cells, self.geom, parcels.position)
        if not ok.all():
            bad = np.flatnonzero(~ok)
            raise ParcelError(f"{len(bad)} parcels lie outside the fluid, e.g. parcel {bad[0]} at {parcels.position[bad[0]]}")

    def deposit(self, parcels: Parcels, appended: int | None = None):
        """Backward estimation: ε_s and v_s per cell, drag coefficient β and β v_s per face.

        Returns (eps_s, v_s (nx,ny,nz,3), beta (3 face arrays), beta_vs (3 face arrays)).
        Σ_cells ε_s κV = Σ_parcels V_p to round-off: weights are renormalized over fluid cells,
        small cells hand their share to their merge target, a cut cell filled beyond ε_s = 1 passes
        its excess to its open neighbours, and no cell is clipped.  The drag of a merged group is
        pooled too (`_face_fields`): a sliver face no parcel reaches would otherwise leave its gas
        without drag, free to race ahead of the bed's gas (and to shrink the time step).

        ``appended``: None scatters every parcel.  A count k takes the sums of the last `advance`,
        which scattered the parcels it moved at their new positions, and adds the last k parcels
        (appended since, e.g. by `inject`) with the last thread's sums: on one thread the same fields,
        bit for bit, as ``deposit(parcels)``; on K threads the same to round-off where ranges meet (the
        ranges of ``deposit(parcels)`` split the parcels as they are now, those of the advance split
        them as they were).
        """
        if appended is not None and not self._advanced:
            raise ParcelError("deposit(parcels, appended) completes the sums of an advance, but none is pending")
        grid = (self.lo, self.inv_h, self.shape, self.nodes, self.interior)
        if appended is None:
            self._over_ranges(parcels, lambda part, sums: _deposit(*part[:4], *part[5:], 0, *grid, *sums))
        else:  # the appended parcels go with the last thread's range, after the parcels it moved
            _deposit(parcels.position, parcels.velocity, parcels.weight, parcels.diameter, parcels.drag,
                     parcels.status, len(parcels) - appended, *grid, *self._sums[-1])
        self._advanced = False
        cell_sums, face_sums = self._summed()
        eps_s, v_s = _group_average(cell_sums, self.target, self.group_fluid, *self.groups)
        eps_s, v_s = _spread_overfull(eps_s.reshape(self.kappa.shape), v_s.reshape(self.kappa.shape + (3,)), self.kappa,
                                      self.fluid_volume, self.aperture[0], self.aperture[1], self.aperture[2],
                                      self.grid.face_areas, 1.0)
        per_axis = self._each(lambda d: _face_fields(face_sums[d], self.inv_face_volume[d].ravel(),
                                                     *self.drag_pools[d]), range(3))
        beta = [b.reshape(self.aperture[d].shape) for d, (b, _) in enumerate(per_axis)]
        beta_vs = [bv.reshape(self.aperture[d].shape) for d, (_, bv) in enumerate(per_axis)]
        return eps_s, v_s, beta, beta_vs

    def _summed(self):
        """The threads' sums added, in thread order, into the first set (returned); each thread adds
        the rows of its share of each array."""
        first, *others = [(cell_sums, *face_sums) for cell_sums, face_sums in self._sums]

        def add_rows(k):
            for a, target in enumerate(first):
                lo, hi = len(target) * k // self.threads, len(target) * (k + 1) // self.threads
                for other in others:
                    target[lo:hi] += other[a][lo:hi]

        if others:
            self._each(add_rows, range(self.threads))
        return first[0], first[1:]

    def _over_ranges(self, parcels: Parcels, kernel) -> list:
        """kernel(arrays, sums) per thread, over its contiguous range of the parcels, with arrays its
        views of (position, velocity, weight, diameter, density, drag, status), the kernels' order, and
        sums its own, cleared first."""
        n = len(parcels)
        arrays = (parcels.position, parcels.velocity, parcels.weight, parcels.diameter, parcels.density, parcels.drag,
                  parcels.status)

        def run(k):
            lo, hi = n * k // self.threads, n * (k + 1) // self.threads
            cell_sums, face_sums = self._sums[k]
            for sums in (cell_sums, *face_sums):  # each thread clears its own
                sums.fill(0.0)
            return kernel(tuple(a[lo:hi] for a in arrays), self._sums[k])

        return self._each(run, range(self.threads))

    def _each(self, task, items) -> list:
        """[task(item) for item in items], shared out among the threads (tasks that write apart)."""
        if self._pool is None:
            return [task(item) for item in items]
        return list(self._pool.map(task, items))

    def advance(self, parcels: Parcels, dt: float, u_gas, p_gas, eps_s, v_s, rho_g: float, mu_g: float,
                gravity) -> int:
        """One parcel step (drag and body force, A_coll, move, walls); returns parcels that left.

        Each parcel that stays is scattered at its new position as it goes: ``deposit(parcels,
        appended=k)`` then gives the new fields without another pass over the parcels.  Sets
        ``impulses`` (2 × 3) [kg m/s]: the momentum the solid-stress model gave the parcels,
        Σ_p m_p (V_p^{n+1} − Ṽ_p), and what the walls gave those that stayed, Σ_p m_p (V_after −
        V_before) — neither is an exchange with the gas, so with the drag, the pressure force and
        gravity they close the parcels' momentum balance (less the momentum of the parcels that left,
        and of those an inlet adds), and their vertical parts are the weight the model and the walls
        carry (`Simulation`'s ``stress_support`` and ``wall_support``).  Sets ``mass_left`` [kg], the
        mass of the parcels that left."""
        stress = self.settings.stress
        tau, chi = stress.cell_fields(eps_s)
        limited = stress.packing_rules and stress.case_1a and stress.wall_supported
        rebound = self.wall_supported_packs(chi > 0, gravity) if limited else self.everywhere
        # an outlet is an opening, not a floor: the parcels in a cell it cuts fall out freely (no
        # A_coll; taken as cells like any other, a packed outlet cell stood on its outlet facets and
        # Garg's rules rebounded every parcel in and above it: the hopper never discharged), and the
        # packed cells standing on it are not held (`wall_supported_packs`)
        mode = rebound.view(np.int8)
        slope = self._no_slope
        if limited:
            seats = self._seat_cells(gravity)
            if seats.sloped is not None:  # case 1a along the seat's normal in the cells a sloped seat cuts
                mode = np.where(rebound & seats.sloped, np.int8(SLOPED), mode)
                slope = seats.slope
        if stress.packing_rules and stress.eps_max is not None:
            mode = np.where(eps_s >= stress.eps_max, np.int8(OVERPACKED), mode)
        if self.has_outlet_cells:
            mode = np.where(self.outlet_cell, np.int8(STRESS_FREE), mode)
        packs, pack_c, pack_g = self._packs
        self._each(lambda d: _pack_faces(packs[d], u_gas[d], p_gas, tau, chi, self.aperture[d], d, float(self.h[d]),
                                         self.box_kind[d, 0] == BOX_PERIODIC), range(3))
        _pack_cells(pack_c, eps_s, v_s)
        _pack_cell_gradient(pack_g, packs[0], packs[1], packs[2], *self.aperture)
        walls = (self.geom.triangles, self.geom.normals, self.outlet_facet, self.cells.facet_ptr,
                 self.cells.facet_index, self.hi, self.h, self.box_kind, float(self.settings.restitution_normal),
                 float(self.settings.restitution_tangential))
        fields = (float(dt), self.lo, self.inv_h, self.shape, self.kappa, self.nodes, self.interior, self.clearance,
                  packs[0], packs[1], packs[2], pack_c, pack_g, self.drag_id, float(rho_g), float(mu_g),
                  np.asarray(gravity, dtype=float), stress.parameters(), mode, slope, walls)
        ranges = self._over_ranges(parcels, lambda part, sums: _advance(*part, *fields, *sums))
        self._advanced = True
        self.impulses = np.sum([(stress, walls) for _, stress, walls, _ in ranges], axis=0)
        self.mass_left = sum(mass for *_, mass in ranges)
        return sum(left for left, *_ in ranges)

    def wall_supported_packs(self, packed: np.ndarray, gravity) -> np.ndarray:
        """Cells in, or next to (26-neighbours), a pack that rests on a wall: a 26-connected group of
        packed cells with a cell against a wall that gravity pushes it on (a box wall on the low
        side along gravity, or a cut cell whose wall normal has a component along g above
        `SEAT_SLOPE`), less the cells standing on an opening: a cell an outlet cuts and the packed
        cells above it along gravity's axis up to the first seat (what holds them up is leaving)."""
        seats = self._seat_cells(gravity)
        moved = np.ascontiguousarray(np.moveaxis(packed, seats.axis, 2)[:, :, seats.low_first])
        held = _held_packs(moved, seats.seat_moved, seats.opening_moved, self.has_outlet_cells)
        return np.ascontiguousarray(np.moveaxis(held[:, :, seats.low_first], 2, seats.axis))

    def _seat_cells(self, gravity) -> "_Seats":
        """The seats for gravity (cached): where a pack can rest (`wall_supported_packs`), and where
        case 1a acts along a sloped seat's unit wall normal instead of along g (``sloped``, None if
        no seat is sloped, and ``slope``): in the seats that hold no facet with 1 − n·ĝ ≤
        `FLAT_SEAT` (a hopper's cone; a box wall below the bed, a floor facet even where a side wall
        meets it, is a floor).  Only there: above them the pack rests on the pack below, and carrying
        the cone's normal up each column let the pack along the wall outrun the core (the hopper at
        1.40 × Beverloo, its top heaped in the middle, a cell at ε_s 0.99; docs/measurements.md)."""
        g = tuple(float(v) for v in gravity)
        if g in self._seats:
            return self._seats[g]
        size = np.linalg.norm(g)
        down = np.asarray(g) / size if size > 0 else np.zeros(3)
        axis = int(np.argmax(np.abs(g)))
        cells = self.cells
        # beyond the faceting of a vertical wall: the cut pieces of the rotated box's walls carry
        # g-components up to ~2e-15, the gmsh cylinder's triangles (1 cm) up to 0.02; as seats they
        # held every pack along the side walls (the rotated bed: 142 cells, 3.5 % of its weight; the
        # cylinder bed: 5.8 %), where the aligned box's walls hold none.  Real seats are far steeper:
        # the hopper's cone 0.47, the cylinder bed's cells where its floor meets its wall ≥ 0.1
        seat = (cells.wall_area > 0) & (cells.wall_normal @ down > SEAT_SLOPE) & ~self.outlet_cell
        floor = np.zeros(self.grid.n_cells, dtype=bool)
        floor[self._piece_cell[self.geom.normals[cells.facet_index] @ down >= 1.0 - FLAT_SEAT]] = True
        floor = floor.reshape(seat.shape)
        for d in range(3):
            side = 0 if g[d] < 0 else 1
            if g[d] != 0.0 and self.box_kind[d, side] == BOX_WALL:
                end = (slice(None),) * d + (0 if side == 0 else -1,)
                seat[end] = floor[end] = True
        sloped = seat & ~floor
        norm = np.linalg.norm(cells.wall_normal, axis=-1, keepdims=True)
        slope = np.where(sloped[..., None], cells.wall_normal / np.where(norm > 0, norm, 1.0), 0.0)
        low_first = slice(None, None, 1 if g[axis] < 0 else -1)
        seat_moved, opening_moved = (np.ascontiguousarray(np.moveaxis(a, axis, 2)[:, :, low_first])
                                     for a in (seat, self.outlet_cell))
        self._seats[g] = _Seats(axis, low_first, seat_moved, opening_moved, sloped if sloped.any() else None,
                                slope if sloped.any() else self._no_slope)
        return self._seats[g]


@dataclass(frozen=True)
class _Seats:
    """`ParticlePhase._seat_cells`: gravity's axis and the slice that puts its low side first, the
    seats and the outlet cells with that axis last, low side first (for `_held_packs`), and the
    cells where case 1a acts along a sloped seat's unit normal, with that normal per cell."""

    axis: int
    low_first: slice
    seat_moved: np.ndarray
    opening_moved: np.ndarray
    sloped: np.ndarray | None
    slope: np.ndarray


@njit(cache=True, error_model="numpy")
def _held_packs(packed, seat, opening, openings):
    """The packed cells 26-connected through packed cells to a packed ``seat`` cell, and their
    26-neighbours, none of them standing on an ``opening`` (`ParticlePhase.wall_supported_packs`;
    ``openings``: there is one).  Gravity along the last axis, pointing to its low end: each
    column runs up from k = 0."""
    nx, ny, nz = packed.shape
    over = np.zeros((nx, ny, nz), dtype=np.bool_)  # an opening, or packed down to one (no seat between)
    if openings:
        for i in range(nx):
            for j in range(ny):
                for k in range(nz):
                    over[i, j, k] = opening[i, j, k] or (packed[i, j, k] and not seat[i, j, k] and k > 0
                                                          and over[i, j, k - 1])
    held = np.zeros((nx, ny, nz), dtype=np.bool_)
    stack = np.empty((nx * ny * nz, 3), dtype=np.int64)  # each cell is pushed at most once
    top = 0
    for i in range(nx):
        for j in range(ny):
            for k in range(nz):
                if packed[i, j, k] and seat[i, j, k]:
                    held[i, j, k] = True
                    stack[top, 0], stack[top, 1], stack[top, 2] = i, j, k
                    top += 1
    out = np.zeros((nx, ny, nz), dtype=np.bool_)
    while top > 0:
        top -= 1
        i, j, k = stack[top, 0], stack[top, 1], stack[top, 2]
        for a in range(max(i - 1, 0), min(i + 2, nx)):
            for b in range(max(j - 1, 0), min(j + 2, ny)):
                for c in range(max(k - 1, 0), min(k + 2, nz)):
                    if not over[a, b, c]:
                        out[a, b, c] = True
                        if packed[a, b, c] and not held[a, b, c]:
                            held[a, b, c] = True
                            stack[top, 0], stack[top, 1], stack[top, 2] = a, b, c
                            top += 1
    return out


@njit(cache=True, error_model="numpy")
def _group_average(cell_sums, target, group_fluid, group_of, member_ptr, members):
    """ε_s = (group solids volume) / (group fluid volume) and v_s = group momentum / volume, per cell,
    from the deposited (volume, momentum) rows of ``cell_sums``.

    ``group_of``, ``member_ptr``, ``members``: the merged groups (`_merged_groups`); a cell not in
    one is its own group, and its sums are its group's (no scratch arrays over the cells)."""
    n = cell_sums.shape[0]
    n_groups = member_ptr.size - 1
    totals = np.zeros((n_groups, 4))  # Σ over the members in cell order, as a scatter to the target sums them
    for g in range(n_groups):
        for q in range(member_ptr[g], member_ptr[g + 1]):
            for r in range(4):
                totals[g, r] += cell_sums[members[q], r]
    eps_s = np.empty(n)
    v_s = np.empty((n, 3))
    for c in range(n):
        eps_s[c] = 0.0
        v_s[c, 0], v_s[c, 1], v_s[c, 2] = 0.0, 0.0, 0.0
        if target[c] < 0 or group_fluid[c] <= 0.0:
            continue
        g = group_of[c]
        if g < 0:
            gvol, m0, m1, m2 = 0.0 + cell_sums[c, 0], 0.0 + cell_sums[c, 1], 0.0 + cell_sums[c, 2], 0.0 + cell_sums[c, 3]
        else:
            gvol, m0, m1, m2 = totals[g, 0], totals[g, 1], totals[g, 2], totals[g, 3]
        eps_s[c] = gvol / group_fluid[c]
        if gvol > 0.0:
            v_s[c, 0], v_s[c, 1], v_s[c, 2] = m0 / gvol, m1 / gvol, m2 / gvol
    return eps_s, v_s


def _merged_groups(target):
    """The small-cell groups of more than one cell: per cell its group (−1: a cell alone, or no
    fluid), and the groups' members in cell order (CSR: member_ptr, members), for `_group_average`."""
    cell = np.arange(target.size)
    fluid = target >= 0
    size = np.bincount(target[fluid], minlength=target.size)
    in_group = fluid & (size[np.maximum(target, 0)] > 1)
    roots, group = np.unique(target[in_group], return_inverse=True)
    group_of = np.full(target.size, -1, dtype=np.int64)
    group_of[in_group] = group
    members = cell[in_group][np.argsort(group, kind="stable")]
    member_ptr = np.concatenate([[0], np.cumsum(np.bincount(group, minlength=len(roots)))]).astype(np.int64)
    return group_of, member_ptr, members.astype(np.int64)


@njit(cache=True, error_model="numpy", nogil=True)
def _pack_faces(out, u_d, p, tau, chi, aperture, d, h, periodic):
    """Fill ``out`` (faces, 4) with u_d, ∂p/∂x_d, ∂τ/∂x_d and ∂χ/∂x_d on the d-faces (the stress
    fields of `StressModel.cell_fields`; a node's row fills 32 bytes; the parcels read ∂p/∂x_d from
    cells, `_pack_cell_gradient`, which takes it from here).

    Gradients are (f_R − f_L)/h on open interior faces.  On the box faces the pressure gradient
    is the one of the next interior face (a parcel at a wall still feels the hydrostatic
    gradient), the stress gradients are zero (no packing gradient through walls); on a periodic
    axis all are the wrapped differences (f_0 − f_{n−1})/h.  Closed faces carry none
    (interpolation skips them).  The stress fields' quotients are taken also where they are flat
    (0/h = 0): skipping the division there mispredicted on noisy packs, 1.5× the time at 10⁴ parcels.
    """
    sx, sy, sz = aperture.shape
    n_d = p.shape[d]
    stride = p.shape[1] * p.shape[2] if d == 0 else (p.shape[2] if d == 1 else 1)  # of the cells along d
    p_flat = np.ascontiguousarray(p).reshape(-1)
    tau_flat = np.ascontiguousarray(tau).reshape(-1)
    chi_flat = np.ascontiguousarray(chi).reshape(-1)
    m = 0
    for i in range(sx):
        for j in range(sy):
            for k in range(sz):
                grad_p = 0.0
                grad_tau = 0.0
                grad_chi = 0.0
                if aperture[i, j, k] > 0.0:
                    q = i if d == 0 else (j if d == 1 else k)
                    c = (i * p.shape[1] + j) * p.shape[2] + k  # the cell above the face (index arithmetic only)
                    if periodic and (q == 0 or q == n_d):
                        right, left = c - q * stride, c + (n_d - 1 - q) * stride
                        grad_p = (p_flat[right] - p_flat[left]) / h
                        grad_tau = (tau_flat[right] - tau_flat[left]) / h
                        grad_chi = (chi_flat[right] - chi_flat[left]) / h
                    elif n_d > 1:
                        # the cells on either side; a box face borrows the gradient of its neighbour face
                        right = c + (min(max(q, 1), n_d - 1) - q) * stride
                        grad_p = (p_flat[right] - p_flat[right - stride]) / h
                        if 0 < q < n_d:
                            grad_tau = (tau_flat[right] - tau_flat[right - stride]) / h
                            grad_chi = (chi_flat[right] - chi_flat[right - stride]) / h
                out[m, 0] = u_d[i, j, k]
                out[m, 1] = grad_p
                out[m, 2] = grad_tau
                out[m, 3] = grad_chi
                m += 1


@njit(cache=True, error_model="numpy")
def _pack_cell_gradient(out, pack_x, pack_y, pack_z, ax, ay, az):
    """Fill columns 0–2 of ``out`` (cells, 4; the fourth, zero, pads the row) with the cell-centred ∇p
    the parcels read: per axis G_c = ½ (g_lo + g_hi), the mean of ∂p/∂x_d over the cell's open
    d-faces (column 1 of the face packs; one face where the other is closed).

    Why cells and not the face lattice: the gas's d-face momentum takes −ε_g,f g_f V_f with ε_g,f the
    κ-weighted mean of its two cells (`GasSolver._face_eps`) and V_f = ½ (κ_L + κ_R) V, so the solids'
    share of g_f is ½ (D_L + D_R), D the cells' deposited solids volume.  Parcels that read G_c with
    the cell weights they deposit with feel Σ_c D_c G_c = Σ_f ½ (D_L + D_R) g_f: that same force, face
    by face, on the interior faces.  Not in cells next to a non-periodic box face (it borrows the
    next face's gradient, `_pack_faces`, and carries no gas momentum: the parcels there feel D g_1
    where the gas holds ½ D g_1, as the monitored Δp carries p out to the box face with g_1) or a
    closed face, nor in merged small cells or cells whose overfill was spread to their neighbours
    (there ε_s is not the cell's own deposit).  Read on the face lattice the parcels felt Σ_f D_f g_f
    with the faces' own deposit D_f, which alternated face to face in a packed bed: 0.646 W against
    the gas's 0.501 W in the uniform bed at 10 s, a gap of 0.145 W against the 0.136 the stress
    budget booked to the floor over 10–10.4 s (with G_c the floor's share is −0.002 over 1.5–3 s,
    −0.006 at 10 s; README).  Exact for linear p where the faces are open."""
    nx, ny, nz = ax.shape[0] - 1, ax.shape[1], ax.shape[2]
    for i in range(nx):
        for j in range(ny):
            for k in range(nz):
                c = (i * ny + j) * nz + k
                fx, fy, fz = c, c + i * nz, c + i * ny + j  # the cell's low faces
                out[c, 0] = _open_mean(pack_x[fx, 1], pack_x[fx + ny * nz, 1], ax[i, j, k], ax[i + 1, j, k])
                out[c, 1] = _open_mean(pack_y[fy, 1], pack_y[fy + nz, 1], ay[i, j, k], ay[i, j + 1, k])
                out[c, 2] = _open_mean(pack_z[fz, 1], pack_z[fz + 1, 1], az[i, j, k], az[i, j, k + 1])


@njit(cache=True, inline="always", error_model="numpy")
def _open_mean(g_lo, g_hi, a_lo, a_hi):
    """Mean of a cell's two face gradients over its open faces (a closed face's gradient is 0)."""
    return (g_lo + g_hi) * (0.5 if a_lo > 0.0 and a_hi > 0.0 else 1.0)


@njit(cache=True, error_model="numpy")
def _pack_cells(out, eps_s, v_s):
    """Fill ``out`` (cells, 4) with ε_s and v_s (a cell's row fills 32 bytes)."""
    n = eps_s.size
    eps_flat = np.ascontiguousarray(eps_s).reshape(-1)
    v_flat = np.ascontiguousarray(v_s).reshape(n, 3)
    for c in range(n):
        out[c, 0] = eps_flat[c]
        for d in range(3):
            out[c, 1 + d] = v_flat[c, d]


def _drag_pool(group_of, face_volume, d, periodic):
    """The half faces of the cells in merged small-cell groups along axis d, for `_face_fields`.

    ``group_of``: each cell's merged group (`_merged_groups`; −1 for a cell alone); ``face_volume``: the
    d-faces' control volumes, 0 where a face is closed to the parcels (it gets none of the pool).  Each d-face is
    split between its two cells, half each (a box-end face wholly to its cell; on a periodic axis
    the two end faces are one face and stay half each).  Returns (flat face index, share s, group
    id, s V_f / Q_g) per half face, with Q_g the group's Σ s V_f, ``keep`` per face, the share
    of the face not pooled (no half faces and keep = 1 when no cell is merged), and the pooled faces
    once each with, per half face, its face's place among them.
    """
    shape = face_volume.shape[:d] + (face_volume.shape[d] - 1,) + face_volume.shape[d + 1:]
    pooled = np.flatnonzero(group_of >= 0)
    ijk = np.unravel_index(pooled, shape)
    faces, shares = [], []
    for side in (0, 1):
        f = list(ijk)
        f[d] = ijk[d] + side
        end = (f[d] == 0) | (f[d] == shape[d])
        faces.append(np.ravel_multi_index(tuple(f), face_volume.shape))
        shares.append(np.where(end & (not periodic), 1.0, 0.5))
    faces, shares = np.concatenate(faces), np.concatenate(shares)
    group_id = np.concatenate([group_of[pooled]] * 2)
    sv = shares * face_volume.ravel()[faces]
    q = np.bincount(group_id, weights=sv)
    keep = 1.0 - np.bincount(faces, weights=shares, minlength=face_volume.size)
    fraction = np.where(q[group_id] > 0, sv / np.where(q[group_id] > 0, q[group_id], 1.0), 0.0)
    pooled, slot = np.unique(faces, return_inverse=True)
    return (faces.astype(np.int64), shares.astype(float), group_id.astype(np.int64), fraction, keep,
            pooled.astype(np.int64), slot.astype(np.int64).reshape(-1))


@njit(cache=True, error_model="numpy", nogil=True)
def _face_fields(face_sums, inv_face_volume, faces, shares, group_id, fraction, keep, pooled, slot):
    """β = A'_0 / V_f and β v_s = A'_1 / V_f per face, from one axis's (faces, 2) sums
    A = (Σ w β̃ V_p, Σ w β̃ V_p v_d) with each merged group's half faces pooled (`_drag_pool`).

    The group's amount P_g = Σ s A_f over its half faces is handed back in proportion to their
    control volumes, A'_f = keep_f A_f + Σ_halves s V_f P_g / Q_g: β is uniform over a group, as
    ε_s is, and Σ_f A'_f = Σ_f A_f (the gas still gets all the drag the parcels feel)."""
    n = face_sums.shape[0]
    total = np.zeros((group_id.max() + 1 if faces.size else 0, 2))
    for q in range(faces.size):
        for c in range(2):
            total[group_id[q], c] += shares[q] * face_sums[faces[q], c]
    handed = np.zeros((pooled.size, 2))  # per pooled face, what its half faces get back
    for q in range(faces.size):
        for c in range(2):
            handed[slot[q], c] += fraction[q] * total[group_id[q], c]
    # the faces as if nothing were handed (+ 0.0: the pooled faces' sum, bit for bit), then the pooled
    # ones again (no zeroed arrays over all faces)
    beta = np.empty(n)
    beta_vs = np.empty(n)
    for f in range(n):
        beta[f] = (face_sums[f, 0] * keep[f] + 0.0) * inv_face_volume[f]
        beta_vs[f] = (face_sums[f, 1] * keep[f] + 0.0) * inv_face_volume[f]
    for u in range(pooled.size):
        f = pooled[u]
        beta[f] = (face_sums[f, 0] * keep[f] + handed[u, 0]) * inv_face_volume[f]
        beta_vs[f] = (face_sums[f, 1] * keep[f] + handed[u, 1]) * inv_face_volume[f]
    return beta, beta_vs


@njit(cache=True, error_model="numpy")
def _spread_overfull(eps_s, v_s, kappa, fluid_volume, ax, ay, az, face_areas, limit):
    """Move the solids volume above ``limit`` out of overfull cut cells, with its momentum, into
    their open neighbours (in proportion to the open face areas, up to the room the neighbours
    have: what a full neighbour cannot take goes to the others in a further round, so a neighbour
    left at the limit ± round-off does not decide how much stays); conservative in volume and
    momentum.  Cells are visited in C order, each passing on what it holds by then.  Works in
    place: returns (ε_s, v_s), the inputs themselves.

    Every fluid cell's ε_s and v_s go through volume and momentum, ε_s ← (ε_s V) / V, as the
    spreading takes them (the same values, bit for bit, as a pass over volume and momentum
    arrays); only the overfull cells and their neighbours are kept as volume and momentum
    meanwhile (no scratch arrays over the cells)."""
    nx, ny, nz = eps_s.shape
    n_over = 0
    for i in range(nx):
        for j in range(ny):
            for k in range(nz):
                if 0.0 < kappa[i, j, k] < 1.0 and eps_s[i, j, k] > limit:
                    n_over += 1
    if n_over == 0:
        return eps_s, v_s
    over = np.empty((n_over, 3), dtype=np.int64)
    v_over = np.empty((n_over, 3))  # the velocity each overfull cell's excess carries (its deposited v_s)
    touched = np.zeros((nx, ny, nz), dtype=np.bool_)  # held as volume (eps_s) and momentum (v_s)
    q = 0
    for i in range(nx):
        for j in range(ny):
            for k in range(nz):
                if 0.0 < kappa[i, j, k] < 1.0 and eps_s[i, j, k] > limit:
                    over[q, 0], over[q, 1], over[q, 2] = i, j, k
                    for d in range(3):
                        v_over[q, d] = v_s[i, j, k, d]
                    q += 1
    for o in range(n_over):
        i, j, k = over[o, 0], over[o, 1], over[o, 2]
        for a, b, c in ((i, j, k), (i - 1, j, k), (i + 1, j, k), (i, j - 1, k), (i, j + 1, k), (i, j, k - 1),
                        (i, j, k + 1)):
            if 0 <= a < nx and 0 <= b < ny and 0 <= c < nz and not touched[a, b, c]:
                touched[a, b, c] = True
                cell_vol = eps_s[a, b, c] * fluid_volume[a, b, c]
                eps_s[a, b, c] = cell_vol
                for d in range(3):
                    v_s[a, b, c, d] = cell_vol * v_s[a, b, c, d]
    vol, mom = eps_s, v_s  # at the touched cells
    nb = np.empty((6, 3), dtype=np.int64)
    slot = np.empty(6, dtype=np.int64)
    share = np.empty(6)
    for o in range(n_over):
        i, j, k = over[o, 0], over[o, 1], over[o, 2]
        excess = vol[i, j, k] - limit * fluid_volume[i, j, k]
        full = 0  # bit 2d + side: that neighbour was filled in an earlier round
        for _ in range(7):  # each round but the last fills another neighbour
            count = 0
            total = 0.0
            for d in range(3):
                for side in range(2):
                    a, b, c = i, j, k
                    if d == 0:
                        a += 2 * side - 1
                        open_area = ax[i + side, j, k]
                    elif d == 1:
                        b += 2 * side - 1
                        open_area = ay[i, j + side, k]
                    else:
                        c += 2 * side - 1
                        open_area = az[i, j, k + side]
                    if a < 0 or b < 0 or c < 0 or a >= nx or b >= ny or c >= nz or (full >> (2 * d + side)) & 1:
                        continue
                    area = open_area * face_areas[d]
                    if area > 0 and limit * fluid_volume[a, b, c] - vol[a, b, c] > 0:
                        nb[count, 0], nb[count, 1], nb[count, 2] = a, b, c
                        slot[count] = 2 * d + side
                        share[count] = area
                        total += area
                        count += 1
            filled = False
            left = excess
            for p in range(count):
                a, b, c = nb[p, 0], nb[p, 1], nb[p, 2]
                room = limit * fluid_volume[a, b, c] - vol[a, b, c]
                moved = excess * (share[p] / total)
                if moved >= room:
                    moved = room
                    filled = True
                    full |= 1 << slot[p]
                vol[a, b, c] += moved
                vol[i, j, k] -= moved
                left -= moved
                for d in range(3):
                    mom[a, b, c, d] += moved * v_over[o, d]
                    mom[i, j, k, d] -= moved * v_over[o, d]
            if not filled:
                break
            excess = left
    for i in range(nx):
        for j in range(ny):
            for k in range(nz):
                fv = fluid_volume[i, j, k]
                if touched[i, j, k]:
                    cell_vol = vol[i, j, k]
                else:
                    cell_vol = eps_s[i, j, k] * fv
                    for d in range(3):
                        v_s[i, j, k, d] = cell_vol * v_s[i, j, k, d]
                eps_s[i, j, k] = cell_vol / fv if fv > 0 else 0.0
                for d in range(3):
                    v_s[i, j, k, d] = v_s[i, j, k, d] / cell_vol if cell_vol > 0 else 0.0
    return eps_s, v_s


@njit(cache=True, error_model="numpy", nogil=True)
def _deposit(position, velocity, weight, diameter, drag, status, first, lo, inv_h, shape, nodes, interior, cell_sums,
             face_sums):
    """Add the active parcels from index ``first`` on to the sums with their interpolation weights
    (`_scatter_plain_all` where all eight nodes of every lattice count, `_scatter_listed` elsewhere)."""
    dims = (shape[0], shape[1], shape[2])  # a tuple: each array a call takes costs two reference counts
    idx = np.empty(32, dtype=np.int64)
    w = np.empty(32)
    m = np.empty(4, dtype=np.int64)
    for n in range(first, position.shape[0]):
        if status[n] != PARCEL_ACTIVE:
            continue
        s0, s1, s2, ci, cj, ck = grid_coordinates(position[n, 0], position[n, 1], position[n, 2], lo, inv_h, dims)
        vp = _parcel_volume(weight[n], diameter[n])
        v = (velocity[n, 0], velocity[n, 1], velocity[n, 2])
        # three branches, so that ``renormalize`` is a constant in each (a run-time flag costs the
        # interior parcels ~10 %)
        if interior[ci, cj, ck]:
            _scatter_plain_all(cell_sums, face_sums, s0, s1, s2, dims, vp, drag[n] * vp, v, False)
        elif counts_all_nodes(s0, s1, s2, ci, cj, ck, dims, nodes):
            _scatter_plain_all(cell_sums, face_sums, s0, s1, s2, dims, vp, drag[n] * vp, v, True)
        else:
            wall_stencil(s0, s1, s2, ci, cj, ck, dims, nodes, idx, w, m)
            _scatter_listed(cell_sums, face_sums, idx, w, m, vp, drag[n] * vp, v)


@njit(cache=True, inline="always", error_model="numpy")
def _parcel_volume(weight, diameter):
    """V_p = weight · π d³ / 6."""
    return weight * np.pi * diameter ** 3 / 6.0


# The scatter helpers take the parcel's values as scalars and tuples: the kernels cannot tell the
# sums from the parcel arrays, and would reload those after every store to the sums.
@njit(cache=True, inline="always", error_model="numpy")
def _scatter_plain_all(cell_sums, face_sums, s0, s1, s2, shape, vp, coef, v, renormalize):
    """A parcel at s whose nodes all count (an interior cell, or ``renormalize``: `counts_all_nodes`),
    with volume vp, coef = β̃ V_p and velocity v (a 3-tuple), to the plain trilinear nodes: cell_sums
    (cells, 4) get w V_p and w V_p v; per axis d, face_sums[d] (d-faces, 2) get w β̃ V_p and w β̃ V_p v_d."""
    _scatter_plain(cell_sums, s0, s1, s2, -1, shape, vp, v, renormalize)
    _scatter_plain(face_sums[0], s0, s1, s2, 0, shape, coef, (v[0],), renormalize)
    _scatter_plain(face_sums[1], s0, s1, s2, 1, shape, coef, (v[1],), renormalize)
    _scatter_plain(face_sums[2], s0, s1, s2, 2, shape, coef, (v[2],), renormalize)


@njit(cache=True, inline="always", error_model="numpy")
def _scatter_listed(cell_sums, face_sums, idx, w, m, vp, coef, v):
    """`_scatter_plain_all` to the nodes a `wall_stencil` listed in idx, w, m."""
    _scatter_rows(cell_sums, idx, w, 0, m[0], vp, v)
    _scatter_rows(face_sums[0], idx, w, 8, m[1], coef, (v[0],))
    _scatter_rows(face_sums[1], idx, w, 16, m[2], coef, (v[1],))
    _scatter_rows(face_sums[2], idx, w, 24, m[3], coef, (v[2],))


@njit(cache=True, inline="always", error_model="numpy")
def _add_row(sums, row, t, v):
    """sums[row] += t · (1, v…): v the parcel velocity (cell rows) or its component along d (d-face rows)."""
    r = np.uint64(row)  # an unsigned index skips numba's negative-index wraparound (rows are never negative)
    sums[r, 0] += t
    for c in range(len(v)):
        sums[r, 1 + c] += t * v[c]


@njit(cache=True, inline="always", error_model="numpy")
def _scatter_plain(sums, s0, s1, s2, lattice, shape, amount, v, renormalize):
    """`_add_row` of w · amount at the eight plain trilinear nodes of a lattice around the point s
    (clamped and renormalized as in `gather_plain`)."""
    i0, j0, k0, fx, fy, fz, sy, sz = plain_corner(s0, s1, s2, lattice, shape, renormalize)
    inv_total = 1.0 / trilinear_total(fx, fy, fz) if renormalize else 1.0
    for q in range(8):
        row, wq = trilinear_node(q, i0, j0, k0, fx, fy, fz, sy, sz)
        _add_row(sums, row, plain_weight(wq, inv_total, renormalize) * amount, v)


@njit(cache=True, inline="always", error_model="numpy")
def _scatter_rows(sums, idx, w, base, m, amount, v):
    """`_add_row` of w_q · amount at the m listed nodes from slot ``base``."""
    for q in range(base, base + m):
        _add_row(sums, idx[q], w[q] * amount, v)


@njit(cache=True, error_model="numpy", nogil=True)
def _advance(position, velocity, weight, diameter, density, drag, status, dt, lo, inv_h, shape, kappa, nodes,
             interior, clearance, pack_x, pack_y, pack_z, pack_c, pack_g, drag_id, rho_g, mu_g, gravity, stress_params,
             mode, slope, walls, cell_sums, face_sums):
    """Drag and body force (implicit), A_coll, the move and the walls, for every active parcel, each
    parcel that stays then added to the sums at its new position, as `_deposit` adds it; returns
    the number of parcels that left, A_coll's impulse Σ m_p (V − Ṽ) and the walls' impulse on the
    parcels that stayed (3-tuples), and the mass of those that left.

    pack_d (faces of axis d, 4): u_d, ∂p/∂x_d (not read), ∂τ/∂x_d and ∂χ/∂x_d (`_pack_faces`);
    pack_c (cells, 4): ε_s and v_s; pack_g (cells, 4): ∇p (`_pack_cell_gradient`) — packed so each
    node's values share a cache line.
    mode (cells): 1 where Garg's case 1a may act (`ParticlePhase.wall_supported_packs`), 0 where
    it may not, ``OVERPACKED`` at ε_s ≥ eps_max (the rebound along every direction, which
    includes case 1a's), ``STRESS_FREE`` in cells cut by an outlet (no A_coll: the parcels leave),
    ``SLOPED`` where case 1a acts along the unit normal ``slope`` (cells, 3) of a sloped seat
    (`sloped_case_1a`) instead of along g.
    clearance (cells): the `wall_clearance` levels (`meets_no_wall` skips the wall tests).
    walls: (triangles, normals, outlet_facet, facet_ptr, facet_index, hi, h, box_kind, e_n, e_t) of `wall_step`.
    """
    triangles, normals, outlet_facet, facet_ptr, facet_index, hi, h, box_kind, e_n, e_t = walls
    h3, lo3, hi3 = (h[0], h[1], h[2]), (lo[0], lo[1], lo[2]), (hi[0], hi[1], hi[2])
    kinds = ((box_kind[0, 0], box_kind[0, 1]), (box_kind[1, 0], box_kind[1, 1]), (box_kind[2, 0], box_kind[2, 1]))
    dims = (shape[0], shape[1], shape[2])  # tuples: each array a call takes costs two reference counts
    periodic = (box_kind[0, 0] == BOX_PERIODIC, box_kind[1, 0] == BOX_PERIODIC, box_kind[2, 0] == BOX_PERIODIC)
    idx = np.empty(32, dtype=np.int64)
    w = np.empty(32)
    m = np.empty(4, dtype=np.int64)
    n_left = 0
    a0 = a1 = a2 = w0 = w1 = w2 = 0.0  # the impulses of A_coll and of the walls
    mass_left = 0.0
    for n in range(position.shape[0]):
        if status[n] != PARCEL_ACTIVE:
            continue
        start = (position[n, 0], position[n, 1], position[n, 2])
        s0, s1, s2, ci, cj, ck = grid_coordinates(start[0], start[1], start[2], lo, inv_h, dims)
        if interior[ci, cj, ck]:  # three branches as in `_deposit`
            gathered = _gather_plain_all(pack_c, pack_g, pack_x, pack_y, pack_z, s0, s1, s2, dims, False)
        elif counts_all_nodes(s0, s1, s2, ci, cj, ck, dims, nodes):
            gathered = _gather_plain_all(pack_c, pack_g, pack_x, pack_y, pack_z, s0, s1, s2, dims, True)
        else:
            wall_stencil(s0, s1, s2, ci, cj, ck, dims, nodes, idx, w, m)
            gathered = (gather_rows(pack_c, idx, w, 0, m[0]), gather_rows(pack_g, idx, w, 0, m[0]),
                        gather_rows(pack_x, idx, w, 8, m[1]), gather_rows(pack_y, idx, w, 16, m[2]),
                        gather_rows(pack_z, idx, w, 24, m[3]))
        (es, vs0, vs1, vs2), (dpx, dpy, dpz, _), (ux, _, tx, cx), (uy, _, ty, cy), (uz, _, tz, cz) = gathered
        slip = np.sqrt((ux - velocity[n, 0]) ** 2 + (uy - velocity[n, 1]) ** 2 + (uz - velocity[n, 2]) ** 2)
        beta = drag_per_volume(drag_id, 1.0 - es, slip, diameter[n], rho_g, mu_g)
        drag[n] = beta
        rho_p = density[n]
        rate = dt * beta / rho_p  # Δt / τ_p
        tau_p = rho_p / beta if beta > 0 else 1e300
        scale = stress_scale(stress_params, es, rho_p, dt, tau_p)
        here = mode[ci, cj, ck]
        t0, v0 = _new_velocity(velocity[n, 0], ux, dpx, (tx, cx), vs0, gravity[0], dt, rho_p, rate, stress_params,
                               scale, here)
        t1, v1 = _new_velocity(velocity[n, 1], uy, dpy, (ty, cy), vs1, gravity[1], dt, rho_p, rate, stress_params,
                               scale, here)
        t2, v2 = _new_velocity(velocity[n, 2], uz, dpz, (tz, cz), vs2, gravity[2], dt, rho_p, rate, stress_params,
                               scale, here)
        if here == SLOPED:
            v0, v1, v2 = sloped_case_1a(stress_params, v0, v1, v2, cx, cy, cz, slope[ci, cj, ck, 0],
                                        slope[ci, cj, ck, 1], slope[ci, cj, ck, 2])
        vp = _parcel_volume(weight[n], diameter[n])
        mass = rho_p * vp
        a0 += mass * (v0 - t0)
        a1 += mass * (v1 - t1)
        a2 += mass * (v2 - t2)
        velocity[n, 0], velocity[n, 1], velocity[n, 2] = v0, v1, v2
        end = (start[0] + dt * v0, start[1] + dt * v1, start[2] + dt * v2)
        position[n, 0], position[n, 1], position[n, 2] = end
        _, _, _, ei, ej, ek = grid_coordinates(end[0], end[1], end[2], lo, inv_h, dims)  # the cell it ends in
        if not meets_no_wall(clearance[ci, cj, ck], ei == ci and ej == cj and ek == ck, start, end, h3, lo3, hi3):
            if wall_step(n, start, position, velocity, status, triangles, normals, outlet_facet, facet_ptr,
                         facet_index, kappa, lo3, hi3, h3, kinds, e_n, e_t):
                n_left += 1
                mass_left += mass
                continue
            w0 += mass * (velocity[n, 0] - v0)
            w1 += mass * (velocity[n, 1] - v1)
            w2 += mass * (velocity[n, 2] - v2)
        else:
            for d in range(3):
                if periodic[d]:
                    position[n, d] = periodic_image(position[n, d], lo[d], hi[d])
        # the deposition of the new position (as `_deposit` does it)
        # (written out, not a shared helper with `_deposit`: with the branch inside a helper numba
        # reloads the parcel arrays after every store to the sums — 30 % slower at 10⁶ parcels; and
        # the coordinates taken again here: carried from the wall test past the walls' branches they
        # cost the interior parcels 6 %)
        s0, s1, s2, ci, cj, ck = grid_coordinates(position[n, 0], position[n, 1], position[n, 2], lo, inv_h, dims)
        v = (velocity[n, 0], velocity[n, 1], velocity[n, 2])
        if interior[ci, cj, ck]:  # three branches as in `_deposit`
            _scatter_plain_all(cell_sums, face_sums, s0, s1, s2, dims, vp, beta * vp, v, False)
        elif counts_all_nodes(s0, s1, s2, ci, cj, ck, dims, nodes):
            _scatter_plain_all(cell_sums, face_sums, s0, s1, s2, dims, vp, beta * vp, v, True)
        else:
            wall_stencil(s0, s1, s2, ci, cj, ck, dims, nodes, idx, w, m)
            _scatter_listed(cell_sums, face_sums, idx, w, m, vp, beta * vp, v)
    return n_left, (a0, a1, a2), (w0, w1, w2), mass_left


@njit(cache=True, inline="always", error_model="numpy")
def _gather_plain_all(pack_c, pack_g, pack_x, pack_y, pack_z, s0, s1, s2, shape, renormalize):
    """`gather_plain` of the two cell packs and the three face packs (see `_advance`) at the point s."""
    return (gather_plain(pack_c, s0, s1, s2, -1, shape, renormalize),
            gather_plain(pack_g, s0, s1, s2, -1, shape, renormalize),
            gather_plain(pack_x, s0, s1, s2, 0, shape, renormalize),
            gather_plain(pack_y, s0, s1, s2, 1, shape, renormalize),
            gather_plain(pack_z, s0, s1, s2, 2, shape, renormalize))


@njit(cache=True, inline="always", error_model="numpy")
def _new_velocity(v, u, dp, grads, vs, g, dt, rho_p, rate, stress_params, scale, mode):
    """One component of (Ṽ, V^{n+1}): Ṽ = (V^n + Δt (g − ∂p/∂x / ρ_p) + (Δt/τ_p) u_g) / (1 + Δt/τ_p)
    (drag implicit, ``rate`` = Δt/τ_p), then A_coll (`corrected_component`, grads = (∂τ, ∂χ) along
    the component) unless ``mode`` is ``STRESS_FREE`` (see `_advance`)."""
    v_tilde = (v + dt * (g - dp / rho_p) + rate * u) / (1.0 + rate)
    if mode == STRESS_FREE:
        return v_tilde, v_tilde
    return v_tilde, corrected_component(stress_params, v_tilde, vs, grads[0], grads[1], g, scale, mode == 1,
                                        mode == OVERPACKED)
