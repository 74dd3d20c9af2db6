"""Parcel–wall collisions: specular reflection off the facets a parcel crosses during a step.

A parcel moving from X^n to X^{n+1} is tested against the facets listed for the cells the
segment's bounding box covers (`CutCells.facet_ptr/facet_index`) and against the grid box faces
that are solid walls.  At the first crossing the normal velocity reverses with restitution
e_n and the tangential part keeps a fraction e_t; the rest of the displacement is reflected
the same way, and the new segment is tested again (several bounces in one step: corners,
wedges).  Facets tagged as outlets remove the parcel instead.  A parcel whose end point would
still lie in a covered cell is put back where it started, its velocity reflected — so no
parcel ever ends up outside the fluid.  A step that stays in the box and either stays in a cell
that lists no facet, or moves less than half a cell from a cell with no facet and no solid
within one cell (`wall_clearance`), cannot meet a wall: the kernels skip the tests for it
(`meets_no_wall`), with the same result.
"""

import numpy as np
from numba import njit

MAX_BOUNCES = 8
BOX_WALL, BOX_OPEN, BOX_PERIODIC = 0, 1, 2
PARCEL_ACTIVE, PARCEL_LEFT = 0, 1


@njit(cache=True, inline="always", error_model="numpy")
def segment_hits_triangle(p, q, a, b, c):
    """Parameter t in (0, 1] where segment p→q crosses triangle abc, or -1 (Möller–Trumbore).

    Edges are inclusive with a round-off margin, so a segment through a shared edge or vertex
    hits at least one of the facets sharing it.
    """
    e1x, e1y, e1z = b[0] - a[0], b[1] - a[1], b[2] - a[2]
    e2x, e2y, e2z = c[0] - a[0], c[1] - a[1], c[2] - a[2]
    dx, dy, dz = q[0] - p[0], q[1] - p[1], q[2] - p[2]
    px_, py_, pz_ = dy * e2z - dz * e2y, dz * e2x - dx * e2z, dx * e2y - dy * e2x
    det = e1x * px_ + e1y * py_ + e1z * pz_
    if det == 0.0:
        return -1.0
    inv = 1.0 / det
    tx, ty, tz = p[0] - a[0], p[1] - a[1], p[2] - a[2]
    u = (tx * px_ + ty * py_ + tz * pz_) * inv
    margin = 1e-10
    if u < -margin or u > 1.0 + margin:
        return -1.0
    qx, qy, qz = ty * e1z - tz * e1y, tz * e1x - tx * e1z, tx * e1y - ty * e1x
    v = (dx * qx + dy * qy + dz * qz) * inv
    if v < -margin or u + v > 1.0 + margin:
        return -1.0
    t = (e2x * qx + e2y * qy + e2z * qz) * inv
    if t <= 0.0 or t > 1.0:
        return -1.0
    return t


@njit(cache=True, inline="always", error_model="numpy")
def _segment_cells(p, q, lo, h, nx, ny, nz):
    """Index ranges (i0, i1, j0, j1, k0, k1) of the cells the bounding box of segment p→q covers."""
    i0 = min(max(int(np.floor((min(p[0], q[0]) - lo[0]) / h[0])), 0), nx - 1)
    i1 = min(max(int(np.floor((max(p[0], q[0]) - lo[0]) / h[0])), 0), nx - 1)
    j0 = min(max(int(np.floor((min(p[1], q[1]) - lo[1]) / h[1])), 0), ny - 1)
    j1 = min(max(int(np.floor((max(p[1], q[1]) - lo[1]) / h[1])), 0), ny - 1)
    k0 = min(max(int(np.floor((min(p[2], q[2]) - lo[2]) / h[2])), 0), nz - 1)
    k1 = min(max(int(np.floor((max(p[2], q[2]) - lo[2]) / h[2])), 0), nz - 1)
    return i0, i1, j0, j1, k0, k1


OPEN_CELL, FREE_BLOCK = 1, 2  # `wall_clearance` levels


@njit(cache=True, error_model="numpy")
def wall_clearance(facet_ptr, kappa):
    """Per cell (int8): ``FREE_BLOCK`` where its 3×3×3 block (clipped to the grid) holds fluid
    everywhere and lists no facet, else ``OPEN_CELL`` where the cell itself holds fluid and lists
    no facet, else 0 — what `meets_no_wall` reads."""
    nx, ny, nz = kappa.shape
    level = np.zeros((nx, ny, nz), dtype=np.int8)
    for i in range(nx):
        for j in range(ny):
            for k in range(nz):
                cell = (i * ny + j) * nz + k
                if kappa[i, j, k] <= 0.0 or facet_ptr[cell + 1] > facet_ptr[cell]:
                    continue
                level[i, j, k] = FREE_BLOCK
                for a in range(max(i - 1, 0), min(i + 2, nx)):
                    for b in range(max(j - 1, 0), min(j + 2, ny)):
                        for c in range(max(k - 1, 0), min(k + 2, nz)):
                            cell = (a * ny + b) * nz + c
                            if kappa[a, b, c] <= 0.0 or facet_ptr[cell + 1] > facet_ptr[cell]:
                                level[i, j, k] = OPEN_CELL
    return level


