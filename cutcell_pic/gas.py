"""Gas phase: volume-averaged incompressible Navier–Stokes with implicit drag on the cut-cell grid.

    ∂ε_g/∂t + ∇·(ε_g u) = 0
    ρ_g ε_g (∂u/∂t + u·∇u) = −ε_g ∇p + ∇·(ε_g μ ∇u) + ε_g ρ_g g + β (v_s − u)

(constant gas density, as in Snider 2001 and MFiX-Exa; u is the interstitial velocity).
Staggered (MAC) finite volumes: velocity components on the faces, pressure in the cells.
Continuity uses the exact open face areas A·|f| and fluid volumes κV of `CutCells`; the
viscous term sees the embedded wall at its exact distance along each grid line
(Shortley–Weller), from ray casting the surface (`raycast`); where the line crosses a surface
patch instead, the link is a wall moving at the inflow velocity −U n / ε_g (`SurfaceInflow`)
or zero-gradient (`SurfaceOutlet`), as on the box faces.  One step is a predictor with
drag and the viscous diagonal implicit, then a projection whose face coefficient ε_f/a_f
carries the predictor's denominator, so packed beds (β Δt/ρ_g ≫ 1) stay stable at the
convective time step and the corrected field satisfies discrete continuity to round-off.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field, replace

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.sparse.csgraph import reverse_cuthill_mckee
from threadpoolctl import ThreadpoolController

from . import _gas_kernels as K
from .boundary import (INFLOW, OUTFLOW, WALL_NOSLIP, WALL_SLIP, BoundaryError, Inflow, PressureOutlet,
                       SurfaceInflow, SurfaceOutlet, Wall, box_face_patches, face_axis_side, resolve_facets)
from .cutcell import CutCells
from .errors import CutCellPicError
from .geometry import Geometry
from .raycast import indicator_on_lines, line_crossings, wall_fraction_on_lines


class SolverError(CutCellPicError, RuntimeError):
    """A run that cannot go on: non-finite fields, or a time step above the stability limit."""


@dataclass
class GasState:
    """The gas fields at one time: face velocities (interstitial), cell pressure, ε_g."""

    u: list
    p: np.ndarray
    eps_g: np.ndarray
    time: float = 0.0
    n_steps: int = 0
    outlet_velocity: np.ndarray = field(default_factory=lambda: np.zeros(0))


@dataclass(frozen=True)
class GasProperties:
    """Gas density [kg/m^3] and dynamic viscosity [Pa s]; air at 20 °C by default."""

    density: float = 1.205
    viscosity: float = 1.81e-5


def face_shape(shape, d):
    s = list(shape)
    s[d] += 1
    return tuple(s)


@functools.cache
def _blas_controller():
    """The BLAS/LAPACK libraries loaded (numpy's and scipy's OpenBLAS), found once."""
    return ThreadpoolController()


def _serial_blas(method):
    """Run ``method`` with BLAS and LAPACK on one thread.  The solves of a step are milliseconds
    each, too small to share out, and OpenBLAS's threads spin while they wait: the uniform bed's
    0.2 s took 8.0 s wall and 15.5 s CPU with its default two threads against 7.2 / 7.3 s with
    one, and 26 s against 7.2 s when two runs shared the two cores (as the test suite does)."""

    @functools.wraps(method)
    def serial(*args, **kwargs):
        with _blas_controller().limit(limits=1, user_api="blas"):
            return method(*args, **kwargs)

    return serial


def _matrix_key(matrix):
    """A CSC matrix's pattern and values as bytes: equal keys, the same matrix."""
    return matrix.indptr.tobytes(), matrix.indices.tobytes(), matrix.data.tobytes()


