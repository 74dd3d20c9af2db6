"""Boundary conditions a scene declares: patches of the grid box faces and of the surface.

Box faces are named ``"x-"``, ``"x+"``, ``"y-"``, ``"y+"``, ``"z-"``, ``"z+"``.  A patch covers the
whole face or the part inside ``region = ((a_lo, b_lo), (a_hi, b_hi))`` in the face's two
tangential coordinates (in axis order, e.g. (x, y) on a z-face).  Later patches override
earlier ones where they overlap; faces no patch names are no-slip walls.  Surface patches
select facets of the geometry by tag (gmsh physical group), by a box or by a plane.

Inflow is given as a superficial velocity U [m/s] (volume flux per area, into the domain):
the gas mass flow is ρ_g U × area, and the interstitial face velocity is U / ε_g.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from .errors import CutCellPicError

BOX_FACES = ("x-", "x+", "y-", "y+", "z-", "z+")
WALL_NOSLIP, WALL_SLIP, INFLOW, OUTFLOW = 0, 1, 2, 3


class BoundaryError(CutCellPicError, ValueError):
    """A boundary condition that selects nothing, lies outside the fluid, or cannot hold."""


@dataclass(frozen=True)
class Wall:
    """A wall on a box face patch: no-slip (default) or free-slip for the gas."""

    face: str
    slip: bool = False
    region: tuple | None = None


@dataclass(frozen=True)
class Inflow:
    """Gas inflow through a box face patch at superficial velocity ``velocity`` [m/s] into the domain,
    or at a gas mass flow ``mass_flow`` [kg/s] (uniform velocity ṁ / (ρ_g × the patch's open area)).

    ``velocity`` is a number or a function of the face points (N, 3) returning (N,) values
    (e.g. a parabolic profile).
    """

    face: str
    velocity: float | Callable | None = None
    region: tuple | None = None
    mass_flow: float | None = None

    def __post_init__(self):
        _one_of_velocity_and_mass_flow(self)


@dataclass(frozen=True)
class PressureOutlet:
    """A box face patch held at static pressure ``pressure`` [Pa]; gas leaves (or enters) freely."""

    face: str
    pressure: float = 0.0
    region: tuple | None = None


@dataclass(frozen=True)
class SurfaceInflow:
    """Gas inflow through facets of the geometry (a boolean mask or a tag name) at superficial
    velocity [m/s], or at a gas mass flow ``mass_flow`` [kg/s] over the facets' area inside the grid."""

    facets: object
    velocity: float | None = None
    mass_flow: float | None = None

    def __post_init__(self):
        _one_of_velocity_and_mass_flow(self)


def _one_of_velocity_and_mass_flow(patch):
    if (patch.velocity is None) == (patch.mass_flow is None):
        raise BoundaryError(f"{type(patch).__name__}: give either velocity [m/s] or mass_flow [kg/s], not "
                            f"{'both' if patch.mass_flow is not None else 'neither'}")


@dataclass(frozen=True)
class SurfaceOutlet:
    """Facets of the geometry (a boolean mask or a tag name) held at static pressure [Pa]."""

    facets: object
    pressure: float = 0.0


def select_facets(geom, tag: str | None = None, box=None, plane=None, tol: float | None = None) -> np.ndarray:
    """Boolean mask of the facets with ``tag``, with centroid inside ``box = (lo, hi)``, or on
    ``plane = (point, normal)`` (centroid within ``tol`` of it and normal parallel to it).

    Criteria given together must all hold.  Raises `BoundaryError` when nothing is selected.
    """
    mask = np.ones(geom.n_facets, dtype=bool)
    centroids = geom.triangles.mean(axis=1)
    if tag is not None:
        if tag not in geom.tag_names:
            raise BoundaryError(f"no facet tag {tag!r}; the geometry has tags {list(geom.tag_names)}")
        mask &= geom.facet_tag == geom.tag_names.index(tag)
    if box is not None:
        lo, hi = (np.asarray(b, dtype=float) for b in box)
        mask &= np.all((centroids >= lo) & (centroids <= hi), axis=1)
    if plane is not None:
        point, normal = (np.asarray(v, dtype=float) for v in plane)
        normal = normal / np.linalg.norm(normal)
        size = float(np.max(geom.bounds[1] - geom.bounds[0]))
        tol = 1e-6 * size if tol is None else tol
        mask &= np.abs((centroids - point) @ normal) <= tol
        mask &= np.abs(geom.normals @ normal) > 1 - 1e-6
    if not mask.any():
        raise BoundaryError(f"the facet selection (tag={tag}, box={box}, plane={plane}) selects no facet")
    return mask


def resolve_facets(geom, facets) -> np.ndarray:
    """A facet mask from a mask or a tag name."""
    if isinstance(facets, str):
        return select_facets(geom, tag=facets)
    mask = np.asarray(facets, dtype=bool)
    if mask.shape != (geom.n_facets,):
        raise BoundaryError(f"facet mask has shape {mask.shape}, the geometry has {geom.n_facets} facets")
    if not mask.any():
        raise BoundaryError("the facet mask selects no facet")
    return mask


def face_axis_side(face: str) -> tuple[int, int]:
    if face not in BOX_FACES:
        raise BoundaryError(f"unknown box face {face!r}; use one of {BOX_FACES}")
    return "xyz".index(face[0]), (0 if face[1] == "-" else 1)


def box_face_patches(grid, patches) -> tuple[dict, dict]:
    """Per box face (axis, side): arrays over its cells of the condition kind and its value.

    Returns (kind, value): ``kind[(axis, side)]`` is an int array of the face's cell shape
    (WALL_NOSLIP, WALL_SLIP, INFLOW or OUTFLOW), ``value`` the superficial velocity (inflow)
    or pressure (outflow) there.  A face cell belongs to a patch when its centre lies in the
    region; an Inflow patch narrower than a cell (a jet) also claims the cells it partly covers
    and blends its velocity with what was there by the covered fraction, so the patch delivers
    its exact volume flow U × (region area).
    """
    kind, value = {}, {}
    for axis in range(3):
        tang = [a for a in range(3) if a != axis]
        shape = tuple(grid.shape[a] for a in tang)
        for side in range(2):
            kind[(axis, side)] = np.full(shape, WALL_NOSLIP, dtype=np.int64)
            value[(axis, side)] = np.zeros(shape)
    for patch in patches:
        axis, side = face_axis_side(patch.face)
        tang = [a for a in range(3) if a != axis]
        ca, cb = np.meshgrid(grid.cell_centers(tang[0]), grid.cell_centers(tang[1]), indexing="ij")
        inside = np.ones(ca.shape, dtype=bool)
        cover = np.ones(ca.shape)
        if patch.region is not None:
            (alo, blo), (ahi, bhi) = patch.region
            inside = (ca >= alo) & (ca <= ahi) & (cb >= blo) & (cb <= bhi)
            ha, hb = grid.spacing[tang[0]], grid.spacing[tang[1]]
            cover = (np.clip(np.minimum(ca + ha / 2, ahi) - np.maximum(ca - ha / 2, alo), 0, None) / ha
                     * np.clip(np.minimum(cb + hb / 2, bhi) - np.maximum(cb - hb / 2, blo), 0, None) / hb)
            if isinstance(patch, Inflow):
                inside = cover > 0
        if not inside.any():
            raise BoundaryError(f"{type(patch).__name__} on {patch.face} with region {patch.region} covers no cell face")
        if isinstance(patch, Wall):
            kind[(axis, side)][inside] = WALL_SLIP if patch.slip else WALL_NOSLIP
        elif isinstance(patch, Inflow):
            if callable(patch.velocity):
                pts = np.zeros(ca.shape + (3,))
                pts[..., axis] = grid.lo[axis] if side == 0 else grid.hi[axis]
                pts[..., tang[0]] = ca
                pts[..., tang[1]] = cb
                vals = np.asarray(patch.velocity(pts.reshape(-1, 3)), dtype=float).reshape(ca.shape)
            else:
                vals = np.full(ca.shape, float(patch.velocity))
            old = np.where(kind[(axis, side)] == INFLOW, value[(axis, side)], 0.0)
            blended = cover * vals + (1.0 - cover) * old
            kind[(axis, side)][inside] = INFLOW
            value[(axis, side)][inside] = blended[inside]
        elif isinstance(patch, PressureOutlet):
            kind[(axis, side)][inside] = OUTFLOW
            value[(axis, side)][inside] = float(patch.pressure)
        else:
            raise BoundaryError(f"{patch!r} is not a box face condition (Wall, Inflow, PressureOutlet)")
    return kind, value