@njit(cache=True, inline="always", error_model="numpy")
def meets_no_wall(clearance, same_cell, p, q, h, lo, hi):
    """True when the step p → q (3-tuples) certainly crosses no facet and no box face: it ends in the
    box, and either stays in its cell (``same_cell``), which lists no facet, or starts in a
    ``FREE_BLOCK`` cell and moves less than half a cell along every axis — either way the cells
    `_reflect` would search list no facet.  ``clearance``: the `wall_clearance` of the start cell;
    h, lo, hi: 3-tuples of the grid."""
    for d in range(3):
        if not lo[d] <= q[d] <= hi[d]:
            return False
    if same_cell and clearance >= OPEN_CELL:
        return True
    if clearance != FREE_BLOCK:
        return False
    for d in range(3):
        if not abs(q[d] - p[d]) < 0.5 * h[d]:
            return False
    return True


@njit(cache=True, inline="always", error_model="numpy")
def periodic_image(x, lo, hi):
    """x wrapped into [lo, hi) along a periodic axis."""
    return lo + (x - lo) % (hi - lo)


@njit(cache=True, error_model="numpy")
def wall_step(n, start, position, velocity, status, triangles, normals, outlet_facet, facet_ptr, facet_index, kappa,
              lo, hi, h, box_kind, e_n, e_t):
    """Apply the walls to parcel n's step from ``start`` to ``position[n]`` (in place); returns 1 if
    it left through an outlet or an open box face (its status says so), else 0.  start, lo, hi, h:
    3-tuples; box_kind: per axis a (low, high) tuple of BOX_WALL, BOX_OPEN or BOX_PERIODIC.
    Called once per parcel near a wall: its arguments are tuples where they can be, for every
    array passed costs numba a reference count up and down.
    """
    leave, q = _reflect(n, start, (position[n, 0], position[n, 1], position[n, 2]), velocity, triangles, normals,
                        outlet_facet, facet_ptr, facet_index, kappa, lo, hi, h, box_kind, e_n, e_t)
    if leave:
        status[n] = PARCEL_LEFT
        return 1
    for d in range(3):
        position[n, d] = periodic_image(q[d], lo[d], hi[d]) if box_kind[d][0] == BOX_PERIODIC else q[d]
    return 0