class GasSolver:
    """The carrier phase on a cut-cell grid with its boundary conditions.

    Parameters
    ----------
    cells : CutCells of the geometry
    geom : the Geometry the cells were cut from (for wall distances and surface patches)
    properties : GasProperties
    gravity : (3,) [m/s^2]
    boundaries : box-face patches (Wall, Inflow, PressureOutlet) and surface patches
        (SurfaceInflow, SurfaceOutlet); unnamed box faces are no-slip walls
    periodic : axes ("x", "y", "z") that wrap around (the geometry must be periodic too)
    embedded_wall : "no-slip" or "free-slip" for the gas on the geometry's surface; behind
        free-slip walls the faces between small cells move with the face between their merge
        targets (`_small_cell_face_ties`)
    pressure_solver : "banded" (Cholesky of the band left by a reverse Cuthill–McKee order of the
        unknowns, LAPACK pbtrf: ~N b² flops for half-bandwidth b, every step, no iteration),
        "direct" (sparse LU, then CG preconditioned by the last LU while it works), "amg" (CG
        preconditioned by a smoothed-aggregation multigrid V-cycle, pyamg: O(N) per solve, where
        LU fill grows as N^{4/3} and its factorization as N^2), or "auto": banded where N b² is at
        most `BANDED_WORK`, else direct below `AMG_THRESHOLD` pressure unknowns, amg above
    merge_small_cells : solve one pressure per merged small-cell group (see `merge_small_cells`).
        Off by default: the MAC projection divides by no cell volume, so small cells need no
        merging here, and a shared group pressure makes drag-dominated (packed-bed) flow first-order
        wrong at walls (tests/test_gas_packed_bed.py); the parcels' deposition uses the merge.
    """

    # pressure unknowns: at 24^3 cells AMG is 5x faster per MPPIC step than the stale-LU CG, on the
    # 20 x 100 x 4 uniform bed (8000) 16 ms slower (a slab's LU fill stays small); bench_gas.py --part throughput
    AMG_THRESHOLD = 10_000
    # banded Cholesky up to N b² = 2e8 (~25 ms a factorization): on the uniform bed (N 8000, b 81)
    # 6.4 ms against sparse LU's 39 ms, on the Kuipers jet (1860, 32) 0.7 against 3.0; the hopper
    # (11,416, 358: 1.5e9) stays with amg
    BANDED_WORK = 2e8

    def __init__(self, cells: CutCells, geom: Geometry, properties: GasProperties = GasProperties(),
                 gravity=(0.0, 0.0, 0.0), boundaries=(), periodic=(), embedded_wall: str = "no-slip",
                 merge_small_cells: bool = False, pressure_solver: str = "auto"):
        if embedded_wall not in ("no-slip", "free-slip"):
            raise BoundaryError(f"embedded_wall must be 'no-slip' or 'free-slip', not {embedded_wall!r}")
        if pressure_solver not in ("auto", "banded", "direct", "amg"):
            raise SolverError(f"pressure_solver must be 'auto', 'banded', 'direct' or 'amg', not {pressure_solver!r}")
        self.cells = cells
        self.geom = geom
        self.grid = grid = cells.grid
        self.rho = float(properties.density)
        self.mu = float(properties.viscosity)
        self.gravity = np.asarray(gravity, dtype=float)
        self.slip_walls = embedded_wall == "free-slip"
        self.periodic = np.array(["xyz"[d] in periodic for d in range(3)])
        boundaries = [self._velocity_patch(b) for b in boundaries]
        box_patches = [b for b in boundaries if isinstance(b, (Wall, Inflow, PressureOutlet))]
        surface_patches = [b for b in boundaries if isinstance(b, (SurfaceInflow, SurfaceOutlet))]
        for d in range(3):
            if self.periodic[d] and any(b.face[0] == "xyz"[d] for b in box_patches):
                raise BoundaryError(f"axis {'xyz'[d]} is periodic: its box faces take no boundary patch")
        self.box_kind, self.box_value = box_face_patches(grid, box_patches)
        self.spacing = np.asarray(grid.spacing)
        self.face_areas = np.asarray(grid.face_areas)
        self._surface_patches = [(p, resolve_facets(geom, p.facets)) for p in surface_patches]
        self._setup_faces()
        self._setup_stencils()
        self._setup_pressure_unknowns(merge_small_cells)
        self.face_ties = [_small_cell_face_ties(cells, self.active[d], d) if self.slip_walls else None
                          for d in range(3)]
        self._setup_surface(surface_patches)
        self._check_mass_balance_possible()
        self._band_order, self._band_position, self.band_width = self._setup_band()
        self.pressure_solver = pressure_solver
        if pressure_solver == "auto":
            if self.n_unknowns * self.band_width ** 2 <= self.BANDED_WORK:
                self.pressure_solver = "banded"
            else:
                self.pressure_solver = "amg" if self.n_unknowns >= self.AMG_THRESHOLD else "direct"
        self._factors = {}
        self._hierarchies = {}
        self._bands = {}

    # ----------------------------------------------------------------------------- setup
    def _velocity_patch(self, patch):
        """An inflow given by its gas mass flow ṁ [kg/s] as the uniform superficial velocity
        ṁ / (ρ_g A) over its open area A (box face: open face areas × the region's cover; surface:
        the selected facets' area inside the grid); other patches pass unchanged."""
        if not isinstance(patch, (Inflow, SurfaceInflow)) or patch.mass_flow is None:
            return patch
        if isinstance(patch, Inflow):
            axis, side = face_axis_side(patch.face)
            cover = box_face_patches(self.grid, [replace(patch, velocity=1.0, mass_flow=None)])[1][(axis, side)]
            aperture = np.take(self.cells.area_fraction[axis], 0 if side == 0 else -1, axis=axis)
            area = float(np.sum(cover * aperture)) * float(self.grid.face_areas[axis])
        else:
            mask = resolve_facets(self.geom, patch.facets)
            area = float(self.cells.facet_area[mask[self.cells.facet_index]].sum())
        if area <= 0.0:
            raise BoundaryError(f"{type(patch).__name__} with mass_flow {patch.mass_flow} kg/s selects no open face")
        return replace(patch, velocity=patch.mass_flow / (self.rho * area), mass_flow=None)

    def _setup_faces(self):
        grid, cells = self.grid, self.cells
        shape = grid.shape
        self.aperture = [cells.area_fraction[d].copy() for d in range(3)]
        for d in range(3):
            if self.periodic[d]:
                lo = np.take(self.aperture[d], 0, axis=d)
                hi = np.take(self.aperture[d], -1, axis=d)
                if np.max(np.abs(lo - hi)) > 1e-9:
                    raise BoundaryError(f"axis {'xyz'[d]} is periodic but the geometry is not: open areas on the "
                                        f"two box faces differ by up to {np.max(np.abs(lo - hi)):.3g}")
        fluid = cells.volume_fraction > 0
        self.active, self.inside, self.theta_up, self.theta_dn = [], [], [], []
        self.crossed_up, self.crossed_dn, self.node_surface = [], [], []
        for d in range(3):
            coords = [grid.cell_centers(a) for a in range(3)]
            coords[d] = grid.node_coordinates(d)
            inside, up, dn = _node_geometry(self.geom, coords, self.periodic, grid)
            self.inside.append(inside)
            self.theta_up.append(tuple(up))
            self.theta_dn.append(tuple(dn))
            crossed_up, crossed_dn, node_surface = self._crossed_surfaces(coords, up, dn, d)
            self.crossed_up.append(crossed_up)
            self.crossed_dn.append(crossed_dn)
            self.node_surface.append(node_surface)
            a = self.aperture[d]
            lower = np.concatenate([np.take(fluid, [0], axis=d), fluid], axis=d)
            upper = np.concatenate([fluid, np.take(fluid, [-1], axis=d)], axis=d)
            act = (a > 0) & lower & upper
            idx = [slice(None)] * 3
            if self.periodic[d]:
                idx[d] = -1
                act[tuple(idx)] = False  # the last face is the first one again
            else:
                idx[d] = 0
                act[tuple(idx)] = False
                idx[d] = -1
                act[tuple(idx)] = False
            self.active.append(act)
        # outflow faces on the box
        self.outflow = []
        for d in range(3):
            mask = np.zeros(face_shape(shape, d), dtype=bool)
            if not self.periodic[d]:
                for side in range(2):
                    idx = [slice(None)] * 3
                    idx[d] = 0 if side == 0 else -1
                    mask[tuple(idx)] = (self.box_kind[(d, side)] == OUTFLOW) & (np.take(self.aperture[d], idx[d], axis=d) > 0)
            self.outflow.append(mask)
        for (d, side), kind in self.box_kind.items():
            if self.periodic[d]:
                continue
            a = np.take(self.aperture[d], 0 if side == 0 else -1, axis=d)
            for k, name in ((INFLOW, "Inflow"), (OUTFLOW, "PressureOutlet")):
                if (kind == k).any() and not (a[kind == k] > 0).any():
                    raise BoundaryError(f"the {name} patch on {'xyz'[d]}{'-+'[side]} selects no open face: "
                                        f"the geometry closes the whole patch")

    def _crossed_surfaces(self, coords, up, dn, d):
        """Which surface (K.SURFACE_*) the nearest crossing up / down each grid line belongs to.

        Returns (crossed_up, crossed_dn, node_surface): tuples over the direction e of int8
        arrays at the d-nodes ``coords``, and for each node the surface nearest along its own
        d-line (what covers a face centre that lies in the solid).  Patch facets are ray cast
        on their own; the crossing that the whole surface reports nearest is a patch facet's
        where the patch alone reports a crossing at the same place.
        """
        shape = tuple(len(c) for c in coords)
        crossed_up = [np.zeros(shape, dtype=np.int8) for _ in range(3)]
        crossed_dn = [np.zeros(shape, dtype=np.int8) for _ in range(3)]
        for code, cls in ((K.SURFACE_INFLOW, SurfaceInflow), (K.SURFACE_OUTLET, SurfaceOutlet)):
            mask = np.zeros(self.geom.n_facets, dtype=bool)
            for patch, facets in self._surface_patches:
                if isinstance(patch, cls):
                    mask |= facets
            if not mask.any():
                continue
            p_up, p_dn = _line_fractions(np.ascontiguousarray(self.geom.triangles[mask]),
                                         np.ascontiguousarray(self.geom.normals[mask]), coords, self.periodic, self.grid)
            for e in range(3):
                crossed_up[e][(up[e] < 1.0) & (p_up[e] == up[e])] = code
                crossed_dn[e][(dn[e] < 1.0) & (p_dn[e] == dn[e])] = code
        node_surface = np.where(up[d] <= dn[d], crossed_up[d], crossed_dn[d]).astype(np.int8)
        return tuple(crossed_up), tuple(crossed_dn), node_surface

    def _setup_stencils(self):
        """Neighbour tables of the velocity nodes, built once: the geometry does not move."""
        periodic = self.periodic.astype(np.bool_)
        box_lo = tuple(self.box_kind[(e, 0)] for e in range(3))
        box_hi = tuple(self.box_kind[(e, 1)] for e in range(3))
        self.stencil, self.compact = [], []
        for d in range(3):
            nodes, nb, kind, dist, trans, cell_lo, cell_hi = K.build_stencil(
                d, self.active[d], self.inside[d], self.aperture[d], self.theta_up[d], self.theta_dn[d],
                self.crossed_up[d], self.crossed_dn[d], self.node_surface[d], self.grid.shape, periodic, box_lo,
                box_hi, self.slip_walls)
            wall_u = self._inflow_link_velocity(d, nodes, kind, dist)
            compact = np.full(self.active[d].size, -1, dtype=np.int64)
            compact[nodes] = np.arange(len(nodes))
            self.stencil.append((nodes, nb, kind, dist, wall_u, trans, cell_lo, cell_hi))
            self.compact.append(compact)

    def _inflow_link_velocity(self, d, nodes, kind, dist):
        """(n_nodes, 6): the d-component of the superficial inflow velocity −U n on the inflow
        links (the facets' area-weighted U n in the cell where the link meets them), 0 elsewhere."""
        wall_u = np.zeros(kind.shape)
        links = np.argwhere(kind == K.LINK_INFLOW)
        if not len(links):
            return wall_u
        grid, cells = self.grid, self.cells
        n = grid.n_cells
        piece_cell = np.repeat(np.arange(n), np.diff(cells.facet_ptr))
        flux = np.zeros((n, 3))  # Σ_pieces area · (−U n)
        area = np.zeros(n)
        for patch, facets in self._surface_patches:
            if isinstance(patch, SurfaceInflow):
                pieces = facets[cells.facet_index]
                a = cells.facet_area[pieces]
                np.add.at(flux, piece_cell[pieces], -(a * float(patch.velocity))[:, None]
                          * self.geom.normals[cells.facet_index[pieces]])
                np.add.at(area, piece_cell[pieces], a)
        # where a link meets the patch: node + its distance along the link's axis
        fshape = self.active[d].shape
        ijk = np.stack(np.unravel_index(nodes[links[:, 0]], fshape), axis=1).astype(float)
        point = np.asarray(grid.lo) + (ijk + 0.5) * self.spacing
        point[:, d] -= 0.5 * self.spacing[d]
        axis, side = links[:, 1] // 2, links[:, 1] % 2
        rows = np.arange(len(links))
        point[rows, axis] += (2 * side - 1) * dist[links[:, 0], links[:, 1]] * self.spacing[axis]
        cell = grid.cells_of(point)
        # that cell's inflow pieces; where it has none (a crossing on a cell boundary), the 3x3x3 cells around
        f3, a3 = flux.reshape(grid.shape + (3,)), area.reshape(grid.shape)
        got_f, got_a = f3[cell[:, 0], cell[:, 1], cell[:, 2]], a3[cell[:, 0], cell[:, 1], cell[:, 2]]
        missing = np.flatnonzero(got_a <= 0)
        for offset in np.ndindex(3, 3, 3):
            if not len(missing) or offset == (1, 1, 1):
                continue
            c = cell[missing] + np.array(offset) - 1
            ok = np.all((c >= 0) & (c < np.asarray(grid.shape)), axis=1)
            got_f[missing[ok]] += f3[c[ok, 0], c[ok, 1], c[ok, 2]]
            got_a[missing[ok]] += a3[c[ok, 0], c[ok, 1], c[ok, 2]]
        mean = flux.sum(axis=0) / max(area.sum(), 1e-300)  # the last resort: the patches' mean
        velocity = np.where(got_a[:, None] > 0, got_f / np.where(got_a > 0, got_a, 1.0)[:, None], mean)
        wall_u[links[:, 0], links[:, 1]] = velocity[:, d]
        return wall_u

    def _setup_pressure_unknowns(self, merge):
        cells = self.cells
        fluid = (cells.volume_fraction > 0) & ~cells.isolated
        target = cells.merge_target if merge else np.where(fluid, np.arange(self.grid.n_cells).reshape(self.grid.shape), -1)
        target = np.where(fluid, target, -1)
        masters = np.unique(target[target >= 0])
        index = np.full(self.grid.n_cells, -1, dtype=np.int64)
        index[masters] = np.arange(len(masters))
        self.unknown = np.where(target >= 0, index[np.maximum(target, 0)], -1).astype(np.int64)
        self.n_unknowns = len(masters)
        if self.n_unknowns == 0:
            raise BoundaryError(f"no fluid cell of the {self.grid.shape} grid has an open face to another: "
                                "there is nothing for the gas to flow through")

    def _setup_band(self):
        """A reverse Cuthill–McKee order of the pressure unknowns (new → old), its inverse (old →
        new) and its half-bandwidth, from every pair of face neighbours (periodic wraps included):
        a superset of the pattern of any pressure matrix, so every one fits the band."""
        n = self.n_unknowns
        if n == 0:  # no fluid to solve for
            return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), 0
        unknown = self.unknown.reshape(self.grid.shape)
        pairs = []
        for d in range(3):
            lo, hi = np.delete(unknown, -1, axis=d), np.delete(unknown, 0, axis=d)
            if self.periodic[d]:
                lo = np.concatenate([lo, np.take(unknown, [-1], axis=d)], axis=d)
                hi = np.concatenate([hi, np.take(unknown, [0], axis=d)], axis=d)
            keep = (lo >= 0) & (hi >= 0) & (lo != hi)
            pairs.append(np.stack([lo[keep], hi[keep]]))
        pairs = np.concatenate(pairs + [np.stack([np.arange(n), np.arange(n)])], axis=1)
        pattern = sp.csr_matrix((np.ones(pairs.shape[1]), (pairs[0], pairs[1])), shape=(n, n))
        order = reverse_cuthill_mckee(pattern + pattern.T, symmetric_mode=True).astype(np.int64)
        position = np.empty(n, dtype=np.int64)
        position[order] = np.arange(n)
        width = int(np.max(np.abs(position[pairs[0]] - position[pairs[1]])))
        return order, position, width

    def _setup_surface(self, patches):
        """Cells touched by inflow / outlet facets: area, and for outlets the distance to the wall piece."""
        cells, geom = self.cells, self.geom
        n = self.grid.n_cells
        piece_cell = np.repeat(np.arange(n), np.diff(cells.facet_ptr))
        self.surface_inflow = np.zeros(n)  # volume flux into each cell [m^3/s]
        outlet_area = np.zeros(n)
        outlet_p = np.zeros(n)
        outlet_point = np.zeros((n, 3))  # area-weighted Σ of the cell centre's projections on the outlet facets
        outlet_normal = np.zeros((n, 3))
        centres = self.grid.cell_center_points().reshape(-1, 3)
        self.has_surface_outlet = False
        for patch in patches:
            mask = resolve_facets(geom, patch.facets)
            pieces = mask[cells.facet_index]
            area = np.bincount(piece_cell[pieces], weights=cells.facet_area[pieces], minlength=n)
            if not (area > 0).any():
                raise BoundaryError(f"{type(patch).__name__}: the selected facets lie in no fluid cell of the grid")
            if isinstance(patch, SurfaceInflow):
                self.surface_inflow += area * float(patch.velocity)
            else:
                outlet_area += area
                outlet_p += area * float(patch.pressure)
                facet, cell, a = cells.facet_index[pieces], piece_cell[pieces], cells.facet_area[pieces]
                nf = geom.normals[facet]
                offset = np.einsum("ij,ij->i", centres[cell] - geom.triangles[facet, 0], nf)
                for d in range(3):
                    outlet_point[:, d] += np.bincount(cell, weights=a * (centres[cell, d] - offset * nf[:, d]), minlength=n)
                    outlet_normal[:, d] += np.bincount(cell, weights=a * nf[:, d], minlength=n)
                self.has_surface_outlet = True
        sel = outlet_area > 0
        self.outlet_cells = np.flatnonzero(sel)
        # per axis the lower and upper faces of the outlet cells (raveled), for their cell means
        ijk = np.unravel_index(self.outlet_cells, self.grid.shape)
        self.outlet_faces = [tuple(np.ravel_multi_index(tuple(c + (a == d) * up for a, c in enumerate(ijk)),
                                                         face_shape(self.grid.shape, d)) for up in (0, 1))
                             for d in range(3)]
        self.outlet_area = outlet_area[sel]
        self.outlet_pressure = outlet_p[sel] / np.maximum(outlet_area[sel], 1e-300)
        # the outlet as the plane of its own facets in each cell (walls that share the cell do not count)
        point = outlet_point[sel] / self.outlet_area[:, None]
        unit = outlet_normal[sel] / np.maximum(np.linalg.norm(outlet_normal[sel], axis=1), 1e-300)[:, None]
        self.outlet_normal = unit
        cent = cells.fluid_centroid.reshape(-1, 3)[sel]
        dist = np.abs(np.einsum("ij,ij->i", point - cent, unit))
        self.outlet_distance = np.maximum(dist, 0.25 * self.spacing.min())
        # the drag of the cell's parcels acts, as gravity does, from the pressure point to the outlet
        self.outlet_lever = np.einsum("ij,ij->i", point - centres[sel], unit) / self.outlet_distance
        # the hydrostatic difference between the cell's pressure point (its centre, where the MAC
        # gradients put it) and the outlet: a fluid at rest has p_c − p_out equal to it exactly
        self.outlet_head = self.rho * ((centres[sel] - point) @ self.gravity)

    def _check_mass_balance_possible(self):
        inflow = self.surface_inflow.sum()
        for (d, side), kind in self.box_kind.items():
            if not self.periodic[d]:
                a = np.take(self.aperture[d], 0 if side == 0 else -1, axis=d) * self.face_areas[d]
                inflow += np.sum(a * self.box_value[(d, side)] * (kind == INFLOW))
        has_outlet = any(m.any() for m in self.outflow) or self.has_surface_outlet
        if inflow != 0 and not has_outlet:
            raise BoundaryError(f"gas enters at {inflow:.4g} m^3/s but the domain has no pressure outlet: "
                                f"add a PressureOutlet or SurfaceOutlet where it can leave")
        self.has_pressure_reference = has_outlet

    # ------------------------------------------------------------------------------ state
    def initial_state(self, velocity=(0.0, 0.0, 0.0), pressure=0.0, eps_g=None) -> GasState:
        shape = self.grid.shape
        u = [np.where(self.active[d], float(velocity[d]), 0.0) for d in range(3)]
        eps = np.ones(shape) if eps_g is None else np.asarray(eps_g, dtype=float).copy()
        p = np.full(shape, float(pressure)) if np.isscalar(pressure) else np.asarray(pressure, dtype=float).copy()
        state = GasState(u, p, eps, outlet_velocity=np.zeros(len(self.outlet_cells)))
        self._apply_boundary_velocity(state.u, self._face_eps(eps))
        return state

    def _face_eps(self, eps):
        """ε_g on the faces: κ-weighted mean of the two cells (the inner cell on box faces)."""
        kappa = self.cells.volume_fraction
        out = []
        for d in range(3):
            w = kappa * eps
            if self.periodic[d]:
                lo_w, lo_k = np.roll(w, 1, axis=d), np.roll(kappa, 1, axis=d)
                num = np.concatenate([lo_w + w, np.take(lo_w + w, [0], axis=d)], axis=d)
                den = np.concatenate([lo_k + kappa, np.take(lo_k + kappa, [0], axis=d)], axis=d)
            else:
                pad_w = np.concatenate([np.take(w, [0], axis=d), w, np.take(w, [-1], axis=d)], axis=d)
                pad_k = np.concatenate([np.take(kappa, [0], axis=d), kappa, np.take(kappa, [-1], axis=d)], axis=d)
                n = self.grid.shape[d]
                num = np.take(pad_w, np.arange(n + 1), axis=d) + np.take(pad_w, np.arange(1, n + 2), axis=d)
                den = np.take(pad_k, np.arange(n + 1), axis=d) + np.take(pad_k, np.arange(1, n + 2), axis=d)
            with np.errstate(invalid="ignore", divide="ignore"):
                out.append(np.where(den > 0, num / np.where(den > 0, den, 1.0), 1.0))
        return out

    def _box_faces(self):
        """(axis, side, index of that face layer in a face array) for every non-periodic box face."""
        for d in range(3):
            if self.periodic[d]:
                continue
            for side in range(2):
                idx = [slice(None)] * 3
                idx[d] = 0 if side == 0 else -1
                yield d, side, tuple(idx)

    def closed_box_faces(self) -> list:
        """Per axis d, a mask of the box faces where the gas's velocity is given, walls (0) and inlets
        (U/ε_g): no gas momentum there takes drag, so `ParticlePhase` closes them to the parcels."""
        closed = [np.zeros(face_shape(self.grid.shape, d), dtype=bool) for d in range(3)]
        for d, side, idx in self._box_faces():
            closed[d][idx] = np.isin(self.box_kind[(d, side)], (WALL_NOSLIP, WALL_SLIP, INFLOW))
        return closed

    def _apply_boundary_velocity(self, u, eps_f):
        """Known face velocities on box faces: walls 0, inflow U/ε_g into the domain."""
        for d, side, idx in self._box_faces():
            kind = self.box_kind[(d, side)]
            inflow = (kind == INFLOW) & (self.aperture[d][idx] > 0)
            sign = 1.0 if side == 0 else -1.0
            face = u[d][idx]
            face[~self.outflow[d][idx]] = 0.0
            face[inflow] = sign * self.box_value[(d, side)][inflow] / eps_f[d][idx][inflow]
            u[d][idx] = face

    # ------------------------------------------------------------------------------- step
    def stable_time_step(self, state: GasState, cfl: float = 0.5, dt_max: float = np.inf) -> float:
        """Stability limit of the explicit advection, times ``cfl`` (capped by ``dt_max``).

        Upwinded faces (cell Péclet number Pe = ρ|u|h/μ ≥ 2) need Δt ≤ h/|u|; centrally
        differenced ones, with the implicit viscous term, Δt ≤ 2ν/u² = (2/Pe) h/|u|.
        """
        nu = self.mu / self.rho
        limit = np.inf
        for d in range(3):
            speed = np.abs(state.u[d])
            fast = float(speed.max()) if speed.size else 0.0
            if fast == 0.0:
                continue
            h = self.spacing[d]
            with np.errstate(divide="ignore", over="ignore"):  # a tiny speed: a limit of inf
                per_face = np.where(speed > 0, (h / speed) * np.maximum(1.0, 2.0 * nu / (speed * h)), np.inf)
            limit = min(limit, float(per_face.min()))
        return min(dt_max, cfl * limit)

    @_serial_blas
    def step(self, state: GasState, dt: float, eps_g=None, beta=None, v_s=None, eps_dt: float | None = None) -> dict:
        """Advance the gas by ``dt``.

        ``eps_g`` (cells) is the new gas fraction (default: unchanged), reached over ``eps_dt``
        (default ``dt``; the coupling passes the parcels' last step); ``beta`` and ``v_s`` are
        tuples of three face arrays (drag coefficient [kg/m^3/s] and solids velocity), default 0.
        Returns statistics (continuity residual, pressure-solve share).  Raises `SolverError`
        for a time step above the convective limit or a non-finite result.
        """
        if not (np.isfinite(dt) and dt > 0):
            raise SolverError(f"time step must be a positive number of seconds, not {dt!r}")
        self._check_inputs(eps_g, beta, v_s)
        # a NaN handed in (by the coupling, or from a state changed by hand) would reach every
        # cell through the linear solves and be reported far from where it came from: name it here
        self._check_finite(state, eps_g=eps_g, beta=beta, v_s=v_s)
        limit = self.stable_time_step(state, cfl=1.0)
        if dt > limit * (1 + 1e-9):
            raise SolverError(f"time step {dt:.4g} s exceeds the convective stability limit {limit:.4g} s "
                              f"(advection at the fastest face) at t = {state.time:.6g} s")
        shape = self.grid.shape
        eps_new = state.eps_g if eps_g is None else np.asarray(eps_g, dtype=float)
        eps_f = self._face_eps(eps_new)
        zeros = [np.zeros(face_shape(shape, d)) for d in range(3)]
        beta = zeros if beta is None else [np.asarray(b, dtype=float) for b in beta]
        v_s = zeros if v_s is None else [np.asarray(v, dtype=float) for v in v_s]
        u_star = [state.u[d].copy() for d in range(3)]
        a_face = [np.zeros(face_shape(shape, d)) for d in range(3)]
        momentum_seconds = 0.0
        for d in range(3):
            momentum_seconds += self._predict_component(d, state, u_star[d], a_face[d], eps_f[d], beta[d], v_s[d], dt)
            if self.face_ties[d] is not None:
                _tie_faces(u_star[d], a_face[d], eps_f[d], *self.face_ties[d])
        self._apply_boundary_velocity(u_star, eps_f)
        out_coef = self._predict_outflow(state, u_star, a_face, eps_f, beta, v_s, dt)
        coef = [np.zeros(face_shape(shape, d)) for d in range(3)]
        periodic = self.periodic.astype(np.bool_)
        for d in range(3):
            with np.errstate(invalid="ignore", divide="ignore"):
                coef[d] = np.where(self.active[d] | self.outflow[d], eps_f[d] / np.where(a_face[d] > 0, a_face[d], 1.0), 0.0)
            if self.periodic[d]:
                _copy_first_face_to_last(u_star[d], d)
                _copy_first_face_to_last(coef[d], d)
                _copy_first_face_to_last(eps_f[d], d)
        # ∂ε_g/∂t over the time in which ε_g changed (the parcels' last move), not this step's Δt
        rate_dt = dt if eps_dt is None else float(eps_dt)
        source = (-self.cells.fluid_volume * (eps_new - state.eps_g) / rate_dt).ravel() + self.surface_inflow
        outlet = self._predict_surface_outlets(state, eps_new, beta, v_s, dt)
        dp, info = self._solve_pressure(u_star, coef, eps_f, out_coef, source.reshape(shape), outlet)
        for d in range(3):
            mask = self.active[d] | self.outflow[d]
            K.correct_velocity(d, state.u[d], u_star[d], coef[d], mask, dp, self.spacing, periodic)
            state.u[d][~(mask | _known(self, d))] = 0.0
            known = _known(self, d) & ~self.outflow[d]
            state.u[d][known] = u_star[d][known]
            if self.periodic[d]:
                _copy_first_face_to_last(state.u[d], d)
        if len(self.outlet_cells):
            out_u_star, out_coef, _ = outlet
            state.outlet_velocity = out_u_star + out_coef * dp.ravel()[self.outlet_cells] / self.outlet_distance
        state.p += dp
        state.eps_g = eps_new.copy()
        state.time += dt
        state.n_steps += 1
        self._check_finite(state, after_step=True)
        info["momentum_seconds"] = momentum_seconds
        info["continuity_residual"] = self.continuity_residual(state, source.reshape(shape), eps_f)
        info["dt"] = dt
        return info

    def _predict_component(self, d, state, u_star_d, a_face_d, eps_f_d, beta_d, v_s_d, dt) -> float:
        """Solve the implicit momentum equations of component d; returns the seconds it took."""
        import time

        t0 = time.perf_counter()
        nodes, nb, kind, dist, wall_u, trans, cell_lo, cell_hi = self.stencil[d]
        n = len(nodes)
        if n == 0:
            return 0.0
        rows = np.empty(6 * n, dtype=np.int64)
        cols = np.empty(6 * n, dtype=np.int64)
        vals = np.empty(6 * n)
        diag = np.empty(n)
        rhs = np.empty(n)
        m = K.momentum_system(d, nodes, nb, kind, dist, wall_u, trans, cell_lo, cell_hi, self.compact[d], state.u[d],
                              state.u[0], state.u[1], state.u[2], eps_f_d, beta_d, v_s_d, state.p, self.spacing,
                              self.rho, self.mu, float(self.gravity[d]), float(dt), rows, cols, vals, diag, rhs)
        # small Δt (MPPIC): inertia and drag dominate the diagonal and Gauss–Seidel converges in a
        # few sweeps; near steady viscous flow (large Δt) a sparse LU is faster
        solution = state.u[d].reshape(-1)[nodes].copy()
        converged = m == 0 or K.gauss_seidel(rows[:m], cols[:m], vals[:m], diag, rhs, solution, 1e-13, 50)
        if not converged:
            matrix = sp.csc_matrix((np.concatenate([vals[:m], diag]),
                                    (np.concatenate([rows[:m], np.arange(n)]), np.concatenate([cols[:m], np.arange(n)]))),
                                   shape=(n, n))
            solution = self._factor(("momentum", d), matrix).solve(rhs)
        u_star_d.reshape(-1)[nodes] = solution
        # the projection sees inertia and drag (both diagonal), not the viscous operator: an
        # incremental projection, stable for any Δt (a viscous diagonal there would make it SIMPLE)
        a_face_d.reshape(-1)[nodes] = (self.rho * eps_f_d / dt + beta_d).reshape(-1)[nodes]
        return time.perf_counter() - t0

    def _predict_outflow(self, state, u_star, a_face, eps_f, beta, v_s, dt):
        """Box outlet faces: inertia, drag and the pressure drop to the outlet; returns their ε/a by face.
        ρ ε du/dt = −ε ∂p/∂x + ε ρ g + β (v_s − u), ∂p/∂x over the half cell between the cell centre and
        the outlet: the parcels' drag on the face, β v_s included as on the interior faces (without it
        the gas there was braked by the parcels leaving with it)."""
        out_coef = {}
        for d, side, idx in self._box_faces():
            mask = self.outflow[d][idx]
            p_in = np.take(state.p, 0 if side == 0 else -1, axis=d)
            p_out = self.box_value[(d, side)]
            e = eps_f[d][idx]
            a = self.rho * e / dt + beta[d][idx]
            grad = (p_in - p_out) / (0.5 * self.spacing[d]) * (1.0 if side == 0 else -1.0)
            face = u_star[d][idx]
            face[mask] = ((self.rho * e / dt * state.u[d][idx] + beta[d][idx] * v_s[d][idx] - e * grad
                           + e * self.rho * self.gravity[d]) / a)[mask]
            u_star[d][idx] = face
            af = a_face[d][idx]
            af[mask] = a[mask]
            a_face[d][idx] = af
            out_coef[(d, side)] = np.where(mask, e / a, 0.0)
        return out_coef

    def _predict_surface_outlets(self, state, eps_new, beta, v_s, dt):
        """Virtual faces at outlet facets, outward velocity u:
        ρ ε du/dt = ε (p_c − p_out − ρ g·(x_c − x_w))/δ + β v_s·n ℓ/δ − β u, x_c the cell centre, x_w
        its projection on the planes of the cell's outlet facets (area-weighted), n their outward
        normal, δ the distance from the fluid centroid to them; β and β v_s the cell means of the
        faces' (β v_s·n: Σ_d n_d of the mean of β v_s,d).  The parcels' drag acts, as gravity's head
        does, over the lever ℓ = (x_w − x_c)·n from the pressure point, so that gas at rest holds a
        uniform drag exactly (over δ alone it drove a circulation through the outlet cells).

        Returns (u*, ε/a, ε) per outlet cell; the corrected u = u* + (ε/a) p'_c / δ.
        """
        e = eps_new.ravel()[self.outlet_cells]
        b = sum(_outlet_mean(beta[d], *self.outlet_faces[d]) for d in range(3)) / 3.0
        b_vs = sum(self.outlet_normal[:, d] * _outlet_mean(beta[d], *self.outlet_faces[d], v_s[d]) for d in range(3))
        a = self.rho * e / dt + b
        p_c = state.p.ravel()[self.outlet_cells]
        u_star = (self.rho * e / dt * state.outlet_velocity + b_vs * self.outlet_lever
                  + e * (p_c - self.outlet_pressure - self.outlet_head) / self.outlet_distance) / a
        return u_star, e / a, e

    def _solve_pressure(self, u_star, coef, eps_f, out_coef, source, outlet):
        import time

        n = self.n_unknowns
        max_entries = 12 * self.grid.n_cells + 8
        rows = np.zeros(max_entries, dtype=np.int64)
        cols = np.zeros(max_entries, dtype=np.int64)
        vals = np.zeros(max_entries)
        rhs = np.zeros(n)
        shape = self.grid.shape
        out_lo, out_hi, coef_lo, coef_hi = [], [], [], []
        for d in range(3):
            tshape = tuple(shape[a] for a in range(3) if a != d)
            for side, masks, coefs in ((0, out_lo, coef_lo), (1, out_hi, coef_hi)):
                if self.periodic[d]:
                    masks.append(np.zeros(tshape, dtype=np.bool_))
                    coefs.append(np.zeros(tshape))
                else:
                    masks.append(np.take(self.outflow[d], 0 if side == 0 else -1, axis=d).copy())
                    coefs.append(out_coef[(d, side)])
        t0 = time.perf_counter()
        n_entries = K.assemble_pressure(self.unknown, self.cells.volume_fraction, self.aperture[0], self.aperture[1],
                                        self.aperture[2], eps_f[0], eps_f[1], eps_f[2], coef[0], coef[1], coef[2],
                                        u_star[0], u_star[1], u_star[2], self.spacing, self.face_areas,
                                        self.periodic.astype(np.bool_), tuple(out_lo), tuple(out_hi),
                                        tuple(coef_lo), tuple(coef_hi), source, rows, cols, vals, rhs)
        rows, cols, vals = rows[:n_entries], cols[:n_entries], vals[:n_entries]
        if len(self.outlet_cells):
            out_u_star, out_coef, out_eps = outlet
            r = self.unknown.ravel()[self.outlet_cells]
            rows = np.concatenate([rows, r])
            cols = np.concatenate([cols, r])
            vals = np.concatenate([vals, self.outlet_area * out_eps * out_coef / self.outlet_distance])
            np.subtract.at(rhs, r, self.outlet_area * out_eps * out_u_star)
        if not self.has_pressure_reference:  # closed or periodic: pin p' = 0 in the first unknown
            keep = (rows != 0) & (cols != 0)  # p'_0 = 0: drop its row and column (keeps the matrix symmetric)
            rows, cols, vals = np.append(rows[keep], 0), np.append(cols[keep], 0), np.append(vals[keep], 1.0)
            rhs[0] = 0.0
        empty = np.ones(n, dtype=bool)
        empty[rows] = False  # a cell whose only open faces are walls: nothing to correct
        if empty.any():
            idx = np.flatnonzero(empty)
            rows, cols, vals = np.append(rows, idx), np.append(cols, idx), np.append(vals, np.ones(len(idx)))
            rhs[idx] = 0.0
        matrix = sp.csc_matrix((vals, (rows, cols)), shape=(n, n))
        t1 = time.perf_counter()
        if self.pressure_solver == "banded":
            x = self._solve_banded("pressure", matrix, rhs)
        elif self.pressure_solver == "amg":
            # converged to 1e-14 of the face fluxes (continuity is judged against them), or to 1e-13 of |rhs|
            flux = np.sqrt(sum(np.sum((self.aperture[d] * self.face_areas[d] * eps_f[d] * u_star[d]) ** 2)
                               for d in range(3)))
            x = self._solve_amg("pressure", matrix, rhs, atol=1e-14 * flux)
        else:
            x = self._solve_spd("pressure", matrix, rhs)
        t2 = time.perf_counter()
        dp = np.where(self.unknown >= 0, x[np.maximum(self.unknown, 0)], 0.0)
        return dp, {"assembly_seconds": t1 - t0, "solve_seconds": t2 - t1}

    def _solve_banded(self, name, matrix, rhs):
        """Solve a symmetric positive definite system by the Cholesky factorization L L^T of its band
        in the reverse Cuthill–McKee order (`_setup_band`; LAPACK pbtrf / pbtrs through scipy),
        refactorized whenever the matrix changes: a direct solve, to round-off, that depends on
        nothing but this matrix.  Falls back to `_solve_spd` where the band is not positive definite."""
        try:
            factor = self._reused(self._bands, name, matrix, self._band_cholesky)
        except np.linalg.LinAlgError:
            return self._solve_spd(name, matrix, rhs)
        x = np.empty(matrix.shape[0])
        x[self._band_order] = sla.cho_solve_banded((factor, True), rhs[self._band_order], check_finite=False)
        return x

    def _band_cholesky(self, matrix):
        """L of the band's L L^T in the `_setup_band` order (LinAlgError where not positive definite).
        The lower band, not the upper: OpenBLAS's pbtrf factorizes it ~30 % faster (uniform bed, N =
        8,000, b = 81: median 7.6 against 11.1 ms; `benchmarks/bench_pressure_solvers.py --factorizations`)."""
        band = np.zeros((self.band_width + 1, matrix.shape[0]))
        if not K.lower_band(matrix.indptr, matrix.indices, matrix.data, self._band_position, band):
            raise SolverError("pressure matrix reaches outside the band of its unknowns' face neighbours")
        return sla.cholesky_banded(band, overwrite_ab=True, lower=True, check_finite=False)

    def _solve_spd(self, name, matrix, rhs):
        """Solve a symmetric positive definite system: conjugate gradients preconditioned by the
        last LU factorization while it still works (ε_g and β change little per step), else a
        fresh LU.  Converged to 1e-13 of |rhs|, so continuity holds to round-off."""
        cached = self._factors.get(name)
        if cached is not None and cached[1].shape == matrix.shape:
            if _matrix_key(matrix) == cached[0]:
                return cached[1].solve(rhs)
            lu = cached[1]
            preconditioner = spla.LinearOperator(matrix.shape, matvec=lu.solve, dtype=float)
            x, info = spla.cg(matrix, rhs, x0=lu.solve(rhs), rtol=1e-13, atol=0.0, maxiter=12, M=preconditioner)
            if info == 0:
                return x
        return self._factor(name, matrix).solve(rhs)

    def _solve_amg(self, name, matrix, rhs, atol=0.0):
        """Solve a symmetric positive definite system by conjugate gradients preconditioned by a
        smoothed-aggregation AMG V-cycle (pyamg; Vaněk, Mandel & Brezina 1996), to 1e-13 of |rhs|
        or to ``atol``.

        pyamg draws its random vectors (the smoother's spectral-radius estimate) from numpy's global
        generator: the hierarchy is built from a fixed seed (`_seeded`), so a run repeats bit for bit.
        The hierarchy is built once and kept while CG still converges within twice the
        iterations it took when built (ε_g and β change little per step); then it is rebuilt."""
        import pyamg

        csr = matrix.tocsr()
        for rebuilt in (False, True):
            cached = None if rebuilt else self._hierarchies.get(name)
            if cached is None:
                cached = [_seeded(pyamg.smoothed_aggregation_solver, csr, symmetry="symmetric", max_coarse=500), None]
            count = [0]

            def tick(_x):
                count[0] += 1

            x, info = spla.cg(csr, rhs, rtol=1e-13, atol=atol, maxiter=300, M=cached[0].aspreconditioner(), callback=tick)
            if info == 0:
                if cached[1] is None:
                    cached[1] = count[0]
                keep = count[0] <= 2 * cached[1] + 8
                self._hierarchies[name] = cached if keep else None
                return x
        raise SolverError(f"{name} solve: AMG-preconditioned CG did not converge in 300 iterations")

    def reset_factorizations(self) -> None:
        """Forget the cached LU factors and AMG hierarchies (results then do not depend on the history of the run)."""
        self._factors = {}
        self._hierarchies = {}
        self._bands = {}

    def _factor(self, name, matrix):
        """Sparse LU of ``matrix``, reused while the matrix is unchanged (constant ε_g, β and Δt)."""
        return self._reused(self._factors, name, matrix, spla.splu)

    @staticmethod
    def _reused(store, name, matrix, factorize):
        """``factorize(matrix)``, kept in ``store[name]`` with the matrix's bytes and reused while the
        matrix is the same, byte for byte."""
        key = _matrix_key(matrix)
        cached = store.get(name)
        if cached is None or cached[0] != key:
            cached = (key, factorize(matrix))
            store[name] = cached
        return cached[1]

    # ------------------------------------------------------------------------- diagnostics
    def continuity_residual(self, state: GasState, source: np.ndarray, eps_f) -> float:
        """max_c |Σ_f A|f| ε_f u_f,out − source_c| / Σ |flux| over the pressure unknowns."""
        net = np.zeros(self.grid.shape)
        scale = np.zeros(self.grid.shape)
        for d in range(3):
            flux = self.aperture[d] * self.face_areas[d] * eps_f[d] * state.u[d]
            hi = np.take(flux, np.arange(1, self.grid.shape[d] + 1), axis=d)
            lo = np.take(flux, np.arange(0, self.grid.shape[d]), axis=d)
            net += hi - lo
            scale += np.abs(hi) + np.abs(lo)
        if len(self.outlet_cells):
            np.add.at(net.reshape(-1), self.outlet_cells,
                      self.outlet_area * state.eps_g.ravel()[self.outlet_cells] * state.outlet_velocity)
        net -= source
        group = np.zeros(self.n_unknowns)
        total = np.zeros(self.n_unknowns)
        fluid = self.unknown >= 0
        np.add.at(group, self.unknown[fluid], net[fluid])
        np.add.at(total, self.unknown[fluid], scale[fluid])
        ref = max(float(total.max()) if total.size else 0.0, 1e-300)
        return float(np.max(np.abs(group)) / ref) if group.size else 0.0

    def _check_inputs(self, eps_g, beta, v_s):
        """Shapes of the step's inputs; ε_g in (0, 1] in the fluid cells and β ≥ 0 (NaNs: `_check_finite`)."""
        shape = self.grid.shape
        if eps_g is not None:
            e = np.asarray(eps_g, dtype=float)
            if e.shape != shape:
                raise SolverError(f"eps_g has shape {e.shape}, the grid has {shape} cells")
            bad = (self.unknown >= 0) & ((e <= 0) | (e > 1 + 1e-9))
            if bad.any():
                where = tuple(int(v) for v in np.argwhere(bad)[0])
                raise SolverError(f"eps_g must lie in (0, 1] in the fluid cells: {e[where]:.6g} at cell {where}")
        for name, arrays in (("beta", beta), ("v_s", v_s)):
            if arrays is None:
                continue
            if len(arrays) != 3:
                raise SolverError(f"{name} must be three face arrays (x, y, z faces), not {len(arrays)}")
            for d in range(3):
                a = np.asarray(arrays[d], dtype=float)
                if a.shape != face_shape(shape, d):
                    raise SolverError(f"{name}[{d}] ({'xyz'[d]}-faces) has shape {a.shape}, "
                                      f"not {face_shape(shape, d)}")
                if name == "beta" and (a < 0).any():
                    where = tuple(int(v) for v in np.argwhere(a < 0)[0])
                    raise SolverError(f"drag coefficient beta[{d}] is negative ({a[where]:.6g}) at face {where}")

    def _check_finite(self, state: GasState, eps_g=None, beta=None, v_s=None, after_step: bool = False):
        """Raise `SolverError` naming the first non-finite entry of the state (or of the step's inputs)."""
        fields = [(f"gas field {name}", arr) for name, arr in
                  (("u_x", state.u[0]), ("u_y", state.u[1]), ("u_z", state.u[2]), ("p", state.p), ("eps_g", state.eps_g))]
        if not after_step:
            fields += [("eps_g passed to step", eps_g)]
            fields += [(f"beta[{d}] passed to step", None if beta is None else beta[d]) for d in range(3)]
            fields += [(f"v_s[{d}] passed to step", None if v_s is None else v_s[d]) for d in range(3)]
        for name, arr in fields:
            if arr is None:
                continue
            bad = ~np.isfinite(np.asarray(arr, dtype=float))
            if bad.any():
                where = tuple(int(v) for v in np.argwhere(bad)[0]) if bad.ndim else ()
                when = (f"after step {state.n_steps}, at t = {state.time:.6g} s" if after_step else
                        f"at the start of step {state.n_steps + 1}, t = {state.time:.6g} s")
                raise SolverError(f"{name} is not finite at index {where} {when}")

    def flow_rate(self, state: GasState, axis: int, index: int) -> float:
        """Gas volume flow Σ A|f| ε_f u_f through the plane of ``axis``-faces number ``index`` [m^3/s]."""
        eps_f = self._face_eps(state.eps_g)[axis]
        flux = self.aperture[axis] * self.face_areas[axis] * eps_f * state.u[axis]
        return float(np.take(flux, index, axis=axis).sum())



