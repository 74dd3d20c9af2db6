"""Exact cut-cell volume and area fractions of a closed triangle surface on a Cartesian grid.

`cut_cells(grid, geom)` clips every facet into the cells (see `_clip`) and applies the
divergence theorem per axis d with F = (x_d − x_lo,d) e_d:

    fluid area of the d-face at x_d = X:   A_d(X) = χ_∞ |f| + Σ_{pieces beyond X} ∫ n_d dA
    fluid volume of cell c:                V_d(c) = ∫_{Γ∩c} (x_d − x_lo,d) n_d dA + h_d A_d(upper d-face)

(n out of the fluid; χ_∞ = 1 when there is no vessel).  The three axes give three
independent volumes that agree to round-off for a closed surface: a built-in check.  The
fluid centroid follows the same way from F = ½ (x_d − x_lo,d)² e_d.  Exact for the
piecewise-planar surface, however many times a cell is cut; no inside/outside test.

Small cells are then linked to a neighbour in one named, reported step (`merge_small_cells`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from numba import njit

from ._clip import clip_surface, count_wall_sheets
from .raycast import indicator_on_lines, line_crossings
from .errors import GeometryError, GridError
from .geometry import Geometry, Part, format_vector
from .grid import Grid

log = logging.getLogger(__name__)

COVERED, CUT, REGULAR = 0, 1, 2
SNAP = 1e-13  # fractions this close to 0 or 1 are round-off of an exact 0 or 1
AXIS_VOLUME_TOL = 1e-9  # disagreement of the three axis volumes (in cell volumes) that means an open surface
DEFAULT_SMALL_CELL_THRESHOLD = 0.5
MIN_FLUID_CELLS = 0.5  # less fluid than this many cell volumes in the whole grid cannot be resolved


@dataclass(frozen=True)
class CutCells:
    """The grid as the fluid sees it; every physics step reads the geometry only through this.

    Attributes (cell arrays are (nx, ny, nz); linear cell index is C-order ``(i*ny + j)*nz + k``)
    ----------
    volume_fraction : κ, fluid volume / cell volume, in [0, 1]
    area_fraction : (x-faces (nx+1, ny, nz), y-faces (nx, ny+1, nz), z-faces (nx, ny, nz+1)),
        open (fluid) area / face area
    wall_area : embedded wall area inside each cell [m^2] (all wall pieces, both sides of a thin wall)
    wall_normal : (nx, ny, nz, 3) area-mean wall normal (1/A)∫n dA, out of the fluid into the wall;
        a unit vector where the wall in the cell is planar, shorter where it bends (edges, corners),
        near zero where a thin wall crosses the cell.  ``wall_area * wall_normal`` closes every cell:
        Σ_faces (outward normal) · A · |f| + wall_area · wall_normal = 0.
    wall_centroid : (nx, ny, nz, 3) area centroid of the wall pieces (cell centre where no wall)
    fluid_centroid : (nx, ny, nz, 3) centroid of the fluid part of each cell (cell centre where none)
    cell_type : int8, COVERED (0), CUT (1) or REGULAR (2) by κ
    facet_ptr, facet_index, facet_area : CSR cell -> facets that touch it with positive area,
        and the area of each facet's piece in that cell
    wall_sheets : number of separate wall sheets in each cell (2 or more: cut several times,
        e.g. a thin plate or a narrow gap)
    merge_target : linear index of the cell each small cell is merged into (itself for cells
        that stand alone, -1 for covered cells); see `merge_small_cells`
    isolated : fluid cells with no open face (sealed pockets, e.g. between thin walls)
    small_cell_threshold : κ below which a cell was merged
    axis_volume_mismatch : largest disagreement of the three axis volumes [cell volumes]
    """

    grid: Grid
    volume_fraction: np.ndarray
    area_fraction: tuple[np.ndarray, np.ndarray, np.ndarray]
    wall_area: np.ndarray
    wall_normal: np.ndarray
    wall_centroid: np.ndarray
    fluid_centroid: np.ndarray
    cell_type: np.ndarray
    facet_ptr: np.ndarray
    facet_index: np.ndarray
    facet_area: np.ndarray
    wall_sheets: np.ndarray
    merge_target: np.ndarray
    isolated: np.ndarray
    small_cell_threshold: float
    axis_volume_mismatch: float
    report: str

    @property
    def fluid_volume(self) -> np.ndarray:
        """κ V per cell [m^3]."""
        return self.volume_fraction * self.grid.cell_volume

    @property
    def merged_volume(self) -> np.ndarray:
        """Fluid volume of each merged control volume, stored at its target cell (0 elsewhere)."""
        out = np.zeros(self.grid.n_cells)
        fluid = self.merge_target.ravel() >= 0
        np.add.at(out, self.merge_target.ravel()[fluid], self.fluid_volume.ravel()[fluid])
        return out.reshape(self.grid.shape)

    def face_volume(self, d: int) -> np.ndarray:
        """Control volume of each d-face's momentum equation [m^3], 0.5 (κ_L + κ_R) V (a box-end
        face has the half of its one cell)."""
        kappa = self.volume_fraction
        n = self.grid.shape[d]
        pad = np.concatenate([np.zeros_like(np.take(kappa, [0], axis=d)), kappa, np.zeros_like(np.take(kappa, [0], axis=d))],
                             axis=d)
        return 0.5 * (np.take(pad, np.arange(n + 1), axis=d) + np.take(pad, np.arange(1, n + 2), axis=d)) * self.grid.cell_volume

    def facets_of(self, i: int, j: int, k: int) -> np.ndarray:
        """Indices of the facets with a piece in cell (i, j, k)."""
        c = (i * self.grid.shape[1] + j) * self.grid.shape[2] + k
        return self.facet_index[self.facet_ptr[c]:self.facet_ptr[c + 1]]

    def closure_residual(self) -> np.ndarray:
        """(nx, ny, nz, 3): Σ_faces n A |f| + wall_area · wall_normal, zero for a closed cell."""
        ax, ay, az = self.area_fraction
        fx, fy, fz = self.grid.face_areas
        res = self.wall_area[..., None] * self.wall_normal
        res[..., 0] += (ax[1:] - ax[:-1]) * fx
        res[..., 1] += (ay[:, 1:] - ay[:, :-1]) * fy
        res[..., 2] += (az[:, :, 1:] - az[:, :, :-1]) * fz
        return res


def cut_cells(grid: Grid, geom: Geometry, small_cell_threshold: float = DEFAULT_SMALL_CELL_THRESHOLD) -> CutCells:
    """Exact fluid volume and area fractions, wall pieces and facet lists of ``geom`` on ``grid``.

    The fluid is the inside of the vessels minus the obstacles, clipped to the grid box.
    Raises `GeometryError` for overlapping bodies or an open surface, and `GridError` when the
    geometry misses the grid, encloses it without a facet inside, or leaves less than half a cell
    volume of fluid in it (a geometry that small cannot be resolved: with a hint about units).
    """
    if not isinstance(geom, Geometry):
        raise GeometryError(f"cut_cells needs a Geometry (from load_geometry), not {type(geom).__name__}")
    if geom.n_facets:
        _check_overlap_with_grid(grid, geom)
    planes = [grid.node_coordinates(d) for d in range(3)]
    s_x, s_y, s_z, moment, moment2, area, area_moment, rec_cell, rec_facet, rec_area = clip_surface(
        geom.triangles, geom.normals, planes[0], planes[1], planes[2])

    if len(rec_cell) == 0 and geom.n_facets:
        # with no facet in the box, the x-face at the grid's low end sees only the pieces beyond
        # the box: their sum is the winding number of the whole box (0: outside every body)
        winding = s_x[:, 0, 0].sum() / grid.face_areas[0]
        state = "all fluid" if geom.fluid_at_infinity + winding > 0.5 else "all solid"
        where = ("lies entirely inside the geometry" if abs(winding) > 0.5
                 else "lies entirely outside the geometry: the geometry misses the grid")
        raise GridError(f"no facet of the geometry lies inside the grid box: the grid {where}, and is {state} "
                        f"(surface spans {format_vector(geom.bounds[0])} .. {format_vector(geom.bounds[1])} m, "
                        f"grid {format_vector(grid.lo)} .. {format_vector(grid.hi)} m){_units_hint(grid, geom)}")
    h = grid.spacing
    face_full = grid.face_areas
    open_area = []
    for d, s in enumerate((s_x, s_y, s_z)):
        # suffix sum along d: the fluid area of every d-face from the pieces beyond it
        suffix = np.flip(np.cumsum(np.flip(s, axis=d), axis=d), axis=d)
        open_area.append(geom.fluid_at_infinity * face_full[d] + suffix)
    upper = (open_area[0][1:], open_area[1][:, 1:], open_area[2][:, :, 1:])
    vol_axes = np.stack([moment[..., d] + h[d] * upper[d] for d in range(3)])
    v_cell = grid.cell_volume
    mismatch = float(np.max(np.ptp(vol_axes, axis=0)) / v_cell) if vol_axes.size else 0.0
    if mismatch > AXIS_VOLUME_TOL:
        worst = np.unravel_index(np.argmax(np.ptp(vol_axes, axis=0)), grid.shape)
        raise GeometryError(f"cut-cell volumes from the x, y and z sums disagree by {mismatch:.3g} cell volumes "
                            f"at cell {tuple(int(v) for v in worst)}: the surface is not closed there")
    kappa = vol_axes.mean(axis=0) / v_cell
    fractions = [a / f for a, f in zip(open_area, face_full)]
    _check_range(kappa, fractions, grid, geom)
    kappa = _snap(kappa)
    fractions = tuple(_snap(a) for a in fractions)

    with np.errstate(invalid="ignore", divide="ignore"):
        wall_vector = np.stack([(fractions[0][:-1] - fractions[0][1:]) * face_full[0],
                                (fractions[1][:, :-1] - fractions[1][:, 1:]) * face_full[1],
                                (fractions[2][:, :, :-1] - fractions[2][:, :, 1:]) * face_full[2]], axis=-1)
        has_wall = area > 0
        wall_normal = np.where(has_wall[..., None], wall_vector / area[..., None], 0.0)
        centers = grid.cell_center_points()
        lower = centers - 0.5 * np.asarray(h)
        wall_centroid = np.where(has_wall[..., None], lower + area_moment / area[..., None], centers)
        vol = vol_axes.transpose(1, 2, 3, 0)
        first_moment = moment2 + 0.5 * np.asarray(h) ** 2 * np.stack(upper, axis=-1)
        fluid = vol > 1e-14 * v_cell
        fluid_centroid = np.where(fluid, lower + first_moment / vol, centers)

    cell_type = np.full(grid.shape, CUT, dtype=np.int8)
    cell_type[kappa == 0.0] = COVERED
    cell_type[kappa == 1.0] = REGULAR

    order = np.argsort(rec_cell, kind="stable")
    facet_ptr = np.zeros(grid.n_cells + 1, dtype=np.int64)
    np.cumsum(np.bincount(rec_cell, minlength=grid.n_cells), out=facet_ptr[1:])
    facet_index = rec_facet[order]
    facet_area = rec_area[order]
    sheets = count_wall_sheets(facet_ptr, facet_index, geom.facet_vertices).reshape(grid.shape)

    filled = float(kappa.sum())
    if filled < MIN_FLUID_CELLS:  # too little fluid to resolve: a geometry in the wrong units, or inside out
        raise GridError(_no_fluid_message(grid, geom, filled))
    merge_target, isolated, merge_report = merge_small_cells(kappa, fractions, wall_normal, small_cell_threshold)
    report = (f"cut cells on {grid}: {int((cell_type == REGULAR).sum())} regular, {int((cell_type == CUT).sum())} cut, "
              f"{int((cell_type == COVERED).sum())} covered; {int((sheets >= 2).sum())} cells cut by two or more "
              f"separate wall sheets; axis volumes agree to {mismatch:.2e} cell volumes. {merge_report}")
    log.info(report)
    return CutCells(grid, kappa, fractions, area, wall_normal, wall_centroid, fluid_centroid, cell_type,
                    facet_ptr, facet_index, facet_area, sheets, merge_target, isolated,
                    float(small_cell_threshold), mismatch, report)


def _snap(a: np.ndarray) -> np.ndarray:
    a = np.where(np.abs(a) < SNAP, 0.0, a)
    a = np.where(np.abs(a - 1.0) < SNAP, 1.0, a)
    return np.clip(a, 0.0, 1.0)


def _check_overlap_with_grid(grid: Grid, geom: Geometry) -> None:
    lo, hi = geom.bounds
    glo, ghi = np.asarray(grid.lo), np.asarray(grid.hi)
    if np.any(hi < glo) or np.any(lo > ghi):
        raise GridError(f"the geometry misses the grid: surface spans {np.array2string(lo, precision=4)} .. "
                        f"{np.array2string(hi, precision=4)} m, the grid {glo} .. {ghi} m{_units_hint(grid, geom)}")


def _units_hint(grid: Grid, geom: Geometry) -> str:
    lo, hi = geom.bounds
    ratio = float(np.max(hi - lo) / np.max(np.asarray(grid.hi) - np.asarray(grid.lo)))
    if ratio > 30 or ratio < 1 / 30:
        return (f". The surface is {ratio:.3g} times the size of the grid box: likely wrong units "
                f"(load_geometry(..., scale=1e-3) reads a file in millimetres)")
    return ""


def _no_fluid_message(grid: Grid, geom: Geometry, filled: float) -> str:
    lo, hi = geom.bounds
    return (f"the fluid fills only {filled:.3g} cell volumes of the grid {grid}, too little to resolve: "
            f"the surface spans {format_vector(lo)} .. {format_vector(hi)} m (size {format_vector(hi - lo)} m), "
            f"the cells are {format_vector(grid.spacing)} m"
            f"{_units_hint(grid, geom) or '. Is the fluid side right (fluid=inside for a vessel, outside for an obstacle)?'}")


def _check_range(kappa, fractions, grid, geom):
    """Fractions outside [0, 1] mean bodies overlap (an obstacle crossing a vessel wall, or two obstacles)."""
    for name, a in (("volume", kappa),) + tuple((f"{'xyz'[d]}-face area", fractions[d]) for d in range(3)):
        bad = (a < -1e-9) | (a > 1 + 1e-9)
        if bad.any():
            where = np.argwhere(bad)[0]
            raise GeometryError(f"{name} fraction {float(a[tuple(where)]):.6g} outside [0, 1] at index "
                                f"{tuple(int(v) for v in where)}: bodies of the geometry overlap "
                                f"({', '.join(p.name + ' (' + p.fluid + ')' for p in geom.parts)}); "
                                f"union the obstacles or cut them from the vessel before meshing")


def merge_small_cells(kappa: np.ndarray, fractions, wall_normal: np.ndarray, threshold: float):
    """Link every cell with 0 < κ < threshold to a neighbour it shares an open face with.

    The neighbour is the one across the face opposite the wall normal's dominant component
    (into the fluid, as in Kirkpatrick, Ingram & Causon 2003) when that face is open and the
    neighbour stands alone; otherwise the open neighbour with the most fluid volume.  Chains of
    small cells end at their first cell that is not small.  The gas solver treats each merged
    group as one control volume (volume = `CutCells.merged_volume`), and the deposition spreads a
    small cell's share to its target.  Returns (merge_target, isolated, report).
    """
    if not (0.0 <= threshold < 1.0):
        raise GeometryError(f"small_cell_threshold must lie in [0, 1), not {threshold}")
    target, isolated = _merge_targets(kappa, fractions[0], fractions[1], fractions[2], wall_normal, float(threshold))
    small = (kappa > 0) & (kappa < threshold)
    merged = small & (target != np.arange(kappa.size).reshape(kappa.shape))
    group_volume = np.bincount(target[target >= 0], weights=kappa[target >= 0], minlength=kappa.size)
    still_small = int(((group_volume > 0) & (group_volume < threshold)).sum())
    report = (f"small cells (κ < {threshold:g}): {int(small.sum())}, merged into a neighbour: {int(merged.sum())}, "
              f"groups still below the threshold: {still_small}; sealed fluid cells (no open face): {int(isolated.sum())}")
    return target, isolated, report


@njit(cache=True)
def _merge_targets(kappa, ax, ay, az, wall_normal, threshold):
    nx, ny, nz = kappa.shape
    n = nx * ny * nz
    target = np.full(n, -1, dtype=np.int64)
    isolated = np.zeros((nx, ny, nz), dtype=np.bool_)
    choice = np.arange(n)
    for i in range(nx):
        for j in range(ny):
            for k in range(nz):
                c = (i * ny + j) * nz + k
                if kappa[i, j, k] <= 0.0:
                    continue
                target[c] = c
                open_faces = 0
                best = -1
                best_score = -1.0
                preferred = -1
                dom = 0
                for d in range(1, 3):
                    if abs(wall_normal[i, j, k, d]) > abs(wall_normal[i, j, k, dom]):
                        dom = d
                for d in range(3):
                    for side in range(2):
                        ii, jj, kk = i, j, k
                        if d == 0:
                            a = ax[i + side, j, k]
                            ii = i - 1 + 2 * side
                        elif d == 1:
                            a = ay[i, j + side, k]
                            jj = j - 1 + 2 * side
                        else:
                            a = az[i, j, k + side]
                            kk = k - 1 + 2 * side
                        if ii < 0 or jj < 0 or kk < 0 or ii >= nx or jj >= ny or kk >= nz:
                            continue
                        if a <= 0.0 or kappa[ii, jj, kk] <= 0.0:
                            continue
                        open_faces += 1
                        nb = (ii * ny + jj) * nz + kk
                        score = kappa[ii, jj, kk] + (1.0 if kappa[ii, jj, kk] >= threshold else 0.0)
                        if score > best_score:
                            best_score = score
                            best = nb
                        into_fluid = (side == 1) == (wall_normal[i, j, k, dom] < 0.0)
                        if d == dom and into_fluid and kappa[ii, jj, kk] >= threshold:
                            preferred = nb
                if open_faces == 0:
                    isolated[i, j, k] = True
                    continue
                if kappa[i, j, k] < threshold:
                    choice[c] = preferred if preferred >= 0 else best
    # follow chains of small cells to their first cell that is not small (or stop on a cycle)
    for c in range(n):
        if target[c] < 0:
            continue
        t = c
        steps = 0
        while choice[t] != t and steps < n:
            t = choice[t]
            steps += 1
            if t == c:
                break
        target[c] = t
    return target.reshape((nx, ny, nz)), isolated


def fluid_indicator_at_centers(grid: Grid, geom: Geometry) -> np.ndarray:
    """(nx, ny, nz) winding-number fluid indicator at the cell centres (1 fluid, 0 solid)."""
    xc, yc, zc = (grid.cell_centers(d) for d in range(3))
    ptr, pos, sgn = line_crossings(geom.triangles, geom.normals, 2, xc, yc)
    return indicator_on_lines(ptr, pos, sgn, zc, geom.fluid_at_infinity).reshape(grid.shape)


def staircase_geometry(grid: Grid, geom: Geometry) -> tuple[Geometry, np.ndarray]:
    """The staircase surface of ``geom`` on ``grid``: the cell faces between the cells whose centre
    is in the fluid and those whose centre is not (and the box-plane faces of the latter), two
    triangles each, normals out of the fluid.  Cut by `cut_cells` it gives fractions of exactly
    0 or 1 (those of `staircase_cells`) together with the facet lists the parcels bounce off, so a
    whole scene can run on the staircase.

    Returns (geometry, parent): ``parent[f]`` is the original facet each staircase facet stands
    for — among the 8 nearest by centroid, the one whose plane passes closest to it, preferring
    the same orientation — which carries over the facet tags and maps facet masks (inlets, outlets).
    """
    from scipy.spatial import cKDTree

    solid = np.pad(fluid_indicator_at_centers(grid, geom) <= 0.5, 1)  # outside the box counts as fluid
    if not solid.any():
        raise GridError(f"no cell centre of {grid} lies outside the fluid: the staircase has no wall")
    shape = np.asarray(grid.shape)
    nodes = tuple(int(n) + 1 for n in shape)
    corners, normals = [], []
    for d in range(3):
        t1, t2 = (d + 1) % 3, (d + 2) % 3
        lo_cell = np.take(solid, np.arange(0, shape[d] + 1), axis=d)
        hi_cell = np.take(solid, np.arange(1, shape[d] + 2), axis=d)
        inner = tuple(slice(1, -1) if e != d else slice(None) for e in range(3))
        lo_cell, hi_cell = lo_cell[inner], hi_cell[inner]
        for solid_side, sign in ((hi_cell & ~lo_cell, 1.0), (lo_cell & ~hi_cell, -1.0)):
            idx = np.argwhere(solid_side)  # (plane index along d, tangential cell indices), in axis order
            quad = []
            for o1, o2 in ((0, 0), (1, 0), (1, 1), (0, 1)):  # counter-clockwise about +e_d
                n = idx.copy()
                n[:, t1] += o1
                n[:, t2] += o2
                quad.append(np.ravel_multi_index(n.T, nodes))
            quad = np.stack(quad, axis=1)
            if sign < 0:  # the solid cell is below the face: the normal (into it) is −e_d
                quad = quad[:, ::-1]
            corners += [quad[:, [0, 1, 2]], quad[:, [0, 2, 3]]]
            normal = np.zeros((2 * len(idx), 3))
            normal[:, d] = sign
            normals.append(normal)
    faces = np.concatenate(corners)
    used, facet_vertices = np.unique(faces, return_inverse=True)
    facet_vertices = facet_vertices.reshape(-1, 3).astype(np.int64)
    h = np.asarray(grid.spacing)
    # the grid's own plane coordinates, bit for bit: a facet must lie exactly on its plane
    points = np.stack([grid.node_coordinates(a)[n] for a, n in enumerate(np.unravel_index(used, nodes))], axis=1)
    triangles = np.ascontiguousarray(points[facet_vertices])
    normals = np.ascontiguousarray(np.concatenate(normals))
    centroid = triangles.mean(axis=1)
    original = geom.triangles.mean(axis=1)
    n_near = min(8, geom.n_facets)
    _, near = cKDTree(original).query(centroid, k=n_near)
    near = near.reshape(len(centroid), n_near)
    offset = centroid[:, None, :] - original[near]
    score = (np.abs(np.einsum("fkc,fkc->fk", offset, geom.normals[near])) + 0.25 * np.linalg.norm(offset, axis=2)
             + np.where(np.einsum("fc,fkc->fk", normals, geom.normals[near]) < 0, float(h.max()), 0.0))
    parent = near[np.arange(len(centroid)), np.argmin(score, axis=1)]
    stair = Geometry(triangles, normals, facet_vertices, geom.facet_tag[parent].astype(np.int32), geom.tag_names,
                     (Part("staircase", "outside", slice(0, len(triangles))),), 1.0)
    return stair, parent


def staircase_cells(grid: Grid, geom: Geometry) -> CutCells:
    """Staircase approximation for comparison: a cell is all fluid when its centre is in the fluid.

    Cell centres are classified exactly by the winding number along z lines (`raycast`).  Faces between fluid cells
    are open; a face between a fluid and a covered cell is a wall.
    """
    if geom.n_facets:
        _check_overlap_with_grid(grid, geom)
    kappa = (fluid_indicator_at_centers(grid, geom) > 0.5).astype(float)
    if not kappa.any():
        raise GridError(_no_fluid_message(grid, geom, 0.0))
    face_full = grid.face_areas
    padded = np.pad(kappa, 1)
    fractions = []
    for d in range(3):
        lo_side = np.take(padded, np.arange(0, grid.shape[d] + 1), axis=d)
        hi_side = np.take(padded, np.arange(1, grid.shape[d] + 2), axis=d)
        inner = tuple(slice(1, -1) if e != d else slice(None) for e in range(3))
        a = np.minimum(lo_side, hi_side)[inner]
        edge = [slice(None)] * 3
        edge[d] = 0
        a[tuple(edge)] = np.take(kappa, 0, axis=d)
        edge[d] = -1
        a[tuple(edge)] = np.take(kappa, -1, axis=d)
        fractions.append(a)
    wall_vector = np.stack([(fractions[0][:-1] - fractions[0][1:]) * face_full[0] * kappa,
                            (fractions[1][:, :-1] - fractions[1][:, 1:]) * face_full[1] * kappa,
                            (fractions[2][:, :, :-1] - fractions[2][:, :, 1:]) * face_full[2] * kappa], axis=-1)
    wall_area = np.zeros(grid.shape)
    wall_moment = np.zeros(grid.shape + (3,))
    centers = grid.cell_center_points()
    h = np.asarray(grid.spacing)
    for d in range(3):
        for side, sign in ((0, -1.0), (1, 1.0)):
            a = np.take(fractions[d], np.arange(side, grid.shape[d] + side), axis=d)
            closed = kappa * (1.0 - a)
            inner_face = np.ones(grid.shape, dtype=bool)
            edge = [slice(None)] * 3
            edge[d] = 0 if side == 0 else -1
            inner_face[tuple(edge)] = False  # box faces are domain boundaries, not walls
            closed = closed * inner_face
            wall_area += closed * face_full[d]
            offset = np.zeros(3)
            offset[d] = sign * 0.5 * h[d]
            wall_moment += (closed * face_full[d])[..., None] * (centers + offset)
    has_wall = wall_area > 0
    with np.errstate(invalid="ignore", divide="ignore"):
        wall_normal = np.where(has_wall[..., None], wall_vector / wall_area[..., None], 0.0)
        wall_centroid = np.where(has_wall[..., None], wall_moment / wall_area[..., None], centers)
    cell_type = np.where(kappa > 0, REGULAR, COVERED).astype(np.int8)
    target, isolated, merge_report = merge_small_cells(kappa, fractions, wall_normal, 0.0)
    empty = np.zeros(0, dtype=np.int64)
    report = f"staircase cells on {grid}: {int(kappa.sum())} fluid, {int((kappa == 0).sum())} covered. {merge_report}"
    return CutCells(grid, kappa, tuple(fractions), wall_area, wall_normal, wall_centroid, centers, cell_type,
                    np.zeros(grid.n_cells + 1, dtype=np.int64), empty, np.zeros(0), np.zeros(grid.shape, np.int32),
                    target, isolated, 0.0, 0.0, report)