@njit(cache=True, inline="always", error_model="numpy")
def _reflect(n, start, q, velocity, triangles, normals, outlet_facet, facet_ptr, facet_index, kappa, lo, hi, h,
             box_kind, e_n, e_t):
    """Reflect the step ``start`` → ``q`` (3-tuples) of parcel n off the facets and box faces it
    crosses; ``velocity[n]`` becomes the reflected velocity.  Returns (leave, end point): leave is
    True if the parcel hit an outlet facet or an open box face.  ``box_kind``: as in `wall_step`.
    """
    nx, ny, nz = kappa.shape
    p = start
    last_facet = -1
    for _bounce in range(MAX_BOUNCES):
        # candidate facets: the cells of the segment's bounding box
        i0, i1, j0, j1, k0, k1 = _segment_cells(p, q, lo, h, nx, ny, nz)
        t_hit = 2.0
        f_hit = -1
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                for k in range(k0, k1 + 1):
                    c = (i * ny + j) * nz + k
                    for m in range(facet_ptr[c], facet_ptr[c + 1]):
                        f = facet_index[m]
                        if f == last_facet:
                            continue
                        t = segment_hits_triangle(p, q, triangles[f, 0], triangles[f, 1], triangles[f, 2])
                        if t > 0.0 and t < t_hit:
                            # only a crossing from the fluid side (moving into the wall) counts
                            dn = ((q[0] - p[0]) * normals[f, 0] + (q[1] - p[1]) * normals[f, 1]
                                  + (q[2] - p[2]) * normals[f, 2])
                            if dn > 0.0:
                                t_hit = t
                                f_hit = f
        # box faces
        box_axis = -1
        box_side = 0
        for d in range(3):
            for side in range(2):
                if box_kind[d][side] == BOX_PERIODIC:
                    continue
                plane = lo[d] if side == 0 else hi[d]
                dq = q[d] - p[d]
                if (side == 0 and q[d] < plane and dq < 0.0) or (side == 1 and q[d] > plane and dq > 0.0):
                    t = (plane - p[d]) / dq
                    if 0.0 <= t < t_hit:
                        t_hit = max(t, 0.0)
                        box_axis, box_side = d, side
                        f_hit = -1
        if f_hit < 0 and box_axis < 0:
            break
        if box_axis >= 0:
            nrm0, nrm1, nrm2 = 0.0, 0.0, 0.0
            if box_axis == 0:
                nrm0 = 1.0 if box_side == 1 else -1.0
            elif box_axis == 1:
                nrm1 = 1.0 if box_side == 1 else -1.0
            else:
                nrm2 = 1.0 if box_side == 1 else -1.0
            leave = box_kind[box_axis][box_side] == BOX_OPEN
            last_facet = -1
        else:
            nrm0, nrm1, nrm2 = normals[f_hit, 0], normals[f_hit, 1], normals[f_hit, 2]
            leave = outlet_facet[f_hit]
            last_facet = f_hit
        if leave:
            return True, q
        # hit point, then the rest of the displacement and the velocity reflected
        hx = p[0] + t_hit * (q[0] - p[0])
        hy = p[1] + t_hit * (q[1] - p[1])
        hz = p[2] + t_hit * (q[2] - p[2])
        rx, ry, rz = q[0] - hx, q[1] - hy, q[2] - hz
        rn = rx * nrm0 + ry * nrm1 + rz * nrm2
        rx, ry, rz = e_t * (rx - rn * nrm0) - e_n * rn * nrm0, e_t * (ry - rn * nrm1) - e_n * rn * nrm1, \
            e_t * (rz - rn * nrm2) - e_n * rn * nrm2
        vn = velocity[n, 0] * nrm0 + velocity[n, 1] * nrm1 + velocity[n, 2] * nrm2
        if vn > 0.0:
            velocity[n, 0] = e_t * (velocity[n, 0] - vn * nrm0) - e_n * vn * nrm0
            velocity[n, 1] = e_t * (velocity[n, 1] - vn * nrm1) - e_n * vn * nrm1
            velocity[n, 2] = e_t * (velocity[n, 2] - vn * nrm2) - e_n * vn * nrm2
        # step off the wall by a round-off margin so the next test starts on the fluid side
        off = 1e-9 * min(h[0], min(h[1], h[2]))
        p = (hx - off * nrm0, hy - off * nrm1, hz - off * nrm2)
        q = (p[0] + rx, p[1] + ry, p[2] + rz)
    ci = min(max(int(np.floor((q[0] - lo[0]) / h[0])), 0), nx - 1)
    cj = min(max(int(np.floor((q[1] - lo[1]) / h[1])), 0), ny - 1)
    ck = min(max(int(np.floor((q[2] - lo[2]) / h[2])), 0), nz - 1)
    if kappa[ci, cj, ck] <= 0.0:
        # unresolved (e.g. more bounces than allowed): stay where the step started
        q = start
        for d in range(3):
            velocity[n, d] = -e_n * velocity[n, d]
    return False, q


@njit(cache=True, error_model="numpy")
def count_crossings(points, targets, triangles, normals, facet_ptr, facet_index, lo, h, shape):
    """Net signed crossings of each segment points[n] → targets[n] with the facets of the cells
    in its bounding box (+1 entering the wall, −1 leaving it: a segment through a thin wall and
    out again nets 0); -999 where a crossing falls within round-off of a facet's edge (ambiguous).
    """
    nx, ny, nz = shape[0], shape[1], shape[2]
    out = np.zeros(points.shape[0], dtype=np.int64)
    for n in range(points.shape[0]):
        p = points[n]
        q = targets[n]
        i0, i1, j0, j1, k0, k1 = _segment_cells(p, q, lo, h, nx, ny, nz)
        seen = set()
        total = 0
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                for k in range(k0, k1 + 1):
                    c = (i * ny + j) * nz + k
                    for m in range(facet_ptr[c], facet_ptr[c + 1]):
                        f = facet_index[m]
                        if f in seen:
                            continue
                        seen.add(f)
                        a, b, cc = triangles[f, 0], triangles[f, 1], triangles[f, 2]
                        t = segment_hits_triangle(p, q, a, b, cc)
                        if t < 0:
                            continue
                        # barycentric margin: ambiguous if the hit is on an edge
                        if _near_edge(p, q, t, a, b, cc):
                            total = -999
                            break
                        dn = ((q[0] - p[0]) * normals[f, 0] + (q[1] - p[1]) * normals[f, 1]
                              + (q[2] - p[2]) * normals[f, 2])
                        total += 1 if dn > 0 else -1
                    if total == -999:
                        break
                if total == -999:
                    break
            if total == -999:
                break
        out[n] = total
    return out


@njit(cache=True, inline="always", error_model="numpy")
def _near_edge(p, q, t, a, b, c):
    x = np.empty(3)
    for d in range(3):
        x[d] = p[d] + t * (q[d] - p[d])
    ab = b - a
    ac = c - a
    ax_ = x - a
    d00 = ab @ ab
    d01 = ab @ ac
    d11 = ac @ ac
    d20 = ax_ @ ab
    d21 = ax_ @ ac
    den = d00 * d11 - d01 * d01
    v = (d11 * d20 - d01 * d21) / den
    w = (d00 * d21 - d01 * d20) / den
    u = 1.0 - v - w
    tol = 1e-9
    return u < tol or v < tol or w < tol