def _small_cell_face_ties(cells, active, d):
    """The d-faces between two small cells whose merge targets are d-neighbours, each with the
    face between those targets (its parent), for `_tie_faces`; None when there are none.

    Behind a free-slip wall nothing but its small open faces connects a sliver's gas to the rest:
    without drag (no parcel reaches it) its face velocities answer the pressure gradient alone and
    race ahead of the merged cell they belong to (18-40 m/s beside 3 m/s in the 30°-rotated bed).
    Returns flat indices (child faces, their distinct parents, each child's position among the
    parents) and the face control volumes (`CutCells.face_volume`) of children and of parents.
    """
    shape = cells.grid.shape
    kappa = cells.volume_fraction
    target = cells.merge_target.reshape(shape)
    lo = [slice(None)] * 3
    hi = [slice(None)] * 3
    lo[d], hi[d] = slice(0, -1), slice(1, None)
    own = np.arange(kappa.size).reshape(shape)
    t_lo, t_hi = target[tuple(lo)], target[tuple(hi)]
    step = np.zeros(3, dtype=np.int64)
    step[d] = 1
    a_lo, a_hi = np.unravel_index(np.maximum(t_lo, 0), shape), np.unravel_index(np.maximum(t_hi, 0), shape)
    neighbours = np.all([a_hi[e] - a_lo[e] == step[e] for e in range(3)], axis=0)
    merged = (t_lo != own[tuple(lo)]) & (t_hi != own[tuple(hi)])
    face_shape_d = face_shape(shape, d)
    child_ijk = [np.arange(n) for n in shape]
    child_ijk[d] = np.arange(1, shape[d])
    child = np.ravel_multi_index(np.meshgrid(*child_ijk, indexing="ij"), face_shape_d)
    parent = np.ravel_multi_index(a_hi, face_shape_d)
    tie = (t_lo >= 0) & (t_hi >= 0) & neighbours & merged
    child, parent = child[tie], parent[tie]
    flat_active = active.ravel()
    keep = flat_active[child] & flat_active[parent]
    child, parent = child[keep], parent[keep]
    if not child.size:
        return None
    volume = cells.face_volume(d).ravel()
    parents, slot = np.unique(parent, return_inverse=True)
    return child, parents, slot, volume[child], volume[parents]


def _tie_faces(u_d, a_face_d, eps_f_d, child, parents, slot, child_volume, parent_volume):
    """Tied faces (`_small_cell_face_ties`) move as one face: each parent and its children take
    their gas-mass-weighted mean velocity ū = Σ ε V u / Σ ε V (so Σ ρ ε V u is kept exactly) and
    the merged face's projection coefficient ε / a = Σ ε V / Σ a V (a = ρ ε / Δt + β), so the
    pressure correction moves them together as well."""
    u = u_d.reshape(-1)
    a = a_face_d.reshape(-1)
    e = eps_f_d.reshape(-1)
    n = len(parents)
    m_child, m_parent = e[child] * child_volume, e[parents] * parent_volume
    mass = np.bincount(slot, weights=m_child, minlength=n) + m_parent
    momentum = np.bincount(slot, weights=m_child * u[child], minlength=n) + m_parent * u[parents]
    inertia = np.bincount(slot, weights=a[child] * child_volume, minlength=n) + a[parents] * parent_volume
    u[parents] = momentum / mass
    u[child] = u[parents][slot]
    a[parents] = e[parents] * inertia / mass
    a[child] = e[child] * (inertia / mass)[slot]


def _outlet_mean(face_array, lower, upper, factor=None):
    """The mean of a face array (times ``factor``, face by face) over the outlet cells' two faces along
    its axis (`GasSolver.outlet_faces`), gathered there alone rather than over the whole grid."""
    f = face_array.ravel()
    if factor is None:
        return 0.5 * (f[lower] + f[upper])
    g = factor.ravel()
    return 0.5 * (f[lower] * g[lower] + f[upper] * g[upper])


def _known(solver, d):
    """Box faces with a known or outflow velocity (not periodic)."""
    mask = np.zeros(solver.active[d].shape, dtype=bool)
    if not solver.periodic[d]:
        idx = [slice(None)] * 3
        idx[d] = 0
        mask[tuple(idx)] = True
        idx[d] = -1
        mask[tuple(idx)] = True
    return mask


def _copy_first_face_to_last(a, d):
    idx_last = [slice(None)] * 3
    idx_last[d] = -1
    idx_first = [slice(None)] * 3
    idx_first[d] = 0
    a[tuple(idx_last)] = a[tuple(idx_first)]


def _line_fractions(triangles, normals, coords, periodic, grid):
    """Wall fractions (up/down along each axis) of the surface ``triangles`` at the nodes ``coords``."""
    up, dn = [], []
    for e in range(3):
        ua, va = (e + 1) % 3, (e + 2) % 3
        ptr, pos, _ = line_crossings(triangles, normals, e, coords[ua], coords[va])
        period = (grid.hi[e] - grid.lo[e]) if periodic[e] else 0.0
        u_, d_ = wall_fraction_on_lines(ptr, pos, coords[e], period)
        order = [(ua, va, e).index(a) for a in range(3)]
        up.append(np.ascontiguousarray(u_.reshape(len(coords[ua]), len(coords[va]), len(coords[e])).transpose(order)))
        dn.append(np.ascontiguousarray(d_.reshape(len(coords[ua]), len(coords[va]), len(coords[e])).transpose(order)))
    return up, dn


def _node_geometry(geom, coords, periodic, grid):
    """Fluid flag and wall fractions (up/down along each axis) at the nodes ``coords`` (3 arrays)."""
    shape = tuple(len(c) for c in coords)
    up, dn = [], []
    inside = None
    for e in range(3):
        ua, va = (e + 1) % 3, (e + 2) % 3
        ptr, pos, sgn = line_crossings(geom.triangles, geom.normals, e, coords[ua], coords[va])
        period = (grid.hi[e] - grid.lo[e]) if periodic[e] else 0.0
        along = coords[e]
        u_, d_ = wall_fraction_on_lines(ptr, pos, along, period)
        order = [(ua, va, e).index(a) for a in range(3)]
        up.append(np.ascontiguousarray(u_.reshape(len(coords[ua]), len(coords[va]), len(along)).transpose(order)))
        dn.append(np.ascontiguousarray(d_.reshape(len(coords[ua]), len(coords[va]), len(along)).transpose(order)))
        if e == 2:
            ind = indicator_on_lines(ptr, pos, sgn, along, geom.fluid_at_infinity)
            inside = np.ascontiguousarray(ind.reshape(len(coords[ua]), len(coords[va]), len(along)).transpose(order)) > 0.5
    assert inside.shape == shape
    return inside, up, dn


def _seeded(build, *args, **kwargs):
    """``build(*args, **kwargs)`` with numpy's global random generator seeded to 0, and the caller's
    state of it put back afterwards."""
    saved = np.random.get_state()
    np.random.seed(0)
    try:
        return build(*args, **kwargs)
    finally:
        np.random.set_state(saved)
